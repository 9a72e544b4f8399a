"""The demo's verdict: each estimate must hold the emulator's value within 3.3 of its own
standard errors (and the strong derivatives their stated accuracy where that is resolved)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from psr_ros.demo import (
    LOSS_JUDGED_FRAMES,
    MAX_FRAME_LOSS,
    MIN_TIME_SCALE,
    VERDICT_Z,
    DemoOptions,
    LossyRecordError,
    compare_with_ground_truth,
    derivative_check,
    estimate_check,
    recorder_frame_loss,
    run_sweep_at_a_time_scale_that_holds,
    too_lossy,
)
from psr_ros.errors import AnalysisError

DEG = math.pi / 180.0


def _point(kind: str, delta_e_deg: float, direction: int, se: float | None) -> dict:
    doc = {'type': kind, 'delta_e_deg': delta_e_deg, 'theta_deg': 0.0,
           'direction': direction, 'standard_error_deg': se}
    if se is not None:
        doc['ci95_deg'] = [delta_e_deg - 1.96 * se, delta_e_deg + 1.96 * se]
    return doc


def _analysis(tmp_path: Path, large_onset_deg: float, directions: tuple[int, ...] = (-1, 1),
              large_se: float | None = 0.21) -> Path:
    onsets = [_point('hopf_supercritical', -2.55, d, 0.1) for d in (-1, 1)]
    onsets += [_point('hopf_supercritical', large_onset_deg, d, large_se) for d in directions]
    jumps = [_point('hopf_subcritical', -19.45, 1, 0.05), _point('cyclic_fold', -21.1, -1, 0.1)]
    doc = {'points': [], 'bifurcations': onsets + jumps,
           'hysteresis': [{'delta_e_low_deg': -21.1, 'delta_e_high_deg': -19.45}]}
    path = tmp_path / 'bifurcation.json'
    path.write_text(json.dumps(doc))
    return path


def test_points_within_their_error_bars_pass_and_show_them(tmp_path: Path) -> None:
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -7.2))
    assert ok, lines
    large = [line for line in lines if 'truth   -7.50' in line]
    assert len(large) == 2 and {line.split()[1] for line in large} == {'-1', '+1'}
    assert all('-7.20 ± 0.21 deg' in line and '95 % [  -7.61,   -6.79] holds it' in line
               and 'error +0.30 = +1.4 SE' in line and line.endswith('ok') for line in large)
    assert any(line.startswith('hysteresis') and line.endswith('ok') for line in lines)


def test_an_onset_beyond_its_error_bars_fails_however_small_the_error(tmp_path: Path) -> None:
    # 0.3 deg with a 0.05-deg standard error is 6 SE: the analysis is wrong.
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -7.2, large_se=0.05))
    assert not ok
    assert [line for line in lines if line.endswith('OUT')] == [
        line for line in lines if 'truth   -7.50' in line]
    # The same 0.3 deg with a 0.5-deg error bar is what the record allows: it passes.
    assert compare_with_ground_truth(_analysis(tmp_path, -7.2, large_se=0.5))[0]


def test_a_point_without_a_standard_error_fails(tmp_path: Path) -> None:
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -7.5, large_se=None))
    assert not ok
    assert sum('without a standard error' in line for line in lines) == 2


def test_a_supercritical_onset_must_be_found_in_both_directions(tmp_path: Path) -> None:
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -7.4, directions=(1,)))
    assert not ok
    missing = [line for line in lines if 'not found' in line]
    assert len(missing) == 1 and missing[0].split()[1] == '-1' and '-7.50' in missing[0]


def test_a_derivative_is_held_to_its_error_bar_and_where_resolved_to_2_percent() -> None:
    # Resolved (std error 0.06 %): within 3.3 SE and within 2 % passes ...
    assert derivative_check(-0.3503, 0.0002, -0.35)[0]
    # ... but 2.9 % fails both ways, and 1.2 % at 21 SE fails on the error bar.
    assert not derivative_check(-0.36, 0.0002, -0.35)[0]
    assert not derivative_check(-0.3542, 0.0002, -0.35)[0]
    # Std error 1.5 % (not resolved): 3.4 % at 2.3 SE passes, 5.1 % at 3.4 SE fails.
    ok, how = derivative_check(0.2280, 0.0035, 0.236)
    assert ok and '2.3 SE' in how
    assert not derivative_check(0.2240, 0.0035, 0.236)[0]


def test_a_delay_off_by_5_ms_fails_and_the_live_ones_pass() -> None:
    assert estimate_check(0.05008, 0.00021, 0.050, 0.002)[0]
    assert not estimate_check(0.055, 0.00021, 0.050, 0.002)[0]
    # Resolved (0.65 ms < 2/3 ms): 2.1 ms off is 3.2 SE but outside the stated 2 ms.
    assert not estimate_check(0.0521, 0.00065, 0.050, 0.002)[0]
    assert estimate_check(0.0519, 0.00065, 0.050, 0.002)[0]


@pytest.fixture(scope='module')
def demo_records(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """bifurcation.json of offline round trips at the demo's rate (twice the paper's)."""
    from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record
    from psr_ros.core.sweep.analysis import analyze_sweep

    out = []
    folder = tmp_path_factory.mktemp('demo_verdict')
    for seed in range(101, 103):
        profile = SweepProfile.round_trip(0.0, -25.0 * DEG, 2.0 * 25.0 * DEG / 3600.0)
        analysis = analyze_sweep(simulate_record(profile, seed=seed).columns())
        path = folder / f'seed{seed}.json'
        path.write_text(json.dumps(analysis.to_dict()))
        out.append(path)
    return out


def test_the_verdict_passes_sound_analyses_and_fails_a_shifted_one(
        demo_records: list[Path], tmp_path: Path) -> None:
    # The demo's analysis of emulated round trips passes (bench/eval_sweep_accuracy.py measures
    # the false-alarm rate over many more records) ...
    for path in demo_records:
        ok, lines = compare_with_ground_truth(path)
        assert ok, '\n'.join(lines)
    # ... and the same analyses with every point shifted by 0.5 deg (a δe offset) fail, each.
    for path in demo_records:
        doc = json.loads(path.read_text())
        for b in doc['bifurcations']:
            b['delta_e_deg'] += 0.5
            if b.get('ci95_deg'):
                b['ci95_deg'] = [v + 0.5 for v in b['ci95_deg']]
        shifted = tmp_path / path.name
        shifted.write_text(json.dumps(doc))
        ok, lines = compare_with_ground_truth(shifted)
        assert not ok and any(line.endswith('OUT') for line in lines)


def test_the_verdict_level_is_a_rare_false_alarm() -> None:
    from scipy.stats import norm

    # Two-sided tail beyond VERDICT_Z for a calibrated Gaussian error: about 1e-3.
    assert 2.0 * norm.sf(VERDICT_Z) == pytest.approx(1e-3, rel=0.05)
    assert np.isfinite(VERDICT_Z)


def _cbc_report(tmp_path: Path, offset_deg: float, low_deg: float = -9.0) -> Path:
    from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
    from psr_ros.core.rig.config import load_rig_config

    plant = Plant1Dof.from_config(load_rig_config(
        Path(__file__).resolve().parent.parent / 'config' / 'rigs' / 'hawk_1dof.yaml'))
    truth = plant.ground_truth()
    points = [{'delta_e_deg': de, 'theta_deg': math.degrees(float(truth.trim(de * DEG)))
               + offset_deg, 'amplitude_deg': 0.0, 'stable': bool(de > -7.4)}
              for de in np.linspace(-6.5, low_deg, 6).tolist()]
    path = tmp_path / 'cbc.json'
    path.write_text(json.dumps({'success': True, 'message': 'done', 'special_points': [],
                                'branches': [{'kind': 'equilibrium', 'points': points}]}))
    return path


def test_cbc_verdict_holds_the_trim_and_needs_the_unstable_part(tmp_path: Path) -> None:
    from psr_ros.demo import compare_cbc_with_ground_truth

    ok, lines = compare_cbc_with_ground_truth(_cbc_report(tmp_path, 0.03))
    assert ok, lines
    assert any('agrees with the plant at 6/6' in line for line in lines)
    assert not compare_cbc_with_ground_truth(_cbc_report(tmp_path, 0.2))[0], 'θ off the trim'
    short, lines = compare_cbc_with_ground_truth(_cbc_report(tmp_path, 0.0, low_deg=-7.6))
    assert not short and any('range' in line and 'OUT' in line for line in lines)


def _recorder_report(received: int, lost: int) -> DiagnosticArray:
    values = [KeyValue(key='rig_frames_received', value=str(received)),
              KeyValue(key='rig_frames_lost', value=str(lost))]
    return DiagnosticArray(status=[
        DiagnosticStatus(name='daq_node: rig link', values=[KeyValue(key='x', value='1')]),
        DiagnosticStatus(name='recorder_node: bag', values=values)])


def test_the_recorders_frame_loss_is_read_from_its_report_and_judged() -> None:
    assert recorder_frame_loss(_recorder_report(received=950, lost=50)) == (50, 1000)
    assert recorder_frame_loss(DiagnosticArray(status=[DiagnosticStatus(name='x: y')])) is None
    assert not too_lossy(lost=400, frames=LOSS_JUDGED_FRAMES - 1), 'too few frames to judge'
    assert not too_lossy(lost=int(MAX_FRAME_LOSS * 10_000), frames=10_000)
    assert too_lossy(lost=int(MAX_FRAME_LOSS * 10_000) + 1, frames=10_000)


def test_a_lossy_sweep_record_is_run_again_at_half_the_time_scale(tmp_path: Path) -> None:
    scales: list[float] = []

    def run(options: DemoOptions, run_dir: Path) -> Path:
        scales.append(options.time_scale)
        (run_dir / 'sweep_bag').mkdir()
        (run_dir / 'logs').mkdir()
        if options.time_scale > 4:
            raise LossyRecordError(900, 9000, options.time_scale)
        return run_dir / 'sweep_bag'

    options = DemoOptions(out=tmp_path, time_scale=12.0, rate_deg=0.0139)
    assert run_sweep_at_a_time_scale_that_holds(options, tmp_path, run) == tmp_path / 'sweep_bag'
    assert scales == [12.0, 6.0, 3.0]
    assert {p.name for p in tmp_path.iterdir()} == {
        'sweep_bag', 'logs', 'sweep_bag_lossy_12x', 'logs_lossy_12x', 'sweep_bag_lossy_6x',
        'logs_lossy_6x'}


def test_a_machine_too_slow_even_below_the_floor_gets_the_reason(tmp_path: Path) -> None:
    def run(options: DemoOptions, run_dir: Path) -> Path:
        raise LossyRecordError(3000, 9000, options.time_scale)

    options = DemoOptions(out=tmp_path, time_scale=MIN_TIME_SCALE * 1.5, rate_deg=0.0139)
    with pytest.raises(AnalysisError, match='lost 3000 of 9000 rig frames .33 %. at 4.5x.*'
                                            'cannot run the graph fast enough'):
        run_sweep_at_a_time_scale_that_holds(options, tmp_path, run)
