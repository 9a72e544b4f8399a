"""DAQ/servo driver node: the rig's serial link on one side, ROS topics on the other.

A reader thread owns the port (any pyserial URL: a device, the emulator's pty link, or
`socket://host:port`), decodes frames, and publishes every sample as it arrives, so executor
load never delays or drops samples. It reconnects with backoff when the link drops. Every
tailplane request passes the TailplaneGuard (travel, rate, ownership, arming, watchdog,
e-stop, gimbal stops), which runs on rig time from the samples; the rig's firmware enforces
its side too. A guard thread, independent of the executor and of the reader, supervises the
reader, disarms on a stale link in every state, keeps commands flowing while armed and resends
DISARM/ESTOP/RESET_ESTOP until the samples confirm them (docs/safety.md).

A managed (lifecycle) node: configure loads the rig config, opens the port and asks the rig to
identify itself; activate publishes samples and allows arming; deactivate disarms the rig and
stops commands but keeps the port and the guard; cleanup and shutdown close the port. With
`autostart` (the default) it configures and activates itself at start-up.
"""

from __future__ import annotations

import collections
import io
import math
import os
import select
import threading
import time
import traceback
from typing import Any, Protocol, cast

import numpy as np
import serial
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from psr_interfaces.msg import RigSample, TailplaneCommand
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from psr_ros.core.rig import protocol as p
from psr_ros.core.rig.clock import RigClockMapping, RigTimeMap
from psr_ros.core.rig.config import RigConfig, load_rig_config
from psr_ros.core.rig.guard import (
    CONFIRM_TIMEOUT,
    GuardFlag,
    RigOrder,
    ServoEnvelope,
    TailplaneGuard,
)
from psr_ros.core.rig.link import LinkSample, LinkState, RigLink
from psr_ros.nodes.common import (
    DIAGNOSTICS,
    MIRROR_QOS,
    RIG_ARM,
    RIG_ESTOP,
    RIG_JOINT_STATES,
    RIG_RESET_ESTOP,
    RIG_SAMPLE,
    SAMPLE_QOS,
    TAILPLANE_COMMAND,
    ParameterizedNode,
    ParameterSpec,
    run_node,
    wait_until_async,
)
from psr_ros.nodes.diagnostics import (
    ERROR,
    OK,
    WARN,
    CounterWatch,
    RigRateMonitor,
    StatusBuilder,
)
from psr_ros.paths import config_directory

READ_CHUNK = 1 << 16    # bytes; one read takes whatever the port has, up to this
READ_TIMEOUT = 0.02      # s; bounds how long the reader blocks before checking for shutdown
REPLY_TIMEOUT = 0.5      # wall s to wait for the rig's ACK/NACK of ARM
LATENCY_WINDOW = 20000   # publish latencies kept for the diagnostics percentiles
COMMAND_QUANTUM = 1e-5   # rad; a setpoint change below this waits for the keep-alive
COMMAND_KEEPALIVE = 0.02  # rig s between COMMAND frames when the setpoint holds still
GUARD_PERIOD = 0.01      # wall s between guard-loop passes
COMMAND_KEEPALIVE_WALL = 0.05  # wall s between COMMAND frames from the guard loop (rig: 0.5 s)
HELLO_RETRY = 1.0        # wall s between HELLOs while the rig has not identified itself
MAX_READER_RESTARTS = 5  # reader failures after which the node stays disarmed for good
SAMPLE_RATE_TOLERANCE = 1e-3  # relative; HELLO_ACK's rate against the rig config
# Changing these while armed would move the rig's safety envelope under a running test.
SAFETY_PARAMETERS = ('port', 'baudrate', 'watchdog_timeout', 'stale_timeout')
# Counters whose rise between two reports is a WARN on /diagnostics.
WARN_COUNTERS = ('crc_errors', 'sequence_gaps_samples', 'duplicate_samples',
                 'reordered_samples', 'bad_version', 'unknown_type', 'bad_length', 'oversize',
                 'rig_rx_crc_errors', 'commands_refused_foreign', 'commands_refused_stale')


