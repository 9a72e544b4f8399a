"""CLI tests: `psr analyze sweep|phase`, `psr model build|validate` on emulated bags."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import pytest
from helpers.sweep_cases import write_bag_with_sweep_status

from psr_ros.cli import analyze, model, model_build
from psr_ros.core.emulation.sweep_simulation import (
    SweepProfile,
    simulate_record,
    write_bag,
)
from psr_ros.core.limit_cycle.table import load_table
from psr_ros.errors import AnalysisError, PsrError

DEG = math.pi / 180.0


def run(argv: list[str]) -> int:
    """Parse and dispatch like psr_ros.cli.main with the analysis commands registered."""
    parser = argparse.ArgumentParser(prog='psr')
    sub = parser.add_subparsers(dest='command', required=True)
    for module in (model, analyze, model_build):
        module.register(sub)
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # argparse rejects an argument (exit 2)
        return int(stop.code or 0)
    try:
        return args.handler(args)
    except PsrError as error:
        return error.exit_code


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A fast round-trip sweep (0 -> -25 -> 0 at 0.05 deg/s) and a dwell record, as bags."""
    root = tmp_path_factory.mktemp('bags')
    sweep = simulate_record(SweepProfile.round_trip(0.0, -25.0 * DEG, 0.05 * DEG), seed=3)
    dwell = simulate_record(SweepProfile.steps([-15.0 * DEG, -20.0 * DEG, -22.0 * DEG], 30.0),
                            seed=4)
    return {'sweep': write_bag(sweep, root / 'sweep'),
            'dwell': write_bag(dwell, root / 'dwell', storage='sqlite3')}


