"""`psr model ...`: the tanh-envelope limit-cycle model offline (simulate, attractors, C_m surface).

Subcommands here: ``simulate``, ``attractors``, ``cm-surface``. Other modules add their own
subcommands to the same group (e.g. ``model build``, ``model validate``) from their
``register(subparsers)``, in any order relative to this one::

    from psr_ros.cli.model import model_subparsers

    def register(subparsers):
        parser = model_subparsers(subparsers).add_parser('build', help='...')
        parser.set_defaults(handler=handle_build)

The computations are ``psr_ros.core.limit_cycle.offline``'s; CSV, JSON, text and figures are
rendered from its results. Degrees on the command line and in every output; SI radians inside.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from psr_ros.cli.arguments import add_output_folder, add_removed_option, finite_float
from psr_ros.core.limit_cycle.model import Attractor, RigConstants, attractors
from psr_ros.core.limit_cycle.offline import (
    SimulationHistory,
    compute_cm_surface,
    run_simulation,
)
from psr_ros.core.limit_cycle.table import LimitCycleTable, TableError, load_table
from psr_ros.core.rig.config import RigConfigError, load_rig_config
from psr_ros.errors import InputError
from psr_ros.paths import config_directory

if TYPE_CHECKING:
    pass

__all__ = [
    'CSV_HEADER',
    'attractors_document',
    'load_schedule',
    'model_subparsers',
    'register',
    'write_simulation_csv',
]

CSV_HEADER = ('t', 'delta_e', 'theta', 'q', 'theta_ddot', 'cm')
# File names inside the --out folder.
SIMULATION_CSV = 'simulation.csv'
SIMULATION_PNG = 'simulation.png'
CM_SURFACE_PNG = 'cm_surface.png'
MAX_STEPS = 10_000_000
_GROUP_ATTRIBUTE = '_psr_model_subparsers'


class AttractorEntry(TypedDict):
    """One attractor of ``attractors_document``, in degrees."""

    kind: str
    centre_deg: float
    amplitude_deg: float


class AttractorsDocument(TypedDict):
    """What ``psr model attractors --json`` prints."""

    table: str
    delta_e_deg: float
    attractors: list[AttractorEntry]


def attractors_document(table: LimitCycleTable, delta_e: float) -> AttractorsDocument:
    """The attractors at delta_e as a JSON-ready mapping, in degrees.

    Args:
        table: The model table.
        delta_e: Tailplane angle (rad).

    Returns:
        ``{'table', 'delta_e_deg', 'attractors': [{'kind', 'centre_deg', 'amplitude_deg'}]}``.
    """
    found: list[Attractor] = attractors(table, delta_e)

    def deg(value: float) -> float:
        # Rounded to 1e-9 deg so that -15 stays -15 after the trip through radians.
        return round(math.degrees(value), 9)

    return {
        'table': table.source,
        'delta_e_deg': deg(delta_e),
        'attractors': [{'kind': a.kind, 'centre_deg': deg(a.centre),
                        'amplitude_deg': deg(a.amplitude)} for a in found],
    }


# -- files ---------------------------------------------------------------------------------


def load_schedule(path: Path) -> tuple[tuple[float, float], ...]:
    """Read a delta_e schedule CSV with columns ``t`` (s) and ``delta_e`` (deg).

    Args:
        path: The CSV file.

    Returns:
        (t (s), delta_e (rad)) rows, t non-decreasing.

    Raises:
        InputError: Unreadable file, missing columns, non-numeric or decreasing times.
    """
    where = f'--delta-e-schedule {path}'
    try:
        with path.open(newline='', encoding='utf-8') as handle:
            reader = csv.DictReader(handle)
            columns = [c.strip() for c in (reader.fieldnames or [])]
            if 't' not in columns or 'delta_e' not in columns:
                raise InputError(f'{where}: needs a header with columns t,delta_e (s, deg), '
                                 f'got {",".join(columns) or "none"}')
            rows: list[tuple[float, float]] = []
            for line, raw in enumerate(reader, start=2):
                clean = {(k or '').strip(): (v or '').strip() for k, v in raw.items()}
                try:
                    t, value = float(clean['t']), float(clean['delta_e'])
                except ValueError:
                    raise InputError(f'{where}: line {line}: t and delta_e must be numbers, '
                                     f'got {clean["t"]!r}, {clean["delta_e"]!r}') from None
                if not (math.isfinite(t) and math.isfinite(value)):
                    raise InputError(f'{where}: line {line}: values must be finite')
                if rows and t < rows[-1][0]:
                    raise InputError(f'{where}: line {line}: t = {t:g} s is before the '
                                     f'previous row; sort the rows by time')
                rows.append((t, math.radians(value)))
    except OSError as error:
        raise InputError(f'{where}: cannot read ({error.strerror})') from error
    if not rows:
        raise InputError(f'{where}: no rows; give at least one t,delta_e row')
    return tuple(rows)


def write_simulation_csv(history: SimulationHistory, path: Path) -> None:
    """Write ``t,delta_e,theta,q,theta_ddot,cm`` (s, deg, deg, deg/s, deg/s^2, -).

    Args:
        history: The simulation.
        path: Output file (overwritten).

    Raises:
        OSError: The file cannot be written.
    """
    sim = history.simulation
    columns = np.column_stack([sim.t, np.degrees(sim.delta_e), np.degrees(sim.theta),
                               np.degrees(sim.q), np.degrees(sim.theta_ddot), history.cm])
    with path.open('w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_HEADER)
        writer.writerows([f'{v:.10g}' for v in row] for row in columns)


# -- argument handling ---------------------------------------------------------------------


def _table(args: argparse.Namespace) -> LimitCycleTable:
    try:
        return load_table(args.table)
    except TableError as error:
        raise InputError(f'--table: {error}') from error


def _rig(args: argparse.Namespace) -> RigConstants:
    try:
        rig = load_rig_config(args.rig)
    except RigConfigError as error:
        raise InputError(f'--rig: {error}') from error
    return RigConstants.from_config(rig)


def _positive(value: float, option: str, unit: str) -> None:
    if not value > 0.0:
        raise InputError(f'{option} must be > 0 {unit}, got {value:g}')


def _delta_e_error(error: TableError, option: str) -> InputError:
    return InputError(f'{option}: {error}')


def handle_simulate(args: argparse.Namespace) -> int:
    table = _table(args)
    rig = _rig(args)
    _positive(args.dt, '--dt', 's')
    _positive(args.t_end, '--t-end', 's')
    if args.t_end / args.dt > MAX_STEPS:
        raise InputError(f'--t-end / --dt gives more than {MAX_STEPS} steps; raise --dt')
    schedule = load_schedule(args.delta_e_schedule) if args.delta_e_schedule else ()
    try:
        history = run_simulation(table, rig, math.radians(args.delta_e),
                                 math.radians(args.theta0), math.radians(args.q0), args.t_end,
                                 args.dt, schedule)
    except TableError as error:
        option = '--delta-e-schedule' if schedule else '--delta-e'
        raise _delta_e_error(error, option) from error
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / SIMULATION_CSV
    write_simulation_csv(history, csv_path)
    print(f'psr model simulate: {history.simulation.t.size} samples -> {csv_path}')
    if not args.no_figures:
        from psr_ros.figures.limit_cycle import save_simulation_figure

        figure_path = args.out / SIMULATION_PNG
        save_simulation_figure(history, figure_path)
        print(f'psr model simulate: figure -> {figure_path}')
    return 0


def handle_attractors(args: argparse.Namespace) -> int:
    table = _table(args)
    try:
        document = attractors_document(table, math.radians(args.delta_e))
    except TableError as error:
        raise _delta_e_error(error, '--delta-e') from error
    if args.json:
        json.dump(document, sys.stdout, indent=2)
        sys.stdout.write('\n')
        return 0
    print(f'attractors at delta_e = {args.delta_e:g} deg ({table.source}):')
    print(f'  {"kind":<12} {"centre_deg":>10} {"amplitude_deg":>13}')
    for item in document['attractors']:
        print(f'  {item["kind"]:<12} {item["centre_deg"]:>10.3f} {item["amplitude_deg"]:>13.3f}')
    return 0


def handle_cm_surface(args: argparse.Namespace) -> int:
    table = _table(args)
    rig = _rig(args)
    if args.points < 5:
        raise InputError(f'--points must be at least 5, got {args.points}')
    for option, value in (('--theta-range', args.theta_range), ('--q-range', args.q_range)):
        if value is not None:
            _positive(value, option, 'deg' if option == '--theta-range' else 'deg/s')
    try:
        surface = compute_cm_surface(
            table, rig, math.radians(args.delta_e),
            None if args.theta_range is None else math.radians(args.theta_range),
            None if args.q_range is None else math.radians(args.q_range), args.points)
    except TableError as error:
        raise _delta_e_error(error, '--delta-e') from error
    from psr_ros.figures.limit_cycle import save_cm_surface_figure

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / CM_SURFACE_PNG
    save_cm_surface_figure(surface, path)
    print(f'psr model cm-surface: average dCm/dtheta = {surface.theta_gradient:.4g} 1/rad; '
          f'figure -> {path}')
    return 0


def model_subparsers(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The subcommand group of ``psr model``, created on first use.

    Any command module may call this from its ``register(subparsers)`` and add a subcommand
    with ``.add_parser(name, ...)`` and ``set_defaults(handler=...)``.

    Args:
        subparsers: The top-level subparsers of ``psr``.

    Returns:
        The ``model`` group's subparsers.
    """
    parser = subparsers.choices.get('model')
    if parser is None:
        parser = subparsers.add_parser(
            'model', help='the tanh-envelope limit-cycle model (simulate, attractors, ...)',
            description='Offline tools for the tanh-envelope limit-cycle model of Davidson, '
                        'Lowenberg & di Bernardo 2003. Angles in degrees.')
        group = parser.add_subparsers(dest='model_command', metavar='SUBCOMMAND',
                                      required=True)
        setattr(parser, _GROUP_ATTRIBUTE, group)
    return getattr(parser, _GROUP_ATTRIBUTE)


