"""`psr identify`: stability derivatives from 2-DOF rig bags, and their supporting analyses.

Forms (`psr identify FORM --help` lists the options of one)::

    psr identify [derivatives] BAG --rig RIG.yaml --out DIR [--t-start S] [--t-end S]
                 [--delay-min S] [--delay-max S] [--fix NAME=VALUE ...]
    psr identify sensitivity BAG --rig RIG.yaml --out DIR [--fraction F] [--variables V ...]
                 [--workers N | --scheduler ADDRESS]
    psr identify campaign BAG [BAG ...] --rig RIG.yaml --out DIR
                 [--workers N | --scheduler ADDRESS]
    psr identify tare CSV --out DIR [--rig RIG.yaml] [--dynamic-pressure PA] [--area M2]

The word `derivatives` may be left out: a first word that names no form is the bag. Progress
bars go to stderr when it is a terminal (none with --quiet). Exit codes: 0 ok, 1 the fit did
not converge, 2 bad input (the message says what to fix).
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from psr_ros.cli.arguments import (
    add_output_folder,
    add_progress_arguments,
    set_default_subcommand,
    show_progress,
)
from psr_ros.core.progress import progress_bar
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from tqdm import tqdm

    from psr_ros.core.derivatives.campaigns import Job, JobMap, JobResult
    from psr_ros.core.derivatives.psr2dof import Psr2DofModel
    from psr_ros.core.derivatives.results import (
        IdentificationOptions,
        IdentificationResult,
        Progress,
    )

DEFAULT_FORM = 'derivatives'
FORMS = (DEFAULT_FORM, 'sensitivity', 'campaign', 'tare')
DEFAULT_WORKERS = 2


def _load_model(rig: Path | None) -> tuple[Psr2DofModel, Any]:
    from psr_ros.core.derivatives.delay_search import model_from_config
    from psr_ros.core.rig.config import load_rig_config

    if rig is None:
        raise InputError('--rig RIG.yaml is required (e.g. config/rigs/m2370_2dof.yaml)')
    cfg = load_rig_config(rig)
    return model_from_config(cfg), cfg


def _options(args: argparse.Namespace, cfg: Any) -> IdentificationOptions:
    from psr_ros.core.derivatives.results import IdentificationOptions, parse_fix

    fix = parse_fix([item for group in args.fix for item in group])
    noise = (float(cfg.sensors.theta_noise), float(cfg.sensors.gamma_noise))
    workers = getattr(args, 'workers', None)
    return IdentificationOptions(
        delay_min=args.delay_min, delay_max=args.delay_max, fix=fix, noise=noise,
        max_workers=DEFAULT_WORKERS if workers is None else workers).validated()


class _FitProgress:
    """Draws identify()'s progress reports as a bar per stage of the delay search."""

    _LABELS = {'grid': 'delay grid', 'refine': 'delay refinement', 'curvature': 'delay error'}

    def __init__(self, enabled: bool) -> None:
        self._bar = progress_bar(None, 'identify', 'fit', enabled)
        self._stage = ''

    def __call__(self, report: Progress) -> None:
        if self._bar.disable:
            return
        if report.stage != self._stage:
            self._stage = report.stage
            self._bar.set_description(self._LABELS.get(report.stage, report.stage),
                                      refresh=False)
            self._bar.reset(total=report.total)
        # The refinement's total is an estimate: a longer search stretches the bar.
        self._bar.total = max(report.total, report.done)
        self._bar.n = report.done
        self._bar.set_postfix_str(f'delay {report.delay * 1e3:.2f} ms', refresh=False)
        self._bar.refresh()

    def close(self) -> None:
        self._bar.close()


def _identify_with_progress(record: Any, model: Psr2DofModel, options: IdentificationOptions,
                            enabled: bool) -> IdentificationResult:
    from psr_ros.core.derivatives.delay_search import identify

    bar = _FitProgress(enabled)
    try:
        return identify(record, model, options, progress=bar)
    finally:
        bar.close()


