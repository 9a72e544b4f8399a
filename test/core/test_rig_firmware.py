"""Emulated rig firmware and servo: command handling, safety on the rig side, servo shape."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.emulation.rig_physics import build_firmware
from psr_ros.core.emulation.servo import Servo, ServoDynamics
from psr_ros.core.rig import protocol as p
from psr_ros.core.rig.config import load_rig_config

CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'rigs'


def host(message: p.Message, seq: int = 0) -> p.Frame:
    return p.FrameDecoder().feed(p.encode_message(message, seq))[0]


def replies(frames: list[bytes]) -> list[p.Message]:
    decoder = p.FrameDecoder()
    return [p.decode_message(f) for f in decoder.feed(b''.join(frames))]


def samples(firmware, n: int) -> list[p.Sample]:
    out = replies([firmware.sample() for _ in range(n)])
    return [m for m in out if isinstance(m, p.Sample)]


@pytest.mark.parametrize('rig', ['hawk_1dof', 'm2370_2dof'])
def test_hello_arm_command(rig: str) -> None:
    config = load_rig_config(CONFIG / f'{rig}.yaml')
    firmware = build_firmware(config, seed=1)
    (ack,) = replies(firmware.handle(host(p.Hello())))
    assert isinstance(ack, p.HelloAck) and ack.rig_name == rig and ack.dof == config.dof
    (nack,) = replies(firmware.handle(host(p.Command(-0.1), 1)))
    assert isinstance(nack, p.Nack) and nack.code == p.NackCode.NOT_ARMED
    assert isinstance(replies(firmware.handle(host(p.Arm(), 2)))[0], p.Ack)
    target = config.servo.safe - math.radians(3)
    for _ in range(int(config.sample_rate_hz)):
        firmware.handle(host(p.Command(target)))
        last = samples(firmware, 1)[-1]
    assert last.status & p.Status.ARMED
    assert last.delta_e == pytest.approx(target, abs=math.radians(0.1))
    assert np.isfinite([last.theta, last.q, last.gamma, last.gamma_dot]).all()


def test_command_silence_disarms_and_safe() -> None:
    config = load_rig_config(CONFIG / 'hawk_1dof.yaml')
    firmware = build_firmware(config)
    firmware.handle(host(p.Arm()))
    firmware.handle(host(p.Command(math.radians(-10))))
    out = samples(firmware, 250)  # 2.5 s without a command
    assert out[40].status & p.Status.ARMED
    assert not out[60].status & p.Status.ARMED and out[60].status & p.Status.WATCHDOG
    assert out[-1].delta_e == pytest.approx(config.servo.safe, abs=1e-3)


def test_heartbeats_do_not_keep_the_rig_armed() -> None:
    firmware = build_firmware(load_rig_config(CONFIG / 'hawk_1dof.yaml'))
    firmware.handle(host(p.Arm()))
    firmware.handle(host(p.Command(math.radians(-10))))
    for _ in range(100):   # 1 s of heartbeats at 100 Hz, no command
        firmware.handle(host(p.Heartbeat(0)))
        last = samples(firmware, 1)[-1]
    assert not last.status & p.Status.ARMED


def test_hello_disarms() -> None:
    firmware = build_firmware(load_rig_config(CONFIG / 'hawk_1dof.yaml'))
    firmware.handle(host(p.Arm()))
    assert samples(firmware, 1)[0].status & p.Status.ARMED
    (hello_ack,) = replies(firmware.handle(host(p.Hello(), 1)))
    assert isinstance(hello_ack, p.HelloAck)
    assert not samples(firmware, 1)[0].status & p.Status.ARMED


def test_hello_of_another_version_is_refused() -> None:
    firmware = build_firmware(load_rig_config(CONFIG / 'hawk_1dof.yaml'))
    (nack,) = replies(firmware.handle(host(p.Hello(p.PROTOCOL_VERSION + 1))))
    assert isinstance(nack, p.Nack) and nack.code == p.NackCode.UNSUPPORTED_VERSION


def test_estop_is_cleared_only_by_reset_and_reset_leaves_disarmed() -> None:
    firmware = build_firmware(load_rig_config(CONFIG / 'hawk_1dof.yaml'))
    firmware.handle(host(p.Arm()))
    firmware.handle(host(p.Estop(), 1))
    (nack,) = replies(firmware.handle(host(p.Arm(), 2)))
    assert isinstance(nack, p.Nack) and nack.code == p.NackCode.ESTOP_LATCHED
    assert samples(firmware, 1)[0].status & p.Status.ESTOP
    (ack,) = replies(firmware.handle(host(p.ResetEstop(), 3)))
    assert isinstance(ack, p.Ack) and ack.acked_type == p.FrameType.RESET_ESTOP
    status = samples(firmware, 1)[0].status
    assert not status & (p.Status.ESTOP | p.Status.ARMED)
    assert isinstance(replies(firmware.handle(host(p.Arm(), 4)))[0], p.Ack)


def test_estop_latches_commands_rejected() -> None:
    firmware = build_firmware(load_rig_config(CONFIG / 'hawk_1dof.yaml'))
    firmware.handle(host(p.Arm()))
    firmware.handle(host(p.Estop()))
    (nack,) = replies(firmware.handle(host(p.Command(-0.2))))
    assert nack.code == p.NackCode.ESTOP_LATCHED
    assert samples(firmware, 1)[0].status & p.Status.ESTOP


def test_servo_rate_limit_delay_and_overshoot() -> None:
    dynamics = ServoDynamics(delay=0.05, rate_limit=3.0, minimum=-0.4, maximum=0.4,
                             natural_frequency=50.0, damping=0.4)
    servo = Servo(dynamics, dt=0.001)
    positions, effective = [], []
    for _ in range(1000):
        positions.append(servo.step(0.1745))
        effective.append(servo.effective)
    positions, effective = np.array(positions), np.array(effective)
    assert np.max(np.abs(np.diff(positions))) <= 3.0 * 0.001 + 1e-12
    overshoot = positions.max() - 0.1745
    assert 0.0 < overshoot < 0.1745 * 0.3
    # The flow holds over each step the deflection measured 50 steps before its start.
    np.testing.assert_array_equal(effective[51:], positions[:-51])
    assert positions[-1] == pytest.approx(0.1745, abs=1e-4)


def test_servo_delay_is_exact_on_a_ramp() -> None:
    # A rate-limited ramp, positions measured at the end of each step: over the step ending
    # at t the plant must hold the sample measured at the step's start, `delay` earlier, as
    # the identification holds each sample, so that the delay it finds is the configured one.
    dt, delay, rate = 0.001, 0.05, 3.0
    dynamics = ServoDynamics(delay=delay, rate_limit=rate, minimum=-1.0, maximum=1.0,
                             natural_frequency=math.inf, damping=1.0)
    servo = Servo(dynamics, dt=dt)
    effective = []
    for _ in range(200):
        servo.step(1.0)
        effective.append(servo.effective)
    t_end = dt * np.arange(1, 201)
    seen = rate * np.maximum(0.0, t_end - dt - delay)
    ramping = t_end > delay + dt
    np.testing.assert_allclose(np.array(effective)[ramping], seen[ramping], atol=1e-12)


def test_servo_from_config_overshoot() -> None:
    config = load_rig_config(CONFIG / 'm2370_2dof.yaml')
    dynamics = ServoDynamics.from_config(config.servo)
    servo = Servo(dynamics, dt=0.001)
    # A step small enough for the rate limit not to bind shows the configured overshoot ratio.
    peak = max(servo.step(math.radians(1)) for _ in range(2000))
    assert peak - math.radians(1) == pytest.approx(config.servo.overshoot / 10, rel=0.05)
