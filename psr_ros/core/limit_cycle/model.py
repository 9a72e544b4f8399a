"""Tanh-envelope limit-cycle model: per-step estimator, time stepping and pitching moment.

The model of Davidson, Lowenberg & di Bernardo, "Experimental analysis and modelling of limit
cycles in a dynamic wind-tunnel rig" (2003), Sec. V, with the corrected equations. Relative to
the trim angle the pitch motion is locally

    theta = Psi(t) sin(chi),  chi = omega t + phi,  Psi(t) = A_u - Delta [1 + tanh(K t)],

with Delta = (A_u - A) / 2. Psi obeys the logistic ODE Psi' = (K/Delta)(Psi - A)(Psi - A_u),
so it moves monotonically from A_u (t -> -inf) to A (t -> +inf). Writing
lambda = Psi'/Psi = (K/Delta)(Psi - s + p/Psi) with s = A + A_u, p = A A_u, and
mu = Psi''/Psi = (K/Delta)(2 Psi - s) lambda:

    theta_dot  = Psi omega cos(chi) + lambda theta                               (Eq. 3)
    theta_ddot = -omega^2 theta + 2 lambda theta_dot + (mu - 2 lambda^2) theta   (Eq. 4)

The *per-step* estimator recovers Psi from the current state alone (root of G(Psi), below),
with A and A_u chosen from the tabulated invariant sets by where the state lies (the "A_u
rule"), so a change of parameters or a disturbance is followed at once. Integrating Eq. 4 in
its printed, time-explicit form from one initial condition (``simulate_direct_eq4``) cannot do
that: it is kept only as the paper's counter-example (its Fig. 10).

All arguments and results are SI units and radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, TypedDict, TypeVar

import numpy as np

from psr_ros.core.limit_cycle.table import InvariantSets, ModelParameters

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    from psr_ros.core.rig.config import RigConfig

__all__ = [
    'Attractor',
    'EnvelopeModel',
    'EnvelopeParameters',
    'EstimatorResult',
    'FixedSetsModel',
    'PredictionResult',
    'RigConstants',
    'SimulationResult',
    'attractors',
    'estimate',
    'pitching_moment_coefficient',
    'predict_next',
    'select_envelope',
    'simulate',
    'simulate_direct_eq4',
    'simulate_explicit',
    'solve_envelope',
    'vector_field',
]

_ScalarT = TypeVar('_ScalarT', bound=np.generic)

# Safeguarded Newton converges in 3-6 iterations from Psi = r; the cap only guards bisection.
_MAX_ITER = 40
_REL_TOL = 1e-13


class EnvelopeModel(Protocol):
    """Anything that gives the model parameters against delta_e (e.g. ``LimitCycleTable``)."""

    def parameters_at(self, delta_e: ArrayLike) -> ModelParameters:
        """Trim, omega, K and invariant sets at each delta_e (rad)."""
        ...


@dataclass(frozen=True)
class FixedSetsModel:
    """A model whose parameters do not depend on delta_e.

    Attributes:
        theta_trim: Trim angle (rad).
        omega: Frequency (rad/s).
        k: Envelope rate K (1/s).
        amplitudes: Amplitudes of all invariant sets, ascending: 0 (the fixed point) first and
            the bounding unstable cycle last (rad). Stabilities follow by alternation.
    """

    theta_trim: float
    omega: float
    k: float
    amplitudes: tuple[float, ...]

    def __post_init__(self) -> None:
        """Check the set amplitudes.

        Raises:
            ValueError: Fewer than two sets, a first set not at 0, or not strictly ascending.
        """
        a = self.amplitudes
        if len(a) < 2 or a[0] != 0.0 or any(not y > x for x, y in zip(a, a[1:])):
            raise ValueError(
                'FixedSetsModel.amplitudes: need 0 first, then strictly ascending amplitudes '
                f'ending with the bounding cycle (rad), got {a!r}'
            )
        if not (self.omega > 0.0 and self.k > 0.0):
            raise ValueError('FixedSetsModel: omega and k must be > 0')

    def parameters_at(self, delta_e: ArrayLike) -> ModelParameters:
        """The same parameters at every delta_e.

        Args:
            delta_e: Tailplane angles (rad), scalar or 1-D of length N.

        Returns:
            Model parameters, arrays of length N.
        """
        n = np.atleast_1d(np.asarray(delta_e, dtype=float)).size
        amps = np.broadcast_to(np.asarray(self.amplitudes, dtype=float), (n, len(self.amplitudes)))
        count = np.full(n, len(self.amplitudes))
        sets = InvariantSets(amps, count)
        full = np.full(n, 1.0)
        return ModelParameters(full * self.theta_trim, full * self.omega, full * self.k, sets)


@dataclass(frozen=True)
class EnvelopeParameters:
    """Explicit envelope parameters (no A_u rule): the target A and the origin A_u.

    Each field is a scalar or an array broadcastable to the states.

    Attributes:
        theta_trim: Trim angle (rad).
        a: Target amplitude A, the amplitude for t -> +inf (rad).
        a_u: Origin amplitude A_u, the amplitude for t -> -inf (rad).
        k: Envelope rate K (1/s).
        omega: Frequency (rad/s).
    """

    theta_trim: ArrayLike
    a: ArrayLike
    a_u: ArrayLike
    k: ArrayLike
    omega: ArrayLike


@dataclass(frozen=True)
class EstimatorResult:
    """Envelope state of N samples (all arrays of shape (N,)).

    Attributes:
        theta_trim: Trim angle (rad).
        theta_rel: theta - theta_trim (rad).
        radius: r = sqrt(theta_rel^2 + (theta_dot/omega)^2) (rad).
        amplitude_target: A, the stable set the state tends to (rad); nan where divergent.
        amplitude_from: A_u, the unstable set it comes from (rad).
        omega: Frequency (rad/s).
        k: Envelope rate K (1/s).
        psi: Envelope amplitude Psi (rad).
        envelope_tanh: T = tanh(K tau) = (A_u - Psi)/Delta - 1, in [-1, 1].
        tau: Envelope time tau = artanh(T)/K (s); +-inf on a set.
        phi: Phase phi = chi - omega tau (rad); nan where tau is infinite.
        chi: Oscillation phase chi (rad), from atan2 (all four quadrants).
        lam: lambda = Psi'/Psi (1/s).
        mu: mu = Psi''/Psi (1/s^2).
        theta_ddot: Pitch acceleration from Eq. 4 (rad/s^2).
        valid: The state lies inside the model (between A and A_u, or on a set).
        on_set: The state lies exactly on an invariant set (Psi stays constant).
        divergent: r >= a_max (table models) or r outside [A, A_u] (explicit parameters).
            Such samples are outside model validity: they are continued as an undamped
            harmonic oscillation at their current radius (lambda = 0) so values stay finite.
    """

    theta_trim: NDArray[np.float64]
    theta_rel: NDArray[np.float64]
    radius: NDArray[np.float64]
    amplitude_target: NDArray[np.float64]
    amplitude_from: NDArray[np.float64]
    omega: NDArray[np.float64]
    k: NDArray[np.float64]
    psi: NDArray[np.float64]
    envelope_tanh: NDArray[np.float64]
    tau: NDArray[np.float64]
    phi: NDArray[np.float64]
    chi: NDArray[np.float64]
    lam: NDArray[np.float64]
    mu: NDArray[np.float64]
    theta_ddot: NDArray[np.float64]
    valid: NDArray[np.bool_]
    on_set: NDArray[np.bool_]
    divergent: NDArray[np.bool_]


@dataclass(frozen=True)
class PredictionResult:
    """One-step-ahead prediction.

    Attributes:
        theta: Predicted absolute pitch angle (rad).
        theta_dot: Predicted pitch rate (rad/s).
        valid: The starting state was inside the model.
        estimate: Envelope state at the start of the step.
    """

    theta: NDArray[np.float64]
    theta_dot: NDArray[np.float64]
    valid: NDArray[np.bool_]
    estimate: EstimatorResult


@dataclass(frozen=True)
class SimulationResult:
    """A simulated time history; arrays of shape (n_steps + 1,) or (n_steps + 1, N).

    Attributes:
        t: Time (s), shape (n_steps + 1,).
        delta_e: Tailplane angle (rad); nan for explicit-parameter runs.
        theta: Absolute pitch angle (rad).
        q: Pitch rate (rad/s).
        theta_ddot: Pitch acceleration (rad/s^2).
        amplitude_target: Target amplitude A in force at each sample (rad).
        valid: Sample inside model validity.
    """

    t: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    theta_ddot: NDArray[np.float64]
    amplitude_target: NDArray[np.float64]
    valid: NDArray[np.bool_]


@dataclass(frozen=True)
class Attractor:
    """A stable invariant set.

    Attributes:
        kind: ``'fixed_point'`` or ``'limit_cycle'``.
        centre: Pitch angle it is centred on, the trim (rad).
        amplitude: Amplitude (rad); 0 for a fixed point.
    """

    kind: str
    centre: float
    amplitude: float


@dataclass(frozen=True)
class RigConstants:
    """Constants of the pitch equation of motion I theta_ddot = q_bar S c C_m.

    Attributes:
        pitch_inertia: I (kg m^2).
        density: Air density rho (kg/m^3).
        speed: Airspeed V (m/s).
        wing_area: S (m^2).
        chord: Mean aerodynamic chord c (m).
    """

    pitch_inertia: float
    density: float
    speed: float
    wing_area: float
    chord: float

    @classmethod
    def from_config(cls, rig: RigConfig) -> RigConstants:
        """The constants of a rig configuration (its model geometry and tunnel air)."""
        return cls(pitch_inertia=rig.model.pitch_inertia, density=rig.air.density,
                   speed=rig.air.speed, wing_area=rig.model.wing_area, chord=rig.model.chord)

    @property
    def cm_per_theta_ddot(self) -> float:
        """I / (½ ρ V² S c): C_m per unit θ̈, s²/rad."""
        return self.pitch_inertia / (0.5 * self.density * self.speed ** 2 * self.wing_area
                                     * self.chord)

ParametersOfTime = Callable[[float], EnvelopeParameters]


class _EnvelopeState(TypedDict):
    """What ``_solve`` finds for N samples: the fields of EstimatorResult it owns, each (N,)."""

    radius: NDArray[np.float64]
    psi: NDArray[np.float64]
    lam: NDArray[np.float64]
    mu: NDArray[np.float64]
    theta_ddot: NDArray[np.float64]
    chi: NDArray[np.float64]
    envelope_tanh: NDArray[np.float64]
    tau: NDArray[np.float64]
    phi: NDArray[np.float64]
    valid: NDArray[np.bool_]
    on_set: NDArray[np.bool_]


# -- core --------------------------------------------------------------------------------------


def _lam(psi: NDArray[np.float64], a: NDArray[np.float64], a_u: NDArray[np.float64],
         kd: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    # Product form avoids cancellation near the sets; p == 0 (a set at 0) has the finite limit
    # (K/Delta)(Psi - s) even at Psi = 0.
    safe = np.where(psi > 0.0, psi, 1.0)
    return kd * np.where(p == 0.0, psi - a - a_u, (psi - a) * (psi - a_u) / safe)


def _solve(theta_rel: NDArray[np.float64], theta_dot: NDArray[np.float64],
           a: NDArray[np.float64], a_u: NDArray[np.float64], k: NDArray[np.float64],
           omega: NDArray[np.float64], usable: NDArray[np.bool_]) -> _EnvelopeState:
    """Envelope state from (theta_rel, theta_dot) for given A, A_u; all arrays (N,)."""
    r = np.sqrt(theta_rel * theta_rel + (theta_dot / omega) ** 2)
    lo = np.minimum(a, a_u)
    hi = np.maximum(a, a_u)
    delta = 0.5 * (a_u - a)
    p = a * a_u
    # Delta = 0 is a pure harmonic oscillator: Psi = r for any state.
    harmonic = usable & ~(hi - lo > _REL_TOL * hi)
    inside = usable & ~harmonic & (r > lo) & (r < hi)
    on_set = usable & ~harmonic & ((r == lo) | (r == hi))
    valid = inside | on_set | harmonic
    kd = np.where(inside, k / np.where(delta == 0.0, 1.0, delta), 0.0)

    om2 = omega * omega
    x = r.copy()
    if np.any(inside):
        # G(lo) < 0 < G(hi) (lambda = 0 at a set; at Psi = 0 G <= 0), so the bracket is kept
        # and a Newton step leaving it is replaced by bisection.
        b_lo = np.where(inside, lo, r)
        b_hi = np.where(inside, hi, r)
        tol = np.where(inside, _REL_TOL * hi, np.inf)
        for _ in range(_MAX_ITER):
            lam = _lam(x, a, a_u, kd, p)
            e = theta_dot - lam * theta_rel
            g = om2 * (x * x - theta_rel * theta_rel) - e * e
            safe = np.where(x > 0.0, x, 1.0)
            dg = 2.0 * om2 * x + 2.0 * e * theta_rel * kd * (1.0 - p / (safe * safe))
            neg = g < 0.0
            b_lo = np.where(neg, x, b_lo)
            b_hi = np.where(neg, b_hi, x)
            xn = x - g / np.where(dg != 0.0, dg, 1.0)
            ok = (xn >= b_lo) & (xn <= b_hi) & (dg > 0.0)
            xn = np.where(ok, xn, 0.5 * (b_lo + b_hi))
            xn = np.where(inside & (g != 0.0), xn, x)
            step = np.abs(xn - x)
            x = xn
            if np.all(step <= tol):
                break
    psi = x
    lam = np.where(inside, _lam(psi, a, a_u, kd, p), 0.0)
    mu = np.where(inside, kd * (2.0 * psi - a - a_u) * lam, 0.0)
    theta_ddot = -om2 * theta_rel + 2.0 * lam * theta_dot + (mu - 2.0 * lam * lam) * theta_rel
    # Dividing both atan2 arguments by Psi > 0 would not change the angle, and Psi may be 0.
    chi = np.arctan2(theta_rel, (theta_dot - lam * theta_rel) / omega)
    t_env = np.where(inside, (a_u - psi) / np.where(delta == 0.0, 1.0, delta) - 1.0, 1.0)
    t_env = np.where(on_set & (r == a_u) & (r != a), -1.0, np.clip(t_env, -1.0, 1.0))
    with np.errstate(divide='ignore'):
        tau = np.arctanh(t_env) / k
    finite = np.isfinite(tau) & inside
    phi = np.where(finite, chi - omega * np.where(finite, tau, 0.0), np.nan)
    return {
        'radius': r, 'psi': psi, 'lam': lam, 'mu': mu, 'theta_ddot': theta_ddot, 'chi': chi,
        'envelope_tanh': t_env, 'tau': tau, 'phi': phi, 'valid': valid, 'on_set': on_set,
    }


def _solve_scalar(theta_rel: float, theta_dot: float, a: float, a_u: float, k: float,
                  omega: float, usable: bool) -> _EnvelopeState:
    """``_solve`` for one sample in plain floats (numpy overhead dominates at N = 1)."""
    r = math.sqrt(theta_rel * theta_rel + (theta_dot / omega) ** 2)
    lo, hi = min(a, a_u), max(a, a_u)
    delta = 0.5 * (a_u - a)
    p = a * a_u
    harmonic = usable and not (hi - lo > _REL_TOL * hi)
    inside = usable and not harmonic and lo < r < hi
    on_set = usable and not harmonic and (r == lo or r == hi)
    kd = k / delta if inside else 0.0

    def lam_of(x: float) -> float:
        if p == 0.0:
            return kd * (x - a - a_u)
        return kd * (x - a) * (x - a_u) / x

    om2 = omega * omega
    x = r
    if inside:
        b_lo, b_hi = lo, hi
        tol = _REL_TOL * hi
        for _ in range(_MAX_ITER):
            e = theta_dot - lam_of(x) * theta_rel
            g = om2 * (x * x - theta_rel * theta_rel) - e * e
            if g == 0.0:
                break
            safe = x if x > 0.0 else 1.0
            dg = 2.0 * om2 * x + 2.0 * e * theta_rel * kd * (1.0 - p / (safe * safe))
            if g < 0.0:
                b_lo = x
            else:
                b_hi = x
            xn = x - g / dg if dg > 0.0 else b_lo - 1.0
            if not b_lo <= xn <= b_hi:
                xn = 0.5 * (b_lo + b_hi)
            step = abs(xn - x)
            x = xn
            if step <= tol:
                break
    psi = x
    lam = lam_of(psi) if inside else 0.0
    mu = kd * (2.0 * psi - a - a_u) * lam if inside else 0.0
    theta_ddot = -om2 * theta_rel + 2.0 * lam * theta_dot + (mu - 2.0 * lam * lam) * theta_rel
    chi = math.atan2(theta_rel, (theta_dot - lam * theta_rel) / omega)
    t_env = min(max((a_u - psi) / delta - 1.0, -1.0), 1.0) if inside else 1.0
    if on_set and r == a_u and r != a:
        t_env = -1.0
    if abs(t_env) < 1.0:
        tau = math.atanh(t_env) / k
    else:
        tau = math.copysign(math.inf, t_env)
    phi = chi - omega * tau if inside and math.isfinite(tau) else math.nan
    return {
        'radius': np.array([r]), 'psi': np.array([psi]), 'lam': np.array([lam]),
        'mu': np.array([mu]), 'theta_ddot': np.array([theta_ddot]), 'chi': np.array([chi]),
        'envelope_tanh': np.array([t_env]), 'tau': np.array([tau]), 'phi': np.array([phi]),
        'valid': np.array([inside or on_set or harmonic]), 'on_set': np.array([on_set]),
    }


def _solve_any(theta_rel: NDArray[np.float64], theta_dot: NDArray[np.float64],
               a: NDArray[np.float64], a_u: NDArray[np.float64], k: NDArray[np.float64],
               omega: NDArray[np.float64], usable: NDArray[np.bool_]) -> _EnvelopeState:
    if theta_rel.size == 1:
        return _solve_scalar(float(theta_rel[0]), float(theta_dot[0]), float(a[0]),
                             float(a_u[0]), float(k[0]), float(omega[0]), bool(usable[0]))
    return _solve(theta_rel, theta_dot, a, a_u, k, omega, usable)


def _result(theta_trim: NDArray[np.float64], theta_rel: NDArray[np.float64],
            a: NDArray[np.float64], a_u: NDArray[np.float64], k: NDArray[np.float64],
            omega: NDArray[np.float64], divergent: NDArray[np.bool_],
            out: _EnvelopeState) -> EstimatorResult:
    return EstimatorResult(
        theta_trim=theta_trim, theta_rel=theta_rel, radius=out['radius'],
        amplitude_target=a, amplitude_from=a_u, omega=omega, k=k, psi=out['psi'],
        envelope_tanh=out['envelope_tanh'], tau=out['tau'], phi=out['phi'], chi=out['chi'],
        lam=out['lam'], mu=out['mu'], theta_ddot=out['theta_ddot'], valid=out['valid'],
        on_set=out['on_set'], divergent=divergent,
    )


def _as_1d(*values: ArrayLike) -> list[NDArray[np.float64]]:
    arrays = np.broadcast_arrays(*[np.atleast_1d(np.asarray(v, dtype=float)) for v in values])
    return [np.ascontiguousarray(x).ravel() for x in arrays]


def solve_envelope(theta: ArrayLike, theta_dot: ArrayLike,
                   parameters: EnvelopeParameters) -> EstimatorResult:
    """Envelope state and Eq. 4 acceleration for explicitly given A and A_u.

    Psi is the root of G(Psi) = omega^2 (Psi^2 - theta_rel^2) - (theta_dot - lambda(Psi)
    theta_rel)^2 in the open bracket between A and A_u (safeguarded Newton, all samples at
    once). A state with r outside [min(A, A_u), max(A, A_u)] is flagged divergent.

    Args:
        theta: Absolute pitch angle (rad), scalar or (N,).
        theta_dot: Pitch rate (rad/s), scalar or (N,).
        parameters: Trim, A, A_u, K, omega, each broadcastable to (N,).

    Returns:
        The envelope state, arrays of shape (N,).
    """
    th, thd, trim, a, a_u, k, om = _as_1d(theta, theta_dot, parameters.theta_trim,
                                          parameters.a, parameters.a_u, parameters.k,
                                          parameters.omega)
    rel = th - trim
    usable = np.isfinite(a) & np.isfinite(a_u)
    out = _solve_any(rel, thd, a, a_u, k, om, usable)
    return _result(trim, rel, a, a_u, k, om, ~out['valid'], out)


def select_envelope(theta_rel: ArrayLike, theta_dot: ArrayLike,
                    parameters: ModelParameters) -> tuple[NDArray[np.float64],
                                                          NDArray[np.float64],
                                                          NDArray[np.bool_]]:
    """The A_u rule: the two consecutive invariant sets that bracket the state.

    Args:
        theta_rel: Pitch angle relative to trim (rad), (N,).
        theta_dot: Pitch rate (rad/s), (N,).
        parameters: Model parameters of length N (or 1, broadcast).

    Returns:
        (A, A_u, divergent): the stable set of the pair (target, rad), the unstable one (origin,
        rad), and whether r >= a_max (then A is nan and A_u = a_max).
    """
    rel, thd = _as_1d(theta_rel, theta_dot)
    n = rel.size
    sets = parameters.sets
    if n == 1 and sets.count.size == 1:
        return _select_scalar(float(rel[0]), float(thd[0]), float(parameters.omega[0]),
                              sets.amplitudes[0].tolist(), int(sets.count[0]))
    omega = np.broadcast_to(parameters.omega, (n,))
    r = np.sqrt(rel * rel + (thd / omega) ** 2)
    amps = np.broadcast_to(sets.amplitudes, (n, sets.amplitudes.shape[1]))
    count = np.broadcast_to(sets.count, (n,))
    # Index of the largest set with amplitude <= r (the fixed point at 0 always qualifies).
    j = np.count_nonzero(amps <= r[:, None], axis=1) - 1
    m = amps.shape[1]
    lower = np.take_along_axis(amps, j[:, None], axis=1)[:, 0]
    upper = np.take_along_axis(amps, np.minimum(j + 1, m - 1)[:, None], axis=1)[:, 0]
    divergent = j >= count - 1
    lower_stable = (count - 1 - j) % 2 == 1
    a = np.where(divergent, np.nan, np.where(lower_stable, lower, upper))
    a_u = np.where(divergent, lower, np.where(lower_stable, upper, lower))
    return a, a_u, divergent


def _select_scalar(rel: float, thd: float, omega: float, amps: list[float],
                   count: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                    NDArray[np.bool_]]:
    r = math.sqrt(rel * rel + (thd / omega) ** 2)
    j = sum(1 for x in amps if x <= r) - 1
    lower = amps[j]
    if j >= count - 1:
        return np.array([np.nan]), np.array([lower]), np.array([True])
    upper = amps[j + 1]
    if (count - 1 - j) % 2 == 1:
        return np.array([lower]), np.array([upper]), np.array([False])
    return np.array([upper]), np.array([lower]), np.array([False])


def estimate(model: EnvelopeModel, theta: ArrayLike, theta_dot: ArrayLike,
             delta_e: ArrayLike) -> EstimatorResult:
    """Per-step estimator: envelope state and acceleration of N samples at once.

    Args:
        model: The table (or any ``EnvelopeModel``).
        theta: Absolute pitch angle (rad), scalar or (N,).
        theta_dot: Pitch rate (rad/s), scalar or (N,).
        delta_e: Tailplane angle (rad), scalar or (N,). A scalar is looked up once.

    Returns:
        The envelope state, arrays of shape (N,).

    Raises:
        TableError: delta_e outside the table without an extrapolation policy.
    """
    de = np.asarray(delta_e, dtype=float)
    params = model.parameters_at(de.ravel() if de.size == 1 else de)
    th, thd = _as_1d(theta, theta_dot)
    n = max(th.size, params.omega.size)
    th = np.broadcast_to(th, (n,))
    thd = np.broadcast_to(thd, (n,))
    trim = np.broadcast_to(params.theta_trim, (n,))
    k = np.broadcast_to(params.k, (n,))
    om = np.broadcast_to(params.omega, (n,))
    rel = th - trim
    a, a_u, divergent = select_envelope(rel, thd, params)
    out = _solve_any(rel, thd, a, a_u, k, om, ~divergent)
    return _result(trim, rel, a, a_u, k, om, divergent, out)


def _advance(est: EstimatorResult,
             dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact frozen-parameter flow over dt; returns (theta_rel, theta_dot) after the step."""
    a = est.amplitude_target
    a_u = est.amplitude_from
    k = est.k
    om = est.omega
    # Psi is constant where the state sits on a set or outside the model (harmonic fallback).
    moving = est.valid & ~est.on_set & (est.envelope_tanh > -1.0) & (est.envelope_tanh < 1.0)
    h = np.tanh(k * dt)
    t0 = est.envelope_tanh
    t1 = (t0 + h) / (1.0 + t0 * h)
    delta = 0.5 * (a_u - a)
    psi = np.where(moving, a_u - delta * (1.0 + t1), est.psi)
    chi = est.chi + om * dt
    theta = psi * np.sin(chi)
    kd = np.where(moving, k / np.where(delta == 0.0, 1.0, delta), 0.0)
    lam = np.where(moving, _lam(psi, a, a_u, kd, a * a_u), 0.0)
    theta_dot = psi * om * np.cos(chi) + lam * theta
    return theta, theta_dot


