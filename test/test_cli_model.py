"""`psr model simulate | attractors | cm-surface` through the real `psr` entry point."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from psr_ros.cli import model
from psr_ros.errors import PsrWarning

CM_PER_THETA_DDOT = 0.0343 / (0.5 * 1.225 * 20.0**2 * 0.078 * 0.135)
Run = Callable[..., tuple[int, str, str]]


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline='') as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array(rows[1:], dtype=float)


def test_simulate_writes_csv_in_degrees(psr: Run, tmp_path: Path) -> None:
    out = tmp_path / 'sim'
    code, stdout, _ = psr('model', 'simulate', '--delta-e', '-20', '--theta0', '29.2',
                          '--q0', '0', '--t-end', '3', '--dt', '0.01', '--out', out)
    assert code == 0 and str(out / 'simulation.csv') in stdout
    header, data = read_csv(out / 'simulation.csv')
    assert header == ['t', 'delta_e', 'theta', 'q', 'theta_ddot', 'cm']
    t, de, theta, q, acc, cm = data.T
    assert t.size == 301
    np.testing.assert_allclose(t, np.arange(301) * 0.01, atol=1e-9)
    assert np.all(de == -20.0)
    # On the 6.4-deg cycle about the 22.8-deg trim at 8.6 rad/s, in degrees.
    assert (theta[0], q[0]) == (pytest.approx(29.2), 0.0)
    assert theta.max() == pytest.approx(22.8 + 6.4, abs=0.01)
    assert theta.min() == pytest.approx(22.8 - 6.4, abs=0.01)  # sampled at 100 Hz
    assert np.abs(q).max() == pytest.approx(6.4 * 8.6, rel=1e-3)
    assert np.abs(acc).max() == pytest.approx(6.4 * 8.6**2, rel=1e-3)
    np.testing.assert_allclose(cm, CM_PER_THETA_DDOT * np.radians(acc), rtol=1e-8, atol=1e-12)
    assert (out / 'simulation.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_schedule_steps_delta_e_at_each_row_time(psr: Run, tmp_path: Path) -> None:
    schedule = tmp_path / 'schedule.csv'
    schedule.write_text('t,delta_e\n0.5,-15\n1.25,-22.5\n')
    out = tmp_path / 'sim'
    code, _, err = psr('model', 'simulate', '--delta-e', '-20', '--delta-e-schedule', schedule,
                       '--theta0', '25', '--t-end', '2', '--dt', '0.05', '--out', out,
                       '--no-figures')
    assert code == 0, err
    assert 'warning' not in err   # the shipped table declares every event
    assert not (out / 'simulation.png').exists()
    _, data = read_csv(out / 'simulation.csv')
    t, de = data[:, 0], data[:, 1]
    expected = np.where(t < 0.5 - 1e-9, -20.0, np.where(t < 1.25 - 1e-9, -15.0, -22.5))
    np.testing.assert_array_equal(de, expected)
    assert de[10] == -15.0 and de[25] == -22.5   # t = 0.5 s and 1.25 s: the new value


def test_attractors_at_minus_20_and_minus_15(psr: Run) -> None:
    code, out, _ = psr('model', 'attractors', '--delta-e', '-20', '--json')
    assert code == 0
    doc = json.loads(out)
    assert doc['delta_e_deg'] == -20.0
    kinds = [(a['kind'], a['centre_deg'], a['amplitude_deg']) for a in doc['attractors']]
    assert kinds == [('fixed_point', pytest.approx(22.8), 0.0),
                     ('limit_cycle', pytest.approx(22.8), pytest.approx(6.4))]

    code, out, _ = psr('model', 'attractors', '--delta-e', '-15', '--json')
    doc = json.loads(out)
    assert [(a['kind'], a['centre_deg'], a['amplitude_deg']) for a in doc['attractors']] == \
        [('limit_cycle', pytest.approx(20.9), pytest.approx(5.5))]

    code, out, _ = psr('model', 'attractors', '--delta-e', '-20')
    assert code == 0
    assert 'fixed_point' in out and 'limit_cycle' in out and '6.400' in out


FIG10_TABLE = """\
limit_cycle_model:
  a_max_deg: 20.0
  rows:
    - {delta_e_deg: 0.0, trim_deg: 0.0, omega: 6.0, k: 1.0, sets: [[0.0, U], [5.0, S]]}
    - {delta_e_deg: -1.0, trim_deg: 0.0, omega: 6.0, k: 1.0, sets: [[0.0, S]]}
