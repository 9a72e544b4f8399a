"""The host side of the tailplane safety design (docs/safety.md): envelope, arming, e-stop.

Requests arrive from anywhere (a sweep, an impulse, a user); only the guard decides what the
servo is told. It clamps to the servo's travel, limits the commanded rate, moves the servo only
while armed and only for the one source that owns the rig, falls back to the safe deflection
when requests stop (the watchdog), disarms on an emergency stop, a gimbal-limit hit or a link
loss, and keeps the rig's own state in line with the host's: `reconcile` says which frame to
(re)send until the rig's samples confirm a disarm, an e-stop or its reset.

States and who may change them (the firmware mirrors them):

    DISARMED --arm (identified rig, no latch)--> ARMED --disarm / link loss / limit--> DISARMED
    any --estop--> ESTOP (disarmed, latched) --reset_estop--> DISARMED

Two clocks: `now` is rig time (s), which paces the rate limit, scheduled requests and the age
of stamped requests; the watchdog and the confirmations watch the link, so they run on the
host's monotonic clock when the caller gives one (`host_time`) — an emulated rig faster than
real time must not starve them — and on rig time otherwise.
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass
from enum import IntFlag

# A request may be scheduled at most this far ahead of rig time; a stamp further out (e.g. a
# wall-clock stamp mistaken for rig time) is applied at once instead of never.
MAX_LOOKAHEAD = 2.0
# A stamped request older than this (rig s) is refused: it was meant for a moment long gone.
MAX_REQUEST_AGE = 0.5
# Host s between resends of an unconfirmed DISARM/ESTOP/RESET_ESTOP, and the time after which
# a missing confirmation is an error.
RESEND_PERIOD = 0.05
CONFIRM_TIMEOUT = 0.5


class GuardFlag(IntFlag):
    """Guard conditions; the values match RigSample's STATUS_* bits."""

    ARMED = 1
    LIMIT_THETA = 2
    LIMIT_GAMMA = 4
    ESTOP = 8
    WATCHDOG = 16
    CLAMPED = 64


_GUARD_BITS = sum(flag.value for flag in GuardFlag)
"""The status bits the guard knows (the host-only SEQ_GAP and STALE_LINK are not among them)."""


class RigOrder(enum.StrEnum):
    """A frame the host must send to bring the rig to the guard's state."""

    DISARM = 'disarm'
    ESTOP = 'estop'
    RESET_ESTOP = 'reset_estop'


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


@dataclass(frozen=True)
class RequestOutcome:
    """What the guard made of a tailplane request.

    Attributes:
        accepted: The request is in force (or scheduled).
        value: The request after clamping to the travel, rad.
        reason: Why it was refused ('' when accepted).
    """

    accepted: bool
    value: float
    reason: str = ''


