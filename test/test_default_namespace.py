"""A node started alone is under /psr, as in a graph; a __ns remapping still wins."""

from __future__ import annotations

from pathlib import Path

import pytest
from rclpy.parameter import Parameter

from psr_ros.graph import NodeSpec
from psr_ros.launcher import node_command
from psr_ros.nodes.daq_node import DaqNode
from psr_ros.nodes.estimator_node import EstimatorNode
from psr_ros.nodes.impulse_client import ImpulseClient, ImpulseRequest
from psr_ros.nodes.recorder_node import RecorderNode
from psr_ros.nodes.sweep_node import SweepNode


@pytest.fixture
def daq_overrides(tmp_path: Path) -> list[Parameter]:
    return [Parameter('port', value=str(tmp_path / 'nowhere'))]


@pytest.mark.parametrize('factory', [DaqNode, SweepNode, EstimatorNode])
def test_a_node_alone_is_under_psr(ros, factory, daq_overrides) -> None:
    overrides = daq_overrides if factory is DaqNode else []
    node = ros.add(factory(context=ros.context, parameter_overrides=overrides))
    assert node.get_namespace() == '/psr'
    names = {name for name, _ in node.get_publisher_names_and_types_by_node(
        node.get_name(), node.get_namespace())}
    assert names and all(n.startswith('/psr/') or n in ('/diagnostics', '/rosout',
                                                          '/parameter_events', '/clock')
                         for n in names), names


def test_ns_remapping_wins(ros, daq_overrides) -> None:
    node = ros.add(DaqNode(context=ros.context, parameter_overrides=daq_overrides,
                           cli_args=['--ros-args', '-r', '__ns:=/lab']))
    assert node.get_namespace() == '/lab'
    topics = {name for name, _ in node.get_publisher_names_and_types_by_node('daq_node', '/lab')}
    assert '/lab/rig/sample' in topics


def test_the_impulse_client_and_the_recorder_default_to_psr(ros, tmp_path: Path) -> None:
    client = ros.add(ImpulseClient(ImpulseRequest(0.1, 0.2), context=ros.context))
    assert client.get_namespace() == '/psr'
    recorder = ros.add(RecorderNode(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))]))
    assert recorder.get_namespace() == '/psr'


def test_a_root_node_of_a_graph_is_remapped_to_the_root(tmp_path: Path) -> None:
    spec = NodeSpec(name='daq_node', executable='daq_node', namespace='')
    command = node_command(spec, tmp_path)
    assert command[command.index('__ns:=/') - 1] == '-r'
