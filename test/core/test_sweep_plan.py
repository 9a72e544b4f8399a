"""Sweep plans: damping-dwell schedules (levels, doublet timing, envelope) and their profiles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.emulation.sweep_simulation import SweepProfile
from psr_ros.core.rig.config import DampingDwellsConfig, load_rig_config
from psr_ros.core.sweep.plan import SweepPlan, SweepRequest, SweepState

DEG = math.pi / 180.0
HAWK = load_rig_config(Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'hawk_1dof.yaml')
SPEC = DampingDwellsConfig(amplitude=0.5 * DEG, half_period=0.5, spacing=6.0,
                           doublets_per_dwell=3)


def dwell_plan(levels: tuple[float, ...] = (-3.0, -3.5), start: float = -5.0,
               end: float = -5.0, rate: float = 0.25, settle: float = 10.0,
               spec: DampingDwellsConfig = SPEC) -> SweepPlan:
    return SweepPlan(SweepRequest(start * DEG, end * DEG, rate * DEG, settle,
                                  dwell_delta_e=tuple(x * DEG for x in levels), doublets=spec))


def test_levels_are_visited_in_order_with_their_doublets() -> None:
    plan = dwell_plan()
    states = [(s.state, s.dwell, s.doublet) for s in plan.segments]
    per_level = [(SweepState.DWELLING, None, -1)] + [
        (kind, None, k) for k in range(3)
        for kind in (SweepState.DOUBLET, SweepState.FREE_RESPONSE)]
    expected = [(SweepState.SETTLING, -1, -1), (SweepState.RAMPING, 0, -1)]
    expected += [(state, 0, k) for state, _, k in per_level]
    expected += [(SweepState.RAMPING, 1, -1)] + [(state, 1, k) for state, _, k in per_level]
    expected += [(SweepState.RAMPING, -1, -1)]
    assert states == expected
    # settle 10 s, ramp 2 deg at 0.25 deg/s, a level (6 + 3 x 7 s), 0.5 deg ramp, a level,
    # and the 1.5 deg ramp back to -5 deg.
    level = SPEC.duration
    assert level == pytest.approx(27.0)
    assert plan.duration == pytest.approx(10.0 + 8.0 + level + 2.0 + level + 6.0)
    end = plan.at(plan.duration + 1.0)
    assert end.state == SweepState.DONE and end.delta_e == pytest.approx(-5.0 * DEG)


def test_doublet_timing_and_indices() -> None:
    plan = dwell_plan()
    first = next(s for s in plan.segments if s.state == SweepState.DOUBLET)
    t0 = first.t_start
    assert t0 == pytest.approx(10.0 + 8.0 + SPEC.spacing)
    level = -3.0 * DEG
    for dt, value, state in [(-0.01, level, SweepState.DWELLING),
                             (0.0, level + SPEC.amplitude, SweepState.DOUBLET),
                             (0.49, level + SPEC.amplitude, SweepState.DOUBLET),
                             (0.5, level - SPEC.amplitude, SweepState.DOUBLET),
                             (0.99, level - SPEC.amplitude, SweepState.DOUBLET),
                             (1.0, level, SweepState.FREE_RESPONSE),
                             (6.99, level, SweepState.FREE_RESPONSE)]:
        point = plan.at(t0 + dt)
        assert point.delta_e == pytest.approx(value), dt
        assert point.state == state
        assert point.target == pytest.approx(level)
        assert point.direction == 0
    assert (plan.at(t0 + 0.2).dwell, plan.at(t0 + 0.2).doublet) == (0, 0)
    second = plan.at(t0 + 7.2)
    assert (second.state, second.dwell, second.doublet) == (SweepState.DOUBLET, 0, 1)
    ramp = plan.at(10.0 + 4.0)
    assert ramp.state == SweepState.RAMPING and ramp.dwell == 0 and ramp.direction == 1
    assert ramp.delta_e == pytest.approx(-4.0 * DEG)


def test_extremes_include_the_doublets() -> None:
    plan = dwell_plan(levels=(-3.0, -3.5), start=-3.2, end=-3.2)
    low, high = plan.extremes()
    assert low == pytest.approx(-4.0 * DEG) and high == pytest.approx(-2.5 * DEG)


@pytest.mark.parametrize('levels', [(-3.0, -3.5), (-29.8,), (9.9, -5.0)])
def test_no_command_leaves_the_extremes_the_node_validates(levels: tuple[float, ...]) -> None:
    # The node refuses a plan whose extremes leave the servo travel; so every command the plan
    # can produce, at every doublet edge and in between, must lie within its extremes.
    plan = dwell_plan(levels=levels, start=levels[0], end=levels[-1])
    low, high = plan.extremes()
    edges = np.array([t for s in plan.segments for t in (s.t_start, s.t_start + s.duration / 2,
                                                         s.t_end)])
    times = np.concatenate([np.linspace(0.0, plan.duration, 20001), edges - 1e-9, edges,
                            edges + 1e-9])
    commands = np.array([plan.at(float(t)).delta_e for t in times])
    assert commands.min() >= low - 1e-15 and commands.max() <= high + 1e-15
    assert commands.max() == pytest.approx(max(levels) * DEG + SPEC.amplitude)
    assert commands.min() == pytest.approx(min(levels) * DEG - SPEC.amplitude)
    doublets_inside = all(HAWK.servo.min <= x * DEG - SPEC.amplitude
                          and x * DEG + SPEC.amplitude <= HAWK.servo.max for x in levels)
    assert (HAWK.servo.min <= low and high <= HAWK.servo.max) == doublets_inside


def test_a_level_near_the_servo_stop_has_doublets_beyond_it() -> None:
    # -29.8 deg is inside the -30 deg travel, its doublets (0.5 deg) are not: the extremes must
    # say so, or the node would accept a plan that asks the servo for -30.3 deg.
    low, _ = dwell_plan(levels=(-29.8,), start=-29.8, end=-29.8).extremes()
    assert low < HAWK.servo.min


@pytest.mark.parametrize('change, text', [
    ({'doublets': None}, 'no doublets'),
    ({'round_trip': True}, 'round_trip'),
    ({'dwell_deflections': (-4.0 * DEG,)}, 'dwell_deflections'),
    ({'dwell_delta_e': (math.nan,)}, 'finite'),
    ({'rate': 0.0}, 'rate'),
])
def test_invalid_dwell_plans_are_refused(change: dict[str, object], text: str) -> None:
    fields = {'delta_e_start': -5.0 * DEG, 'delta_e_end': -5.0 * DEG, 'rate': 0.25 * DEG,
              'dwell_delta_e': (-3.0 * DEG,), 'doublets': SPEC}
    fields.update(change)
    with pytest.raises(ValueError, match=text):
        SweepPlan(SweepRequest(**fields))  # type: ignore[arg-type]


def test_sweeps_are_unchanged() -> None:
    plan = SweepPlan(SweepRequest(-5 * DEG, -9 * DEG, 0.1 * DEG, 2.0, round_trip=True))
    assert [s.state for s in plan.segments] == [SweepState.SETTLING, SweepState.RAMPING,
                                                SweepState.RAMPING]
    assert plan.duration == pytest.approx(2.0 + 80.0)
    point = plan.at(22.0)
    assert point.delta_e == pytest.approx(-7.0 * DEG) and (point.dwell, point.doublet) == (-1, -1)
    assert plan.at(50.0).target == pytest.approx(-5 * DEG)
    with pytest.raises(ValueError, match='nothing to sweep'):
        SweepPlan(SweepRequest(-5 * DEG, -5 * DEG, 0.1 * DEG))


def test_profile_of_a_plan_commands_what_the_node_commands() -> None:
    plan = dwell_plan()
    profile = SweepProfile.from_plan(plan)
    assert profile.duration == pytest.approx(plan.duration)
    t = np.arange(0.0, plan.duration, 0.01)
    expected = np.array([plan.at(float(x)).delta_e for x in t])
    np.testing.assert_allclose(profile.command(t), expected, atol=1e-15)


def test_damping_dwell_profile_from_the_rig_config() -> None:
    assert HAWK.damping_dwells is not None
    profile = SweepProfile.damping_dwells([-3.0 * DEG, -6.5 * DEG], HAWK.damping_dwells,
                                          rate=0.25 * DEG)
    spec = HAWK.damping_dwells
    assert profile.duration == pytest.approx(2 * spec.duration + 3.5 / 0.25)
    cmd = profile.command(np.arange(0.0, profile.duration, 0.01))
    assert np.isclose(cmd.max(), -3.0 * DEG + spec.amplitude)
    assert 'damping dwells -3, -6.5 deg' in profile.label