def predict_next(theta: ArrayLike, theta_dot: ArrayLike, delta_e: ArrayLike, dt: float,
                 model: EnvelopeModel) -> PredictionResult:
    """One-step-ahead prediction with the parameters frozen over the step.

    Args:
        theta: Absolute pitch angle (rad), scalar or (N,).
        theta_dot: Pitch rate (rad/s), scalar or (N,).
        delta_e: Tailplane angle (rad), scalar or (N,).
        dt: Step (s).
        model: The table (or any ``EnvelopeModel``).

    Returns:
        State after dt (trim of the starting delta_e) and the starting envelope state.
    """
    est = estimate(model, theta, theta_dot, delta_e)
    rel, thd = _advance(est, dt)
    return PredictionResult(est.theta_trim + rel, thd, est.valid, est)


# -- time histories ----------------------------------------------------------------------------


def _delta_e_sequence(delta_e: ArrayLike | Callable[[float], ArrayLike],
                      t: NDArray[np.float64]) -> list[ArrayLike]:
    if callable(delta_e):
        return [delta_e(float(ti)) for ti in t]
    d = np.asarray(delta_e, dtype=float)
    if d.ndim == 0:
        return [d] * t.size
    if d.shape[0] not in (t.size, t.size - 1):
        raise ValueError(f'delta_e: need {t.size - 1} or {t.size} values (one per step), got '
                         f'{d.shape[0]}')
    seq = list(d)
    if len(seq) == t.size - 1:
        seq.append(seq[-1])
    return seq


