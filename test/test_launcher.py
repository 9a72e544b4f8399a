"""The graph launcher: starts, prefixes and logs, supervises, restarts and stops a graph."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from psr_ros.errors import InputError
from psr_ros.graph import parse_graph
from psr_ros.launcher import GraphLauncher

PSR = [sys.executable, '-m', 'psr_ros.cli.main']


@pytest.fixture
def prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An ament prefix holding a package `fake_pkg` with small executables."""
    root = tmp_path / 'prefix'
    (root / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (root / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'graph_pkg').touch()
    bin_dir = root / 'lib' / 'graph_pkg'
    bin_dir.mkdir(parents=True)
    scripts = {
        # Prints until SIGINT, then exits 0 (a well-behaved node).
        'talker': """
            import signal, sys, time
            signal.signal(signal.SIGINT, lambda *a: (print('bye', flush=True), sys.exit(0)))
            print('args', sys.argv[1:], flush=True)
            while True:
                print('tick', flush=True); time.sleep(0.05)
        """,
        # Dies after a moment with a message.
        'crasher': """
            import sys, time
            print('starting', flush=True); time.sleep(0.3)
            print('fatal: sensor unplugged', flush=True); sys.exit(3)
        """,
        # Ignores SIGINT: the launcher must escalate.
        'stubborn': """
            import signal, time
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            print('ready', flush=True)
            while True: time.sleep(0.05)
        """,
        # Succeeds after a moment (a one-shot job).
        'job': """
            import time
            time.sleep(0.3); print('job done', flush=True)
        """,
        # Fails the first time (marker file absent), runs fine afterwards.
        'flaky': """
            import os, sys, time, signal
            marker = sys.argv[1]
            if not os.path.exists(marker):
                open(marker, 'w').close(); print('first start fails', flush=True); sys.exit(1)
            signal.signal(signal.SIGINT, lambda *a: sys.exit(0))
            print('second start ok', flush=True)
            while True: time.sleep(0.05)
        """,
    }
    for name, body in scripts.items():
        path = bin_dir / name
        path.write_text(f'#!{sys.executable}\n' + textwrap.dedent(body))
        path.chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(root))
    return root


def graph(*nodes: dict, **options: object) -> dict:
    return {'graph': {'name': 'test', **options,
                      'nodes': [{'package': 'graph_pkg', 'ros_args': False, **n} for n in nodes]}}


def run_in_thread(launcher: GraphLauncher) -> tuple[threading.Thread, dict]:
    box: dict = {}
    thread = threading.Thread(target=lambda: box.setdefault('result', launcher.run()))
    thread.start()
    return thread, box


def test_starts_prefixes_logs_and_stops_on_request(prefix: Path, tmp_path: Path) -> None:
    spec = parse_graph(graph({'name': 'a', 'executable': 'talker', 'arguments': ['x', '${v}']},
                             {'name': 'b', 'executable': 'talker'}), {'v': 'seven'})
    echo = io.StringIO()
    launcher = GraphLauncher(spec, tmp_path / 'logs', echo=echo)
    thread, box = run_in_thread(launcher)
    time.sleep(1.0)
    launcher.request_stop()
    thread.join(timeout=10)
    result = box['result']
    assert result.success, result.message
    output = echo.getvalue()
    assert "[a] args ['x', 'seven']" in output
    assert '[b] tick' in output and '[a] bye' in output and '[b] bye' in output
    assert 'bye' in (tmp_path / 'logs' / 'a.log').read_text()
    assert [n.returncode for n in result.nodes] == [0, 0]


def test_dead_required_node_fails_graph_with_name_and_last_lines(prefix: Path,
                                                                 tmp_path: Path) -> None:
    spec = parse_graph(graph({'name': 'talker', 'executable': 'talker'},
                             {'name': 'sensor', 'executable': 'crasher'}), {})
    started = time.monotonic()
    result = GraphLauncher(spec, tmp_path, echo=None).run()
    assert time.monotonic() - started < 8.0
    assert not result.success and result.exit_code == 1
    assert result.failed_node == 'sensor'
    assert 'sensor' in result.message and 'exit code 3' in result.message
    assert 'fatal: sensor unplugged' in result.message
    talker = result.nodes[0]
    assert talker.returncode == 0, 'the others were stopped cleanly'


