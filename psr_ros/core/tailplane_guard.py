"""The tailplane safety envelope the DAQ driver enforces on every command.

Requests arrive from anywhere (a sweep, an impulse, a user); only the guard decides what the
servo is told. It clamps to the servo's travel, limits the commanded rate, moves the servo only
while armed, falls back to the safe deflection when requests stop (the watchdog), and disarms
on an emergency stop or a gimbal-limit hit.

Two clocks: `now` is rig time (s), which paces the rate limit and scheduled requests; the
watchdog watches the senders, so it runs on the host's monotonic clock when the caller gives
one (`host_time`) — an emulated rig faster than real time must not starve it — and on rig time
otherwise.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from enum import IntFlag

# A request may be scheduled at most this far ahead of rig time; a stamp further out (e.g. a
# wall-clock stamp mistaken for rig time) is applied at once instead of never.
MAX_LOOKAHEAD = 2.0


class GuardFlag(IntFlag):
    """Guard conditions; the values match RigSample's STATUS_* bits."""

    ARMED = 1
    LIMIT_THETA = 2
    LIMIT_GAMMA = 4
    ESTOP = 8
    WATCHDOG = 16
    CLAMPED = 64


@dataclass(frozen=True)
class ServoEnvelope:
    """Where and how fast the tailplane may be driven.

    Attributes:
        minimum: Lowest deflection, rad.
        maximum: Highest deflection, rad.
        rate_limit: Largest commanded rate, rad/s.
        safe: Deflection to return to when commands stop or the rig disarms, rad.
        watchdog_timeout: Silence after which requests are considered stopped, s.
        theta_limit: Pitch gimbal stop, rad (|θ| at or beyond it disarms).
        gamma_limit: Heave gimbal stop, rad (|γ| at or beyond it disarms); inf on 1-DOF rigs.
    """

    minimum: float
    maximum: float
    rate_limit: float
    safe: float
    watchdog_timeout: float
    theta_limit: float = math.inf
    gamma_limit: float = math.inf

    def __post_init__(self) -> None:
        if not self.minimum < self.maximum:
            raise ValueError(f'servo envelope: min {self.minimum} must be below max {self.maximum}')
        if not self.minimum <= self.safe <= self.maximum:
            raise ValueError(f'servo envelope: safe deflection {self.safe} rad is outside '
                             f'[{self.minimum}, {self.maximum}]')
        if self.rate_limit <= 0 or self.watchdog_timeout <= 0:
            raise ValueError('servo envelope: rate_limit and watchdog_timeout must be > 0')


