"""`psr model build` and `psr model validate`: the model table from sweep records, and back.

Registered into the ``model`` group of ``psr_ros.cli.model`` through its
``model_subparsers`` hook, so the order of ``register`` calls does not matter.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from psr_ros.cli.arguments import (
    add_output_folder,
    add_progress_arguments,
    add_removed_option,
    show_progress,
)
from psr_ros.errors import InputError

__all__ = ['TABLE_PNG', 'TABLE_YAML', 'handle_build', 'handle_validate', 'register']

# File names inside the --out folder of `psr model build`.
TABLE_YAML = 'table.yaml'
TABLE_PNG = 'table.png'


def handle_build(args: argparse.Namespace) -> int:
    from psr_ros.core.limit_cycle.builder import BuildOptions, build_model_from_bags, write_table

    if not args.row_step > 0:
        raise InputError(f'--row-step must be > 0 deg, got {args.row_step:g}')
    build = build_model_from_bags(args.bags, BuildOptions(row_step=math.radians(args.row_step)),
                                  topic=args.topic, progress=show_progress(args))
    args.out.mkdir(parents=True, exist_ok=True)
    table_path = args.out / TABLE_YAML
    write_table(build, table_path)
    print(f'psr model build: {len(build.rows_delta_e)} rows, '
          f'{len(build.table.bifurcations)} bifurcations, {len(build.transients)} transient '
          f'fit(s) -> {table_path}')
    if not args.no_figures:
        from psr_ros.figures.sweep import model_figure, save

        figure_path = args.out / TABLE_PNG
        save(model_figure(build), figure_path)
        print(f'psr model build: figure -> {figure_path}')
    return 0


def handle_validate(args: argparse.Namespace) -> int:
    from psr_ros.core.bag.columns import read_columns
    from psr_ros.core.limit_cycle.builder import validate_model
    from psr_ros.core.limit_cycle.table import TableError, load_table
    from psr_ros.figures.sweep import save, validation_figure

    if not args.segment > 0:
        raise InputError(f'--segment must be > 0 s, got {args.segment:g}')
    try:
        table = load_table(args.table)
    except TableError as error:
        raise InputError(f'--table: {error}') from error
    cols = read_columns(args.bag, args.topic)
    result = validate_model(table, cols, args.segment, source=str(args.bag))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / 'validation.json').write_text(json.dumps(result.to_dict(), indent=1) + '\n',
                                         encoding='utf-8')
    save(validation_figure(result), out / 'validation.png')
    print(f'psr model validate: RMS theta {math.degrees(result.rms_theta):.3f} deg, q '
          f'{math.degrees(result.rms_q):.2f} deg/s over {result.n_segments} segments -> {out}')
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``build`` and ``validate`` to the ``psr model`` group."""
    from psr_ros.cli.model import model_subparsers

    group = model_subparsers(subparsers)
    build = group.add_parser(
        'build', help='build the model table from sweep (and dwell/transient) bags',
        description='Tabulate the tanh-envelope model against delta_e from the experimental '
                    'bifurcation diagram of the sweep bags (trim, stable and unstable sets, '
                    'Hopf and fold events), omega from the cycles\' spectra and K from '
                    'transient envelopes (Davidson et al. 2003, Sec. V.B). Writes '
                    'DIR/table.yaml and DIR/table.png.')
    build.add_argument('bags', nargs='+', type=Path, metavar='BAG')
    add_output_folder(build, f'output folder: DIR/{TABLE_YAML} (the table) and DIR/{TABLE_PNG} '
                             '(the model over the diagram)')
    build.add_argument('--no-figures', action='store_true', help=f'write {TABLE_YAML} only')
    add_removed_option(build, '--plot', f'the figure is written to --out DIR/{TABLE_PNG} by '
                                        'default; leave --plot out (--no-figures skips it)')
    build.add_argument('--row-step', type=float, default=1.0, metavar='DEG',
                       help='row spacing, deg (default 1)')
    build.add_argument('--topic', help='RigSample topic (default /psr/rig/sample)')
    add_progress_arguments(build)
    build.set_defaults(handler=handle_build)
    val = group.add_parser(
        'validate', help='replay a bag through a model table (errors, Fig. 14 overlays)',
        description='Simulate the model along the recorded delta_e from re-anchored recorded '
                    'states; write DIR/validation.json (RMS theta and q errors, amplitude and '
                    'trim per dwell) and DIR/validation.png.')
    val.add_argument('--table', type=Path, required=True, metavar='FILE')
    val.add_argument('--bag', type=Path, required=True, metavar='FILE')
    add_output_folder(val)
    val.add_argument('--segment', type=float, default=10.0, metavar='S',
                     help='re-anchoring interval, s (default 10)')
    val.add_argument('--topic', help='RigSample topic (default /psr/rig/sample)')
    val.set_defaults(handler=handle_validate)
