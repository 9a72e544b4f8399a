"""Amplitude-phase oscillator plants of the 1-DOF pitch rig, with analytic bifurcations.

Test plants for the sweep analysis whose structure differs from ``Plant1Dof``'s energy-radius
damping law. The pitch angle about the trim is the real part of a complex amplitude
``z = x + i y`` that rotates at the pitch frequency and grows or decays by a growth law
``g(|z|²; δe)`` chosen by each plant::

    ż = (g(|z|²; δe) + i ω(δe)) z,        θ = θ_trim(δe) + x

(``plant_stuart_landau``: the Hopf normal form; ``plant_tanh_envelope``: the envelope law of
the tanh-envelope limit-cycle model). The amplitude ``a = |z|`` obeys ``ȧ = a g(a²)`` whatever
the phase, so at fixed δe every positive root a² of g is a circle ``|z| = a``, an exact periodic
orbit, harmonic at ω, of amplitude a in θ about the trim, stable iff ``d(a g)/da < 0`` there;
the fixed point z = 0 has the eigenvalues ``g(0) ± iω``. Invariant sets, stabilities and rates
are therefore closed-form: ``ground_truth()``.

Coordinates and pitch rate. The state is ``[θ, q, y]``: θ and y are integrated, with the
relative angle ``x = θ + α_g − θ_trim(δe)`` (α_g the α gust, exactly as in ``Plant1Dof``), and

    θ̇ = s² g x − ω y,        ẏ = s² (ω x + g y) + (σ_a / ω) ξ(t),        s = V / V_o.

``q`` is ``θ̇`` evaluated on the state, so it is exactly the derivative of the θ trajectory
(stored with the state so that sensors can read it). θ, being integrated, stays continuous when
δe or the gust change: the trim moves the equilibrium as a pitching moment would, it does not
move the model. q changes at such an input change only through ``s² g x`` (g, s and x
stepping with the inputs): on the shipped rigs by 0.1-0.3 deg/s rms over a sweep with the
tunnel turbulence, a few deg/s at the stiffest cycles, about the rate gyro's noise. At s = 1 and
α_g = 0 this is ż above exactly. Elimination of y gives the pitch acceleration
``q̇ = s² [−(ω² + s² g²) x + 2 g q + ġ x] − σ_a ξ``: stiffness and damping scale with
(V/V_o)², as ``Plant1Dof``'s aerodynamic moment does, and ξ is a white pitch-acceleration
(moment) disturbance of density ``σ_a`` (``acceleration_noise``, rad s⁻² Hz⁻½), which keeps θ
continuously differentiable. Over a step of length dt the noise is held at ``ξ_k / √dt`` with
``ξ_k`` standard normal (the increment of y has variance ``σ² dt``). These plants have no
gimbal stops: every growth law used here is bounded (g < 0 at large amplitude or zero beyond the
outermost set), so the motion stays near its cycles; the firmware's θ limit still applies.

``OscillatorPlant.integrate`` is the fast path of the offline simulator: the same RK4 in plain
floats, with the coefficients of every step computed vectorised beforehand (about 1 s per
simulated hour at 100 Hz for the Stuart-Landau plants, 2 s for the tanh-envelope plant).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Generic, Literal, Protocol, TypeVar

import numpy as np

from psr_ros.core.emulation.plant_energy_radius import (
    BifurcationPoint,
    GroundTruth1Dof,
    Gust,
    InvariantSet,
    _Reader,
    _Table,
)
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import ArrayLike, NDArray

__all__ = [
    'AnyOscillatorPlant',
    'OscillatorCoefficients',
    'OscillatorGroundTruth',
    'OscillatorPlant',
]

_DEG = math.pi / 180.0
PATH = 'rig.plant_1dof'
"""Key path of the plant section, for error messages."""

# A growth law evaluated in plain floats: g(|z|², step index).
FastGrowth = Callable[[float, int], float]


class OscillatorCoefficients(Protocol):
    """What every plant's parameter functions at δe have (its own NamedTuple adds the rest)."""

    @property
    def trim(self) -> NDArray[np.float64]: ...

    @property
    def omega(self) -> NDArray[np.float64]: ...


Coefficients = TypeVar('Coefficients', bound=OscillatorCoefficients)


