"""`psr continue`: numerical continuation (bifurcation diagram) of a model in delta_e.

Writes DIR/continuation.json and DIR/continuation.png. Exit 0 when every branch was followed
to a natural end (a parameter bound or a Hopf point), 1 when the analysis failed or a branch
could not be finished (the files are still written, the message names the branch and why),
2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from psr_ros.cli.arguments import add_output_folder
from psr_ros.core.continuation.diagram import bifurcation_diagram
from psr_ros.core.continuation.problems import (
    ModelSetup,
    emulator_problem,
    estimator_problem,
    load_derivatives,
    psr2dof_problem,
)
from psr_ros.core.continuation.types import ContinuationOptions, ContinuationResult
from psr_ros.errors import AnalysisError, InputError

_MODELS = ('estimator', 'emulator', 'psr2dof')


def _none_if_nan(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def result_to_json(result: ContinuationResult, model: str) -> dict[str, Any]:
    """The JSON document of a continuation result (degrees, seconds).

    Args:
        result: The result.
        model: Model label.

    Returns:
        ``{"branches": [...], "special_points": [...], ...}`` as documented for the CLI.
    """
    branches = []
    for b in result.branches:
        points = []
        for i in range(b.parameter.size):
            pt: dict[str, Any] = {
                'delta_e_deg': math.degrees(b.parameter[i]),
                'theta_deg': math.degrees(b.theta[i]),
                'amplitude_deg': math.degrees(b.amplitude[i]),
                'stable': bool(b.stable[i]),
            }
            if b.kind == 'cycle':
                pt['theta_max_deg'] = math.degrees(b.theta_max[i])
                pt['theta_min_deg'] = math.degrees(b.theta_min[i])
                pt['period_s'] = float(b.period[i])
            points.append(pt)
        branches.append({'kind': b.kind, 'success': b.success, 'status': b.status,
                         'message': b.message, 'points': points})
    specials = [{
        'type': s.type,
        'delta_e_deg': math.degrees(s.parameter),
        'theta_deg': math.degrees(s.theta),
        'amplitude_deg': math.degrees(s.amplitude),
        'branch': s.branch,
        'lyapunov_coefficient': _none_if_nan(s.lyapunov_coefficient),
        'frequency_rad_s': _none_if_nan(s.frequency),
        'smooth': s.smooth,
        'criticality_from': s.criticality_from,
        'note': s.message,
    } for s in result.special_points]
    return {'model': model, 'success': result.success, 'message': result.message,
            'elapsed_s': result.elapsed, 'branches': branches, 'special_points': specials}


def _load_overlay(folder: Path) -> list[dict[str, Any]]:
    path = folder / 'bifurcation.json'
    try:
        data = json.loads(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise InputError(f'--overlay: cannot read {path} ({exc.strerror}); fix: give the '
                         'output folder of the sweep analysis') from exc
    except json.JSONDecodeError as exc:
        raise InputError(f'--overlay: {path} is not valid JSON ({exc})') from exc
    points = data.get('points') if isinstance(data, dict) else None
    if not isinstance(points, list):
        raise InputError(f'--overlay: {path} has no "points" list')
    good = [p for p in points if isinstance(p, dict)
            and isinstance(p.get('delta_e_deg'), (int, float))
            and isinstance(p.get('theta_deg'), (int, float))]
    return good


def _setup(args: argparse.Namespace) -> tuple[ModelSetup, str]:
    if args.model == 'estimator':
        if args.table is None:
            raise InputError('--model estimator needs --table FILE (e.g. '
                             'config/models/hawk_table1.yaml)')
        from psr_ros.core.limit_cycle.table import load_table

        table = load_table(args.table)
        return estimator_problem(table), f'estimator:{args.table}'
    if args.rig is None:
        raise InputError(f'--model {args.model} needs --rig FILE (a config/rigs/*.yaml)')
    from psr_ros.core.rig.config import load_rig_config

    cfg = load_rig_config(args.rig)
    if args.model == 'emulator':
        from psr_ros.core.emulation.plant_energy_radius import Plant1Dof

        return emulator_problem(Plant1Dof.from_config(cfg)), f'emulator:{args.rig}'
    from psr_ros.core.derivatives.psr2dof import Psr2DofError, Psr2DofModel

    aero = load_derivatives(args.derivatives) if args.derivatives is not None else None
    try:
        model = Psr2DofModel.from_config(cfg, aero=aero)
    except Psr2DofError as exc:
        raise InputError(f'--rig/--derivatives: {exc}') from exc
    return psr2dof_problem(model, (cfg.servo.min, cfg.servo.max)), f'psr2dof:{args.rig}'


def handle(args: argparse.Namespace) -> int:
    """Run the continuation and write the JSON and the figure."""
    if args.param != 'delta_e':
        raise InputError(f'--param {args.param}: only delta_e can be continued')
    overlay = _load_overlay(args.overlay) if args.overlay is not None else None
    setup, label = _setup(args)
    lo, hi = setup.problem.param_bounds
    p_from, p_to = math.radians(args.from_deg), math.radians(args.to_deg)
    for name, v in (('--from', p_from), ('--to', p_to)):
        if not lo - 1e-12 <= v <= hi + 1e-12:
            raise InputError(f'{name} {math.degrees(v):g} deg is outside the model range '
                             f'[{math.degrees(lo):g}, {math.degrees(hi):g}] deg')
    if p_from == p_to:
        raise InputError('--from and --to must differ')
    p_from = min(max(p_from, lo), hi)
    p_to = min(max(p_to, lo), hi)
    options = ContinuationOptions(max_steps=args.max_steps)
    result = bifurcation_diagram(setup.problem, setup.equilibrium_guess(p_from), p_from,
                                 (p_from, p_to), options)
    if not result.branches:
        raise AnalysisError(result.message)
    args.out.mkdir(parents=True, exist_ok=True)
    doc = result_to_json(result, label)
    (args.out / 'continuation.json').write_text(json.dumps(doc, indent=1) + '\n',
                                                encoding='utf-8')
    from psr_ros.figures.continuation import save_continuation_figure

    save_continuation_figure(result, args.out / 'continuation.png', overlay,
                             title=setup.description)
    n_sp = len(result.special_points)
    if not result.success:
        print(f'psr continue: wrote {args.out} with unfinished branches: {result.message}',
              file=sys.stderr)
        return 1
    print(f'psr continue: {len(result.branches)} branches, {n_sp} special points in '
          f'{result.elapsed:.2f} s -> {args.out}')
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `psr continue`."""
    parser = subparsers.add_parser(
        'continue', help='bifurcation diagram of a model by numerical continuation in δe',
        description='Pseudo-arclength continuation of the equilibria and periodic orbits of '
                    'a model in the tailplane angle: stability, Hopf points (super/'
                    'subcritical), folds, cyclic folds, period doublings. Writes '
                    'DIR/continuation.json and DIR/continuation.png.')
    parser.add_argument('--model', choices=_MODELS, required=True,
                        help='estimator (tanh-envelope table), emulator (1-DOF plant) or '
                             'psr2dof (2-DOF rig)')
    parser.add_argument('--table', type=Path, help='limit-cycle table YAML (estimator)')
    parser.add_argument('--rig', type=Path, help='rig YAML (emulator, psr2dof)')
    parser.add_argument('--derivatives', type=Path,
                        help='identified derivatives JSON {"parameters": {"CLa": {"value": '
                             '...}}} (psr2dof)')
    parser.add_argument('--param', default='delta_e', help='continuation parameter (delta_e)')
    parser.add_argument('--from', dest='from_deg', type=float, required=True, metavar='DEG',
                        help='start of the δe range, deg')
    parser.add_argument('--to', dest='to_deg', type=float, required=True, metavar='DEG',
                        help='end of the δe range, deg')
    add_output_folder(parser)
    parser.add_argument('--overlay', type=Path, default=None, metavar='DIR',
                        help='sweep-analysis folder with bifurcation.json (grey points)')
    parser.add_argument('--max-steps', type=int, default=500,
                        help='continuation steps per branch and direction')
    parser.set_defaults(handler=handle)
