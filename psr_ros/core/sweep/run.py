"""One run of a sweep plan on the rig's clock, with the safety rules of a run.

`SweepRun.on_sample` advances the plan by the rig time between samples (a jump in rig time, a
lost link or a rebooted rig, does not advance it) and says what to command. The rules:

* an e-stop ends the run; so does any disarm after the rig showed armed (a run never re-arms
  the rig), and a rig that does not show armed within ``armed_wait`` wall seconds of the start;
* when samples stop, the driver calls `hold`; when they come back the run resumes where it
  was if the rig stayed armed through the hold (``resume_after_hold``) or ends.

The caller disarms the rig when the run ends (``SampleStep.ended``).
"""

from __future__ import annotations

from dataclasses import dataclass

from psr_ros.core.rig.protocol import Status
from psr_ros.core.sweep.plan import PlanPoint, SweepPlan, SweepState

__all__ = ['ARMED_WAIT', 'MAX_PLAN_STEP', 'SampleStep', 'SweepRun']

ARMED_WAIT = 10.0
"""Wall s after the start within which a sample must show the rig armed (long enough for a busy
host to work off the samples queued from before the arm)."""
MAX_PLAN_STEP = 0.1
"""Largest rig-time step, s, one sample advances the plan by."""


@dataclass(frozen=True)
class SampleStep:
    """What one sample did to the run.

    Attributes:
        state: The run's state after the sample.
        command: Deflection to command, rad (the safe one once the run has ended).
        command_stepped: The command jumped (a doublet edge): send it on this sample.
        ended: Why the run ended at this sample ('' if it did not).
        resumed: The run resumed after a hold at this sample.
    """

    state: SweepState
    command: float
    command_stepped: bool = False
    ended: str = ''
    resumed: bool = False


class SweepRun:
    """A plan being run (see the module docstring).

    Args:
        plan: The schedule.
        run_id: The run's name.
        safe_deflection: The deflection commanded once the run has ended, rad.
        started_wall: Host monotonic time of the start, s.
        resume_after_hold: Resume when samples come back after a hold (else end the run).
        armed_wait: See ``ARMED_WAIT``.
    """

    def __init__(self, plan: SweepPlan, run_id: str, safe_deflection: float, *,
                 started_wall: float, resume_after_hold: bool = True,
                 armed_wait: float = ARMED_WAIT) -> None:
        self.plan, self.run_id = plan, run_id
        self.safe_deflection = safe_deflection
        self.resume_after_hold, self.armed_wait = resume_after_hold, armed_wait
        self.point: PlanPoint = plan.at(0.0)
        self.state: SweepState = self.point.state
        self.command = self.point.delta_e
        self.end_reason = ''
        self.plan_time = 0.0   # rig s into the plan
        self._last_stamp: float | None = None
        self._started_wall = started_wall
        self._armed_seen = False

    @property
    def running(self) -> bool:
        return self.state.running

    def finish(self, state: SweepState, reason: str) -> None:
        """End the run (done or aborted): from now on the safe deflection is commanded."""
        self.state, self.end_reason = state, reason
        self.command = self.safe_deflection

    def hold(self) -> bool:
        """Samples stopped: hold the plan where it is. Returns True if the run began to hold."""
        if not self.state.running or self.state == SweepState.HOLDING:
            return False
        self.state = SweepState.HOLDING
        return True

    def _abort_reason(self, status: int, now_wall: float) -> str:
        if status & Status.ESTOP:
            return 'emergency stop'
        if status & Status.ARMED:
            self._armed_seen = True
            return ''
        if self._armed_seen:
            return (f'the rig was disarmed (status {status:#x}) and a sweep never re-arms it; '
                    'start a new sweep when safe')
        if now_wall - self._started_wall > self.armed_wait:
            return f'the rig did not show armed within {self.armed_wait:g} s of the start'
        return ''

    def on_sample(self, rig_time: float, status: int, now_wall: float) -> SampleStep:
        """Advance the run by one sample taken at ``rig_time`` (s) with ``status`` bits."""
        if not self.state.running:
            return SampleStep(self.state, self.command)
        reason = self._abort_reason(status, now_wall)
        if reason:
            self.finish(SweepState.ABORTED, reason)
            return SampleStep(self.state, self.command, ended=reason)
        resumed = False
        if self.state == SweepState.HOLDING:
            if not self.resume_after_hold:
                self.finish(SweepState.ABORTED, 'the rig link came back after a hold')
                return SampleStep(self.state, self.command, ended=self.end_reason)
            self.state, self._last_stamp, resumed = self.point.state, None, True
        if self._last_stamp is not None and rig_time > self._last_stamp:
            self.plan_time += min(rig_time - self._last_stamp, MAX_PLAN_STEP)
        self._last_stamp = rig_time
        self.point = self.plan.at(self.plan_time)
        # A doublet's edges are steps (a ramp moves a little every sample): each goes out on
        # the sample it falls on, not at the next command tick.
        stepped = (self.point.delta_e != self.command
                   and SweepState.DOUBLET in (self.point.state, self.state))
        if self.point.state == SweepState.DONE:
            self.finish(SweepState.DONE, 'the plan is complete')
            return SampleStep(self.state, self.command, ended=self.end_reason, resumed=resumed)
        self.command, self.state = self.point.delta_e, self.point.state
        return SampleStep(self.state, self.command, stepped, resumed=resumed)
