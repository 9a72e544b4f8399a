"""`psr identify`: stability derivatives from 2-DOF rig bags, and their supporting analyses.

Forms (the first word decides; anything else is a bag)::

    psr identify BAG --rig RIG.yaml --out DIR [--t-start S] [--t-end S]
                 [--delay-min S] [--delay-max S] [--fix NAME=VALUE ...]
    psr identify sensitivity BAG --rig RIG.yaml --out DIR [--fraction F] [--variables V ...]
    psr identify campaign BAG [BAG ...] --rig RIG.yaml --out DIR [--workers N]
    psr identify tare CSV --out DIR [--rig RIG.yaml] [--dynamic-pressure PA] [--area M2]

One parser carries every option (argparse cannot have a positional BAG and sub-commands at the
same level), and options that do not belong to the chosen form are rejected. Exit codes: 0 ok,
1 the fit did not converge, 2 bad input (the message says what to fix).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from psr_ros.core.identification import (
        IdentificationOptions,
        IdentificationResult,
        Progress,
    )
    from psr_ros.core.psr2dof import Psr2DofModel

SUBCOMMANDS = ('sensitivity', 'campaign', 'tare')

# Options that only some forms take: name -> forms (None = the plain `psr identify BAG`).
_FORM_OPTIONS: dict[str, tuple[str | None, ...]] = {
    'fraction': ('sensitivity',),
    'variables': ('sensitivity',),
    'refine_delay': ('sensitivity',),
    'workers': ('sensitivity', 'campaign'),
    'dynamic_pressure': ('tare',),
    'area': ('tare',),
    't_start': (None, 'sensitivity', 'campaign'),
    't_end': (None, 'sensitivity', 'campaign'),
    'delay_min': (None, 'sensitivity', 'campaign'),
    'delay_max': (None, 'sensitivity', 'campaign'),
    'fix': (None, 'sensitivity', 'campaign'),
}
_DEFAULTS: dict[str, Any] = {}


def write_identification_report(result: IdentificationResult, out_dir: Path | str,
                                figures: bool = True) -> Path:
    """Write ``derivatives.json`` (the contract), ``identification.json`` and the figures.

    Args:
        result: The identification.
        out_dir: Folder (created if missing).
        figures: Also draw ``fit.png`` and ``loads.png``.

    Returns:
        Path of ``derivatives.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / 'derivatives.json'
    _write_json(path, result.to_dict())
    _write_json(out / 'identification.json', result.details())
    if figures:
        from psr_ros.figures.identification import save_identification_figures

        save_identification_figures(result, out)
    return path


def _write_json(path: Path, doc: Any) -> None:
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + '\n', encoding='utf-8')


def _load_model(rig: Path | None) -> tuple[Psr2DofModel, Any]:
    from psr_ros.core.identification import model_from_config
    from psr_ros.core.rig_config import load_rig_config

    if rig is None:
        raise InputError('--rig RIG.yaml is required (e.g. config/rigs/m2370_2dof.yaml)')
    cfg = load_rig_config(rig)
    return model_from_config(cfg), cfg


def _options(args: argparse.Namespace, cfg: Any) -> IdentificationOptions:
    from psr_ros.core.identification import IdentificationOptions, parse_fix

    fix = parse_fix([item for group in args.fix for item in group])
    noise = (float(cfg.sensors.theta_noise), float(cfg.sensors.gamma_noise))
    return IdentificationOptions(
        delay_min=args.delay_min, delay_max=args.delay_max, fix=fix, noise=noise,
        max_workers=args.workers).validated()


def _progress(quiet: bool) -> Any:
    if quiet:
        return None

    def show(p: Progress) -> None:
        print(f'  {p.message}', file=sys.stderr, flush=True)

    return show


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
    from psr_ros.core.identification import identify, load_record

    if len(args.items) != 1:
        raise InputError(f'give exactly one BAG (got {len(args.items)}); for several use '
                         f'`psr identify campaign BAG [BAG ...]`')
    model, cfg = _load_model(args.rig)
    options = _options(args, cfg)
    record = load_record(args.items[0], args.t_start, args.t_end)
    result = identify(record, model, options, progress=_progress(args.quiet))
    path = write_identification_report(result, args.out, figures=not args.no_figures)
    _print_result(result, path)
    if not result.success:
        raise AnalysisError(f'the fit did not converge ({result.message}); results written '
                            f'to {path}')
    return 0


