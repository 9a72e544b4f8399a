"""`psr analyze cbc` on a bag of CbcPoints written here, `psr cbc run` refusals, and the run
end to end on the emulated rig (tiny range, fast time scale)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from psr_ros.core.bag.types import psr_typestore
from psr_ros.core.cbc.report import KIND_CYCLE, KIND_EQUILIBRIUM, STABLE, UNSTABLE
from psr_ros.paths import executable_path

REPO = Path(__file__).resolve().parent.parent
HAWK = REPO / 'config' / 'rigs' / 'hawk_1dof.yaml'
CBC_POINT = 'psr_interfaces/msg/CbcPoint'
DEG = math.radians(1.0)


def write_points_bag(path: Path) -> Path:
    """Equilibria through a Hopf point and a cycle branch growing from it as A² ∝ (δe_H − δe)."""
    from rosbags.rosbag2 import Writer

    store = psr_typestore()
    point_type = store.types[CBC_POINT]
    header_type = store.types['std_msgs/msg/Header']
    time_type = store.types['builtin_interfaces/msg/Time']
    hopf = -7.5
    rows = [(0, KIND_EQUILIBRIUM, de, 12.5 + 1.2 * (-5 - de), 0.0, STABLE if de > hopf else
             UNSTABLE) for de in (-6.0, -6.6, -7.2, -7.8, -8.4, -9.0)]
    rows += [(1, KIND_CYCLE, hopf - (a / 0.57) ** 2, 16.0, a, STABLE)
             for a in (0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0, 3.5)]
    with Writer(path, version=9) as writer:
        connection = writer.add_connection('/psr/cbc/points', CBC_POINT, typestore=store)
        for i, (branch, kind, de, theta, amp, stability) in enumerate(rows):
            stamp = time_type(sec=100 + i, nanosec=0)
            message = point_type(
                header=header_type(stamp=stamp, frame_id=''), branch_id=branch, kind=kind,
                delta_e=de * DEG, delta_e_std_error=0.02 * DEG, theta=theta * DEG,
                amplitude=amp * DEG, amplitude_std_error=0.01 * DEG, omega=6.9,
                harmonics_cos=np.array([amp * DEG]), harmonics_sin=np.array([0.0]),
                residual=0.001 * DEG,
                noise_level=0.002 * DEG, stability=stability, rig_time=16.0)
            writer.write(connection, (100 + i) * 10**9, store.serialize_cdr(message, CBC_POINT))
    return path


def test_analyze_cbc_rebuilds_branches_and_finds_the_hopf_point(psr, tmp_path: Path) -> None:
    bag = write_points_bag(tmp_path / 'bag')
    code, out, err = psr('analyze', 'cbc', bag, '--out', tmp_path / 'analysis')
    assert code == 0, err
    report = json.loads((tmp_path / 'analysis' / 'cbc.json').read_text())
    assert [b['kind'] for b in report['branches']] == ['equilibrium', 'cycle']
    eq = report['branches'][0]['points']
    assert [p['delta_e_deg'] for p in eq] == sorted(p['delta_e_deg'] for p in eq)
    assert {'delta_e_deg', 'theta_deg', 'amplitude_deg', 'omega', 'stable',
            'residual'} <= set(eq[0])
    assert [p["stable"] for p in eq] == [False, False, False, True, True, True]
    hopf = [s for s in report['special_points'] if s['type'] == 'hopf_supercritical']
    assert len(hopf) == 1 and hopf[0]['delta_e_deg'] == pytest.approx(-7.5, abs=0.01)
    assert hopf[0]['standard_error_deg'] is not None
    assert (tmp_path / 'analysis' / 'cbc.png').stat().st_size > 10_000
    assert 'hopf_supercritical' in out


def test_analyze_cbc_names_a_missing_topic(psr, tmp_path: Path) -> None:
    bag = write_points_bag(tmp_path / 'bag')
    code, _, err = psr('analyze', 'cbc', bag, '--topic', '/psr/other', '--out', tmp_path / 'a')
    assert code == 2 and '/psr/other' in err and '/psr/cbc/points' in err


def test_run_refuses_bad_input_before_anything_starts(psr, tmp_path: Path) -> None:
    code, _, err = psr('cbc', 'run', '--port', '/dev/null', '--out', tmp_path / 'o')
    assert code == 2 and '--rig' in err
    code, _, err = psr('cbc', 'run', '--emulate', HAWK, '--to', '-45', '--out', tmp_path / 'o')
    assert code == 2 and '--to' in err and 'servo travel' in err
    data = yaml.safe_load(HAWK.read_text(encoding='utf-8'))
    data['rig']['cbc']['added_damping'] = 0.5
    weak = tmp_path / 'weak.yaml'
    weak.write_text(yaml.safe_dump(data), encoding='utf-8')
    code, _, err = psr('cbc', 'run', '--emulate', weak, '--out', tmp_path / 'o')
    assert code == 2 and 'too weak' in err
    assert not (tmp_path / 'o' / 'bag').exists(), 'nothing was brought up'


def _installed() -> bool:
    try:
        executable_path('psr_ros', 'cbc_node')
    except Exception:
        return False
    return True


@pytest.mark.skipif(not _installed(), reason='cbc_node is not installed: run `make setup`')
def test_run_end_to_end_on_the_emulated_rig(psr, tmp_path: Path, ros_domain: int,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_DOMAIN_ID', str(ros_domain))
    out = tmp_path / 'run'
    # 3x: the control loop closes through ROS with margin even with the other core busy.
    code, stdout, err = psr('cbc', 'run', '--emulate', HAWK, '--time-scale', '3', '--from',
                            '-5', '--to', '-6', '--settle', '1', '--equilibrium-record', '4',
                            '--out', out, '--quiet')
    assert code == 0, stdout + err
    report = json.loads((out / 'cbc.json').read_text())
    points = report['branches'][0]['points']
    assert len(points) >= 3 and report['success'], stdout
    # On failure the run's own words: how each side of the branch ended, and whether the bag
    # holds every point the node converged.
    assert min(p['delta_e_deg'] for p in points) < -5.9, stdout
    assert (out / 'cbc.png').is_file() and (out / 'bag').is_dir()
    assert os.environ['ROS_DOMAIN_ID'] == str(ros_domain)


@pytest.mark.skipif(not _installed(), reason='cbc_node is not installed: run `make setup`')
def test_sigterm_cancels_the_run_disarms_the_rig_and_stops_the_graph(
        ros_env: dict[str, str], tmp_path: Path) -> None:
    """SIGTERM used to kill the client and leave cbc_node driving the rig with nobody to
    cancel the run; it must end as Ctrl-C does: run canceled, rig disarmed, graph stopped."""
    import signal
    import subprocess
    import sys
    import time

    from psr_ros.core.bag.columns import read_columns

    out = tmp_path / 'run'
    run = subprocess.Popen(
        [sys.executable, '-m', 'psr_ros.cli.main', 'cbc', 'run', '--emulate', str(HAWK),
         '--time-scale', '3', '--from', '-5', '--to', '-8', '--settle', '1',
         '--equilibrium-record', '4', '--out', str(out), '--quiet'],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / 'bag').exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(8.0)   # the run is under way: the rig armed and stepping
        run.send_signal(signal.SIGTERM)
        output, _ = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
    assert 'canceling; the rig returns to safe' in output, output
    left = subprocess.run(['pgrep', '-f', str(tmp_path)], capture_output=True, text=True).stdout
    assert not left, f'graph processes left running: {left}'
    status = read_columns(out / 'bag').status
    armed = 1   # RigSample.STATUS_ARMED
    assert np.any(status & armed), 'the run had armed the rig'
    assert not status[-1] & armed, 'the rig was left armed'
