"""Sweep manager node: quasi-static tailplane sweeps and damping-dwell plans on rig time, with
online orbit points.

The schedule (psr_ros.core.sweep.plan) advances only with the rig samples' own clock, so it is
exact under any time scale and simply pauses when samples stop. Commands go out at a steady
rate of rig time from the sample callback, and at once when the schedule steps (a doublet's
edges); a wall-clock timer repeats the latest one when samples are sparse, so the driver's
watchdog stays fed; every command is inside the servo envelope of the rig config. A request
with ``dwell_delta_e`` runs a damping-dwell plan: the levels held in order with the rig
config's doublets (``damping_dwells:``) superposed; SweepStatus names the level and doublet.
If the driver goes away mid-sweep the node holds, then resumes (only if the rig stayed armed)
or aborts, as the `on_driver_restart` parameter says. The sweep never re-arms the rig: an
e-stop, or a disarm it did not ask for (a link loss, the rig's watchdog, a gimbal stop, an
operator), aborts it; when it ends, it disarms the rig.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from psr_interfaces.action import RunSweep
from psr_interfaces.msg import BifurcationPoint, RigSample, SweepStatus, TailplaneCommand
from psr_interfaces.srv import StartSweep
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.timer import Timer
from std_srvs.srv import SetBool, Trigger

from psr_ros.core.limit_cycle.table import load_table
from psr_ros.core.rig.config import load_rig_config
from psr_ros.core.sweep.online import OnlineOrbitDiagram
from psr_ros.core.sweep.options import SweepAnalysisOptions
from psr_ros.core.sweep.plan import SweepPlan, SweepRequest, SweepState
from psr_ros.core.sweep.quasi_static import max_quasi_static_rate
from psr_ros.core.sweep.run import SweepRun
from psr_ros.errors import PsrError
from psr_ros.nodes.common import (
    COMMAND_QOS,
    DIAGNOSTICS,
    RIG_ARM,
    RIG_SAMPLE,
    SAMPLE_QOS,
    SWEEP_ABORT,
    SWEEP_POINTS,
    SWEEP_RUN,
    SWEEP_START,
    SWEEP_STATUS,
    TAILPLANE_COMMAND,
    ParameterizedNode,
    ParameterSpec,
    run_node,
    sleep_async,
)
from psr_ros.nodes.diagnostics import OK, STALE, WARN, RigRateMonitor, StatusBuilder
from psr_ros.paths import config_directory

POINT_KINDS = {'fixed_point': BifurcationPoint.FIXED_POINT,
               'cycle_max': BifurcationPoint.CYCLE_MAX, 'cycle_min': BifurcationPoint.CYCLE_MIN}
RESTART_POLICIES = ('resume', 'abort')
ARM_SERVICE_WAIT = 10.0  # wall s a sweep start waits for the driver's rig/arm service


class SweepNode(ParameterizedNode):
    """Runs sweeps requested on sweep/start. See the README for topics and parameters."""

    PARAMETERS = (
        ParameterSpec('rig_config', str(config_directory() / 'rigs' / 'hawk_1dof.yaml'),
                      'rig YAML: servo envelope and safe deflection', read_only=True),
        ParameterSpec('table', str(config_directory() / 'models' / 'hawk_table1.yaml'),
                      'limit-cycle table of the model: decides which rates are quasi-static',
                      read_only=True),
        ParameterSpec('command_rate', 20.0, 'tailplane command rate, Hz of rig time (and at '
                      'least this often in wall time)', minimum=5.0, maximum=1000.0),
        ParameterSpec('status_rate', 5.0, 'SweepStatus rate, Hz of wall time', minimum=0.5),
        ParameterSpec('q_tolerance', math.radians(2.0),
                      'fixed-point band |q| < tolerance, rad/s (2 deg/s); used from the next '
                      'sweep on', minimum=1e-4),
        ParameterSpec('bin_width', math.radians(0.25), 'δe bin of the online diagram and of the '
                      'quasi-static rate check, rad (0.25 deg); the diagram takes it from the '
                      'next sweep on', minimum=math.radians(0.01)),
        ParameterSpec('max_rate', 0.0, 'largest accepted sweep rate, rad/s (0: the quasi-static '
                      'limit of the table)', minimum=0.0),
        ParameterSpec('dwell_deflections', [0.0], 'deflections to hold at on every leg, rad '
                      '(only those strictly inside the sweep range are used); used from the '
                      'next sweep on'),
        ParameterSpec('dwell_time', 0.0, 'hold at each dwell deflection, rig s (0: no dwells); '
                      'used from the next sweep on', minimum=0.0),
        ParameterSpec('link_timeout', 1.0, 'wall s without rig samples before the sweep holds',
                      minimum=0.1),
        ParameterSpec('on_driver_restart', 'resume', 'after a hold: resume (only if the rig '
                      'stayed armed; it is never re-armed) or abort', choices=RESTART_POLICIES),
        ParameterSpec('arm_rig', True, 'arm the rig (rig/arm) when a sweep starts'),
        ParameterSpec('diagnostics_period', 1.0, 'wall seconds between /diagnostics reports',
                      minimum=0.1),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sweep_node', **kwargs)
        self.rig = load_rig_config(self.param('rig_config'))
        self.table = load_table(self.param('table'))
        self._lock = threading.Lock()
        self.run: SweepRun | None = None
        self._last_sample_wall = 0.0
        self._last_command_stamp = -math.inf
        self._last_command_wall = -math.inf
        self.points_published = 0
        self._rate_monitor = RigRateMonitor(self.rig.sample_rate_hz)
        self._window_samples = 0
        self.diagram: OnlineOrbitDiagram | None = None

        services = ReentrantCallbackGroup()
        self.command_pub = self.create_publisher(TailplaneCommand, TAILPLANE_COMMAND, COMMAND_QOS)
        self.status_pub = self.create_publisher(SweepStatus, SWEEP_STATUS, COMMAND_QOS)
        self.points_pub = self.create_publisher(BifurcationPoint, SWEEP_POINTS, SAMPLE_QOS)
        self.create_subscription(RigSample, RIG_SAMPLE, self._on_sample, SAMPLE_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(StartSweep, SWEEP_START, self._on_start, callback_group=services)
        self.create_service(Trigger, SWEEP_ABORT, self._on_abort, callback_group=services)
        self._run_server = ActionServer(
            self, RunSweep, SWEEP_RUN, execute_callback=self._execute_run,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            cancel_callback=lambda goal_handle: CancelResponse.ACCEPT, callback_group=services)
        self.arm_client = self.create_client(SetBool, RIG_ARM, callback_group=services)
        self._timer_group = MutuallyExclusiveCallbackGroup()
        self._command_timer = self._make_command_timer(self.param('command_rate'))
        self._status_timer = self._make_status_timer(self.param('status_rate'))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diagnostics_timer = self.create_timer(self.param('diagnostics_period'),
                                                    self.publish_diagnostics,
                                                    callback_group=self._timer_group)

    @property
    def state(self) -> SweepState:
        """The current run's state (idle before the first)."""
        return self.run.state if self.run is not None else SweepState.IDLE

    @property
    def run_id(self) -> str:
        return self.run.run_id if self.run is not None else ''

    @property
    def _command(self) -> float:
        return self.run.command if self.run is not None else self.rig.servo.safe

    # ---- parameters ---------------------------------------------------------------------

    def _make_command_timer(self, command_rate: float) -> Timer:
        # Twice the command rate: the keep-alive then lags a due command by half a period.
        return self.create_timer(0.5 / command_rate, self._on_command_timer,
                                 callback_group=self._timer_group)

    def _make_status_timer(self, status_rate: float) -> Timer:
        return self.create_timer(1.0 / status_rate, self._publish_status,
                                 callback_group=self._timer_group)

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        # A timer keeps the period it was made with: a new rate needs a new timer. Every other
        # parameter is read where it is used (the hold policy also by the run under way).
        if 'on_driver_restart' in changed:
            with self._lock:
                if self.run is not None:
                    self.run.resume_after_hold = changed['on_driver_restart'] == 'resume'
        if 'command_rate' in changed:
            self.destroy_timer(self._command_timer)
            self._command_timer = self._make_command_timer(changed['command_rate'])
        if 'status_rate' in changed:
            self.destroy_timer(self._status_timer)
            self._status_timer = self._make_status_timer(changed['status_rate'])
        if 'diagnostics_period' in changed:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(changed['diagnostics_period'],
                                                        self.publish_diagnostics,
                                                        callback_group=self._timer_group)

    # ---- requests -----------------------------------------------------------------------

    def _rate_problem(self, rate: float, low: float, high: float) -> str:
        configured = self.param('max_rate')
        if configured > 0:
            return '' if rate <= configured else (
                f'sweep rate {math.degrees(rate):.4g} deg/s exceeds max_rate '
                f'{math.degrees(configured):.4g} deg/s')
        table_low, table_high = self.table.delta_e_range
        limit = max_quasi_static_rate(self.table, (max(low, table_low), min(high, table_high)),
                                      bin_width=self.param('bin_width'))
        return limit.check(rate)

    def validate(self, request: SweepRequest) -> str:
        """Why a request is refused ('' if it is acceptable)."""
        try:
            return self._refusal(request)
        except (PsrError, ValueError) as error:   # no request may take the node down
            return f'refused: {error}'

    def _refusal(self, request: SweepRequest) -> str:
        servo = self.rig.servo
        try:
            plan = SweepPlan(request)
        except ValueError as error:
            return str(error)
        low, high = plan.extremes()
        what = 'the dwell plan with its doublets' if request.is_dwell_plan else 'the sweep'
        if low < servo.min or high > servo.max:
            return (f'refused: {what} spans [{math.degrees(low):.2f}, '
                    f'{math.degrees(high):.2f}] deg, outside the servo limits '
                    f'[{math.degrees(servo.min):.2f}, {math.degrees(servo.max):.2f}] deg')
        if request.is_dwell_plan:
            # The ramps between levels only move the rig between measurements (each level
            # settles for the doublet spacing first): no quasi-static limit, the servo's.
            if request.rate > servo.rate_limit:
                return (f'refused: ramp rate {math.degrees(request.rate):.4g} deg/s exceeds the '
                        f'servo rate limit {math.degrees(servo.rate_limit):.4g} deg/s')
            return ''
        problem = self._rate_problem(request.rate, low, high)
        return f'refused: {problem} (not quasi-static for this model; see max_rate)' \
            if problem else ''

    async def _on_start(self, request: StartSweep.Request,
                        response: StartSweep.Response) -> StartSweep.Response:
        dwell_time = self.param('dwell_time')
        levels = tuple(float(x) for x in request.dwell_delta_e)
        if levels:
            if self.rig.damping_dwells is None:
                response.accepted = False
                response.message = (f'refused: the rig config {self.rig.source} has no '
                                    'damping_dwells: section (the doublets of a dwell plan)')
                return response
            sweep = SweepRequest(request.delta_e_start, request.delta_e_end, request.rate,
                                 request.settle_time, request.round_trip,
                                 dwell_delta_e=levels, doublets=self.rig.damping_dwells)
        else:
            sweep = SweepRequest(request.delta_e_start, request.delta_e_end, request.rate,
                                 request.settle_time, request.round_trip,
                                 tuple(self.param('dwell_deflections')) if dwell_time > 0
                                 else (), dwell_time)
        with self._lock:
            if self.state.running:
                response.accepted = False
                response.message = f'refused: sweep {self.run_id} is {self.state}; abort it first'
                return response
        problem = self.validate(sweep)
        if problem:
            response.accepted, response.message = False, problem
            return response
        if self.param('arm_rig'):
            armed, message = await self._arm()
            if not armed:
                response.accepted, response.message = False, f'refused: cannot arm: {message}'
                return response
        with self._lock:
            plan = SweepPlan(sweep)
            self.run = SweepRun(
                plan, f'sweep-{time.strftime("%Y%m%d-%H%M%S")}-{uuid.uuid4().hex[:6]}',
                self.rig.servo.safe, started_wall=time.monotonic(),
                resume_after_hold=self.param('on_driver_restart') == 'resume')
            self.diagram = OnlineOrbitDiagram(SweepAnalysisOptions(
                q_tol=self.param('q_tolerance'), bin_width=self.param('bin_width')))
        response.accepted, response.run_id = True, self.run_id
        if sweep.doublets is not None:
            spec = sweep.doublets
            response.message = (
                f'dwell plan {self.run_id}: {len(levels)} levels '
                f'({", ".join(f"{math.degrees(x):.2f}" for x in levels)} deg) x '
                f'{spec.doublets_per_dwell} doublets of {math.degrees(spec.amplitude):g} deg, '
                f'{plan.duration:.0f} rig s')
        else:
            response.message = (f'sweep {self.run_id}: {math.degrees(sweep.delta_e_start):.2f} '
                                f'-> {math.degrees(sweep.delta_e_end):.2f} deg at '
                                f'{math.degrees(sweep.rate):.4f} deg/s, '
                                f'{plan.duration:.0f} rig s')
        self.get_logger().info(response.message)
        return response

    async def _arm(self) -> tuple[bool, str]:
        # A coroutine: the executor keeps spinning (samples, timers) while the driver answers,
        # so one thread suffices; a multi-threaded executor costs far more per sample.
        deadline = time.monotonic() + ARM_SERVICE_WAIT
        while not self.arm_client.service_is_ready():
            if time.monotonic() > deadline:
                return False, 'no rig/arm service (is daq_node running?)'
            await self._pause(0.1)
        result = await self.arm_client.call_async(SetBool.Request(data=True))
        return result.success, result.message

    async def _pause(self, seconds: float) -> None:
        """Yield to the executor for `seconds` (discovery of a just-started driver)."""
        await sleep_async(self, seconds)

    async def _disarm(self, reason: str) -> None:
        """Disarm the rig at the end of a sweep; the driver and the rig agree it is safe."""
        deadline = time.monotonic() + ARM_SERVICE_WAIT
        while not self.arm_client.service_is_ready():
            if time.monotonic() > deadline:
                self.get_logger().error(f'cannot disarm the rig after {reason}: no rig/arm '
                                        'service (the rig disarms itself without commands)')
                return
            await self._pause(0.1)
        result = await self.arm_client.call_async(SetBool.Request(data=False))
        if not result.success:
            self.get_logger().error(f'disarm after {reason}: {result.message}')

    def _on_abort(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            running = self.state.running
            if running:
                self._finish(SweepState.ABORTED, 'abort requested')
        response.success = True
        response.message = f'sweep {self.run_id} aborted; the rig is disarmed' \
            if running else 'no sweep running'
        self.get_logger().warning(response.message)
        return response

    # ---- the sweep/run action -------------------------------------------------------------

    async def _execute_run(self, goal_handle: ServerGoalHandle) -> RunSweep.Result:
        """Start the run (as sweep/start would), report it until it ends; cancel aborts it."""
        goal = goal_handle.request
        started = await self._on_start(StartSweep.Request(
            delta_e_start=goal.delta_e_start, delta_e_end=goal.delta_e_end, rate=goal.rate,
            settle_time=goal.settle_time, round_trip=goal.round_trip,
            dwell_delta_e=list(goal.dwell_delta_e)), StartSweep.Response())
        result = RunSweep.Result(accepted=started.accepted, run_id=started.run_id,
                                 message=started.message)
        if not started.accepted:
            result.final_state = SweepState.IDLE
            goal_handle.abort()
            return result
        run_id, first_point = started.run_id, self.points_published
        while True:
            with self._lock:
                mine = self.run_id == run_id
                if goal_handle.is_cancel_requested and mine and self.state.running:
                    self._finish(SweepState.ABORTED, 'canceled by the sweep/run client')
                    self.get_logger().warning(f'sweep {run_id} canceled; the rig is disarmed')
                state = self.state
                reason = self.run.end_reason if self.run is not None else ''
                feedback = self._feedback()
            if state in (SweepState.ABORTED, SweepState.DONE) or not mine:
                break
            feedback.points = self.points_published - first_point
            goal_handle.publish_feedback(feedback)
            await sleep_async(self, 1.0 / self.param('status_rate'))
        result.final_state, result.message = state, reason
        result.points = self.points_published - first_point
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif state == SweepState.DONE:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    def _feedback(self) -> RunSweep.Feedback:
        """The run's state now (lock held)."""
        point = self.run.point if self.run is not None else None
        feedback = RunSweep.Feedback(state=self.state, delta_e=self._command, dwell_index=-1,
                                     doublet_index=-1)
        if point is not None:
            feedback.delta_e_target = point.target
            feedback.direction = point.direction
            feedback.progress = float(point.progress)
            feedback.dwell_index, feedback.doublet_index = point.dwell, point.doublet
        return feedback

    def _finish(self, state: SweepState, reason: str) -> None:
        """End the sweep (lock held): commands stop and the rig is disarmed."""
        if self.run is not None:
            self.run.finish(state, reason)
        self._disarm_after(state, reason)

    def _disarm_after(self, state: SweepState, reason: str) -> None:
        executor = self.executor
        assert executor is not None, 'a run ends only from a callback, under an executor'
        executor.create_task(self._disarm(f'sweep {self.run_id} {state}: {reason}'))

    # ---- rig time -----------------------------------------------------------------------

    def _on_sample(self, sample: RigSample) -> None:
        stamp = sample.rig_stamp.sec + sample.rig_stamp.nanosec * 1e-9
        now = time.monotonic()
        with self._lock:
            self._last_sample_wall = now
            self._window_samples += 1
            self._rate_monitor.tick(stamp)
            run = self.run
            if run is None or not run.running:
                return
            step = run.on_sample(stamp, sample.status, now)
            stepped, points = step.command_stepped, []
            if step.resumed:
                self.get_logger().warning(f'sweep {run.run_id} resumes after a hold; the rig '
                                          'stayed armed')
            if step.ended:
                self._disarm_after(step.state, step.ended)
                if step.state == SweepState.DONE:
                    self.get_logger().info(f'sweep {run.run_id} done')
                    if self.diagram is not None:
                        points = self.diagram.flush()
                else:
                    self.get_logger().error(f'sweep {run.run_id} aborted: {step.ended}')
                    return
            elif self.diagram is not None and run.point.direction:
                points = self.diagram.update(stamp, sample.theta, sample.q, sample.delta_e,
                                             run.point.direction)
        if stepped or stamp - self._last_command_stamp >= 1.0 / self.param('command_rate'):
            self._last_command_stamp = stamp
            self._publish_command()
        for point in points:
            message = BifurcationPoint(delta_e=point.delta_e, theta=point.theta,
                                       kind=POINT_KINDS[point.kind], direction=point.direction)
            message.header.stamp = sample.header.stamp
            self.points_pub.publish(message)
            self.points_published += 1

    def _on_command_timer(self) -> None:
        """Wall-clock keep-alive: repeat the command when rig samples are sparse or gone."""
        if time.monotonic() - self._last_command_wall >= 1.0 / self.param('command_rate'):
            self._publish_command()

    def _publish_command(self) -> None:
        now = time.monotonic()
        with self._lock:
            running = self.state.running and self.state != SweepState.HOLDING
            if (running and self.run is not None
                    and now - self._last_sample_wall > self.param('link_timeout')):
                self.run.hold()
                self.get_logger().warning(f'sweep {self.run_id} holds: no rig samples for '
                                          f'{self.param("link_timeout"):g} s')
            if not running:
                return
            servo = self.rig.servo
            delta_e = min(max(self._command, servo.min), servo.max)
        # A zero stamp: apply at once (the schedule already follows rig time).
        self._last_command_wall = now
        self.command_pub.publish(TailplaneCommand(delta_e=delta_e, source=self.get_name()))

    def diagnostics(self) -> DiagnosticArray:
        """The sweep's state and the rig samples it runs on, since the last report."""
        report = StatusBuilder(f'{self.get_name()}: sweep', self.rig.name)
        with self._lock:
            state, run_id = self.state, self.run_id
            point = self.run.point if self.run is not None else None
            samples, self._window_samples = self._window_samples, 0
            running = state.running
            if samples:
                self._rate_monitor.check(report)
            reason = self.run.end_reason if self.run is not None else ''
        progress = float(point.progress) if point is not None and running else math.nan
        if state == SweepState.HOLDING:
            report.summary(WARN, f'sweep {run_id} holds: no rig samples')
        elif running and not samples:
            report.summary(STALE, f'sweep {run_id} is {state} but no rig samples arrive')
        elif state == SweepState.ABORTED:
            report.summary(WARN, f'sweep {run_id} aborted: {reason}')
        else:
            report.summary(OK, f'{state} {run_id}'.strip() if running else state)
        report.extend([('state', state), ('run_id', run_id), ('progress', f'{progress:.3f}'),
                       ('delta_e_command_deg', f'{math.degrees(self._command):.3f}'),
                       ('samples', samples), ('points_published', self.points_published),
                       ('end_reason', reason)])
        return report.array(self)

    def publish_diagnostics(self) -> None:
        self.diagnostics_pub.publish(self.diagnostics())

    def _publish_status(self) -> None:
        with self._lock:
            point = self.run.point if self.run is not None else None
            state = self.state
            message = SweepStatus(state=state, delta_e=self._command, run_id=self.run_id,
                                  dwell_index=-1, doublet_index=-1)
            if point is not None:
                message.delta_e_target = point.target
                message.direction = point.direction if state.running else 0
                message.progress = float(point.progress if state != SweepState.DONE else 1.0)
                if state.running:
                    message.dwell_index, message.doublet_index = point.dwell, point.doublet
        message.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(message)


def main(args: list[str] | None = None) -> int:
    return run_node(SweepNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
