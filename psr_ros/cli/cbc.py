"""`psr cbc run` and `psr analyze cbc`: control-based continuation on the rig, and its analysis.

``psr cbc run (--emulate RIG.yaml [--time-scale X] | --port URL --rig RIG.yaml) --branch
equilibria|cycles [--from DEG --to DEG] --out DIR`` brings up the `cbc` graph (the rig emulator
or the real rig's port, daq_node, cbc_node, a recorder), runs the cbc/run action and writes
``DIR/bag/``, ``DIR/cbc.json`` and ``DIR/cbc.png``. ``psr analyze cbc BAG --out DIR`` redoes
the analysis from the CbcPoint topic of a recording. Angles in degrees.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from psr_ros.cli.arguments import (
    add_output_folder,
    add_progress_arguments,
    finite_float,
    show_progress,
)
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from psr_ros.core.cbc.report import PointMessage

__all__ = ['analyze_bag', 'handle_analyze', 'handle_run', 'register', 'register_analyze',
           'write_outputs']

POINTS_TOPIC = '/psr/cbc/points'
GRAPH = 'cbc'
SERVER_WAIT = 60.0  # wall s for the graph to come up
SILENCE_LIMIT = 120.0  # wall s without feedback after which the run is given up (canceled)


def analyze_bag(bag: Path, topic: str = POINTS_TOPIC) -> tuple[list[Any], list[Any], int]:
    """Branches and special points from the CbcPoint messages of a bag, and their count.

    Raises:
        InputError: The bag cannot be read or holds no such topic.
    """
    from psr_ros.core.bag.columns import read_topic
    from psr_ros.core.cbc.report import branches_from_points, point_from_message, special_points_of

    # The bag's CbcPoint definition is the interface's, so it has every field read.
    messages = read_topic(bag, topic, 'record the cbc_node points, or name the topic with '
                                      '--topic')
    points = [point_from_message(cast('PointMessage', m)) for m in messages]
    branches = branches_from_points(points)
    return branches, special_points_of(branches), len(points)


def _load_json(path: Path | None, option: str, key: str) -> dict[str, Any] | None:
    if path is None:
        return None
    file = path / ('bifurcation.json' if option == '--sweep' else 'continuation.json') \
        if path.is_dir() else path
    try:
        data = json.loads(file.read_text(encoding='utf-8'))
    except OSError as error:
        raise InputError(f'{option}: cannot read {file} ({error.strerror}); give the file or '
                         'its output folder') from error
    except json.JSONDecodeError as error:
        raise InputError(f'{option}: {file} is not valid JSON ({error})') from error
    if not isinstance(data, dict) or not isinstance(data.get(key), list):
        raise InputError(f'{option}: {file} has no "{key}" list')
    return data


def write_outputs(out: Path, branches: list[Any], specials: list[Any], *, rig_time: float,
                  success: bool, message: str, source: str, sweep: Path | None = None,
                  model: Path | None = None) -> dict[str, Any]:
    """DIR/cbc.json and DIR/cbc.png; returns the document."""
    from psr_ros.core.cbc.report import to_report
    from psr_ros.figures.cbc import cbc_figure
    from psr_ros.figures.sweep import save

    sweep_doc = _load_json(sweep, '--sweep', 'points')
    model_doc = _load_json(model, '--model', 'branches')
    report = to_report(branches, specials, rig_time=rig_time, success=success, message=message,
                       source=source)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'cbc.json').write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
    save(cbc_figure(report, sweep_doc, model_doc), out / 'cbc.png')
    return report


def _summary(command: str, report: dict[str, Any], out: Path) -> None:
    for b in report['branches']:
        pts = b['points']
        if not pts:
            continue
        de = [p['delta_e_deg'] for p in pts]
        unstable = sum(p['stable'] is False for p in pts)
        print(f'  {b["kind"]:<11} {len(pts):3d} points, delta_e {min(de):7.2f} .. '
              f'{max(de):7.2f} deg, {unstable} open-loop unstable')
    for s in report['special_points']:
        se = s['standard_error_deg']
        print(f'  {s["type"]:<19} delta_e {s["delta_e_deg"]:7.2f}'
              + (f' ± {se:.2f}' if se is not None else '') + ' deg')
    print(f'psr {command}: {sum(len(b["points"]) for b in report["branches"])} points -> '
          f'{out / "cbc.json"}, {out / "cbc.png"}')


def handle_analyze(args: argparse.Namespace) -> int:
    branches, specials, count = analyze_bag(args.bag, args.topic or POINTS_TOPIC)
    if not count:
        raise AnalysisError(f'{args.bag}: the {args.topic or POINTS_TOPIC} topic holds no '
                            'points (the run converged none)')
    rig_time = sum(p.rig_time for b in branches for p in b.points)
    report = write_outputs(args.out, branches, specials, rig_time=rig_time, success=True,
                           message='rebuilt from the recorded points (rig time: on the points)',
                           source=str(args.bag), sweep=args.sweep, model=args.model)
    _summary('analyze cbc', report, args.out)
    return 0


# ---- psr cbc run --------------------------------------------------------------------------


def _check_run(args: argparse.Namespace) -> tuple[Any, Path, float, float]:
    """The rig config, its path and the range (rad), checked before anything starts."""
    from psr_ros.core.cbc.controller import design_controller
    from psr_ros.core.rig.config import load_rig_config

    if (args.emulate is None) == (args.port is None):
        raise InputError('give either --emulate RIG.yaml (the emulated rig) or --port URL '
                         'with --rig RIG.yaml (the real rig)')
    if args.port is not None and args.rig is None:
        raise InputError('--port needs --rig RIG.yaml: the configuration of the rig on it')
    if args.emulate is not None and args.rig is not None:
        raise InputError('--rig is for --port; with --emulate the emulated rig is the config')
    path = (args.emulate or args.rig).resolve()
    rig = load_rig_config(path)
    if rig.cbc is None:
        raise InputError(f'{path}: no cbc: section (feedback design and abort limits); add '
                         'one (see config/rigs/hawk_1dof.yaml)')
    if not args.time_scale > 0:
        raise InputError(f'--time-scale must be > 0, got {args.time_scale:g}')
    servo = rig.servo
    start = servo.safe if args.start is None else math.radians(args.start)
    end = servo.min if args.end is None else math.radians(args.end)
    for flag, value in (('--from', start), ('--to', end)):
        if not servo.min <= value <= servo.max:
            raise InputError(f'{flag} {math.degrees(value):.2f} deg is outside the servo travel '
                             f'[{math.degrees(servo.min):.2f}, {math.degrees(servo.max):.2f}] '
                             f'deg of {path.name}')
    for flag, value, least in (('--settle', args.settle, 0.5),
                               ('--equilibrium-record', args.equilibrium_record, 4.0),
                               ('--step', args.step, 0.0), ('--budget', args.budget, 0.0)):
        if value is not None and not value >= least:
            raise InputError(f'{flag} must be >= {least:g}, got {value:g}')
    if abs(end - start) < math.radians(0.1):
        raise InputError('--from and --to are less than 0.1 deg apart: give a range to trace')
    design_controller(rig)  # a refused design is an InputError naming the gain and the fix
    return rig, path, start, end


def _adjusted(args: argparse.Namespace, graph: Any) -> Any:
    """The cbc graph for this run: the real rig drops the emulator; cbc_node's options."""
    nodes = []
    for node in graph.nodes:
        if node.name == 'rig_emulator' and args.port is not None:
            continue  # the real rig is on --port
        if node.name == 'cbc_node':
            overrides = dict(node.overrides)
            for name in ('settle', 'equilibrium_record'):
                if getattr(args, name) is not None:
                    overrides[name] = float(getattr(args, name))
            if args.sweep is not None:
                sweep = args.sweep / 'bifurcation.json' if args.sweep.is_dir() else args.sweep
                overrides['bifurcations'] = str(sweep.resolve())
            node = replace(node, overrides=overrides)
        nodes.append(node)
    return replace(graph, nodes=tuple(nodes))


