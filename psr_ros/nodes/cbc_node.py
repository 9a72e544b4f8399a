"""CBC node: control-based continuation on the rig, served as the action cbc/run.

The node closes the stabilising feedback loop of ``psr_ros.core.cbc`` at the rig rate through
``daq_node``: every ``rig/sample`` goes into a queue that the continuation (``run_cbc``, on a
worker thread) reads as its rig interface, and every sample it reads is answered with a
``tailplane/command`` (zero stamp: at once). Each converged point, an open-loop equilibrium or
periodic orbit held by non-invasive control, stable or unstable, is published on
``cbc/points`` as it is found.

Safety (docs/safety.md): the node owns the rig for a run. It designs and checks the
controller before anything moves (a refused design ends the goal with nothing commanded and
the rig not armed), arms the rig at the start, and disarms it at the end, on cancel, on a
divergence of the controlled run (loss of lock, control effort, pitch near the stop), when the
samples stop for ``link_timeout`` and on any other abort. It never re-arms: an e-stop or a
disarm it did not ask for (a sample without STATUS_ARMED after it armed) aborts the run.
"""

from __future__ import annotations

import json
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from psr_interfaces.action import RunCbc
from psr_interfaces.msg import CbcPoint, RigSample, TailplaneCommand
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from std_srvs.srv import SetBool

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.cbc.branch import ContinuationOptions
from psr_ros.core.cbc.controller import ControllerRefusedError, design_controller
from psr_ros.core.cbc.experiment import CbcAbortError
from psr_ros.core.cbc.report import KIND_CYCLE, KIND_EQUILIBRIUM, stability_code, to_report
from psr_ros.core.cbc.rig_interface import RigReading
from psr_ros.core.cbc.run import CbcPlan, run_cbc
from psr_ros.core.cbc.solver import MeasurementOptions
from psr_ros.core.rig.config import load_rig_config
from psr_ros.errors import InputError, PsrError
from psr_ros.nodes.common import (
    COMMAND_QOS,
    DIAGNOSTICS,
    RESULT_QOS,
    RIG_ARM,
    RIG_SAMPLE,
    SAMPLE_QOS,
    TAILPLANE_COMMAND,
    ParameterizedNode,
    ParameterSpec,
    run_node,
    sleep_async,
    wait_until_async,
)
from psr_ros.nodes.diagnostics import OK, STALE, WARN, RigRateMonitor, StatusBuilder
from psr_ros.paths import config_directory

CBC_RUN = 'cbc/run'
CBC_POINTS = 'cbc/points'
IDLE, RUNNING, DONE, ABORTED = 'idle', 'running', 'done', 'aborted'
BRANCHES = (RunCbc.Goal.BRANCH_EQUILIBRIA, RunCbc.Goal.BRANCH_CYCLES)
ARM_SERVICE_WAIT = 10.0  # wall s a run waits for the driver's rig/arm service
LINK_WAIT = 20.0         # wall s a run waits for rig samples (a driver still connecting)
ARMED_WAIT = 10.0        # wall s after arming within which a sample must show the rig armed
POLL_PERIOD = 0.05       # wall s between the action's checks of the worker
GIL_SWITCH_INTERVAL = 2e-4  # s
_DEG = math.pi / 180.0


class RigAbort(CbcAbortError):
    """The rig or its link ended the run (e-stop, an unrequested disarm, stale samples)."""


