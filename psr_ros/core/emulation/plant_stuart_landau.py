"""Stuart-Landau (Hopf normal form) test plant of the 1-DOF pitch rig.

An ``OscillatorPlant`` (see ``plant_oscillator`` for the coordinates, the pitch rate, the gust
and the noise) whose growth law is the normal form of a Hopf bifurcation, with
``μ(δe) = m (δe − δe_H)`` and its sign chosen so that μ > 0 where the fixed point is unstable:

    supercritical:  ż = (μ + iω) z − ℓ |z|² z           g(R) = μ − ℓ R
    subcritical:    ż = (μ + iω) z + b |z|² z − c |z|⁴ z  g(R) = μ + b R − c R²

Supercritical: a stable cycle of amplitude ``√(μ/ℓ)`` for μ > 0 (amplitude rate 2μ), the fixed
point stable for μ < 0 (rate −μ): a Hopf at δe_H with ``A² = (m/ℓ)|δe − δe_H|``.
Subcritical: cycles at ``R± = (b ± √(b² + 4cμ)) / (2c)``; the fixed point loses stability at
μ = 0 (subcritical Hopf: the unstable cycle R− shrinks onto it), the stable and unstable cycles
meet at the cyclic fold ``μ_f = −b²/(4c)``, amplitude ``√(b/(2c))``, and between the two the
fixed point and the stable cycle coexist (hysteresis). The configuration gives the fold's δe and
amplitude instead of b and c: ``c = |μ_f| / R_f²``, ``b = 2 |μ_f| / R_f``, so the points sit
exactly where configured. Ground truth is analytic (``StuartLandauPlant.ground_truth``).

Configuration (``plant_1dof:`` of the rig YAML)::

    structure: stuart_landau
    criticality: supercritical | subcritical
    delta_e_deg, trim_deg, omega      # knots (largest first), trim (deg) and ω (rad/s)
    hopf_deg                          # δe_H
    growth_slope_per_deg              # m = |dμ/dδe|, 1/s per deg
    acceleration_noise                # σ_a, rad s^-2 Hz^-1/2
    cycles_on: lower | higher         # supercritical: side of δe_H with the cycle
    onset_gain_deg2_per_deg           # supercritical: A² per deg beyond δe_H (= m/ℓ)
    fold_deg, fold_amplitude_deg      # subcritical: the cyclic fold (its side gives μ's sign)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.emulation.plant_energy_radius import BifurcationPoint, InvariantSet, _Reader
from psr_ros.core.emulation.plant_oscillator import (
    PATH,
    FastGrowth,
    OscillatorGroundTruth,
    OscillatorPlant,
    acceleration_noise,
    choice,
    knot_tables,
    structure_keys,
)
from psr_ros.core.rig.config import RigConfig, RigConfigError

if TYPE_CHECKING:
    from pathlib import Path

    from numpy.typing import ArrayLike, NDArray

    from psr_ros.core.emulation.plant_energy_radius import _Table

__all__ = ['StuartLandauCoefficients', 'StuartLandauParams', 'StuartLandauPlant']

_DEG = math.pi / 180.0
_COMMON = ('structure', 'criticality', 'delta_e_deg', 'trim_deg', 'omega', 'hopf_deg',
           'growth_slope_per_deg', 'acceleration_noise')
_KEYS = {'supercritical': _COMMON + ('cycles_on', 'onset_gain_deg2_per_deg'),
         'subcritical': _COMMON + ('fold_deg', 'fold_amplitude_deg')}


@dataclass(frozen=True)
class StuartLandauParams:
    """Normal-form coefficients in SI units (rad, 1/s).

    Attributes:
        criticality: ``supercritical`` or ``subcritical``.
        hopf: δe_H, rad.
        slope: dμ/dδe, 1/(s rad), signed: μ = slope (δe − δe_H) > 0 where the fixed point is
            unstable.
        cubic: ℓ (supercritical, the coefficient of −|z|²z) or b (subcritical, of +|z|²z),
            1/(s rad²).
        quintic: c (subcritical, of −|z|⁴z), 1/(s rad⁴); 0 when supercritical.
        fold: δe of the cyclic fold, rad (subcritical), else None.
        acceleration_noise: σ_a, rad s⁻² Hz⁻½.
    """

    criticality: str
    hopf: float
    slope: float
    cubic: float
    quintic: float
    fold: float | None
    acceleration_noise: float

    @property
    def fold_amplitude(self) -> float:
        """Cycle amplitude at the fold, √(b/(2c)), rad (0 when supercritical)."""
        return math.sqrt(self.cubic / (2.0 * self.quintic)) if self.quintic > 0.0 else 0.0


class StuartLandauCoefficients(NamedTuple):
    """Parameter functions at one δe (or an array of them)."""

    trim: NDArray[np.float64]
    omega: NDArray[np.float64]
    mu: NDArray[np.float64]


class StuartLandauPlant(OscillatorPlant[StuartLandauCoefficients]):
    """The Hopf normal form as a pitch plant (see the module docstring)."""

    def __init__(self, params: StuartLandauParams, trim: _Table, omega: _Table, *,
                 speed: float, source: Path | str | None = None) -> None:
        """Build the plant.

        Args:
            params: Normal-form coefficients.
            trim: θ_trim(δe) table, rad.
            omega: ω(δe) table, rad/s.
            speed: V_o, m/s.
            source: Configuration file, for messages.
        """
        super().__init__(acceleration_noise=params.acceleration_noise, speed=speed,
                         source=source)
        self.params = params
        self._trim = trim
        self._omega = omega

    @classmethod
    def from_config(cls, cfg: RigConfig) -> StuartLandauPlant:
        """Build the plant of a rig whose ``plant_1dof.structure`` is ``stuart_landau``.

        Raises:
            RigConfigError: Naming ``rig.plant_1dof.<key>`` on any missing or bad value.
        """
        data = cfg.plant
        if data is None:
            raise RigConfigError(PATH, 'missing', source=cfg.source,
                                 expected='a plant_1dof: section with structure: stuart_landau',
                                 fix='see config/rigs/stuart_landau_super.yaml')
        return cls(*_parse(data, cfg.source), speed=cfg.air.speed, source=cfg.source)

    # ---- growth law ----------------------------------------------------------------------

    def trim(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Trim (fixed-point) pitch angle θ_trim(δe), rad."""
        return self._trim(delta_e)

    def omega(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Pitch frequency ω(δe) of the fixed point and of every cycle, rad/s."""
        return self._omega(delta_e)

    def mu(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Linear growth rate μ(δe) of the fixed point, 1/s."""
        p = self.params
        return p.slope * (np.asarray(delta_e, float) - p.hopf)

    def coefficients(self, delta_e: ArrayLike) -> StuartLandauCoefficients:
        """All parameter functions at δe (rad); pass the result to ``step`` to reuse it."""
        d = np.asarray(delta_e, float)
        return StuartLandauCoefficients(self._trim(d), self._omega(d), self.mu(d))

    def growth(self, r2: ArrayLike, coef: StuartLandauCoefficients) -> NDArray[np.float64]:
        """g(|z|²) = μ − ℓR (supercritical) or μ + bR − cR² (subcritical), 1/s."""
        p = self.params
        r = np.asarray(r2, float)
        if p.criticality == 'supercritical':
            return coef.mu - p.cubic * r
        return coef.mu + r * (p.cubic - p.quintic * r)

    def fast_growth(self, coef: StuartLandauCoefficients) -> FastGrowth:
        """g(|z|², i) in plain floats for the steps of ``coef``."""
        mu = np.atleast_1d(coef.mu).tolist()
        b, c = self.params.cubic, self.params.quintic
        if self.params.criticality == 'supercritical':
            return lambda r, i: mu[i] - b * r
        return lambda r, i: mu[i] + r * (b - c * r)

    # ---- analysis ----------------------------------------------------------------------------

    def invariant_sets(self, delta_e: float) -> tuple[InvariantSet, ...]:
        """Fixed point and cycles at one δe, exact (roots of g).

        Returns:
            The sets sorted by amplitude, with stability and amplitude decay rate
            (``−d(a g)/da`` on a cycle, ``−μ`` at the fixed point; negative: growth).
        """
        p = self.params
        mu = float(self.mu(float(delta_e)))
        # At μ = 0 the supercritical fixed point still attracts (ȧ = −ℓa³), the subcritical
        # one does not (ȧ = +ba³).
        stable = mu < 0.0 or (mu == 0.0 and p.criticality == 'supercritical')
        sets = [InvariantSet('fixed_point', 'trim', 0.0, stable, -mu)]
        if p.criticality == 'supercritical':
            if mu > 0.0:
                sets.append(InvariantSet('cycle', 'large', math.sqrt(mu / p.cubic), True,
                                         2.0 * mu))
        else:
            b, c = p.cubic, p.quintic
            disc = b * b + 4.0 * c * mu
            if disc > 0.0:
                for sign, name in ((1.0, 'large_stable'), (-1.0, 'large_unstable')):
                    r = (b + sign * math.sqrt(disc)) / (2.0 * c)
                    if r > 0.0:
                        rate = -2.0 * r * (b - 2.0 * c * r)
                        sets.append(InvariantSet('cycle', name, math.sqrt(r), rate > 0.0, rate))
        return tuple(sorted(sets, key=lambda s: s.amplitude))

    def ground_truth(self) -> OscillatorGroundTruth:
        """The Hopf point (and for the subcritical form the fold and the hysteresis band)."""
        p = self.params
        tr = self.trim
        if p.criticality == 'supercritical':
            points = [BifurcationPoint(BifurcationKind.HOPF_SUPERCRITICAL, 'large', p.hopf,
                                       float(tr(p.hopf)), 0.0)]
            return OscillatorGroundTruth(self, points, None)
        assert p.fold is not None
        points = [BifurcationPoint(BifurcationKind.HOPF_SUBCRITICAL, 'large', p.hopf,
                                   float(tr(p.hopf)), 0.0),
                  BifurcationPoint(BifurcationKind.CYCLIC_FOLD, 'large', p.fold, float(tr(p.fold)),
                                   p.fold_amplitude)]
        return OscillatorGroundTruth(self, points, (p.fold, p.hopf))


def _parse(data: Mapping[str, Any], source: Path | str | None,
           ) -> tuple[StuartLandauParams, _Table, _Table]:
    """Validate the ``plant_1dof:`` section of a Stuart-Landau plant."""
    p = _Reader(source)
    kind = choice(p, data, 'criticality', PATH, tuple(_KEYS))
    structure_keys(p, data, _KEYS[kind], 'stuart_landau')
    trim, omega = knot_tables(p, data)
    hopf = p.number(data, 'hopf_deg', PATH, 'deg')
    m = p.number(data, 'growth_slope_per_deg', PATH, '1/s per deg', positive=True) / _DEG
    noise = acceleration_noise(p, data)
    if kind == 'supercritical':
        side = choice(p, data, 'cycles_on', PATH, ('lower', 'higher'))
        gain = p.number(data, 'onset_gain_deg2_per_deg', PATH, 'deg^2/deg', positive=True)
        params = StuartLandauParams(kind, hopf * _DEG, m if side == 'higher' else -m,
                                    m / (gain * _DEG), 0.0, None, noise)
        return params, trim, omega
    fold = p.number(data, 'fold_deg', PATH, 'deg')
    a_f = p.number(data, 'fold_amplitude_deg', PATH, 'deg', positive=True) * _DEG
    if fold == hopf:
        raise p.error(f'{PATH}.fold_deg', f'{fold!r} is the Hopf point',
                      'an angle on the side of hopf_deg where the fixed point is stable [deg]',
                      'the hysteresis band lies between fold_deg and hopf_deg')
    # μ < 0 on the fold's side of the Hopf (the fixed point is stable in the band).
    slope = m if fold < hopf else -m
    mu_f = abs(m * (fold - hopf) * _DEG)
    r_f = a_f * a_f
    params = StuartLandauParams(kind, hopf * _DEG, slope, 2.0 * mu_f / r_f, mu_f / r_f**2,
                                fold * _DEG, noise)
    return params, trim, omega
