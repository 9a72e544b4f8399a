"""Feedback design, margin checks and the runtime control law of control-based continuation.

The stabilising controller of the 1-DOF pitch rig is a PD law on the pitch angle about a
reference, ``δe = δe₀ + K_p (θ* − θ) + K_d (θ̇* − θ̇)`` (Sieber & Krauskopf, "Control based
bifurcation analysis for experiments"; Barton & Sieber, "Systematic experimental exploration
of bifurcations with noninvasive control"). Its gains are designed from the rig's linear model
(``aero``, ``model``, ``air`` of the rig YAML), whose pitch equation is

    θ̈ = −ω² (θ − θ₀) − D θ̇ + b (δe − δe₀),   ω² = −q̄Sc̄ C_mα / I,  b = q̄Sc̄ C_mδe / I,

so that ``K_d`` adds the damping ``b K_d`` and ``K_p`` the stiffness ``b K_p`` (both gains carry
the sign of b: negative on a tailplane whose positive deflection pitches nose-down).

Checks are made on the sampled loop at the rig rate, with what lies between the command and
the flow: the one-sample computation hold, the servo's second-order lag and its transport
delay. A design is accepted only if the closed loop is stable, with at least the configured
phase and gain margins, over the whole uncertainty set: the open-loop damping from the rig's
own value down to ``cbc.design_damping`` (the unstable trims and cycles to be stabilised), and
the effectiveness from ``effectiveness_min`` to ``effectiveness_max`` times the model's.
``verify_on_plant`` repeats the check on the emulator plant's own linearisation across a range
of deflections before a run starts. A refused design raises ``ControllerRefusedError`` naming
the gain and the fix.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from scipy.linalg import expm

from psr_ros.core.emulation.servo import ServoDynamics
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.emulation.plant_energy_radius import Gust
    from psr_ros.core.rig.config import CbcConfig, RigConfig

__all__ = [
    'ControllerDesign',
    'ControllerRefusedError',
    'FeedbackGains',
    'FeedbackLaw',
    'LoopMargins',
    'PitchLoopModel',
    'PlantCheck',
    'check_controller',
    'design_controller',
    'loop_margins',
    'verify_on_plant',
]

_DEG = math.pi / 180.0


class ControllerRefusedError(InputError):
    """The feedback cannot be used safely on the rig; the message names the gain and the fix."""


@dataclass(frozen=True)
class FeedbackGains:
    """Gains of ``δe = δe₀ + K_p (θ* − θ) + K_d (θ̇* − θ̇)``.

    Attributes:
        proportional: K_p, rad of tailplane per rad of pitch error (signed as b).
        derivative: K_d, rad of tailplane per rad/s of pitch-rate error (signed as b).
    """

    proportional: float
    derivative: float


@dataclass(frozen=True)
class PitchLoopModel:
    """Linear pitch dynamics and what lies between the command and the flow.

    ``θ̈ = −stiffness (θ − θ₀) − damping θ̇ + effectiveness (δe − δe₀)``, the flow seeing the
    servo position ``servo_delay`` late, the servo a second-order lag.

    Attributes:
        stiffness: ω², 1/s².
        damping: D, 1/s (negative: the open loop is dynamically unstable).
        effectiveness: b, 1/s² per rad of tailplane.
        servo: Servo bandwidth, damping ratio, delay, rate limit and travel.
        sample_period: Control period, s.
    """

    stiffness: float
    damping: float
    effectiveness: float
    servo: ServoDynamics
    sample_period: float

    @classmethod
    def from_rig(cls, rig: RigConfig) -> PitchLoopModel:
        """The model of a rig's ``aero`` derivatives (at ``delta_e_ref``) and servo."""
        qsc = rig.air.dynamic_pressure * rig.model.wing_area * rig.model.chord
        inertia = rig.model.pitch_inertia
        damping = -qsc * rig.aero.Cmq * rig.model.chord / (2.0 * rig.air.speed) / inertia
        return cls(stiffness=-qsc * rig.aero.Cma / inertia, damping=damping,
                   effectiveness=qsc * rig.aero.Cme / inertia,
                   servo=ServoDynamics.from_config(rig.servo), sample_period=rig.sample_period)

    def with_changes(self, *, damping: float | None = None,
                     effectiveness_factor: float = 1.0) -> PitchLoopModel:
        """The same loop with another open-loop damping and a scaled effectiveness."""
        return PitchLoopModel(self.stiffness, self.damping if damping is None else damping,
                              self.effectiveness * effectiveness_factor, self.servo,
                              self.sample_period)

    def discrete_plant(self) -> DiscretePlant:
        """The pitch dynamics over one sample with the deflection held (zero-order hold)."""
        a = np.array([[0.0, 1.0], [-self.stiffness, -self.damping]])
        b = np.array([[0.0], [self.effectiveness]])
        phi, gamma = _zoh(a, b, self.sample_period)
        return DiscretePlant(phi, gamma[:, 0], np.eye(2))


