"""A sweep run on rig time, without ROS: the plan's advance and the safety rules of a run."""

from __future__ import annotations

import math

import pytest

from psr_ros.core.rig.config import DampingDwellsConfig
from psr_ros.core.rig.protocol import Status
from psr_ros.core.sweep.plan import SweepPlan, SweepRequest, SweepState
from psr_ros.core.sweep.run import SweepRun

DEG = math.pi / 180.0
SAFE = -5.0 * DEG
ARMED = int(Status.ARMED)


def _ramp(start: float = -5.0, end: float = -6.0, rate: float = 0.5) -> SweepRun:
    plan = SweepPlan(SweepRequest(start * DEG, end * DEG, rate * DEG, 0.0))
    return SweepRun(plan, 'run-1', SAFE, started_wall=0.0)


def test_the_plan_advances_by_rig_time_and_ends_at_the_safe_deflection() -> None:
    run = _ramp()
    steps = [run.on_sample(0.01 * k, ARMED, 0.0) for k in range(250)]
    assert steps[100].state == SweepState.RAMPING
    assert steps[100].command == pytest.approx(-5.5 * DEG, abs=1e-9)
    done = next(s for s in steps if s.ended)
    assert done.state == SweepState.DONE and done.command == SAFE
    assert not run.running and run.end_reason == 'the plan is complete'


def test_a_jump_in_rig_time_does_not_advance_the_plan() -> None:
    run = _ramp()
    for k in range(51):
        run.on_sample(0.01 * k, ARMED, 0.0)
    run.on_sample(50.0, ARMED, 0.0)   # the rig rebooted, or the link was down
    assert run.plan_time == pytest.approx(0.5 + 0.1)


@pytest.mark.parametrize('status, reason', [(int(Status.ESTOP | Status.ARMED), 'emergency stop'),
                                            (0, 'never re-arms')])
def test_an_estop_or_a_disarm_after_arming_ends_the_run(status: int, reason: str) -> None:
    run = _ramp()
    run.on_sample(0.0, ARMED, 0.0)
    step = run.on_sample(0.01, status, 0.0)
    assert step.state == SweepState.ABORTED and reason in step.ended
    assert step.command == SAFE
    assert run.on_sample(0.02, ARMED, 0.0).ended == '', 'an ended run stays ended'
    assert run.state == SweepState.ABORTED


def test_a_rig_that_never_shows_armed_ends_the_run() -> None:
    run = _ramp()
    assert not run.on_sample(0.0, 0, 5.0).ended, 'the arm may still be on its way'
    step = run.on_sample(0.01, 0, 11.0)
    assert 'did not show armed' in step.ended


@pytest.mark.parametrize('resume', [True, False])
def test_after_a_hold_the_run_resumes_or_ends(resume: bool) -> None:
    run = _ramp()
    run.resume_after_hold = resume
    for k in range(50):
        run.on_sample(0.01 * k, ARMED, 0.0)
    assert run.hold() and run.state == SweepState.HOLDING and not run.hold()
    step = run.on_sample(30.0, ARMED, 0.0)
    if resume:
        assert step.resumed and step.state == SweepState.RAMPING
        assert run.plan_time == pytest.approx(0.49), 'the hold did not advance the plan'
    else:
        assert step.state == SweepState.ABORTED and 'after a hold' in step.ended


def test_doublet_edges_are_stepped_on_the_sample_they_fall_on() -> None:
    spec = DampingDwellsConfig(amplitude=0.5 * DEG, half_period=0.5, spacing=2.0,
                               doublets_per_dwell=2)
    plan = SweepPlan(SweepRequest(SAFE, SAFE, 1.0 * DEG, 1.0, dwell_delta_e=(-4.0 * DEG,),
                                  doublets=spec))
    run = SweepRun(plan, 'dwells', SAFE, started_wall=0.0)
    steps = [run.on_sample(0.01 * k, ARMED, 0.0) for k in range(int(plan.duration / 0.01) + 5)]
    edges = [s for s in steps if s.command_stepped]
    # Each doublet: up, down, back to the level; two doublets.
    assert [round(s.command / DEG, 6) for s in edges] == [-3.5, -4.5, -4.0] * 2
    assert steps[-1].state == SweepState.DONE
