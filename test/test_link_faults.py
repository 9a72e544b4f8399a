"""The fault matrix of the safety design (docs/safety.md): daq_node and the real emulator
through a proxy that cuts, mutes and filters the link.

Each test arms the rig, keeps a commander sending, injects one fault and checks that the rig
is disarmed within a stated bound, on the host (the guard) and on the rig (its own samples,
as the proxy sees them whether or not it forwards them), and that nothing re-arms it without
a new arm. The measured fault-to-disarm times are printed at the end of the test run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from helpers.link_proxy import FAULT_TIMINGS, LinkProxy, TcpEmulator
from psr_interfaces.msg import RigSample, TailplaneCommand
from psr_interfaces.srv import StartSweep
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool, Trigger

from psr_ros.core.rig import protocol as p
from psr_ros.nodes.daq_node import DaqNode
from psr_ros.nodes.sweep_node import SweepNode

REPO = Path(__file__).resolve().parent.parent
HAWK = REPO / 'config' / 'rigs' / 'hawk_1dof.yaml'
DEG = math.radians(1.0)
STALE = 0.5           # daq_node's stale_timeout (its default)
RIG_WATCHDOG = 0.5    # the firmware's COMMAND timeout, wall s at any time scale
MARGIN = 0.4          # scheduling slack: the suite runs its emulators on two shared cores


def armed(status: int) -> bool:
    return bool(status & p.Status.ARMED)


def disarmed(status: int) -> bool:
    return not status & p.Status.ARMED


class Rig:
    """Emulator, proxy and daq_node of one test, with a commander that keeps sending."""

    def __init__(self, ros, config: Path = HAWK, **parameters: object) -> None:
        self.ros = ros
        self.emulator = TcpEmulator(HAWK)
        try:
            self._start(ros, config, parameters)
        except BaseException:
            self.close()   # a setup that fails must not leave its emulator process running
            raise

    def _start(self, ros, config: Path, parameters: dict[str, object]) -> None:
        self.proxy = LinkProxy(self.emulator.address)
        self.samples = ros.collect(RigSample, 'rig/sample')
        self.diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
        overrides = [Parameter('port', value=self.proxy.url),
                     Parameter('rig_config', value=str(config)),
                     Parameter('reconnect_min', value=0.05), Parameter('reconnect_max', value=0.2),
                     Parameter('diagnostics_period', value=0.25)]
        overrides += [Parameter(k, value=v) for k, v in parameters.items()]
        self.node = ros.add(DaqNode(context=ros.context, parameter_overrides=overrides))
        self.publisher = ros.probe.create_publisher(TailplaneCommand, 'tailplane/command', 10)
        assert ros.wait_for_messages(self.samples, 20, timeout=15)
        assert ros.spin_until(lambda: self.node.link.identity is not None, 5.0)

    def close(self) -> None:
        if hasattr(self, 'proxy'):
            self.proxy.close()
        self.emulator.stop()

    def arm(self, on: bool = True) -> SetBool.Response:
        return self.ros.call(SetBool, 'rig/arm', SetBool.Request(data=on))

    def command(self, delta_e: float, source: str = 'test', stamp: float = 0.0) -> None:
        message = TailplaneCommand(delta_e=delta_e, source=source)
        message.header.stamp.sec = int(stamp)
        message.header.stamp.nanosec = int(round((stamp % 1.0) * 1e9)) % 1_000_000_000
        self.publisher.publish(message)

    def commanding(self, duration: float, delta_e: float = -10 * DEG,
                   until: Callable[[], bool] | None = None) -> float | None:
        """Command at 50 Hz for `duration`; returns the wall time `until` first held."""
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.command(delta_e)
            self.ros.spin_for(0.02)
            if until is not None and until():
                return time.monotonic()
        return None

    def armed_and_following(self) -> None:
        response = self.arm()
        assert response.success, response.message
        self.commanding(1.0)
        assert self.node.guard.armed and armed(self.samples[-1].status)

    def host_disarmed(self) -> bool:
        return not self.node.guard.armed

    def rig_disarmed_at(self, after: float) -> float | None:
        return self.proxy.timeline.first(disarmed, after)

    def diagnostic_values(self) -> dict[str, str]:
        return {kv.key: kv.value for kv in self.diagnostics[-1].status[0].values}


@pytest.fixture
def rig(ros) -> Iterator[Rig]:
    setup = Rig(ros)
    yield setup
    setup.close()


def record(fault: str, start: float, host: float | None, rig_side: float | None) -> None:
    FAULT_TIMINGS[fault] = (None if host is None else host - start,
                            None if rig_side is None else rig_side - start)


def test_the_host_keeps_up_with_the_rig_over_a_socket_link(rig: Rig) -> None:
    # The rig streams at 400 samples/s (100 Hz at 4x); every one the proxy forwards must be
    # published within the window, or the guard acts on a stale picture of the rig.
    rig.ros.spin_for(0.5)
    seq_before, sent_before = rig.samples[-1].seq, len(rig.proxy.timeline.wall)
    rig.ros.spin_for(3.0)
    published = rig.samples[-1].seq - seq_before
    sent = len(rig.proxy.timeline.wall) - sent_before
    assert sent > 1000
    assert published >= sent - 20, f'{published} samples published of {sent} the rig sent'


def test_dead_cable_disarms_both_sides_and_stays_disarmed(rig: Rig) -> None:
    rig.armed_and_following()
    rig.proxy.faults.mute_to_rig = rig.proxy.faults.mute_to_host = True
    start = time.monotonic()
    host = rig.commanding(2.0, until=rig.host_disarmed)
    rig.commanding(1.0)
    rig_side = rig.rig_disarmed_at(start)
    record('cable dead (both directions)', start, host, rig_side)
    assert host is not None and host - start <= STALE + MARGIN
    assert rig_side is not None and rig_side - start <= RIG_WATCHDOG + MARGIN
    rig.proxy.faults.mute_to_rig = rig.proxy.faults.mute_to_host = False
    restored = len(rig.samples)
    assert rig.ros.spin_until(lambda: len(rig.samples) > restored + 50, 10)
    rig.commanding(1.0)
    assert not any(armed(s.status) for s in rig.samples[restored:]), 'never re-armed by itself'
    assert rig.samples[-1].delta_e_cmd == pytest.approx(-5 * DEG, abs=1e-4)
    assert rig.arm().success, 'an explicit arm works again'


@pytest.mark.parametrize('rig_sees_it', [True, False])
def test_reconnect_comes_back_disarmed(rig: Rig, rig_sees_it: bool) -> None:
    rig.armed_and_following()
    rig.proxy.faults.refuse_connections = True
    before = len(rig.samples)
    rig.proxy.disconnect(host_only=not rig_sees_it)
    start = time.monotonic()
    host = rig.commanding(0.3, until=rig.host_disarmed)
    rig.proxy.faults.refuse_connections = False   # back well inside the rig's watchdog
    reconnected = time.monotonic()
    rig.commanding(1.5, delta_e=-15 * DEG)
    rig_side = rig.rig_disarmed_at(start)
    record('unplugged 0.3 s, reconnect' if rig_sees_it else
           'host side unplugged 0.3 s, reconnect', start, host, rig_side)
    # The samples after the gap begin at the first one flagged SEQ_GAP (the rig sampled on).
    gap = next(i for i in range(before, len(rig.samples))
               if rig.samples[i].status & RigSample.STATUS_SEQ_GAP)
    after = rig.samples[gap:]
    assert after, 'the link came back'
    assert host is not None and host - start <= MARGIN
    assert not rig.node.guard.armed
    assert all(s.delta_e_cmd > -10.5 * DEG for s in after), 'new commands move nothing'
    assert after[-1].delta_e_cmd == pytest.approx(-5 * DEG, abs=1e-4)
    assert rig_side is not None
    if rig_sees_it:
        # A USB or TCP link tells the rig at once: the first sample it sends after the gap (the
        # first the proxy can see, so the time recorded is an upper bound) is disarmed.
        assert disarmed(after[0].status)
        assert not rig.proxy.timeline.any_after(armed, reconnected)
    else:
        # A bridge that hides the drop: the rig's watchdog or the host's HELLO disarms it.
        assert rig_side - start <= RIG_WATCHDOG + MARGIN
        assert rig_side - reconnected <= 0.1 + MARGIN or rig_side < reconnected
    timeline = list(zip(rig.proxy.timeline.wall, rig.proxy.timeline.status))
    assert not rig.proxy.timeline.any_after(armed, rig_side), \
        [(round(t - start, 3), s) for t, s in timeline if t >= start - 0.05][:80]


def test_rig_to_host_muted(rig: Rig) -> None:
    rig.armed_and_following()
    rig.proxy.faults.mute_to_host = True
    start = time.monotonic()
    host = rig.commanding(2.0, until=rig.host_disarmed)
    rig.commanding(2.0)
    rig_side = rig.rig_disarmed_at(start)
    record('rig-to-host muted', start, host, rig_side)
    assert host is not None and host - start <= STALE + MARGIN
    silent = [d.status[0] for d in rig.diagnostics[-6:]]
    assert all(status.level == DiagnosticStatus.ERROR for status in silent), \
        'a link without samples is an error, never "streaming, 0 Hz" at OK'
    # The host tells the rig over the half that still works, well before the rig's watchdog.
    assert rig_side is not None and rig_side - start <= STALE + MARGIN
    assert not rig.proxy.timeline.any_after(armed, rig_side)


def test_host_to_rig_muted(rig: Rig) -> None:
    rig.armed_and_following()
    rig.proxy.faults.mute_to_rig = True
    start = time.monotonic()
    host = rig.commanding(2.0, until=rig.host_disarmed)
    rig_side = rig.rig_disarmed_at(start)
    record('host-to-rig muted', start, host, rig_side)
    assert rig_side is not None and rig_side - start <= RIG_WATCHDOG + MARGIN
    assert host is not None and host - start <= RIG_WATCHDOG + 2 * MARGIN, \
        'the host follows the rig that disarmed itself'
    rig.proxy.faults.mute_to_rig = False
    rig.commanding(1.0)
    assert not rig.proxy.timeline.any_after(armed, rig_side)


@pytest.mark.parametrize('lost', ['first', 'all'])
def test_lost_estop_frames(rig: Rig, lost: str) -> None:
    rig.armed_and_following()
    dropped: list[int] = []

    def drop(message: p.Message) -> bool:
        if isinstance(message, p.Estop) and (lost == 'all' or not dropped):
            dropped.append(1)
            return True
        return False

    rig.proxy.faults.drop_to_rig = drop
    start = time.monotonic()
    response = rig.ros.call(Trigger, 'rig/estop', Trigger.Request())
    answered = time.monotonic() - start
    assert response.success and rig.node.guard.estop_latched
    assert answered <= 0.1 + MARGIN, 'the e-stop never blocks on the rig'
    rig.commanding(1.5)
    rig_side = rig.rig_disarmed_at(start)
    latched = rig.proxy.timeline.first(lambda s: bool(s & p.Status.ESTOP), start)
    record(f'e-stop, {lost} ESTOP frames lost', start, start, rig_side)
    assert len(dropped) >= 2 if lost == 'all' else len(dropped) == 1
    if lost == 'first':
        assert latched is not None and latched - start <= 0.1 + MARGIN, 'resent and confirmed'
        assert rig_side is not None and rig_side - start <= 0.1 + MARGIN
    else:
        assert latched is None
        assert rig_side is not None and rig_side - start <= RIG_WATCHDOG + MARGIN, \
            'no commands reach the rig, so its watchdog disarms it'
        levels = [d.status[0] for d in rig.diagnostics if time.monotonic() - start > 0]
        assert any(s.level == DiagnosticStatus.ERROR and 'ESTOP' in s.message for s in levels)
        rig.proxy.faults.drop_to_rig = None
        rig.commanding(0.5)
        assert rig.proxy.timeline.any_after(lambda s: bool(s & p.Status.ESTOP), start)


def test_lost_disarm_frames(rig: Rig) -> None:
    rig.armed_and_following()
    dropped: list[int] = []

    def drop_first(message: p.Message) -> bool:
        if isinstance(message, p.Disarm) and not dropped:
            dropped.append(1)
            return True
        return False

    rig.proxy.faults.drop_to_rig = drop_first
    start = time.monotonic()
    response = rig.arm(False)
    rig_side = rig.rig_disarmed_at(start)
    record('disarm, first DISARM frame lost', start, start, rig_side)
    assert dropped == [1] and response.success, response.message
    assert rig_side is not None and rig_side - start <= 0.1 + MARGIN


def test_lost_arm_ack_leaves_the_rig_disarmed(rig: Rig) -> None:
    rig.proxy.faults.drop_to_host = lambda m: isinstance(m, p.Ack) and \
        m.acked_type == p.FrameType.ARM
    start = time.monotonic()
    response = rig.arm()
    assert not response.success and 'did not confirm' in response.message
    rig.commanding(1.0)
    was_armed = rig.proxy.timeline.first(armed, start)
    assert was_armed is not None, 'the rig armed and its ACK was lost'
    rig_side = rig.rig_disarmed_at(was_armed)
    record('ARM ACK lost', start, None, rig_side)
    assert rig_side is not None and rig_side - start <= 0.5 + 0.1 + MARGIN
    assert not rig.node.guard.armed
    assert not rig.proxy.timeline.any_after(armed, rig_side + 0.05)


def test_reader_thread_failure_disarms_and_restarts_the_reader(rig: Rig,
                                                              monkeypatch) -> None:
    rig.armed_and_following()
    receive = rig.node.link.receive
    calls: list[int] = []

    def broken(data: bytes) -> list:
        if not calls:
            calls.append(1)
            raise RuntimeError('injected reader failure')
        return receive(data)

    monkeypatch.setattr(rig.node.link, 'receive', broken)
    start = time.monotonic()
    host = rig.commanding(1.0, until=rig.host_disarmed)
    rig.commanding(1.5)
    rig_side = rig.rig_disarmed_at(start)
    record('reader thread dies', start, host, rig_side)
    assert host is not None and host - start <= MARGIN
    assert rig_side is not None and rig_side - start <= RIG_WATCHDOG + MARGIN
    assert rig.node._reader.is_alive() and rig.diagnostic_values()['reader_failures'] == '1'
    assert not rig.proxy.timeline.any_after(armed, rig_side)
    count = len(rig.samples)
    assert rig.ros.spin_until(lambda: len(rig.samples) > count + 20, 5), 'samples flow again'


def test_one_commander_at_a_time(rig: Rig) -> None:
    assert rig.arm().success
    first = len(rig.samples)
    for _ in range(100):
        rig.command(-10 * DEG, source='sweep_a')
        rig.command(-20 * DEG, source='sweep_b')
        rig.ros.spin_for(0.02)
    commanded = [s.delta_e_cmd for s in rig.samples[first:]]
    assert min(commanded) >= -10 * DEG - 1e-4, 'the second commander never moved the servo'
    assert commanded[-1] == pytest.approx(-10 * DEG, abs=1e-4), 'the first commander owns it'
    rig.ros.spin_for(0.5)
    assert int(rig.diagnostic_values()['commands_refused_foreign']) > 50
    assert rig.node.guard.owner == 'sweep_a'


def test_a_rate_drop_is_a_warning_and_its_end_clears_it(rig: Rig) -> None:
    rig.ros.spin_for(1.0)
    assert rig.diagnostics[-1].status[0].level == DiagnosticStatus.OK
    # Every other sample lost on the way to the host: half the configured rate.
    rig.proxy.faults.drop_to_host = lambda m: isinstance(m, p.Sample) and m.sample_seq % 2 == 0
    seen = len(rig.diagnostics)
    rig.ros.spin_for(1.5)
    dropped = [d.status[0] for d in rig.diagnostics[seen + 1:]]
    assert dropped and all(s.level == DiagnosticStatus.WARN and 'sample rate' in s.message
                           for s in dropped), [(s.level, s.message) for s in dropped]
    values = {kv.key: kv.value for kv in dropped[-1].values}
    assert float(values['rig_rate_hz']) == pytest.approx(50.0, rel=0.15)
    rig.proxy.faults.drop_to_host = None
    seen = len(rig.diagnostics)
    rig.ros.spin_for(1.5)
    recovered = [d.status[0] for d in rig.diagnostics[seen + 1:]]
    assert recovered and recovered[-1].level == DiagnosticStatus.OK, recovered[-1].message


def test_stale_stamped_commands_are_refused(rig: Rig) -> None:
    rig.armed_and_following()
    stamp = rig.samples[-1].header.stamp
    rig_now = stamp.sec + stamp.nanosec * 1e-9
    for _ in range(50):
        rig.command(-20 * DEG, stamp=rig_now - 100.0)
        rig.ros.spin_for(0.02)
    assert rig.samples[-1].delta_e_cmd == pytest.approx(-5 * DEG, abs=1e-4), \
        'the stale request moved nothing (and the watchdog took the tailplane to safe)'
    assert rig.node.guard.refused.stale >= 40


@pytest.mark.parametrize('key, value, needle', [('name', 'another_rig', "'another_rig'"),
                                                ('sample_rate_hz', 50.0, '50 Hz')])
def test_identity_mismatch_refuses_arming(ros, tmp_path: Path, key: str, value: object,
                                          needle: str) -> None:
    document = yaml.safe_load(HAWK.read_text())
    document['rig'][key] = value
    config = tmp_path / 'another.yaml'
    config.write_text(yaml.safe_dump(document))
    setup = Rig(ros, config=config)
    try:
        response = setup.arm()
        assert not response.success and 'not the configured one' in response.message
        assert needle in response.message
        setup.ros.spin_for(0.5)
        status = setup.diagnostics[-1].status[0]
        assert status.level == DiagnosticStatus.ERROR and needle in status.message
        assert not setup.proxy.timeline.any_after(armed, 0.0)
    finally:
        setup.close()


def test_safety_parameters_are_read_only_while_armed(rig: Rig) -> None:
    rig.armed_and_following()
    for name, value in (('port', 'socket://127.0.0.1:1'), ('watchdog_timeout', 5.0),
                        ('stale_timeout', 3.0)):
        result = rig.node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and 'armed' in result.reason, name
    assert rig.arm(False).success
    assert rig.node.set_parameters([Parameter('watchdog_timeout', value=0.8)])[0].successful


def test_estop_during_a_sweep_then_a_link_stall_never_rearms(rig: Rig, ros) -> None:
    sweep = ros.add(SweepNode(context=ros.context, parameter_overrides=[
        Parameter('max_rate', value=1.0 * DEG), Parameter('link_timeout', value=1.0)]))
    response = ros.call(StartSweep, 'sweep/start', StartSweep.Request(
        delta_e_start=-5 * DEG, delta_e_end=-15 * DEG, rate=0.5 * DEG), timeout=15)
    assert response.accepted, response.message
    assert ros.spin_until(lambda: armed(rig.samples[-1].status), 5.0), 'the sweep armed the rig'
    ros.spin_for(0.5)
    start = time.monotonic()
    assert ros.call(Trigger, 'rig/estop', Trigger.Request()).success
    ros.spin_for(0.3)
    rig.proxy.faults.mute_to_rig = rig.proxy.faults.mute_to_host = True
    ros.spin_for(1.8)      # longer than the sweep's link_timeout: it holds
    rig.proxy.faults.mute_to_rig = rig.proxy.faults.mute_to_host = False
    ros.spin_for(2.5)
    rig_side = rig.rig_disarmed_at(start)
    record('e-stop during a sweep, then 1.8 s stall', start, start, rig_side)
    assert rig_side is not None and rig_side - start <= 0.1 + MARGIN
    assert sweep.state == 'aborted', sweep.state
    assert not rig.proxy.timeline.any_after(armed, rig_side), 'never re-armed'
    assert rig.node.guard.estop_latched, rig.node.guard.last_reason
    assert rig.samples[-1].status & p.Status.ESTOP, rig.samples[-1]


def test_estop_during_a_damping_dwell_aborts_and_never_rearms(rig: Rig, ros) -> None:
    # A dwell plan commands doublets on a held level; an e-stop in the middle of them is a
    # sweep's e-stop: the rig disarms at once and the plan never arms it again.
    sweep = ros.add(SweepNode(context=ros.context, parameter_overrides=[
        Parameter('max_rate', value=1.0 * DEG), Parameter('rig_config', value=str(HAWK))]))
    response = ros.call(StartSweep, 'sweep/start', StartSweep.Request(
        delta_e_start=-5 * DEG, delta_e_end=-5 * DEG, rate=1.0 * DEG, settle_time=0.5,
        dwell_delta_e=[-5.5 * DEG]), timeout=15)
    assert response.accepted, response.message
    assert ros.spin_until(lambda: sweep.state in ('doublet', 'free_response'), 30.0), sweep.state
    start = time.monotonic()
    assert ros.call(Trigger, 'rig/estop', Trigger.Request()).success
    ros.spin_for(2.0)
    rig_side = rig.rig_disarmed_at(start)
    record('e-stop during a damping dwell', start, start, rig_side)
    assert rig_side is not None and rig_side - start <= 0.1 + MARGIN
    assert sweep.state == 'aborted', sweep.state
    assert not rig.proxy.timeline.any_after(armed, rig_side), 'never re-armed'
    assert rig.samples[-1].status & p.Status.ESTOP, rig.samples[-1]