@dataclass(frozen=True)
class DiscretePlant:
    """Pitch dynamics sampled at the rig rate: ``x⁺ = A x + B δe``, ``[θ, q] = C x``.

    Attributes:
        a: State transition, (n, n).
        b: Input column (deflection held over the sample), (n,).
        c: Output rows θ and q, (2, n).
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]


def _zoh(a: NDArray[np.float64], b: NDArray[np.float64], dt: float,
         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    n, m = a.shape[0], b.shape[1]
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a * dt
    block[:n, n:] = b * dt
    e = expm(block)
    return e[:n, :n], e[:n, n:]


def _loop_matrices(plant: DiscretePlant, servo: ServoDynamics, dt: float, gains: FeedbackGains,
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Open loop broken at the command: ``z⁺ = A z + B c``, feedback ``c = −K z``.

    The command computed from sample k is held over step k; the servo moves during it; the
    flow sees the servo position at the start of step k − d (d the delay in samples), as the
    emulator's servo gives it.
    """
    n = plant.a.shape[0]
    delay = max(0, round(servo.delay / dt))
    if math.isinf(servo.natural_frequency):
        sa, sb = np.zeros((1, 1)), np.ones((1, 1))  # the position reaches the command each step
    else:
        wn, zeta = servo.natural_frequency, servo.damping
        sa, sb = _zoh(np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]]),
                      np.array([[0.0], [wn * wn]]), dt)
    ns = sa.shape[0]
    size = n + ns + delay
    a = np.zeros((size, size))
    b = np.zeros(size)
    a[:n, :n] = plant.a
    # Plant input over step k: the position delay samples ago (the oldest stored), or the
    # current position without delay.
    src = n + ns + delay - 1 if delay else n
    a[:n, src] = plant.b
    a[n:n + ns, n:n + ns] = sa
    b[n:n + ns] = sb[:, 0]
    if delay:
        a[n + ns, n] = 1.0  # newest stored = current position
        for j in range(1, delay):
            a[n + ns + j, n + ns + j - 1] = 1.0
    k = np.zeros(size)
    k[:n] = gains.proportional * plant.c[0] + gains.derivative * plant.c[1]
    return a, b, k


