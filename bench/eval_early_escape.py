"""Bench: why a sweep sees a subcritical Hopf early, and how much of it a Kramers model explains.

On the increasing leg of a round trip the trim loses stability at the subcritical Hopf δe_H,
but the turbulence carries the rig over the shrinking unstable cycle before that: the jump
comes early. The offset is a noise-activated escape (Kramers) through the barrier of the Hopf
normal form ż = (μ + iω) z + b|z|²z − c|z|⁴z, μ = −m x, x = δe_H − δe. In its amplitude
R = |z|² the stationary density of the trim is exp(Φ(R)) with

    Φ(R) = (−x R + β R²/2 − γ R³/3) / K,   β = b/m,  γ = c/m,

and the escape is the first passage of R from 0 to the level where the analysis places the
jump (the envelope midway between the attractors). Its three inputs are measured or given:

- K, the noise over the damping slope: the trim's wander E[A²] = c0 + K/x on the fixed side
  (bins 1-20 deg before the Hopf, weighted by 1/E[A²]);
- m, the damping slope: the wander's power relaxes at 2 m x (its correlation time per bin);
- β and γ, the barrier: from the cyclic fold of the quintic normal form (x_f = δe_H − δe_F,
  R_f = A_f²: β = 2 x_f / R_f, γ = β / (2 R_f)).

The hazard 1/T(x) of the quasi-static first passage, integrated along the sweep, gives the
distribution of the jump's offset. Two variants per record:

- ``oracle``: δe_H, the fold and its amplitude from the plant's ground truth (the barrier a
  sweep cannot see), K and m from the record with x measured from the true Hopf;
- ``record``: everything from the record, δe_H solved as the fixed point δe_H = J + offset(δe_H)
  with the fold the decreasing leg shows.

    PYTHONPATH=. python bench/eval_early_escape.py [--rigs PATH ...] [--seeds 1 2 ...]
        [--rates 1 2] [--cache DIR]

(``--cache`` shares the simulated records with ``bench/eval_sweep_accuracy.py --cache``.)

Per rig and rate it prints the jump's bias and spread against the truth, the oracle
prediction of both, and the bias and spread of the record-only corrected location.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.integrate import cumulative_trapezoid

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.rig.config import load_rig_config
from psr_ros.core.sweep.analysis import analyze_sweep
from psr_ros.core.sweep.results import BinSummary, BinTrace

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_sweep_accuracy import DEG, PAPER_RATE, record_columns  # noqa: E402

RIGS = Path(__file__).resolve().parents[1] / 'config' / 'rigs'
DEFAULT_RIGS = (RIGS / 'stuart_landau_sub.yaml', RIGS / 'hawk_1dof.yaml')


def first_passage_time(x: np.ndarray, noise: float, slope: float, beta: float, gamma: float,
                       level: float, n: int = 300) -> np.ndarray:
    """Mean first-passage time (s) of R from 0 to ``level`` (deg²) at distances x (deg).

    For dR = (2gR + 4D) dt + √(8DR) dW with D = m K / 2 the scale density is e^{−Φ}/R and the
    speed density e^{Φ}/(4D), so T = ∫₀^L e^{−Φ(y)}/y ∫₀^y e^{Φ(z)} dz dy / (2 m K).
    """
    r = np.linspace(0.0, level, n)
    phi = (-x[:, None] * r + beta * r ** 2 / 2.0 - gamma * r ** 3 / 3.0) / noise
    phi -= phi.max(axis=1, keepdims=True)   # a common factor of e^Φ and e^−Φ cancels
    density = np.exp(phi)
    inner = cumulative_trapezoid(density, r, axis=1, initial=0.0)
    ratio = np.divide(inner, r, out=density.copy(), where=r > 0)   # → e^Φ(0) as y → 0
    return np.trapezoid(np.exp(-phi) * ratio, r, axis=1) / (2.0 * slope * noise)


def escape_offset(noise: float, slope: float, beta: float, gamma: float, level: float,
                  rate: float) -> tuple[float, float]:
    """Mean and SD (deg) of x = δe_H − δe at the jump, for a sweep at ``rate`` deg/s.

    The escape can only start where the unstable cycle exists (x below the fold's x_f); past
    the Hopf (x < 0) the trim is unstable and the passage is the growth to the level.
    """
    x = np.linspace(0.999 * beta ** 2 / (4.0 * gamma), -1.5, 700)
    hazard = 1.0 / first_passage_time(x, noise, slope, beta, gamma, level)
    survival = np.exp(-np.concatenate(
        [[0.0], np.cumsum(0.5 * (hazard[1:] + hazard[:-1]) * (x[0] - x[1]) / rate)]))
    p = -np.diff(survival)
    p /= p.sum()
    mid = 0.5 * (x[1:] + x[:-1])
    mean = float(p @ mid)
    return mean, math.sqrt(float(p @ (mid - mean) ** 2))


def tail_noise(x: np.ndarray, mean_square: np.ndarray, beta: float) -> float:
    """K of E[A²] = c0 + K/x + 2βK²/x³ (the cubic term's first correction), deg³."""
    noise = 0.3
    w = 1.0 / np.maximum(mean_square, 1e-6)
    for _ in range(30):
        y = mean_square - 2.0 * beta * noise ** 2 / x ** 3
        design = np.column_stack([np.ones_like(x), 1.0 / x]) * w[:, None]
        noise = float(np.linalg.lstsq(design, y * w, rcond=None)[0][1])
    return max(noise, 1e-4)


def damping_slope(delta_e: np.ndarray, correlation: np.ndarray, hopf: float) -> float:
    """m (1/s per deg) from the wander power's correlation times τ = 1/(2 m x), 1-4 deg out."""
    x = hopf - delta_e
    keep = (x > 1.0) & (x < 4.0)
    return float(np.median(1.0 / (2.0 * correlation[keep] * x[keep]))) if keep.any() else 0.4


def correlation_time(trace: BinTrace) -> float:
    """1/e time of the autocorrelation of a bin's squared envelope, s (nan if too short)."""
    e = (trace.envelope / DEG) ** 2
    e = e - e.mean()
    if e.size < 50 or not np.any(e):
        return math.nan
    ac = np.correlate(e, e, 'full')[e.size - 1:]
    ac = ac / ac[0]
    k = int(np.argmax(ac < math.exp(-1.0)))
    if k < 1:
        return math.nan
    step = float(np.median(np.diff(trace.t)))
    return (k - 1 + (ac[k - 1] - math.exp(-1.0)) / (ac[k - 1] - ac[k])) * step


@dataclass(frozen=True)
class FixedSide:
    """What the fixed side's bins measure, whatever the Hopf: δe, E[A²] (deg, deg²) and the
    wander power's correlation time (s, nan where too short)."""

    delta_e: np.ndarray
    mean_square: np.ndarray
    correlation: np.ndarray

    @classmethod
    def of(cls, bins: Sequence[BinSummary]) -> FixedSide:
        return cls(np.array([b.delta_e / DEG for b in bins]),
                   np.array([(b.amplitude_rms / DEG) ** 2 for b in bins]),
                   np.array([correlation_time(b.trace) for b in bins]))


def predict(side: FixedSide, level: float, rate: float, hopf: float, fold: float,
            fold_amplitude: float) -> tuple[float, float]:
    """Offset (mean, SD, deg) predicted for a Hopf at ``hopf`` with this fold (deg)."""
    x_f, r_f = hopf - fold, fold_amplitude ** 2
    beta = 2.0 * x_f / r_f
    gamma = beta / (2.0 * r_f)
    x = hopf - side.delta_e
    fit = (x > 1.0) & (x < 20.0)
    noise = tail_noise(x[fit], side.mean_square[fit], beta)
    ok = np.isfinite(side.correlation)
    slope = damping_slope(side.delta_e[ok], side.correlation[ok], hopf)
    return escape_offset(noise, slope, beta, gamma, level, rate)


def evaluate(rig_path: Path, rate_mult: float, seed: int,
             cache: Path | None = None) -> dict[str, float]:
    rig = load_rig_config(rig_path)
    gt = plant_from_config(rig).ground_truth()
    hopf_t = next(p for p in gt.points if p.kind == BifurcationKind.HOPF_SUBCRITICAL)
    fold_t = next(p for p in gt.points if p.kind == BifurcationKind.CYCLIC_FOLD)
    res = analyze_sweep(record_columns(rig, rate_mult, seed, cache))  # type: ignore[arg-type]
    up = [e for e in res.bifurcations if e.type == BifurcationKind.HOPF_SUBCRITICAL
          and e.direction == 1]
    down = [e for e in res.bifurcations if e.type == BifurcationKind.CYCLIC_FOLD
            and e.direction == -1]
    if not up or not down:
        return {}
    jump, fold = up[0], down[0]
    j = jump.jump / DEG
    level = (0.5 * (jump.amplitude_before + jump.amplitude_after) / DEG) ** 2
    side = FixedSide.of([b for b in res.direction_bins(1) if b.delta_e / DEG < j - 0.25
                         and b.kind == 'fixed_point'])
    rate = rate_mult * PAPER_RATE / DEG
    truth = hopf_t.delta_e / DEG
    mean, sd = predict(side, level, rate, truth, fold_t.delta_e / DEG,
                       fold_t.amplitude / DEG)
    # From the record alone: δe_H = J + offset(δe_H), with the fold the record shows.
    hopf = j
    for _ in range(8):
        offset, _ = predict(side, level, rate, hopf, fold.delta_e / DEG,
                            fold.amplitude_before / DEG)
        hopf = 0.5 * hopf + 0.5 * (j + offset)
    return {'jump': j - truth, 'oracle_mean': -mean, 'oracle_sd': sd, 'record': hopf - truth}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rigs', nargs='+', type=Path, default=list(DEFAULT_RIGS))
    ap.add_argument('--seeds', nargs='+', type=int, default=list(range(1, 9)))
    ap.add_argument('--rates', nargs='+', type=float, default=[1.0, 2.0])
    ap.add_argument('--cache', type=Path, default=None,
                    help='keep the simulated records here (.npz, shared with '
                         'eval_sweep_accuracy.py)')
    args = ap.parse_args()
    print('rig                 rate  records  jump bias/spread  oracle predicted bias/SD  '
          'record-only corrected bias/spread')
    for rig_path in args.rigs:
        for rate in args.rates:
            rows = [r for r in (evaluate(rig_path, rate, s, args.cache) for s in args.seeds) if r]
            if not rows:
                continue
            jump = np.array([r['jump'] for r in rows])
            pred = np.array([r['oracle_mean'] for r in rows])
            sd = np.array([r['oracle_sd'] for r in rows])
            rec = np.array([r['record'] for r in rows])
            print(f'{rig_path.stem:19s} {rate:3g}x  {len(rows):7d}  '
                  f'{jump.mean():+.2f} / {jump.std(ddof=1):.2f}       '
                  f'{pred.mean():+.2f} / {sd.mean():.2f}               '
                  f'{rec.mean():+.2f} / {rec.std(ddof=1):.2f}', flush=True)


if __name__ == '__main__':
    main()
