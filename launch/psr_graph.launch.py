"""ROS 2 launch file for real installs: runs a psr_ros graph file with launch_ros.

    ros2 launch psr_ros psr_graph.launch.py graph:=rig_hawk

The graph files in config/graphs/ are the one description of each graph; `psr launch` reads
the same files where `ros2 launch` is unavailable.
"""

import tempfile
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from psr_ros.graph import load_graph
from psr_ros.paths import executable_path


def _graph_actions(context, *args, **kwargs):
    config = Path(get_package_share_directory('psr_ros')) / 'config'
    name = LaunchConfiguration('graph').perform(context)
    path = Path(name) if Path(name).is_file() else config / 'graphs' / f'{name}.yaml'
    run_dir = tempfile.mkdtemp(prefix='psr_run_')
    graph = load_graph(path, {'config': str(config), 'run': run_dir, 'log': run_dir})
    actions = []
    for node in graph.nodes:
        if node.ros_args:
            actions.append(Node(
                package=node.package, executable=node.executable, name=node.name,
                namespace=f'/{node.namespace}', arguments=list(node.arguments),
                parameters=[*node.parameters, node.overrides], output='screen',
                respawn=node.restart != 'never', additional_env=node.env or None))
        else:
            actions.append(ExecuteProcess(
                cmd=[str(executable_path(node.package, node.executable)), *node.arguments],
                name=node.name, output='screen', respawn=node.restart != 'never',
                additional_env=node.env or None))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('graph', default_value='rig_hawk',
                              description='graph file, or the name of one in config/graphs/'),
        OpaqueFunction(function=_graph_actions),
    ])