def _spectral_radius(a: NDArray[np.float64], b: NDArray[np.float64], k: NDArray[np.float64],
                     scale: float = 1.0) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(a - scale * np.outer(b, k)))))


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of one sampled loop.

    Attributes:
        spectral_radius: Largest |eigenvalue| of the closed loop per sample (< 1: stable).
        closed_loop_damping: Slowest decay rate of the closed loop, 1/s (negative: growth).
        phase_margin: Least phase margin over the gain crossovers, rad (inf: none).
        crossover: Angular frequency of that crossover, rad/s.
        delay_margin: Extra delay the loop tolerates at that crossover, s.
        gain_margin_up: Factor on the loop gain at which it goes unstable (inf: never).
        gain_margin_down: Factor below 1 at which it goes unstable (0: never).
    """

    spectral_radius: float
    closed_loop_damping: float
    phase_margin: float
    crossover: float
    delay_margin: float
    gain_margin_up: float
    gain_margin_down: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def gain_margin(self) -> float:
        """The smaller of the two gain margins, as a factor >= 1 (1: none)."""
        down = math.inf if self.gain_margin_down <= 0.0 else 1.0 / self.gain_margin_down
        return min(self.gain_margin_up, down)


def _scale_limit(a: NDArray[np.float64], b: NDArray[np.float64], k: NDArray[np.float64],
                 upward: bool) -> float:
    """Loop-gain factor at which a stable closed loop loses stability (bisection)."""
    lo, hi = (1.0, 1.0) if upward else (0.0, 1.0)
    if upward:
        while _spectral_radius(a, b, k, hi) < 1.0:
            hi *= 2.0
            if hi > 1e4:
                return math.inf
        lo = hi / 2.0
    else:
        if _spectral_radius(a, b, k, 0.0) < 1.0:
            return 0.0
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        stable = _spectral_radius(a, b, k, mid) < 1.0
        if upward:
            lo, hi = (mid, hi) if stable else (lo, mid)
        else:
            lo, hi = (lo, mid) if stable else (mid, hi)
    return hi if upward else lo


def loop_margins(plant: DiscretePlant, servo: ServoDynamics, dt: float,
                 gains: FeedbackGains) -> LoopMargins:
    """Closed-loop spectrum and margins of the sampled loop (Nyquist distance at crossovers).

    Args:
        plant: Sampled pitch dynamics.
        servo: Servo lag and delay.
        dt: Sample period, s.
        gains: The feedback.

    Returns:
        The margins (meaningful as margins only when the loop is stable).
    """
    a, b, k = _loop_matrices(plant, servo, dt, gains)
    eig = np.linalg.eigvals(a - np.outer(b, k))
    radius = float(np.max(np.abs(eig)))
    decay = float(-np.log(radius) / dt) if radius > 0 else math.inf
    # L(z) = k (zI − A)⁻¹ b, solved for all frequencies at once (A has Jordan blocks from the
    # delay line, so no eigenvector shortcut).
    ident = np.eye(a.shape[0])

    def response(w: NDArray[np.float64]) -> NDArray[np.complex128]:
        z = np.exp(1j * np.asarray(w) * dt)
        m = z[:, None, None] * ident[None] - a[None]
        rhs = np.broadcast_to(b.astype(complex), (z.size, b.size))[..., None]
        return np.asarray(np.linalg.solve(m, rhs)[..., 0] @ k, dtype=np.complex128)

    w = np.geomspace(0.05, math.pi / dt * 0.999, 600)
    mag = np.maximum(np.abs(response(w)), 1e-300)
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    pm, wc = math.inf, math.nan
    for i in cross:
        # Interpolate the crossover in log |L|; the phase margin is the angle between L and -1.
        u = math.log(mag[i]) / (math.log(mag[i]) - math.log(mag[i + 1]))
        wi = float(w[i] * (w[i + 1] / w[i]) ** u)
        margin = abs(float(np.angle(-response(np.array([wi]))[0])))
        if margin < pm:
            pm, wc = margin, wi
    up = _scale_limit(a, b, k, True) if radius < 1.0 else 1.0
    down = _scale_limit(a, b, k, False) if radius < 1.0 else 1.0
    return LoopMargins(radius, decay, pm, wc, pm / wc if math.isfinite(pm) else math.inf, up,
                       down)


@dataclass(frozen=True)
class ControllerDesign:
    """An accepted feedback and the evidence for it.

    Attributes:
        gains: The gains.
        model: Nominal linear loop the design is based on.
        worst: Margins of the worst case of the uncertainty set (least phase margin among the
            stable cases; all are stable).
        cases: (open-loop damping 1/s, effectiveness factor, margins) for every checked case.
        config: The ``cbc`` targets it meets.
    """

    gains: FeedbackGains
    model: PitchLoopModel
    worst: LoopMargins
    cases: tuple[tuple[float, float, LoopMargins], ...]
    config: CbcConfig

    def summary(self) -> str:
        """One line for reports (degrees and dB)."""
        w = self.worst
        return (f'K_p = {self.gains.proportional:.4g} rad/rad, K_d = {self.gains.derivative:.4g}'
                f' rad/(rad/s); worst case: phase margin {math.degrees(w.phase_margin):.1f} deg'
                f' at {w.crossover:.1f} rad/s, gain margin {20 * math.log10(w.gain_margin):.1f}'
                f' dB, closed-loop decay {w.closed_loop_damping:.2f} 1/s')


def _require_cbc(rig: RigConfig) -> CbcConfig:
    if rig.cbc is None:
        raise ControllerRefusedError(
            f'{rig.source or rig.name}: rig.cbc: missing; control-based continuation needs '
            'the design targets. Fix: add a cbc: section (see config/rigs/hawk_1dof.yaml)')
    return rig.cbc


def _cases(model: PitchLoopModel, cfg: CbcConfig) -> list[tuple[float, float]]:
    dampings = sorted({cfg.design_damping, model.damping, 0.5 * (cfg.design_damping
                                                                  + model.damping)})
    factors = sorted({cfg.effectiveness_min, 1.0, cfg.effectiveness_max})
    return [(d, f) for d in dampings for f in factors]


def _evaluate(model: PitchLoopModel, cfg: CbcConfig, gains: FeedbackGains,
              ) -> list[tuple[float, float, LoopMargins]]:
    out = []
    for d, f in _cases(model, cfg):
        m = model.with_changes(damping=d, effectiveness_factor=f)
        out.append((d, f, loop_margins(m.discrete_plant(), m.servo, m.sample_period, gains)))
    return out


def _acceptable(cases: list[tuple[float, float, LoopMargins]], cfg: CbcConfig) -> bool:
    return all(m.stable and m.phase_margin >= cfg.phase_margin and m.gain_margin >= cfg.gain_margin
               for _, _, m in cases)


def _meets_targets(model: PitchLoopModel, cfg: CbcConfig, gains: FeedbackGains) -> bool:
    """Every case of the uncertainty set stable with its margins (stops at the first miss)."""
    for d, f in _cases(model, cfg):
        m = model.with_changes(damping=d, effectiveness_factor=f)
        lm = loop_margins(m.discrete_plant(), m.servo, m.sample_period, gains)
        if not (lm.stable and lm.phase_margin >= cfg.phase_margin
                and lm.gain_margin >= cfg.gain_margin):
            return False
    return True


def _derivative_range(model: PitchLoopModel, cfg: CbcConfig, kp: float,
                      ) -> tuple[float, float] | None:
    """|K_d| interval (at this K_p) that meets every target, or None (a scan of 24 gains)."""
    sign = math.copysign(1.0, model.effectiveness)
    # Added damping from 0.1 to 40 1/s at nominal effectiveness.
    mags = np.geomspace(0.1, 40.0, 24) / abs(model.effectiveness)
    ok = [_meets_targets(model, cfg, FeedbackGains(kp, sign * m)) for m in mags]
    if not any(ok):
        return None
    first = ok.index(True)
    last = len(ok) - 1 - ok[::-1].index(True)
    return float(mags[first]), float(mags[last])


def check_controller(gains: FeedbackGains, rig: RigConfig,
                     model: PitchLoopModel | None = None) -> ControllerDesign:
    """Accept a feedback for the rig, or refuse it with the gain to change and how.

    The estimator-model check: the rig's linear model (or ``model``) over the uncertainty set
    of ``rig.cbc`` (open-loop damping down to ``design_damping``, effectiveness between its
    factors), sampled at the rig rate with the servo lag and delay.

    Args:
        gains: Proposed gains.
        rig: Rig configuration with a ``cbc`` section.
        model: Linear loop to check against (default: ``PitchLoopModel.from_rig(rig)``).

    Returns:
        The accepted design with its margins.

    Raises:
        ControllerRefusedError: If a gain has the wrong sign, is too weak to stabilise the
            least-damped case, or leaves too little phase or gain margin.
    """
    cfg = _require_cbc(rig)
    model = model or PitchLoopModel.from_rig(rig)
    b = model.effectiveness
    if not (math.isfinite(gains.proportional) and math.isfinite(gains.derivative)):
        raise ControllerRefusedError(f'feedback gains {gains} are not finite numbers')
    if gains.derivative * b <= 0.0:
        raise ControllerRefusedError(
            f'K_d = {gains.derivative:.4g} rad/(rad/s) removes pitch damping instead of adding '
            f'it (the tailplane effectiveness b = {b:.4g} 1/s^2 per rad has the other sign). '
            f'Fix: K_d of the sign of b, e.g. {cfg.added_damping / b:.4g} (cbc.added_damping)')
    if model.stiffness + b * gains.proportional * cfg.effectiveness_max <= 0.0 or \
            model.stiffness + b * gains.proportional * cfg.effectiveness_min <= 0.0:
        raise ControllerRefusedError(
            f'K_p = {gains.proportional:.4g} rad/rad removes the pitch stiffness '
            f'({model.stiffness:.4g} 1/s^2). Fix: K_p of the sign of b = {b:.4g}, or 0')
    cases = _evaluate(model, cfg, gains)
    servo = model.servo
    lag = f'servo delay {servo.delay * 1e3:.0f} ms, lag {1e3 / servo.natural_frequency:.0f} ms'
    unstable = [(d, f, m) for d, f, m in cases if not m.stable]
    span = None
    if unstable or not _acceptable(cases, cfg):
        span = _derivative_range(model, cfg, gains.proportional)
    fix = ('no K_d meets the targets at this K_p; lower |K_p|, relax cbc.phase_margin_deg / '
           'gain_margin_db, or use a faster servo' if span is None else
           f'|K_d| in [{span[0]:.4g}, {span[1]:.4g}] rad/(rad/s) at this K_p')
    if unstable:
        d, f, m = unstable[0]
        added = b * f * gains.derivative
        if d + added <= 0.0 or (span is not None and abs(gains.derivative) < span[0]):
            raise ControllerRefusedError(
                f'K_d = {gains.derivative:.4g} rad/(rad/s) is too weak to stabilise the rig: at '
                f'{f:g} x the nominal effectiveness it adds {added:.3g} 1/s of damping against '
                f'an open-loop damping of {d:.3g} 1/s (cbc.design_damping = '
                f'{cfg.design_damping:g}); the closed loop grows at {-m.closed_loop_damping:.3g}'
                f' 1/s. Fix: {fix}')
        raise ControllerRefusedError(
            f'K_d = {gains.derivative:.4g} rad/(rad/s), K_p = {gains.proportional:.4g} rad/rad '
            f'destabilise the loop through the {lag} (open-loop damping {d:.3g} 1/s, '
            f'effectiveness x{f:g}). Fix: {fix}')
    worst_pm = min(cases, key=lambda c: c[2].phase_margin)
    if worst_pm[2].phase_margin < cfg.phase_margin:
        d, f, m = worst_pm
        raise ControllerRefusedError(
            f'K_d = {gains.derivative:.4g} rad/(rad/s) leaves a phase margin of '
            f'{math.degrees(m.phase_margin):.1f} deg at {m.crossover:.1f} rad/s with the {lag} '
            f'(open-loop damping {d:.3g} 1/s, effectiveness x{f:g}), below cbc.phase_margin_deg'
            f' = {math.degrees(cfg.phase_margin):g}. Fix: {fix}')
    worst_gm = min(cases, key=lambda c: c[2].gain_margin)
    if worst_gm[2].gain_margin < cfg.gain_margin:
        d, f, m = worst_gm
        raise ControllerRefusedError(
            f'K_p = {gains.proportional:.4g} rad/rad, K_d = {gains.derivative:.4g} rad/(rad/s) '
            f'leave a gain margin of {20 * math.log10(m.gain_margin):.1f} dB with the {lag} '
            f'(open-loop damping {d:.3g} 1/s, effectiveness x{f:g}), below cbc.gain_margin_db = '
            f'{20 * math.log10(cfg.gain_margin):.3g}. Fix: {fix}')
    worst = worst_pm[2]
    return ControllerDesign(gains, model, worst, tuple(cases), cfg)


def design_controller(rig: RigConfig) -> ControllerDesign:
    """Design the feedback from the rig configuration and check it (``check_controller``).

    ``K_d = added_damping / b`` and ``K_p = added_stiffness ω² / b`` at the nominal model.

    Raises:
        ControllerRefusedError: If the configured targets give a loop that fails the checks
            (too little added damping for ``design_damping``, too much for the servo delay).
    """
    cfg = _require_cbc(rig)
    model = PitchLoopModel.from_rig(rig)
    b = model.effectiveness
    gains = FeedbackGains(cfg.added_stiffness * model.stiffness / b, cfg.added_damping / b)
    return check_controller(gains, rig, model)


# ---- the emulator-plant check --------------------------------------------------------------


class SteppablePlant(Protocol):
    """A plant with ``trim`` and an RK4 ``step`` (``Plant1Dof``, ``OscillatorPlant``)."""

    def trim(self, delta_e: float) -> NDArray[np.float64]: ...

    def step(self, state: NDArray[np.float64], delta_e: float, dt: float,
             gust: Gust | None = None) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class PlantCheck:
    """The feedback checked on a plant's linearisation across deflections.

    Attributes:
        delta_e: Deflections checked, rad.
        margins: Loop margins at each.
        open_loop_damping: The plant's own damping there (−2 Re λ of its trim), 1/s.
    """

    delta_e: tuple[float, ...]
    margins: tuple[LoopMargins, ...]
    open_loop_damping: tuple[float, ...]


def _plant_linearisation(plant: SteppablePlant, delta_e: float, dt: float,
                         initial: NDArray[np.float64]) -> tuple[DiscretePlant, float]:
    """Sampled linearisation of a plant's trim by central differences of its ``step``."""
    x0 = np.asarray(initial, float)
    n = x0.size
    a = np.zeros((n, n))
    h = 1e-6
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        a[:, j] = (plant.step(x0 + e, delta_e, dt) - plant.step(x0 - e, delta_e, dt)) / (2 * h)
    bcol = (plant.step(x0, delta_e + h, dt) - plant.step(x0, delta_e - h, dt)) / (2 * h)
    # θ and q are the first two state components of both plant kinds (the oscillator plants
    # store q, recomputed each step, next to θ and y; its column of A is then zero).
    c = np.eye(n)[:2]
    eig = np.linalg.eigvals(a)
    slow = eig[np.argmax(np.abs(eig))]
    damping = float(-2.0 * np.log(np.abs(slow)) / dt)
    return DiscretePlant(a, bcol, c), damping


