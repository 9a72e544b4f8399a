"""Gatto's test through the whole graph: impulse on the emulated 2-DOF rig, record, identify."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.bag.columns import read_columns
from psr_ros.core.rig.config import load_rig_config
from psr_ros.demo import (
    DERIVATIVE_TOLERANCE,
    RESOLVED_FRACTION,
    WELL_DETERMINED,
    derivative_check,
)

REPO = Path(__file__).resolve().parent.parent
PSR = [sys.executable, '-m', 'psr_ros.cli.main']
RIG = REPO / 'config' / 'rigs' / 'm2370_2dof.yaml'


@pytest.mark.slow
def test_impulse_from_the_graph_identifies_the_emulator(ros_env: dict[str, str],
                                                         tmp_path: Path) -> None:
    logs = tmp_path / 'logs'
    graph = subprocess.Popen([*PSR, 'launch', 'rig_m2370', '--log-dir', str(logs), '--quiet'],
                             env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    try:
        time.sleep(3.0)
        impulse = subprocess.run([*PSR, 'rig', 'impulse', '--amplitude', '10', '--duration',
                                  '0.2', '--record-time', '15'], env=ros_env,
                                 capture_output=True, text=True, timeout=120)
        assert impulse.returncode == 0, impulse.stderr
    finally:
        graph.send_signal(signal.SIGINT)
        output, _ = graph.communicate(timeout=60)
    assert graph.returncode == 0, output
    bag = logs / 'impulse_bag'
    columns = read_columns(bag)
    assert np.all(np.diff(columns.seq.astype(np.int64)) == 1), 'no lost samples at 1 kHz'
    # The command in force at the rig ramps at the servo's rate limit on both edges, so the
    # step is 0.2 s of rig time between its crossings of the mid level (trim + 5 deg).
    trim = float(np.median(columns.delta_e_cmd[:200]))
    high = np.flatnonzero(columns.delta_e_cmd > trim + np.radians(5.0))
    assert high.size and np.all(np.diff(high) == 1), 'one step'
    rise, fall = high[0], high[-1] + 1
    length = columns.stamp[fall] - columns.stamp[rise]
    # The rig applies a command when its frame arrives, so a host that stalls while it
    # processes an edge's samples delays that edge by the stall. The recorder's receive
    # time bounds when the driver had processed a sample: allow that measured lag.
    lag = (columns.log_time - columns.header_stamp_ns) * 1e-9

    def lag_before(index: int) -> float:
        return float(lag[np.searchsorted(columns.stamp, columns.stamp[index] - 0.15):
                         index + 1].max())

    host_lag = max(lag_before(rise), lag_before(fall))
    driver_log = (logs / 'daq_node.log').read_text()
    assert abs(length - 0.2) <= 0.005 + host_lag, (
        f'step of {length:.4f} s with a host lag of {host_lag * 1e3:.1f} ms at its edges; '
        f'driver log:\n{driver_log}')
    out = tmp_path / 'ident'
    done = subprocess.run([*PSR, 'identify', str(bag), '--rig', str(RIG), '--out', str(out),
                           '--quiet', '--no-figures'], capture_output=True, text=True,
                          timeout=300, env={**os.environ})
    assert done.returncode == 0, done.stderr
    result = json.loads((out / 'derivatives.json').read_text())
    rig = load_rig_config(RIG)
    truth = rig.aero.as_dict()
    assert abs(result['delay']['value'] - rig.servo.delay) < 0.002
    for name in WELL_DETERMINED:
        estimate = result['parameters'][name]
        within, how = derivative_check(estimate['value'], estimate['std_error'], truth[name])
        assert within, f'{name}: {how}'
    # The pitch derivatives and CD0 are resolved far inside 2 % and get the 2 % check; k (and
    # CLa, at about 0.7 %, on some records) is checked against its error bar.
    resolved = {name for name in WELL_DETERMINED if result['parameters'][name]['std_error']
                <= RESOLVED_FRACTION * DERIVATIVE_TOLERANCE * abs(truth[name])}
    assert {'Cma', 'Cmq', 'Cme', 'CD0'} <= resolved
    for name, estimate in result['parameters'].items():
        error = estimate['value'] - truth[name]
        assert abs(error) <= 4 * estimate['std_error'] + 1e-9, name
