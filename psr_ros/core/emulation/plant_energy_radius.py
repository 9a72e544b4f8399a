"""Physics twin of the 1-DOF Hawk rig: free pitch with designed nonlinear pitch damping.

The rig of Davidson, Lowenberg & di Bernardo 2003, "Experimental analysis and modelling of
limit cycles in a dynamic wind-tunnel rig" is a model free to pitch on a balanced gimbal,
``I θ̈ = q̄ S c̄ C_m(θ, θ̇, δe)``. This module gives it a pitching moment whose bifurcation
diagram in the tailplane angle δe reproduces the paper's Table 1 (as reconstructed): the trim
curve, the cycle amplitudes and stabilities, the frequencies, a supercritical Hopf of the large
cycle, a subcritical Hopf and a cyclic fold bounding a hysteresis band, and small cycles near
θ ≈ 5 deg at small |δe|. Every number comes from the ``plant_1dof:`` section of the rig YAML.

Model. With ``θ_r = θ + α_g - θ_trim(δe)`` (α_g an angle-of-attack gust) and the squared energy
radius ``ρ = θ_r² + (θ̇/ω)²``,

    θ̈ = (V/V_o)² [-ω(δe)² θ_r - D(ρ; δe) θ̇]      (+ gimbal end stops)

    D = D_max tanh(κ(δe) P(ρ; δe) / D_max)
    P = (ρ - ρ_s)/(|ρ_s| + ρ_c) · [(ρ - m)² - w] / n_Q

ρ_s(δe) (small cycle), m(δe) and w(δe) (large cycles) are smooth functions; the roots of P are
the squared amplitudes of the cycles. Because D vanishes on the circle ``ρ = a²`` of the
``(θ_r, θ̇/ω)`` plane, such a circle is an exact periodic orbit, harmonic at ω: the cycle
amplitude in θ is exactly a, centred on the trim. The energy ``E = ½ω²ρ`` obeys
``Ė = -D θ̇²``, so a cycle is stable iff ``dD/dρ > 0`` at its root (Floquet exponent of the
amplitude ``-a² dD/dρ``) and the fixed point is stable iff ``D(0) > 0``. The normalisations
``|ρ_s| + ρ_c`` and ``n_Q`` are positive and independent of ρ, so they only scale the rates;
the tanh bounds the damping far from the cycles (nothing diverges) without moving a root.

Large cycles: ``ρ_± = m ± √w`` with ``w = W tanh((δe - δe_fold)/s)`` and
``m = g(δe)(δe_sup - δe) - √w(δe_sup)``, g a monotone (PCHIP) table fitted to the target
amplitudes. Then ρ_+ = 0 at δe_sup (supercritical Hopf, amplitude ∝ √(δe_sup - δe)),
ρ_- = 0 at δe_sub (subcritical Hopf, the fixed point changes stability), w = 0 at δe_fold
(cyclic fold: the stable and unstable cycles meet and vanish, generically, with square-root
shape on both branches). For δe < δe_fold w < 0 and P has no positive root. The small cycle has
``ρ_s = k_s (δe - δe_small)``: a supercritical Hopf at δe_small.

This structure differs on purpose from the tanh-envelope estimator of the paper (its envelope
is logistic in the amplitude with a prescribed rate K; here the envelope follows
``ρ̇ ≈ -ρ D(ρ)``, a polynomial law in ρ bounded by the tanh), so fitting that estimator to data
from this plant is an honest test. ``Plant1Dof.ground_truth()`` returns the exact bifurcation
points and branches that a sweep analysis must recover; docs/emulator_ground_truth.md lists
them for the shipped rig.

Also here: tunnel turbulence (first-order Gauss-Markov airspeed and α-gust processes, seeded)
and the sensor model (white noise, then ADC quantisation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from scipy.interpolate import PchipInterpolator

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.rig.config import RigConfig, RigConfigError, SensorConfig, TurbulenceConfig

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import ArrayLike, NDArray

__all__ = [
    'BifurcationPoint',
    'GroundTruth1Dof',
    'Gust',
    'InvariantSet',
    'Measurement',
    'Plant1Dof',
    'Plant1DofParams',
    'PlantCoefficients',
    'rk4_step',
    'SensorModel',
    'TunnelTurbulence',
    'quantise',
]

_DEG = math.pi / 180.0
_PATH = 'rig.plant_1dof'


# ---- parameters ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Plant1DofParams:
    """Plant parameters in SI units (rad, rad², rad/s, 1/s), parsed from ``plant_1dof:``.

    Attributes:
        delta_e: Table knots δe, ascending, rad.
        trim: Trim (fixed-point) pitch angle at the knots, rad.
        omega: Pitch frequency at the knots, rad/s.
        damping_gain: κ at the knots, 1/s (sets the envelope rates; see module docstring).
        damping_limit: D_max, bound of the damping coefficient, 1/s.
        root_scale: ρ_c, rad² (regularises the normalisation of the small-cycle factor).
        small_hopf: δe of the small cycle's supercritical Hopf, rad.
        small_gain: k_s = dρ_s/dδe, rad.
        sup_hopf: δe of the large cycle's supercritical Hopf, rad.
        onset_gain: g at the supercritical Hopf: dρ_+/d(-δe) there, rad.
        sub_hopf: δe of the subcritical Hopf, rad.
        fold: δe of the cyclic fold, rad.
        fold_amplitude: Cycle amplitude at the fold, rad.
        fold_width: s, δe scale over which w saturates, rad.
        stable_targets: (δe, amplitude) of the stable large cycle, rad.
        unstable_target: (δe, amplitude) of the unstable cycle, rad.
        stop_omega: Contact frequency of the gimbal end stops, rad/s.
        stop_damping_ratio: Damping ratio of the end-stop contact.
    """

    delta_e: tuple[float, ...]
    trim: tuple[float, ...]
    omega: tuple[float, ...]
    damping_gain: tuple[float, ...]
    damping_limit: float
    root_scale: float
    small_hopf: float
    small_gain: float
    sup_hopf: float
    onset_gain: float
    sub_hopf: float
    fold: float
    fold_amplitude: float
    fold_width: float
    stable_targets: tuple[tuple[float, float], ...]
    unstable_target: tuple[float, float]
    stop_omega: float
    stop_damping_ratio: float

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: Path | str | None = None,
                     ) -> Plant1DofParams:
        """Validate the ``plant_1dof:`` section (degrees where the key says ``_deg``).

        Args:
            data: The section.
            source: File it came from, for error messages.

        Returns:
            The parameters in SI units.

        Raises:
            RigConfigError: Naming ``rig.plant_1dof.<key>`` on any missing or bad value.
        """
        p = _Reader(source)
        p.keys(data, ('delta_e_deg', 'trim_deg', 'omega', 'damping_gain', 'damping_limit',
                      'root_scale_deg2', 'small_cycle', 'large_cycle', 'stops'), _PATH)
        knots, trim, omega = p.knots(data, _PATH)
        n = len(knots)
        gain = p.vector(data, 'damping_gain', _PATH, '1/s', n, positive=True)
        d_max = p.number(data, 'damping_limit', _PATH, '1/s', positive=True)
        rho_c = p.number(data, 'root_scale_deg2', _PATH, 'deg^2', positive=True)

        sp = f'{_PATH}.small_cycle'
        small = p.section(data, 'small_cycle', _PATH, ('hopf_deg', 'reference'))
        s_hopf = p.number(small, 'hopf_deg', sp, 'deg')
        ref = p.section(small, 'reference', sp, ('delta_e_deg', 'amplitude_deg'))
        ref_de = p.number(ref, 'delta_e_deg', f'{sp}.reference', 'deg')
        ref_a = p.number(ref, 'amplitude_deg', f'{sp}.reference', 'deg', positive=True)
        if ref_de <= s_hopf:
            raise p.error(f'{sp}.reference.delta_e_deg', f'{ref_de} is not above the Hopf',
                          f'an angle > hopf_deg = {s_hopf} [deg]',
                          'the small cycle exists for δe above its Hopf point')

        lp = f'{_PATH}.large_cycle'
        large = p.section(data, 'large_cycle', _PATH, (
            'supercritical_hopf_deg', 'onset_gain_deg2_per_deg', 'subcritical_hopf_deg',
            'fold_deg', 'fold_amplitude_deg', 'fold_width_deg', 'stable_amplitude',
            'unstable_amplitude'))
        sup = p.number(large, 'supercritical_hopf_deg', lp, 'deg')
        onset = p.number(large, 'onset_gain_deg2_per_deg', lp, 'deg^2/deg', positive=True)
        sub = p.number(large, 'subcritical_hopf_deg', lp, 'deg')
        fold = p.number(large, 'fold_deg', lp, 'deg')
        a_fold = p.number(large, 'fold_amplitude_deg', lp, 'deg', positive=True)
        width = p.number(large, 'fold_width_deg', lp, 'deg', positive=True)
        if not fold < sub < sup:
            raise p.error(f'{lp}.subcritical_hopf_deg', 'bifurcations out of order',
                          'fold_deg < subcritical_hopf_deg < supercritical_hopf_deg [deg]')
        st = p.section(large, 'stable_amplitude', lp, ('delta_e_deg', 'amplitude_deg'))
        st_de = p.vector(st, 'delta_e_deg', f'{lp}.stable_amplitude', 'deg')
        st_a = p.vector(st, 'amplitude_deg', f'{lp}.stable_amplitude', 'deg', len(st_de),
                        positive=True)
        for d in st_de:
            if not fold < d < sup or d == sub:
                raise p.error(f'{lp}.stable_amplitude.delta_e_deg', f'{d} is outside the branch',
                              f'angles in ({fold}, {sup}), not at the subcritical Hopf [deg]')
        un = p.section(large, 'unstable_amplitude', lp, ('delta_e_deg', 'amplitude_deg'))
        un_de = p.number(un, 'delta_e_deg', f'{lp}.unstable_amplitude', 'deg')
        un_a = p.number(un, 'amplitude_deg', f'{lp}.unstable_amplitude', 'deg', positive=True)
        if not fold < un_de < sub or un_de not in st_de:
            raise p.error(f'{lp}.unstable_amplitude.delta_e_deg', f'{un_de} is not usable',
                          'an angle inside the hysteresis band (fold_deg, subcritical_hopf_deg)'
                          ' that also has a stable_amplitude entry [deg]')
        if st_a[st_de.index(un_de)] <= un_a:
            raise p.error(f'{lp}.unstable_amplitude.amplitude_deg', 'not below the stable cycle',
                          'the unstable cycle inside the stable one [deg]')

        sto = p.section(data, 'stops', _PATH, ('omega', 'damping_ratio'))
        s_om = p.number(sto, 'omega', f'{_PATH}.stops', 'rad/s', positive=True)
        s_z = p.number(sto, 'damping_ratio', f'{_PATH}.stops', 'dimensionless', positive=True)

        order = np.argsort(knots)  # tables are stored ascending for interpolation
        rad = [k * _DEG for k in knots]
        return cls(
            delta_e=tuple(rad[i] for i in order),
            trim=tuple(trim[i] * _DEG for i in order),
            omega=tuple(omega[i] for i in order),
            damping_gain=tuple(gain[i] for i in order),
            damping_limit=d_max,
            root_scale=rho_c * _DEG**2,
            small_hopf=s_hopf * _DEG,
            small_gain=(ref_a * _DEG) ** 2 / ((ref_de - s_hopf) * _DEG),
            sup_hopf=sup * _DEG,
            onset_gain=onset * _DEG,
            sub_hopf=sub * _DEG,
            fold=fold * _DEG,
            fold_amplitude=a_fold * _DEG,
            fold_width=width * _DEG,
            stable_targets=tuple((d * _DEG, a * _DEG) for d, a in zip(st_de, st_a)),
            unstable_target=(un_de * _DEG, un_a * _DEG),
            stop_omega=s_om,
            stop_damping_ratio=s_z,
        )


class _Reader:
    """Typed access to the plant section with key-path errors."""

    def __init__(self, source: Path | str | None) -> None:
        self.source = source

    def error(self, path: str, problem: str, expected: str = '', fix: str = '') -> RigConfigError:
        return RigConfigError(path, problem, source=self.source, expected=expected, fix=fix)

    def keys(self, data: Mapping[str, Any], allowed: tuple[str, ...], path: str) -> None:
        for k in data:
            if k not in allowed:
                raise self.error(f'{path}.{k}', 'unknown key', f'one of {", ".join(allowed)}',
                                 'remove it or correct its spelling')
        for k in allowed:
            if k not in data:
                raise self.error(f'{path}.{k}', 'missing', 'see the plant_1dof comments',
                                 f'add {k}:')

    def section(self, data: Mapping[str, Any], key: str, path: str,
                allowed: tuple[str, ...]) -> Mapping[str, Any]:
        value = data[key]
        if not isinstance(value, Mapping):
            raise self.error(f'{path}.{key}', 'is not a mapping', f'keys {", ".join(allowed)}')
        self.keys(value, allowed, f'{path}.{key}')
        return value

    def number(self, data: Mapping[str, Any], key: str, path: str, unit: str,
               positive: bool = False) -> float:
        v = data.get(key)
        want = f'a number{" > 0" if positive else ""} [{unit}]'
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.error(f'{path}.{key}', f'{v!r} is not a finite number', want,
                             f'write a plain number in {unit}')
        if positive and v <= 0:
            raise self.error(f'{path}.{key}', f'{v!r} is not positive', want)
        return float(v)

    def knots(self, data: Mapping[str, Any], path: str,
              ) -> tuple[list[float], list[float], list[float]]:
        """``delta_e_deg`` (strictly decreasing), ``trim_deg`` and ``omega`` at those knots."""
        knots = self.vector(data, 'delta_e_deg', path, 'deg')
        n = len(knots)
        if n < 2 or any(b <= a for a, b in zip(knots[1:], knots[:-1])):
            raise self.error(f'{path}.delta_e_deg', 'knots are not strictly decreasing',
                             '>= 2 distinct tailplane angles, largest first [deg]')
        return (knots, self.vector(data, 'trim_deg', path, 'deg', n),
                self.vector(data, 'omega', path, 'rad/s', n, positive=True))

    def vector(self, data: Mapping[str, Any], key: str, path: str, unit: str,
               size: int | None = None, positive: bool = False) -> list[float]:
        v = data.get(key)
        want = f'a list of {size or "several"} numbers{" > 0" if positive else ""} [{unit}]'
        if not isinstance(v, Sequence) or isinstance(v, str) or (size and len(v) != size):
            raise self.error(f'{path}.{key}', f'{v!r} is not a list of the right length', want,
                             'give one value per delta_e_deg knot' if size else '')
        out = []
        for i, c in enumerate(v):
            if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
                raise self.error(f'{path}.{key}[{i}]', f'{c!r} is not a finite number', want)
            if positive and c <= 0:
                raise self.error(f'{path}.{key}[{i}]', f'{c!r} is not positive', want)
            out.append(float(c))
        return out


# ---- small helpers -------------------------------------------------------------------------


class _Table:
    """Monotone cubic (PCHIP) interpolation, held constant beyond the end knots."""

    def __init__(self, x: Sequence[float] | NDArray[np.float64],
                 y: Sequence[float] | NDArray[np.float64]) -> None:
        self._lo, self._hi = float(x[0]), float(x[-1])
        self._f = PchipInterpolator(np.asarray(x, float), np.asarray(y, float))
        self._df = self._f.derivative()

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        interpolated: NDArray[np.float64] = self._f(np.clip(x, self._lo, self._hi))
        return interpolated

    def derivative(self, x: ArrayLike) -> NDArray[np.float64]:
        xa = np.asarray(x, float)
        inside = (xa >= self._lo) & (xa <= self._hi)
        return np.where(inside, self._df(np.clip(xa, self._lo, self._hi)), 0.0)


class PlantCoefficients(NamedTuple):
    """Parameter functions evaluated at one δe (or an array of them)."""

    trim: NDArray[np.float64]
    omega: NDArray[np.float64]
    kappa: NDArray[np.float64]
    rho_s: NDArray[np.float64]
    n_s: NDArray[np.float64]
    m: NDArray[np.float64]
    w: NDArray[np.float64]
    n_q: NDArray[np.float64]


@dataclass(frozen=True)
class Gust:
    """Tunnel disturbance acting over one step.

    Attributes:
        airspeed_ratio: V / V_o (scales the aerodynamic moment by its square).
        alpha: Angle-of-attack gust added to θ in the aerodynamics, rad.
    """

    airspeed_ratio: float | NDArray[np.float64] = 1.0
    alpha: float | NDArray[np.float64] = 0.0


# ---- the plant -----------------------------------------------------------------------------


class Plant1Dof:
    """The 1-DOF Hawk rig's pitch dynamics (see the module docstring for the model).

    States are ``[θ, q]`` (rad, rad/s) with shape (2,) or (2, ...) for many at once; δe (rad)
    broadcasts against ``state[0]``.
    """

    def __init__(self, params: Plant1DofParams, *, pitch_inertia: float, wing_area: float,
                 chord: float, density: float, speed: float, theta_stop: float,
                 source: Path | str | None = None) -> None:
        """Build the plant.

        Args:
            params: Plant parameters.
            pitch_inertia: I, kg m^2.
            wing_area: S, m^2.
            chord: c̄, m.
            density: ρ, kg/m^3.
            speed: V_o, m/s.
            theta_stop: Gimbal stop |θ|, rad.
            source: Configuration file, quoted if the design is inconsistent.

        Raises:
            RigConfigError: If the tables make the designed bifurcation structure impossible.
        """
        self.params = params
        self.pitch_inertia = pitch_inertia
        self.wing_area = wing_area
        self.chord = chord
        self.density = density
        self.speed = speed
        self.theta_stop = theta_stop
        self.qsc = 0.5 * density * speed**2 * wing_area * chord  # q̄ S c̄, N m
        p = params
        self._trim = _Table(p.delta_e, p.trim)
        self._omega = _Table(p.delta_e, p.omega)
        # κ spans decades (it compensates the small factors between close bifurcations), so
        # it is interpolated geometrically.
        self._log_kappa = _Table(p.delta_e, np.log(p.damping_gain))
        # w's saturation W follows from the unstable and stable amplitudes at one δe.
        d_u, a_u = p.unstable_target
        a_s = dict(p.stable_targets)[d_u]
        half_gap = 0.5 * (a_s**2 - a_u**2)
        self._w_sat = half_gap**2 / math.tanh((d_u - p.fold) / p.fold_width)
        self._c0 = math.sqrt(self._w(p.sup_hopf))
        # g knots: each target fixes m there; m = g (δe_sup - δe) - c0. At the Hopf
        # dρ_+/d(-δe) = g - d√w/dδe, so g absorbs w's residual slope to honour onset_gain.
        x_sup = (p.sup_hopf - p.fold) / p.fold_width
        dsw = self._w_sat / p.fold_width / math.cosh(x_sup) ** 2 / (2.0 * self._c0)
        knots: dict[float, float] = {p.sup_hopf: p.onset_gain + dsw}
        for d, a in p.stable_targets:
            knots[d] = (a**2 - math.sqrt(self._w(d)) + self._c0) / (p.sup_hopf - d)
        knots[p.sub_hopf] = (math.sqrt(self._w(p.sub_hopf)) + self._c0) / (p.sup_hopf - p.sub_hopf)
        knots[p.fold] = (p.fold_amplitude**2 + self._c0) / (p.sup_hopf - p.fold)
        xs = sorted(knots)
        gs = [knots[x] for x in xs]
        if min(gs) <= 0.0:
            raise RigConfigError(f'{_PATH}.large_cycle', 'the target amplitudes need a negative'
                                 ' gain', source=source, expected='amplitudes that grow away'
                                 ' from the supercritical Hopf', fix='raise the small targets')
        self._g = _Table(xs, gs)
        self._verify(source)

    @classmethod
    def from_config(cls, cfg: RigConfig) -> Plant1Dof:
        """Build the plant of a 1-DOF rig from its configuration.

        Raises:
            RigConfigError: If the rig has no ``plant_1dof:`` section or it is invalid.
        """
        if cfg.plant is None:
            raise RigConfigError(_PATH, 'missing', source=cfg.source,
                                 expected='a plant_1dof: section (1-DOF rigs)',
                                 fix='see config/rigs/hawk_1dof.yaml')
        # ``structure`` selects the plant of the family (psr_ros.core.emulation.plant_family); this
        # one is the default.
        structure = cfg.plant.get('structure', 'energy_radius')
        if structure != 'energy_radius':
            raise RigConfigError(f'{_PATH}.structure', f'{structure!r} is not this plant',
                                 source=cfg.source, expected='energy_radius (Plant1Dof)',
                                 fix='build it with plant_family.plant_from_config')
        params = Plant1DofParams.from_mapping(
            {k: v for k, v in cfg.plant.items() if k != 'structure'}, cfg.source)
        return cls(params, pitch_inertia=cfg.model.pitch_inertia, wing_area=cfg.model.wing_area,
                   chord=cfg.model.chord, density=cfg.air.density, speed=cfg.air.speed,
                   theta_stop=cfg.limits.theta, source=cfg.source)

    # ---- parameter functions of δe -------------------------------------------------------

    def _w(self, delta_e: ArrayLike) -> Any:
        return self._w_sat * np.tanh((np.asarray(delta_e, float) - self.params.fold)
                                     / self.params.fold_width)

    def trim(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Trim (fixed-point) pitch angle θ_trim(δe), rad."""
        return self._trim(delta_e)

    def omega(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Pitch frequency ω(δe) of the fixed point and of every cycle, rad/s."""
        return self._omega(delta_e)

    def coefficients(self, delta_e: ArrayLike) -> PlantCoefficients:
        """All parameter functions at δe (rad); pass the result to ``step`` to reuse it."""
        p = self.params
        d = np.asarray(delta_e, float)
        rho_s = p.small_gain * (d - p.small_hopf)
        w = self._w(d)
        m = self._g(d) * (p.sup_hopf - d) - self._c0
        sw = np.sqrt(np.maximum(w, 0.0))
        rc = p.root_scale
        # Normalise the quadratic by its roots' magnitudes (continuous through the fold).
        n_q = np.where(w >= 0.0, (np.abs(m + sw) + rc) * (np.abs(m - sw) + rc),
                       (np.abs(m) + rc) ** 2 - w)
        return PlantCoefficients(self._trim(d), self._omega(d), np.exp(self._log_kappa(d)), rho_s,
                     np.abs(rho_s) + rc,
                     m, w, n_q)

    def _poly(self, rho: Any, c: PlantCoefficients) -> Any:
        return (rho - c.rho_s) / c.n_s * ((rho - c.m) ** 2 - c.w) / c.n_q

    def _damping(self, rho: Any, c: PlantCoefficients) -> Any:
        d_max = self.params.damping_limit
        return d_max * np.tanh(c.kappa * self._poly(rho, c) / d_max)

    def damping(self, theta: ArrayLike, q: ArrayLike, delta_e: ArrayLike,
                alpha_gust: ArrayLike = 0.0) -> NDArray[np.float64]:
        """Nonlinear pitch-damping coefficient D(ρ; δe), 1/s (θ̈ contains -D θ̇)."""
        c = self.coefficients(delta_e)
        th_r = np.asarray(theta, float) + np.asarray(alpha_gust, float) - c.trim
        damping: NDArray[np.float64] = \
            self._damping(th_r**2 + (np.asarray(q, float) / c.omega) ** 2, c)
        return damping

    def _aero_accel(self, theta: Any, q: Any, c: PlantCoefficients, gust: Gust | None) -> Any:
        alpha_g, ratio = (0.0, 1.0) if gust is None else (gust.alpha, gust.airspeed_ratio)
        th_r = theta + alpha_g - c.trim
        rho = th_r * th_r + (q / c.omega) ** 2
        return ratio * ratio * (-(c.omega**2) * th_r - self._damping(rho, c) * q)

    def _accel(self, theta: Any, q: Any, c: PlantCoefficients, gust: Gust | None) -> Any:
        acc = self._aero_accel(theta, q, c, gust)
        # Padded gimbal stops: a stiff damped spring beyond |θ| = theta_stop.
        over = theta - np.clip(theta, -self.theta_stop, self.theta_stop)
        if np.any(over != 0.0):
            om = self.params.stop_omega
            acc = acc - np.where(over != 0.0, om * om * over
                                 + 2.0 * self.params.stop_damping_ratio * om * q, 0.0)
        return acc

    def pitch_moment_coefficient(self, theta: ArrayLike, q: ArrayLike, delta_e: ArrayLike,
                                 gust: Gust | None = None) -> NDArray[np.float64]:
        """Aerodynamic C_m(θ, q, δe) = I θ̈_aero / (q̄ S c̄), nominal q̄ (vectorised).

        Args:
            theta: Pitch angle, rad.
            q: Pitch rate, rad/s.
            delta_e: Tailplane angle, rad.
            gust: Disturbance (its airspeed ratio scales C_m by V²/V_o²), or None.

        Returns:
            C_m, dimensionless, broadcast shape of the inputs (gimbal stops excluded).
        """
        c = self.coefficients(delta_e)
        acc = self._aero_accel(np.asarray(theta, float), np.asarray(q, float), c, gust)
        moment: NDArray[np.float64] = self.pitch_inertia * acc / self.qsc
        return moment

    def rhs(self, t: float, state: ArrayLike, delta_e: ArrayLike,
            gust: Gust | None = None) -> NDArray[np.float64]:
        """State derivative [θ̇, θ̈] (``scipy.integrate.solve_ivp(..., args=(delta_e,))``).

        Args:
            t: Time, s (unused: the plant is autonomous at fixed δe and gust).
            state: [θ, q], shape (2,) or (2, ...).
            delta_e: Tailplane angle, rad.
            gust: Disturbance, or None.

        Returns:
            Derivative with the shape of ``state``.
        """
        x = np.asarray(state, float)
        c = self.coefficients(delta_e)
        return np.stack(np.broadcast_arrays(x[1], self._accel(x[0], x[1], c, gust)))

    def step(self, state: ArrayLike, delta_e: ArrayLike, dt: float, gust: Gust | None = None,
             substeps: int = 1, coef: PlantCoefficients | None = None) -> NDArray[np.float64]:
        """Advance by dt with fixed-step RK4, δe and the gust held over the step.

        Args:
            state: [θ, q] (rad, rad/s), shape (2,) or (2, ...).
            delta_e: Tailplane angle acting over the step, rad.
            dt: Step, s.
            gust: Disturbance over the step, or None.
            substeps: RK4 substeps per dt.
            coef: ``coefficients(delta_e)`` computed once by the caller (saves time when δe is
                constant over many steps).

        Returns:
            The new state, same shape.
        """
        c = self.coefficients(delta_e) if coef is None else coef
        th, q = (np.asarray(state, float)[i] for i in (0, 1))
        h = dt / substeps
        for _ in range(substeps):
            a1 = self._accel(th, q, c, gust)
            t2, q2 = th + 0.5 * h * q, q + 0.5 * h * a1
            a2 = self._accel(t2, q2, c, gust)
            t3, q3 = th + 0.5 * h * q2, q + 0.5 * h * a2
            a3 = self._accel(t3, q3, c, gust)
            t4, q4 = th + h * q3, q + h * a3
            a4 = self._accel(t4, q4, c, gust)
            th = th + h / 6.0 * (q + 2.0 * q2 + 2.0 * q3 + q4)
            q = q + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return np.stack(np.broadcast_arrays(th, q))

    def simulate(self, state0: ArrayLike, delta_e: ArrayLike | Callable[[float], ArrayLike],
                 duration: float, dt: float, turbulence: TunnelTurbulence | None = None,
                 substeps: int = 1) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Integrate from state0 (RK4 at dt).

        Args:
            state0: [θ, q], shape (2,) or (2, N).
            delta_e: Tailplane angle, rad (constant, broadcast against the states), or a
                function of time returning it.
            duration: Simulated time, s.
            dt: Output and integration step, s.
            turbulence: Disturbance source advanced every step, or None.
            substeps: RK4 substeps per dt.

        Returns:
            (t, states): t of shape (n+1,), states of shape (n+1, 2, ...).
        """
        n = int(round(duration / dt))
        x = np.asarray(state0, float)
        out: NDArray[np.float64] = np.empty((n + 1, *x.shape))
        out[0] = x
        coef = None if callable(delta_e) else self.coefficients(delta_e)
        for i in range(n):
            de = delta_e(i * dt) if callable(delta_e) else delta_e
            gust = turbulence.advance(dt) if turbulence is not None else None
            x = self.step(x, de, dt, gust, substeps, coef)
            out[i + 1] = x
        return np.arange(n + 1, dtype=np.float64) * dt, out

    # ---- analysis ---------------------------------------------------------------------------

    def linear_derivatives(self, delta_e: float) -> dict[str, float]:
        """Linear C_m derivatives about the fixed point at δe (per rad).

        Returns:
            ``alpha_ref`` (rad, the trim θ), ``Cm0`` (0 at trim), ``Cma``, ``Cmq`` (with
            q c̄/(2V)), ``Cme``: the relation between the rig YAML's ``aero:`` section and the
            nonlinear plant.
        """
        c = self.coefficients(delta_e)
        d0 = float(self._damping(0.0, c))
        cma = -self.pitch_inertia * float(c.omega) ** 2 / self.qsc
        cmq = -self.pitch_inertia * d0 * 2.0 * self.speed / (self.qsc * self.chord)
        slope = float(self._trim.derivative(delta_e))
        return {'alpha_ref': float(c.trim), 'Cm0': 0.0, 'Cma': cma, 'Cmq': cmq,
                'Cme': -cma * slope}

    def invariant_sets(self, delta_e: float) -> tuple[InvariantSet, ...]:
        """Fixed point and cycles at one δe, exact (roots of the damping polynomial).

        Returns:
            The sets sorted by amplitude, with stability and amplitude decay rate.
        """
        c = self.coefficients(float(delta_e))
        p0 = float(self._poly(0.0, c))
        kappa = float(c.kappa)
        # The amplitude of a small disturbance decays as exp(-D(0) t / 2).
        sets = [InvariantSet('fixed_point', 'trim', 0.0, p0 > 0.0,
                             0.5 * float(self._damping(0.0, c)))]
        roots: list[tuple[str, float]] = []
        if float(c.rho_s) > 0.0:
            roots.append(('small', float(c.rho_s)))
        if float(c.w) >= 0.0:
            sw = math.sqrt(float(c.w))
            for name, r in (('large_stable', float(c.m) + sw), ('large_unstable',
                                                                 float(c.m) - sw)):
                if r > 0.0:
                    roots.append((name, r))
        for name, r in roots:
            # dP/dρ at the root; the Floquet exponent of the amplitude is -ρ κ dP/dρ.
            dp = (((r - c.m) ** 2 - c.w) + (r - c.rho_s) * 2.0 * (r - c.m)) / (c.n_s * c.n_q)
            rate = float(r * kappa * dp)
            sets.append(InvariantSet('cycle', name, math.sqrt(r), rate > 0.0, rate))
        return tuple(sorted(sets, key=lambda s: s.amplitude))

    def ground_truth(self) -> GroundTruth1Dof:
        """The exact bifurcation structure a sweep analysis must recover."""
        p = self.params
        tr = self.trim
        points = (
            BifurcationPoint(BifurcationKind.HOPF_SUPERCRITICAL, 'small', p.small_hopf,
                             float(tr(p.small_hopf)), 0.0),
            BifurcationPoint(BifurcationKind.HOPF_SUPERCRITICAL, 'large', p.sup_hopf,
                             float(tr(p.sup_hopf)), 0.0),
            BifurcationPoint(BifurcationKind.HOPF_SUBCRITICAL, 'large', p.sub_hopf,
                             float(tr(p.sub_hopf)), 0.0),
            BifurcationPoint(BifurcationKind.CYCLIC_FOLD, 'large', p.fold, float(tr(p.fold)),
                             p.fold_amplitude),
        )
        return GroundTruth1Dof(self, points)

    def _verify(self, source: Path | str | None) -> None:
        """Check that the tables produce the designed bifurcations and no others."""
        p = self.params
        lo, hi = p.delta_e[0], p.delta_e[-1]
        d = np.linspace(lo, hi, int((hi - lo) / (0.002 * _DEG)) + 1)
        c = self.coefficients(d)
        sw = np.sqrt(np.maximum(c.w, 0.0))
        exists = c.w >= 0.0
        checks = (
            ('small cycle', c.rho_s > 0.0, [p.small_hopf]),
            ('stable large cycle', exists & (c.m + sw > 0.0), [p.sup_hopf, p.fold]),
            ('unstable large cycle', exists & (c.m - sw > 0.0), [p.sub_hopf, p.fold]),
            ('fixed-point stability', self._poly(0.0, c) > 0.0,
             [p.small_hopf, p.sup_hopf, p.sub_hopf]),
        )
        tol = 0.01 * _DEG
        for what, flag, designed in checks:
            edges = d[1:][np.diff(flag.astype(int)) != 0]
            wanted = [x for x in designed if lo < x < hi]
            extra = [e for e in edges if min((abs(e - x) for x in wanted), default=1.0) > tol]
            if extra or len(edges) != len(wanted):
                where = extra[0] if extra else (edges[0] if len(edges) else lo)
                raise RigConfigError(
                    f'{_PATH}.large_cycle', f'the {what} changes at δe = {where / _DEG:.3f} deg,'
                    ' which is not a designed bifurcation', source=source,
                    expected='Hopf and fold points only where configured',
                    fix='make the target amplitudes vary smoothly between the bifurcations')


# ---- ground truth ------------------------------------------------------------------------


@dataclass(frozen=True)
class BifurcationPoint:
    """A designed bifurcation of the plant.

    Attributes:
        kind: ``supercritical_hopf``, ``subcritical_hopf`` or ``cyclic_fold``.
        branch: ``small`` (cycles near θ ≈ 5 deg) or ``large``.
        delta_e: Tailplane angle, rad.
        theta: Trim angle there (the centre of the cycles), rad.
        amplitude: Cycle amplitude at the point (0 at a Hopf), rad.
    """

    kind: str
    branch: str
    delta_e: float
    theta: float
    amplitude: float


@dataclass(frozen=True)
class InvariantSet:
    """A fixed point or cycle at one δe.

    Attributes:
        kind: ``fixed_point`` or ``cycle``.
        branch: ``trim``, ``small``, ``large_stable`` or ``large_unstable``.
        amplitude: Cycle amplitude in θ about the trim (0 for the fixed point), rad.
        stable: Whether it attracts.
        rate: Decay rate of amplitude perturbations, 1/s (negative: they grow). For the fixed
            point, D(0)/2; for a cycle, ρ dD/dρ at its root (the Floquet exponent's negative).
    """

    kind: str
    branch: str
    amplitude: float
    stable: bool
    rate: float


class GroundTruth1Dof:
    """Analytic bifurcation diagram of a ``Plant1Dof``, in rad.

    Attributes:
        points: The bifurcation points, highest δe first.
        hysteresis: (fold δe, subcritical-Hopf δe): the band where the fixed point and the
            large cycle are both stable, rad.
    """

    def __init__(self, plant: Plant1Dof, points: tuple[BifurcationPoint, ...]) -> None:
        self._plant = plant
        self.points = points
        self.hysteresis = (plant.params.fold, plant.params.sub_hopf)

    def trim(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Trim curve θ_trim(δe), rad (stable and unstable parts)."""
        return self._plant.trim(delta_e)

    def omega(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Frequency of the fixed point and every cycle, rad/s."""
        return self._plant.omega(delta_e)

    def sets(self, delta_e: float) -> tuple[InvariantSet, ...]:
        """All invariant sets at δe, sorted by amplitude (stabilities alternate)."""
        return self._plant.invariant_sets(delta_e)

    def attractors(self, delta_e: float) -> tuple[InvariantSet, ...]:
        """The stable invariant sets at δe."""
        return tuple(s for s in self.sets(delta_e) if s.stable)

    def fixed_point_stable(self, delta_e: ArrayLike) -> NDArray[np.bool_]:
        """Whether the trim point attracts, per δe."""
        plant = self._plant
        return np.asarray(plant._poly(0.0, plant.coefficients(delta_e)) > 0.0)

    def branch_amplitude(self, branch: str, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Cycle amplitude of a branch (``small``, ``large_stable``, ``large_unstable``), rad.

        NaN where the branch does not exist.
        """
        c = self._plant.coefficients(delta_e)
        sw = np.sqrt(np.maximum(c.w, 0.0))
        rho = {'small': c.rho_s, 'large_stable': c.m + sw, 'large_unstable': c.m - sw}[branch]
        ok = rho > 0.0
        if branch != 'small':
            ok &= c.w >= 0.0
        return np.where(ok, np.sqrt(np.abs(rho)), np.nan)

    def delta_e_at_amplitude(self, branch: str, amplitude: float, low: float, high: float,
                             points: int = 4001) -> NDArray[np.float64]:
        """Every δe in [low, high] where a branch has the given cycle amplitude, rad, ascending.

        The inverse of ``branch_amplitude``, by linear interpolation between the crossings
        of a grid of ``points`` deflections (a branch may reach an amplitude more than once,
        e.g. on both sides of a fold); empty if it never does.
        """
        grid = np.linspace(low, high, points)
        offset = self.branch_amplitude(branch, grid) - amplitude
        ok = np.isfinite(offset)
        x, d = grid[ok], offset[ok]
        # Crossings between neighbours of the grid only: a gap (the branch absent) is no crossing.
        adjacent = np.diff(np.flatnonzero(ok)) == 1
        above = d > 0.0   # a grid point exactly on the amplitude counts on one side only
        i = np.flatnonzero((above[:-1] != above[1:]) & adjacent)
        return x[i] - d[i] * (x[i + 1] - x[i]) / (d[i + 1] - d[i])

    def sweep(self, delta_e: ArrayLike) -> tuple[NDArray[np.float64], list[str]]:
        """Attractor followed by a quasi-static sweep through the given δe sequence.

        The state stays on its attractor while it exists and jumps to the remaining one (the
        nearest in amplitude) when it vanishes: the orbit diagram a slow, noise-free sweep
        traces, with hysteresis.

        Args:
            delta_e: Tailplane angles in sweep order, rad.

        Returns:
            (amplitude, branch) per δe: cycle amplitude (0 on the fixed point), rad, and the
            branch name followed.
        """
        amps: list[float] = []
        names: list[str] = []
        current: str | None = None
        last = 0.0
        for d in np.atleast_1d(np.asarray(delta_e, float)):
            att = self.attractors(float(d))
            pick = next((s for s in att if s.branch == current), None)
            if pick is None:
                pick = min(att, key=lambda s: abs(s.amplitude - last))
            current, last = pick.branch, pick.amplitude
            amps.append(pick.amplitude)
            names.append(pick.branch)
        return np.asarray(amps), names


# ---- turbulence and sensors ----------------------------------------------------------------


def rk4_step(theta: float, q: float, h: float, c: Sequence[float], gust_alpha: float,
             ratio2: float, damping_limit: float, stop: float, stop_k: float,
             stop_c: float) -> tuple[float, float]:
    """One RK4 step of ``Plant1Dof``'s right-hand side in plain floats (``substeps = 1``).

    For the loops that need one sample at a time at a few µs a step (the offline record
    simulator, the closed-loop emulated rig); it mirrors ``Plant1Dof._accel`` term by term.

    Args:
        theta, q: State, rad and rad/s.
        h: Step, s.
        c: The step's ``PlantCoefficients`` as floats (trim, omega, k_a, ...).
        gust_alpha: Gust angle of attack, rad (θ_r = θ + α_g − trim).
        ratio2: (V / V_o)² of the gust.
        damping_limit, stop, stop_k, stop_c: ``params.damping_limit``, ``theta_stop`` and the
            stop's stiffness ω_s² and damping 2 ζ_s ω_s.
    """
    trim0, om, ka, rs, ns, m, w, nq = c
    trim = trim0 - gust_alpha
    om2 = om * om
    tanh = math.tanh

    def acc(x: float, v: float) -> float:
        xr = x - trim
        rho = xr * xr + (v / om) ** 2
        p = (rho - rs) / ns * ((rho - m) ** 2 - w) / nq
        a: float = ratio2 * (-om2 * xr - damping_limit * tanh(ka * p / damping_limit) * v)
        if x > stop:
            a -= stop_k * (x - stop) + stop_c * v
        elif x < -stop:
            a -= stop_k * (x + stop) + stop_c * v
        return a

    a1 = acc(theta, q)
    t2, q2 = theta + 0.5 * h * q, q + 0.5 * h * a1
    a2 = acc(t2, q2)
    t3, q3 = theta + 0.5 * h * q2, q + 0.5 * h * a2
    a3 = acc(t3, q3)
    t4, q4 = theta + h * q3, q + h * a3
    a4 = acc(t4, q4)
    return (theta + h / 6.0 * (q + 2.0 * q2 + 2.0 * q3 + q4),
            q + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4))


class TunnelTurbulence:
    """Low-frequency tunnel turbulence: airspeed and α-gust Gauss-Markov processes.

    Each is a first-order (Ornstein-Uhlenbeck) process with corner frequency ``bandwidth``,
    stationary σ ``intensity`` (of V/V_o) and ``alpha_gust`` (rad), started in its stationary
    distribution and advanced with the exact discrete update, so the statistics do not depend
    on the step. Davidson et al. report ~2 % turbulence at 20 m/s, low frequency.
    """

    def __init__(self, intensity: float, bandwidth: float, alpha_gust: float = 0.0, *,
                 seed: int | np.random.Generator | None = None,
                 size: int | tuple[int, ...] | None = None) -> None:
        """Create the processes.

        Args:
            intensity: σ of V/V_o, dimensionless.
            bandwidth: Corner frequency, Hz.
            alpha_gust: σ of the α gust, rad.
            seed: RNG seed or generator (reproducible runs).
            size: Shape for many independent realisations (one per simulated state).
        """
        self.intensity = intensity
        self.bandwidth = bandwidth
        self.alpha_gust = alpha_gust
        self._rng = np.random.default_rng(seed)
        self._size = size
        self._u = intensity * self._rng.standard_normal(size)
        self._a = alpha_gust * self._rng.standard_normal(size)

    @classmethod
    def from_config(cls, cfg: TurbulenceConfig | None, *,
                    seed: int | np.random.Generator | None = None,
                    size: int | tuple[int, ...] | None = None) -> TunnelTurbulence:
        """From ``rig.turbulence`` (None gives a quiet tunnel)."""
        if cfg is None:
            return cls(0.0, 1.0, 0.0, seed=seed, size=size)
        return cls(cfg.intensity, cfg.bandwidth, cfg.alpha_gust, seed=seed, size=size)

    def advance(self, dt: float) -> Gust:
        """Advance by dt and return the gust to hold over the next step."""
        a = math.exp(-2.0 * math.pi * self.bandwidth * dt)
        s = math.sqrt(1.0 - a * a)
        self._u = a * self._u + s * self.intensity * self._rng.standard_normal(self._size)
        self._a = a * self._a + s * self.alpha_gust * self._rng.standard_normal(self._size)
        return Gust(1.0 + self._u, self._a)


def quantise(x: ArrayLike, full_scale: float, bits: int) -> NDArray[np.float64]:
    """ADC: round to the nearest code of a ±full_scale, ``bits``-bit converter (clipped).

    Args:
        x: Values, in the unit of full_scale.
        full_scale: Symmetric input range ±full_scale.
        bits: Resolution; the step is 2 full_scale / 2**bits.

    Returns:
        The quantised values.
    """
    lsb = 2.0 * full_scale / 2**bits
    codes = np.clip(np.round(np.asarray(x, float) / lsb), -(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    quantised: NDArray[np.float64] = codes * lsb
    return quantised


class Measurement(NamedTuple):
    """Sensor readings: θ (rad), q (rad/s) and γ (rad, or None on a 1-DOF rig)."""

    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    gamma: NDArray[np.float64] | None


class SensorModel:
    """Potentiometer, rate gyro and heave pot: white noise, then the ADC."""

    def __init__(self, config: SensorConfig, *,
                 seed: int | np.random.Generator | None = None) -> None:
        """Create the sensors.

        Args:
            config: Noise σ, ADC bits and full scales.
            seed: RNG seed or generator.
        """
        self.config = config
        self._rng = np.random.default_rng(seed)

    def _read(self, x: ArrayLike, sigma: float, full_scale: float) -> NDArray[np.float64]:
        xa = np.asarray(x, float)
        noisy = xa + sigma * self._rng.standard_normal(xa.shape) if sigma > 0 else xa
        return quantise(noisy, full_scale, self.config.adc_bits)

    def measure(self, theta: ArrayLike, q: ArrayLike,
                gamma: ArrayLike | None = None) -> Measurement:
        """Read the true states.

        Args:
            theta: Pitch angle, rad.
            q: Pitch rate, rad/s.
            gamma: Heave angle, rad, or None.

        Returns:
            The readings.
        """
        c = self.config
        g = None if gamma is None else self._read(gamma, c.gamma_noise, c.gamma_range)
        return Measurement(self._read(theta, c.theta_noise, c.theta_range),
                           self._read(q, c.q_noise, c.q_range), g)
