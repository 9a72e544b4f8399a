"""package.xml declares every ROS package the code imports, and psr_interfaces what it builds on."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parent.parent
INTERFACES = REPO / 'msg_defs' / 'psr_interfaces'
# ROS packages that are neither interface packages nor necessarily in this environment's
# ament index (launch and launch_ros come with a full ROS install, not with the wheels).
ROS_CLIENT_PACKAGES = {'rclpy', 'launch', 'launch_ros', 'ament_index_python'}
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')


def imported_top_level_modules(*roots: Path) -> dict[str, list[str]]:
    """Every absolutely imported top-level module under `roots`, with the files importing it."""
    found: dict[str, list[str]] = {}
    for root in roots:
        for path in sorted(root.rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    found.setdefault(name.partition('.')[0], []).append(
                        str(path.relative_to(REPO)))
    return found


def is_ros_package(name: str) -> bool:
    """A ROS package: registered in this environment's ament index, or one by its name."""
    index = Path(sys.prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
    return (name in ROS_CLIENT_PACKAGES or name.endswith(ROS_SUFFIXES)
            or (index / name).exists())


def test_every_imported_ros_package_is_an_exec_depend() -> None:
    manifest = parse_package(REPO / 'package.xml')
    imports = imported_top_level_modules(REPO / 'psr_ros', REPO / 'launch')
    ros = {name for name in imports if is_ros_package(name) and name != manifest.name}
    assert {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'launch', 'launch_ros'} <= ros
    declared = {d.name for d in manifest.exec_depends}
    missing = {name: imports[name][0] for name in sorted(ros - declared)}
    assert not missing, f'package.xml lacks <exec_depend> for (name: first importer) {missing}'


def test_psr_interfaces_declares_what_its_cmake_and_messages_use() -> None:
    manifest = parse_package(INTERFACES / 'package.xml')
    cmake = (INTERFACES / 'CMakeLists.txt').read_text(encoding='utf-8')
    found = set(re.findall(r'find_package\((\w+)', cmake)) - {'Python3'}
    tools = {d.name for d in manifest.buildtool_depends}
    build = {d.name for d in manifest.build_depends} | tools
    assert not found - build, f'find_package without a build dependency: {found - build}'
    # Every package a field type comes from is needed to build and to use the messages.
    fields = set()
    for path in [*INTERFACES.glob('msg/*.msg'), *INTERFACES.glob('srv/*.srv')]:
        fields |= set(re.findall(r'^\s*(\w+)/\w+', path.read_text(encoding='utf-8'), re.M))
    assert fields, 'the messages use other packages (std_msgs/Header)'
    assert fields <= build & {d.name for d in manifest.exec_depends}
    dependencies = re.search(r'DEPENDENCIES ([\w ]+)', cmake)
    assert dependencies and fields <= set(dependencies.group(1).split())
