"""The impulse client: edges scheduled on rig time, a light keep-alive stream between them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from psr_interfaces.msg import RigSample, TailplaneCommand
from std_srvs.srv import SetBool

from psr_ros.errors import AnalysisError
from psr_ros.nodes.impulse_client import KEEPALIVE_PERIOD, ImpulseClient, ImpulseRequest

TRIM, AMPLITUDE = math.radians(-1.6), math.radians(10.0)


ROS_AT_RIG_ZERO_NS = 1_765_000_000 * 1_000_000_000  # the driver's clock mapping, here exact


def _sample(t: float) -> RigSample:
    """A sample at rig time ``t``, stamped as the driver would (ROS time of acquisition)."""
    sample = RigSample(delta_e=TRIM, status=RigSample.STATUS_ARMED)
    sample.rig_stamp.sec = int(t)
    sample.rig_stamp.nanosec = int(round((t % 1.0) * 1e9))
    ros_ns = ROS_AT_RIG_ZERO_NS + round(t * 1e9)
    sample.header.stamp.sec, sample.header.stamp.nanosec = divmod(ros_ns, 1_000_000_000)
    return sample


def _stamp(command: TailplaneCommand) -> float:
    """The rig time a command's ROS stamp stands for."""
    ros_ns = command.header.stamp.sec * 1_000_000_000 + command.header.stamp.nanosec
    return (ros_ns - ROS_AT_RIG_ZERO_NS) * 1e-9


def test_edges_on_rig_time_and_keep_alives_at_their_period(ros) -> None:
    request = ImpulseRequest(AMPLITUDE, 0.2, lead_time=1.5, record_time=4.0)
    client = ros.add(ImpulseClient(request, context=ros.context))
    received = ros.collect(TailplaneCommand, 'tailplane/command')
    assert ros.spin_until(lambda: client.command_pub.get_subscription_count() > 0, 10.0)
    client.begin()
    start = 100.0
    n = 0
    while not client.finished:  # 1 kHz of rig samples, as fast as the test can feed them
        client._on_sample(_sample(start + 0.001 * n))
        n += 1
    assert ros.spin_until(lambda: len(received) >= 2 + 4.0 / KEEPALIVE_PERIOD, 10.0)
    ros.spin_for(0.3)
    edge_stamps = (pytest.approx(1.5), pytest.approx(1.7))
    edges = [c for c in received if _stamp(c) - start in edge_stamps]
    assert sorted({round(_stamp(c) - start, 9) for c in edges}) == [1.5, 1.7]
    for c in edges:
        rising = _stamp(c) - start == pytest.approx(1.5)
        assert c.delta_e == pytest.approx(TRIM + AMPLITUDE if rising else TRIM)
    # One keep-alive per period, not one command per sample: the driver's link stays light.
    keep = sorted(_stamp(c) for c in received if c not in edges)
    assert len(keep) == math.ceil(4.0 / KEEPALIVE_PERIOD)
    assert min(b - a for a, b in zip(keep, keep[1:])) >= KEEPALIVE_PERIOD - 1e-6
    # Each keep-alive carries the impulse's value at its own stamp.
    for c in received:
        high = 1.5 <= _stamp(c) - start < 1.7 - 1e-9
        assert c.delta_e == pytest.approx(TRIM + AMPLITUDE if high else TRIM), _stamp(c)


def test_each_keep_alive_repeats_the_edges_still_ahead(ros) -> None:
    """The command topic keeps the latest few messages: a lost edge comes again."""
    request = ImpulseRequest(AMPLITUDE, 0.2, lead_time=1.5, record_time=2.0)
    client = ros.add(ImpulseClient(request, context=ros.context))
    sent: list[tuple[float, float, float]] = []   # (rig time of sending, stamp, value)
    now = [0.0]
    client.command_pub.publish = lambda c: sent.append((now[0], _stamp(c), c.delta_e))
    client.begin()
    start = 100.0
    n = 0
    while not client.finished:
        now[0] = start + 0.001 * n
        client._on_sample(_sample(now[0]))
        n += 1
    for edge in (1.5, 1.7):
        copies = [at - start for at, stamp, _ in sent if stamp - start == pytest.approx(edge)]
        # From EDGE_NOTICE ahead until the edge, with every keep-alive: a driver that drops
        # all but the last copy still has the edge 50 ms ahead of it.
        assert copies[0] == pytest.approx(edge - 1.0)
        # A keep-alive falls due on the first sample at least its period after the last.
        period = KEEPALIVE_PERIOD + 0.001 + 1e-9
        assert edge - period <= copies[-1] < edge
        assert np.diff(copies).max() <= period, 'a copy with every keep-alive'


class FakeDriver:
    """The driver's side for the client: samples at 1 kHz of rig time and rig/arm."""

    def __init__(self, ros, status_after: int | None = None, after: float = 1.0) -> None:
        self.arm_requests: list[bool] = []
        self.armed = False
        self.t = 100.0
        self.status_after, self.after = status_after, after
        self.armed_since: float | None = None
        self.feed = ros.probe.create_publisher(RigSample, 'rig/sample', 1000)
        ros.probe.create_service(SetBool, 'rig/arm', self._on_arm)
        ros.probe.create_timer(0.002, self._tick)

    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.arm_requests.append(bool(request.data))
        self.armed = bool(request.data)
        self.armed_since = self.t if self.armed else None
        response.success = True
        return response

    def _tick(self) -> None:
        for _ in range(10):   # 10 rig ms per 2 wall ms: a rig 5x faster than real time
            self.t += 0.001
            sample = _sample(self.t)
            sample.status = RigSample.STATUS_ARMED if self.armed else 0
            if (self.status_after is not None and self.armed_since is not None
                    and self.t - self.armed_since > self.after):
                sample.status = self.status_after
            self.feed.publish(sample)


def test_disarms_when_the_test_ends(ros) -> None:
    driver = FakeDriver(ros)
    client = ros.add(ImpulseClient(ImpulseRequest(AMPLITUDE, 0.2, lead_time=1.5,
                                                  record_time=3.0), context=ros.context))
    assert client.run(ros.executor, timeout=30.0) == pytest.approx(TRIM)
    assert driver.arm_requests == [True, False]


@pytest.mark.parametrize('status, reason', [(RigSample.STATUS_ESTOP, 'emergency stop'),
                                            (RigSample.STATUS_WATCHDOG, 'disarmed')])
def test_aborts_on_estop_or_an_unrequested_disarm(ros, status: int, reason: str) -> None:
    driver = FakeDriver(ros, status_after=status, after=1.0)
    client = ros.add(ImpulseClient(ImpulseRequest(AMPLITUDE, 0.2, lead_time=1.5,
                                                  record_time=6.0), context=ros.context))
    with pytest.raises(AnalysisError, match=reason):
        client.run(ros.executor, timeout=30.0)
    assert driver.arm_requests == [True, False], 'never re-armed; disarmed at the end'