def _counted(run: JobMap, bar: tqdm) -> JobMap:
    """``run`` that advances ``bar`` by one for every finished job."""

    def counted_run(fn: Callable[[Job], JobResult], jobs: Sequence[Job]) -> Iterator[JobResult]:
        for result in run(fn, jobs):
            bar.update(1)
            yield result

    return counted_run


@contextmanager
def _job_map(args: argparse.Namespace, workers: int) -> Iterator[JobMap]:
    """Local worker processes, or the Dask cluster of ``--scheduler``."""
    if args.scheduler is None:
        from psr_ros.core.derivatives.campaigns import process_job_map

        yield process_job_map(workers)
        return
    if args.workers is not None:
        raise InputError(f'--workers does not apply with --scheduler (the cluster\'s workers '
                         f'run the fits): leave out --workers {args.workers}')
    from psr_ros.dask_jobs import dask_job_map

    with dask_job_map(args.scheduler) as run:
        yield run


def _one_bag(args: argparse.Namespace, form: str) -> Path:
    bags: list[Path] = args.bag
    if str(bags[0]) in FORMS[1:]:
        raise InputError(f'put the form first: `psr identify {bags[0]} ...` (options go after '
                         f'it), not `psr identify --OPTION ... {bags[0]}`')
    if len(bags) != 1:
        several = ('; for several use `psr identify campaign BAG [BAG ...]`'
                   if form == DEFAULT_FORM else '')
        raise InputError(f'give exactly one BAG (got {len(bags)}){several}')
    return bags[0]


def _print_result(result: IdentificationResult, path: Path) -> None:
    print(f'delay {result.delay * 1e3:.2f} ms'
          + (f' ± {result.delay_std_error * 1e3:.2f} ms'
             if math.isfinite(result.delay_std_error) else ''))
    for p in result.parameters:
        flag = ' (fixed)' if p.fixed else ' (on bound)' if p.at_bound else ''
        print(f'  {p.name:4s} {p.value: .5g} ± {p.std_error:.2g}{flag}')
    print(f'R² theta {result.fit.r2_theta:.5f}, gamma {result.fit.r2_gamma:.5f}; '
          f'{result.elapsed:.1f} s; wrote {path}')


def _run_identify(args: argparse.Namespace) -> int:
    from psr_ros.core.derivatives.records import load_record
    from psr_ros.figures.identification import save_identification_report

    bag = _one_bag(args, DEFAULT_FORM)
    model, cfg = _load_model(args.rig)
    options = _options(args, cfg)
    record = load_record(bag, args.t_start, args.t_end)
    result = _identify_with_progress(record, model, options, show_progress(args))
    path = save_identification_report(result, args.out, figures=not args.no_figures)
    _print_result(result, path)
    if not result.success:
        raise AnalysisError(f'the fit did not converge ({result.message}); results written '
                            f'to {path}')
    return 0


def _run_sensitivity(args: argparse.Namespace) -> int:
    from psr_ros.core.derivatives.campaigns import SENSITIVITY_VARIABLES, sensitivity_analysis
    from psr_ros.core.derivatives.records import load_record
    from psr_ros.core.derivatives.results import write_json
    from psr_ros.figures.identification import save_identification_report

    bag = _one_bag(args, 'sensitivity')
    model, cfg = _load_model(args.rig)
    options = _options(args, cfg)
    record = load_record(bag, args.t_start, args.t_end)
    variables = tuple(args.variables or SENSITIVITY_VARIABLES)
    shown = show_progress(args)
    with _job_map(args, options.max_workers) as run:
        base = _identify_with_progress(record, model, options, shown)
        with progress_bar(2 * len(variables), 'perturbed fits', 'fit', shown) as bar:
            result = sensitivity_analysis(record, model, base, fraction=args.fraction,
                                          variables=variables, options=options,
                                          refine_delay=args.refine_delay,
                                          map_jobs=_counted(run, bar))
    out: Path = args.out
    save_identification_report(base, out, figures=not args.no_figures)
    path = out / 'sensitivity.json'
    write_json(path, result.to_dict())
    if not args.no_figures:
        from psr_ros.figures.identification import sensitivity_figure

        sensitivity_figure(result).savefig(out / 'sensitivity.png')
    failed = [f'{c.variable}{c.fraction:+g}' for c in result.cases if not c.success]
    print(f'{len(result.cases)} perturbed identifications in {result.elapsed:.1f} s; '
          f'wrote {path}')
    if failed:
        raise AnalysisError(f'some perturbed fits did not converge: {", ".join(failed)}')
    return 0


