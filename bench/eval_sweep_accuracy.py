"""Accuracy of the sweep analysis against the emulator's ground truth, over seeds and rates.

For each sweep rate (multiples of the paper's 25 deg per 60 min) and seed, emulates a round
trip 0 -> -25 -> 0 deg of a 1-DOF rig (``simulate_record``; the Hawk rig unless ``--rig``
names another, e.g. a test plant of config/rigs/), runs ``analyze_sweep`` and compares the
located bifurcations with the ground truth of the rig's plant (``plant_from_config(rig)
.ground_truth()``): supercritical onsets in both directions (tolerance 0.5 deg), the
subcritical Hopf on the increasing leg and the cyclic fold on the decreasing leg (0.3 deg) and
the hysteresis edges (0.3 deg). A point that is not found counts as a miss. Prints per-point
errors and the pass fraction per point type.

Run: python bench/eval_sweep_accuracy.py [--rig PATH] [--seeds 1 2 3] [--rates 1 2]
[--cache DIR] (``--cache`` keeps the simulated records as .npz, per rig name, so repeated runs
only re-analyse).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from psr_ros.core.plant_1dof import GroundTruth1Dof  # noqa: E402
from psr_ros.core.plant_family import plant_from_config  # noqa: E402
from psr_ros.core.rig_config import RigConfig, load_rig_config  # noqa: E402
from psr_ros.core.sweep_analysis import SweepAnalysis, analyze_sweep  # noqa: E402
from psr_ros.core.sweep_simulation import (  # noqa: E402
    SweepProfile,
    default_rig,
    simulate_record,
)

DEG = math.pi / 180.0
PAPER_RATE = 25.0 * DEG / 3600.0
COLUMNS = ('stamp', 'theta', 'q', 'delta_e', 'delta_e_cmd', 'status')
JSON_TYPE = {'supercritical_hopf': 'hopf_supercritical', 'subcritical_hopf': 'hopf_subcritical',
             'cyclic_fold': 'cyclic_fold'}
TOL = {'supercritical_hopf': 0.5, 'subcritical_hopf': 0.3, 'cyclic_fold': 0.3,
       'hysteresis': 0.3}
SEARCH = 3.0  # deg: an event further than this from the truth is not a match


def expected_points(gt: GroundTruth1Dof) -> list[tuple[str, str, int, float]]:
    """(label, ground-truth kind, direction, δe deg) of every point a round trip must show.

    Derived from the ground truth alone: a supercritical Hopf in both directions, a
    subcritical Hopf on the increasing leg and a fold on the decreasing one, each of these two
    also an edge of a hysteresis band. Labels carry the branch where a kind occurs twice.
    """
    out = []
    count = {k: sum(1 for p in gt.points if p.kind == k)
             for k in ('subcritical_hopf', 'cyclic_fold')}
    for p in gt.points:
        x = p.delta_e / DEG
        tag = f' {p.branch}' if count.get(p.kind, 0) > 1 else ''
        if p.kind == 'supercritical_hopf':
            for d in (-1, 1):
                out.append((f'sup_{p.branch} {d:+d}', p.kind, d, x))
        elif p.kind == 'subcritical_hopf':
            out.append((f'subcritical{tag} +1', p.kind, 1, x))
            out.append((f'hyst_high{tag}', 'hysteresis', 0, x))
        elif p.kind == 'cyclic_fold':
            out.append((f'cyclic_fold{tag} -1', p.kind, -1, x))
            out.append((f'hyst_low{tag}', 'hysteresis', 0, x))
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
           ) -> dict[str, float]:
    """Signed error (deg) of the nearest recovered point per expected point, nan if none."""
    out: dict[str, float] = {}
    for label, kind, d, x in points:
        if kind == 'hysteresis':
            edges = [(h.delta_e_high if label.startswith('hyst_high') else h.delta_e_low) / DEG
                     for h in res.hysteresis]
        else:
            edges = [e.delta_e / DEG for e in res.bifurcations
                     if e.type == JSON_TYPE[kind] and e.direction == d]
        cand = [v - x for v in edges if abs(v - x) <= SEARCH]
        out[label] = min(cand, key=abs) if cand else math.nan
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation; return 0."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rig', type=Path, default=None,
                    help='rig YAML of a 1-DOF rig (default: config/rigs/hawk_1dof.yaml)')
    ap.add_argument('--seeds', type=int, nargs='+', default=list(range(1, 11)))
    ap.add_argument('--rates', type=float, nargs='+', default=[1.0, 2.0],
                    help="multiples of the paper's rate (25 deg per 60 min)")
    ap.add_argument('--cache', type=Path, default=None)
    args = ap.parse_args(argv)
    rig = load_rig_config(args.rig) if args.rig is not None else default_rig()
    points = expected_points(plant_from_config(rig).ground_truth())
    print(f'rig {rig.name}: ' + ', '.join(f'{label} {x:.2f}' for label, _, _, x in points),
          flush=True)
    kinds = {label: kind for label, kind, _, _ in points}
    for rate in args.rates:
        print(f'== rate {rate:g}x ({rate * 25.0 / 3600.0:.5f} deg/s)', flush=True)
        print('seed  t_an  ' + ' '.join(f'{label:>15}' for label, *_ in points))
        table: dict[str, list[float]] = {label: [] for label, *_ in points}
        for seed in args.seeds:
            cols = record_columns(rig, rate, seed, args.cache)
            t0 = time.perf_counter()
            res = analyze_sweep(cols)  # type: ignore[arg-type]
            t_an = time.perf_counter() - t0
            err = errors(res, points)
            cells = []
            for label, *_ in points:
                e = err[label]
                table[label].append(e)
                mark = ' ' if math.isfinite(e) and abs(e) <= TOL[kinds[label]] else '*'
                cells.append(f'{e:+14.2f}{mark}' if math.isfinite(e) else f'{"miss":>14}*')
            print(f'{seed:4d} {t_an:5.1f}  ' + ' '.join(cells), flush=True)
        print('pass fraction (|error| <= tol; * = fail):')
        for label, *_ in points:
            v = np.array(table[label])
            ok = np.isfinite(v) & (np.abs(np.nan_to_num(v, nan=99.0)) <= TOL[kinds[label]])
            fin = v[np.isfinite(v)]
            rms = float(np.sqrt(np.mean(fin ** 2))) if fin.size else math.nan
            print(f'  {label:<16} tol {TOL[kinds[label]]:.1f} deg  {int(ok.sum()):2d}/{v.size}'
                  f'  rms {rms:5.2f}  max {np.max(np.abs(fin)) if fin.size else math.nan:5.2f}'
                  f'  missing {int(np.count_nonzero(~np.isfinite(v)))}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
