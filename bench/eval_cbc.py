"""Bench: offline control-based continuation against the emulator plants' ground truth.

Runs ``simulate_cbc`` (tunnel turbulence, sensors, servo) on the Hawk twin over [-25, 0] deg
and on a Stuart-Landau plant, and prints the errors of every branch and special point against
the plant's exact bifurcation diagram, with the rig time used. Nothing is tuned to the answer:
the run sees the plant only through the rig interface.

    PYTHONPATH=. python bench/eval_cbc.py [--seeds 0 1] [--rigs hawk_1dof stuart_landau_sub]
        [--starts -2 -8 -19] [--tracking-error 6] [--set amplitude_start=0.8 ...]
        [--measure z_converged=1 ...] [--save DIR]

``--starts`` gives the cycle branches' starting deflections (deg; e.g. a prior sweep's Hopf
points or the model table's), instead of the equilibrium branch's eigenvalue crossings;
``--tracking-error`` overrides the rig's ``cbc.max_tracking_error_deg``; ``--set`` overrides a
field of ``ContinuationOptions`` and ``--measure`` one of ``MeasurementOptions`` (angles in
deg, as the bench prints them); ``--save`` writes each run's result (``CbcResult.to_dict``,
SI units) to ``DIR/RIG_seedN.json``, so that special point fits can be compared offline on
the same branches. Each found special point counts for the nearest true one of its kind.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from psr_ros.core.cbc.branch import ContinuationOptions
from psr_ros.core.cbc.run import CbcPlan, simulate_cbc
from psr_ros.core.cbc.solver import MeasurementOptions
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.rig.config import load_rig_config

DEG = math.pi / 180.0
RIGS = Path(__file__).resolve().parents[1] / 'config' / 'rigs'
RANGES = {'hawk_1dof': (-25.0, 0.0), 'stuart_landau_sub': (-20.0, -11.0),
          'stuart_landau_super': (-10.5, -4.0)}
TARGETS = {'hopf_supercritical': 0.15, 'hopf_subcritical': 0.1, 'cyclic_fold': 0.1}
OPEN_LOOP_BUDGET_MIN = 120.0  # two 60-minute open-loop sweeps
# Option fields in rad, given in deg on the command line.
ANGLE_OPTIONS = {'theta_step', 'max_delta_e_step', 'small_amplitude', 'amplitude_start',
                 'amplitude_min', 'amplitude_max'}
ANGLE_MEASUREMENTS = {'step_amplitude', 'tolerance', 'fd_amplitude', 'fd_delta_e',
                      'max_step_delta_e', 'settled_delta_e', 'probe_amplitude'}


def option_overrides(settings: list[str], options: type = ContinuationOptions,
                     angles: set[str] = ANGLE_OPTIONS, flag: str = '--set',
                     ) -> dict[str, float | int]:
    """``NAME=VALUE`` settings as keyword arguments of an options dataclass (angles to rad)."""
    fields = {f.name: f for f in dataclasses.fields(options) if f.name != 'delta_e_range'}
    out: dict[str, float | int] = {}
    for setting in settings:
        name, sep, text = setting.partition('=')
        if not sep or name not in fields:
            raise SystemExit(f'{flag} {setting!r}: expected NAME=VALUE with NAME one of '
                             f'{", ".join(fields)}')
        try:
            value = float(text)
        except ValueError:
            raise SystemExit(f'{flag} {setting!r}: {name} takes a number') from None
        out[name] = int(value) if fields[name].type in (int, 'int') else \
            value * DEG if name in angles else value
    return out


def _curve_distance(gt, p) -> float:
    """Distance of a point from the nearest ground-truth cycle curve in the (δe, A) plane, deg.

    Near a Hopf point or a fold the amplitude is steep or vertical in δe, so |ΔA| at the
    measured δe overstates a small δe error; this is the error normal to the curve.
    """
    grid = np.linspace(-30.0, 10.0, 8001) * DEG
    best = math.inf
    for name in ('small', 'large_stable', 'large_unstable'):
        a = gt.branch_amplitude(name, grid)
        ok = np.isfinite(a)
        if ok.any():
            d = np.hypot(grid[ok] - p.delta_e, a[ok] - p.amplitude).min()
            best = min(best, float(d))
    return best / DEG


def _cycle_errors(gt, points) -> list[tuple[float, float, float, str]]:
    """(δe deg, A deg, |ΔA| deg at that δe, branch) for each cycle point, nearest branch."""
    out = []
    for p in points:
        best = (math.inf, '')
        for name in ('small', 'large_stable', 'large_unstable'):
            try:
                a = float(gt.branch_amplitude(name, p.delta_e))
            except (KeyError, ValueError):
                continue
            if math.isfinite(a) and abs(a - p.amplitude) < best[0]:
                best = (abs(a - p.amplitude), name)
        out.append((p.delta_e / DEG, p.amplitude / DEG, best[0] / DEG, best[1]))
    return out


def _delta_e_error(gt, p) -> float:
    """δe of a cycle point minus the nearest true δe with the same amplitude, rad.

    The continuation holds A near a Hopf point and reports δe with its standard error, so
    this is the error its error bar is for.
    """
    best = math.nan
    for name in ('small', 'large_stable', 'large_unstable'):
        for at in gt.delta_e_at_amplitude(name, p.amplitude, -30.0 * DEG, 10.0 * DEG, 8001):
            if math.isnan(best) or abs(p.delta_e - at) < abs(best):
                best = p.delta_e - float(at)
    return float(best)


def match_special_points(truths, found) -> dict[int, object]:
    """The found point that stands for each true one (keyed by ``id``), if any.

    A found point belongs to the nearest true point of its kind (in δe); of several, a truth
    keeps the nearest. Matching each truth to its nearest found point instead counted one
    point for two truths: the small cycle's Hopf point as the large one's too, when the large
    cycle's branch was missing.
    """
    out: dict[int, object] = {}
    for s in found:
        owner = min((g for g in truths if g.kind == s.kind),
                    key=lambda g: abs(g.delta_e - s.delta_e), default=None)
        if owner is None:
            continue
        held = out.get(id(owner))
        if held is None or abs(s.delta_e - owner.delta_e) < abs(held.delta_e - owner.delta_e):
            out[id(owner)] = s
    return out


def evaluate(name: str, seed: int, starts: list[float] | None = None,
             tracking_error: float | None = None,
             options: dict[str, float | int] | None = None,
             save: Path | None = None,
             measurement: dict[str, float | int] | None = None) -> dict[str, float]:
    rig = load_rig_config(RIGS / f'{name}.yaml')
    if tracking_error is not None:
        assert rig.cbc is not None
        rig = dataclasses.replace(rig, cbc=dataclasses.replace(
            rig.cbc, max_tracking_error=tracking_error * DEG))
    lo, hi = RANGES[name]
    plan = CbcPlan(ContinuationOptions((lo * DEG, hi * DEG), **(options or {})),  # type: ignore[arg-type]
                   measurement=MeasurementOptions(**(measurement or {})),  # type: ignore[arg-type]
                   cycle_starts=None if starts is None else tuple(
                       s * DEG for s in starts if lo <= s <= hi))
    t0 = time.time()
    res = simulate_cbc(rig, plan, seed=seed)
    wall = time.time() - t0
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        (save / f'{name}_seed{seed}.json').write_text(json.dumps(res.to_dict()))
    gt = plant_from_config(rig).ground_truth()
    print(f'\n=== {name}, seed {seed}: rig time {res.rig_time / 60:.1f} min '
          f'(budget {OPEN_LOOP_BUDGET_MIN:.0f}), wall {wall:.0f} s, success {res.success}')
    print(f'controller: {res.controller}')
    for b, note in zip(res.branches, res.notes):
        print(f'  branch {b.kind}: {len(b.points)} points; {note}')
    eq = res.branches[0]
    de = np.array([p.delta_e for p in eq.points])
    th = np.array([p.theta for p in eq.points])
    inside = (de >= lo * DEG) & (de <= hi * DEG)
    err = np.abs(th - gt.trim(de))[inside] / DEG
    truth_stable = gt.fixed_point_stable(de[inside])
    est_stable = np.array([p.stable for p, k in zip(eq.points, inside) if k])
    unstable_n = int(np.sum(~truth_stable))
    print(f'  equilibria: {inside.sum()} points in range, {unstable_n} open-loop unstable; '
          f'|Δθ| max {err.max():.3f} deg, rms {np.sqrt(np.mean(err ** 2)):.3f} deg '
          f'(target 0.1); stability agrees at {np.mean(est_stable == truth_stable):.0%}')
    row: dict[str, float] = {'rig_min': res.rig_time / 60, 'eq_max': float(err.max())}
    z_points: list[float] = []
    for i, b in enumerate(res.branches):
        if b.kind != 'cycle' or not b.points:
            continue
        ce = _cycle_errors(gt, b.points)
        ok = [e <= max(0.03 * a, 0.1) for _, a, e, _ in ce]
        dist = [_curve_distance(gt, p) for p in b.points]
        z_points += [_delta_e_error(gt, p) / p.delta_e_stderr for p in b.points
                     if p.delta_e_stderr > 0]
        print(f'  cycle branch {i}: {len(ce)} points, |ΔA| at the measured δe within 3 % or '
              f'0.1 deg: {sum(ok)}/{len(ok)}; |ΔA| median {np.median([c[2] for c in ce]):.3f},'
              f' max {max(c[2] for c in ce):.3f} deg; distance to the true curve in (δe, A) '
              f'median {np.median(dist):.3f}, max {max(dist):.3f} deg')
        for (d, a, e, br), p, good, dd in zip(ce, b.points, ok, dist):
            truth = [s for s in gt.sets(p.delta_e) if s.branch == br]
            ts = truth[0].stable if truth else None
            print(f'      δe {d:7.2f}  A {a:5.2f}  |ΔA| {e:5.3f} {"ok " if good else "OUT"} '
                  f'dist {dd:5.3f} '
                  f'{br:15s} stable {p.stable!s:5} (truth {ts!s:5}) residual '
                  f'{p.residual / DEG:.3f}±{p.noise_level / DEG:.3f} deg')
    print('  special points (deg of δe):')
    truths = [g for g in gt.points if lo * DEG <= g.delta_e <= hi * DEG]
    matches = match_special_points(truths, res.special_points)
    for gp in truths:
        kind = gp.kind
        s = matches.get(id(gp))
        if s is None:
            print(f'    {kind:19s} truth {gp.delta_e / DEG:7.2f}: NOT FOUND')
            row[f'{kind}@{gp.delta_e / DEG:g}'] = math.nan
            continue
        e = (s.delta_e - gp.delta_e) / DEG
        target = TARGETS[kind]
        cc = '' if math.isnan(s.cross_check) else f', eigenvalue cross-check ' \
            f'{s.cross_check / DEG:.2f}'
        print(f'    {kind:19s} truth {gp.delta_e / DEG:7.2f}  found {s.delta_e / DEG:7.2f} ± '
              f'{s.delta_e_stderr / DEG:.2f}  error {e:+.2f} (target {target}) '
              f'{"MET" if abs(e) <= target else "NOT MET"}{cc}; amplitude '
              f'{s.amplitude / DEG:.2f} (truth {gp.amplitude / DEG:.2f}); {s.points_used} pts')
        row[f'{kind}@{gp.delta_e / DEG:g}'] = e
        row[f'z {kind}@{gp.delta_e / DEG:g}'] = e * DEG / s.delta_e_stderr
    row['points_z'] = z_points  # type: ignore[assignment]
    extra = [s for s in res.special_points if all(
        abs(s.delta_e - g.delta_e) > 0.5 * DEG or g.kind != s.kind for g in gt.points)]
    for s in extra:
        print(f'    spurious {s.kind} at {s.delta_e / DEG:.2f} ± {s.delta_e_stderr / DEG:.2f}')
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rigs', nargs='+', default=['hawk_1dof', 'stuart_landau_sub'])
    ap.add_argument('--seeds', nargs='+', type=int, default=[0])
    ap.add_argument('--starts', nargs='+', type=float, metavar='DEG',
                    help='cycle-branch starts, deg (default: eigenvalue crossings)')
    ap.add_argument('--tracking-error', type=float, metavar='DEG',
                    help='loss-of-lock limit, deg (default: the rig config)')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='override a ContinuationOptions field (angles in deg); repeatable')
    ap.add_argument('--measure', action='append', default=[], metavar='NAME=VALUE',
                    help='override a MeasurementOptions field (angles in deg); repeatable')
    ap.add_argument('--save', type=Path, metavar='DIR',
                    help='write each run\'s result to DIR/RIG_seedN.json')
    args = ap.parse_args()
    options = option_overrides(args.set)
    measurement = option_overrides(args.measure, MeasurementOptions, ANGLE_MEASUREMENTS,
                                   '--measure')
    rows = {}
    for name in args.rigs:
        for seed in args.seeds:
            rows[(name, seed)] = evaluate(name, seed, args.starts, args.tracking_error, options,
                                          args.save, measurement)
    print('\nsummary (errors in deg of δe; rig time in min, budget 120):')
    for (name, seed), row in rows.items():
        print(f'  {name} seed {seed}: ' + ', '.join(
            f'{k} {v:+.2f}' if 'hopf' in k or 'fold' in k else f'{k} {v:.2f}'
            for k, v in row.items() if not k.startswith('z ') and k != 'points_z'))
    if len(args.seeds) > 1:
        _seed_summary(rows)


def _seed_summary(rows: dict[tuple[str, int], dict[str, float]]) -> None:
    """Over the seeds: each special point's bias, spread and z-scores; the points' z."""
    print('\nover the seeds (deg of δe; z: error / its standard error):')
    for name in dict.fromkeys(n for n, _ in rows):
        runs = [row for (n, _), row in rows.items() if n == name]
        z = np.concatenate([np.asarray(r['points_z'], float) for r in runs])
        z = z[np.isfinite(z)]
        if z.size:
            print(f'  {name}: {z.size} cycle points, z SD {np.std(z):.2f}, '
                  f'|z| <= 2 for {np.mean(np.abs(z) <= 2):.0%}')
        keys = [k for k in runs[0] if '@' in k and not k.startswith('z ')]
        for key in keys:
            e = np.array([r[key] for r in runs])
            zk = np.array([r.get('z ' + key, math.nan) for r in runs])
            ok = np.isfinite(e)
            if not ok.any():
                print(f'    {key}: found 0/{e.size}')
                continue
            target = TARGETS[key.split('@')[0]]
            print(f'    {key}: found {ok.sum()}/{e.size}, bias {e[ok].mean():+.2f}, '
                  f'spread {e[ok].std():.2f}, z SD {np.std(zk[ok]):.2f}, '
                  f'within {target}: {np.mean(np.abs(e[ok]) <= target):.0%}')


if __name__ == '__main__':
    main()