class RosRig:
    """The rig interface of the continuation over ``rig/sample`` and ``tailplane/command``.

    The executor thread ``offer``s samples; the worker thread ``read``s them in order, blocking
    at most ``link_timeout``. Its rig time is the samples' own ``rig_stamp``.

    Args:
        publish: Sends one tailplane command, rad.
        sample_rate: The rig config's rate, Hz.
        safe: The servo's safe deflection, rad.
        link_timeout: Wall s without a sample before the run aborts.
    """

    def __init__(self, publish: Any, sample_rate: float, safe: float,
                 link_timeout: float) -> None:
        self._publish = publish
        self._rate = sample_rate
        self._safe = safe
        self._timeout = link_timeout
        self._queue: queue.SimpleQueue[RigSample] = queue.SimpleQueue()
        self._armed_seen = False
        self.safe_requested = threading.Event()
        self.samples_read = 0
        self.last_rig_time = math.nan

    @property
    def sample_rate(self) -> float:
        return self._rate

    def offer(self, sample: RigSample) -> None:
        """Queue a sample (executor thread)."""
        self._queue.put(sample)

    def _next(self) -> RigSample:
        try:
            sample = self._queue.get(timeout=self._timeout)
        except queue.Empty:
            self.make_safe()
            raise RigAbort(f'no rig samples for {self._timeout:g} s (stale link; see '
                           'link_timeout); the rig was returned to safe') from None
        if sample.status & RigSample.STATUS_ESTOP:
            self.make_safe()
            raise RigAbort('emergency stop on the rig; the run never re-arms it')
        if sample.status & RigSample.STATUS_ARMED:
            self._armed_seen = True
        elif self._armed_seen:
            self.make_safe()
            raise RigAbort(f'the rig was disarmed (status {sample.status:#x}) and a CBC run '
                           'never re-arms it; start a new run when safe')
        return sample

    def wait_armed(self, timeout: float) -> None:
        """Drop the samples from before the arm until one shows the rig armed."""
        deadline = time.monotonic() + timeout
        while not self._armed_seen:
            if time.monotonic() > deadline:
                self.make_safe()
                raise RigAbort(f'the rig did not show armed within {timeout:g} s of the arm')
            self._next()

    def read(self) -> RigReading:
        sample = self._next()
        self.samples_read += 1
        t = sample.rig_stamp.sec + sample.rig_stamp.nanosec * 1e-9
        self.last_rig_time = t
        return RigReading(t, sample.theta, sample.q, sample.delta_e)

    def set_command(self, delta_e: float) -> None:
        if not self.safe_requested.is_set():
            self._publish(float(delta_e))

    def make_safe(self) -> None:
        # The disarm itself is the action's (it awaits the driver's answer); commanding the
        # safe deflection and stopping here needs no round trip.
        if not self.safe_requested.is_set():
            self._publish(self._safe)
        self.safe_requested.set()


@dataclass(frozen=True)
class RunProgress:
    """What the feedback and the diagnostics report of the run in progress."""

    stage: str = ''
    branch_id: int = 0
    points: int = 0
    delta_e: float = math.nan
    amplitude: float = math.nan
    residual: float = math.nan


