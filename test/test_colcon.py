"""The colcon route of a real ROS 2 install builds psr_ros into a runnable layout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_colcon_builds_psr_ros_into_the_ros2_run_layout(tmp_path: Path) -> None:
    """colcon finds both packages and builds psr_ros over psr_interfaces as an underlay.

    psr_interfaces is the ament_cmake package `make setup` has already built with its own
    CMakeLists (tools/build_interfaces.sh, the same configure-build-install colcon runs);
    building it a second time here would cost two minutes of C compiles and test nothing new.
    """
    # Nothing here joins a ROS graph (`psr --help` only), so no test domain is needed.
    env = {**os.environ, 'AMENT_PREFIX_PATH': sys.prefix, 'CMAKE_PREFIX_PATH': sys.prefix,
           'PATH': f'{VENV_BIN}{os.pathsep}{os.environ["PATH"]}'}
    base_paths = ['--base-paths', str(REPO), str(REPO / 'msg_defs')]
    listed = subprocess.run([str(VENV_BIN / 'colcon'), '--log-base', str(tmp_path / 'log'),
                             'list', *base_paths], cwd=tmp_path, env=env, capture_output=True,
                            text=True, timeout=120)
    assert listed.returncode == 0, listed.stderr
    packages = {line.split()[0]: line.split()[-1] for line in listed.stdout.splitlines()}
    assert packages == {'psr_interfaces': '(ros.ament_cmake)', 'psr_ros': '(ros.ament_python)'}

    # The README's build, with the interface package taken from the underlay.
    build = subprocess.run(
        [str(VENV_BIN / 'colcon'), '--log-base', str(tmp_path / 'log'), 'build',
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
         '--base-paths', str(REPO)],   # colcon does not look inside psr_ros for msg_defs
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    assert 'Finished <<< psr_ros' in build.stdout, build.stdout[-2000:]
    assert 'psr_interfaces' not in build.stdout, 'the underlay provides it'

    install = tmp_path / 'install'
    assert (install / 'psr_ros' / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'psr_ros').exists()
    assert (install / 'psr_ros' / 'share' / 'psr_ros' / 'config').is_dir()

    from importlib.metadata import distribution
    executables = {ep.name for ep in distribution('psr_ros').entry_points
                   if ep.group == 'console_scripts'}
    lib = install / 'psr_ros' / 'lib' / 'psr_ros'
    assert {p.name for p in lib.iterdir()} == executables

    # Resolve and run from the colcon install exactly as `ros2 run psr_ros psr` would.
    site = install / 'psr_ros' / 'lib' / 'python3.11' / 'site-packages'
    run_env = {**env, 'AMENT_PREFIX_PATH': os.pathsep.join([str(install / 'psr_ros'),
                                                            sys.prefix]),
               'PYTHONPATH': str(site)}
    probe = subprocess.run(
        [sys.executable, '-c',
         'from ament_index_python.packages import get_package_prefix as p;'
         'import psr_interfaces.msg as m, psr_ros;'
         'print(p("psr_ros")); print(p("psr_interfaces")); print(m.RigSample.__name__)'],
        env=run_env, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    prefix, interfaces_prefix, message = probe.stdout.split()
    assert prefix == str(install / 'psr_ros')
    assert (interfaces_prefix, message) == (sys.prefix, 'RigSample')
    done = subprocess.run([str(Path(prefix) / 'lib' / 'psr_ros' / 'psr'), '--help'],
                          env=run_env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
