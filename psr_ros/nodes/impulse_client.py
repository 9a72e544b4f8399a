"""Square tailplane impulse from trim, timed on rig time (Gatto's derivative-estimation input).

Used by `psr rig impulse`: arms the rig, holds the trim deflection, steps it by the amplitude
for the duration, returns to trim and holds until the record is long enough. Every
KEEPALIVE_PERIOD of rig time the client sends the command for LOOKAHEAD seconds later, stamped
with the ROS time the driver gives that rig time (from the samples' rig_stamp/header.stamp
pairs; the driver maps it back), and it sends the two edges EDGE_NOTICE ahead, repeated with
each keep-alive until they are due: the driver applies each on its own sample, so the impulse
keeps its exact length in rig time however bursty the delivery is (the rig applies a command
when its frame arrives, so only a stall of the driver itself at an edge moves it). A command
per sample, 1000 a second, doubled the driver's work and made its own frames to the rig leave
in bursts, which delayed the edges by up to 10 ms under load. The test aborts on an e-stop or
on any disarm it did not ask for, never re-arms, and disarms the rig when it ends.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from psr_interfaces.msg import RigSample, TailplaneCommand
from rclpy.executors import Executor
from rclpy.node import Node
from std_srvs.srv import SetBool

from psr_ros.core.emulation.excitation import impulse_signal
from psr_ros.core.rig.clock import RigTimeMap
from psr_ros.errors import AnalysisError
from psr_ros.nodes.common import (
    COMMAND_QOS,
    DEFAULT_NAMESPACE,
    RIG_ARM,
    RIG_SAMPLE,
    SAMPLE_QOS,
    TAILPLANE_COMMAND,
)

LOOKAHEAD = 0.25   # s of rig time between computing a command and the sample it applies to
EDGE_NOTICE = 1.0  # s of rig time the impulse edges are sent ahead (the driver allows 2 s)
KEEPALIVE_PERIOD = 0.05  # s of rig time between keep-alive commands (watchdog 0.5 s)


@dataclass(frozen=True)
class ImpulseRequest:
    """An impulse test.

    Attributes:
        amplitude: Step added to the trim deflection, rad.
        duration: Length of the step, s (rig time).
        trim: Trim deflection, rad; None: the deflection measured when the test starts.
        lead_time: Rig seconds at trim before the step (more than EDGE_NOTICE).
        record_time: Rig seconds of the whole test (lead + step + free response).
    """

    amplitude: float
    duration: float
    trim: float | None = None
    lead_time: float = 1.5
    record_time: float = 20.0


class ImpulseClient(Node):
    """Runs one impulse test against a running daq_node."""

    def __init__(self, request: ImpulseRequest, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', DEFAULT_NAMESPACE)
        super().__init__('impulse_client', **kwargs)
        self.request = request
        self.arm_client = self.create_client(SetBool, RIG_ARM)
        self.command_pub = self.create_publisher(TailplaneCommand, TAILPLANE_COMMAND, COMMAND_QOS)
        self.create_subscription(RigSample, RIG_SAMPLE, self._on_sample, SAMPLE_QOS)
        self.trim = request.trim
        self.start_stamp: float | None = None
        self.elapsed = 0.0
        self.started = False
        self.samples_seen = 0
        self.armed_seen = False
        self.abort_reason = ''
        self.arm_reply = ''
        self._edges_sent: set[float] = set()
        self._last_keepalive = -math.inf
        # Commands are stamped in ROS time; the driver maps them back to the rig edge.
        self._rig_clock = RigTimeMap()

    def begin(self) -> None:
        """Start commanding from the next sample (after arming)."""
        self.started = True

    def run(self, executor: Executor, timeout: float = 120.0) -> float:
        """Arm, run the test spinning `executor`, disarm; returns the trim used (rad).

        Raises:
            AnalysisError: As :func:`run_impulse`.
        """
        return _run(self, executor, timeout)

    @property
    def clock_settled(self) -> bool:
        """True once the samples' stamps follow one line (see RigTimeMap.settled)."""
        return self._rig_clock.settled()

    @property
    def finished(self) -> bool:
        return self.elapsed >= self.request.record_time

    def _on_sample(self, sample: RigSample) -> None:
        self.samples_seen += 1
        stamp = sample.rig_stamp.sec + sample.rig_stamp.nanosec * 1e-9
        self._rig_clock.add(stamp,
                            sample.header.stamp.sec * 1_000_000_000 + sample.header.stamp.nanosec)
        if not self.started or self.finished or self.abort_reason:
            return
        if sample.status & RigSample.STATUS_ESTOP:
            self.abort_reason = 'emergency stop'
            return
        if sample.status & RigSample.STATUS_ARMED:
            self.armed_seen = True
        elif self.armed_seen:
            self.abort_reason = (f'the rig was disarmed (status {sample.status:#x}); the test '
                                 'does not re-arm it')
            return
        if self.start_stamp is None:
            self.start_stamp = stamp
            if self.trim is None:
                self.trim = sample.delta_e
        self.elapsed = stamp - self.start_stamp
        # The two edges go out EDGE_NOTICE ahead, so link bursts cannot move them; the
        # keep-alive commands feed the watchdog (late ones are stale and ignored).
        keepalive_due = stamp - self._last_keepalive >= KEEPALIVE_PERIOD
        for edge in (self.request.lead_time, self.request.lead_time + self.request.duration):
            first_notice = edge not in self._edges_sent and self.elapsed + EDGE_NOTICE >= edge
            # Each keep-alive repeats the edges still ahead: the command topic keeps only
            # the latest few messages, so a driver that falls behind would otherwise drop an
            # edge and take it from the next keep-alive, up to KEEPALIVE_PERIOD late.
            repeat = keepalive_due and edge in self._edges_sent and self.elapsed < edge
            if first_notice or repeat:
                self._edges_sent.add(edge)
                self._publish(self.start_stamp + edge, self._schedule(edge))
        if keepalive_due:
            self._last_keepalive = stamp
            self._publish(stamp + LOOKAHEAD, self._schedule(self.elapsed + LOOKAHEAD))

    def _schedule(self, elapsed: float) -> float:
        assert self.trim is not None
        return float(impulse_signal(elapsed, self.trim, self.request.amplitude,
                                    self.request.lead_time, self.request.duration))

    def _publish(self, effective_at: float, delta_e: float) -> None:
        """Send ``delta_e`` to take effect at rig time ``effective_at`` (s)."""
        command = TailplaneCommand(delta_e=delta_e, source='impulse')
        ros_ns = self._rig_clock.ros_ns(effective_at)
        command.header.stamp.sec = ros_ns // 1_000_000_000
        command.header.stamp.nanosec = ros_ns % 1_000_000_000
        self.command_pub.publish(command)


