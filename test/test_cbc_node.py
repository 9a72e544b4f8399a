"""cbc_node: the cbc/run action against a stand-in driver stepping the emulated rig per command:
points, arm and disarm, cancel, e-stop and unrequested disarms, refusals."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import yaml
from action_msgs.msg import GoalStatus
from psr_interfaces.action import RunCbc
from psr_interfaces.msg import CbcPoint, RigSample, TailplaneCommand
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool

from psr_ros.core.cbc.emulated_rig import SimulatedRig
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.rig.config import load_rig_config
from psr_ros.nodes.cbc_node import CbcNode
from psr_ros.nodes.common import COMMAND_QOS, SAMPLE_QOS

REPO = Path(__file__).resolve().parent.parent
HAWK_PATH = REPO / 'config' / 'rigs' / 'hawk_1dof.yaml'
HAWK = load_rig_config(HAWK_PATH)
DEG = math.radians(1.0)


class SteppedDriver:
    """A daq_node stand-in on the probe node: rig/arm, and one emulated-rig sample per command.

    Answering each command with the next sample closes the loop without a real-time clock, as
    fast as the executor turns; a keep-alive timer streams samples while nobody commands.
    """

    def __init__(self, ros, seed: int = 0) -> None:
        self.sim = SimulatedRig(HAWK, seed=seed)
        self.armed = False
        self.extra_status = 0
        self.muted = False
        self.arm_requests: list[bool] = []
        self.commands: list[float] = []
        self._last = 0.0
        self._publisher = ros.probe.create_publisher(RigSample, 'rig/sample', SAMPLE_QOS)
        ros.probe.create_subscription(TailplaneCommand, 'tailplane/command', self._on_command,
                                      COMMAND_QOS)
        ros.probe.create_service(SetBool, 'rig/arm', self._on_arm)
        ros.probe.create_timer(0.01, self._keep_alive)

    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.arm_requests.append(bool(request.data))
        self.armed = bool(request.data) and not self.extra_status & RigSample.STATUS_ESTOP
        if not self.armed:
            self.sim.make_safe()
        response.success = True
        return response

    def disarm_unrequested(self, status: int = 0) -> None:
        """The rig disarms by itself (watchdog, operator) or latches an e-stop."""
        self.armed = False
        self.extra_status = status
        self.sim.make_safe()

    def _on_command(self, command: TailplaneCommand) -> None:
        if self.armed:
            self.commands.append(command.delta_e)
            self.sim.set_command(command.delta_e)
        self.step()

    def _keep_alive(self) -> None:
        if time.monotonic() - self._last > 0.01:
            self.step()

    def step(self) -> None:
        if self.muted:
            return
        reading = self.sim.read()
        sample = RigSample(seq=self.sim.samples, theta=reading.theta, q=reading.q,
                           delta_e=reading.delta_e,
                           status=(RigSample.STATUS_ARMED if self.armed else 0) | self.extra_status)
        sample.rig_stamp.sec = int(reading.t)
        sample.rig_stamp.nanosec = int(round((reading.t % 1.0) * 1e9)) % 1_000_000_000
        self._last = time.monotonic()
        self._publisher.publish(sample)


def cbc_node(ros, **parameters: object) -> CbcNode:
    parameters.setdefault('rig_config', str(HAWK_PATH))
    parameters.setdefault('settle', 1.0)
    parameters.setdefault('equilibrium_record', 4.0)
    parameters.setdefault('feedback_rate', 20.0)
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return ros.add(CbcNode(context=ros.context, parameter_overrides=overrides))


def send(ros, goal: RunCbc.Goal, feedback: list[RunCbc.Feedback]) -> ClientGoalHandle:
    client = ActionClient(ros.probe, RunCbc, 'cbc/run')
    assert ros.spin_until(client.server_is_ready, 10.0)
    sent = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    assert ros.spin_until(sent.done, 10.0) and sent.result().accepted
    return sent.result()


def equilibria(from_deg: float, to_deg: float) -> RunCbc.Goal:
    return RunCbc.Goal(branch='equilibria', delta_e_from=from_deg * DEG, delta_e_to=to_deg * DEG)


def outcome_of(ros, handle: ClientGoalHandle, timeout: float):
    future = handle.get_result_async()
    assert ros.spin_until(future.done, timeout), 'the run did not end in time'
    return future.result()


def test_equilibria_are_published_and_the_rig_is_armed_then_disarmed(ros) -> None:
    driver = SteppedDriver(ros)
    points = ros.collect(CbcPoint, 'cbc/points')
    node = cbc_node(ros)
    feedback: list[RunCbc.Feedback] = []
    outcome = outcome_of(ros, send(ros, equilibria(-5.0, -6.0), feedback), 60.0)
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.message
    result = outcome.result
    assert result.success and result.points >= 3 and result.rig_time > 10.0
    assert ros.spin_until(lambda: len(points) == result.points, 5.0)
    assert driver.arm_requests == [True, False], 'armed at the start, disarmed at the end'
    assert all(p.kind == CbcPoint.KIND_EQUILIBRIUM and p.branch_id == 0 for p in points)
    delta_e = [p.delta_e for p in points]
    assert min(delta_e) < -5.9 * DEG and max(delta_e) > -5.1 * DEG
    truth = plant_from_config(HAWK)
    for p in points:
        assert abs(p.theta - float(truth.trim(p.delta_e))) < 0.15 * DEG
        assert p.stability in (CbcPoint.STABLE, CbcPoint.UNSTABLE)
    assert feedback and feedback[-1].stage == 'equilibria' and feedback[-1].points >= 1
    assert all(HAWK.servo.min <= c <= HAWK.servo.max for c in driver.commands)
    assert node.state == 'done'


def test_cancel_returns_the_rig_to_safe_and_disarms(ros) -> None:
    driver = SteppedDriver(ros)
    node = cbc_node(ros)
    handle = send(ros, equilibria(-5.0, -12.0), [])
    assert ros.spin_until(lambda: len(driver.commands) > 300, 20.0)
    canceling = handle.cancel_goal_async()
    assert ros.spin_until(canceling.done, 5.0)
    outcome = outcome_of(ros, handle, 10.0)
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert not outcome.result.success and 'stopped on request' in outcome.result.message
    assert driver.arm_requests == [True, False]
    assert driver.commands[-1] == pytest.approx(HAWK.servo.safe), 'the last command is safe'
    count = len(driver.commands)
    ros.spin_for(0.3)
    assert len(driver.commands) == count, 'no commands after the cancel'
    assert node.state == 'aborted'


@pytest.mark.parametrize('status, reason', [(RigSample.STATUS_ESTOP, 'emergency stop'),
                                            (0, 'never re-arms')])
def test_estop_or_unrequested_disarm_aborts_and_never_rearms(ros, status: int,
                                                             reason: str) -> None:
    driver = SteppedDriver(ros)
    cbc_node(ros)
    handle = send(ros, equilibria(-5.0, -12.0), [])
    assert ros.spin_until(lambda: len(driver.commands) > 200, 20.0)
    driver.disarm_unrequested(status)
    outcome = outcome_of(ros, handle, 10.0)
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert reason in outcome.result.message
    assert driver.arm_requests == [True, False], 'disarmed once, never re-armed'


def test_a_too_weak_controller_is_refused_before_anything_moves(ros, tmp_path: Path) -> None:
    data = yaml.safe_load(HAWK_PATH.read_text(encoding='utf-8'))
    data['rig']['cbc']['added_damping'] = 0.5
    weak = tmp_path / 'weak.yaml'
    weak.write_text(yaml.safe_dump(data), encoding='utf-8')
    driver = SteppedDriver(ros)
    cbc_node(ros, rig_config=str(weak))
    outcome = outcome_of(ros, send(ros, equilibria(-5.0, -6.0), []), 10.0)
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert 'too weak' in outcome.result.message and 'Fix' in outcome.result.message
    assert driver.arm_requests == [] and driver.commands == []


def test_goals_outside_the_envelope_are_refused_naming_the_field(ros) -> None:
    driver = SteppedDriver(ros)
    cbc_node(ros)
    outcome = outcome_of(ros, send(ros, equilibria(-5.0, -45.0), []), 10.0)
    assert 'delta_e_to' in outcome.result.message and 'servo travel' in outcome.result.message
    bad = RunCbc.Goal(branch='orbits', delta_e_from=-5 * DEG, delta_e_to=-6 * DEG)
    outcome = outcome_of(ros, send(ros, bad, []), 10.0)
    assert 'branch' in outcome.result.message and 'equilibria' in outcome.result.message
    assert driver.arm_requests == []


def test_stale_samples_abort_the_run(ros) -> None:
    driver = SteppedDriver(ros)
    node = cbc_node(ros, link_timeout=0.3)
    handle = send(ros, equilibria(-5.0, -12.0), [])
    assert ros.spin_until(lambda: len(driver.commands) > 100, 20.0)
    driver.muted = True
    outcome = outcome_of(ros, handle, 10.0)
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert 'no rig samples' in outcome.result.message
    assert driver.arm_requests == [True, False]
    assert node.state == 'aborted'
