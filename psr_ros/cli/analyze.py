"""`psr analyze ...`: experimental bifurcation analysis of recorded sweeps and dwells.

``psr analyze sweep BAG [BAG ...] --out DIR`` writes ``DIR/bifurcation.json`` (orbit-diagram
points, located bifurcations, hysteresis bands; degrees) and ``DIR/bifurcation.png`` (both
sweep directions overlaid). ``psr analyze phase BAG --delta-e DEG --out DIR`` draws the
phase-plane density and time history at one deflection into ``DIR/phase_<DEG>deg.png``.
``psr analyze dwells BAG [BAG ...]
--out DIR`` writes ``DIR/damping.json`` (per-level decay rates and the Hopf onsets where they
extrapolate to zero; degrees) and ``DIR/damping.png``. Bags are read with
``bag_columns.read_columns``; everything is computed by ``psr_ros.core.sweep.analysis``,
``psr_ros.core.sweep.phase_plane`` or ``psr_ros.core.sweep.damping_dwells`` and rendered from
its result.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from psr_ros.cli.arguments import (
    add_output_folder,
    add_progress_arguments,
    finite_float,
    show_progress,
)
from psr_ros.errors import InputError

if TYPE_CHECKING:  # the core loads only when a command runs: `psr --help` stays fast
    from psr_ros.core.sweep.options import SweepAnalysisOptions

__all__ = ['handle_dwells', 'handle_phase', 'handle_sweep', 'phase_file_name', 'register']


def _options(args: argparse.Namespace) -> SweepAnalysisOptions:
    from psr_ros.core.sweep.options import SweepAnalysisOptions

    options = SweepAnalysisOptions()
    if args.q_tol is not None:
        options = replace(options, q_tol=math.radians(args.q_tol))
    if args.bin is not None:
        options = replace(options, bin_width=math.radians(args.bin))
    return options


def _write(out: Path, stem: str, analysis: Any, figure: Callable[[Any], Any]) -> None:
    """DIR/<stem>.json from the result's to_dict() and DIR/<stem>.png from its figure."""
    from psr_ros.figures.sweep import save

    out.mkdir(parents=True, exist_ok=True)
    (out / f'{stem}.json').write_text(json.dumps(analysis.to_dict(), indent=1) + '\n',
                                      encoding='utf-8')
    save(figure(analysis), out / f'{stem}.png')


def handle_sweep(args: argparse.Namespace) -> int:
    from psr_ros.core.bag.columns import read_columns
    from psr_ros.core.sweep.analysis import analyze_sweep
    from psr_ros.figures.sweep import bifurcation_figure

    opts = _options(args)
    out: Path = args.out
    records = [read_columns(b, args.topic) for b in args.bags]
    analysis = analyze_sweep(records, opts, progress=show_progress(args),
                             sources=[str(b) for b in args.bags])
    _write(out, 'bifurcation', analysis, bifurcation_figure)
    for e in analysis.bifurcations:
        se = e.error.standard_error if e.error is not None else math.nan
        spread = ''
        if math.isfinite(se) and e.error is not None:
            low, high = (math.degrees(v) for v in e.error.ci95)
            spread = f' ± {math.degrees(se):.2f} (95 % {low:.2f} .. {high:.2f})'
        pooled = f'  from {e.n_records} records' if e.n_records > 1 else ''
        print(f'  {e.type:<19} direction {e.direction:+d}  delta_e {math.degrees(e.delta_e):7.2f}'
              f'{spread} deg  theta {math.degrees(e.theta):6.2f} deg{pooled}')
    for h in analysis.hysteresis:
        print(f'  hysteresis {math.degrees(h.delta_e_low):.2f} .. '
              f'{math.degrees(h.delta_e_high):.2f} deg')
    print(f'psr analyze sweep: {len(analysis.points)} points -> {out / "bifurcation.json"}, '
          f'{out / "bifurcation.png"}')
    return 0


def handle_dwells(args: argparse.Namespace) -> int:
    from psr_ros.core.bag.columns import read_columns
    from psr_ros.core.sweep.damping_dwells import DwellOptions, analyze_dwells
    from psr_ros.figures.damping import damping_figure

    if args.window is not None and not args.window > 0:
        raise InputError(f'--window must be > 0 s, got {args.window:g}')
    if args.max_gap is not None and not args.max_gap > 0:
        raise InputError(f'--max-gap must be > 0 deg, got {args.max_gap:g}')
    opts = DwellOptions(model=args.model, hopf_model=args.hopf_model, window=args.window)
    if args.max_gap is not None:
        opts = replace(opts, max_gap=math.radians(args.max_gap))
    out: Path = args.out
    records = [read_columns(b, args.topic) for b in args.bags]
    analysis = analyze_dwells(records, opts, sources=[str(b) for b in args.bags])
    _write(out, 'damping', analysis, damping_figure)
    for d in analysis.dwells:
        print(f'  dwell {math.degrees(d.delta_e):7.2f} deg  sigma {d.sigma:6.3f} ± '
              f'{d.sigma_se:.3f} 1/s  omega {d.omega:5.2f} rad/s  ({d.n_doublets} doublets)')
    for h in analysis.onsets:
        if h.success:
            lo, hi = (f'{math.degrees(v):.2f}' for v in h.interval)
            print(f'  onset {math.degrees(h.delta_e):7.2f} ± {math.degrees(h.delta_e_se):.2f} '
                  f'deg  (95 % [{lo}, {hi}], {h.model} fit of {len(h.levels)} levels)')
        else:
            print(f'  no onset from levels {", ".join(f"{math.degrees(v):.2f}" for v in h.levels)}'
                  f' deg: {h.message}')
    print(f'psr analyze dwells: {len(analysis.dwells)} levels, {len(analysis.onsets)} onsets -> '
          f'{out / "damping.json"}, {out / "damping.png"}')
    return 0