def _add_table(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--table', type=Path,
                        default=config_directory() / 'models' / 'hawk_table1.yaml',
                        metavar='FILE', help='model table YAML (default: the shipped Hawk table)')


def _add_rig(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--rig', type=Path, default=config_directory() / 'rigs' / 'hawk_1dof.yaml',
                        metavar='FILE', help='rig YAML for C_m: I, S, c, rho, V '
                        '(default: the shipped Hawk rig)')


def register(subparsers: argparse._SubParsersAction) -> None:
    group = model_subparsers(subparsers)

    sim = group.add_parser(
        'simulate', help='time history from an initial state (CSV, optional figure)',
        description='Simulate the model by the per-step method and write DIR/simulation.csv '
                    'with columns t,delta_e,theta,q,theta_ddot,cm (s, deg, deg, deg/s, '
                    'deg/s^2, -) and DIR/simulation.png.')
    _add_table(sim)
    _add_rig(sim)
    sim.add_argument('--delta-e', type=finite_float, required=True, metavar='DEG',
                     help='tailplane angle (before the first schedule step), deg')
    sim.add_argument('--delta-e-schedule', type=Path, metavar='CSV',
                     help='CSV with columns t,delta_e (s, deg): delta_e steps to each row\'s '
                          'value at its time')
    sim.add_argument('--theta0', type=finite_float, required=True, metavar='DEG',
                     help='initial pitch angle (absolute, not relative to trim), deg')
    sim.add_argument('--q0', type=finite_float, default=0.0, metavar='DEG_PER_S',
                     help='initial pitch rate, deg/s (default 0)')
    sim.add_argument('--t-end', type=finite_float, required=True, metavar='S', help='duration, s')
    sim.add_argument('--dt', type=finite_float, default=0.01, metavar='S',
                     help='step, s (default 0.01, the rig\'s 100 Hz)')
    add_output_folder(sim, f'output folder: DIR/{SIMULATION_CSV} and DIR/{SIMULATION_PNG} '
                           '(time history and phase plane)')
    sim.add_argument('--no-figures', action='store_true', help=f'write {SIMULATION_CSV} only')
    add_removed_option(sim, '--plot', f'the figure is written to --out DIR/{SIMULATION_PNG} '
                                      'by default; leave --plot out (--no-figures skips it)')
    sim.set_defaults(handler=handle_simulate)

    att = group.add_parser(
        'attractors', help='stable fixed points and stable cycles at a delta_e',
        description='List the stable fixed points and stable limit cycles (centre and '
                    'amplitude, deg) of the model at one tailplane angle.')
    _add_table(att)
    att.add_argument('--delta-e', type=finite_float, required=True, metavar='DEG',
                     help='tailplane angle, deg')
    att.add_argument('--json', action='store_true', help='print JSON instead of a table')
    att.set_defaults(handler=handle_attractors)

    surf = group.add_parser(
        'cm-surface', help='C_m(theta, q) reaction surface figure',
        description='Draw the model\'s pitching-moment coefficient over theta and q at one '
                    'tailplane angle, and the same with the average theta-gradient removed '
                    '(Davidson et al. 2003, Fig. 9a and 9b).')
    _add_table(surf)
    _add_rig(surf)
    surf.add_argument('--delta-e', type=finite_float, required=True, metavar='DEG',
                      help='tailplane angle, deg')
    add_output_folder(surf, f'output folder (the figure is DIR/{CM_SURFACE_PNG})')
    surf.add_argument('--theta-range', type=finite_float, metavar='DEG',
                      help='half width in theta about the trim, deg (default 1.5 x the '
                           'largest cycle, at least 5)')
    surf.add_argument('--q-range', type=finite_float, metavar='DEG_PER_S',
                      help='half width in q, deg/s (default omega x the theta half width)')
    surf.add_argument('--points', type=int, default=81, help='grid points per axis (default 81)')
    surf.set_defaults(handler=handle_cm_surface)