class CbcNode(ParameterizedNode):
    """Serves cbc/run. See the README for topics and parameters."""

    PARAMETERS = (
        ParameterSpec('rig_config', str(config_directory() / 'rigs' / 'hawk_1dof.yaml'),
                      'rig YAML with a cbc: section: model, servo envelope, safe deflection, '
                      'feedback design and abort limits', read_only=True),
        ParameterSpec('bifurcations', '', 'bifurcation.json of a prior sweep analysis: its '
                      'Hopf points start the cycle branches (empty: the equilibrium '
                      "branch's eigenvalue crossings)"),
        ParameterSpec('settle', MeasurementOptions.settle, 'hold after a reference change '
                      'before a measurement, rig s', minimum=0.5),
        ParameterSpec('equilibrium_record', MeasurementOptions.equilibrium_record,
                      'record per equilibrium point, rig s (at least two deflection-step '
                      'periods)', minimum=2.0 * MeasurementOptions.step_period),
        ParameterSpec('theta_step', ContinuationOptions.theta_step, 'largest step of the '
                      'pitch reference along the equilibrium branch, rad', minimum=0.05 * _DEG,
                      maximum=3.0 * _DEG),
        ParameterSpec('arm_rig', True, 'arm the rig (rig/arm) when a run starts'),
        ParameterSpec('link_timeout', 2.0, 'wall s without rig samples before a run aborts '
                      'and the rig is made safe', minimum=0.1),
        ParameterSpec('feedback_rate', 5.0, 'action feedback rate, Hz of wall time',
                      minimum=0.2, maximum=50.0),
        ParameterSpec('result_dir', '', 'folder for the cbc.json of each run (empty: none '
                      'written)'),
        ParameterSpec('diagnostics_period', 1.0, 'wall seconds between /diagnostics reports',
                      minimum=0.1),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('cbc_node', **kwargs)
        self.rig = load_rig_config(self.param('rig_config'))
        self._lock = threading.Lock()
        self.state = IDLE
        self._end_reason = ''
        self._rig: RosRig | None = None
        self._stop = threading.Event()
        self._progress = RunProgress()
        self.points_published = 0
        self._rate_monitor = RigRateMonitor(self.rig.sample_rate_hz)
        self._window_samples = 0
        self._last_sample_wall = -math.inf

        group = ReentrantCallbackGroup()
        self.command_pub = self.create_publisher(TailplaneCommand, TAILPLANE_COMMAND, COMMAND_QOS)
        self.points_pub = self.create_publisher(CbcPoint, CBC_POINTS, RESULT_QOS)
        self.create_subscription(RigSample, RIG_SAMPLE, self._on_sample, SAMPLE_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self.arm_client = self.create_client(SetBool, RIG_ARM, callback_group=group)
        self._server = ActionServer(
            self, RunCbc, CBC_RUN, execute_callback=self._execute,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            cancel_callback=lambda goal_handle: CancelResponse.ACCEPT, callback_group=group)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diagnostics_group = MutuallyExclusiveCallbackGroup()
        self._diagnostics_timer = self.create_timer(self.param('diagnostics_period'),
                                                    self.publish_diagnostics,
                                                    callback_group=self._diagnostics_group)

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if 'diagnostics_period' in changed:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(changed['diagnostics_period'],
                                                        self.publish_diagnostics,
                                                        callback_group=self._diagnostics_group)

    # ---- samples (executor thread) ----------------------------------------------------------

    def _on_sample(self, sample: RigSample) -> None:
        stamp = sample.rig_stamp.sec + sample.rig_stamp.nanosec * 1e-9
        with self._lock:
            self._last_sample_wall = time.monotonic()
            self._window_samples += 1
            self._rate_monitor.tick(stamp)
            rig = self._rig
        if rig is not None:
            rig.offer(sample)

    # ---- the run ------------------------------------------------------------------------------

    def plan(self, goal: RunCbc.Goal) -> CbcPlan:
        """The continuation plan of a goal.

        Raises:
            InputError: The goal is unusable; the message names the field and the fix.
        """
        servo = self.rig.servo
        if self.rig.cbc is None:
            raise InputError(f'refused: the rig config {self.rig.source} has no cbc: section (the '
                           'feedback design and abort limits); add one to run CBC')
        if goal.branch not in BRANCHES:
            raise InputError(f'refused: branch {goal.branch!r} is not one of {", ".join(BRANCHES)}')
        for name in ('delta_e_from', 'delta_e_to', 'step', 'rig_time_budget'):
            if not math.isfinite(getattr(goal, name)):
                raise InputError(f'refused: {name} is not finite')
        for name in ('delta_e_from', 'delta_e_to'):
            value = getattr(goal, name)
            if not servo.min <= value <= servo.max:
                raise InputError(f'refused: {name} = {math.degrees(value):.2f} deg is outside the '
                               f'servo travel [{math.degrees(servo.min):.2f}, '
                               f'{math.degrees(servo.max):.2f}] deg')
        if abs(goal.delta_e_to - goal.delta_e_from) < 0.1 * _DEG:
            raise InputError('refused: delta_e_from and delta_e_to are less than 0.1 deg apart; '
                           'give a range to trace')
        if goal.step < 0 or goal.rig_time_budget < 0:
            raise InputError('refused: step and rig_time_budget must be >= 0 (0: the default)')
        lo, hi = sorted((goal.delta_e_from, goal.delta_e_to))
        options = ContinuationOptions((lo, hi), theta_step=self.param('theta_step'))
        if goal.step > 0:
            options = replace(options, max_delta_e_step=goal.step)
        if goal.rig_time_budget > 0:
            options = replace(options, max_rig_time=goal.rig_time_budget)
        measurement = MeasurementOptions(settle=self.param('settle'),
                                         ramp=min(1.0, 0.5 * self.param('settle')),
                                         equilibrium_record=self.param('equilibrium_record'))
        return CbcPlan(options, measurement, cycle_starts=self._cycle_starts(lo, hi),
                       cycles=goal.branch == RunCbc.Goal.BRANCH_CYCLES,
                       start=goal.delta_e_from)

    def _cycle_starts(self, low: float, high: float) -> tuple[float, ...] | None:
        path = self.param('bifurcations')
        if not path:
            return None
        try:
            found = json.loads(Path(path).read_text(encoding='utf-8'))['bifurcations']
            hopf = (BifurcationKind.HOPF_SUPERCRITICAL, BifurcationKind.HOPF_SUBCRITICAL)
            starts = sorted({round(math.radians(b['delta_e_deg']), 6) for b in found
                             if b['type'] in hopf})
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise InputError(f'refused: parameter bifurcations = {path}: not a readable '
                           f'bifurcation.json ({error}); fix the path or set it to ""') from None
        return tuple(s for s in starts if low <= s <= high)

    async def _execute(self, goal_handle: ServerGoalHandle) -> RunCbc.Result:
        goal = goal_handle.request
        result = RunCbc.Result()
        try:
            plan = self.plan(goal)
            design = design_controller(self.rig)
        except (PsrError, ControllerRefusedError) as error:
            return self._refuse(goal_handle, result, str(error))
        with self._lock:
            if self.state == RUNNING:
                return self._refuse(goal_handle, result, 'refused: a CBC run is in progress; '
                                    'cancel it first')
            self.state = RUNNING
            self._end_reason = ''
            self._progress = RunProgress(stage='equilibria')
        if not await wait_until_async(self, self._streaming, LINK_WAIT):
            with self._lock:
                self.state = IDLE
            return self._refuse(goal_handle, result, f'refused: no rig samples within '
                                f'{LINK_WAIT:g} s (is daq_node running and the rig streaming?)')
        if self.param('arm_rig'):
            armed, message = await self._arm()
            if not armed:
                with self._lock:
                    self.state = IDLE
                return self._refuse(goal_handle, result, f'refused: cannot arm: {message}')
        rig = RosRig(self._command, self.rig.sample_rate_hz, self.rig.servo.safe,
                     self.param('link_timeout'))
        self._stop.clear()
        outcome: dict[str, Any] = {}
        worker = threading.Thread(target=self._work, args=(rig, design, plan, outcome),
                                  name='cbc-run', daemon=True)
        with self._lock:
            self._rig = rig
        self.get_logger().info(
            f'CBC run: {goal.branch} from {math.degrees(goal.delta_e_from):.2f} to '
            f'{math.degrees(goal.delta_e_to):.2f} deg; {design.summary()}')
        worker.start()
        disarmed = False
        last_feedback = 0.0
        while worker.is_alive():
            if goal_handle.is_cancel_requested:
                self._stop.set()
            if rig.safe_requested.is_set() and not disarmed:
                await self._disarm('the run returned the rig to safe')
                disarmed = True
            if time.monotonic() - last_feedback >= 1.0 / self.param('feedback_rate'):
                last_feedback = time.monotonic()
                goal_handle.publish_feedback(self._feedback(rig))
            await sleep_async(self, POLL_PERIOD)
        worker.join()
        with self._lock:
            self._rig = None
        if not disarmed:
            await self._disarm('the end of the run')
        return self._finish(goal_handle, result, rig, outcome)

    def _streaming(self) -> bool:
        with self._lock:
            return time.monotonic() - self._last_sample_wall < 0.5

    def _refuse(self, goal_handle: ServerGoalHandle, result: RunCbc.Result,
                message: str) -> RunCbc.Result:
        result.success, result.message = False, message
        self.get_logger().warning(message)
        goal_handle.abort()
        return result

    def _work(self, rig: RosRig, design: Any, plan: CbcPlan, outcome: dict[str, Any]) -> None:
        """The continuation (worker thread); leaves the rig safe whatever happens."""
        try:
            rig.wait_armed(ARMED_WAIT if self.param('arm_rig') else self.param('link_timeout'))
            outcome['result'] = run_cbc(rig, self.rig, design, plan, on_point=self._on_point,
                                        should_stop=self._stop.is_set,
                                        recover_from_aborts=False)
        except CbcAbortError as error:
            outcome['error'] = str(error)
        except Exception as error:  # noqa: BLE001 - any failure must still leave the rig safe
            outcome['error'] = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(outcome['error'])
        finally:
            rig.make_safe()

    def _finish(self, goal_handle: ServerGoalHandle, result: RunCbc.Result, rig: RosRig,
                outcome: dict[str, Any]) -> RunCbc.Result:
        run = outcome.get('result')
        canceled = goal_handle.is_cancel_requested
        if run is not None:
            result.success = bool(run.success) and not canceled
            result.message = run.message
            result.rig_time = float(run.rig_time)
            result.points = sum(len(b.points) for b in run.branches)
            result.special_types = [s.kind for s in run.special_points]
            result.special_delta_e = [float(s.delta_e) for s in run.special_points]
            result.special_std_error = [float(s.delta_e_stderr) for s in run.special_points]
            result.result_path = self._write_result(run)
        else:
            result.success = False
            result.message = outcome.get('error', 'the run ended without a result')
            result.rig_time = rig.samples_read / self.rig.sample_rate_hz
        if canceled and 'stopped on request' not in result.message:
            result.message = f'canceled: {result.message}'
        with self._lock:
            self.state = DONE if result.success else ABORTED
            self._end_reason = result.message
        level = self.get_logger().info if result.success else self.get_logger().warning
        level(f'CBC run {self.state}: {result.message} ({result.points} points, '
              f'{result.rig_time:.0f} rig s); the rig is disarmed')
        if canceled:
            goal_handle.canceled()
        elif result.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    def _write_result(self, run: Any) -> str:
        folder = self.param('result_dir')
        if not folder:
            return ''
        path = Path(folder) / 'cbc.json'
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            report = to_report(run.branches, run.special_points, rig_time=run.rig_time,
                               success=run.success, message=run.message,
                               source=self.get_fully_qualified_name())
            path.write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
        except OSError as error:
            self.get_logger().error(f'cannot write {path}: {error}')
            return ''
        return str(path)

    def _on_point(self, branch_id: int, point: Any) -> None:
        """Publish a converged point (worker thread)."""
        message = CbcPoint(branch_id=branch_id,
                           kind=KIND_EQUILIBRIUM if branch_id == 0 else KIND_CYCLE,
                           delta_e=point.delta_e, delta_e_std_error=point.delta_e_stderr,
                           theta=point.theta, amplitude=point.amplitude,
                           amplitude_std_error=point.amplitude_stderr, omega=point.omega,
                           harmonics_cos=[a for a, _ in point.harmonics],
                           harmonics_sin=[b for _, b in point.harmonics],
                           residual=point.residual, noise_level=point.noise_level,
                           stability=stability_code(point.stable), rig_time=point.rig_time)
        message.header.stamp = self.get_clock().now().to_msg()
        self.points_pub.publish(message)
        with self._lock:
            self.points_published += 1
            self._progress = RunProgress(
                stage='equilibria' if branch_id == 0 else 'cycles', branch_id=branch_id,
                points=self._progress.points + 1, delta_e=point.delta_e,
                amplitude=point.amplitude, residual=point.residual)

    def _feedback(self, rig: RosRig) -> RunCbc.Feedback:
        with self._lock:
            p = self._progress
        return RunCbc.Feedback(stage=p.stage, branch_id=p.branch_id, points=p.points,
                               delta_e=p.delta_e, amplitude=p.amplitude, residual=p.residual,
                               rig_time=rig.samples_read / self.rig.sample_rate_hz)

    def _command(self, delta_e: float) -> None:
        servo = self.rig.servo
        self.command_pub.publish(TailplaneCommand(delta_e=min(max(delta_e, servo.min),
                                                              servo.max),
                                                  source=self.get_name()))

    async def _arm(self) -> tuple[bool, str]:
        deadline = time.monotonic() + ARM_SERVICE_WAIT
        while not self.arm_client.service_is_ready():
            if time.monotonic() > deadline:
                return False, 'no rig/arm service (is daq_node running?)'
            await sleep_async(self, 0.1)
        response = await self.arm_client.call_async(SetBool.Request(data=True))
        return response.success, response.message

    async def _disarm(self, reason: str) -> None:
        deadline = time.monotonic() + ARM_SERVICE_WAIT
        while not self.arm_client.service_is_ready():
            if time.monotonic() > deadline:
                self.get_logger().error(f'cannot disarm the rig after {reason}: no rig/arm '
                                        'service (the rig disarms itself without commands)')
                return
            await sleep_async(self, 0.1)
        response = await self.arm_client.call_async(SetBool.Request(data=False))
        if not response.success:
            self.get_logger().error(f'disarm after {reason}: {response.message}')

    # ---- diagnostics --------------------------------------------------------------------------

    def diagnostics(self) -> DiagnosticArray:
        """The run's state and the rig samples it runs on, since the last report."""
        report = StatusBuilder(f'{self.get_name()}: cbc', self.rig.name)
        with self._lock:
            state, reason, progress = self.state, self._end_reason, self._progress
            samples, self._window_samples = self._window_samples, 0
            if samples:
                self._rate_monitor.check(report)
        if state == RUNNING and not samples:
            report.summary(STALE, 'a CBC run is in progress but no rig samples arrive')
        elif state == ABORTED:
            report.summary(WARN, f'CBC run aborted: {reason}')
        else:
            report.summary(OK, f'{state}: {progress.stage}' if state == RUNNING else state)
        report.extend([('state', state), ('stage', progress.stage),
                       ('branch_id', progress.branch_id), ('points', progress.points),
                       ('delta_e_deg', f'{math.degrees(progress.delta_e):.3f}'),
                       ('amplitude_deg', f'{math.degrees(progress.amplitude):.3f}'),
                       ('residual_deg', f'{math.degrees(progress.residual):.4f}'),
                       ('samples', samples), ('points_published', self.points_published),
                       ('end_reason', reason)])
        return report.array(self)

    def publish_diagnostics(self) -> None:
        self.diagnostics_pub.publish(self.diagnostics())

    def close(self) -> None:
        """Stop a run in progress (node shutdown): the worker makes the rig safe."""
        self._stop.set()


def main(args: list[str] | None = None) -> int:
    # The loop's latency is the executor thread's hand-over of each sample to the worker; at
    # the default 5 ms switch interval a busy executor would hold the worker back for up to
    # that long, several samples of a rig run faster than real time.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    return run_node(CbcNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