"""


def test_fig10_rows_only_table_warns_once_per_run(psr: Run, tmp_path: Path) -> None:
    table = tmp_path / 'fig10.yaml'
    table.write_text(FIG10_TABLE)
    schedule = tmp_path / 'schedule.csv'
    schedule.write_text('t,delta_e\n5,-1\n')
    out = tmp_path / 'sim'
    code, _, err = psr('model', 'simulate', '--table', table, '--delta-e', '0',
                       '--delta-e-schedule', schedule, '--theta0', '15', '--t-end', '20',
                       '--out', out, '--no-figures')
    assert code == 0, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'psr model: warning: {table}: rows '
                                                   'delta_e_deg=-1 and delta_e_deg=0: ')
    assert 'supercritical Hopf at delta_e_deg=-0.5' in err
    assert 'add under bifurcations: {delta_e_deg: -0.5, kind: hopf, cycles_on: higher}' in err
    _, data = read_csv(out / 'simulation.csv')
    t, theta = data[:, 0], data[:, 2]
    assert np.abs(theta[(t > 4.0) & (t < 5.0)]).max() == pytest.approx(5.0, abs=0.05)
    assert np.abs(theta[t > 17.0]).max() < 0.05
    # Every run says it again, once, in the same process too.
    for _ in range(2):
        code, stdout, err = psr('model', 'attractors', '--table', table, '--delta-e', '-0.25')
        assert code == 0 and '2.500' in stdout
        assert err.count('warning:') == 1 and 'supercritical Hopf' in err


def test_each_distinct_warning_once_per_run(capsys: pytest.CaptureFixture[str]) -> None:
    from psr_ros.cli.main import _warnings_once

    with _warnings_once('psr model'):
        for text in ('a', 'a', 'b', 'a'):
            warnings.warn(PsrWarning(text), stacklevel=1)
    assert capsys.readouterr().err == 'psr model: warning: a\npsr model: warning: b\n'


def test_cm_surface_writes_png(psr: Run, tmp_path: Path) -> None:
    out = tmp_path / 'surface'
    code, stdout, err = psr('model', 'cm-surface', '--delta-e', '-20', '--out', out,
                            '--points', '31')
    assert code == 0, err
    figure = out / 'cm_surface.png'
    assert str(figure) in stdout
    assert figure.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and figure.stat().st_size > 20_000
    # The average theta-gradient is the model's C_m_alpha = -I omega^2 / (qbar S c).
    slope = float(stdout.split('dCm/dtheta = ')[1].split()[0])
    assert slope == pytest.approx(-CM_PER_THETA_DDOT * 8.6**2, rel=0.05)


@pytest.mark.parametrize(('argv', 'named'), [
    (['simulate', '--delta-e', '-20', '--theta0', '25', '--t-end', '1', '--dt', '-0.01'],
     '--dt'),
    (['simulate', '--delta-e', '-20', '--theta0', '25', '--t-end', '0'], '--t-end'),
    (['simulate', '--delta-e', '5', '--theta0', '25', '--t-end', '1'], '--delta-e'),
    (['simulate', '--delta-e', '-20', '--theta0', 'abc', '--t-end', '1'], '--theta0'),
    (['simulate', '--delta-e', '-20', '--theta0', '25', '--t-end', '1',
      '--delta-e-schedule', '{tmp}/missing.csv'], '--delta-e-schedule'),
    (['simulate', '--delta-e', '-20', '--theta0', '25', '--t-end', '1',
      '--rig', '{tmp}/missing.yaml'], '--rig'),
    (['attractors', '--delta-e', '-20', '--table', '{tmp}/missing.yaml'], '--table'),
    (['attractors', '--delta-e', 'nan'], '--delta-e'),
    (['attractors'], '--delta-e'),
    (['cm-surface', '--delta-e', '-30', '--out', '{tmp}/s'], '--delta-e'),
])
def test_bad_input_exits_2_naming_the_argument(psr: Run, tmp_path: Path, argv: list[str],
                                               named: str) -> None:
    argv = [a.format(tmp=tmp_path) for a in argv]
    if argv[0] == 'simulate':
        argv += ['--out', str(tmp_path / 'out')]
    code, _, err = psr('model', *argv)
    assert code == 2
    assert named in err
    assert 'Traceback' not in err
    assert not (tmp_path / 'out').exists()


def test_bad_schedule_rows_are_named(psr: Run, tmp_path: Path) -> None:
    schedule = tmp_path / 'schedule.csv'
    schedule.write_text('t,delta_e\n1.0,-15\n0.5,-20\n')
    code, _, err = psr('model', 'simulate', '--delta-e', '-20', '--delta-e-schedule', schedule,
                       '--theta0', '25', '--t-end', '2', '--out', tmp_path / 'o')
    assert code == 2 and '--delta-e-schedule' in err and 'line 3' in err


def test_model_group_accepts_subcommands_from_other_modules() -> None:
    import argparse

    parser = argparse.ArgumentParser(prog='psr')
    subparsers = parser.add_subparsers(dest='command', required=True)
    extra = model.model_subparsers(subparsers).add_parser('build')
    extra.set_defaults(handler=lambda args: 7)
    model.register(subparsers)
    args = parser.parse_args(['model', 'build'])
    assert args.handler(args) == 7
    assert parser.parse_args(['model', 'attractors', '--delta-e', '-20']).handler is \
        model.handle_attractors


def test_psr_model_as_a_subprocess(tmp_path: Path) -> None:
    command = [sys.executable, '-m', 'psr_ros.cli.main']
    done = subprocess.run([*command, 'model', 'attractors', '--delta-e', '-20', '--json'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert [a['kind'] for a in json.loads(done.stdout)['attractors']] == \
        ['fixed_point', 'limit_cycle']
    bad = subprocess.run([*command, 'model', 'attractors', '--delta-e', '12'],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and '--delta-e' in bad.stderr
    table = tmp_path / 'fig10.yaml'
    table.write_text(FIG10_TABLE)
    warned = subprocess.run([*command, 'model', 'attractors', '--table', str(table),
                             '--delta-e', '-1'], capture_output=True, text=True, timeout=60)
    assert warned.returncode == 0, warned.stderr
    assert warned.stderr.startswith('psr model: warning: ') and warned.stderr.count('\n') == 1
