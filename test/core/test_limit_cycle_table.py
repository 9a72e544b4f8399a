"""Tests of the limit-cycle table: loading, validation messages, branch interpolation."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from psr_ros.core.limit_cycle_table import LimitCycleTable, TableError, load_table

HAWK = Path(__file__).resolve().parents[2] / 'config' / 'models' / 'hawk_table1.yaml'
d = math.radians


@pytest.fixture(scope='module')
def hawk() -> LimitCycleTable:
    return load_table(HAWK)


@pytest.fixture
def doc() -> dict[str, Any]:
    return copy.deepcopy(yaml.safe_load(HAWK.read_text(encoding='utf-8')))


def sets_deg(table: LimitCycleTable, delta_e_deg: float) -> tuple[list[float], str]:
    s = table.sets_at(d(delta_e_deg))
    n = int(s.count[0])
    flags = ''.join('S' if f else 'U' for f in s.stable[0, :n])
    return list(np.degrees(s.amplitudes[0, :n])), flags


def test_rows_reproduced(hawk: LimitCycleTable) -> None:
    raw = yaml.safe_load(HAWK.read_text(encoding='utf-8'))['limit_cycle_model']
    for row in raw['rows']:
        amps, flags = sets_deg(hawk, row['delta_e_deg'])
        assert amps[:-1] == pytest.approx([s[0] for s in row['sets']], abs=1e-12)
        assert amps[-1] == pytest.approx(raw['a_max_deg'])
        assert flags == ''.join(s[1] for s in row['sets']) + 'U'
        p = hawk.parameters_at(d(row['delta_e_deg']))
        assert p.theta_trim[0] == pytest.approx(d(row['trim_deg']))
        assert p.omega[0] == pytest.approx(row['omega'])
        assert p.k[0] == pytest.approx(row['k'])


def test_trim_omega_k_linear_between_rows(hawk: LimitCycleTable) -> None:
    p = hawk.parameters_at(np.array([d(-12.5), d(-7.5)]))
    np.testing.assert_allclose(p.theta_trim, np.radians([19.7, 15.5]))
    np.testing.assert_allclose(p.omega, [8.15, 6.95])
    np.testing.assert_allclose(p.k, [0.7, 0.45])


def test_cyclic_fold_not_interpolated_across(hawk: LimitCycleTable) -> None:
    amps, flags = sets_deg(hawk, -20.5)
    assert flags == 'SUSU'
    assert 3.6 <= amps[1] < 5.0 < amps[2] <= 6.4
    # Beyond the fold only the fixed point and the bounding cycle remain (a linear
    # interpolation towards the -25 row would give cycles of about 2.9 and 5.1 deg).
    for x in (-21.0, -21.0 - 1e-9, -21.5, -24.0, -25.0):
        assert sets_deg(hawk, x) == ([0.0, 50.0], 'SU')
    # Just inside the fold both cycles approach the common amplitude: the stable cycle's
    # amplitude drops discontinuously from ~5 deg to nothing.
    amps, _ = sets_deg(hawk, -21.0 + 1e-7)
    assert amps[1] == pytest.approx(5.0, abs=0.01) and amps[2] == pytest.approx(5.0, abs=0.01)


def test_hopf_points(hawk: LimitCycleTable) -> None:
    # Subcritical Hopf at -19.5: the unstable cycle shrinks to 0, the fixed point turns U.
    amps, flags = sets_deg(hawk, -19.5 - 1e-6)
    assert flags == 'SUSU' and amps[1] < 0.01
    assert sets_deg(hawk, -19.4)[1] == 'USU'
    # Supercritical Hopf at -8 (inferred) and the small cycle's Hopf at -2.5 (inferred).
    amps, flags = sets_deg(hawk, -8.0 - 1e-6)
    assert flags == 'USU' and amps[1] < 0.01
    assert sets_deg(hawk, -6.0) == ([0.0, 50.0], 'SU')
    assert sets_deg(hawk, -2.0)[1] == 'USU'
    # Square-root law near a Hopf: amplitude ratio sqrt(1/4) at a quarter of the way.
    a_row = sets_deg(hawk, -10.0)[0][1]
    a_q = sets_deg(hawk, -8.5)[0][1]
    assert a_q == pytest.approx(a_row * math.sqrt(0.25))


def test_linear_interpolation_option(doc: dict[str, Any]) -> None:
    doc['limit_cycle_model']['interpolation'] = 'linear'
    table = LimitCycleTable.from_mapping(doc)
    amps, _ = sets_deg(table, -20.5)
    assert amps[1] == pytest.approx(4.3) and amps[2] == pytest.approx(5.7)
    assert sets_deg(table, -9.0)[0][1] == pytest.approx(0.45)


def test_vectorised_matches_scalar(hawk: LimitCycleTable) -> None:
    x = np.linspace(d(-25), 0.0, 997)
    vec = hawk.parameters_at(x)
    for i in range(0, x.size, 7):
        one = hawk.parameters_at(x[i])
        n = int(one.sets.count[0])
        assert n == vec.sets.count[i]
        np.testing.assert_allclose(one.sets.amplitudes[0, :n], vec.sets.amplitudes[i, :n],
                                   rtol=1e-13, atol=1e-15)
        assert one.theta_trim[0] == pytest.approx(vec.theta_trim[i])


def test_grid_lookup(hawk: LimitCycleTable) -> None:
    grid = hawk.tabulate()
    assert grid.delta_e.size == 251
    p = grid.parameters_at(d(-20.02))
    assert int(p.sets.count[0]) == 4
    np.testing.assert_allclose(np.degrees(p.sets.amplitudes[0, :3]), [0.0, 3.6, 6.4])
    with pytest.raises(TableError, match='extrapolation'):
        grid.parameters_at(d(1.0))


def test_outside_table_raises_without_policy(hawk: LimitCycleTable, doc: dict[str, Any]) -> None:
    with pytest.raises(TableError, match=r"delta_e_deg=-26.*'extrapolation'.*clamp"):
        hawk.sets_at(d(-26.0))
    with pytest.raises(TableError):
        hawk.parameters_at(np.array([0.0, d(3.0)]))
    doc['limit_cycle_model']['extrapolation'] = 'clamp'
    table = LimitCycleTable.from_mapping(doc)
    assert sets_deg(table, 3.0) == sets_deg(table, 0.0)
    assert table.parameters_at(d(-30.0)).theta_trim[0] == pytest.approx(d(25.6))


def _row(doc: dict[str, Any], delta_e_deg: float) -> dict[str, Any]:
    return next(r for r in doc['limit_cycle_model']['rows'] if r['delta_e_deg'] == delta_e_deg)


def _error(doc: dict[str, Any]) -> str:
    with pytest.raises(TableError) as info:
        LimitCycleTable.from_mapping(doc, source='bad.yaml')
    assert isinstance(info.value, ValueError)
    msg = str(info.value)
    assert msg.startswith('bad.yaml: ') and 'fix: ' in msg
    return msg


def test_error_non_alternating(doc: dict[str, Any]) -> None:
    _row(doc, -20.0)['sets'] = [[0.0, 'S'], [3.6, 'S'], [6.4, 'S']]
    msg = _error(doc)
    assert 'row delta_e_deg=-20' in msg and "'sets'" in msg and 'alternate' in msg


def test_error_largest_set_not_stable(doc: dict[str, Any]) -> None:
    _row(doc, -15.0)['sets'] = [[0.0, 'S'], [5.5, 'U']]
    msg = _error(doc)
    assert 'row delta_e_deg=-15' in msg and 'bounding' in msg


def test_error_bounding_cycle(doc: dict[str, Any]) -> None:
    doc['limit_cycle_model']['a_max_deg'] = 6.0
    msg = _error(doc)
    assert 'row delta_e_deg=-20' in msg and 'a_max_deg' in msg
    del doc['limit_cycle_model']['a_max_deg']
    assert "'a_max_deg': missing" in _error(doc)
    doc['limit_cycle_model']['a_max_deg'] = -1.0
    assert "'a_max_deg'" in _error(doc)


def test_error_k_not_below_omega(doc: dict[str, Any]) -> None:
    _row(doc, -10.0)['k'] = 7.7
    msg = _error(doc)
    assert "row delta_e_deg=-10: field 'k'" in msg and 'omega' in msg


def test_error_bad_values(doc: dict[str, Any]) -> None:
    _row(doc, -5.0)['omega'] = 0.0
    assert "row delta_e_deg=-5: field 'omega'" in _error(doc)


def test_error_amplitudes_not_increasing(doc: dict[str, Any]) -> None:
    _row(doc, -20.0)['sets'] = [[0.0, 'S'], [6.4, 'U'], [3.6, 'S']]
    assert 'increase strictly' in _error(doc)
    _row(doc, -20.0)['sets'] = [[1.0, 'S'], [3.6, 'U'], [6.4, 'S']]
    assert 'fixed point' in _error(doc)


def test_error_duplicate_delta_e(doc: dict[str, Any]) -> None:
    rows = doc['limit_cycle_model']['rows']
    rows.append(dict(rows[0]))
    assert "'delta_e_deg': duplicate" in _error(doc)


def test_error_events_inconsistent_with_rows(doc: dict[str, Any]) -> None:
    doc['limit_cycle_model']['bifurcations'] = [
        b for b in doc['limit_cycle_model']['bifurcations'] if b['delta_e_deg'] != -19.5
    ]
    msg = _error(doc)
    assert "'bifurcations'" in msg and 'row delta_e_deg=-15' in msg


def test_error_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TableError, match='cannot read'):
        load_table(tmp_path / 'nope.yaml')


def test_rows_sortable(doc: dict[str, Any]) -> None:
    doc['limit_cycle_model']['rows'].reverse()
    table = LimitCycleTable.from_mapping(doc)
    assert sets_deg(table, -20.0)[0][:3] == pytest.approx([0.0, 3.6, 6.4])


def test_fold_amplitude_inferred_midway(doc: dict[str, Any]) -> None:
    for b in doc['limit_cycle_model']['bifurcations']:
        b.pop('amplitude_deg', None)
    doc['limit_cycle_model']['interpolation'] = 'linear'
    table = LimitCycleTable.from_mapping(doc)
    amps, _ = sets_deg(table, -20.5)
    assert amps[1] == pytest.approx(4.3) and amps[2] == pytest.approx(5.7)
