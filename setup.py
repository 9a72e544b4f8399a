"""ament_python package psr_ros: the rig nodes, the offline analysis core and the `psr` tool."""

from __future__ import annotations

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = 'psr_ros'
HERE = Path(__file__).parent

# Every executable `ros2 run psr_ros <name>` can start. setup.cfg puts them in lib/psr_ros.
EXECUTABLES = {
    'psr': 'psr_ros.cli.main:main',
    'rig_emulator': 'psr_ros.emulator:main',
    'daq_node': 'psr_ros.nodes.daq_node:main',
    'recorder_node': 'psr_ros.nodes.recorder_node:main',
    'fit_node': 'psr_ros.nodes.fit_node:main',
    'estimator_node': 'psr_ros.nodes.estimator_node:main',
    'sweep_node': 'psr_ros.nodes.sweep_node:main',
    'cbc_node': 'psr_ros.nodes.cbc_node:main',
}


def tree_data_files(top: str) -> list[tuple[str, list[str]]]:
    """List every file below `top` for installation under share/psr_ros/, keeping sub-folders."""
    entries: dict[str, list[str]] = {}
    for path in sorted((HERE / top).rglob('*')):
        if path.is_file() and '__pycache__' not in path.parts:
            relative = path.relative_to(HERE)
            entries.setdefault(f'share/{PACKAGE}/{relative.parent}', []).append(str(relative))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        *tree_data_files('config'),
        *tree_data_files('launch'),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='psr_ros maintainers',
    maintainer_email='maintainers@psr-ros.org',
    description='Pendulum support rig operation, bifurcation analysis, derivative estimation.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
    },
)
