"""daq_node against the rig emulator on a pseudo-terminal: samples, safety envelope, faults."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import serial
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from helpers.emulator import HAWK, REPO, TIME_SCALE, Emulator, make_node
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from psr_interfaces.msg import RigSample, TailplaneCommand
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from psr_ros.core.rig import protocol as p
from psr_ros.core.rig.config import load_rig_config
from psr_ros.nodes.daq_node import DaqNode, read_available


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[Emulator]:
    rig = Emulator(tmp_path / 'rig')
    rig.start()
    yield rig
    rig.stop()


def command_stream(ros, node: DaqNode, delta_e: float, duration: float) -> None:
    """Publish a tailplane request at 50 Hz wall while spinning."""
    publisher = ros.probe.create_publisher(TailplaneCommand, 'tailplane/command', 10)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        publisher.publish(TailplaneCommand(delta_e=delta_e, source='test'))
        ros.spin_for(0.02)


def arm(ros, on: bool = True) -> SetBool.Response:
    return ros.call(SetBool, 'rig/arm', SetBool.Request(data=on))


def test_header_stamps_are_ros_time_at_1_khz_and_rig_stamps_keep_the_spacing(
        ros, tmp_path: Path) -> None:
    emulator = Emulator(tmp_path / 'rig', REPO / 'config' / 'rigs' / 'm2370_2dof.yaml',
                        time_scale=1.0)
    emulator.start()
    try:
        received: list[tuple[RigSample, int]] = []
        ros.probe.create_subscription(
            RigSample, 'rig/sample',
            lambda m: received.append((m, ros.probe.get_clock().now().nanoseconds)), 1000)
        node = make_node(ros, emulator.port, REPO / 'config' / 'rigs' / 'm2370_2dof.yaml')
        assert ros.wait_for_messages(received, 500, timeout=20)
        ros.spin_for(2.0)   # the clock mapping settles on its first windows
        first = len(received)
        # 2 s of samples, longer if a loaded host's subscriber missed many (the seq gaps
        # below): the test is about their stamps, not about how many this subscriber kept.
        ros.spin_for(2.0)
        assert ros.wait_for_messages(received, first + 1000, timeout=10.0), len(received) - first
    finally:
        emulator.stop()
    window = received[first:]
    assert len(window) >= 1000
    rig_ns = np.array([m.rig_stamp.sec * 10**9 + m.rig_stamp.nanosec for m, _ in window])
    header_ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                          for m, _ in window])
    seen_ns = np.array([t for _, t in window])
    seq = np.array([m.seq for m, _ in window], dtype=np.int64)
    # Exactly 1 ms of rig time per rig frame, across any sample this test's subscriber
    # missed while a busy other core held up its executor (its queue holds 1 s).
    assert np.all(np.diff(seq) >= 1)
    assert set(np.diff(rig_ns) - 1_000_000 * np.diff(seq)) == {0}, 'the rig clock: 1 ms a frame'
    assert np.all(np.diff(header_ns) > 0)
    # ROS time of acquisition: before the host clock at the frame's arrival (the
    # driver's own measure) and this subscriber's receipt. How late the reader sees frames and
    # this test's subscriber sees samples depends on the load beside them (a median of 5-6 ms
    # idle on a slow 2-core machine, 16-51 ms in its CI runs), so bench_rig_pipeline.py
    # measures it, not this test.
    status = node.clock_map.status()
    assert status.fitted and abs(status.drift_ppm) < 1e4 and status.resets == 0
    assert status.latency_p50_ms >= 0.0
    lag_ms = (seen_ns - header_ns) * 1e-6
    assert np.percentile(lag_ms, 1) >= -1.0


def test_samples_at_rig_rate_with_rig_time(ros, emulator: Emulator) -> None:
    samples = ros.collect(RigSample, 'rig/sample')
    joints = ros.collect(JointState, 'rig/joint_states', reliable=False)
    make_node(ros, emulator.port)
    assert ros.wait_for_messages(samples, 50, timeout=15)
    start = time.monotonic()
    first = len(samples)
    ros.spin_for(2.0)
    rate = (len(samples) - first) / (time.monotonic() - start)
    assert rate == pytest.approx(100 * TIME_SCALE, rel=0.2)
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), 'no gaps on a clean link'
    rig_stamps = [s.rig_stamp.sec + s.rig_stamp.nanosec * 1e-9 for s in samples]
    steps = [b - a for a, b in zip(rig_stamps, rig_stamps[1:])]
    assert min(steps) == pytest.approx(0.01, abs=1e-6)
    assert max(steps) == pytest.approx(0.01, abs=1e-6)
    rig = load_rig_config(HAWK)
    last = samples[-1]
    # Disarmed: the tailplane sits at the safe deflection and the model near its trim.
    assert last.delta_e == pytest.approx(rig.servo.safe, abs=1e-4)
    assert math.degrees(last.theta) == pytest.approx(12.5, abs=2.0)
    assert last.airspeed == pytest.approx(20.0, rel=0.1)
    assert not last.status & RigSample.STATUS_ARMED
    assert last.header.frame_id == 'psr_rig'
    assert joints and list(joints[-1].name) == ['theta', 'gamma', 'delta_e']


def test_arm_command_rate_limit_and_clamp(ros, emulator: Emulator) -> None:
    samples = ros.collect(RigSample, 'rig/sample')
    node = make_node(ros, emulator.port)
    assert ros.wait_for_messages(samples, 10, timeout=15)
    # Commands while disarmed move nothing.
    command_stream(ros, node, math.radians(-15), 0.5)
    assert samples[-1].delta_e == pytest.approx(math.radians(-5), abs=1e-3)
    response = arm(ros)
    assert response.success, response.message
    # The driver's setpoints, each with the rig time it was computed for.
    setpoints: list[tuple[float, float]] = []
    update = node.guard.update

    def recording_update(now: float, host_time: float | None = None) -> float:
        setpoints.append((now, update(now, host_time)))
        return setpoints[-1][1]

    node.guard.update = recording_update  # type: ignore[method-assign]
    samples.clear()
    command_stream(ros, node, math.radians(-15), 2.0)
    commanded = [s.delta_e_cmd for s in samples]
    rig = load_rig_config(HAWK)
    # The driver ramps to the request no faster than the rate limit, on the rig clock ...
    times, values = np.array(setpoints).T
    period = 1.0 / rig.sample_rate_hz
    assert abs(values[0] - math.radians(-5)) <= rig.servo.rate_limit * period + 1e-9
    assert values[-1] == pytest.approx(math.radians(-15), abs=1e-6)
    # (with the ends above, the 10 deg take at least 10 deg / rate_limit of rig time)
    assert np.all(np.abs(np.diff(values)) <= rig.servo.rate_limit * np.diff(times) + 1e-9)
    # ... and the rig follows that ramp, not a jump (a host stall may bunch two setpoints
    # into one sample, so only intermediate values are asserted here).
    assert any(math.radians(-14.5) < c < math.radians(-5.5) for c in commanded)
    assert min(commanded) >= math.radians(-15) - 1e-6
    assert samples[-1].delta_e_cmd == pytest.approx(math.radians(-15), abs=1e-4)
    assert samples[-1].delta_e == pytest.approx(math.radians(-15), abs=math.radians(0.5))
    assert all(s.status & RigSample.STATUS_ARMED for s in samples[-10:])
    # A request outside the travel is clamped and flagged.
    samples.clear()
    command_stream(ros, node, math.radians(45), 1.0)
    assert samples[-1].delta_e_cmd == pytest.approx(rig.servo.max, abs=1e-4)
    assert samples[-1].status & RigSample.STATUS_CLAMPED


def test_watchdog_returns_to_safe(ros, emulator: Emulator) -> None:
    samples = ros.collect(RigSample, 'rig/sample')
    node = make_node(ros, emulator.port, watchdog_timeout=0.3)
    assert ros.wait_for_messages(samples, 10, timeout=15)
    assert arm(ros).success
    command_stream(ros, node, math.radians(-12), 1.5)
    assert samples[-1].delta_e_cmd == pytest.approx(math.radians(-12), abs=1e-4)
    samples.clear()
    ros.spin_for(1.5)  # no commands: 6 rig seconds
    rig = load_rig_config(HAWK)
    assert samples[-1].status & RigSample.STATUS_WATCHDOG
    assert samples[-1].delta_e_cmd == pytest.approx(rig.servo.safe, abs=1e-4)
    assert samples[-1].status & RigSample.STATUS_ARMED, 'the watchdog does not disarm'


def test_estop_disarms_and_latches(ros, emulator: Emulator) -> None:
    samples = ros.collect(RigSample, 'rig/sample')
    node = make_node(ros, emulator.port)
    assert ros.wait_for_messages(samples, 10, timeout=15)
    assert arm(ros).success
    command_stream(ros, node, math.radians(-10), 1.0)
    response = ros.call(Trigger, 'rig/estop', Trigger.Request())
    assert response.success, response.message
    samples.clear()
    command_stream(ros, node, math.radians(-20), 1.5)
    rig = load_rig_config(HAWK)
    last = samples[-1]
    assert last.status & RigSample.STATUS_ESTOP and not last.status & RigSample.STATUS_ARMED
    assert last.delta_e == pytest.approx(rig.servo.safe, abs=math.radians(0.2))
    refused = arm(ros)
    assert not refused.success and 'reset_estop' in refused.message, 'arming never clears it'
    assert samples[-1].status & RigSample.STATUS_ESTOP
    reset = ros.call(Trigger, 'rig/reset_estop', Trigger.Request())
    assert reset.success, reset.message
    ros.spin_for(0.5)
    last = samples[-1]
    assert not last.status & (RigSample.STATUS_ESTOP | RigSample.STATUS_ARMED), \
        'the reset clears the latch on the rig and leaves it disarmed'
    assert arm(ros).success


def test_gimbal_limit_disarms(ros, tmp_path: Path) -> None:
    document = yaml.safe_load(HAWK.read_text())
    document['rig']['limits']['theta'] = math.radians(17.0)  # trim at -10 deg is 18.5 deg
    config = tmp_path / 'tight.yaml'
    config.write_text(yaml.safe_dump(document))
    rig = Emulator(tmp_path / 'rig', config=config)
    rig.start()
    try:
        samples = ros.collect(RigSample, 'rig/sample')
        node = make_node(ros, rig.port, config=config)
        assert ros.wait_for_messages(samples, 10, timeout=15)
        assert arm(ros).success
        command_stream(ros, node, math.radians(-10), 3.0)
        hit = [s for s in samples if s.status & RigSample.STATUS_LIMIT_THETA]
        assert hit, 'the limit was reached'
        after = samples[samples.index(hit[0]) + 5:]
        assert after and not any(s.status & RigSample.STATUS_ARMED for s in after)
        response = arm(ros)
        assert not response.success or not samples[-1].status & RigSample.STATUS_LIMIT_THETA
    finally:
        rig.stop()


@pytest.mark.parametrize('faults', ['bit_error=2e-4', 'drop=5e-4', 'insert=5e-4',
                                    'truncate=0.01', 'stall=0.5:0.2', 'disconnect=1.0:0.3'])
def test_faults_never_yield_corrupt_samples(ros, tmp_path: Path, faults: str) -> None:
    rig = Emulator(tmp_path / 'rig', faults=faults)
    rig.start()
    try:
        samples = ros.collect(RigSample, 'rig/sample')
        diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
        make_node(ros, rig.port, diagnostics_period=0.5, reconnect_min=0.05,
                  reconnect_max=0.2, stale_timeout=0.2)
        assert ros.wait_for_messages(samples, 20, timeout=15)
        ros.spin_for(3.0)
    finally:
        rig.stop()
    seqs = [s.seq for s in samples]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), 'counter strictly increases'
    for sample in samples:
        assert abs(sample.theta) < math.radians(45) and abs(sample.q) < 3.0
        assert sample.delta_e == pytest.approx(math.radians(-5), abs=1e-3)
        assert 17.0 < sample.airspeed < 23.0  # 2 % turbulence around 20 m/s
        assert sample.status < 256
    gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]))
    flagged = sum(1 for s in samples if s.status & RigSample.STATUS_SEQ_GAP)
    assert gaps > 0 and flagged > 0, 'lost samples are seen and flagged'
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert int(values['sequence_gaps_samples']) > 0
    if faults.startswith(('bit_error', 'truncate')):
        assert int(values['crc_errors']) > 0
    if faults.startswith(('bit_error', 'drop', 'insert', 'truncate')):
        assert int(values['resyncs']) > 0
        assert any(d.status[0].level == DiagnosticStatus.WARN and 'rising' in d.status[0].message
                   for d in diagnostics), 'rising error counters are a warning'
    if faults.startswith('disconnect'):
        assert int(values['reconnects']) > 0, 'the unplugged port was reopened'


def test_reconnects_after_emulator_restart(ros, emulator: Emulator) -> None:
    samples = ros.collect(RigSample, 'rig/sample')
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    make_node(ros, emulator.port, reconnect_min=0.1, reconnect_max=0.5, stale_timeout=0.3,
              diagnostics_period=0.5)
    assert ros.wait_for_messages(samples, 20, timeout=15)
    emulator.stop()
    ros.spin_for(1.0)
    stale = [d for d in diagnostics if d.status[0].level == d.status[0].ERROR]
    assert stale, 'a dead link is reported'
    count = len(samples)
    emulator.start()
    assert ros.spin_until(lambda: len(samples) > count + 50, timeout=20), 'publishing resumed'
    ros.spin_for(0.6)
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert int(values['reconnects']) >= 1
    seqs = [s.seq for s in samples]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), 'a restarted rig does not rewind seq'


def _transition(ros, transition: int) -> bool:
    return ros.call(ChangeState, 'daq_node/change_state',
                    ChangeState.Request(transition=Transition(id=transition))).success


def _lifecycle_state(ros) -> str:
    return ros.call(GetState, 'daq_node/get_state', GetState.Request()).current_state.label


def test_lifecycle_walk_disarms_on_deactivate_and_reactivates(ros, emulator: Emulator) -> None:
    samples = ros.collect(RigSample, 'rig/sample')
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    node = make_node(ros, emulator.port, autostart=False, diagnostics_period=0.2)
    assert _lifecycle_state(ros) == 'unconfigured'
    ros.spin_for(0.5)
    assert not samples and not arm(ros).success, 'unconfigured: no port, no arming'
    assert diagnostics and 'unconfigured' in diagnostics[-1].status[0].message

    assert _transition(ros, Transition.TRANSITION_CONFIGURE)
    assert _lifecycle_state(ros) == 'inactive'
    assert ros.spin_until(lambda: node.link.identity is not None, 10.0), 'the rig identified'
    refused = arm(ros)
    assert not refused.success and 'not active' in refused.message
    assert not samples, 'inactive: nothing published'

    assert _transition(ros, Transition.TRANSITION_ACTIVATE)
    assert ros.wait_for_messages(samples, 20, timeout=10)
    assert arm(ros).success
    command_stream(ros, node, math.radians(-10), 0.5)
    assert samples[-1].status & RigSample.STATUS_ARMED

    assert _transition(ros, Transition.TRANSITION_DEACTIVATE)
    deactivated_ns = ros.probe.get_clock().now().nanoseconds
    assert _lifecycle_state(ros) == 'inactive'
    assert not node.guard.armed
    # The rig itself disarms: told at once, and it would on the command watchdog anyway.
    assert ros.spin_until(lambda: not node._rig_status & p.Status.ARMED, 3.0)
    count = len(samples)
    command_stream(ros, node, math.radians(-15), 0.5)
    # On a loaded machine samples published before the transition still reach this
    # subscriber after it; none may have been acquired after it (a stamp is never later
    # than the frame's arrival, so such a sample was published by an inactive node).
    after = [m for m in samples[count:]
             if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec > deactivated_ns]
    assert not after, f'inactive: {len(after)} samples acquired after deactivation published'

    assert _transition(ros, Transition.TRANSITION_ACTIVATE)
    assert ros.wait_for_messages(samples, count + 20, timeout=10)
    assert not samples[-1].status & RigSample.STATUS_ARMED, 'activation never re-arms'
    assert arm(ros).success, 'arming is allowed again'
    assert arm(ros, False).success

    assert _transition(ros, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert _lifecycle_state(ros) == 'finalized'
    assert node._port is None and not node._configured


def test_rejects_bad_rig_config(ros, tmp_path: Path) -> None:
    config = tmp_path / 'broken.yaml'
    document = yaml.safe_load(HAWK.read_text())
    del document['rig']['servo']['rate_limit']
    config.write_text(yaml.safe_dump(document))
    with pytest.raises(ValueError, match='rate_limit'):
        make_node(ros, tmp_path / 'nowhere', config=config)


def test_rejects_bad_parameter_update(ros, tmp_path: Path) -> None:
    node = make_node(ros, tmp_path / 'nowhere')
    result = node.set_parameters([Parameter('watchdog_timeout', value=-1.0)])[0]
    assert not result.successful and 'watchdog_timeout' in result.reason
    assert node.set_parameters([Parameter('watchdog_timeout', value=0.8)])[0].successful
    assert node.guard.envelope.watchdog_timeout == 0.8


def test_periods_and_baudrate_take_effect_when_set(ros, emulator: Emulator) -> None:
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    node = make_node(ros, emulator.port, heartbeat_period=0.5, diagnostics_period=5.0)
    heartbeats: list[float] = []
    write = node._write

    def spy(frame: bytes) -> bool:
        if frame[3] == p.FrameType.HEARTBEAT:
            heartbeats.append(time.monotonic())
        return write(frame)

    node._write = spy
    assert ros.spin_until(lambda: node._link_state == 'streaming', 15.0)
    results = node.set_parameters([Parameter('heartbeat_period', value=0.05),
                                   Parameter('diagnostics_period', value=0.1)])
    assert all(r.successful for r in results)
    heartbeats.clear()
    reports = len(diagnostics)
    ros.spin_for(1.0)
    # At the start-up periods one second holds 2 heartbeats and no report.
    assert len(heartbeats) >= 10
    assert len(diagnostics) - reports >= 5

    # The safety envelope stays fixed while armed; disarmed, a new baud rate reopens the port.
    assert arm(ros).success
    refused = node.set_parameters([Parameter('baudrate', value=115200)])[0]
    assert not refused.successful and 'armed' in refused.reason
    assert arm(ros, False).success
    assert node.set_parameters([Parameter('baudrate', value=115200)])[0].successful
    assert ros.spin_until(lambda: node._port is not None and node._port.baudrate == 115200
                          and node._link_state == 'streaming', 10.0)


def test_a_socket_port_is_read_whole_not_byte_by_byte() -> None:
    # A serial-to-Ethernet bridge: pyserial's in_waiting there says 0 or 1, and reading one
    # byte per call let the driver fall seconds behind a 400 Hz rig.
    with socket.create_server(('127.0.0.1', 0)) as server:
        port = serial.serial_for_url(f'socket://127.0.0.1:{server.getsockname()[1]}',
                                     timeout=0.02)
        rig_end, _ = server.accept()
        try:
            assert read_available(port) == b'', 'nothing pending: empty after the timeout'
            frames = bytes(range(256)) * 16
            rig_end.sendall(frames)
            time.sleep(0.05)
            assert read_available(port) == frames, 'everything pending, in one read'
            rig_end.close()
            time.sleep(0.05)
            with pytest.raises(serial.SerialException, match='end of file'):
                read_available(port)
        finally:
            port.close()
