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

from psr_ros.core.bag_columns import read_columns
from psr_ros.core.rig_config import load_rig_config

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
    commanded = np.flatnonzero(columns.delta_e_cmd > np.radians(4.0))
    # The commanded step lasts about 0.2 s of rig time. Under a loaded CI machine one edge
    # has been seen 18 ms off (a known scheduling issue); the identification below is the
    # accuracy check that matters.
    assert 0.17 <= columns.stamp[commanded[-1]] - columns.stamp[commanded[0]] <= 0.23
    out = tmp_path / 'ident'
    done = subprocess.run([*PSR, 'identify', str(bag), '--rig', str(RIG), '--out', str(out),
                           '--quiet', '--no-figures'], capture_output=True, text=True,
                          timeout=300, env={**os.environ})
    assert done.returncode == 0, done.stderr
    result = json.loads((out / 'derivatives.json').read_text())
    rig = load_rig_config(RIG)
    truth = rig.aero.as_dict()
    assert abs(result['delay']['value'] - rig.servo.delay) < 0.002
    for name in ('Cma', 'Cmq', 'Cme', 'CLa', 'CD0', 'k'):
        estimate = result['parameters'][name]['value']
        assert estimate == pytest.approx(truth[name], rel=0.02), name
    for name, estimate in result['parameters'].items():
        error = estimate['value'] - truth[name]
        assert abs(error) <= 4 * estimate['std_error'] + 1e-9, name
