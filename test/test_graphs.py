"""Shipped graphs: valid, made of real executables, and the rig graph runs end to end."""

from __future__ import annotations

import signal
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest
from psr_interfaces.msg import RigSample

from psr_ros.graph import load_graph

REPO = Path(__file__).resolve().parent.parent
GRAPHS = sorted((REPO / 'config' / 'graphs').glob('*.yaml'))


@pytest.mark.parametrize('path', GRAPHS, ids=lambda p: p.stem)
def test_shipped_graph_is_valid(path: Path) -> None:
    executables = {ep.name for ep in distribution('psr_ros').entry_points
                   if ep.group == 'console_scripts'}
    graph = load_graph(path, {'config': str(REPO / 'config'), 'run': '/r', 'log': '/l'})
    for node in graph.nodes:
        assert node.executable in executables, f'{path.name}: {node.name}'
        for parameters_file in node.parameters:
            assert Path(parameters_file).is_file(), parameters_file
        for argument in node.arguments:
            if argument.endswith('.yaml'):
                assert Path(argument).is_file(), argument


def test_rig_graph_streams_samples_and_stops_cleanly(ros, ros_env: dict[str, str],
                                                     tmp_path: Path) -> None:
    samples = ros.collect(RigSample, '/psr/rig/sample')
    launcher = subprocess.Popen(
        [sys.executable, '-m', 'psr_ros.cli.main', 'launch', 'rig_hawk', '--var', 'time_scale=4',
         '--log-dir', str(tmp_path / 'logs')], env=ros_env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        assert ros.wait_for_messages(samples, 200, timeout=30), 'no samples from the graph'
    finally:
        launcher.send_signal(signal.SIGINT)
        output, _ = launcher.communicate(timeout=30)
    assert launcher.returncode == 0, output
    assert '[rig_emulator] rig emulator: hawk_1dof' in output
    assert '[daq_node]' in output and 'stopped cleanly' in output
    assert (tmp_path / 'logs' / 'daq_node.log').read_text()


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['ctrl_c', 'sigterm'])
def test_ctrl_c_or_sigterm_stops_the_demo_and_its_graph(ros_env: dict[str, str], tmp_path: Path,
                                                        signum: int) -> None:
    """Ctrl-C or SIGTERM in the middle of the sweep ends the demo (exit 130) and every node of
    its graph: nothing is left driving the emulated rig (SIGTERM left them all running)."""
    demo = subprocess.Popen(
        [sys.executable, '-m', 'psr_ros.cli.main', 'demo', '--out', str(tmp_path)],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    try:
        assert demo.stdout is not None
        for line in demo.stdout:
            lines.append(line)
            if 'starting the sweep' in line:
                break
        demo.send_signal(signum)
        output, _ = demo.communicate(timeout=40)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 130, ''.join(lines) + output
    left = subprocess.run(['pgrep', '-f', str(tmp_path)], capture_output=True, text=True).stdout
    assert not left, f'graph processes left running: {left}'
