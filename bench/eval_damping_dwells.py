"""Damping dwells against a passive sweep: tunnel time vs onset error on the emulated Hawk rig.

For each seed, emulates one damping-dwell plan (``SweepProfile.damping_dwells``: levels on the
fixed-point side of both supercritical onsets, the rig config's doublets) and one passive
one-way sweep 0 -> -25 deg at the paper's rate (25 deg per 60 min), runs ``analyze_dwells``
and ``analyze_sweep`` and compares the onsets with ``Plant1Dof.ground_truth()``. Prints, per
method and onset: tunnel time, bias, spread, RMS error, the fraction within 0.1 deg, and the
calibration of the standard error (z = error / SE: its mean and standard deviation, and how
often the 95 % interval covers the truth). For the dwells also zF = σ̂(δe_true) / se σ̂(δe_true),
the statistic the Fieller interval inverts: the delta-method z of a ratio shrinks when the zero
is extrapolated far (its SE is taken there), zF does not, so zF tests the per-level errors and
the σ(δe) model, and z the quoted standard error. A per-level table compares the measured
decay rate with the plant's σ0 = D(0)/2 and the jackknife errors with the spread over seeds.

Run: python bench/eval_damping_dwells.py [--seeds 30] [--doublets 25] [--model linear]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from psr_ros.core.emulation.plant_energy_radius import Plant1Dof  # noqa: E402
from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record  # noqa: E402
from psr_ros.core.rig.config import load_rig_config  # noqa: E402
from psr_ros.core.sweep.analysis import analyze_sweep  # noqa: E402
from psr_ros.core.sweep.damping_dwells import DwellOptions, analyze_dwells  # noqa: E402

DEG = math.pi / 180.0
PAPER_RATE = 25.0 * DEG / 3600.0
RIG = Path(__file__).resolve().parents[1] / 'config' / 'rigs' / 'hawk_1dof.yaml'
GOAL = 0.1  # deg
# Levels on the fixed-point side, 0.5-1.25 deg from each onset. Nearer, σ0 < 0.24 1/s: the
# responses outlast the 8 s spacing and the turbulence's share of the decay rate (~2γN, 0.15-0.25
# 1/s) exceeds σ0 itself. Further, σ0(δe) bends towards its peak at -5 deg: with exact σ0 a line
# through these levels misses the onset by 0.08 deg, a parabola through levels 1-2 deg away by
# 0.2; and levels 1-2 deg away measured no better (try --small/--large).
SMALL_LEVELS = (-3.0, -3.25, -3.5, -3.75)
LARGE_LEVELS = (-6.25, -6.5, -6.75, -7.0)


def summary(errors: list[float], ses: list[float], lows: list[float],
            highs: list[float], zf: list[float], truth: float) -> dict[str, float]:
    """Bias, spread, RMS, within-goal fraction and SE calibration of located onsets (deg)."""
    e = np.array(errors, float)
    f = np.array(zf, float)
    f = f[np.isfinite(f)]
    s = np.array(ses, float)
    ok = np.isfinite(e)
    z = e[ok & np.isfinite(s) & (s > 0)] / s[ok & np.isfinite(s) & (s > 0)]
    lo, hi = np.array(lows, float)[ok], np.array(highs, float)[ok]
    return {
        'found': float(ok.sum()), 'n': float(e.size),
        'bias': float(np.mean(e[ok])) if ok.any() else math.nan,
        'sd': float(np.std(e[ok], ddof=1)) if ok.sum() > 1 else math.nan,
        'rms': float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else math.nan,
        'median': float(np.median(np.abs(e[ok]))) if ok.any() else math.nan,
        'within': float(np.mean(np.abs(e[ok]) <= GOAL)) if ok.any() else math.nan,
        'se': float(np.median(s[ok])) if ok.any() else math.nan,
        'z_mean': float(np.mean(z)) if z.size else math.nan,
        'z_sd': float(np.std(z, ddof=1)) if z.size > 1 else math.nan,
        'cover': float(np.mean((lo <= truth) & (truth <= hi))) if ok.any() else math.nan,
        'zf_mean': float(np.mean(f)) if f.size else math.nan,
        'zf_sd': float(np.std(f, ddof=1)) if f.size > 1 else math.nan,
    }


def print_row(method: str, minutes: float, onset: str, r: dict[str, float]) -> None:
    zf = (f' {r["zf_mean"]:+6.2f} {r["zf_sd"]:5.2f}' if math.isfinite(r['zf_mean'])
          else f' {"-":>6} {"-":>5}')
    print(f'{method:<26} {minutes:6.1f} {onset:>6} {int(r["found"]):3d}/{int(r["n"]):<3d}'
          f' {r["bias"]:+7.3f} {r["sd"]:6.3f} {r["rms"]:6.3f} {r["median"]:6.3f}'
          f' {r["within"]:6.2f} {r["se"]:7.3f} {r["z_mean"]:+6.2f} {r["z_sd"]:5.2f}'
          f' {r["cover"]:6.2f}{zf}', flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation; return 0."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=30)
    ap.add_argument('--first-seed', type=int, default=1)
    ap.add_argument('--doublets', type=int, nargs='+', default=None,
                    help='doublets per level (default: the rig config)')
    ap.add_argument('--amplitude', type=float, default=None, help='doublet amplitude, deg')
    ap.add_argument('--spacing', type=float, default=None, help='free response, s')
    ap.add_argument('--model', choices=('linear', 'landau'), default='landau')
    ap.add_argument('--hopf-model', choices=('auto', 'linear', 'quadratic'), default='auto')
    ap.add_argument('--small', type=float, nargs='+', default=SMALL_LEVELS, metavar='DEG')
    ap.add_argument('--large', type=float, nargs='+', default=LARGE_LEVELS, metavar='DEG')
    ap.add_argument('--no-passive', action='store_true', help='skip the passive baseline')
    args = ap.parse_args(argv)

    rig = load_rig_config(RIG)
    assert rig.damping_dwells is not None, 'the rig config has no damping_dwells section'
    plant = Plant1Dof.from_config(rig)
    truth = {p.branch: p.delta_e / DEG for p in plant.ground_truth().points
             if p.kind == 'hopf_supercritical'}
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    levels = [x * DEG for x in (*args.small, *args.large)]
    opts = DwellOptions(model=args.model, hopf_model=args.hopf_model)
    base = rig.damping_dwells
    if args.amplitude is not None:
        base = replace(base, amplitude=args.amplitude * DEG)
    if args.spacing is not None:
        base = replace(base, spacing=args.spacing)

    print(f'truth: small onset {truth["small"]:.2f} deg, large onset {truth["large"]:.2f} deg; '
          f'{len(seeds)} seeds; doublets {math.degrees(base.amplitude):g} deg, half-period '
          f'{base.half_period:g} s, spacing {base.spacing:g} s; model {args.model}')
    head = (f'{"method":<26} {"min":>6} {"onset":>6} {"found":>7} {"bias":>7} {"sd":>6} '
            f'{"rms":>6} {"med|e|":>6} {"<0.1":>6} {"SE":>7} {"z_mean":>6} {"z_sd":>5} '
            f'{"cover":>6} {"zF_mn":>6} {"zF_sd":>5}')
    rows: list[tuple[str, float, str, dict[str, float]]] = []
    per_level: dict[int, dict[float, list[tuple[float, float]]]] = {}
    for count in args.doublets or [base.doublets_per_dwell]:
        spec = replace(base, doublets_per_dwell=count)
        profile = SweepProfile.damping_dwells(levels, spec, rate=0.25 * DEG)
        found: dict[str, tuple[list[float], ...]] = {b: ([], [], [], [], []) for b in truth}
        per_level[count] = {}
        t0 = time.perf_counter()
        for seed in seeds:
            analysis = analyze_dwells(simulate_record(profile, rig, seed=seed).columns(), opts)
            for d in analysis.dwells:
                per_level[count].setdefault(round(d.level / DEG, 3), []).append(
                    (d.sigma, d.sigma_se))
            for branch, x in truth.items():
                near = [h for h in analysis.onsets if h.success
                        and abs(h.delta_e / DEG - x) < 3.0]
                cols = found[branch]
                if near:
                    h = min(near, key=lambda h: abs(h.delta_e / DEG - x))
                    cols[0].append(h.delta_e / DEG - x)
                    cols[1].append(h.delta_e_se / DEG)
                    cols[2].append(h.interval[0] / DEG)
                    cols[3].append(h.interval[1] / DEG)
                    at = np.array(x * DEG)
                    cols[4].append(float(h.sigma(at) / h.sigma_se(at)))
                else:
                    for c in cols:
                        c.append(math.nan)
        name = f'dwells {len(levels)} x {count} doublets'
        for branch, x in truth.items():
            rows.append((name, profile.duration / 60.0, branch,
                         summary(*found[branch], truth=x)))
        print(f'  ({name}: {time.perf_counter() - t0:.0f} s wall for {len(seeds)} seeds)',
              flush=True)

    if not args.no_passive:
        profile = SweepProfile.one_way(0.0, -25.0 * DEG, PAPER_RATE)
        found = {b: ([], [], [], [], []) for b in truth}
        for seed in seeds:
            res = analyze_sweep(simulate_record(profile, rig, seed=seed).columns())
            for branch, x in truth.items():
                near = [e for e in res.bifurcations if e.type == 'hopf_supercritical'
                        and abs(e.delta_e / DEG - x) < 3.0]
                cols = found[branch]
                if near:
                    e = min(near, key=lambda e: abs(e.delta_e / DEG - x))
                    se = e.fit.delta_e_se / DEG if e.fit is not None else math.nan
                    cols[0].append(e.delta_e / DEG - x)
                    cols[1].append(se)
                    cols[2].append(e.delta_e / DEG - 1.96 * se)
                    cols[3].append(e.delta_e / DEG + 1.96 * se)
                    cols[4].append(math.nan)
                else:
                    for c in cols:
                        c.append(math.nan)
        for branch, x in truth.items():
            rows.append(('passive one-way sweep', profile.duration / 60.0, branch,
                         summary(*found[branch], truth=x)))

    print('\nonset error, deg (error = located - truth; med|e|: median |error|; SE: median '
          'standard error; z = error / SE; cover: 95 % interval holds the truth; zF: see the '
          'module docstring)')
    print(head)
    for row in rows:
        print_row(*row)

    print('\nper level: plant sigma0 = D(0)/2 against the measured decay rate (1/s)')
    print(f'{"doublets":>8} {"level":>7} {"sigma0":>7} {"mean":>7} {"sd":>6} {"SE":>6} '
          f'{"sd/SE":>6}')
    for count, table in per_level.items():
        for level, values in sorted(table.items()):
            v = np.array(values)
            s0 = plant.invariant_sets(level * DEG)[0].rate
            print(f'{count:8d} {level:7.2f} {s0:7.3f} {v[:, 0].mean():7.3f} '
                  f'{v[:, 0].std(ddof=1):6.3f} {np.median(v[:, 1]):6.3f} '
                  f'{v[:, 0].std(ddof=1) / np.median(v[:, 1]):6.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