def _pack(t: NDArray[np.float64], de: Sequence[ArrayLike], theta: list[NDArray[np.float64]],
          q: list[NDArray[np.float64]], acc: list[NDArray[np.float64]],
          amp: list[NDArray[np.float64]], valid: list[NDArray[np.bool_]],
          scalar: bool) -> SimulationResult:
    def stack(xs: Sequence[NDArray[_ScalarT]]) -> NDArray[_ScalarT]:
        arr: NDArray[_ScalarT] = np.array(xs)
        return arr[:, 0] if scalar and arr.ndim == 2 else arr

    de_arr = np.array([np.broadcast_to(np.asarray(d, dtype=float), np.shape(theta[0]))
                       for d in de])
    return SimulationResult(t, stack(list(de_arr)), stack(theta), stack(q), stack(acc),
                            stack(amp), stack(valid))


def simulate(model: EnvelopeModel, theta0: ArrayLike, theta_dot0: ArrayLike,
             delta_e: ArrayLike | Callable[[float], ArrayLike], dt: float,
             n_steps: int) -> SimulationResult:
    """Time history by the per-step method: exact frozen-parameter flow, re-estimated each step.

    The tables and the A/A_u selection are re-evaluated from the new state every step, so
    discontinuous parameter changes and crossings of unstable sets are followed.

    Args:
        model: The table (or any ``EnvelopeModel``).
        theta0: Initial absolute pitch angle (rad), scalar or (N,) for a batch.
        theta_dot0: Initial pitch rate (rad/s), scalar or (N,).
        delta_e: Tailplane angle (rad): a scalar, one value per step (n_steps or n_steps + 1),
            or a function of time t (s).
        dt: Step (s).
        n_steps: Number of steps.

    Returns:
        The time history, n_steps + 1 samples.
    """
    t = np.arange(n_steps + 1, dtype=np.float64) * dt
    de = _delta_e_sequence(delta_e, t)
    scalar = np.ndim(theta0) == 0 and np.ndim(theta_dot0) == 0
    th, thd = _as_1d(theta0, theta_dot0)
    out_th, out_q, out_acc, out_amp, out_valid = [], [], [], [], []
    for i in range(n_steps + 1):
        est = estimate(model, th, thd, de[i])
        out_th.append(est.theta_trim + est.theta_rel)
        out_q.append(np.array(np.broadcast_to(thd, est.theta_rel.shape)))
        out_acc.append(est.theta_ddot)
        out_amp.append(est.amplitude_target)
        out_valid.append(est.valid)
        if i < n_steps:
            rel, thd = _advance(est, dt)
            th = est.theta_trim + rel
    return _pack(t, de, out_th, out_q, out_acc, out_amp, out_valid, scalar)


