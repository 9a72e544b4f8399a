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


class Context:
    """The launch context: the launch arguments given on the command line."""

    def __init__(self, **arguments: str) -> None:
        self.launch_configurations = dict(arguments)


class ProcessExited:
    def __init__(self, returncode: int) -> None:
        self.returncode = returncode


class FakeLaunchConfiguration(Recorded):
    value = ''

    def perform(self, context: object) -> str:
        return self.value


@pytest.fixture
def launch_module(monkeypatch: pytest.MonkeyPatch,
                  tmp_path: Path) -> tuple[types.ModuleType, Path]:
    share = tmp_path / 'share' / 'psr_ros'
    (share / 'config' / 'graphs').mkdir(parents=True)
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    fakes = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.event_handlers': types.ModuleType('launch.event_handlers'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
    }
    fakes['launch'].LaunchDescription = Recorded
    for name in ('DeclareLaunchArgument', 'ExecuteProcess', 'OpaqueFunction',
                 'RegisterEventHandler', 'Shutdown'):
        setattr(fakes['launch.actions'], name, type(name, (Recorded,), {}))
    fakes['launch.event_handlers'].OnProcessExit = type('OnProcessExit', (Recorded,), {})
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
    emulator, _, daq, _ = opaque.kwargs['function'](context=Context())
    assert type(emulator).__name__ == 'ExecuteProcess'
    assert emulator.kwargs['cmd'] == ['/prefix/lib/psr_ros/rig_emulator',
                                      f'{share}/config/rigs/r.yaml']
    assert type(daq).__name__ == 'Node'
    assert daq.kwargs['executable'] == 'daq_node' and daq.kwargs['name'] == 'daq'
    assert daq.kwargs['namespace'] == '/psr'
    assert daq.kwargs['parameters'] == [f'{share}/config/params/p.yaml', {'port': 'loop://'}]
    assert daq.kwargs['respawn'] is True


def test_every_graph_field_reaches_launch(launch_module) -> None:
    module, share = launch_module
    graph = {'graph': {'name': 'g', 'shutdown_timeout': 7.5, 'variables': {'scale': '1'},
                       'env': {'A': '1'}, 'nodes': [
        {'name': 'emu', 'executable': 'rig_emulator', 'ros_args': False,
         'arguments': ['--time-scale', '${scale}', '--port', '${run}/rig']},
        {'name': 'daq', 'executable': 'daq_node', 'restart': 'on-failure', 'max_restarts': 2},
        {'name': 'once', 'executable': 'impulse', 'required': False, 'exit_ends_graph': True},
    ]}}
    (share / 'config' / 'graphs' / 'g.yaml').write_text(yaml.safe_dump(graph))
    description = module.generate_launch_description()
    declared = {a.args[0]: a.kwargs for a in description.args[0][:-1]}
    assert set(declared) == {'graph', 'scale'}, 'graph variables are launch arguments'
    FakeLaunchConfiguration.value = 'g'
    emulator, emulator_exit, daq, daq_exit, once, once_exit = \
        description.args[0][-1].kwargs['function'](context=Context(scale='12'))
    cmd = emulator.kwargs['cmd']
    assert cmd[cmd.index('--time-scale') + 1] == '12'
    run_dir = Path(cmd[cmd.index('--port') + 1]).parent
    assert run_dir.is_dir() and (Path(module.os.environ['ROS_HOME']) / 'psr' / 'runs') in \
        run_dir.parents, 'run folders under ROS_HOME, not /tmp'
    for action in (emulator, daq, once):
        assert action.kwargs['sigterm_timeout'] == '7.5'
        assert action.kwargs['additional_env']['A'] == '1'
    assert daq.kwargs['respawn'] is True and daq.kwargs['respawn_max_retries'] == 2
    assert once.kwargs['respawn'] is False

    def reaction(handler: Recorded, returncode: int) -> object:
        on_exit = handler.args[0]
        return on_exit.kwargs['on_exit'](ProcessExited(returncode), None)

    # The required daq_node shuts the launch down only once its two restarts are used up.
    assert reaction(daq_exit, 1) is None and reaction(daq_exit, 1) is None
    (shutdown,) = reaction(daq_exit, 1)
    assert 'required node daq died' in shutdown.kwargs['reason']
    # A node that ends the graph on a clean exit; not required, so a crash leaves it be.
    assert 'finished' in reaction(once_exit, 0)[0].kwargs['reason']
    assert reaction(once_exit, 3) is None
