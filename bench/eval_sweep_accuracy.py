"""Accuracy and error-bar calibration of the sweep analysis, per plant, point and sweep rate.

For each rig (``--rigs``: the Hawk rig and the test plants of config/rigs/ by default), sweep
rate (multiples of the paper's 25 deg per 60 min) and seed, emulates a round trip
0 -> -25 -> 0 deg (``simulate_record``), runs ``analyze_sweep`` and compares every located
bifurcation with the ground truth of the rig's plant (``plant_from_config(rig)
.ground_truth()``): supercritical onsets in both directions, the subcritical Hopf on the
increasing leg, the cyclic fold on the decreasing leg. ``--pool K`` analyses K records of
consecutive seeds together (``analyze_sweep`` of several records), to measure how the error
falls with the number of records.

Per rig x rate x pool x point it prints: points found, bias and spread of the error (deg), the
median reported standard error, the root mean square of the z-scores (error / standard error,
about zero so that a bias counts; 1 when the error bars are calibrated), the coverage of the
reported 95 % interval, and the fraction within 3.3 standard errors (the demo's verdict).
With ``--markdown`` the table is printed as Markdown (the README carries it).

Run: python bench/eval_sweep_accuracy.py [--rigs PATH ...] [--seeds 1 ... 30] [--rates 1 2]
[--pool 1 2 4] [--cache DIR] [--markdown] [--bags BAG ...] (``--cache`` keeps the simulated
records as .npz, per rig name, so repeated runs only re-analyse; ``--bags`` analyses
recordings of the first rig, e.g. the live demo's ``demo_output/*/sweep_bag``, instead).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from psr_ros.core.bag.columns import read_columns  # noqa: E402
from psr_ros.core.emulation.plant_energy_radius import GroundTruth1Dof  # noqa: E402
from psr_ros.core.emulation.plant_family import plant_from_config  # noqa: E402
from psr_ros.core.emulation.sweep_simulation import (  # noqa: E402
    SweepProfile,
    simulate_record,
)
from psr_ros.core.rig.config import RigConfig, load_rig_config  # noqa: E402
from psr_ros.core.sweep.analysis import analyze_sweep  # noqa: E402
from psr_ros.core.sweep.results import SweepAnalysis  # noqa: E402

DEG = math.pi / 180.0
PAPER_RATE = 25.0 * DEG / 3600.0
COLUMNS = ('stamp', 'theta', 'q', 'delta_e', 'delta_e_cmd', 'status')
VERDICT_Z = 3.3  # the demo's verdict: the truth within 3.3 standard errors
SEARCH = 3.0  # deg: an event further than this from the truth is not a match


def expected_points(gt: GroundTruth1Dof) -> list[tuple[str, str, int, float]]:
    """(label, ground-truth kind, direction, δe deg) of every point a round trip must show.

    Derived from the ground truth alone: a supercritical Hopf in both directions, a
    subcritical Hopf on the increasing leg and a fold on the decreasing one. Labels carry the
    branch where a kind occurs twice.
    """
    out = []
    count = {k: sum(1 for p in gt.points if p.kind == k)
             for k in ('hopf_subcritical', 'cyclic_fold')}
    for p in gt.points:
        x = p.delta_e / DEG
        tag = f' {p.branch}' if count.get(p.kind, 0) > 1 else ''
        if p.kind == 'hopf_supercritical':
            for d in (-1, 1):
                out.append((f'sup_{p.branch} {d:+d}', p.kind, d, x))
        elif p.kind == 'hopf_subcritical':
            out.append((f'subcritical{tag} +1', p.kind, 1, x))
        elif p.kind == 'cyclic_fold':
            out.append((f'cyclic_fold{tag} -1', p.kind, -1, x))
    return out


def record_columns(rig: RigConfig, rate_mult: float, seed: int,
                   cache: Path | None) -> SimpleNamespace:
    """RigSample columns of one emulated round trip (from the cache if there)."""
    path = cache / f'{rig.name}_round_trip_{rate_mult:g}x_seed{seed}.npz' if cache else None
    if path is not None and path.exists():
        z = np.load(path)
        return SimpleNamespace(**{c: z[c] for c in COLUMNS})
    prof = SweepProfile.round_trip(0.0, -25.0 * DEG, rate_mult * PAPER_RATE)
    cols = simulate_record(prof, rig, seed=seed).columns()
    out = SimpleNamespace(**{c: np.asarray(getattr(cols, c)) for c in COLUMNS})
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **vars(out))
    return out


def errors(res: SweepAnalysis, points: list[tuple[str, str, int, float]],
           ) -> dict[str, tuple[float, float]]:
    """(signed error, standard error) in deg of the nearest located point per expected point.

    (nan, nan) if none lies within SEARCH of the truth.
    """
    out: dict[str, tuple[float, float]] = {}
    for label, kind, d, x in points:
        cand = [(e.delta_e / DEG - x, e.error.standard_error / DEG if e.error else math.nan)
                for e in res.bifurcations if e.type == kind and e.direction == d
                and abs(e.delta_e / DEG - x) <= SEARCH]
        out[label] = min(cand, key=lambda c: abs(c[0])) if cand else (math.nan, math.nan)
    return out


def summary(rows: list[tuple[float, float]]) -> dict[str, float]:
    """Bias, spread, median standard error, z-score SD, 95 % coverage and 3.3-SE pass rate."""
    v = np.array(rows, float).reshape(-1, 2)
    found = np.isfinite(v[:, 0])
    err, se = v[found, 0], v[found, 1]
    z = err / se
    ok = np.isfinite(z)
    return {'n': float(v.shape[0]), 'found': float(found.sum()),
            'bias': float(err.mean()) if err.size else math.nan,
            'sd': float(err.std(ddof=1)) if err.size > 1 else math.nan,
            'se': float(np.median(se[np.isfinite(se)])) if np.isfinite(se).any() else math.nan,
            'z_sd': float(np.sqrt(np.mean(z[ok] ** 2))) if ok.any() else math.nan,
            'cover95': float(np.mean(np.abs(z[ok]) <= 1.96)) if ok.any() else math.nan,
            'pass33': float(np.sum(np.abs(z[ok]) <= VERDICT_Z) / v.shape[0])}


def _rate(rate: float | str) -> str:
    return rate if isinstance(rate, str) else f'{rate:g}x'


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation; return 0."""
    root = Path(__file__).resolve().parents[1] / 'config' / 'rigs'
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rigs', type=Path, nargs='+',
                    default=[root / f for f in ('hawk_1dof.yaml', 'hawk_tanh_envelope.yaml',
                                                'stuart_landau_super.yaml',
                                                'stuart_landau_sub.yaml')],
                    help='rig YAMLs of 1-DOF rigs (default: the Hawk rig and the test plants)')
    ap.add_argument('--seeds', type=int, nargs='+', default=list(range(1, 31)))
    ap.add_argument('--rates', type=float, nargs='+', default=[1.0, 2.0],
                    help="multiples of the paper's rate (25 deg per 60 min)")
    ap.add_argument('--pool', type=int, nargs='+', default=[1],
                    help='records per analysis (consecutive seeds pooled)')
    ap.add_argument('--cache', type=Path, default=None)
    ap.add_argument('--markdown', action='store_true', help='print the table as Markdown')
    ap.add_argument('--bags', type=Path, nargs='+', default=None,
                    help='analyse these recordings (e.g. demo_output/*/sweep_bag) of the first '
                         'rig instead of emulated records')
    args = ap.parse_args(argv)
    header = ('rig', 'rate', 'records', 'point', 'found', 'bias', 'spread', 'median SE',
              'z RMS', '95 % cover', 'within 3.3 SE')
    lines = []
    passed: list[tuple[str, str, str, str]] = []
    for rig_path in args.rigs:
        rig = load_rig_config(rig_path)
        points = expected_points(plant_from_config(rig).ground_truth())
        print(f'rig {rig.name}: ' + ', '.join(f'{label} {x:.2f}' for label, _, _, x in points),
              file=sys.stderr, flush=True)
        for rate in (args.rates if args.bags is None else ['live']):
            for pool in args.pool:
                table: dict[str, list[tuple[float, float]]] = {label: [] for label, *_ in points}
                seeds = args.seeds if args.bags is None else list(range(len(args.bags)))
                groups = [seeds[i:i + pool] for i in range(0, len(seeds), pool)]
                verdicts = []
                for group in groups:
                    if len(group) < pool:
                        continue
                    recs = [record_columns(rig, rate, seed, args.cache) if args.bags is None
                            else read_columns(args.bags[seed]) for seed in group]
                    res = analyze_sweep(recs)  # type: ignore[arg-type]
                    found = errors(res, points)
                    for label, val in found.items():
                        table[label].append(val)
                    # The demo's verdict on this analysis: every point found, each within
                    # VERDICT_Z of its standard error.
                    verdicts.append(all(abs(e) <= VERDICT_Z * se for e, se in found.values()))
                for label, *_ in points:
                    s = summary(table[label])
                    lines.append((rig.name, _rate(rate), str(pool), label,
                                  f'{int(s["found"])}/{int(s["n"])}', f'{s["bias"]:+.3f}',
                                  f'{s["sd"]:.3f}', f'{s["se"]:.3f}', f'{s["z_sd"]:.2f}',
                                  f'{100 * s["cover95"]:.0f} %', f'{100 * s["pass33"]:.0f} %'))
                    print('  '.join(lines[-1]), file=sys.stderr, flush=True)
                passed.append((rig.name, _rate(rate), str(pool),
                               f'{sum(verdicts)}/{len(verdicts)}'))
                print('  verdict passes', passed[-1][-1], file=sys.stderr, flush=True)
    verdict_header = ('rig', 'rate', 'records', 'analyses passing the verdict')
    if args.markdown:
        print('| ' + ' | '.join(header) + ' |')
        print('|' + '---|' * len(header))
        for row in lines:
            print('| ' + ' | '.join(row) + ' |')
        print()
        print('| ' + ' | '.join(verdict_header) + ' |')
        print('|' + '---|' * len(verdict_header))
        for verdict in passed:
            print('| ' + ' | '.join(verdict) + ' |')
    else:
        widths = [max(len(h), *(len(r[i]) for r in lines)) for i, h in enumerate(header)]
        print('  '.join(h.ljust(w) for h, w in zip(header, widths)))
        for row in lines:
            print('  '.join(c.ljust(w) for c, w in zip(row, widths)))
        print('  '.join(verdict_header))
        for verdict in passed:
            print('  '.join(verdict))
    return 0


if __name__ == '__main__':
    sys.exit(main())