def _follow(args: argparse.Namespace, start: float, end: float, graph: Any) -> Any:
    """Send the goal on the running graph and follow it; Ctrl-C cancels it (rig to safe)."""
    import rclpy
    from psr_interfaces.action import RunCbc
    from rclpy.action import ActionClient
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from psr_ros.core.progress import progress_bar

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('psr_cbc', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    bar = progress_bar(None, 'cbc', 'point', show_progress(args))
    try:
        client = ActionClient(node, RunCbc, '/psr/cbc/run')
        deadline = time.monotonic() + SERVER_WAIT
        while not client.server_is_ready():
            if not graph.running:
                raise AnalysisError(f'the cbc graph did not come up: {graph.outcome}')
            if time.monotonic() > deadline:
                raise AnalysisError(f'no cbc/run action after {SERVER_WAIT:g} s (logs: '
                                    f'{graph.log_dir})')
            executor.spin_once(timeout_sec=0.1)
        goal = RunCbc.Goal(branch=args.branch, delta_e_from=start, delta_e_to=end,
                           step=math.radians(args.step) if args.step else 0.0,
                           rig_time_budget=args.budget or 0.0)

        last_heard = [time.monotonic()]

        def on_feedback(message: Any) -> None:
            last_heard[0] = time.monotonic()
            f = message.feedback
            bar.n = f.points
            bar.set_postfix_str(f'{f.stage} δe {math.degrees(f.delta_e):.2f} deg, '
                                f'{f.rig_time:.0f} rig s', refresh=True)

        sent = client.send_goal_async(goal, feedback_callback=on_feedback)
        while not sent.done():
            executor.spin_once(timeout_sec=0.1)
        handle = sent.result()
        result = handle.get_result_async()
        try:
            while not result.done():
                if not graph.running:
                    raise AnalysisError(f'the cbc graph stopped during the run: '
                                        f'{graph.outcome}')
                if time.monotonic() - last_heard[0] > SILENCE_LIMIT:
                    # The node reports every point; silence this long means it is stuck.
                    handle.cancel_goal_async()
                    executor.spin_once(timeout_sec=1.0)
                    raise AnalysisError(f'cbc_node sent no feedback for {SILENCE_LIMIT:g} s; '
                                        f'the run was canceled (logs: {graph.log_dir})')
                executor.spin_once(timeout_sec=0.1)
        except KeyboardInterrupt:
            print('psr cbc run: canceling; the rig returns to safe', flush=True)
            canceling = handle.cancel_goal_async()
            while not (canceling.done() and result.done()):
                executor.spin_once(timeout_sec=0.1)
        return result.result().result
    finally:
        bar.close()
        node.destroy_node()
        executor.shutdown()
        context.try_shutdown()


def handle_run(args: argparse.Namespace) -> int:
    from psr_ros.demo import _BackgroundGraph

    _, path, start, end = _check_run(args)
    out: Path = args.out.resolve()
    if args.emulate is not None:
        # The emulated rig talks to this machine only, in a domain of its own.
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'bag'
    if bag.exists():
        raise InputError(f'{bag} exists; give a new --out folder or remove it')
    variables = {'rig': str(path), 'bag': str(bag), 'time_scale': f'{args.time_scale:g}'}
    if args.port is not None:
        variables['port'] = args.port
    with _BackgroundGraph(GRAPH, out / 'logs', variables, 'cbc graph',
                          adjust=lambda graph: _adjusted(args, graph)) as graph:
        result = _follow(args, start, end, graph)
    branches, specials, count = analyze_bag(bag)
    report = write_outputs(out, branches, specials, rig_time=result.rig_time,
                           success=result.success, message=result.message, source=str(bag),
                           sweep=args.sweep, model=args.model)
    if count != result.points:
        print(f'psr cbc run: warning: the node converged {result.points} points, the bag '
              f'holds {count}', flush=True)
    print(f'psr cbc run: {"done" if result.success else "ended"}: {result.message} '
          f'({result.rig_time:.0f} rig s)')
    _summary('cbc run', report, out)
    return 0 if result.success else 1


def _add_overlays(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--sweep', type=Path, metavar='JSON|DIR',
                        help="a sweep analysis's bifurcation.json (or its folder): its orbit "
                             'points under the branches' + (
                                 '; its Hopf points start the cycle branches'
                                 if parser.prog.endswith('run') else ''))
    parser.add_argument('--model', type=Path, metavar='JSON|DIR',
                        help="a model continuation's continuation.json (or its folder), drawn "
                             'under the branches')


def register_analyze(group: argparse._SubParsersAction) -> None:
    """Add ``psr analyze cbc``."""
    parser = group.add_parser(
        'cbc', help='branches and special points of a recorded CBC run',
        description='Rebuild the branches of a control-based continuation run from the '
                    'CbcPoint topic of its bag and locate the special points again: writes '
                    'DIR/cbc.json and DIR/cbc.png.')
    parser.add_argument('bag', type=Path, metavar='BAG')
    add_output_folder(parser)
    parser.add_argument('--topic', help=f'CbcPoint topic (default {POINTS_TOPIC})')
    _add_overlays(parser)
    add_progress_arguments(parser, hidden=True)
    parser.set_defaults(handler=handle_analyze)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``cbc`` group to the ``psr`` parser."""
    parser = subparsers.add_parser(
        'cbc', help='control-based continuation on the rig (stable and unstable branches)',
        description='Trace open-loop equilibria and periodic orbits, stable and unstable, '
                    'under non-invasive feedback (cbc_node). Angles in degrees.')
    group = parser.add_subparsers(dest='cbc_command', metavar='SUBCOMMAND', required=True)
    run = group.add_parser(
        'run', help='bring up the rig graph and run a continuation',
        description='Bring up the cbc graph (emulator or real rig, daq_node, cbc_node, '
                    'recorder), run the cbc/run action and write DIR/bag/, DIR/cbc.json and '
                    'DIR/cbc.png. Ctrl-C cancels the run; the rig returns to safe.')
    rig = run.add_mutually_exclusive_group()
    rig.add_argument('--emulate', type=Path, metavar='RIG.yaml',
                     help='run on the emulated rig of this configuration')
    rig.add_argument('--port', metavar='URL', help="the real rig's port (with --rig)")
    run.add_argument('--rig', type=Path, metavar='RIG.yaml', help='configuration of the rig '
                     'on --port')
    run.add_argument('--time-scale', type=finite_float, default=1.0,
                     help='emulated rig seconds per wall second (default 1)')
    run.add_argument('--branch', choices=('equilibria', 'cycles'), default='equilibria',
                     help='the equilibrium branch, or it and the cycle branches from its Hopf '
                          'points (default equilibria)')
    run.add_argument('--from', dest='start', type=finite_float, metavar='DEG',
                     help='start of the equilibrium branch (default: the safe deflection)')
    run.add_argument('--to', dest='end', type=finite_float, metavar='DEG',
                     help='its end (default: the lower end of the servo travel)')
    run.add_argument('--step', type=finite_float, metavar='DEG',
                     help='largest δe step between equilibria (default 0.6)')
    run.add_argument('--budget', type=finite_float, metavar='S',
                     help='rig-time budget, s (default 7200)')
    run.add_argument('--settle', type=finite_float, metavar='S',
                     help='hold before each measurement, rig s (default 4)')
    run.add_argument('--equilibrium-record', type=finite_float, metavar='S',
                     help='record per equilibrium, rig s (default 12)')
    add_output_folder(run)
    _add_overlays(run)
    add_progress_arguments(run)
    run.set_defaults(handler=handle_run)
