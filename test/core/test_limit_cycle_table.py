"""Tests of the limit-cycle table: loading, validation messages, branch interpolation."""

from __future__ import annotations

import copy
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from psr_ros.core.limit_cycle.table import (
    LimitCycleTable,
    TableError,
    TableWarning,
    load_table,
)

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
    # A declared event keeps its meaning: a fold between the -20 and -15 rows removes both
    # cycles, which the -15 row contradicts; nothing is inferred to make up the difference.
    for b in doc['limit_cycle_model']['bifurcations']:
        if b['delta_e_deg'] == -19.5:
            b['kind'] = 'fold'
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        msg = _error(doc)
    assert "'bifurcations'" in msg and 'row delta_e_deg=-15' in msg
    assert 'leave 0, but this row has 1' in msg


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


# -- events the table does not declare --------------------------------------------------------


def fig10_doc(*bifurcations: dict[str, Any]) -> dict[str, Any]:
    """Fig. 10 of the paper as a table: A = 5 deg at delta_e = 0, the fixed point alone at -1."""
    def row(delta_e_deg: float, sets: list[list[Any]]) -> dict[str, Any]:
        return {'delta_e_deg': delta_e_deg, 'trim_deg': 0.0, 'omega': 6.0, 'k': 1.0,
                'sets': sets}

    model: dict[str, Any] = {'a_max_deg': 20.0,
                             'rows': [row(0.0, [[0.0, 'U'], [5.0, 'S']]), row(-1.0, [[0.0, 'S']])]}
    if bifurcations:
        model['bifurcations'] = list(bifurcations)
    return {'limit_cycle_model': model}


def _declared_entry(message: str) -> dict[str, Any]:
    return yaml.safe_load(message.split('add under bifurcations: ')[1])


def test_warning_free_tables(hawk: LimitCycleTable) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        table = load_table(HAWK)
        flat = LimitCycleTable.from_mapping({'limit_cycle_model': {'a_max_deg': 20.0, 'rows': [
            {'delta_e_deg': d, 'trim_deg': 1.0, 'omega': 6.0, 'k': 1.0, 'sets': [[0.0, 'S']]}
            for d in (-1.0, 0.0)]}})
    assert table.inferred == () and len(table.bifurcations) == 4
    assert flat.inferred == () and flat.bifurcations == () and flat.branches == ()


def test_fig10_rows_only_infers_supercritical_hopf(tmp_path: Path) -> None:
    path = tmp_path / 'fig10.yaml'
    path.write_text(yaml.safe_dump(fig10_doc()), encoding='utf-8')
    with pytest.warns(TableWarning) as record:
        table = load_table(path)
    assert len(record) == 1
    # The warning points at the caller, not into the loader.
    assert record[0].filename == __file__
    msg = str(record[0].message)
    assert msg.startswith(f'{path}: rows delta_e_deg=-1 and delta_e_deg=0: ')
    assert 'supercritical Hopf at delta_e_deg=-0.5' in msg
    assert _declared_entry(msg) == {'delta_e_deg': -0.5, 'kind': 'hopf', 'cycles_on': 'higher'}
    (event,) = table.inferred
    assert event.description == 'supercritical Hopf' and event.message == msg
    assert (event.lower_row, event.upper_row) == (d(-1.0), 0.0)
    assert event.bifurcation.kind == 'hopf' and event.bifurcation.cycles_on == 'higher'
    assert event.bifurcation.delta_e == pytest.approx(d(-0.5), abs=1e-15)
    assert table.bifurcations == (event.bifurcation,)
    # The stable cycle grows from the fixed point at -0.5 deg, which is stable below it.
    for x in (-1.0, -0.75, -0.5):
        assert sets_deg(table, x) == ([0.0, 20.0], 'SU')
    amps, flags = sets_deg(table, -0.25)
    assert flags == 'USU' and amps[1] == pytest.approx(2.5)
    assert sets_deg(table, -0.5 + 1e-9)[0][1] < 1e-6