def _run_campaign(args: argparse.Namespace) -> int:
    from psr_ros.core.derivatives.campaigns import identify_campaign
    from psr_ros.core.derivatives.records import load_record
    from psr_ros.core.derivatives.results import write_json

    model, cfg = _load_model(args.rig)
    options = _options(args, cfg)
    records = [load_record(bag, args.t_start, args.t_end) for bag in args.bag]
    with _job_map(args, options.max_workers) as run, \
            progress_bar(len(records), 'campaign', 'record', show_progress(args)) as bar:
        result = identify_campaign(records, model, options, map_jobs=_counted(run, bar))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    path = out / 'campaign.json'
    write_json(path, result.to_dict())
    if not args.no_figures:
        from psr_ros.figures.identification import campaign_figure

        campaign_figure(result).savefig(out / 'campaign.png')
    for e in result.entries:
        status = e.error or (f'delay {e.result.delay * 1e3:.2f} ms, Cma '
                             f'{e.result.parameter("Cma").value:.4g}' if e.result else '')
        print(f'  {math.degrees(e.amplitude):+6.2f} deg  {e.source}: {status}')
    print(f'{len(result.entries)} records in {result.elapsed:.1f} s; wrote {path}')
    bad = [e.source for e in result.entries if e.result is None or not e.result.success]
    if bad:
        raise AnalysisError(f'{len(bad)} record(s) failed or did not converge: {", ".join(bad)}')
    return 0


def read_tare_csv(path: Path) -> tuple[list[float], list[float], list[float]]:
    """Read static strut balance data: heave angle, lift (N), drag (N).

    The header must name ``gamma`` (rad) or ``gamma_deg`` (deg), ``lift`` and ``drag``.

    Returns:
        gamma (rad), lift (N), drag (N).

    Raises:
        InputError: If the file is missing, lacks a column or holds a non-number.
    """
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as err:
        raise InputError(f'cannot read {path} ({err.strerror}): give the tare CSV') from err
    reader = csv.DictReader(line for line in text.splitlines() if not line.startswith('#'))
    fields = [f.strip() for f in reader.fieldnames or []]
    reader.fieldnames = fields
    deg = 'gamma_deg' in fields
    gname = 'gamma_deg' if deg else 'gamma'
    missing = [c for c in (gname, 'lift', 'drag') if c not in fields]
    if missing:
        raise InputError(f'{path}: missing column(s) {", ".join(missing)}; the header must be '
                         f'gamma (rad) or gamma_deg (deg), lift (N), drag (N)')
    gamma, lift, drag = [], [], []
    for line, row in enumerate(reader, 2):
        try:
            g = float(row[gname])
            lift.append(float(row['lift']))
            drag.append(float(row['drag']))
        except (TypeError, ValueError):
            raise InputError(f'{path}:{line}: gamma, lift and drag must be numbers') from None
        gamma.append(math.radians(g) if deg else g)
    return gamma, lift, drag


