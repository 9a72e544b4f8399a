"""The rig microcontroller, emulated: sampling, command handling and servo drive.

`RigFirmware` is transport-free and clock-free: the emulator process feeds it host frames and
asks it for one sample per period, so everything here is deterministic and testable. It
enforces the rig side of the safety design (docs/safety.md; the host's guard is the other
side): commands only while armed; DISARM, ESTOP, HELLO (a new host session), a gimbal stop and
COMMAND silence all disarm and send the tailplane to the safe deflection; the emergency stop
is a latch that only RESET_ESTOP clears, and ARM is refused while it or a gimbal stop is
latched. Only COMMAND frames feed the watchdog: a host whose sample path is dead stops
commanding, so heartbeats from a live executor cannot keep a rig armed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from psr_ros.core.emulation.servo import Servo, ServoDynamics
from psr_ros.core.rig import protocol as p

FIRMWARE_VERSION = 'psr-emulator 1.0'


class RigPlant(Protocol):
    """The physics a firmware drives: one step per sample period, then measurement."""

    dof: int

    def initial_state(self, delta_e: float) -> np.ndarray:
        """A state at rest at the trim for `delta_e`."""

    def advance(self, state: np.ndarray, delta_e: float, dt: float) -> np.ndarray:
        """Integrate one period with the aerodynamically effective deflection `delta_e`, rad."""

    def measure(self, state: np.ndarray) -> tuple[float, float, float, float, float]:
        """Sensor readings (θ, q, γ, γ̇, airspeed) of a state, with noise and quantisation."""


@dataclass(frozen=True)
class FirmwareSettings:
    """What the firmware needs of the rig configuration.

    Attributes:
        rig_name: Name reported in HELLO_ACK.
        sample_rate: Sampling rate, Hz.
        servo: Servo dynamics and travel.
        safe_delta_e: Deflection on disarm, rad.
        theta_limit: Pitch gimbal stop, rad.
        gamma_limit: Heave gimbal stop, rad.
        command_timeout: Rig seconds without a COMMAND frame before an armed rig disarms
            itself (0.5 s on a real rig; the emulator scales it with its time scale, because
            the host's commands keep wall time).
    """

    rig_name: str
    sample_rate: float
    servo: ServoDynamics
    safe_delta_e: float
    theta_limit: float
    gamma_limit: float
    command_timeout: float = 0.5


class RigFirmware:
    """Emulated rig microcontroller.

    Args:
        settings: Rig settings.
        plant: Physics to drive.
    """

    def __init__(self, settings: FirmwareSettings, plant: RigPlant) -> None:
        self.settings = settings
        self.plant = plant
        self.dt = 1.0 / settings.sample_rate
        self.servo = Servo(settings.servo, self.dt, initial=settings.safe_delta_e)
        self.state = plant.initial_state(settings.safe_delta_e)
        self.status = p.Status(0)
        self.command = settings.safe_delta_e
        self.sample_seq = 0
        self.frame_seq = 0
        self.rig_time = 0.0
        self.last_command_time = -math.inf
        self.rx_frames_ok = 0
        self.rx_crc_errors = 0

    def _frame(self, message: p.Message) -> bytes:
        frame = p.encode_message(message, self.frame_seq)
        self.frame_seq = (self.frame_seq + 1) % p.SEQ_MODULO
        return frame

    def _disarm(self) -> None:
        self.status &= ~p.Status.ARMED
        self.command = self.settings.safe_delta_e

    def handle(self, frame: p.Frame) -> list[bytes]:
        """React to one host frame; returns the encoded reply frames."""
        self.rx_frames_ok += 1
        try:
            message = p.decode_message(frame)
        except p.ProtocolError:
            return [self._frame(p.Nack(frame.frame_type, frame.seq, p.NackCode.BAD_VALUE))]

        def nack(code: p.NackCode) -> list[bytes]:
            return [self._frame(p.Nack(frame.frame_type, frame.seq, code))]

        ack = [self._frame(p.Ack(frame.frame_type, frame.seq))]
        if isinstance(message, p.Hello):
            # A HELLO starts a host session: whatever the previous host armed is void.
            self._disarm()
            if message.protocol_version != p.PROTOCOL_VERSION:
                return nack(p.NackCode.UNSUPPORTED_VERSION)
            return [self._frame(p.HelloAck(p.PROTOCOL_VERSION, self.plant.dof,
                                           self.settings.sample_rate, self.settings.rig_name,
                                           FIRMWARE_VERSION))]
        if isinstance(message, p.Heartbeat):
            return [self._frame(p.Heartbeat(int(self.rig_time * 1e6) % (1 << 32)))]
        if isinstance(message, p.Arm):
            if self.status & p.Status.ESTOP:
                return nack(p.NackCode.ESTOP_LATCHED)
            if self.status & (p.Status.LIMIT_THETA | p.Status.LIMIT_GAMMA):
                return nack(p.NackCode.LIMIT_LATCHED)
            self.status = (self.status | p.Status.ARMED) & ~p.Status.WATCHDOG
            self.command = self.servo.position
            # The first COMMAND is due within the timeout of the ARM, not of an older one.
            self.last_command_time = self.rig_time
            return ack
        if isinstance(message, p.Disarm):
            self._disarm()
            return ack
        if isinstance(message, p.Estop):
            self._disarm()
            self.status |= p.Status.ESTOP
            return ack
        if isinstance(message, p.ResetEstop):
            self._disarm()
            self.status &= ~p.Status.ESTOP
            return ack
        if isinstance(message, p.Command):
            if self.status & p.Status.ESTOP:
                return nack(p.NackCode.ESTOP_LATCHED)
            if not self.status & p.Status.ARMED:
                return nack(p.NackCode.NOT_ARMED)
            if not math.isfinite(message.delta_e_cmd):
                return nack(p.NackCode.BAD_VALUE)
            self.last_command_time = self.rig_time
            servo = self.settings.servo
            clamped = min(max(message.delta_e_cmd, servo.minimum), servo.maximum)
            self.status = (self.status | p.Status.CLAMPED if clamped != message.delta_e_cmd
                           else self.status & ~p.Status.CLAMPED)
            self.command = clamped
            return []  # commands stream at the sample rate; an ACK each would double the traffic
        return nack(p.NackCode.UNKNOWN_TYPE)

    def host_lost(self) -> None:
        """The host closed the link (a USB or TCP link can tell; a bare UART cannot)."""
        self._disarm()

    def crc_error(self) -> None:
        """Count a host frame that the decoder rejected."""
        self.rx_crc_errors += 1

    def sample(self) -> bytes:
        """Advance one sample period and return the encoded SAMPLE frame."""
        if (self.status & p.Status.ARMED
                and self.rig_time - self.last_command_time > self.settings.command_timeout):
            self._disarm()
            self.status |= p.Status.WATCHDOG
        delta_e = self.servo.step(self.command)
        self.state = self.plant.advance(self.state, self.servo.effective, self.dt)
        self.rig_time += self.dt
        theta, q, gamma, gamma_dot, airspeed = self.plant.measure(self.state)
        limits = p.Status(0)
        if abs(theta) >= self.settings.theta_limit:
            limits |= p.Status.LIMIT_THETA
        if abs(gamma) >= self.settings.gamma_limit:
            limits |= p.Status.LIMIT_GAMMA
        if limits and self.status & p.Status.ARMED:
            self._disarm()
        # Limit bits latch until the model is back inside and the host re-arms.
        if limits:
            self.status |= limits
        elif not self.status & p.Status.ARMED:
            self.status &= ~(p.Status.LIMIT_THETA | p.Status.LIMIT_GAMMA)
        sample = p.Sample(
            rig_time_us=int(round(self.rig_time * 1e6)) % (1 << 32),
            sample_seq=self.sample_seq % (1 << 32), theta=theta, q=q, gamma=gamma,
            gamma_dot=gamma_dot, delta_e=delta_e, delta_e_cmd=self.command,
            airspeed=airspeed, status=int(self.status))
        self.sample_seq += 1
        return self._frame(sample)

    def status_report(self) -> bytes:
        """The 1 Hz STATUS frame."""
        return self._frame(p.StatusReport(int(self.status), self.rx_frames_ok % (1 << 32),
                                          self.rx_crc_errors % (1 << 32)))
