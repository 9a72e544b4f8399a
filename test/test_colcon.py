"""The colcon route of a real ROS 2 install builds both packages into a runnable layout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_colcon_builds_both_packages_and_ros2_run_layout(tmp_path: Path) -> None:
    # Nothing here joins a ROS graph (`psr --help` only), so no test domain is needed.
    env = {**os.environ, 'AMENT_PREFIX_PATH': sys.prefix, 'CMAKE_PREFIX_PATH': sys.prefix,
           'PATH': f'{VENV_BIN}{os.pathsep}{os.environ["PATH"]}'}
    # The command the README gives for a workspace with this repository in src/.
    build = subprocess.run(
        [str(VENV_BIN / 'colcon'), '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(REPO), str(REPO / 'msg_defs'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
         '--cmake-args', f'-DPython3_EXECUTABLE={sys.executable}', '-DBUILD_TESTING=OFF'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    for package in ('psr_interfaces', 'psr_ros'):
        assert f'Finished <<< {package}' in build.stdout, build.stdout[-2000:]

    install = tmp_path / 'install'
    for package in ('psr_ros', 'psr_interfaces'):
        assert (install / package / 'share' / 'ament_index' / 'resource_index' / 'packages' /
                package).exists()
    site = install / 'psr_interfaces' / 'lib' / 'python3.11' / 'site-packages'
    assert (site / 'psr_interfaces' / 'msg' / '_rig_sample.py').exists()
    assert (install / 'psr_ros' / 'share' / 'psr_ros' / 'config').is_dir()

    from importlib.metadata import distribution
    executables = {ep.name for ep in distribution('psr_ros').entry_points
                   if ep.group == 'console_scripts'}
    lib = install / 'psr_ros' / 'lib' / 'psr_ros'
    assert {p.name for p in lib.iterdir()} == executables

    # Resolve and run from the colcon install exactly as `ros2 run psr_ros psr` would.
    run_env = {**env, 'AMENT_PREFIX_PATH': os.pathsep.join(
        [str(install / 'psr_ros'), str(install / 'psr_interfaces'), sys.prefix]),
        'PYTHONPATH': os.pathsep.join([str(install / 'psr_ros' / 'lib' / 'python3.11' /
                                           'site-packages'), str(site)])}
    probe = subprocess.run(
        [sys.executable, '-c',
         'from ament_index_python.packages import get_package_prefix as p;'
         'import psr_interfaces.msg as m, psr_ros;'
         'print(p("psr_ros")); print(m.__file__); print(psr_ros.__file__)'],
        env=run_env, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    prefix, interfaces_file, _ = probe.stdout.split()
    assert prefix == str(install / 'psr_ros')
    assert interfaces_file.startswith(str(site))
    done = subprocess.run([str(Path(prefix) / 'lib' / 'psr_ros' / 'psr'), '--help'],
                          env=run_env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