def _parameters_function(parameters: EnvelopeParameters | ParametersOfTime) -> ParametersOfTime:
    if isinstance(parameters, EnvelopeParameters):
        return lambda _t: parameters
    return parameters


def simulate_explicit(parameters: EnvelopeParameters | ParametersOfTime, theta0: ArrayLike,
                      theta_dot0: ArrayLike, dt: float, n_steps: int) -> SimulationResult:
    """Per-step method with explicitly given A, A_u, K, omega (no table, no A_u rule).

    Used to reproduce the paper's Fig. 10 (A switched from 5 to 0 deg at t = 5 s).

    Args:
        parameters: Fixed parameters, or a function of time t (s) returning them.
        theta0: Initial absolute pitch angle (rad), scalar or (N,).
        theta_dot0: Initial pitch rate (rad/s), scalar or (N,).
        dt: Step (s).
        n_steps: Number of steps.

    Returns:
        The time history (``delta_e`` is nan).
    """
    fn = _parameters_function(parameters)
    t = np.arange(n_steps + 1, dtype=np.float64) * dt
    scalar = np.ndim(theta0) == 0 and np.ndim(theta_dot0) == 0
    th, thd = _as_1d(theta0, theta_dot0)
    out_th, out_q, out_acc, out_amp, out_valid = [], [], [], [], []
    for i in range(n_steps + 1):
        est = solve_envelope(th, thd, fn(float(t[i])))
        out_th.append(est.theta_trim + est.theta_rel)
        out_q.append(thd)
        out_acc.append(est.theta_ddot)
        out_amp.append(est.amplitude_target)
        out_valid.append(est.valid)
        if i < n_steps:
            rel, thd = _advance(est, dt)
            th = est.theta_trim + rel
    return _pack(t, [np.nan] * t.size, out_th, out_q, out_acc, out_amp, out_valid, scalar)


