"""TailplaneGuard: clamping, rate limit, arming, watchdog, e-stop and gimbal stops."""

from __future__ import annotations

import math

import pytest

from psr_ros.core.tailplane_guard import GuardFlag, ServoEnvelope, TailplaneGuard

ENVELOPE = ServoEnvelope(minimum=-0.5, maximum=0.2, rate_limit=1.0, safe=0.0,
                         watchdog_timeout=0.5, theta_limit=0.7, gamma_limit=0.6)


def armed_guard(now: float = 0.0) -> TailplaneGuard:
    guard = TailplaneGuard(ENVELOPE)
    assert guard.arm(now) == (True, 'armed')
    return guard


def test_does_not_move_while_disarmed() -> None:
    guard = TailplaneGuard(ENVELOPE)
    guard.request(-0.3, 0.0)
    for step in range(100):
        guard.update(step * 0.01)
    assert guard.setpoint == 0.0


def test_rate_limit_and_clamp() -> None:
    guard = armed_guard()
    guard.request(-0.3, 0.0)
    assert guard.update(0.0) == 0.0
    assert guard.update(0.1) == pytest.approx(-0.1)
    guard.request(-0.3, 0.1)
    assert guard.update(0.2) == pytest.approx(-0.2)
    assert guard.request(-2.0, 0.2) == -0.5
    assert GuardFlag.CLAMPED in guard.flags
    for step in range(3, 20):
        guard.request(-2.0, step * 0.1)
        guard.update(step * 0.1)
    assert guard.setpoint == pytest.approx(-0.5)
    guard.request(-0.1, 2.0)
    assert GuardFlag.CLAMPED not in guard.flags


def test_watchdog_returns_to_safe() -> None:
    guard = armed_guard()
    guard.request(-0.2, 0.0)
    for step in range(1, 40):
        guard.update(step * 0.01)
    assert guard.setpoint == pytest.approx(-0.2)
    for step in range(40, 200):
        guard.update(step * 0.01)
    assert GuardFlag.WATCHDOG in guard.flags
    assert guard.setpoint == pytest.approx(0.0)
    guard.request(-0.1, 2.0)
    assert GuardFlag.WATCHDOG not in guard.flags


def test_estop_latches_until_armed() -> None:
    guard = armed_guard()
    guard.estop()
    assert not guard.armed and GuardFlag.ESTOP in guard.flags
    assert guard.target(0.1) == ENVELOPE.safe
    assert guard.arm(0.2)[0]
    assert GuardFlag.ESTOP not in guard.flags


def test_gimbal_limit_disarms_and_blocks_arming() -> None:
    guard = armed_guard()
    assert guard.check_limits(0.69, 0.0) == GuardFlag(0)
    assert guard.armed
    assert guard.check_limits(-0.71, 0.0) == GuardFlag.LIMIT_THETA
    assert not guard.armed
    ok, reason = guard.arm(1.0)
    assert not ok and 'gimbal' in reason
    guard.check_limits(0.1, 0.65)
    assert GuardFlag.LIMIT_GAMMA in guard.flags and GuardFlag.LIMIT_THETA not in guard.flags
    guard.check_limits(0.1, 0.1)
    assert guard.arm(2.0)[0]


def test_arming_holds_position_and_ignores_non_finite() -> None:
    guard = TailplaneGuard(ENVELOPE, initial=-0.1)
    guard.arm(0.0)
    assert guard.target(0.1) == pytest.approx(-0.1)
    guard.request(math.nan, 0.1)
    assert guard.target(0.2) == pytest.approx(-0.1)


@pytest.mark.parametrize('kwargs', [dict(minimum=0.1, maximum=0.0), dict(safe=0.9),
                                    dict(rate_limit=0.0)])
def test_envelope_validation(kwargs: dict) -> None:
    values = dict(minimum=-0.5, maximum=0.2, rate_limit=1.0, safe=0.0, watchdog_timeout=0.5)
    with pytest.raises(ValueError):
        ServoEnvelope(**{**values, **kwargs})


def test_scheduled_requests_apply_on_their_rig_time() -> None:
    guard = armed_guard()
    guard.request(-0.1, 0.0)
    # A burst of requests arriving together, each for its own instant ahead.
    for k in range(10):
        guard.request(-0.2 if 3 <= k < 6 else -0.1, 0.0, effective_at=0.1 + 0.01 * k)
    targets = [guard.target(0.1 + 0.01 * k) for k in range(10)]
    assert targets == pytest.approx([-0.1] * 3 + [-0.2] * 3 + [-0.1] * 4)


def test_far_future_stamp_applies_at_once() -> None:
    guard = armed_guard()
    guard.request(-0.3, 5.0, effective_at=1.7e9)   # a wall-clock stamp, not rig time
    assert guard.target(5.0) == pytest.approx(-0.3)


def test_late_stamped_request_does_not_undo_a_later_one() -> None:
    guard = armed_guard()
    guard.request(-0.2, 0.0, effective_at=0.5)     # an edge sent well ahead
    assert guard.target(0.5) == pytest.approx(-0.2)
    guard.request(-0.1, 0.55, effective_at=0.45)   # a keep-alive for before the edge, late
    assert guard.target(0.56) == pytest.approx(-0.2)
    guard.request(-0.05, 0.6)                      # an unstamped request always applies
    assert guard.target(0.6) == pytest.approx(-0.05)
