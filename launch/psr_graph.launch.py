"""ROS 2 launch file for real installs: runs a psr_ros graph file with launch_ros.

    ros2 launch psr_ros psr_graph.launch.py graph:=rig_hawk [time_scale:=4 ...]

The graph files in config/graphs/ are the one description of each graph; `psr launch` reads
the same files where `ros2 launch` is unavailable, and this file carries every field of theirs:
namespaces, parameters, `restart` (respawn) with `max_restarts`, `required` (its death after
the restarts ends the launch), `exit_ends_graph` (its clean exit ends the launch),
`shutdown_timeout` (SIGINT to SIGTERM) and the graph's `variables`, each a launch argument.
Run folders (sockets, generated files) go under $ROS_HOME/psr/runs (~/.ros by default).
"""

import os
import time
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    ExecuteProcess,
    OpaqueFunction,
    RegisterEventHandler,
    Shutdown,
)
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from psr_ros.graph import graph_variables, load_graph
from psr_ros.paths import executable_path

# Variables the launcher itself provides; the graph files' own ones become launch arguments.
LAUNCHER_VARIABLES = ('config', 'run', 'log')


def _config_dir() -> Path:
    return Path(get_package_share_directory('psr_ros')) / 'config'


def _run_dir(graph_name: str) -> Path:
    ros_home = Path(os.environ.get('ROS_HOME', Path.home() / '.ros'))
    run_dir = ros_home / 'psr' / 'runs' / f'{time.strftime("%Y%m%d-%H%M%S")}-{graph_name}'
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


def _exit_handler(node, action):
    """Shut the launch down as `psr launch` would when this process ends for good."""
    exits = {'count': 0}
    restarts = node.max_restarts if node.restart != 'never' else 0

    def on_exit(event, context):
        exits['count'] += 1
        if node.exit_ends_graph and event.returncode == 0:
            return [Shutdown(reason=f'{node.name} finished')]
        if node.required and exits['count'] > restarts:
            return [Shutdown(reason=f'required node {node.name} died (exit code '
                                    f'{event.returncode}) after {restarts} restart(s)')]
        return None

    return RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))


def _graph_actions(context, *args, **kwargs):
    config = _config_dir()
    name = LaunchConfiguration('graph').perform(context)
    path = Path(name) if Path(name).is_file() else config / 'graphs' / f'{name}.yaml'
    given = {key: value for key, value in context.launch_configurations.items()
             if key in graph_variables(path) and value != ''}
    run_dir = _run_dir(Path(name).stem)
    graph = load_graph(path, {**given, 'config': str(config), 'run': str(run_dir),
                              'log': str(run_dir)})
    timeouts = {'sigterm_timeout': str(graph.shutdown_timeout),
                'sigkill_timeout': str(graph.shutdown_timeout)}
    actions = []
    for node in graph.nodes:
        restart = {'respawn': node.restart != 'never',
                   'respawn_max_retries': node.max_restarts if node.restart != 'never' else 0}
        env = {**graph.env, **node.env} or None
        if node.ros_args:
            action = Node(
                package=node.package, executable=node.executable, name=node.name,
                namespace=f'/{node.namespace}', arguments=list(node.arguments),
                parameters=[*node.parameters, node.overrides], output='screen',
                additional_env=env, **restart, **timeouts)
        else:
            action = ExecuteProcess(
                cmd=[str(executable_path(node.package, node.executable)), *node.arguments],
                name=node.name, output='screen', additional_env=env, **restart, **timeouts)
        actions += [action, _exit_handler(node, action)]
    return actions


def generate_launch_description():
    graphs = sorted((_config_dir() / 'graphs').glob('*.yaml'))
    variables = {}
    for graph in graphs:
        for key, default in graph_variables(graph).items():
            variables.setdefault(key, []).append(f'{graph.stem}: {default}')
    arguments = [DeclareLaunchArgument('graph', default_value='rig_hawk',
                                       description='graph file, or the name of one in '
                                                   'config/graphs/')]
    arguments += [DeclareLaunchArgument(key, default_value='',
                                        description='graph variable (empty: the graph\'s '
                                                    f'default; {", ".join(defaults)})')
                  for key, defaults in sorted(variables.items())
                  if key not in LAUNCHER_VARIABLES]
    return LaunchDescription([*arguments, OpaqueFunction(function=_graph_actions)])