def verify_on_plant(design: ControllerDesign, plant: SteppablePlant, rig: RigConfig,
                    delta_e: Sequence[float] | NDArray[np.float64]) -> PlantCheck:
    """Check the designed feedback on an emulator plant's own trims before a run.

    Args:
        design: An accepted design.
        plant: The plant (``plant_family.plant_from_config``).
        rig: Its rig configuration (servo, rate, ``cbc`` margins).
        delta_e: Deflections to check, rad (the range the run will explore).

    Returns:
        Margins at each deflection.

    Raises:
        ControllerRefusedError: If the loop is unstable or short of a margin anywhere.
    """
    cfg = design.config
    dt = rig.sample_period
    servo = ServoDynamics.from_config(rig.servo)
    margins, dampings = [], []
    for de in delta_e:
        tr = float(plant.trim(de))
        init = np.array([tr, 0.0]) if _state_size(plant) == 2 else np.array([tr, 0.0, 0.0])
        lin, damping = _plant_linearisation(plant, float(de), dt, init)
        m = loop_margins(lin, servo, dt, design.gains)
        margins.append(m)
        dampings.append(damping)
        if not m.stable or m.phase_margin < cfg.phase_margin or m.gain_margin < cfg.gain_margin:
            raise ControllerRefusedError(
                f'on the emulator plant at δe = {math.degrees(de):.2f} deg (open-loop damping '
                f'{damping:.3g} 1/s) the feedback K_p = {design.gains.proportional:.4g}, K_d = '
                f'{design.gains.derivative:.4g} has phase margin '
                f'{math.degrees(m.phase_margin):.1f} deg, gain margin '
                f'{20 * math.log10(max(m.gain_margin, 1.0)):.1f} dB, spectral radius '
                f'{m.spectral_radius:.4f}. Fix: widen cbc.effectiveness_min/max or lower '
                'cbc.design_damping so the design covers this plant, or narrow the range')
    return PlantCheck(tuple(float(d) for d in delta_e), tuple(margins), tuple(dampings))