def _run_tare(args: argparse.Namespace) -> int:
    import numpy as np
    import yaml

    from psr_ros.core.derivatives.psr2dof import Psr2DofError, fit_strut_tare
    from psr_ros.core.derivatives.results import write_json

    gamma, lift, drag = read_tare_csv(args.csv)
    qbar, area = args.dynamic_pressure, args.area
    if qbar is None or area is None:
        if args.rig is None:
            raise InputError('give --rig RIG.yaml (for the dynamic pressure and strut area) or '
                             'both --dynamic-pressure PA and --area M2')
        from psr_ros.core.rig.config import load_rig_config

        cfg = load_rig_config(args.rig)
        if cfg.strut is None:
            raise InputError(f'{args.rig}: the rig has no strut (dof 1); use a 2-DOF rig')
        qbar = cfg.air.dynamic_pressure if qbar is None else qbar
        area = cfg.strut.frontal_area if area is None else area
    try:
        fit = fit_strut_tare(gamma, lift, drag, qbar, area)
    except Psr2DofError as err:
        raise InputError(f'{args.csv}: {err}') from err
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    header = (f'# Strut tare fitted by `psr identify tare` from {args.csv}\n'
              f'# ({fit.n_points} points, q = {qbar:.6g} Pa, S_st = {area:.6g} m^2; gamma in '
              f'rad, highest power first).\n'
              f'# Residual sum of squares: C_L,st {fit.lift_residual_ss:.4g}, C_D,st '
              f'{fit.drag_residual_ss:.4g}. Paste under rig.strut.\n')
    yaml_path = out / 'strut_tare.yaml'
    yaml_path.write_text(header + yaml.safe_dump({'strut': fit.to_config_dict()},
                                                 default_flow_style=None), encoding='utf-8')
    write_json(out / 'strut_tare.json', {
        'lift_poly': list(fit.lift_poly), 'drag_poly': list(fit.drag_poly),
        'lift_residual_ss': fit.lift_residual_ss, 'drag_residual_ss': fit.drag_residual_ss,
        'lift_rms': fit.lift_rms, 'drag_rms': fit.drag_rms, 'n_points': fit.n_points,
        'dynamic_pressure': qbar, 'area': area})
    if not args.no_figures:
        from psr_ros.figures.identification import tare_figure

        g = np.asarray(gamma)
        tare_figure(g, np.asarray(lift) / (qbar * area), np.asarray(drag) / (qbar * area),
                    fit).savefig(out / 'strut_tare.png')
    print(f'C_L,st = {fit.lift_poly}, C_D,st = {fit.drag_poly}; wrote {yaml_path}')
    return 0


def _add_fit_options(parser: argparse.ArgumentParser) -> None:
    """The options of every form that fits derivatives to a bag."""
    parser.add_argument('--rig', type=Path, default=None, metavar='RIG.yaml',
                        help='rig configuration YAML (e.g. config/rigs/m2370_2dof.yaml)')
    add_output_folder(parser)
    parser.add_argument('--t-start', type=float, default=0.0, metavar='S',
                        help='window start, s from the start of the record (default 0)')
    parser.add_argument('--t-end', type=float, default=0.0, metavar='S',
                        help='window end, s (default 0: to the end)')
    parser.add_argument('--delay-min', type=float, default=0.01, metavar='S',
                        help='smallest transport delay searched, s (default 0.01)')
    parser.add_argument('--delay-max', type=float, default=0.4, metavar='S',
                        help='largest transport delay searched, s (default 0.4; equal to '
                             '--delay-min fixes the delay)')
    parser.add_argument('--fix', action='append', nargs='+', default=[], metavar='NAME=VALUE',
                        help='hold derivatives fixed, e.g. --fix CLV=0 CmV=0 (per rad)')
    parser.add_argument('--no-figures', action='store_true', help='write the JSON only')
    add_progress_arguments(parser)


def _add_parallel_options(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--workers', type=int, default=None, metavar='N',
                       help=f'local worker processes (default {DEFAULT_WORKERS})')
    where.add_argument('--scheduler', default=None, metavar='ADDRESS',
                       help='run the fits on the Dask cluster of this scheduler, e.g. '
                            'tcp://HOST:8786 (its workers need psr_ros installed); the '
                            'results are the same as with local processes')


