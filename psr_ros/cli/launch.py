"""`psr launch GRAPH`: run a node graph (the stand-in for `ros2 launch`)."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any

from psr_ros.errors import InputError
from psr_ros.graph import GraphSpec, load_graph
from psr_ros.launcher import GraphLauncher, LaunchResult
from psr_ros.paths import config_directory


def parse_assignments(items: list[str], what: str) -> dict[str, str]:
    """Turn ['a=1', 'b=x'] into {'a': '1', 'b': 'x'}."""
    result: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise InputError(f'{what} {item!r} is not NAME=VALUE')
        result[key] = value
    return result


def resolve_graph_path(name: str) -> Path:
    """A graph file path, or the name of a graph shipped in config/graphs/."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = config_directory() / 'graphs' / f'{path.stem}.yaml'
    if shipped.is_file():
        return shipped
    available = sorted(p.stem for p in (config_directory() / 'graphs').glob('*.yaml'))
    raise InputError(f'no graph file {name}; shipped graphs: {", ".join(available) or "none"}')


def prepare_graph(graph_name: str, log_dir: Path | None,
                  variables: dict[str, str]) -> tuple[GraphSpec, Path]:
    """Load a graph with the launcher's variables; create its log and run folders."""
    path = resolve_graph_path(graph_name)
    if log_dir is None:
        log_dir = Path('log') / 'psr' / f'{path.stem}-{time.strftime("%Y%m%d-%H%M%S")}'
    log_dir = log_dir.resolve()
    run_dir = log_dir / 'run'
    run_dir.mkdir(parents=True, exist_ok=True)
    builtins = {'config': str(config_directory()), 'log': str(log_dir), 'run': str(run_dir)}
    return load_graph(path, {**builtins, **variables}), log_dir


def run_graph(graph: GraphSpec, log_dir: Path, **launcher_options: Any) -> LaunchResult:
    """Run a graph in the foreground until SIGINT/SIGTERM or a node ends it."""
    launcher = GraphLauncher(graph, log_dir, **launcher_options)
    previous = {signum: signal.signal(signum, lambda *_: launcher.request_stop())
                for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        return launcher.run()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def handle(args: argparse.Namespace) -> int:
    variables = parse_assignments(args.var, '--var')
    graph, log_dir = prepare_graph(args.graph, args.log_dir, variables)
    result = run_graph(graph, log_dir, echo=None if args.quiet else sys.stdout)
    print(f'psr launch: {result.message}', file=sys.stderr if not result.success else sys.stdout)
    return result.exit_code


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'launch', help='run a node graph (config/graphs/*.yaml)',
        description='Start every node of a graph as its own process, supervise them, and stop '
                    'them cleanly on Ctrl-C/SIGTERM. Exits 1 naming the node if one dies.')
    parser.add_argument('graph', help='graph YAML file, or the name of a shipped graph')
    parser.add_argument('--var', action='append', default=[], metavar='NAME=VALUE',
                        help='set a ${NAME} variable used in the graph file')
    parser.add_argument('--log-dir', type=Path, default=None,
                        help='folder for node logs (default: log/psr/<graph>-<time>)')
    parser.add_argument('--quiet', action='store_true', help="do not echo the nodes' output")
    parser.set_defaults(handler=handle)