def simulate_direct_eq4(parameters: EnvelopeParameters | ParametersOfTime, theta0: ArrayLike,
                        theta_dot0: ArrayLike, dt: float, n_steps: int) -> SimulationResult:
    """Reference: RK4 integration of the printed, time-explicit Eq. 4 from one initial state.

    The envelope clock tau_0 and phase chi_0 are solved once from the initial state; then

        theta_ddot = -omega^2 theta - 2 K Delta omega cos(chi) sech^2(K t_m)
                     + 2 K^2 Delta sin(chi) sech^2(K t_m) tanh(K t_m),

    with t_m = tau_0 + t and chi = chi_0 + omega t, is integrated with the parameters read at
    each t but the clock never reset. Along the analytic envelope this is exact; once the
    envelope has converged (sech^2 -> 0) a change of A has no effect, which is why the paper
    rejects it (Fig. 10: it keeps oscillating at 5 deg after A drops to 0).

    Args:
        parameters: Fixed parameters, or a function of time t (s) returning them (scalars).
        theta0: Initial absolute pitch angle (rad), scalar.
        theta_dot0: Initial pitch rate (rad/s), scalar.
        dt: Step (s).
        n_steps: Number of steps.

    Returns:
        The time history (``delta_e`` is nan).
    """
    fn = _parameters_function(parameters)
    est0 = solve_envelope(theta0, theta_dot0, fn(0.0))
    tau0 = float(est0.tau[0])
    chi0 = float(est0.chi[0])

    def coefficients(t: float) -> tuple[float, float, float]:
        prm = fn(t)
        k = float(np.asarray(prm.k))
        om = float(np.asarray(prm.omega))
        delta = 0.5 * (float(np.asarray(prm.a_u)) - float(np.asarray(prm.a)))
        if not math.isfinite(tau0):
            return om, 0.0, float(np.asarray(prm.theta_trim))
        th_k = math.tanh(k * (tau0 + t))
        sech2 = 1.0 - th_k * th_k
        chi = chi0 + om * t
        forcing = -2.0 * k * delta * om * math.cos(chi) * sech2 \
            + 2.0 * k * k * delta * math.sin(chi) * sech2 * th_k
        return om, forcing, float(np.asarray(prm.theta_trim))

    def accel(t: float, x: float) -> float:
        om, forcing, _ = coefficients(t)
        return -om * om * x + forcing

    t = np.arange(n_steps + 1, dtype=np.float64) * dt
    x = float(est0.theta_rel[0])
    v = float(np.asarray(theta_dot0, dtype=float))
    out_th, out_q, out_acc = [], [], []
    for i in range(n_steps + 1):
        ti = float(t[i])
        trim = coefficients(ti)[2]
        out_th.append(x + trim)
        out_q.append(v)
        out_acc.append(accel(ti, x))
        if i == n_steps:
            break
        k1x, k1v = v, accel(ti, x)
        k2x, k2v = v + 0.5 * dt * k1v, accel(ti + 0.5 * dt, x + 0.5 * dt * k1x)
        k3x, k3v = v + 0.5 * dt * k2v, accel(ti + 0.5 * dt, x + 0.5 * dt * k2x)
        k4x, k4v = v + dt * k3v, accel(ti + dt, x + dt * k3x)
        x += dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        v += dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    nan = np.full(t.size, np.nan)
    return SimulationResult(t, nan, np.array(out_th, dtype=float), np.array(out_q, dtype=float),
                            np.array(out_acc, dtype=float),
                            nan.copy(), np.ones(t.size, dtype=bool))