def _run_sensitivity(args: argparse.Namespace) -> int:
    from psr_ros.core.identification import (
        SENSITIVITY_VARIABLES,
        identify,
        load_record,
        sensitivity_analysis,
    )

    if len(args.items) != 1:
        raise InputError('give exactly one BAG: psr identify sensitivity BAG --rig ... --out ...')
    model, cfg = _load_model(args.rig)
    options = _options(args, cfg)
    record = load_record(args.items[0], args.t_start, args.t_end)
    variables = tuple(args.variables or SENSITIVITY_VARIABLES)
    base = identify(record, model, options, progress=_progress(args.quiet))
    result = sensitivity_analysis(record, model, base, fraction=args.fraction,
                                  variables=variables, options=options,
                                  refine_delay=args.refine_delay)
    out = Path(args.out)
    write_identification_report(base, out, figures=not args.no_figures)
    path = out / 'sensitivity.json'
    _write_json(path, result.to_dict())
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
    from psr_ros.core.identification import identify_campaign, load_record

    model, cfg = _load_model(args.rig)
    options = _options(args, cfg)
    records = [load_record(bag, args.t_start, args.t_end) for bag in args.items]
    result = identify_campaign(records, model, options)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / 'campaign.json'
    _write_json(path, result.to_dict())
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

    from psr_ros.core.psr2dof import Psr2DofError, fit_strut_tare

    if len(args.items) != 1:
        raise InputError('give exactly one CSV: psr identify tare CSV --out DIR')
    gamma, lift, drag = read_tare_csv(Path(args.items[0]))
    qbar, area = args.dynamic_pressure, args.area
    if qbar is None or area is None:
        if args.rig is None:
            raise InputError('give --rig RIG.yaml (for the dynamic pressure and strut area) or '
                             'both --dynamic-pressure PA and --area M2')
        from psr_ros.core.rig_config import load_rig_config

        cfg = load_rig_config(args.rig)
        if cfg.strut is None:
            raise InputError(f'{args.rig}: the rig has no strut (dof 1); use a 2-DOF rig')
        qbar = cfg.air.dynamic_pressure if qbar is None else qbar
        area = cfg.strut.frontal_area if area is None else area
    try:
        fit = fit_strut_tare(gamma, lift, drag, qbar, area)
    except Psr2DofError as err:
        raise InputError(f'{args.items[0]}: {err}') from err
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    header = (f'# Strut tare fitted by `psr identify tare` from {args.items[0]}\n'
              f'# ({fit.n_points} points, q = {qbar:.6g} Pa, S_st = {area:.6g} m^2; gamma in '
              f'rad, highest power first).\n'
              f'# Residual sum of squares: C_L,st {fit.lift_residual_ss:.4g}, C_D,st '
              f'{fit.drag_residual_ss:.4g}. Paste under rig.strut.\n')
    yaml_path = out / 'strut_tare.yaml'
    yaml_path.write_text(header + yaml.safe_dump({'strut': fit.to_config_dict()},
                                                 default_flow_style=None), encoding='utf-8')
    _write_json(out / 'strut_tare.json', {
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


def handle(args: argparse.Namespace) -> int:
    """Dispatch on the first positional word (a sub-command name, else a bag)."""
    items = list(args.items)
    form = items[0] if items and items[0] in SUBCOMMANDS else None
    if form is not None:
        items = items[1:]
    if not items:
        raise InputError(f'psr identify {form or ""}: give the input '
                         f'{"CSV" if form == "tare" else "BAG"}'.replace('  ', ' '))
    for name, forms in _FORM_OPTIONS.items():
        if form not in forms and getattr(args, name) != _DEFAULTS[name]:
            flag = '--' + name.replace('_', '-')
            raise InputError(f'{flag} does not apply to `psr identify {form or "BAG"}`')
    if args.out is None:
        raise InputError('--out DIR is required')
    args.items = items
    runner = {None: _run_identify, 'sensitivity': _run_sensitivity,
              'campaign': _run_campaign, 'tare': _run_tare}[form]
    return runner(args)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `psr identify` to the `psr` command tree."""
    parser = subparsers.add_parser(
        'identify', help='identify stability derivatives from 2-DOF rig bags',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split('\n\n', 1)[1],
        epilog='Outputs: DIR/derivatives.json (+ identification.json, fit.png, loads.png); '
               'sensitivity.json/.png; campaign.json/.png; strut_tare.yaml/.json/.png.')
    parser.add_argument('items', nargs='+', metavar='BAG|sensitivity|campaign|tare',
                        help='a bag, or a sub-command followed by its input(s)')
    parser.add_argument('--rig', type=Path, default=None, help='rig configuration YAML')
    parser.add_argument('--out', type=Path, default=None, help='output folder')
    parser.add_argument('--t-start', type=float, default=0.0,
                        help='window start, s from the start of the record (default 0)')
    parser.add_argument('--t-end', type=float, default=0.0,
                        help='window end, s (default 0: to the end)')
    parser.add_argument('--delay-min', type=float, default=0.01,
                        help='smallest transport delay searched, s (default 0.01)')
    parser.add_argument('--delay-max', type=float, default=0.4,
                        help='largest transport delay searched, s (default 0.4; equal to '
                             '--delay-min fixes the delay)')
    parser.add_argument('--fix', action='append', nargs='+', default=[], metavar='NAME=VALUE',
                        help='hold derivatives fixed, e.g. --fix CLV=0 CmV=0 (per rad)')
    parser.add_argument('--no-figures', action='store_true', help='write the JSON only')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    sens = parser.add_argument_group('sensitivity')
    sens.add_argument('--fraction', type=float, default=0.05,
                      help='relative perturbation (default 0.05 = ±5 %%)')
    sens.add_argument('--variables', nargs='+', default=None, metavar='VAR',
                      help='variables to perturb (default: r M_mod I_yy V_o M_cb x r_st_cg '
                           'r_st_cp gamma delta_e alpha)')
    sens.add_argument('--refine-delay', action='store_true',
                      help='re-search the delay near the base delay for every case '
                           '(default: keep the base delay)')
    camp = parser.add_argument_group('sensitivity and campaign')
    camp.add_argument('--workers', type=int, default=2,
                      help='worker processes (default 2)')
    tare = parser.add_argument_group('tare (CSV columns gamma [rad] or gamma_deg [deg], '
                                     'lift [N, towards the floor], drag [N])')
    tare.add_argument('--dynamic-pressure', type=float, default=None,
                      help='freestream dynamic pressure, Pa (default: from --rig)')
    tare.add_argument('--area', type=float, default=None,
                      help='strut reference area, m^2 (default: rig strut frontal_area)')
    parser.set_defaults(handler=handle)
    for name in _FORM_OPTIONS:
        _DEFAULTS[name] = parser.get_default(name)