def test_analyze_sweep_writes_json_and_png(bags: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / 'out'
    assert run(['analyze', 'sweep', str(bags['sweep']), '--out', str(out), '--bin', '0.5',
                '--q-tol', '2']) == 0
    doc = json.loads((out / 'bifurcation.json').read_text())
    assert (out / 'bifurcation.png').stat().st_size > 10_000
    assert doc['points'] and {p['kind'] for p in doc['points']} == {
        'fixed_point', 'cycle_max', 'cycle_min'}
    types = {(b['type'], b['direction']) for b in doc['bifurcations']}
    assert ('cyclic_fold', -1) in types and ('hopf_subcritical', 1) in types
    assert len(doc['hysteresis']) == 1
    assert doc['options']['bin_deg'] == 0.5


def test_analyze_phase(bags: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / 'phase'
    assert run(['analyze', 'phase', str(bags['dwell']), '--delta-e', '-15', '--out',
                str(out)]) == 0
    assert (out / 'phase_-15deg.png').stat().st_size > 5_000
    assert run(['analyze', 'phase', str(bags['dwell']), '--delta-e', '-5', '--out',
                str(out)]) == 2


def test_bad_bag_is_input_error(tmp_path: Path) -> None:
    assert run(['analyze', 'sweep', str(tmp_path / 'missing'), '--out', str(tmp_path)]) == 2


def test_model_build_and_validate(bags: dict[str, Path], tmp_path: Path) -> None:
    model_dir = tmp_path / 'model'
    assert run(['model', 'build', str(bags['sweep']), str(bags['dwell']), '--out',
                str(model_dir)]) == 0
    table = model_dir / 'table.yaml'
    loaded = load_table(table)
    assert any(b.kind == 'fold' for b in loaded.bifurcations)
    assert (model_dir / 'table.png').stat().st_size > 10_000
    out = tmp_path / 'val'
    assert run(['model', 'validate', '--table', str(table), '--bag', str(bags['dwell']),
                '--out', str(out)]) == 0
    doc = json.loads((out / 'validation.json').read_text())
    # The sweep here is fast (not quasi-static): only the contract is checked.
    assert math.isfinite(doc['rms_theta_deg']) and len(doc['dwells']) == 3
    assert {'rms_q_deg_per_s', 'rms_amplitude_error_deg', 'rms_trim_error_deg'} <= set(doc)
    assert (out / 'validation.png').stat().st_size > 10_000


def test_model_build_takes_the_sweep_managers_word(tmp_path: Path) -> None:
    sweep = simulate_record(SweepProfile.round_trip(0.0, -25.0 * DEG, 0.05 * DEG), seed=3)
    columns = sweep.columns()
    # The sender stalled and caught up by 3 deg: by its command alone a step record.
    command = columns.delta_e_cmd.copy()
    command[command.size // 3: command.size // 3 + 500] += 3.0 * DEG
    stalled = dataclasses.replace(columns, delta_e_cmd=command)
    bare = write_bag(stalled, tmp_path / 'bare')
    told = write_bag_with_sweep_status(stalled, tmp_path / 'told',
                                       ('settling',) + ('ramping',) * 20 + ('done',))
    assert run(['model', 'build', str(bare), '--out', str(tmp_path / 'bare'),
                '--no-figures']) == AnalysisError.exit_code
    assert run(['model', 'build', str(told), '--out', str(tmp_path / 'told'),
                '--no-figures']) == 0
    assert load_table(tmp_path / 'told' / 'table.yaml').bifurcations
    assert not (tmp_path / 'told' / 'table.png').exists()


@pytest.fixture(scope='module')
def dwell_plan_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A damping-dwell plan on both sides of the stable range, in a quiet tunnel."""
    from psr_ros.core.rig.config import DampingDwellsConfig

    doublets = DampingDwellsConfig(amplitude=0.25 * DEG, half_period=0.5, spacing=8.0,
                                   doublets_per_dwell=3)
    levels = [x * DEG for x in (-3.0, -3.25, -3.5, -6.5, -6.75, -7.0)]
    profile = SweepProfile.damping_dwells(levels, doublets, rate=0.25 * DEG)
    record = simulate_record(profile, seed=5, turbulence=False)
    return write_bag(record, tmp_path_factory.mktemp('dwells') / 'plan')


def test_analyze_dwells_writes_json_and_png(dwell_plan_bag: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'out'
    assert run(['analyze', 'dwells', str(dwell_plan_bag), '--out', str(out)]) == 0
    doc = json.loads((out / 'damping.json').read_text())
    assert (out / 'damping.png').stat().st_size > 10_000
    assert [round(d['level_deg'], 3) for d in doc['dwells']] == [-7.0, -6.75, -6.5, -3.5,
                                                                  -3.25, -3.0]
    assert all(d['doublets'] == 3 and d['sigma'] > 0 for d in doc['dwells'])
    large, small = doc['onsets']
    # Quiet tunnel: only the bend of σ(δe) across the levels is left (a line misses by ~0.1).
    assert large['delta_e_deg'] == pytest.approx(-7.5, abs=0.15)
    assert small['delta_e_deg'] == pytest.approx(-2.5, abs=0.15)
    assert small['stable_side'] == 'below' and small['success']
    assert small['interval_deg'][0] < small['delta_e_deg'] < small['interval_deg'][1]
    assert doc['sources'] == [str(dwell_plan_bag)]
    printed = capsys.readouterr().out
    assert 'onset' in printed and 'damping.json' in printed


def test_analyze_dwells_refuses_what_it_cannot_use(bags: dict[str, Path],
                                                   dwell_plan_bag: Path, tmp_path: Path) -> None:
    # A dwell record without doublets is a failed analysis (1); a file as --out is bad input (2).
    assert run(['analyze', 'dwells', str(bags['dwell']), '--out', str(tmp_path / 'x')]) == 1
    (tmp_path / 'file').write_text('')
    assert run(['analyze', 'dwells', str(dwell_plan_bag), '--out', str(tmp_path / 'file')]) == 2
    assert run(['analyze', 'dwells', str(dwell_plan_bag), '--out', str(tmp_path / 'y'),
                '--window', '-1']) == 2