def _state_size(plant: SteppablePlant) -> int:
    from psr_ros.core.emulation.plant_oscillator import OscillatorPlant

    return 3 if isinstance(plant, OscillatorPlant) else 2


# ---- the runtime law ---------------------------------------------------------------------------


class FeedbackLaw:
    """The control law at the rig rate, kept inside the tailplane envelope and rate limit.

    Args:
        gains: The accepted gains.
        minimum: Lowest deflection, rad.
        maximum: Highest deflection, rad.
        rate_limit: Largest commanded rate, rad/s.
        sample_period: s.
        initial: Deflection in force now, rad.
    """

    def __init__(self, gains: FeedbackGains, minimum: float, maximum: float, rate_limit: float,
                 sample_period: float, initial: float) -> None:
        self.kp = gains.proportional
        self.kd = gains.derivative
        self.minimum = minimum
        self.maximum = maximum
        self.step_limit = rate_limit * sample_period
        self.last = min(max(initial, minimum), maximum)
        self.saturated = 0

    def feedback(self, theta_ref: float, rate_ref: float, theta: float, q: float) -> float:
        """The feedback term ``K_p (θ* − θ) + K_d (θ̇* − θ̇)``, rad."""
        return self.kp * (theta_ref - theta) + self.kd * (rate_ref - q)

    def command(self, delta_e0: float, feedback: float) -> float:
        """The deflection to command: δe₀ + feedback, clamped to travel and rate, rad."""
        want = delta_e0 + feedback
        out = min(max(want, self.minimum), self.maximum)
        out = min(max(out, self.last - self.step_limit), self.last + self.step_limit)
        if out != want:
            self.saturated += 1
        self.last = out
        return out