def test_restart_policy(prefix: Path, tmp_path: Path) -> None:
    marker = tmp_path / 'marker'
    spec = parse_graph(graph({'name': 'flaky', 'executable': 'flaky', 'arguments': [str(marker)],
                              'restart': 'on-failure', 'max_restarts': 2}), {})
    echo = io.StringIO()
    launcher = GraphLauncher(spec, tmp_path / 'logs', echo=echo)
    thread, box = run_in_thread(launcher)
    deadline = time.monotonic() + 10
    while 'second start ok' not in echo.getvalue() and time.monotonic() < deadline:
        time.sleep(0.05)
    launcher.request_stop()
    thread.join(timeout=10)
    assert box['result'].success, box['result'].message
    assert box['result'].nodes[0].restarts == 1
    assert 'restart 1/2' in echo.getvalue()


def test_not_required_node_may_die(prefix: Path, tmp_path: Path) -> None:
    spec = parse_graph(graph({'name': 'talker', 'executable': 'talker'},
                             {'name': 'sensor', 'executable': 'crasher', 'required': False}), {})
    launcher = GraphLauncher(spec, tmp_path, echo=None)
    thread, box = run_in_thread(launcher)
    time.sleep(1.2)
    launcher.request_stop()
    thread.join(timeout=10)
    assert box['result'].success


def test_exit_ends_graph_and_escalation(prefix: Path, tmp_path: Path) -> None:
    spec = parse_graph(graph({'name': 'stubborn', 'executable': 'stubborn'},
                             {'name': 'job', 'executable': 'job', 'exit_ends_graph': True},
                             shutdown_timeout=0.5), {})
    result = GraphLauncher(spec, tmp_path, echo=None).run()
    # The job ended the graph; the node that ignored SIGINT had to be terminated.
    assert not result.success
    assert 'stubborn' in result.message


def test_cli_forwards_sigint_and_exits_zero(prefix: Path, tmp_path: Path) -> None:
    graph_file = tmp_path / 'g.yaml'
    import yaml
    graph_file.write_text(yaml.safe_dump(graph({'name': 'a', 'executable': 'talker'},
                                               {'name': 'b', 'executable': 'talker'})))
    process = subprocess.Popen([*PSR, 'launch', str(graph_file), '--log-dir', str(tmp_path / 'l')],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=os.environ.copy())
    # SIGINT once both nodes run: earlier it would land in the CLI's start-up (a loaded
    # machine takes seconds to import it), which is not what this test is about.
    lines: list[str] = []
    assert process.stdout is not None
    reader = threading.Thread(target=lambda: lines.extend(iter(process.stdout.readline, '')))
    reader.start()
    deadline = time.monotonic() + 60.0
    while not all(any(line.startswith(f'[{n}] tick') for line in list(lines)) for n in 'ab'):
        assert time.monotonic() < deadline and process.poll() is None, ''.join(lines)
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    process.wait(timeout=15)
    reader.join(timeout=5)
    output = ''.join(lines)
    assert process.returncode == 0, output
    assert '[a] bye' in output and '[b] bye' in output and 'stopped cleanly' in output


def test_cli_reports_dead_node(prefix: Path, tmp_path: Path) -> None:
    graph_file = tmp_path / 'g.yaml'
    import yaml
    graph_file.write_text(yaml.safe_dump(graph({'name': 'sensor', 'executable': 'crasher'})))
    done = subprocess.run([*PSR, 'launch', str(graph_file), '--log-dir', str(tmp_path / 'l')],
                          capture_output=True, text=True, timeout=20)
    assert done.returncode == 1
    assert 'node sensor died with exit code 3' in done.stderr
    assert 'fatal: sensor unplugged' in done.stderr


@pytest.mark.parametrize('document, fragment', [
    ({'nodes': []}, 'top-level "graph:"'),
    ({'graph': {'nodes': []}}, 'graph.nodes'),
    ({'graph': {'nodes': [{'name': 'a'}]}}, 'graph.nodes[0].executable'),
    ({'graph': {'nodes': [{'name': 'a', 'executable': 'x', 'restart': 'sometimes'}]}},
     'graph.nodes[0].restart'),
    ({'graph': {'nodes': [{'name': 'a', 'executable': 'x', 'colour': 'red'}]}}, "['colour']"),
    ({'graph': {'nodes': [{'name': 'a', 'executable': 'x'}, {'name': 'a', 'executable': 'y'}]}},
     'duplicate'),
    ({'graph': {'nodes': [{'name': 'a', 'executable': 'x', 'arguments': ['${nope}']}]}},
     '${nope}'),
])
def test_graph_validation_names_the_key(document: dict, fragment: str) -> None:
    with pytest.raises(InputError, match=None) as error:
        parse_graph(document, {'config': '/c'}, 'my.yaml')
    assert fragment in str(error.value) and 'my.yaml' in str(error.value)
