"""Tests of building the tanh-envelope model table from emulated sweeps, and validating it."""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pytest
from helpers.sweep_cases import DEG, round_trip, round_trip_analysis, steps_record

from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record
from psr_ros.core.limit_cycle.builder import (
    ModelBuild,
    build_model,
    fit_logistic_envelope,
    validate_model,
    write_table,
)
from psr_ros.core.limit_cycle.model import attractors
from psr_ros.core.limit_cycle.table import load_table
from psr_ros.errors import AnalysisError


@functools.cache
def built() -> ModelBuild:
    return build_model([round_trip().columns(), steps_record().columns()],
                       analysis=round_trip_analysis())


def test_logistic_envelope_fit_recovers_k() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    a, a_u, k, t0 = 6.0 * DEG, 0.0, 0.7, 3.0
    delta = 0.5 * (a_u - a)
    psi = a_u - delta * (1.0 + np.tanh(k * (t - t0)))
    fit = fit_logistic_envelope(t, psi, a, a_u)
    assert fit is not None
    assert fit[0] == pytest.approx(k, rel=1e-6) and fit[1] == pytest.approx(t0, abs=1e-6)


def test_table_loads_and_has_the_bifurcation_structure(tmp_path: Path) -> None:
    path = write_table(built(), tmp_path / 'built.yaml')
    table = load_table(path)  # what the estimator does
    kinds = sorted((b.kind, b.cycles_on) for b in table.bifurcations)
    assert kinds == [('fold', 'higher'), ('hopf', 'higher'), ('hopf', 'lower'),
                     ('hopf', 'lower')]
    fold = next(b for b in table.bifurcations if b.kind == 'fold')
    assert abs(fold.delta_e / DEG + 21.0) <= 0.3
    assert 6.0 * DEG < fold.amplitude < 7.5 * DEG
    hopfs = sorted(b.delta_e / DEG for b in table.bifurcations if b.kind == 'hopf')
    assert abs(hopfs[0] + 19.5) <= 0.3 and abs(hopfs[1] + 7.5) <= 0.5
    assert abs(hopfs[2] + 2.5) <= 0.5


def test_rows_follow_theory_and_data() -> None:
    table = built().table
    # Hysteresis band: stable trim, unstable cycle, stable cycle.
    sets = table.sets_at(-20.2 * DEG)
    assert int(sets.count[0]) == 4 and list(sets.stable[0, :3]) == [True, False, True]
    a_u, a_s = sets.amplitudes[0, 1], sets.amplitudes[0, 2]
    assert 2.0 * DEG < a_u < a_s and abs(a_s - 6.55 * DEG) < 0.5 * DEG
    # Inside the cycle: an unstable trim at the centre.
    p = table.parameters_at(-15.0 * DEG)
    assert not p.sets.stable[0, 0]
    assert abs(p.sets.amplitudes[0, 1] - 5.5 * DEG) < 0.4 * DEG
    assert abs(p.theta_trim[0] - 20.9 * DEG) < 0.3 * DEG
    assert abs(p.omega[0] - 8.6) < 0.3
    assert 0.05 < p.k[0] < 3.0
    # Fixed point only, and the attractor list the estimator derives.
    att = attractors(table, -5.0 * DEG)
    assert [a.kind for a in att] == ['fixed_point']
    assert abs(att[0].centre - 12.5 * DEG) < 0.3 * DEG


def test_transients_give_k() -> None:
    fits = built().transients
    assert {f.kind for f in fits} >= {'jump', 'step'}
    assert all(f.k > 0 for f in fits)
    step = [f for f in fits if f.kind == 'step' and f.delta_e < -21.0 * DEG]
    # The plant's fixed point at -22 deg decays at 0.61 1/s = 2K.
    assert step and 0.15 < step[0].k < 0.6


def test_validation_on_dwells() -> None:
    levels = [x * DEG for x in (-15.0, -22.0, -5.0)]
    rec = simulate_record(SweepProfile.steps(levels, 25.0), seed=11)
    res = validate_model(built().table, rec.columns(), segment=5.0, n_overlays=3)
    assert res.n_segments == 14 and len(res.overlays) == 3
    assert res.rms_theta < 1.5 * DEG
    by = {round(d.delta_e / DEG): d for d in res.dwells}
    assert abs(by[-15].amplitude_model - by[-15].amplitude_measured) < 0.5 * DEG
    assert abs(by[-5].trim_model - by[-5].trim_measured) < 0.3 * DEG
    doc = res.to_dict()
    assert doc['rms_theta_deg'] == pytest.approx(math.degrees(res.rms_theta), abs=1e-3)


