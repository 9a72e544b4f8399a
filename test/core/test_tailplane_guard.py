"""TailplaneGuard: clamping, rate limit, arming, watchdog, e-stop and gimbal stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psr_ros.core.rig.guard import GuardFlag, RigOrder, ServoEnvelope, TailplaneGuard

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
    assert guard.request(-2.0, 0.2).value == -0.5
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


def test_estop_latches_until_reset_and_reset_leaves_disarmed() -> None:
    guard = armed_guard()
    guard.estop()
    assert not guard.armed and GuardFlag.ESTOP in guard.flags
    assert guard.target(0.1) == ENVELOPE.safe
    ok, reason = guard.arm(0.2)
    assert not ok and 'reset_estop' in reason and GuardFlag.ESTOP in guard.flags
    assert 'cleared' in guard.reset_estop()
    assert not guard.armed and GuardFlag.ESTOP not in guard.flags
    assert guard.arm(0.3)[0]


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


def test_repeated_copies_of_scheduled_edges_change_nothing() -> None:
    """The impulse client repeats its edges with every keep-alive until they are due."""
    once, repeated = armed_guard(), armed_guard()
    for guard in (once, repeated):
        guard.request(-0.1, 0.0)
    edges = [(0.5, -0.2), (0.7, -0.1)]
    for guard in (once, repeated):
        for at, value in edges:
            guard.request(value, 0.0, effective_at=at)

    def impulse(t: float) -> float:
        return -0.2 if 0.5 <= t < 0.7 else -0.1

    for k in range(1, 20):   # keep-alives every 50 ms; one guard also gets the edges again
        now = 0.05 * k
        for guard in (once, repeated):
            guard.request(impulse(now + 0.25), now, effective_at=now + 0.25)
        for at, value in edges:
            if now < at:
                repeated.request(value, now, effective_at=at)
    times = np.arange(0.0, 1.0, 0.01)
    expected = [once.target(t) for t in times]
    assert expected == pytest.approx([impulse(t) for t in times])
    assert [repeated.target(t) for t in times] == expected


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


def test_first_commander_owns_the_rig_until_disarmed() -> None:
    guard = armed_guard()
    assert guard.request(-0.1, 0.0, source='sweep').accepted
    intruder = guard.request(-0.4, 0.01, source='teleop')
    assert not intruder.accepted and '"sweep"' in intruder.reason
    assert guard.refused.foreign == 1
    assert guard.target(0.02) == pytest.approx(-0.1)
    guard.disarm('sweep done')
    assert guard.owner is None
    guard.arm(1.0)
    assert guard.request(-0.4, 1.0, source='teleop').accepted


def test_stale_stamps_and_disarmed_requests_are_refused() -> None:
    guard = TailplaneGuard(ENVELOPE)
    assert not guard.request(-0.2, 0.0).accepted and guard.refused.disarmed == 1
    guard.arm(100.0)
    old = guard.request(-0.2, 100.0, effective_at=0.5)    # stamped 99.5 s in the past
    assert not old.accepted and 'past' in old.reason and guard.refused.stale == 1
    assert not guard.request(-0.2, 100.0, effective_at=-5.0).accepted   # before the rig booted
    assert guard.refused.stale == 2
    assert guard.target(100.0) == pytest.approx(ENVELOPE.safe)
    assert guard.request(-0.2, 100.0, effective_at=99.7).accepted   # 0.3 s late: in force
    assert guard.target(100.0) == pytest.approx(-0.2)


def test_reconcile_resends_disarm_until_the_rig_shows_it() -> None:
    guard = armed_guard()
    guard.disarm('disarm requested')
    armed = int(GuardFlag.ARMED)
    orders = [guard.reconcile(armed, 0.01 * k) for k in range(30)]
    sent = [k for k, order in enumerate(orders) if order == RigOrder.DISARM]
    assert sent[0] == 0 and len(sent) >= 5       # every RESEND_PERIOD, not every call
    assert guard.overdue(0.3) == ''
    assert 'DISARM' in guard.overdue(0.6)
    assert guard.reconcile(0, 0.7) is None and guard.overdue(1.5) == ''


def test_reconcile_confirms_estop_and_its_reset() -> None:
    guard = armed_guard()
    guard.estop()
    assert guard.reconcile(int(GuardFlag.ARMED), 0.0) == RigOrder.ESTOP
    assert guard.reconcile(int(GuardFlag.ESTOP), 0.1) is None
    guard.reset_estop()
    assert guard.observe(int(GuardFlag.ESTOP)) == ''    # the rig has not seen the reset yet
    assert guard.reconcile(int(GuardFlag.ESTOP), 0.2) == RigOrder.RESET_ESTOP
    assert guard.observe(0) == '' and guard.reconcile(0, 0.3) is None
    # Once the reset is through, an e-stop the rig reports latches the host again.
    assert 'latched' in guard.observe(int(GuardFlag.ESTOP)) and guard.estop_latched


def test_a_rig_that_disarmed_itself_disarms_the_host() -> None:
    guard = armed_guard()
    assert guard.observe(int(GuardFlag.ARMED)) == ''
    assert 'disarmed itself' in guard.observe(int(GuardFlag.WATCHDOG))
    assert not guard.armed


def test_pending_arm_is_not_fought_and_a_lost_ack_is_disarmed() -> None:
    guard = TailplaneGuard(ENVELOPE)
    guard.arm_pending = True                      # ARM sent, ACK not seen yet
    assert guard.reconcile(int(GuardFlag.ARMED), 0.0) is None
    guard.arm_pending = False                     # the ACK never came
    assert guard.reconcile(int(GuardFlag.ARMED), 0.1) == RigOrder.DISARM
