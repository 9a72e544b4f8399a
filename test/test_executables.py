"""Every executable starts as `ros2 run psr_ros <exe> --ros-args ...` would, and stops cleanly."""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import time
from importlib.metadata import distribution
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix

REPO = Path(__file__).resolve().parent.parent


def declared_executables() -> dict[str, str]:
    """The EXECUTABLES table of setup.py, read without running setup()."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for statement in tree.body:
        if isinstance(statement, ast.Assign) and getattr(statement.targets[0], 'id', '') == \
                'EXECUTABLES':
            return ast.literal_eval(statement.value)
    raise AssertionError('setup.py has no EXECUTABLES table')


EXECUTABLES = declared_executables()
# How each executable comes up on its own: its arguments, and what shows it is up (a node name
# in the ROS graph, or a line of its output for plain processes).
STARTUPS: dict[str, tuple[list[str], str]] = {
    'rig_emulator': (['{repo}/config/rigs/hawk_1dof.yaml', '--port', '{tmp}/rig'], 'rig emulator:'),
    'daq_node': ([], 'node'),  # no rig on its default port: it comes up and keeps retrying
    'recorder_node': (['--ros-args', '-p', 'output:={tmp}/bag'], 'node'),
    'fit_node': (['--ros-args', '-p', 'report_dir:={tmp}/reports'], 'node'),
    'estimator_node': ([], 'node'),
    'sweep_node': ([], 'node'),
    'cbc_node': ([], 'node'),
}


def ament_env(ros_env: dict[str, str]) -> dict[str, str]:
    return {**ros_env, 'AMENT_PREFIX_PATH': sys.prefix}


def test_installed_executables_match_setup() -> None:
    installed = {ep.name for ep in distribution('psr_ros').entry_points
                 if ep.group == 'console_scripts'}
    assert installed == set(EXECUTABLES), 'run `make setup` after changing setup.py'


@pytest.mark.parametrize('name', sorted(EXECUTABLES))
def test_resolves_through_ament_index(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('AMENT_PREFIX_PATH', sys.prefix)
    path = Path(get_package_prefix('psr_ros')) / 'lib' / 'psr_ros' / name
    assert os.access(path, os.X_OK), f'{path} is not executable'


def start_like_ros2_run(name: str, extra: list[str], env: dict[str, str]) -> subprocess.Popen:
    previous = os.environ.get('AMENT_PREFIX_PATH')
    os.environ['AMENT_PREFIX_PATH'] = env['AMENT_PREFIX_PATH']
    try:
        path = Path(get_package_prefix('psr_ros')) / 'lib' / 'psr_ros' / name
    finally:
        if previous is None:
            os.environ.pop('AMENT_PREFIX_PATH')
        else:
            os.environ['AMENT_PREFIX_PATH'] = previous
    return subprocess.Popen([str(path), *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)


def wait_for_line(process: subprocess.Popen, needle: str, timeout: float) -> list[str]:
    """Read output lines until one contains `needle` (or the process ends / time runs out)."""
    import selectors

    lines: list[str] = []
    selector = selectors.DefaultSelector()
    assert process.stdout is not None
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not selector.select(timeout=0.2):
            if process.poll() is not None:
                break
            continue
        line = process.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        if needle in line:
            break
    return lines


def test_every_node_has_a_startup_check() -> None:
    assert set(STARTUPS) == set(EXECUTABLES) - {'psr'}


@pytest.mark.parametrize('name', sorted(STARTUPS))
def test_node_starts_with_ros_args_and_exits_zero_on_sigint(name: str, ros, ros_env: dict[str, str],
                                                            tmp_path: Path) -> None:
    arguments, up_sign = STARTUPS[name]
    arguments = [argument.format(tmp=tmp_path, repo=REPO) for argument in arguments]
    process = start_like_ros2_run(
        name, [*arguments, '--ros-args', '-r', f'__node:=test_{name}', '-r', '__ns:=/psr_test'],
        ament_env(ros_env))
    try:
        lines: list[str] = []
        if up_sign == 'node':
            def node_is_up() -> bool:
                names = ros.probe.get_node_names_and_namespaces()
                return (f'test_{name}', '/psr_test') in names or process.poll() is not None
            ros.spin_until(node_is_up, timeout=40.0)
        else:
            lines = wait_for_line(process, up_sign, timeout=20.0)
            assert any(up_sign in line for line in lines), '\n'.join(lines)
        assert process.poll() is None, f'{name} exited early:\n' + process.communicate()[0]
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=15)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, '\n'.join(lines) + output
    assert 'Traceback' not in output


def test_psr_tool_help_through_ament_index(ros_env: dict[str, str]) -> None:
    process = start_like_ros2_run('psr', ['--help'], ament_env(ros_env))
    output, _ = process.communicate(timeout=30)
    assert process.returncode == 0
    assert 'launch' in output