class TailplaneGuard:
    """State machine between tailplane requests and the servo setpoint.

    Args:
        envelope: Travel, rate and limits.
        initial: Deflection the servo is at now, rad.
    """

    def __init__(self, envelope: ServoEnvelope, initial: float | None = None) -> None:
        self.envelope = envelope
        self._setpoint = min(max(envelope.safe if initial is None else initial,
                                 envelope.minimum), envelope.maximum)
        self._request = envelope.safe
        self._request_time = -math.inf
        self._scheduled: list[tuple[float, float]] = []   # (effective_at, delta_e), sorted
        self._applied_at = 0.0   # stamp of the latest stamped request in force
        self._last_update: float | None = None
        self.flags = GuardFlag(0)
        self.last_reason = ''

    @property
    def armed(self) -> bool:
        return GuardFlag.ARMED in self.flags

    @property
    def setpoint(self) -> float:
        """Deflection most recently commanded to the servo, rad."""
        return self._setpoint

    def request(self, delta_e: float, now: float, effective_at: float = 0.0,
                host_time: float | None = None) -> float:
        """Record a requested deflection; returns the value after clamping to the travel.

        Args:
            delta_e: Requested deflection, rad.
            now: Rig time of arrival, s (feeds the watchdog).
            effective_at: Rig time from which the request applies, s; 0 or a time not within
                MAX_LOOKAHEAD ahead: at once. Scheduling ahead lets a sender with a jittery
                link place a sharp input (an impulse edge) on the exact rig sample; a stamped
                request that arrives after a later-stamped one took effect is stale and
                ignored.
            host_time: Arrival on the host clock, s (the watchdog's clock), or None.
        """
        if not math.isfinite(delta_e):
            self.last_reason = f'non-finite request {delta_e} ignored'
            return self._request
        clamped = min(max(delta_e, self.envelope.minimum), self.envelope.maximum)
        if clamped != delta_e:
            self.flags |= GuardFlag.CLAMPED
        else:
            self.flags &= ~GuardFlag.CLAMPED
        self._request_time = now if host_time is None else host_time
        self.flags &= ~GuardFlag.WATCHDOG
        if now < effective_at <= now + MAX_LOOKAHEAD:
            bisect.insort(self._scheduled, (effective_at, clamped))
        elif 0 < effective_at < self._applied_at:
            pass  # arrived after a later-stamped request took effect: it is stale
        else:
            self._request = clamped
            if 0 < effective_at <= now:
                self._applied_at = effective_at
        return clamped

    def _apply_due(self, now: float) -> None:
        due = bisect.bisect_right(self._scheduled, (now, math.inf))
        if due:
            self._applied_at, self._request = self._scheduled[due - 1]
            del self._scheduled[:due]

    def arm_refusal(self) -> str:
        """Why arming would be refused now ('' if it would not)."""
        if self.flags & (GuardFlag.LIMIT_THETA | GuardFlag.LIMIT_GAMMA):
            return 'refused: a gimbal limit is active; bring the model back inside first'
        return ''

    def arm(self, now: float, host_time: float | None = None) -> tuple[bool, str]:
        """Arm the servo. Refused while the rig sits at a gimbal stop."""
        refusal = self.arm_refusal()
        if refusal:
            return False, refusal
        self.flags &= ~GuardFlag.ESTOP
        self.flags |= GuardFlag.ARMED
        # Arming never jumps: hold where the servo is until a fresh request arrives.
        self._request = self._setpoint
        self._scheduled.clear()
        self._request_time = now if host_time is None else host_time
        self.last_reason = 'armed'
        return True, 'armed'

    def disarm(self, reason: str) -> None:
        self.flags &= ~GuardFlag.ARMED
        self._scheduled.clear()
        self.last_reason = reason

    def estop(self) -> None:
        """Latch the emergency stop: disarmed until armed again."""
        self.flags |= GuardFlag.ESTOP
        self.disarm('emergency stop')

    def check_limits(self, theta: float, gamma: float) -> GuardFlag:
        """Update the gimbal-limit flags from a sample; a hit disarms. Returns the new hits."""
        hits = GuardFlag(0)
        if abs(theta) >= self.envelope.theta_limit:
            hits |= GuardFlag.LIMIT_THETA
        if abs(gamma) >= self.envelope.gamma_limit:
            hits |= GuardFlag.LIMIT_GAMMA
        new = hits & ~self.flags
        self.flags = (self.flags & ~(GuardFlag.LIMIT_THETA | GuardFlag.LIMIT_GAMMA)) | hits
        if new and self.armed:
            self.disarm(f'gimbal limit hit ({new.name})')
        return new

    def target(self, now: float, host_time: float | None = None) -> float:
        """Deflection the servo should head for now."""
        self._apply_due(now)
        if not self.armed:
            return self.envelope.safe
        watch = now if host_time is None else host_time
        if watch - self._request_time > self.envelope.watchdog_timeout:
            self.flags |= GuardFlag.WATCHDOG
            return self.envelope.safe
        return self._request

    def update(self, now: float, host_time: float | None = None) -> float:
        """Advance the rate-limited setpoint to rig time `now`; returns it (rad)."""
        target = self.target(now, host_time)
        if self._last_update is None:
            self._last_update = now
        step = self.envelope.rate_limit * max(0.0, now - self._last_update)
        self._last_update = now
        self._setpoint += min(max(target - self._setpoint, -step), step)
        return self._setpoint
