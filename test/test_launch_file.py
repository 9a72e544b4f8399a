"""launch/psr_graph.launch.py turns a graph file into the same nodes `psr launch` starts.

There is no `launch`/`launch_ros` here, so minimal stand-ins record what the file builds.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent


class Recorded:
    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args, self.kwargs = args, kwargs


class FakeLaunchConfiguration(Recorded):
    value = ''

    def perform(self, context: object) -> str:
        return self.value


@pytest.fixture
def launch_module(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    share = tmp_path / 'share' / 'psr_ros'
    (share / 'config' / 'graphs').mkdir(parents=True)
    fakes = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
    }
    fakes['launch'].LaunchDescription = Recorded
    for name in ('DeclareLaunchArgument', 'ExecuteProcess', 'OpaqueFunction'):
        setattr(fakes['launch.actions'], name, type(name, (Recorded,), {}))
    fakes['launch.substitutions'].LaunchConfiguration = FakeLaunchConfiguration
    fakes['launch_ros.actions'].Node = type('Node', (Recorded,), {})
    for name, module in fakes.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('psr_graph_launch',
                                                  REPO / 'launch' / 'psr_graph.launch.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, 'get_package_share_directory', lambda package: str(share))
    monkeypatch.setattr(module, 'executable_path',
                        lambda package, exe: Path('/prefix/lib') / package / exe)
    return module, share


def test_graph_becomes_nodes_and_processes(launch_module) -> None:
    module, share = launch_module
    graph = {'graph': {'name': 'g', 'nodes': [
        {'name': 'emu', 'executable': 'rig_emulator', 'ros_args': False,
         'arguments': ['${config}/rigs/r.yaml']},
        {'name': 'daq', 'executable': 'daq_node', 'parameters': ['${config}/params/p.yaml'],
         'overrides': {'port': 'loop://'}, 'restart': 'on-failure'},
    ]}}
    (share / 'config' / 'graphs' / 'g.yaml').write_text(yaml.safe_dump(graph))
    description = module.generate_launch_description()
    declare, opaque = description.args[0]
    assert declare.args[0] == 'graph'
    FakeLaunchConfiguration.value = 'g'
    emulator, daq = opaque.kwargs['function'](context=None)
    assert type(emulator).__name__ == 'ExecuteProcess'
    assert emulator.kwargs['cmd'] == ['/prefix/lib/psr_ros/rig_emulator',
                                      f'{share}/config/rigs/r.yaml']
    assert type(daq).__name__ == 'Node'
    assert daq.kwargs['executable'] == 'daq_node' and daq.kwargs['name'] == 'daq'
    assert daq.kwargs['namespace'] == '/psr'
    assert daq.kwargs['parameters'] == [f'{share}/config/params/p.yaml', {'port': 'loop://'}]
    assert daq.kwargs['respawn'] is True