def test_inferred_event_declared_as_suggested_is_the_same_table() -> None:
    with pytest.warns(TableWarning) as record:
        inferred = LimitCycleTable.from_mapping(fig10_doc())
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        declared = LimitCycleTable.from_mapping(
            fig10_doc(_declared_entry(str(record[0].message))))
    assert declared.inferred == ()
    x = np.linspace(d(-1.0), 0.0, 201)
    np.testing.assert_allclose(declared.sets_at(x).amplitudes, inferred.sets_at(x).amplitudes,
                               atol=1e-15)


def test_hawk_rows_only_infers_every_event(doc: dict[str, Any]) -> None:
    del doc['limit_cycle_model']['bifurcations']
    with pytest.warns(TableWarning) as record:
        table = LimitCycleTable.from_mapping(doc, source='rows.yaml')
    got = [(e.description, e.bifurcation.kind, e.bifurcation.cycles_on,
            round(math.degrees(e.bifurcation.delta_e), 9)) for e in table.inferred]
    assert got == [('cyclic fold', 'fold', 'higher', -22.5),
                   ('subcritical Hopf', 'hopf', 'lower', -17.5),
                   ('supercritical Hopf', 'hopf', 'lower', -7.5),
                   ('supercritical Hopf', 'hopf', 'higher', -2.5)]
    assert [str(w.message) for w in record] == [e.message for e in table.inferred]
    assert 'rows delta_e_deg=-25 and delta_e_deg=-20' in table.inferred[0].message
    assert 'meet at 5 deg' in table.inferred[0].message
    # The fold is not interpolated across; its cycles meet midway between 3.6 and 6.4 deg.
    assert sets_deg(table, -23.0) == ([0.0, 50.0], 'SU')
    amps, flags = sets_deg(table, -22.5 + 1e-7)
    assert flags == 'SUSU' and amps[1:3] == pytest.approx([5.0, 5.0], abs=0.01)
    # The 3.6-deg unstable cycle ends on the fixed point, which is unstable above -17.5.
    assert sets_deg(table, -17.5 - 1e-6)[0][1] < 0.01
    assert sets_deg(table, -17.0)[1] == 'USU'


def test_hopf_inferred_where_one_declared_event_was_removed(doc: dict[str, Any]) -> None:
    doc['limit_cycle_model']['bifurcations'] = [
        b for b in doc['limit_cycle_model']['bifurcations'] if b['delta_e_deg'] != -19.5
    ]
    with pytest.warns(TableWarning, match=r'rows delta_e_deg=-20 and delta_e_deg=-15: .*'
                      r'subcritical Hopf at delta_e_deg=-17\.5') as record:
        table = LimitCycleTable.from_mapping(doc)
    assert len(record) == 1 and len(table.bifurcations) == 4
    assert 'the 3.6 deg U cycle' in str(record[0].message)


THREE_CYCLES = [[0.0, 'U'], [1.0, 'S'], [2.0, 'U'], [5.0, 'S']]


@pytest.mark.parametrize(('lower_sets', 'problem', 'fix'), [
    # One cycle below, three above: a fold, but of which pair of the three cycles?
    ([[0.0, 'U'], [5.0, 'S']], 'not which pair of the 3 cycles folds',
     '{delta_e_deg: -0.5, kind: fold, cycles_on: higher, pair: P}'),
    # Three cycles appear at once: a Hopf and a fold in an order the rows do not fix.
    ([[0.0, 'S']], 'at least 2 events', '{delta_e_deg: -0.5, kind: hopf, cycles_on: higher}'),
])
def test_error_change_no_default_explains(lower_sets: list[list[Any]], problem: str,
                                          fix: str) -> None:
    doc = fig10_doc()
    doc['limit_cycle_model']['rows'][0]['sets'] = THREE_CYCLES
    doc['limit_cycle_model']['rows'][1]['sets'] = lower_sets
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        msg = _error(doc)
    assert msg.startswith("bad.yaml: rows delta_e_deg=-1 and delta_e_deg=0: field "
                          "'bifurcations': ")
    assert 'no bifurcation is declared between them' in msg and problem in msg
    assert fix in msg.split('fix: ')[1] and 'add' in msg.split('fix: ')[1]