def test_no_sweep_is_an_error() -> None:
    with pytest.raises(AnalysisError, match='no sweep'):
        build_model(steps_record().columns())


def test_a_live_sweep_with_arming_and_return_moves_is_still_a_sweep() -> None:
    # On the rig the tailplane jumps from the safe deflection to the start when the sweep arms
    # it, and back to safe when the sweep ends: those moves are not tailplane steps.
    columns = round_trip().columns()
    command = columns.delta_e_cmd.copy()
    safe = -5.0 * DEG
    command[:200] = safe
    command[-200:] = safe
    live = dataclasses.replace(columns, delta_e_cmd=command)
    assert build_model(live).table is not None
    # A sender catching up after a pause (a 0.12-deg jump within the ramp) is no step.
    caught_up = command.copy()
    caught_up[caught_up.size // 3:] += 0.12 * DEG
    assert build_model(dataclasses.replace(columns, delta_e_cmd=caught_up)).table is not None
    # A step in the middle of the ramp does make it a step record.
    middle = command.copy()
    half = middle.size // 3
    middle[half:half + 2000] += 3.0 * DEG
    with pytest.raises(AnalysisError, match='no sweep'):
        build_model(dataclasses.replace(columns, delta_e_cmd=middle))


def test_the_sweep_managers_word_decides_what_a_record_is() -> None:
    columns = round_trip().columns()
    # A long pause of the sender, then a 3-deg catch-up: by its command alone a step record.
    command = columns.delta_e_cmd.copy()
    command[command.size // 3: command.size // 3 + 2000] += 3.0 * DEG
    stalled = dataclasses.replace(columns, delta_e_cmd=command)
    with pytest.raises(AnalysisError, match='no sweep'):
        build_model(stalled, ramping=[None])
    # The sweep manager reported ramping in it: a sweep.
    assert build_model(stalled, ramping=[True]).table is not None
    # It reported no ramping in this one (a dwell run): not a sweep, however it moves.
    with pytest.raises(AnalysisError, match='no sweep'):
        build_model(columns, ramping=[False])
    with pytest.raises(ValueError, match='2 ramping entries for 1 records'):
        build_model(columns, ramping=[True, True])


def test_fold_node_lies_between_the_cycles_next_to_it() -> None:
    from psr_ros.core.limit_cycle.builder import _FC, _fold_node_amplitude, _Region

    band = _Region(-21.0 * DEG, -19.5 * DEG, _FC)
    rows = [(-20.5 * DEG, [(0.0, True), (5.5 * DEG, False), (6.7 * DEG, True)]),
            (-20.0 * DEG, [(0.0, True), (4.4 * DEG, False), (6.3 * DEG, True)])]
    # Measured at the jump above the stable cycle of the nearest row: both branches would
    # meet the node from below (a cusp), so the node goes midway.
    a, how = _fold_node_amplitude((band, -21.0 * DEG, -19.5 * DEG, 6.8 * DEG), rows)
    assert a == pytest.approx(6.1 * DEG) and 'midway' in how
    a, how = _fold_node_amplitude((band, -21.0 * DEG, -19.5 * DEG, 6.2 * DEG), rows)
    assert a == pytest.approx(6.2 * DEG) and 'midway' not in how


def test_continuation_of_the_built_table_turns_at_the_cyclic_fold() -> None:
    from psr_ros.core.continuation.diagram import bifurcation_diagram
    from psr_ros.core.continuation.problems import estimator_problem
    from psr_ros.core.continuation.types import ContinuationOptions

    setup = estimator_problem(built().table)
    lo, hi = setup.problem.param_bounds
    result = bifurcation_diagram(setup.problem, setup.equilibrium_guess(hi), hi, (hi, lo),
                                 ContinuationOptions())
    assert result.success, result.message
    folds = [s for s in result.special_points if s.type == 'cyclic_fold']
    assert len(folds) == 1 and abs(folds[0].parameter / DEG + 21.0) <= 0.3
