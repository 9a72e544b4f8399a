"""The demo's comparison of a sweep analysis with the emulator's ground truth."""

from __future__ import annotations

import json
from pathlib import Path

from psr_ros.demo import compare_with_ground_truth


def _analysis(tmp_path: Path, large_onset_deg: float, directions: tuple[int, ...] = (-1, 1),
              ) -> Path:
    onsets = [{'type': 'hopf_supercritical', 'delta_e_deg': -2.55, 'theta_deg': 0.0,
               'direction': d, 'onset_standard_error_deg': 0.21} for d in (-1, 1)]
    onsets += [{'type': 'hopf_supercritical', 'delta_e_deg': large_onset_deg, 'theta_deg': 0.0,
                'direction': d, 'onset_standard_error_deg': 0.21} for d in directions]
    jumps = [{'type': 'hopf_subcritical', 'delta_e_deg': -19.3, 'theta_deg': 0.0,
              'direction': 1},
             {'type': 'cyclic_fold', 'delta_e_deg': -21.1, 'theta_deg': 0.0, 'direction': -1}]
    doc = {'points': [], 'bifurcations': onsets + jumps,
           'hysteresis': [{'delta_e_low_deg': -21.1, 'delta_e_high_deg': -19.3}]}
    path = tmp_path / 'bifurcation.json'
    path.write_text(json.dumps(doc))
    return path


def test_points_within_tolerance_pass_and_show_their_error_bars(tmp_path: Path) -> None:
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -7.2))
    assert ok, lines
    large = [line for line in lines if 'truth   -7.50' in line]
    assert len(large) == 2 and {line.split()[1] for line in large} == {'-1', '+1'}
    assert all('-7.20 ± 0.21 deg' in line and 'error +0.30' in line and line.endswith('ok')
               for line in large)
    assert any(line.startswith('hysteresis') and line.endswith('ok') for line in lines)


def test_an_onset_outside_its_tolerance_fails(tmp_path: Path) -> None:
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -6.9))
    assert not ok
    assert [line for line in lines if line.endswith('OUT')] == [
        line for line in lines if 'truth   -7.50' in line]
    assert any('error +0.60' in line for line in lines)


def test_a_supercritical_onset_must_be_found_in_both_directions(tmp_path: Path) -> None:
    ok, lines = compare_with_ground_truth(_analysis(tmp_path, -7.4, directions=(1,)))
    assert not ok
    missing = [line for line in lines if line.endswith('not found')]
    assert len(missing) == 1 and missing[0].split()[1] == '-1' and '-7.50' in missing[0]


def test_a_derivative_is_checked_by_its_error_bar_only_where_it_is_not_resolved() -> None:
    from psr_ros.demo import derivative_check

    # Resolved (std error 0.05 %): 2 % is the test.
    assert derivative_check(-0.356, 0.0002, -0.35)[0]
    assert not derivative_check(-0.36, 0.0002, -0.35)[0]
    # Std error 1.5 %: within 3 of them passes, beyond does not, whatever the percentage.
    ok, how = derivative_check(0.2280, 0.0035, 0.236)
    assert ok and '2.3 std errors' in how
    assert not derivative_check(0.2240, 0.0035, 0.236)[0]