def _misplaced_hint(form: str, owners: dict[str, list[str]]) -> Callable[[list[str]], str]:
    """A note for options given to the wrong form, naming the forms that take them."""

    def hint(extras: list[str]) -> str:
        notes = []
        for flag in extras:
            elsewhere = [f for f in owners.get(flag.split('=', 1)[0], []) if f != form]
            if elsewhere:
                name = 'BAG' if form == DEFAULT_FORM else form
                forms = ' or '.join(f'`psr identify {f}`' for f in elsewhere)
                notes.append(f'{flag} does not apply to `psr identify {name}`; it is an option '
                             f'of {forms}')
        return '; '.join(notes)

    return hint


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `psr identify` and its forms to the `psr` command tree."""
    parser = subparsers.add_parser(
        'identify', help='identify stability derivatives from 2-DOF rig bags',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split('\n\n', 1)[1])
    forms = parser.add_subparsers(dest='identify_form', metavar='FORM', required=True)
    set_default_subcommand(parser, forms, DEFAULT_FORM)

    one = forms.add_parser(
        DEFAULT_FORM, help='derivatives and delay of one bag (the default form: the word may '
                           'be left out)',
        description='Two-tier output-error identification of one impulse record (Gatto 2009): '
                    'writes DIR/derivatives.json, DIR/identification.json, DIR/fit.png and '
                    'DIR/loads.png. `psr identify BAG ...` is this form.')
    one.add_argument('bag', nargs='+', type=Path, metavar='BAG', help='rosbag2 folder')
    _add_fit_options(one)
    one.set_defaults(handler=_run_identify)

    sens = forms.add_parser(
        'sensitivity', help='derivatives re-identified with rig variables perturbed',
        description='Re-identify with each rig variable scaled by 1 ± fraction and each signal '
                    'biased (Gatto Fig. 12): writes DIR/sensitivity.json, DIR/sensitivity.png '
                    'and the base identification\'s files.')
    sens.add_argument('bag', nargs='+', type=Path, metavar='BAG', help='rosbag2 folder')
    _add_fit_options(sens)
    sens.add_argument('--fraction', type=float, default=0.05,
                      help='relative perturbation (default 0.05 = ±5 %%)')
    sens.add_argument('--variables', nargs='+', default=None, metavar='VAR',
                      help='variables to perturb (default: r M_mod I_yy V_o M_cb x r_st_cg '
                           'r_st_cp gamma delta_e alpha)')
    sens.add_argument('--refine-delay', action='store_true',
                      help='re-search the delay near the base delay for every case '
                           '(default: keep the base delay)')
    _add_parallel_options(sens)
    sens.set_defaults(handler=_run_sensitivity)

    camp = forms.add_parser(
        'campaign', help='derivatives of many bags against impulse amplitude',
        description='Identify many records in parallel and plot the derivatives against '
                    'impulse amplitude (Gatto Figs. 7-8): writes DIR/campaign.json and '
                    'DIR/campaign.png.')
    camp.add_argument('bag', nargs='+', type=Path, metavar='BAG', help='rosbag2 folders')
    _add_fit_options(camp)
    _add_parallel_options(camp)
    camp.set_defaults(handler=_run_campaign)

    tare = forms.add_parser(
        'tare', help='strut tare polynomials from static balance data',
        description='Fit the strut tare C_L,st(gamma) (cubic) and C_D,st(gamma) (quadratic) to '
                    'static balance data: writes DIR/strut_tare.yaml (a strut: block for the '
                    'rig config), DIR/strut_tare.json and DIR/strut_tare.png. CSV columns: '
                    'gamma [rad] or gamma_deg [deg], lift [N, towards the floor], drag [N].')
    tare.add_argument('csv', type=Path, metavar='CSV', help='static balance data')
    add_output_folder(tare)
    tare.add_argument('--rig', type=Path, default=None, metavar='RIG.yaml',
                      help='rig YAML for the dynamic pressure and the strut area')
    tare.add_argument('--dynamic-pressure', type=float, default=None, metavar='PA',
                      help='freestream dynamic pressure, Pa (default: from --rig)')
    tare.add_argument('--area', type=float, default=None, metavar='M2',
                      help='strut reference area, m^2 (default: rig strut frontal_area)')
    tare.add_argument('--no-figures', action='store_true', help='write the YAML and JSON only')
    add_progress_arguments(tare, hidden=True)  # nothing to show, but scripts may pass --quiet
    tare.set_defaults(handler=_run_tare)

    owners: dict[str, list[str]] = {}
    for name, form_parser in forms.choices.items():
        for action in form_parser._actions:
            for flag in action.option_strings:
                owners.setdefault(flag, []).append(name)
    for name, form_parser in forms.choices.items():
        form_parser.set_defaults(unrecognized_hint=_misplaced_hint(name, owners))