def _stamp(seconds: float) -> Time:
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def _time_from_ns(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _check_rig_config(path: str) -> str | None:
    try:
        load_rig_config(path)
    except (ValueError, OSError) as error:
        return str(error)
    return None


def read_available(port: _SerialPort) -> bytes:
    """What the port holds, read in one system call; b'' after READ_TIMEOUT without data.

    pyserial's ``in_waiting`` is a byte count on a serial device but only 0 or 1 on a
    ``socket://`` port (a serial-to-Ethernet bridge), where ``read(max(1, in_waiting))`` takes
    one byte per call: at a few hundred samples per second the reader then falls behind the
    rig, seconds behind within a minute. Ports with a descriptor are read whole; the rest
    (``loop://``, ``rfc2217://``) through ``read``.
    """
    try:
        descriptor = port.fileno()
    except (AttributeError, io.UnsupportedOperation):
        return port.read(max(1, port.in_waiting))
    if not select.select([descriptor], [], [], READ_TIMEOUT)[0]:
        return b''
    data = os.read(descriptor, READ_CHUNK)
    if not data:
        raise serial.SerialException('the port reached end of file (the other end closed it)')
    return data


class _SerialPort(Protocol):
    """What the driver uses of an open pyserial port."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = -1, /) -> bytes: ...

    def fileno(self) -> int: ...

    def write(self, b: bytes, /) -> int | None: ...

    def close(self) -> None: ...

class DaqNode(ParameterizedNode, LifecycleNode):
    """The rig driver. See the module docstring and the README for topics and parameters."""

    PARAMETERS = (
        ParameterSpec('port', '/dev/ttyACM0',
                      'pyserial URL of the rig: device path, emulator pty link, or '
                      'socket://host:port (read-only while armed)'),
        ParameterSpec('baudrate', 921600, 'serial baud rate, bit/s (a 1 kHz stream needs '
                      '921600); a change reopens the port (ignored by pty and socket links; '
                      'read-only while armed)', minimum=1200),
        ParameterSpec('rig_config', str(config_directory() / 'rigs' / 'hawk_1dof.yaml'),
                      'rig YAML: servo envelope, gimbal limits, sample rate',
                      read_only=True, check=_check_rig_config),
        ParameterSpec('frame_id', 'psr_rig', 'frame_id of every RigSample header'),
        ParameterSpec('watchdog_timeout', 0.5,
                      'seconds (host clock) without a tailplane command before the tailplane '
                      'returns to the safe deflection (read-only while armed)',
                      minimum=0.01, maximum=10.0),
        ParameterSpec('heartbeat_period', 0.25, 'wall seconds between host heartbeats',
                      minimum=0.01, maximum=0.9),
        ParameterSpec('reconnect_min', 0.2, 'first reconnect delay, wall s (doubles on each '
                      'failed attempt)', minimum=0.01),
        ParameterSpec('reconnect_max', 5.0, 'longest reconnect delay, wall s', minimum=0.1),
        ParameterSpec('stale_timeout', 0.5, 'wall seconds without samples before the link '
                      'counts as lost: the rig is disarmed and the port reopened (read-only '
                      'while armed)', minimum=0.05, maximum=5.0),
        ParameterSpec('publish_joint_states', True, 'mirror θ, γ, δe as sensor_msgs/JointState'),
        ParameterSpec('joint_states_max_rate', 100.0, 'mirror rate cap, Hz of rig time',
                      minimum=1.0),
        ParameterSpec('publish_clock', False, 'publish rig time on /clock (for use_sim_time)'),
        ParameterSpec('diagnostics_period', 1.0, 'wall seconds between /diagnostics reports',
                      minimum=0.1),
        ParameterSpec('autostart', True, 'configure and activate at start-up (false: wait for '
                      'the lifecycle transitions, e.g. from an orchestrator)', read_only=True),
        ParameterSpec('rate_tolerance', 0.1, 'relative band around rig_config\'s sample rate '
                      '(counted in rig time) outside which /diagnostics WARNs',
                      minimum=0.001, maximum=0.9),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('daq_node', **kwargs)
        # One lock for the guard, the link encoder/decoder, the clock map and the reply
        # table: the reader, the guard loop and the executor all touch them.
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._port: _SerialPort | None = None
        self._configured = False   # rig config loaded, link threads running
        self._active = False       # samples published, arming allowed
        self._stop = threading.Event()
        self._stop.set()           # no link threads until configured
        self._reader: threading.Thread | None = None
        self._guard_thread: threading.Thread | None = None
        self._link_state: LinkState = LinkState.UNCONFIGURED

        self.sample_pub = self.create_publisher(RigSample, RIG_SAMPLE, SAMPLE_QOS)
        self.joint_pub = self.create_publisher(JointState, RIG_JOINT_STATES, MIRROR_QOS)
        self.clock_pub = self.create_publisher(Clock, '/clock', MIRROR_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        # Deep queue: a sender scheduling ahead may deliver a burst of requests at once.
        self.create_subscription(TailplaneCommand, TAILPLANE_COMMAND, self._on_command,
                                 SAMPLE_QOS)
        # Its own group: the coroutine waits for the rig without holding up anything else.
        self.create_service(SetBool, RIG_ARM, self._on_arm,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, RIG_ESTOP, self._on_estop)
        self.create_service(Trigger, RIG_RESET_ESTOP, self._on_reset_estop)
        self._heartbeat_timer = self.create_timer(self.param('heartbeat_period'),
                                                  self._send_heartbeat)
        self._diagnostics_timer = self.create_timer(self.param('diagnostics_period'),
                                                    self._publish_diagnostics)
        if self.param('autostart'):
            self.trigger_configure()
            if self._configured:
                self.trigger_activate()

    # ---- lifecycle ---------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the rig config, open the port and ask the rig to identify itself."""
        try:
            rig = load_rig_config(self.param('rig_config'))
        except (ValueError, OSError) as error:
            self.get_logger().error(f'configure failed: rig_config: {error}')
            return TransitionCallbackReturn.FAILURE
        self._set_up(rig)
        self._start_link()
        servo = rig.servo
        self.get_logger().info(
            f'rig {rig.name} ({rig.dof}-DOF, {rig.sample_rate_hz:g} Hz) on '
            f'{self.param("port")}; servo envelope [{math.degrees(servo.min):.1f}, '
            f'{math.degrees(servo.max):.1f}] deg, {math.degrees(servo.rate_limit):.0f} deg/s')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish samples and allow arming."""
        self._active = True
        self.get_logger().info('active: streaming samples; arming allowed')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Disarm and stop commands; the port stays open and the guard keeps watching."""
        self._active = False
        self._disarm_host('node deactivated')
        self._write(self._encode(p.Disarm()))
        self.get_logger().info('inactive: rig disarmed, samples not published, port open')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the port and stop the link threads (the rig is left disarmed)."""
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def _set_up(self, rig: RigConfig) -> None:
        """Fresh guard, link and counters for a (re)configured rig."""
        self.rig = rig
        servo = rig.servo
        self.guard = TailplaneGuard(ServoEnvelope(
            minimum=servo.min, maximum=servo.max, rate_limit=servo.rate_limit, safe=servo.safe,
            watchdog_timeout=self.param('watchdog_timeout'), theta_limit=rig.limits.theta,
            gamma_limit=rig.limits.gamma if rig.dof == 2 else math.inf))
        self.link = RigLink()
        # Rig time → ROS time for header stamps; the pairs published map stamped commands back.
        self.clock_map = RigClockMapping()
        self._published_stamps = RigTimeMap()
        self._replies: dict[int, list[p.Message]] = {}
        self._arm_seq: int | None = None
        self._rig_time = 0.0
        self._rig_status = 0
        self._sent_setpoint = math.nan
        self._sent_time = -math.inf
        self._sent_wall = -math.inf
        self._write_timeouts = 0
        self._last_sample_wall = 0.0
        self._last_hello_wall = -math.inf
        self._link_state = LinkState.CONNECTING
        self._last_error = ''
        self._identity_problem = 'the rig has not identified itself yet'
        self._reader_failures = 0
        self._fatal = ''
        self._overdue_logged = ''
        self._counter_watch = CounterWatch(WARN_COUNTERS)
        self._rate_monitor = RigRateMonitor(rig.sample_rate_hz, self.param('rate_tolerance'))
        self._latencies: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self._window_samples = 0
        self._window_start = time.monotonic()
        self._mirror_interval = 1.0 / self.param('joint_states_max_rate')
        self._last_mirror_time = -math.inf

    def _start_link(self) -> None:
        self._stop = threading.Event()
        self._reader = self._start_reader()
        self._guard_thread = threading.Thread(target=self._guard_loop, name='rig-guard',
                                              daemon=True)
        self._guard_thread.start()
        self._configured = True

    def check_parameter(self, name: str, value: Any) -> str | None:
        if name in SAFETY_PARAMETERS and self._configured and (self.guard.armed
                                                               or self.guard.arm_pending):
            return f'{name} cannot change while the rig is armed: disarm it first (rig/arm false)'
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        # Unconfigured: configure reads every value when it sets the link up.
        if self._configured:
            self._apply_to_link(changed)
        # A timer keeps the period it was made with: a new period needs a new timer.
        if 'heartbeat_period' in changed:
            self.destroy_timer(self._heartbeat_timer)
            self._heartbeat_timer = self.create_timer(changed['heartbeat_period'],
                                                      self._send_heartbeat)
        if 'diagnostics_period' in changed:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(changed['diagnostics_period'],
                                                        self._publish_diagnostics)

    def _apply_to_link(self, changed: dict[str, Any]) -> None:
        if 'watchdog_timeout' in changed:
            with self._lock:
                envelope = self.guard.envelope
                self.guard.envelope = ServoEnvelope(**{**vars(envelope),
                                                       'watchdog_timeout':
                                                       changed['watchdog_timeout']})
        if 'rate_tolerance' in changed:
            self._rate_monitor.tolerance = changed['rate_tolerance']
        if 'joint_states_max_rate' in changed:
            self._mirror_interval = 1.0 / changed['joint_states_max_rate']
        if 'port' in changed or 'baudrate' in changed:
            # The reader reopens the port with the new settings.
            self._close_port('port changed' if 'port' in changed else 'baudrate changed')

    # ---- serial side (reader thread) ---------------------------------------------------------

    def _start_reader(self) -> threading.Thread:
        reader = threading.Thread(target=self._read_loop, name='rig-reader', daemon=True)
        reader.start()
        return reader

    def _read_loop(self) -> None:
        try:
            self._read_until_stopped()
        except Exception as error:  # the guard loop restarts the reader; say why it died
            self._disarm_host(f'the rig reader failed: {type(error).__name__}: {error}')
            self.get_logger().error(f'rig reader failed; disarmed:\n{traceback.format_exc()}')
            self._close_port('rig reader failed')

    def _read_until_stopped(self) -> None:
        delay = self.param('reconnect_min')
        while not self._stop.is_set():
            if self._port is None:
                if not self._open_port():
                    self._stop.wait(delay)
                    delay = min(delay * 2, self.param('reconnect_max'))
                    continue
                delay = self.param('reconnect_min')
            try:
                port = self._port
                if port is None:
                    continue
                data = read_available(port)
                arrival = time.perf_counter()
                arrival_ns = self.get_clock().now().nanoseconds
            except (serial.SerialException, OSError, TypeError, AttributeError,
                    ValueError) as error:
                # TypeError/AttributeError/ValueError: pyserial, or the closed descriptor of
                # a port closed under the reader.
                self._close_port(f'link lost: {error}')
                continue
            if data:
                self._handle_bytes(data, arrival, arrival_ns)

    def _open_port(self) -> bool:
        url = self.param('port')
        try:
            port = serial.serial_for_url(url, baudrate=self.param('baudrate'),
                                         timeout=READ_TIMEOUT, write_timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as error:
            text = f'cannot open {url}: {error}; retrying'
            if text != self._last_error:
                self.get_logger().warning(text)
            self._last_error = text
            self._link_state = LinkState.DISCONNECTED
            return False
        with self._lock:
            self.link.reset_stream()
            self._identity_problem = 'the rig has not identified itself on this connection'
            self._rig_status = 0
        # The stale clock restarts before the guard thread can see the new port.
        self._last_sample_wall = time.monotonic()
        # Every port class serial_for_url opens has in_waiting; SerialBase does not declare it.
        self._port = cast('_SerialPort', port)
        self._link_state = LinkState.CONNECTED
        self.get_logger().info(f'opened {url}; asking the rig to identify itself')
        # HELLO starts a new session on the rig (it disarms); DISARM says so explicitly for
        # a rig that kept its state while the link was down.
        self._send_hello()
        self._write(self._encode(p.Disarm()))
        return True

    def _disarm_host(self, reason: str) -> None:
        with self._lock:
            was_armed = self.guard.armed or self.guard.arm_pending
            self.guard.disarm(reason)
            self._arm_seq = None
        if was_armed:
            self.get_logger().warning(f'disarmed: {reason}')

    def _close_port(self, reason: str) -> None:
        self._disarm_host(reason)
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
            self.get_logger().warning(reason)
            self._last_error = reason
        self._link_state = LinkState.DISCONNECTED

    def _encode(self, message: p.Message) -> bytes:
        with self._lock:
            return self.link.encode(message)

    def _send_hello(self) -> None:
        self._last_hello_wall = time.monotonic()
        self._write(self._encode(p.Hello()))

    def _write(self, frame: bytes) -> bool:
        port = self._port
        if port is None:
            return False
        try:
            with self._write_lock:
                port.write(frame)
            return True
        except serial.SerialTimeoutException:
            # The rig is not draining its input for a moment: the frame is lost, the link is not.
            self._write_timeouts += 1
            self.get_logger().warning('write timeout: a host frame was dropped',
                                      throttle_duration_sec=1.0)
            return False
        except (serial.SerialException, OSError, TypeError, AttributeError) as error:
            self._close_port(f'write failed: {error}')
            return False

    def _handle_bytes(self, data: bytes, arrival: float, arrival_ns: int) -> None:
        with self._lock:
            events = self.link.receive(data)
        for event in events:
            if isinstance(event, LinkSample):
                self._publish_sample(event, arrival, arrival_ns)
            else:
                self._handle_reply(event)

    def _identity_mismatch(self, hello: p.HelloAck) -> str:
        expected = self.rig
        problems = []
        if hello.protocol_version != p.PROTOCOL_VERSION:
            problems.append(f'protocol {hello.protocol_version} (host speaks '
                            f'{p.PROTOCOL_VERSION})')
        if hello.rig_name != expected.name:
            problems.append(f'name {hello.rig_name!r} (rig_config: {expected.name!r})')
        if hello.dof != expected.dof:
            problems.append(f'{hello.dof}-DOF (rig_config: {expected.dof}-DOF)')
        if not math.isclose(hello.sample_rate, expected.sample_rate_hz,
                            rel_tol=SAMPLE_RATE_TOLERANCE):
            problems.append(f'{hello.sample_rate:g} Hz (rig_config: '
                            f'{expected.sample_rate_hz:g} Hz)')
        if not problems:
            return ''
        return ('the rig on this port is not the configured one: ' + ', '.join(problems)
                + '; check the port and rig_config. Arming is refused')

    def _handle_reply(self, message: p.Message) -> None:
        if isinstance(message, p.HelloAck):
            problem = self._identity_mismatch(message)
            with self._lock:
                self._identity_problem = problem
            if problem:
                self.get_logger().error(problem)
            else:
                self.get_logger().info(
                    f'rig says: {message.rig_name}, {message.dof}-DOF, '
                    f'{message.sample_rate:g} Hz, firmware {message.firmware}, protocol '
                    f'{message.protocol_version}')
        elif isinstance(message, (p.Ack, p.Nack)):
            refused_arm = ''
            with self._lock:
                box = self._replies.pop(message.acked_seq, None)
                if box is not None:
                    box.append(message)
                if (message.acked_seq == self._arm_seq
                        and message.acked_type == p.FrameType.ARM):
                    self._arm_seq = None
                    if isinstance(message, p.Ack):
                        # Armed on the host in stream order: the samples after this ACK say
                        # armed, those before it do not.
                        ok, reason = self.guard.arm(self._rig_time, host_time=time.monotonic())
                        refused_arm = '' if ok else reason
                    else:
                        self.guard.arm_pending = False
            if refused_arm:
                self.get_logger().warning(f'rig armed but the host refuses: {refused_arm}')
            if isinstance(message, p.Nack):
                self.get_logger().warning(self.link.stats.last_nack,
                                          throttle_duration_sec=1.0)

    def _publish_sample(self, linked: LinkSample, arrival: float, arrival_ns: int) -> None:
        sample = linked.sample
        now = time.monotonic()
        self._last_sample_wall = now
        self._link_state = LinkState.STREAMING
        with self._lock:
            stamp_ns = self.clock_map.stamp(linked.rig_time, arrival_ns)
            self._published_stamps.add(linked.rig_time, stamp_ns)
            self._rate_monitor.tick(linked.rig_time)
            self._rig_time = linked.rig_time
            self._rig_status = sample.status
            disarmed_by_rig = self.guard.observe(sample.status)
            hits = self.guard.check_limits(sample.theta, sample.gamma)
            setpoint = self.guard.update(linked.rig_time, host_time=now)
            frames = []
            # Send on a real change or as a keep-alive, not on every sample: at 1 kHz and
            # faster-than-real-time rigs a frame per sample would only fill the link.
            if self.guard.armed and (
                    not abs(setpoint - self._sent_setpoint) < COMMAND_QUANTUM
                    or linked.rig_time - self._sent_time >= COMMAND_KEEPALIVE):
                frames.append(self.link.encode(p.Command(setpoint)))
                self._sent_setpoint, self._sent_time, self._sent_wall = \
                    setpoint, linked.rig_time, now
            order = self.guard.reconcile(sample.status, now)
            if order is not None:
                frames.append(self._order_frame(order))
            host_flags = int(self.guard.flags & (GuardFlag.WATCHDOG | GuardFlag.CLAMPED))
        if disarmed_by_rig:
            self.get_logger().warning(disarmed_by_rig)
        if hits:
            self.get_logger().error(f'gimbal limit {hits!r} at θ = '
                                    f'{math.degrees(sample.theta):.1f} deg: disarmed')
        for frame in frames:
            self._write(frame)
        msg = RigSample()
        msg.header.stamp = _time_from_ns(stamp_ns)
        msg.rig_stamp = _stamp(linked.rig_time)
        msg.header.frame_id = self.param('frame_id')
        msg.seq = linked.seq % (1 << 32)
        msg.theta, msg.q = sample.theta, sample.q
        msg.gamma, msg.gamma_dot = sample.gamma, sample.gamma_dot
        msg.delta_e, msg.delta_e_cmd = sample.delta_e, sample.delta_e_cmd
        msg.airspeed = sample.airspeed
        status = sample.status | host_flags | int(hits)
        if linked.lost_before:
            status |= RigSample.STATUS_SEQ_GAP
        msg.status = status & 0xFFFF
        self._window_samples += 1
        if not self._active:
            return   # inactive: the link and the guard run on, nothing is published
        self.sample_pub.publish(msg)
        self._latencies.append(time.perf_counter() - arrival)
        if self.param('publish_joint_states') and \
                linked.rig_time - self._last_mirror_time >= self._mirror_interval:
            self._last_mirror_time = linked.rig_time
            joints = JointState(header=msg.header, name=['theta', 'gamma', 'delta_e'],
                                position=[sample.theta, sample.gamma, sample.delta_e],
                                velocity=[sample.q, sample.gamma_dot, 0.0])
            self.joint_pub.publish(joints)
        if self.param('publish_clock'):
            self.clock_pub.publish(Clock(clock=msg.rig_stamp))

    def _order_frame(self, order: RigOrder) -> bytes:
        """Encode (lock held) the frame that carries a guard order to the rig."""
        orders: dict[RigOrder, p.Message] = {RigOrder.DISARM: p.Disarm(),
                                             RigOrder.ESTOP: p.Estop(),
                                             RigOrder.RESET_ESTOP: p.ResetEstop()}
        message = orders[order]
        return self.link.encode(message)

    # ---- the guard loop (its own thread) -----------------------------------------------------

    def _guard_loop(self) -> None:
        while not self._stop.wait(GUARD_PERIOD):
            try:
                self._guard_pass(time.monotonic())
            except Exception:  # the loop itself must outlive any bug in one pass
                self._disarm_host('guard loop error')
                self.get_logger().error(f'guard loop error; disarmed:\n{traceback.format_exc()}',
                                        throttle_duration_sec=1.0)

    def _guard_pass(self, now: float) -> None:
        if (self._reader is None or not self._reader.is_alive()) and not self._stop.is_set():
            self._supervise_reader()
            return
        if self._port is None:
            return
        stale = self.param('stale_timeout')
        if now - self._last_sample_wall > stale:
            # Told to the rig first: on a half-dead link the host-to-rig side may still work.
            self._write(self._encode(p.Disarm()))
            self._close_port(f'no samples for {stale:g} s: disarmed; reopening the port')
            return
        frames = []
        with self._lock:
            if self.link.identity is None and now - self._last_hello_wall >= HELLO_RETRY:
                frames.append(self.link.encode(p.Hello()))
                self._last_hello_wall = now
            if self.guard.armed and now - self._sent_wall >= COMMAND_KEEPALIVE_WALL:
                frames.append(self.link.encode(p.Command(self.guard.setpoint)))
                self._sent_wall = now
            order = self.guard.reconcile(self._rig_status, now)
            if order is not None:
                frames.append(self._order_frame(order))
            overdue = self.guard.overdue(now)
        for frame in frames:
            self._write(frame)
        if overdue and not self._overdue_logged:
            self.get_logger().error(f'{overdue}: check the link and the rig; the tailplane may '
                                    'not be at the safe deflection')
        self._overdue_logged = overdue

    def _supervise_reader(self) -> None:
        self._reader_failures += 1
        self._disarm_host('the rig reader stopped')
        if self._reader_failures > MAX_READER_RESTARTS:
            if not self._fatal:
                self._fatal = (f'the rig reader failed {self._reader_failures} times; the node '
                               'stays disarmed: restart it')
                self.get_logger().fatal(self._fatal)
            return
        self.get_logger().error(f'rig reader stopped (failure {self._reader_failures}); '
                                'restarting it, the rig stays disarmed until armed again')
        self._reader = self._start_reader()

    # ---- ROS side (executor) -----------------------------------------------------------------

    def _on_command(self, command: TailplaneCommand) -> None:
        if not self._configured:
            return
        stamp_ns = command.header.stamp.sec * 1_000_000_000 + command.header.stamp.nanosec
        with self._lock:
            # A zero stamp applies at once; any other is ROS time, scheduled in rig time.
            effective_at = 0.0
            if stamp_ns and self._published_stamps.ready:
                effective_at = self._published_stamps.rig_time(stamp_ns)
            outcome = self.guard.request(command.delta_e, self._rig_time,
                                         effective_at=effective_at,
                                         host_time=time.monotonic(), source=command.source)
        if not outcome.accepted:
            if self.guard.armed:
                self.get_logger().warning(
                    f'tailplane request from "{command.source}" {outcome.reason}',
                    throttle_duration_sec=1.0)
        elif outcome.value != command.delta_e:
            self.get_logger().warning(
                f'tailplane request {math.degrees(command.delta_e):.2f} deg from '
                f'"{command.source}" clamped to {math.degrees(outcome.value):.2f} deg',
                throttle_duration_sec=1.0)

    def _arm_refusal(self) -> str:
        if not self._active:
            return (f'refused: daq_node is {self._lifecycle_label()}, not active: activate it '
                    'first (lifecycle transition activate)')
        if self._fatal:
            return f'refused: {self._fatal}'
        if self._link_state != LinkState.STREAMING:
            return f'refused: the rig link is {self._link_state} ({self._last_error})'
        with self._lock:
            if self._identity_problem:
                return f'refused: {self._identity_problem}'
            return self.guard.arm_refusal()

    def _rig_shows_disarmed(self) -> bool:
        return self._link_state == LinkState.STREAMING and not self._rig_status & p.Status.ARMED

    async def _on_arm(self, request: SetBool.Request,
                      response: SetBool.Response) -> SetBool.Response:
        # A coroutine: waiting for the rig never blocks the executor (an e-stop stays live).
        if not self._configured:
            response.success = not request.data
            response.message = ('daq_node is unconfigured: no link, nothing is armed' if
                                not request.data else self._arm_refusal())
            return response
        if not request.data:
            self._disarm_host('disarm requested')
            self._write(self._encode(p.Disarm()))
            confirmed = await wait_until_async(self, self._rig_shows_disarmed, CONFIRM_TIMEOUT)
            response.success = confirmed
            response.message = 'disarmed' if confirmed else \
                'disarmed on the host; the rig has not confirmed yet (DISARM is resent)'
            return response
        refusal = self._arm_refusal()
        if refusal:
            response.success, response.message = False, refusal
            return response
        with self._lock:
            frame = self.link.encode(p.Arm())
            seq = int.from_bytes(frame[4:6], 'little')
            box: list[p.Message] = []
            self._replies[seq] = box
            self._arm_seq = seq
            self.guard.arm_pending = True
        self._write(frame)
        await wait_until_async(self, lambda: bool(box), REPLY_TIMEOUT)
        with self._lock:
            self._replies.pop(seq, None)
            if self._arm_seq == seq:
                # No answer: the rig may have armed and lost its ACK. The guard now asks it
                # to disarm until the samples say so.
                self._arm_seq = None
                self.guard.arm_pending = False
            armed, reason = self.guard.armed, self.guard.last_reason
        if armed:
            self.get_logger().info('armed: the tailplane follows commands')
            response.success, response.message = True, 'armed'
        elif box and isinstance(box[0], p.Nack):
            response.success, response.message = False, self.link.stats.last_nack
        elif box:
            response.success, response.message = False, f'refused: {reason}'
        else:
            self._write(self._encode(p.Disarm()))
            response.success = False
            response.message = 'the rig did not confirm ARM; it is told to disarm'
        return response

    def _on_estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._configured:
            response.success = False
            response.message = ('daq_node is unconfigured: it has no link to the rig; use the '
                                "rig's own emergency stop")
            return response
        with self._lock:
            self.guard.estop()
            self._arm_seq = None
            frame = self.link.encode(p.Estop())
        self._write(frame)
        self.get_logger().error('EMERGENCY STOP requested: disarmed, tailplane to safe')
        response.success = True
        response.message = ('emergency stop latched; ESTOP is resent until the rig confirms it; '
                            'clear it with rig/reset_estop')
        return response

    def _on_reset_estop(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        if not self._configured:
            response.success, response.message = False, 'daq_node is unconfigured: no link'
            return response
        with self._lock:
            message = self.guard.reset_estop()
            frame = self.link.encode(p.ResetEstop())
        self._write(frame)
        self.get_logger().warning(message)
        response.success, response.message = True, message
        return response

    def _send_heartbeat(self) -> None:
        if self._port is not None:
            self._write(self._encode(p.Heartbeat(int(time.monotonic() * 1e6) % (1 << 32))))

    def _link_counters(self) -> dict[str, int]:
        stats, refused = self.link.stats, self.guard.refused
        return {
            'samples': stats.samples, 'sequence_gaps_samples': stats.lost_samples,
            'duplicate_samples': stats.duplicates, 'reordered_samples': stats.reordered,
            'crc_errors': stats.crc_errors, 'bad_version': stats.bad_version,
            'unknown_type': stats.unknown_type, 'bad_length': stats.bad_length,
            'oversize': stats.oversize, 'resyncs': stats.resyncs,
            'discarded_bytes': stats.discarded_bytes, 'nacks': stats.nacks,
            'reconnects': stats.reconnects, 'rig_restarts': stats.rig_restarts,
            'rig_rx_frames_ok': stats.rig_rx_frames_ok,
            'rig_rx_crc_errors': stats.rig_rx_crc_errors,
            'write_timeouts': self._write_timeouts, 'reader_failures': self._reader_failures,
            'commands_refused_foreign': refused.foreign, 'commands_refused_stale': refused.stale,
            'commands_refused_disarmed': refused.disarmed,
            'commands_refused_non_finite': refused.non_finite,
        }

    def _lifecycle_label(self) -> str:
        return 'active' if self._active else 'inactive' if self._configured else 'unconfigured'

    def _publish_diagnostics(self) -> None:
        if not self._configured:
            report = StatusBuilder(f'{self.get_name()}: rig link', '')
            report.summary(OK, 'unconfigured: no rig config loaded, port closed')
            report.extend([('lifecycle', 'unconfigured'), ('port', self.param('port'))])
            self.diagnostics_pub.publish(report.array(self))
            return
        now = time.monotonic()
        elapsed, self._window_start = now - self._window_start, now
        window_samples, self._window_samples = self._window_samples, 0
        host_rate = window_samples / max(elapsed, 1e-9)
        latencies = np.array(self._latencies) * 1e3
        self._latencies.clear()
        report = StatusBuilder(f'{self.get_name()}: rig link', self.rig.name)
        with self._lock:
            flags, armed, reason = self.guard.flags, self.guard.armed, self.guard.last_reason
            owner = self.guard.owner
            overdue = self.guard.overdue(now)
            identity_problem = self._identity_problem
            counters = self._link_counters()
            rig_status = self.link.stats.rig_status
            clock = self.clock_map.status()
            report.summary(OK, f'{self._link_state}, {host_rate:.0f} Hz' if self._active
                           else f'inactive ({self._link_state}): samples not published')
            if window_samples:
                self._rate_monitor.check(report)
        self._counter_watch.check(report, counters)
        if flags & (GuardFlag.ESTOP | GuardFlag.LIMIT_THETA | GuardFlag.LIMIT_GAMMA):
            report.summary(WARN, f'{flags!r}')
        for error in (self._fatal, overdue,
                      identity_problem if identity_problem.startswith('the rig on this port')
                      else ''):
            if error:
                report.summary(ERROR, error)
        if self._link_state != LinkState.STREAMING:
            report.summary(ERROR, f'link {self._link_state}: {self._last_error}')
        elif window_samples == 0:
            report.summary(ERROR, 'no samples in the last report period')
        report.extend([
            ('lifecycle', self._lifecycle_label()),
            ('link_state', self._link_state), ('port', self.param('port')),
            ('sample_rate_hz', f'{host_rate:.1f}'), *counters.items(),
            ('armed', armed), ('owner', owner or ''), ('guard_flags', int(flags)),
            ('guard_reason', reason), ('unconfirmed', overdue),
            ('identity', identity_problem or 'matches rig_config'),
            ('rig_status', '' if rig_status is None else int(rig_status)),
            ('last_error', self._last_error or self.link.stats.last_nack),
            ('publish_latency_p50_ms', f'{np.percentile(latencies, 50):.3f}'
             if latencies.size else 'n/a'),
            ('publish_latency_p99_ms', f'{np.percentile(latencies, 99):.3f}'
             if latencies.size else 'n/a'),
            # The rig clock → ROS time mapping of header.stamp.
            ('clock_mapping', 'fitted' if clock.fitted else 'not yet fitted'),
            ('clock_rig_seconds_per_host_second', f'{1.0 / clock.slope:.6f}'),
            ('clock_drift_ppm', f'{clock.drift_ppm:.1f}'),
            ('clock_envelope_residual_ms', f'{clock.envelope_residual_ms:.3f}'),
            ('clock_arrival_minus_stamp_p50_ms', f'{clock.latency_p50_ms:.3f}'),
            ('clock_arrival_minus_stamp_max_ms', f'{clock.latency_max_ms:.3f}'),
            ('clock_resets', clock.resets),
        ])
        self.diagnostics_pub.publish(report.array(self))

    def close(self) -> None:
        """Stop the reader and the guard loop and leave the rig disarmed (idempotent)."""
        self._active = False
        if self._stop.is_set():
            return
        self._stop.set()
        self._disarm_host('node shutting down')
        if self._port is not None:
            self._write(self._encode(p.Disarm()))
        for thread in (self._guard_thread, self._reader):
            if thread is not None:
                thread.join(timeout=2.0)
        self._close_port('node shutting down')
        self._configured = False
        self._link_state = LinkState.UNCONFIGURED

    def destroy_node(self) -> None:
        # The threads outlive the node otherwise, still polling the port and the guard.
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(DaqNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