# -- analysis helpers --------------------------------------------------------------------------


def vector_field(model: EnvelopeModel, theta: ArrayLike, theta_dot: ArrayLike,
                 delta_e: ArrayLike) -> NDArray[np.float64]:
    """The autonomous ODE theta_ddot = F(theta, theta_dot; delta_e) the model defines.

    F is Eq. 4 with Psi, A and A_u recovered from the state itself, so (theta, theta_dot) is a
    closed 2-D system whose equilibria and periodic orbits are the tabulated sets (for
    numerical continuation). F is continuous inside each annulus between consecutive sets and
    generally not smooth across a set or a bifurcation location. Outside a_max it is the
    undamped harmonic fallback (see ``EstimatorResult.divergent``).

    Args:
        model: The table (or any ``EnvelopeModel``).
        theta: Absolute pitch angle (rad), scalar or (N,).
        theta_dot: Pitch rate (rad/s), scalar or (N,).
        delta_e: Tailplane angle (rad), scalar or (N,).

    Returns:
        theta_ddot (rad/s^2), shape (N,).
    """
    return estimate(model, theta, theta_dot, delta_e).theta_ddot


def attractors(model: EnvelopeModel, delta_e: float) -> list[Attractor]:
    """Stable fixed points and stable limit cycles at one delta_e.

    Args:
        model: The table (or any ``EnvelopeModel``).
        delta_e: Tailplane angle (rad).

    Returns:
        The attractors, by increasing amplitude.
    """
    p = model.parameters_at(float(delta_e))
    n = int(p.sets.count[0])
    centre = float(p.theta_trim[0])
    out = []
    for amp, stable in zip(p.sets.amplitudes[0, :n], p.sets.stable[0, :n]):
        if stable:
            kind = 'fixed_point' if amp == 0.0 else 'limit_cycle'
            out.append(Attractor(kind, centre, float(amp)))
    return out


def pitching_moment_coefficient(theta_ddot: ArrayLike, pitch_inertia: float, density: float,
                                speed: float, wing_area: float,
                                chord: float) -> NDArray[np.float64]:
    """Eq. 26: C_m = I theta_ddot / (1/2 rho V^2 S c).

    Args:
        theta_ddot: Pitch acceleration (rad/s^2).
        pitch_inertia: I (kg m^2).
        density: rho (kg/m^3).
        speed: V (m/s).
        wing_area: S (m^2).
        chord: Mean aerodynamic chord c (m).

    Returns:
        Pitching-moment coefficient (dimensionless).
    """
    q_bar = 0.5 * density * speed * speed
    return pitch_inertia * np.asarray(theta_ddot, dtype=float) / (q_bar * wing_area * chord)