def run_impulse(request: ImpulseRequest, namespace: str = DEFAULT_NAMESPACE,
                timeout: float = 120.0) -> float:
    """Run the test on a live graph; returns the trim deflection used (rad).

    Raises:
        AnalysisError: If the rig cannot be armed, samples stop, or the rig is e-stopped or
            disarmed during the test.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    client = ImpulseClient(request, namespace=namespace)
    executor = SingleThreadedExecutor()
    executor.add_node(client)
    try:
        return client.run(executor, timeout)
    finally:
        executor.shutdown()
        client.destroy_node()
        rclpy.try_shutdown()


def _run(client: ImpulseClient, executor: Executor, timeout: float) -> float:
    deadline = time.monotonic() + 30
    # The driver is ready when its service is up and the rig's samples flow through it.
    while not (client.arm_client.service_is_ready() and client.samples_seen):
        if time.monotonic() > deadline:
            raise AnalysisError(f'no rig samples or {client.arm_client.srv_name} service after '
                                '30 s: is daq_node running and connected to the rig?')
        executor.spin_once(timeout_sec=0.1)
    # The edges are scheduled in ROS time: arm only once the driver's stamps are on their line.
    while not client.clock_settled:
        if time.monotonic() > deadline:
            raise AnalysisError('the rig samples\' header stamps did not settle on one line '
                                'within 30 s: is the host clock being stepped?')
        executor.spin_once(timeout_sec=0.1)
    if not _call_arm(executor, client, True).success:
        raise AnalysisError(f'cannot arm the rig: {client.arm_reply}')
    try:
        client.begin()
        deadline = time.monotonic() + timeout
        last_progress = time.monotonic()
        last_elapsed = -1.0
        while not client.finished:
            executor.spin_once(timeout_sec=0.1)
            if client.abort_reason:
                raise AnalysisError(f'impulse test aborted: {client.abort_reason}')
            if client.elapsed != last_elapsed:
                last_elapsed, last_progress = client.elapsed, time.monotonic()
            if time.monotonic() - last_progress > 5.0 or time.monotonic() > deadline:
                raise AnalysisError('rig samples stopped during the impulse test')
    finally:
        # The test owns the rig until here; a rig left armed would follow the next sender.
        _call_arm(executor, client, False)
    assert client.trim is not None
    return client.trim


def _call_arm(executor: Executor, client: ImpulseClient, arm: bool,
              timeout: float = 5.0) -> SetBool.Response:
    """Call rig/arm, spinning `executor`; a missing answer counts as a failure."""
    future = client.arm_client.call_async(SetBool.Request(data=arm))
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    result = future.result() if future.done() else None
    if result is None:
        result = SetBool.Response(success=False, message='rig/arm did not answer')
    client.arm_reply = result.message
    return result