@dataclass
class RequestCounters:
    """Requests the guard refused since it was created, by cause."""

    foreign: int = 0
    stale: int = 0
    disarmed: int = 0
    non_finite: int = 0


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
        self.owner: str | None = None
        self.refused = RequestCounters()
        self.arm_pending = False
        self._reset_pending = False
        self._unconfirmed: RigOrder | None = None
        self._unconfirmed_since = math.inf
        self._last_sent = -math.inf

    @property
    def armed(self) -> bool:
        return GuardFlag.ARMED in self.flags

    @property
    def estop_latched(self) -> bool:
        return GuardFlag.ESTOP in self.flags

    @property
    def setpoint(self) -> float:
        """Deflection most recently commanded to the servo, rad."""
        return self._setpoint

    # ---- requests ---------------------------------------------------------------------------

    def request(self, delta_e: float, now: float, effective_at: float = 0.0,
                host_time: float | None = None, source: str = '') -> RequestOutcome:
        """Take a requested deflection, or refuse it with the reason.

        Args:
            delta_e: Requested deflection, rad.
            now: Rig time of arrival, s.
            effective_at: Rig time from which the request applies, s; exactly 0: at once (an
                unstamped request); a stamp beyond MAX_LOOKAHEAD ahead: at once too. Any
                other stamp more than MAX_REQUEST_AGE in the past (negative ones included)
                is refused. Scheduling ahead lets
                a sender with a jittery link place a sharp input (an impulse edge) on the
                exact rig sample; a stamped request that arrives after a later-stamped one
                took effect is stale and ignored.
            host_time: Arrival on the host clock, s (the watchdog's clock), or None.
            source: Who sends it. The first source to send after arming owns the rig until
                it is disarmed; requests from any other source are refused.
        """
        if not math.isfinite(delta_e):
            self.refused.non_finite += 1
            return self._refuse(self._request, f'non-finite request {delta_e} refused')
        clamped = min(max(delta_e, self.envelope.minimum), self.envelope.maximum)
        if not self.armed:
            self.refused.disarmed += 1
            return self._refuse(clamped, 'refused: the rig is not armed')
        if effective_at != 0.0 and effective_at < now - MAX_REQUEST_AGE:
            self.refused.stale += 1
            return self._refuse(clamped, f'refused: stamped {now - effective_at:.3f} s in the '
                                         f'past (more than {MAX_REQUEST_AGE:g} s)')
        if self.owner is None:
            self.owner = source
        elif source != self.owner:
            self.refused.foreign += 1
            return self._refuse(clamped, f'refused: the rig is commanded by "{self.owner}" '
                                         'until it is disarmed')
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
        return RequestOutcome(True, clamped)

    @staticmethod
    def _refuse(value: float, reason: str) -> RequestOutcome:
        return RequestOutcome(False, value, reason)

    def _apply_due(self, now: float) -> None:
        due = bisect.bisect_right(self._scheduled, (now, math.inf))
        if due:
            self._applied_at, self._request = self._scheduled[due - 1]
            del self._scheduled[:due]

    # ---- arming and stopping ----------------------------------------------------------------

    def arm_refusal(self) -> str:
        """Why arming would be refused now ('' if it would not)."""
        if self.estop_latched:
            return 'refused: the emergency stop is latched; clear it with rig/reset_estop first'
        if self.flags & (GuardFlag.LIMIT_THETA | GuardFlag.LIMIT_GAMMA):
            return 'refused: a gimbal limit is active; bring the model back inside first'
        return ''

    def arm(self, now: float, host_time: float | None = None) -> tuple[bool, str]:
        """Arm the servo (once the rig has confirmed its ARM). Refused while latched."""
        self.arm_pending = False
        refusal = self.arm_refusal()
        if refusal:
            return False, refusal
        self.flags |= GuardFlag.ARMED
        self.flags &= ~GuardFlag.WATCHDOG
        self.owner = None
        # Arming never jumps: hold where the servo is until a fresh request arrives.
        self._request = self._setpoint
        self._scheduled.clear()
        self._request_time = now if host_time is None else host_time
        self.last_reason = 'armed'
        return True, 'armed'

    def disarm(self, reason: str) -> None:
        """Disarm on the host; `reconcile` then asks for DISARM until the rig shows it."""
        self.flags &= ~GuardFlag.ARMED
        self.arm_pending = False
        self.owner = None
        self._scheduled.clear()
        self.last_reason = reason

    def estop(self) -> None:
        """Latch the emergency stop: disarmed until `reset_estop` and a new arm."""
        self.flags |= GuardFlag.ESTOP
        self._reset_pending = False
        self.disarm('emergency stop')

    def reset_estop(self) -> str:
        """Clear the e-stop latch; the rig stays disarmed. Returns what was done."""
        if not self.estop_latched:
            return 'no emergency stop was latched; the rig stays disarmed'
        self.flags &= ~GuardFlag.ESTOP
        self._reset_pending = True
        self.disarm('emergency stop reset')
        return 'emergency stop cleared; the rig stays disarmed until armed again'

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

    # ---- keeping the rig in line -------------------------------------------------------------

    def observe(self, rig_status: int) -> str:
        """Take the rig's status bits from a fresh sample; returns a reason if it disarmed us.

        A rig that shows disarmed while the host is armed has disarmed itself (its watchdog,
        a limit, a reboot): the host follows and never re-arms on its own. A rig that shows a
        latched e-stop the host does not know of (the host restarted) latches the host too.
        """
        rig_estop = bool(rig_status & GuardFlag.ESTOP)
        if self._reset_pending and not rig_estop:
            self._reset_pending = False
        if rig_estop and not self.estop_latched and not self._reset_pending:
            self.estop()
            return 'the rig reports a latched emergency stop; clear it with rig/reset_estop'
        if self.armed and not rig_status & GuardFlag.ARMED:
            reason = (f'the rig disarmed itself (status {GuardFlag(rig_status & _GUARD_BITS)!r}); '
                      'arm again when safe')
            self.disarm(reason)
            return reason
        return ''

    def reconcile(self, rig_status: int, host_time: float) -> RigOrder | None:
        """The frame to send now so the rig reaches the guard's state, or None.

        Args:
            rig_status: Status bits of the latest fresh sample.
            host_time: Host monotonic time, s.

        Returns:
            An order at most every RESEND_PERIOD while the rig disagrees with the guard.
        """
        order = self._needed(rig_status)
        if order != self._unconfirmed:
            self._unconfirmed = order
            self._unconfirmed_since = host_time if order is not None else math.inf
            self._last_sent = -math.inf
        if order is None or host_time - self._last_sent < RESEND_PERIOD:
            return None
        self._last_sent = host_time
        return order

    def _needed(self, rig_status: int) -> RigOrder | None:
        if self.estop_latched and not rig_status & GuardFlag.ESTOP:
            return RigOrder.ESTOP
        if self._reset_pending and rig_status & GuardFlag.ESTOP:
            return RigOrder.RESET_ESTOP
        if not self.armed and not self.arm_pending and rig_status & GuardFlag.ARMED:
            return RigOrder.DISARM
        return None

    def overdue(self, host_time: float) -> str:
        """What the rig has failed to confirm for longer than CONFIRM_TIMEOUT ('' if nothing)."""
        if self._unconfirmed is None or host_time - self._unconfirmed_since <= CONFIRM_TIMEOUT:
            return ''
        return (f'the rig has not confirmed {self._unconfirmed.value.upper()} for '
                f'{host_time - self._unconfirmed_since:.1f} s')

    # ---- the setpoint ------------------------------------------------------------------------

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