def handle_phase(args: argparse.Namespace) -> int:
    from psr_ros.core.bag.columns import read_columns
    from psr_ros.core.sweep.phase_plane import phase_portrait
    from psr_ros.figures.sweep import phase_figure, save

    if not args.width > 0:
        raise InputError(f'--width must be > 0 deg, got {args.width:g}')
    cols = read_columns(args.bag, args.topic)
    portrait = phase_portrait(cols, math.radians(args.delta_e), math.radians(args.width))
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / phase_file_name(args.delta_e)
    save(phase_figure(portrait), path)
    print(f'psr analyze phase: {portrait.duration:.0f} s at delta_e = {args.delta_e:g} deg -> '
          f'{path}')
    return 0


def phase_file_name(delta_e_deg: float) -> str:
    """The phase figure's name in the output folder: one file per deflection."""
    return f'phase_{delta_e_deg:g}deg.png'


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``analyze`` group to the ``psr`` parser."""
    parser = subparsers.add_parser(
        'analyze', help='experimental bifurcation analysis of recorded sweeps and dwells',
        description='Orbit diagrams, bifurcation points and phase planes from RigSample bags '
                    '(Davidson, Lowenberg & di Bernardo 2003, Sec. IV), and Hopf onsets from '
                    'damping dwells. Angles in degrees.')
    group = parser.add_subparsers(dest='analyze_command', metavar='SUBCOMMAND', required=True)
    sweep = group.add_parser(
        'sweep', help='orbit diagram and bifurcations of quasi-static sweeps',
        description='Analyse one or more sweep bags (e.g. the decreasing and the increasing '
                    'run, or one round trip): writes DIR/bifurcation.json and '
                    'DIR/bifurcation.png.')
    sweep.add_argument('bags', nargs='+', type=Path, metavar='BAG', help='sweep bag(s)')
    add_output_folder(sweep)
    sweep.add_argument('--q-tol', type=finite_float, metavar='DEG_PER_S',
                       help='stationary pitch-rate band, deg/s (default 2)')
    sweep.add_argument('--bin', type=finite_float, metavar='DEG',
                       help='tailplane bin width, deg (default 0.25)')
    sweep.add_argument('--topic', help='RigSample topic (default /psr/rig/sample)')
    add_progress_arguments(sweep)
    sweep.set_defaults(handler=handle_sweep)
    phase = group.add_parser(
        'phase', help='phase-plane density and time history at one deflection',
        description='Density of the (theta, q) samples recorded at one tailplane deflection '
                    '(lighter = more time) and their time history.')
    phase.add_argument('bag', type=Path, metavar='BAG')
    phase.add_argument('--delta-e', type=finite_float, required=True, metavar='DEG',
                       help='tailplane deflection, deg')
    phase.add_argument('--width', type=finite_float, default=0.125, metavar='DEG',
                       help='half width of the delta_e window, deg (default 0.125)')
    phase.add_argument('--topic', help='RigSample topic (default /psr/rig/sample)')
    add_output_folder(phase, 'output folder (the figure is DIR/phase_<DEG>deg.png)')
    phase.set_defaults(handler=handle_phase)
    dwells = group.add_parser(
        'dwells', help='Hopf onsets from the damping of doublet responses at held levels',
        description='Analyse bags of damping-dwell plans (tailplane doublets superposed on '
                    'held levels, StartSweep dwell_delta_e): the decay rate of the free '
                    'responses per level, extrapolated to zero. Writes DIR/damping.json and '
                    'DIR/damping.png.')
    dwells.add_argument('bags', nargs='+', type=Path, metavar='BAG',
                        help='bag(s); doublets at the same level are pooled')
    add_output_folder(dwells)
    dwells.add_argument('--model', choices=('landau', 'linear'), default='landau',
                        help='free-response decay: landau (damping growing with amplitude, '
                             'default) or linear (damped sinusoid)')
    dwells.add_argument('--hopf-model', choices=('auto', 'linear', 'quadratic'),
                        default='auto', help='sigma(delta_e) model (default: lower AICc)')
    dwells.add_argument('--window', type=finite_float, metavar='S',
                        help='free response fitted, s (default: 3 decay times)')
    dwells.add_argument('--max-gap', type=finite_float, metavar='DEG',
                        help='levels further apart belong to different onsets (default 0.75)')
    dwells.add_argument('--topic', help='RigSample topic (default /psr/rig/sample)')
    dwells.set_defaults(handler=handle_dwells)
    from psr_ros.cli.cbc import register_analyze

    register_analyze(group)