class OscillatorPlant(ABC, Generic[Coefficients]):
    """Base of the amplitude-phase plants (see the module docstring for the equations).

    Subclasses give the growth law (``coefficients``, ``growth``, ``fast_growth``) and the
    analytic invariant sets (``invariant_sets``, ``ground_truth``). States are ``[θ, q, y]``
    (rad, rad/s, rad), shape (3,) or (3, N); δe (rad) broadcasts against ``state[0]``.

    Attributes:
        acceleration_noise: σ_a, density of the white pitch-acceleration disturbance,
            rad s⁻² Hz⁻½.
        speed: Nominal tunnel speed V_o, m/s.
        source: Configuration file, for messages.
    """

    def __init__(self, *, acceleration_noise: float, speed: float,
                 source: Path | str | None = None) -> None:
        self.acceleration_noise = acceleration_noise
        self.speed = speed
        self.source = source

    # ---- what a growth law provides ------------------------------------------------------

    @abstractmethod
    def trim(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Trim (fixed-point) pitch angle θ_trim(δe), rad."""

    @abstractmethod
    def omega(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Pitch frequency ω(δe) of the fixed point and of every cycle, rad/s."""

    @abstractmethod
    def coefficients(self, delta_e: ArrayLike) -> Coefficients:
        """Parameter functions at δe (a NamedTuple with at least ``trim`` and ``omega``)."""

    @abstractmethod
    def growth(self, r2: ArrayLike, coef: Coefficients) -> NDArray[np.float64]:
        """Growth rate g(|z|²) with the coefficients of ``coefficients``, 1/s (vectorised)."""

    @abstractmethod
    def fast_growth(self, coef: Coefficients) -> FastGrowth:
        """g(|z|², i) in plain floats, for the coefficients of a 1-D array of steps."""

    @abstractmethod
    def invariant_sets(self, delta_e: float) -> tuple[InvariantSet, ...]:
        """Fixed point and cycles at one δe, exact, sorted by amplitude."""

    @abstractmethod
    def ground_truth(self) -> OscillatorGroundTruth:
        """The exact bifurcation structure a sweep analysis must recover."""

    # ---- states ------------------------------------------------------------------------------

    def initial_state(self, delta_e: float) -> NDArray[np.float64]:
        """At rest at the trim of δe: ``[θ_trim, 0, 0]``."""
        return np.array([float(self.trim(delta_e)), 0.0, 0.0])

    def state_from(self, theta: float, q: float, delta_e: float) -> NDArray[np.float64]:
        """The state with pitch angle θ and pitch rate q at δe (no gust).

        y solves ``ω y = g(x² + y²) x − q``, found by fixed-point iteration from ``−q/ω``
        (a contraction wherever the growth varies slowly on the scale of ω).

        Raises:
            InputError: If the iteration does not converge (a rate far outside the plant's
                range of motion).
        """
        c = self.coefficients(float(delta_e))
        x = float(theta) - float(c.trim)
        om = float(c.omega)
        y = -float(q) / om
        for _ in range(200):
            y_new = (float(self.growth(x * x + y * y, c)) * x - float(q)) / om
            if abs(y_new - y) <= 1e-15 + 1e-13 * abs(y):
                return np.array([float(theta), float(q), y_new])
            y = y_new
        raise InputError(f'{type(self).__name__}.state_from: no state has θ = {theta!r} rad, '
                         f'q = {q!r} rad/s at δe = {delta_e!r} rad; start nearer the trim')

    def _derivative(self, th: Any, y: Any, c: Coefficients, s2: Any, tr: Any,
                    force: Any) -> tuple[Any, Any]:
        x = th - tr
        g = self.growth(x * x + y * y, c)
        return s2 * g * x - c.omega * y, s2 * (c.omega * x + g * y) + force

    def noise_scale(self, omega: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Multiplier of a standard-normal draw: the forcing of ẏ held over one step, rad/s."""
        return self.acceleration_noise / (np.asarray(omega, float) * math.sqrt(dt))

    def step(self, state: ArrayLike, delta_e: ArrayLike, dt: float, gust: Gust | None = None,
             noise: ArrayLike | None = None,
             coef: Coefficients | None = None) -> NDArray[np.float64]:
        """Advance by dt with fixed-step RK4, δe, the gust and the noise held over the step.

        Args:
            state: [θ, q, y] (rad, rad/s, rad), shape (3,) or (3, ...); q is not used (it is
                recomputed from θ and y).
            delta_e: Tailplane angle acting over the step, rad.
            dt: Step, s.
            gust: Disturbance over the step, or None.
            noise: Standard-normal draw(s) of the acceleration disturbance for the step, or
                None for a noise-free step.
            coef: ``coefficients(delta_e)`` computed once by the caller.

        Returns:
            The new state [θ, q, y], q = θ̇ at the end of the step.
        """
        c = self.coefficients(delta_e) if coef is None else coef
        x = np.asarray(state, float)
        th, y = x[0], x[2]
        ratio, alpha = (1.0, 0.0) if gust is None else (gust.airspeed_ratio, gust.alpha)
        s2 = np.asarray(ratio, float) ** 2
        tr = c.trim - alpha
        force = 0.0 if noise is None else self.noise_scale(c.omega, dt) * np.asarray(noise, float)
        h = dt
        d1, e1 = self._derivative(th, y, c, s2, tr, force)
        d2, e2 = self._derivative(th + 0.5 * h * d1, y + 0.5 * h * e1, c, s2, tr, force)
        d3, e3 = self._derivative(th + 0.5 * h * d2, y + 0.5 * h * e2, c, s2, tr, force)
        d4, e4 = self._derivative(th + h * d3, y + h * e3, c, s2, tr, force)
        th = th + h / 6.0 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        y = y + h / 6.0 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
        q, _ = self._derivative(th, y, c, s2, tr, 0.0)
        return np.stack(np.broadcast_arrays(th, q, y))

    # ---- records -----------------------------------------------------------------------------

    def integrate(self, state0: ArrayLike, delta_e: NDArray[np.float64],
                  airspeed_ratio: NDArray[np.float64], alpha_gust: NDArray[np.float64],
                  noise: NDArray[np.float64] | None, dt: float,
                  engine: Literal['fast', 'plant'] = 'fast',
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One step per entry of delta_e: the record's θ and q after each step.

        Args:
            state0: Initial [θ, q, y].
            delta_e: Effective tailplane angle over each step, rad, shape (n,).
            airspeed_ratio: V/V_o over each step, shape (n,).
            alpha_gust: α gust over each step, rad, shape (n,).
            noise: Standard-normal draws of the acceleration disturbance, shape (n,), or None.
            dt: Step, s.
            engine: ``'fast'`` (plain-float RK4) or ``'plant'`` (``step`` per sample, slow;
                the reference the fast path is tested against).

        Returns:
            (θ, q), rad and rad/s, shape (n,).
        """
        de = np.asarray(delta_e, float)
        xi = np.zeros(de.size) if noise is None else np.asarray(noise, float)
        x = np.asarray(state0, float)
        if engine == 'plant':
            out = np.empty((de.size, 3))
            for i in range(de.size):
                x = self.step(x, float(de[i]), dt, Gust(float(airspeed_ratio[i]),
                                                        float(alpha_gust[i])), float(xi[i]))
                out[i] = x
            return out[:, 0], out[:, 1]
        return self._integrate_fast((float(x[0]), float(x[2])), de, airspeed_ratio,
                                    alpha_gust, xi, dt)

    def _integrate_fast(self, x0: tuple[float, float], de: NDArray[np.float64],
                        ratio: NDArray[np.float64], alpha: NDArray[np.float64],
                        xi: NDArray[np.float64], dt: float,
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``step`` term by term in plain floats (about 10x faster than numpy scalars)."""
        c = self.coefficients(de)
        g = self.fast_growth(c)
        om_a = np.broadcast_to(c.omega, de.shape)
        tr_l = (np.broadcast_to(c.trim, de.shape) - alpha).tolist()
        om_l = om_a.tolist()
        s2_l = (np.asarray(ratio, float) ** 2).tolist()
        f_l = (self.noise_scale(om_a, dt) * xi).tolist()
        n = de.size
        th_out = [0.0] * n
        q_out = [0.0] * n
        th, y = x0
        h = dt
        hh = 0.5 * dt
        h6 = dt / 6.0
        i, om, s2, f = 0, 1.0, 1.0, 0.0

        def deriv(x: float, y: float) -> tuple[float, float]:
            gg = g(x * x + y * y, i)
            return s2 * gg * x - om * y, s2 * (om * x + gg * y) + f

        for i in range(n):
            om = om_l[i]
            s2 = s2_l[i]
            f = f_l[i]
            x = th - tr_l[i]  # the trim and the gust are constant over the step
            d1, e1 = deriv(x, y)
            d2, e2 = deriv(x + hh * d1, y + hh * e1)
            d3, e3 = deriv(x + hh * d2, y + hh * e2)
            d4, e4 = deriv(x + h * d3, y + h * e3)
            dx = h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
            th = th + dx
            y = y + h6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
            th_out[i] = th
            q_out[i] = deriv(x + dx, y)[0]
        return np.asarray(th_out), np.asarray(q_out)


AnyOscillatorPlant = OscillatorPlant[Any]
"""An OscillatorPlant whatever its coefficients (code that only steps it or reads its sets)."""


class OscillatorGroundTruth(GroundTruth1Dof):
    """Analytic bifurcation diagram of an ``OscillatorPlant``, in rad (the same interface as
    ``GroundTruth1Dof``: trim, omega, sets, attractors, fixed_point_stable, branch_amplitude,
    delta_e_at_amplitude, sweep).

    Attributes:
        points: The bifurcation points, highest δe first.
        hysteresis: (fold δe, subcritical-Hopf δe) of the band where the fixed point and a
            cycle are both stable, rad, or None if the plant has no such band.
    """

    def __init__(self, plant: AnyOscillatorPlant, points: Sequence[BifurcationPoint],
                 hysteresis: tuple[float, float] | None) -> None:
        # The base class's methods that read a Plant1Dof are overridden below, so only trim,
        # omega and invariant_sets reach this plant; and a plant may have no hysteresis band.
        self._plant = plant  # type: ignore[assignment]  # see above
        self.points = tuple(sorted(points, key=lambda p: -p.delta_e))
        self.hysteresis = hysteresis  # type: ignore[assignment]  # see above

    def fixed_point_stable(self, delta_e: ArrayLike) -> NDArray[np.bool_]:
        """Whether the trim point attracts, per δe."""
        d = np.asarray(delta_e, float)
        flags = [self.sets(float(v))[0].stable for v in d.ravel()]
        return np.asarray(flags, bool).reshape(d.shape)

    def branch_amplitude(self, branch: str, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Cycle amplitude of a named branch, rad; NaN where the branch does not exist."""
        d = np.asarray(delta_e, float)
        out = []
        for v in d.ravel():
            amp = [s.amplitude for s in self.sets(float(v)) if s.branch == branch]
            out.append(amp[0] if amp else math.nan)
        return np.asarray(out).reshape(d.shape)


# ---- configuration helpers shared by the plants ------------------------------------------------


def choice(p: _Reader, data: Mapping[str, Any], key: str, path: str,
           options: Sequence[str]) -> str:
    """A string key that must be one of options."""
    v = data.get(key)
    if v not in options:
        raise p.error(f'{path}.{key}', f'{v!r} is not recognised', f'one of {", ".join(options)}',
                      f'write {key}: {options[0]}')
    return str(v)


def acceleration_noise(p: _Reader, data: Mapping[str, Any]) -> float:
    """``acceleration_noise``: σ_a >= 0, rad s⁻² Hz⁻½ (0: no process noise)."""
    v = p.number(data, 'acceleration_noise', PATH, 'rad/s^2/sqrt(Hz)')
    if v < 0.0:
        raise p.error(f'{PATH}.acceleration_noise', f'{v!r} is negative',
                      'a number >= 0 [rad/s^2/sqrt(Hz)]', 'give the noise density, 0 for none')
    return v


def knot_tables(p: _Reader, data: Mapping[str, Any]) -> tuple[_Table, _Table]:
    """Trim and ω against δe from ``delta_e_deg``, ``trim_deg``, ``omega`` (PCHIP, held
    constant beyond the end knots, as in ``Plant1Dof``)."""
    knots, trim, omega = p.knots(data, PATH)
    x = [k * _DEG for k in reversed(knots)]
    return (_Table(x, [t * _DEG for t in reversed(trim)]), _Table(x, list(reversed(omega))))


def structure_keys(p: _Reader, data: Mapping[str, Any], allowed: tuple[str, ...],
                   structure: str) -> None:
    """Every key of ``allowed`` present and no other (``structure`` checked by the caller)."""
    p.keys(data, allowed, PATH)
    if data.get('structure') != structure:
        raise p.error(f'{PATH}.structure', f'{data.get("structure")!r} is not {structure!r}',
                      structure)
