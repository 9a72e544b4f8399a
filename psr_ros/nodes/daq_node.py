"""DAQ/servo driver node: the rig's serial link on one side, ROS topics on the other.

A reader thread owns the port (any pyserial URL: a device, the emulator's pty link, or
`socket://host:port`), decodes frames, and publishes every sample as it arrives, so executor
load never delays or drops samples. It reconnects with backoff when the link drops. Every
tailplane request passes the TailplaneGuard (travel, rate, arming, watchdog, e-stop, gimbal
stops), which runs on rig time from the samples; the rig's firmware enforces its side too.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Any

import numpy as np
import serial
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from psr_interfaces.msg import RigSample, TailplaneCommand
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from psr_ros.core import protocol as p
from psr_ros.core.rig_config import RigConfig, load_rig_config
from psr_ros.core.rig_link import LinkSample, RigLink
from psr_ros.core.tailplane_guard import GuardFlag, ServoEnvelope, TailplaneGuard
from psr_ros.nodes.common import (
    DIAGNOSTICS,
    MIRROR_QOS,
    RIG_ARM,
    RIG_ESTOP,
    RIG_JOINT_STATES,
    RIG_SAMPLE,
    SAMPLE_QOS,
    TAILPLANE_COMMAND,
    ParameterizedNode,
    ParameterSpec,
    run_node,
)
from psr_ros.paths import config_directory

READ_TIMEOUT = 0.02      # s; bounds how long the reader blocks before checking for shutdown
REPLY_TIMEOUT = 1.0      # s to wait for the rig's ACK/NACK of arm/disarm/e-stop
LATENCY_WINDOW = 20000   # publish latencies kept for the diagnostics percentiles
COMMAND_QUANTUM = 1e-5   # rad; a setpoint change below this waits for the keep-alive
COMMAND_KEEPALIVE = 0.02  # rig s between COMMAND frames when the setpoint holds still


def _stamp(seconds: float) -> Time:
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def _check_rig_config(path: str) -> str | None:
    try:
        load_rig_config(path)
    except (ValueError, OSError) as error:
        return str(error)
    return None


class DaqNode(ParameterizedNode):
    """The rig driver. See the module docstring and the README for topics and parameters."""

    PARAMETERS = (
        ParameterSpec('port', '/dev/ttyACM0',
                      'pyserial URL of the rig: device path, emulator pty link, or '
                      'socket://host:port'),
        ParameterSpec('baudrate', 921600, 'serial baud rate (ignored by pty and socket links)',
                      minimum=1200),
        ParameterSpec('rig_config', str(config_directory() / 'rigs' / 'hawk_1dof.yaml'),
                      'rig YAML: servo envelope, gimbal limits, sample rate',
                      read_only=True, check=_check_rig_config),
        ParameterSpec('frame_id', 'psr_rig', 'frame_id of every RigSample header'),
        ParameterSpec('watchdog_timeout', 0.5,
                      'seconds (host clock) without a tailplane command before the tailplane '
                      'returns to the safe deflection', minimum=0.01, maximum=10.0),
        ParameterSpec('heartbeat_period', 0.25, 'wall seconds between host heartbeats',
                      minimum=0.01, maximum=0.9),
        ParameterSpec('reconnect_min', 0.2, 'first reconnect delay, s', minimum=0.01),
        ParameterSpec('reconnect_max', 5.0, 'longest reconnect delay, s', minimum=0.1),
        ParameterSpec('stale_timeout', 0.5, 'wall seconds without samples before the link '
                      'counts as stale and is reopened', minimum=0.05),
        ParameterSpec('publish_joint_states', True, 'mirror θ, γ, δe as sensor_msgs/JointState'),
        ParameterSpec('joint_states_max_rate', 100.0, 'mirror rate cap, Hz', minimum=1.0),
        ParameterSpec('publish_clock', False, 'publish rig time on /clock (for use_sim_time)'),
        ParameterSpec('diagnostics_period', 1.0, 'wall seconds between /diagnostics reports',
                      minimum=0.1),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('daq_node', **kwargs)
        self.rig: RigConfig = load_rig_config(self.param('rig_config'))
        servo = self.rig.servo
        self.guard = TailplaneGuard(ServoEnvelope(
            minimum=servo.min, maximum=servo.max, rate_limit=servo.rate_limit, safe=servo.safe,
            watchdog_timeout=self.param('watchdog_timeout'), theta_limit=self.rig.limits.theta,
            gamma_limit=self.rig.limits.gamma if self.rig.dof == 2 else math.inf))
        self.link = RigLink()
        self._lock = threading.Lock()          # guard, link encoder, pending replies
        self._port: serial.SerialBase | None = None
        self._write_lock = threading.Lock()
        self._replies: dict[int, tuple[threading.Event, list[p.Message]]] = {}
        self._rig_time = 0.0
        self._sent_setpoint = math.nan
        self._sent_time = -math.inf
        self._write_timeouts = 0
        self._last_sample_wall = 0.0
        self._link_state = 'connecting'
        self._last_error = ''
        self._stop = threading.Event()
        self._latencies: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self._window_samples = 0
        self._window_start = time.monotonic()
        self._mirror_interval = 1.0 / self.param('joint_states_max_rate')
        self._last_mirror_time = -math.inf

        self.sample_pub = self.create_publisher(RigSample, RIG_SAMPLE, SAMPLE_QOS)
        self.joint_pub = self.create_publisher(JointState, RIG_JOINT_STATES, MIRROR_QOS)
        self.clock_pub = self.create_publisher(Clock, '/clock', MIRROR_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        # Deep queue: a sender scheduling ahead may deliver a burst of requests at once.
        self.create_subscription(TailplaneCommand, TAILPLANE_COMMAND, self._on_command,
                                 SAMPLE_QOS)
        self.create_service(SetBool, RIG_ARM, self._on_arm)
        self.create_service(Trigger, RIG_ESTOP, self._on_estop)
        self.create_timer(self.param('heartbeat_period'), self._send_heartbeat)
        self.create_timer(self.param('diagnostics_period'), self._publish_diagnostics)
        self._reader = threading.Thread(target=self._read_loop, name='rig-reader', daemon=True)
        self._reader.start()
        self.get_logger().info(
            f'rig {self.rig.name} ({self.rig.dof}-DOF, {self.rig.sample_rate_hz:g} Hz) on '
            f'{self.param("port")}; servo envelope [{math.degrees(servo.min):.1f}, '
            f'{math.degrees(servo.max):.1f}] deg, {math.degrees(servo.rate_limit):.0f} deg/s')

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if 'watchdog_timeout' in changed:
            with self._lock:
                envelope = self.guard.envelope
                self.guard.envelope = ServoEnvelope(**{**vars(envelope),
                                                       'watchdog_timeout':
                                                       changed['watchdog_timeout']})
        if 'joint_states_max_rate' in changed:
            self._mirror_interval = 1.0 / changed['joint_states_max_rate']
        if 'port' in changed:
            self._close_port('port changed')

    # ---- serial side (reader thread) ---------------------------------------------------------

    def _read_loop(self) -> None:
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
                data = port.read(max(1, port.in_waiting))
                arrival = time.perf_counter()
            except (serial.SerialException, OSError, TypeError, AttributeError) as error:
                # TypeError/AttributeError: pyserial raising from a port closed under it.
                self._close_port(f'link lost: {error}')
                continue
            if data:
                self._handle_bytes(data, arrival)
            elif (self._link_state == 'streaming'
                  and time.monotonic() - self._last_sample_wall > self.param('stale_timeout')):
                self._close_port('no samples for '
                                 f'{self.param("stale_timeout"):g} s; reopening the port')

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
            self._link_state = 'disconnected'
            return False
        with self._lock:
            self.link.reset_stream()
        self._port = port
        self._link_state = 'connected'
        self._last_sample_wall = time.monotonic()
        self.get_logger().info(f'opened {url}; asking the rig to identify itself')
        self._write(self._encode(p.Hello()))
        return True

    def _close_port(self, reason: str) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
            self.get_logger().warning(reason)
            self._last_error = reason
        self._link_state = 'disconnected'

    def _encode(self, message: p.Message) -> bytes:
        with self._lock:
            return self.link.encode(message)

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
        except (serial.SerialException, OSError) as error:
            self._close_port(f'write failed: {error}')
            return False

    def _handle_bytes(self, data: bytes, arrival: float) -> None:
        with self._lock:
            events = self.link.receive(data)
        for event in events:
            if isinstance(event, LinkSample):
                self._publish_sample(event, arrival)
            else:
                self._handle_reply(event)

    def _handle_reply(self, message: p.Message) -> None:
        if isinstance(message, p.HelloAck):
            self.get_logger().info(
                f'rig says: {message.rig_name}, {message.dof}-DOF, {message.sample_rate:g} Hz, '
                f'firmware {message.firmware}, protocol {message.protocol_version}')
            if message.dof != self.rig.dof or message.rig_name != self.rig.name:
                self.get_logger().error(
                    f'rig identifies as {message.rig_name} ({message.dof}-DOF) but rig_config '
                    f'is {self.rig.name} ({self.rig.dof}-DOF): check the port and rig_config')
        elif isinstance(message, (p.Ack, p.Nack)):
            with self._lock:
                waiter = self._replies.pop(message.acked_seq, None)
            if waiter is not None:
                waiter[1].append(message)
                waiter[0].set()
            if isinstance(message, p.Nack):
                self.get_logger().warning(self.link.stats.last_nack,
                                          throttle_duration_sec=1.0)

    def _publish_sample(self, linked: LinkSample, arrival: float) -> None:
        sample = linked.sample
        self._last_sample_wall = time.monotonic()
        self._link_state = 'streaming'
        with self._lock:
            self._rig_time = linked.rig_time
            rig_status = p.Status(sample.status)
            if self.guard.armed and not rig_status & p.Status.ARMED:
                self.guard.disarm('the rig disarmed itself '
                                  f'(status {rig_status!r}); arm again when safe')
                self.get_logger().warning(self.guard.last_reason)
            hits = self.guard.check_limits(sample.theta, sample.gamma)
            setpoint = self.guard.update(linked.rig_time, host_time=time.monotonic())
            command = None
            # Send on a real change or as a keep-alive, not on every sample: at 1 kHz and
            # faster-than-real-time rigs a frame per sample would only fill the link.
            if self.guard.armed and (
                    not abs(setpoint - self._sent_setpoint) < COMMAND_QUANTUM
                    or linked.rig_time - self._sent_time >= COMMAND_KEEPALIVE):
                command = self.link.encode(p.Command(setpoint))
                self._sent_setpoint, self._sent_time = setpoint, linked.rig_time
            host_flags = int(self.guard.flags & (GuardFlag.WATCHDOG | GuardFlag.CLAMPED))
        if hits:
            self._write(self._encode(p.Disarm()))
            self.get_logger().error(f'gimbal limit {hits!r} at θ = '
                                    f'{math.degrees(sample.theta):.1f} deg: disarmed')
        if command is not None:
            self._write(command)
        msg = RigSample()
        msg.header.stamp = _stamp(linked.rig_time)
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
        self.sample_pub.publish(msg)
        self._latencies.append(time.perf_counter() - arrival)
        self._window_samples += 1
        if self.param('publish_joint_states') and \
                linked.rig_time - self._last_mirror_time >= self._mirror_interval:
            self._last_mirror_time = linked.rig_time
            joints = JointState(header=msg.header, name=['theta', 'gamma', 'delta_e'],
                                position=[sample.theta, sample.gamma, sample.delta_e],
                                velocity=[sample.q, sample.gamma_dot, 0.0])
            self.joint_pub.publish(joints)
        if self.param('publish_clock'):
            self.clock_pub.publish(Clock(clock=msg.header.stamp))

    # ---- ROS side (executor) -----------------------------------------------------------------

    def _on_command(self, command: TailplaneCommand) -> None:
        stamp = command.header.stamp.sec + command.header.stamp.nanosec * 1e-9
        with self._lock:
            clamped = self.guard.request(command.delta_e, self._rig_time, effective_at=stamp,
                                         host_time=time.monotonic())
        if clamped != command.delta_e:
            self.get_logger().warning(
                f'tailplane request {math.degrees(command.delta_e):.2f} deg from '
                f'"{command.source}" clamped to {math.degrees(clamped):.2f} deg',
                throttle_duration_sec=1.0)

    def _request_reply(self, message: p.Message) -> p.Message | None:
        """Send a frame and wait (off the reader thread) for the rig's ACK or NACK."""
        event, box = threading.Event(), []
        with self._lock:
            frame = self.link.encode(message)
            seq = int.from_bytes(frame[4:6], 'little')
            self._replies[seq] = (event, box)
        if not self._write(frame) or not event.wait(REPLY_TIMEOUT):
            with self._lock:
                self._replies.pop(seq, None)
            return None
        return box[0]

    def _on_arm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        if not request.data:
            with self._lock:
                self.guard.disarm('disarm requested')
            reply = self._request_reply(p.Disarm())
            response.success = isinstance(reply, p.Ack)
            response.message = 'disarmed' if response.success else \
                'disarmed on the host; the rig did not confirm (link down?)'
            return response
        refusal = self.guard.arm_refusal()
        if refusal:
            response.success, response.message = False, refusal
            return response
        reply = self._request_reply(p.Arm())
        if isinstance(reply, p.Ack):
            # Armed on the host only once the rig is: samples sent before its ACK still say
            # disarmed and must not read as the rig disarming itself.
            with self._lock:
                ok, reason = self.guard.arm(self._rig_time, host_time=time.monotonic())
            response.success, response.message = ok, reason
            if ok:
                self.get_logger().info('armed: the tailplane follows commands')
            else:
                self._request_reply(p.Disarm())
        else:
            response.success = False
            response.message = (self.link.stats.last_nack if isinstance(reply, p.Nack)
                                else 'the rig did not answer the ARM frame; is it connected?')
        return response

    def _on_estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self.guard.estop()
        self.get_logger().error('EMERGENCY STOP requested: disarmed, tailplane to safe')
        reply = self._request_reply(p.Estop())
        response.success = isinstance(reply, p.Ack)
        response.message = 'emergency stop latched; arm again to clear' if response.success \
            else 'e-stop latched on the host; the rig did not confirm it (link down?)'
        return response

    def _send_heartbeat(self) -> None:
        if self._port is not None:
            self._write(self._encode(p.Heartbeat(int(time.monotonic() * 1e6) % (1 << 32))))

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        elapsed, self._window_start = now - self._window_start, now
        rate, self._window_samples = self._window_samples / max(elapsed, 1e-9), 0
        latencies = np.array(self._latencies) * 1e3
        self._latencies.clear()
        stats = self.link.stats
        with self._lock:
            flags, armed, reason = self.guard.flags, self.guard.armed, self.guard.last_reason
        level = DiagnosticStatus.OK
        message = f'{self._link_state}, {rate:.0f} Hz'
        if self._link_state != 'streaming':
            level, message = DiagnosticStatus.ERROR, f'link {self._link_state}: {self._last_error}'
        elif flags & (GuardFlag.ESTOP | GuardFlag.LIMIT_THETA | GuardFlag.LIMIT_GAMMA):
            level = DiagnosticStatus.WARN
            message += f', {flags!r}'
        values = {
            'link_state': self._link_state, 'port': self.param('port'),
            'sample_rate_hz': f'{rate:.1f}', 'samples': stats.samples,
            'sequence_gaps_samples': stats.lost_samples, 'crc_errors': stats.crc_errors,
            'resyncs': stats.resyncs, 'discarded_bytes': stats.discarded_bytes,
            'nacks': stats.nacks, 'reconnects': stats.reconnects,
            'write_timeouts': self._write_timeouts,
            'rig_restarts': stats.rig_restarts, 'armed': armed, 'guard_flags': int(flags),
            'guard_reason': reason, 'last_error': self._last_error or stats.last_nack,
            'publish_latency_p50_ms': f'{np.percentile(latencies, 50):.3f}'
            if latencies.size else 'n/a',
            'publish_latency_p99_ms': f'{np.percentile(latencies, 99):.3f}'
            if latencies.size else 'n/a',
        }
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: rig link',
                                  hardware_id=self.rig.name, message=message,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in
                                          values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(array)

    def close(self) -> None:
        """Stop the reader and leave the rig disarmed."""
        self._stop.set()
        if self._port is not None:
            self._write(self._encode(p.Disarm()))
        self._reader.join(timeout=2.0)
        self._close_port('node shutting down')


def main(args: list[str] | None = None) -> int:
    return run_node(DaqNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
