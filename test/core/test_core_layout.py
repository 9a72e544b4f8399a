"""The core's layering: every subpackage imports only what its docstring says it may."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import psr_ros

PACKAGE = Path(psr_ros.__file__).parent
CORE = PACKAGE / 'core'
SHARED = {'bifurcation_kind', 'progress', 'yaml_strict'}
OUTSIDE = ('psr_ros.nodes', 'psr_ros.cli', 'psr_ros.figures', 'psr_ros.demo', 'psr_ros.launcher',
           'psr_ros.graph', 'psr_ros.emulator', 'rclpy')


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f'{node.module}.{a.name}' for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def _allowed(package: Path) -> set[str]:
    doc = ast.get_docstring(ast.parse((package / '__init__.py').read_text(encoding='utf-8')))
    assert doc and 'May import:' in doc, f'{package.name}/__init__.py must say what it may import'
    return set(re.findall(r'core\.(\w+)', doc.split('May import:')[1]))


def test_each_subpackage_imports_only_what_it_declares() -> None:
    packages = sorted(p for p in CORE.iterdir() if (p / '__init__.py').is_file())
    assert {p.name for p in packages} >= {'rig', 'emulation', 'bag', 'limit_cycle', 'sweep',
                                         'derivatives', 'continuation', 'cbc'}
    for package in packages:
        allowed = _allowed(package) | SHARED | {package.name}
        for module in package.rglob('*.py'):
            for name in _imports(module):
                used = re.match(r'psr_ros\.core\.(\w+)', name)
                if used:
                    assert used.group(1) in allowed, \
                        f'{module.relative_to(PACKAGE)} imports {name}; its package may not'


def test_nothing_in_core_imports_ros_nodes_cli_or_figures() -> None:
    for module in CORE.rglob('*.py'):
        for name in _imports(module):
            assert not name.startswith(OUTSIDE), f'{module.relative_to(PACKAGE)} imports {name}'
