"""sweep_node: refusals, a sweep and a damping-dwell plan on the emulated rig, abort, and holding
through a lost driver."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticStatus
from helpers.emulator import Emulator, make_node
from helpers.ros_harness import received_columns
from psr_interfaces.action import RunSweep
from psr_interfaces.msg import BifurcationPoint, RigSample, SweepStatus, TailplaneCommand
from psr_interfaces.srv import StartSweep
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from std_srvs.srv import SetBool, Trigger

from psr_ros.core.rig.config import load_rig_config
from psr_ros.core.sweep.damping_dwells import find_doublets
from psr_ros.nodes.sweep_node import SweepNode

REPO = Path(__file__).resolve().parent.parent
HAWK_PATH = REPO / 'config' / 'rigs' / 'hawk_1dof.yaml'
HAWK = load_rig_config(HAWK_PATH)
DEG = math.radians(1.0)


def sweep_node(ros, **parameters: object) -> SweepNode:
    parameters.setdefault('rig_config', str(HAWK_PATH))
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return ros.add(SweepNode(context=ros.context, parameter_overrides=overrides))


def short_dwells_rig(tmp_path: Path, **dwells: object) -> Path:
    """The Hawk rig with a short damping_dwells section (3 doublets, 4 s spacing)."""
    data = yaml.safe_load(HAWK_PATH.read_text(encoding='utf-8'))
    data['rig']['damping_dwells'] = {'amplitude_deg': 0.5, 'half_period': 0.5, 'spacing': 4.0,
                                     'doublets_per_dwell': 3, **dwells}
    path = tmp_path / 'hawk_short_dwells.yaml'
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


def start_dwells(ros, levels_deg: list[float], start_deg: float = -5.0,
                 rate_deg: float = 1.0, settle: float = 1.0) -> StartSweep.Response:
    return ros.call(StartSweep, 'sweep/start', StartSweep.Request(
        delta_e_start=start_deg * DEG, delta_e_end=start_deg * DEG, rate=rate_deg * DEG,
        settle_time=settle, dwell_delta_e=[x * DEG for x in levels_deg]), timeout=15)


def start(ros, start_deg: float, end_deg: float, rate_deg: float, settle: float = 0.0,
          round_trip: bool = False) -> StartSweep.Response:
    return ros.call(StartSweep, 'sweep/start', StartSweep.Request(
        delta_e_start=start_deg * DEG, delta_e_end=end_deg * DEG, rate=rate_deg * DEG,
        settle_time=settle, round_trip=round_trip), timeout=15)


def stamped(seq: int, dt: float, delta_e: float = -5 * DEG) -> RigSample:
    sample = RigSample(seq=seq, theta=math.radians(12.5), q=0.0, delta_e=delta_e,
                       status=RigSample.STATUS_ARMED)
    t = seq * dt
    sample.rig_stamp.sec, sample.rig_stamp.nanosec = int(t), int(round((t % 1) * 1e9))
    return sample


def test_refusals_name_the_reason(ros) -> None:
    sweep_node(ros, arm_rig=False)
    outside = start(ros, 0.0, -40.0, 0.005)
    assert not outside.accepted and 'servo limits' in outside.message
    too_fast = start(ros, 0.0, -25.0, 1.0)
    assert not too_fast.accepted and 'quasi-static' in too_fast.message
    nothing = start(ros, -5.0, -5.0, 0.005)
    assert not nothing.accepted and 'nothing to sweep' in nothing.message
    assert start(ros, -5.0, -6.0, 0.005).accepted
    busy = start(ros, -5.0, -6.0, 0.005)
    assert not busy.accepted and 'abort it first' in busy.message


def test_sweep_on_the_emulated_rig(ros, tmp_path: Path) -> None:
    # 10x: fast, and light enough for one executor to take every sample of every node.
    rig = Emulator(tmp_path / 'rig', time_scale=10.0)
    rig.start()
    try:
        samples = ros.collect(RigSample, 'rig/sample')
        status = ros.collect(SweepStatus, 'sweep/status')
        points = ros.collect(BifurcationPoint, 'sweep/points')
        commands = ros.collect(TailplaneCommand, 'tailplane/command')
        make_node(ros, rig.port)
        sweep_node(ros, max_rate=1.0 * DEG, bin_width=0.5 * DEG)
        assert ros.wait_for_messages(samples, 10, timeout=15)
        response = start(ros, -5.0, -9.0, 0.1, settle=2.0, round_trip=True)
        assert response.accepted, response.message
        assert ros.spin_until(lambda: status and status[-1].state == 'done', timeout=90)
    finally:
        rig.stop()
    assert {s.run_id for s in status if s.state == 'ramping'} == {response.run_id}
    lowest = min(s.delta_e_cmd for s in samples)
    assert lowest == pytest.approx(-9 * DEG, abs=0.05 * DEG), 'the rig followed the sweep'
    assert all(HAWK.servo.min <= c.delta_e <= HAWK.servo.max for c in commands)
    directions = {s.direction for s in status if s.state == 'ramping'}
    assert directions == {-1, 1}, 'down then back up'
    fixed = [p for p in points if p.kind == BifurcationPoint.FIXED_POINT]
    assert fixed and {p.direction for p in fixed} == {-1, 1}
    # Between -5 and -9 deg the emulator has a stable trim (cycles start below -7.5 deg but
    # stay far smaller than the fixed-point band); its θ rises as δe falls.
    assert all(math.radians(11) < p.theta < math.radians(19) for p in fixed)
    assert all(-9.6 * DEG < p.delta_e < -4.4 * DEG for p in points)


class ArmRecorder:
    """A stand-in rig/arm service on the probe node that records what it is asked."""

    def __init__(self, ros) -> None:
        self.requests: list[bool] = []
        ros.probe.create_service(SetBool, 'rig/arm', self._on_arm)

    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.requests.append(bool(request.data))
        response.success = True
        return response


def feed_samples(ros, feed, count: int, status: int = RigSample.STATUS_ARMED,
                 first: int = 0) -> None:
    for seq in range(first, first + count):
        sample = stamped(seq, 0.01)
        sample.status = status
        feed.publish(sample)
        ros.spin_for(0.003)


def test_abort_stops_commanding_and_disarms(ros) -> None:
    commands = ros.collect(TailplaneCommand, 'tailplane/command')
    arm_calls = ArmRecorder(ros)
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    sweep_node(ros, arm_rig=False, max_rate=1.0 * DEG)
    assert start(ros, -5.0, -15.0, 0.5).accepted
    feed_samples(ros, feed, 300)
    assert commands and commands[-1].delta_e < -5.5 * DEG
    response = ros.call(Trigger, 'sweep/abort', Trigger.Request())
    assert response.success and 'aborted' in response.message
    ros.spin_for(0.5)
    assert arm_calls.requests == [False], 'the sweep disarms when it ends'
    count = len(commands)
    ros.spin_for(0.5)
    assert len(commands) == count, 'no commands after the end'


def run_goal(start_deg: float, end_deg: float, rate_deg: float) -> RunSweep.Goal:
    return RunSweep.Goal(delta_e_start=start_deg * DEG, delta_e_end=end_deg * DEG,
                         rate=rate_deg * DEG)


def send_run(ros, goal: RunSweep.Goal, feedback: list[RunSweep.Feedback],
             feed: Publisher | None = None) -> ClientGoalHandle:
    client = ActionClient(ros.probe, RunSweep, 'sweep/run')
    assert ros.spin_until(lambda: client.server_is_ready()
                          and (feed is None or feed.get_subscription_count() > 0), 10.0)
    sent = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    assert ros.spin_until(sent.done, 10.0) and sent.result().accepted
    return sent.result()


def test_run_action_reports_the_sweep_to_its_end(ros) -> None:
    arm_calls = ArmRecorder(ros)
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    node = sweep_node(ros, max_rate=1.0 * DEG, status_rate=50.0)
    feedback: list[RunSweep.Feedback] = []
    handle = send_run(ros, run_goal(-5.0, -6.0, 0.5), feedback, feed)
    result_future = handle.get_result_async()
    assert ros.spin_until(lambda: node.state != 'idle', 10.0), 'the run started (armed)'
    seq = 0
    while not result_future.done() and seq < 400:   # 2 s of plan in 10 ms samples
        feed_samples(ros, feed, 10, first=seq)
        ros.spin_for(0.02)
        seq += 10
    assert ros.spin_until(result_future.done, 10.0)
    outcome = result_future.result()
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED
    assert outcome.result.accepted and outcome.result.final_state == 'done'
    assert outcome.result.run_id.startswith('sweep-')
    ramping = [f for f in feedback if f.state == 'ramping']
    assert ramping and all(f.direction == -1 for f in ramping)
    progress = [f.progress for f in feedback]
    assert progress == sorted(progress) and 0.0 < progress[-1] <= 1.0
    assert ros.spin_until(lambda: arm_calls.requests == [True, False], 5.0), \
        'the run disarms the rig when it ends'


def test_run_action_cancel_aborts_and_disarms(ros) -> None:
    commands = ros.collect(TailplaneCommand, 'tailplane/command')
    arm_calls = ArmRecorder(ros)
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    node = sweep_node(ros, max_rate=1.0 * DEG)
    feedback: list[RunSweep.Feedback] = []
    handle = send_run(ros, run_goal(-5.0, -15.0, 0.5), feedback, feed)
    assert ros.spin_until(lambda: node.state != 'idle', 10.0), 'the run started (armed)'
    feed_samples(ros, feed, 200)
    assert ros.spin_until(lambda: bool(feedback) and bool(commands), 5.0)
    canceling = handle.cancel_goal_async()
    assert ros.spin_until(canceling.done, 5.0)
    result_future = handle.get_result_async()
    assert ros.spin_until(result_future.done, 5.0)
    outcome = result_future.result()
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.final_state == 'aborted' and 'canceled' in outcome.result.message
    assert node.state == 'aborted'
    ros.spin_for(0.3)
    assert arm_calls.requests == [True, False], 'disarmed once, never re-armed'
    count = len(commands)
    feed_samples(ros, feed, 50, first=200)
    assert len(commands) == count, 'no commands after the cancel'


def test_diagnostics_follow_the_run_and_its_sample_rate(ros) -> None:
    ArmRecorder(ros)
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    node = sweep_node(ros, max_rate=1.0 * DEG, diagnostics_period=60.0)
    assert ros.spin_until(lambda: feed.get_subscription_count() > 0, 10.0)

    def report() -> DiagnosticStatus:
        return node.diagnostics().status[0]

    assert report().level == DiagnosticStatus.OK and report().message == 'idle'
    assert start(ros, -5.0, -15.0, 0.5).accepted
    assert ros.spin_until(lambda: node.state != 'idle', 10.0)
    report()   # close the period before the run's samples
    assert report().level == DiagnosticStatus.STALE, 'running without samples'
    feed_samples(ros, feed, 100)
    status = report()
    assert status.level == DiagnosticStatus.OK and 'ramping' in status.message, status.message
    # Every other sample lost: 50 Hz of rig time against the rig's 100 Hz.
    for seq in range(100, 300, 2):
        sample = stamped(seq, 0.01)
        sample.status = RigSample.STATUS_ARMED
        feed.publish(sample)
        ros.spin_for(0.003)
    status = report()
    assert status.level == DiagnosticStatus.WARN and 'sample rate' in status.message
    rate = float({kv.key: kv.value for kv in status.values}['rig_rate_hz'])
    assert rate == pytest.approx(50.0, rel=0.05)
    ros.call(Trigger, 'sweep/abort', Trigger.Request())
    status = report()
    assert status.level == DiagnosticStatus.WARN and 'abort requested' in status.message


def test_run_action_refusal_is_an_aborted_goal_with_the_reason(ros) -> None:
    sweep_node(ros, arm_rig=False)
    handle = send_run(ros, run_goal(0.0, -40.0, 0.005), [])
    result_future = handle.get_result_async()
    assert ros.spin_until(result_future.done, 10.0)
    outcome = result_future.result()
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert not outcome.result.accepted and 'servo limits' in outcome.result.message


@pytest.mark.parametrize('status, reason', [
    (RigSample.STATUS_ESTOP, 'emergency stop'),
    (RigSample.STATUS_WATCHDOG, 'never re-arms'),
    (0, 'never re-arms')])
def test_estop_or_unrequested_disarm_aborts_and_never_rearms(ros, status: int,
                                                             reason: str) -> None:
    statuses = ros.collect(SweepStatus, 'sweep/status')
    arm_calls = ArmRecorder(ros)
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    node = sweep_node(ros, max_rate=1.0 * DEG, status_rate=20.0)
    assert start(ros, -5.0, -15.0, 0.5).accepted
    assert arm_calls.requests == [True]
    feed_samples(ros, feed, 100)
    feed_samples(ros, feed, 100, status=status, first=100)
    ros.spin_for(0.3)
    assert node.state == 'aborted' and statuses[-1].state == 'aborted'
    assert arm_calls.requests == [True, False], 'disarmed once, never re-armed'


def test_a_request_that_breaks_validation_is_answered(ros) -> None:
    sweep_node(ros, arm_rig=False)
    # One bin from the table's Hopf point: the quasi-static rate check cannot be evaluated.
    response = start(ros, -8.1, -7.9, 0.005)
    assert not response.accepted and response.message.startswith('refused')
    assert start(ros, -5.0, -6.0, 0.005).accepted, 'the node is still alive'


@pytest.mark.parametrize('policy, back_status, after', [
    ('resume', RigSample.STATUS_ARMED, 'ramping'),
    ('resume', 0, 'aborted'),
    ('abort', RigSample.STATUS_ARMED, 'aborted')])
def test_holds_when_the_driver_goes_away(ros, policy: str, back_status: int,
                                         after: str) -> None:
    status = ros.collect(SweepStatus, 'sweep/status')
    commands = ros.collect(TailplaneCommand, 'tailplane/command')
    arm_calls = ArmRecorder(ros)
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    sweep_node(ros, arm_rig=False, max_rate=1.0 * DEG, link_timeout=0.3,
               on_driver_restart=policy, status_rate=20.0)
    assert start(ros, -5.0, -15.0, 0.5).accepted
    feed_samples(ros, feed, 200)
    ros.spin_for(0.15)     # the last samples in the queue are processed
    before_hold = commands[-1].delta_e
    ros.spin_for(1.0)      # the driver died: no samples
    assert status[-1].state == 'holding'
    assert commands[-1].delta_e == pytest.approx(before_hold), 'holds, does not run on'
    # The driver comes back (its rig clock restarted at zero).
    feed_samples(ros, feed, 100, status=back_status)
    ros.spin_for(0.2)
    assert status[-1].state == after
    assert True not in arm_calls.requests, 'a sweep never arms after its start'
    if after == 'aborted':
        assert arm_calls.requests == [False]
    else:
        assert commands[-1].delta_e < before_hold, 'the sweep went on'


def test_status_and_command_rates_take_effect_when_set(ros) -> None:
    statuses = ros.collect(SweepStatus, 'sweep/status')
    commands = ros.collect(TailplaneCommand, 'tailplane/command')
    feed = ros.probe.create_publisher(RigSample, 'rig/sample', 100)
    node = sweep_node(ros, arm_rig=False, max_rate=1.0 * DEG, link_timeout=5.0)
    assert node.set_parameters([Parameter('status_rate', value=50.0)])[0].successful
    count = len(statuses)
    ros.spin_for(0.5)
    assert len(statuses) - count >= 10, 'at the start-up 5 Hz, 0.5 s holds 2 or 3'

    assert start(ros, -5.0, -15.0, 0.5).accepted
    feed_samples(ros, feed, 20)
    ros.spin_for(0.1)
    assert node.state == 'ramping'
    assert node.set_parameters([Parameter('command_rate', value=200.0)])[0].successful
    # No samples: the wall-clock keep-alive alone commands, now at up to 200 Hz.
    count = len(commands)
    ros.spin_for(0.5)
    assert len(commands) - count >= 40, 'a keep-alive timer left at 40 Hz sends at most 20'


def test_dwell_plan_refusals_name_the_reason(ros, tmp_path: Path) -> None:
    sweep_node(ros, arm_rig=False, rig_config=str(short_dwells_rig(tmp_path)))
    # +9.8 deg is inside the +10 deg travel; its 0.5 deg doublets are not.
    edge = start_dwells(ros, [9.8], start_deg=5.0)
    assert not edge.accepted and 'doublets' in edge.message and 'servo limits' in edge.message
    fast = start_dwells(ros, [-4.0], rate_deg=math.degrees(HAWK.servo.rate_limit) * 2)
    assert not fast.accepted and 'rate limit' in fast.message
    trip = ros.call(StartSweep, 'sweep/start', StartSweep.Request(
        delta_e_start=-5 * DEG, delta_e_end=-5 * DEG, rate=DEG, round_trip=True,
        dwell_delta_e=[-4 * DEG]), timeout=15)
    assert not trip.accepted and 'round_trip' in trip.message
    ok = start_dwells(ros, [9.4], start_deg=5.0)
    assert ok.accepted and 'dwell plan' in ok.message, ok.message


def test_dwell_plan_needs_the_rig_configs_doublets(ros, tmp_path: Path) -> None:
    data = yaml.safe_load(HAWK_PATH.read_text(encoding='utf-8'))
    del data['rig']['damping_dwells']
    bare = tmp_path / 'bare.yaml'
    bare.write_text(yaml.safe_dump(data), encoding='utf-8')
    sweep_node(ros, arm_rig=False, rig_config=str(bare))
    response = start_dwells(ros, [-4.0])
    assert not response.accepted and 'damping_dwells' in response.message
    assert start(ros, -5.0, -6.0, 0.005).accepted, 'sweeps need no doublets'


def test_dwell_plan_on_the_emulated_rig(ros, tmp_path: Path) -> None:
    config = short_dwells_rig(tmp_path)
    # 2x, not 4x: the analysis refuses a doublet whose two halves differ by more than a
    # tenth, and at 4x a tenth of the 0.5 s half period is a 12 ms host stall of the command
    # path, which a loaded machine made twice in one plan.
    rig = Emulator(tmp_path / 'rig', config=config, time_scale=2.0)
    rig.start()
    try:
        samples = ros.collect(RigSample, 'rig/sample', depth=100000)
        status = ros.collect(SweepStatus, 'sweep/status')
        commands = ros.collect(TailplaneCommand, 'tailplane/command', depth=100000)
        make_node(ros, rig.port, config=config)
        sweep_node(ros, rig_config=str(config), status_rate=20.0)
        assert ros.wait_for_messages(samples, 10, timeout=15)
        response = start_dwells(ros, [-4.0, -4.5])
        assert response.accepted, response.message
        assert ros.spin_until(lambda: status and status[-1].state == 'done', timeout=120)
        assert ros.spin_until(lambda: samples and not samples[-1].status & RigSample.STATUS_ARMED,
                              timeout=10), 'the plan disarms the rig at its end'
    finally:
        rig.stop()
    run = [m for m in status if m.run_id == response.run_id]
    seen = {(m.state, m.dwell_index, m.doublet_index) for m in run}
    for level in (0, 1):
        assert ('dwelling', level, -1) in seen
        for k in range(3):
            assert ('free_response', level, k) in seen, (level, k)
    assert {m.dwell_index for m in run if m.state == 'doublet'} <= {0, 1}
    assert run[-1].dwell_index == -1 and run[-1].doublet_index == -1
    assert all(HAWK.servo.min <= c.delta_e <= HAWK.servo.max for c in commands)
    sent = {round(c.delta_e / DEG, 6) for c in commands}
    assert {-3.5, -4.5, -4.0, -5.0} <= sent, 'levels and doublet excursions were commanded'
    # The record's command shows the doublets, as the analysis finds them. On an overloaded
    # machine one may be unusable: its free response lost samples on the way to this
    # subscriber (each receive gap hides at most one), or a host stall bunched an edge so its
    # half periods differ and the analysis rightly refuses it (at most one more).
    cols = received_columns(samples)
    found = find_doublets(cols)
    levels = [round(d.level / DEG, 4) for d in found]
    receive_gaps = int(np.count_nonzero(np.diff(cols.seq.astype(np.int64)) > 1))
    assert levels == sorted(levels, reverse=True), 'doublets in plan order'
    assert levels.count(-4.0) <= 3 and levels.count(-4.5) <= 3
    assert set(levels) <= {-4.0, -4.5} and 6 - len(levels) <= receive_gaps + 1, levels
    assert all(d.amplitude == pytest.approx(0.5 * DEG) for d in found)
