"""The tanh-envelope limit-cycle model as a stochastic test plant of the 1-DOF pitch rig.

The model of Davidson, Lowenberg & di Bernardo, "Experimental analysis and modelling of limit
cycles in a dynamic wind-tunnel rig" (2003), Sec. V, with a tabulated bifurcation diagram
(``limit_cycle_table``, e.g. config/models/hawk_table1.yaml), turned into a plant whose
trajectories are the model's own. Relative to the trim the model moves as ``θ = Ψ sin χ``,
``χ̇ = ω``, and its envelope obeys the logistic law (the corrected Eq. 21)

    Ψ' = (K/Δ)(Ψ − A)(Ψ − A_u),   Δ = (A_u − A)/2,

where, by the A_u rule, A is the stable and A_u the unstable one of the two consecutive
invariant sets of the table that bracket the current amplitude. Given the table at one δe that
is a well-defined ODE in the amplitude alone: the right-hand side is a continuous, piecewise
quadratic function of Ψ that vanishes exactly at the table's sets, has slope −2K at each stable
set and +2K at each unstable one (the envelope's asymptotic rate), so the sets are exactly the
table's, with the table's stabilities, and nothing else is invariant. No approximation was
needed. Beyond the bounding cycle a_max the model has no law; the plant continues there as an
undamped harmonic oscillation (g = 0), the model's own fallback.

As an ``OscillatorPlant`` (see ``plant_oscillator`` for the coordinates, pitch rate, gust and
noise) the growth law is ``g = Ψ'/Ψ = λ`` of the model, evaluated by the model's own
``select_envelope`` (the A_u rule) and λ function. With ``x = Ψ sin χ``, ``y = −Ψ cos χ`` this
reproduces the model's Eq. 2-3 (``θ̇ = Ψ ω cos χ + λ θ``), so on a noise-free plant the
per-step estimator recovers Ψ = |z| exactly. The tables (trim, ω and K linear in δe, the set
amplitudes by branch) are held at their end rows outside the table's δe range.

Configuration (``plant_1dof:`` of the rig YAML)::

    structure: tanh_envelope
    table: ../models/hawk_table1.yaml   # relative to the rig file's folder
    acceleration_noise: 0.05            # σ_a, rad s^-2 Hz^-1/2

Ground truth is the table's: its Hopf points (supercritical where the born cycle is stable,
subcritical where it is unstable), its folds (at the fold amplitude of the table), their
branches, and the hysteresis band between a fold and a subcritical Hopf of the same family.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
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
    structure_keys,
)
from psr_ros.core.limit_cycle.model import _lam, select_envelope
from psr_ros.core.limit_cycle.table import (
    LimitCycleTable,
    ModelParameters,
    TableError,
    load_table,
)
from psr_ros.core.rig.config import RigConfig, RigConfigError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

__all__ = ['EnvelopeCoefficients', 'TanhEnvelopePlant', 'branch_names']

_KEYS = ('structure', 'table', 'acceleration_noise')


class EnvelopeCoefficients(NamedTuple):
    """Table parameters at one δe (or an array of them), held at the table's end rows."""

    trim: NDArray[np.float64]
    omega: NDArray[np.float64]
    parameters: ModelParameters


def branch_names(table: LimitCycleTable) -> tuple[tuple[str, str], ...]:
    """(family, name) of each branch of the table, in the convention of ``GroundTruth1Dof``.

    Branches that meet at a fold form a family; families are ranked by their largest amplitude
    and named ``large`` (one family), ``small`` and ``large`` (two), else ``cycles1``, ....
    A branch alone in its family has the family's name, otherwise the name is suffixed with
    ``_stable`` or ``_unstable`` (and a counter if that is still ambiguous).

    Returns:
        (family, name) pairs in the order of ``table.branches``.
    """
    branches = table.branches
    family = list(range(len(branches)))

    def root(i: int) -> int:
        while family[i] != i:
            i = family[i]
        return i

    ends: dict[float, list[int]] = {}
    for i, b in enumerate(branches):
        for event, x in ((b.start_event, b.delta_e[0]), (b.end_event, b.delta_e[-1])):
            if event == 'fold':
                ends.setdefault(float(x), []).append(i)
    for members in ends.values():
        for j in members[1:]:
            family[root(j)] = root(members[0])
    roots = sorted({root(i) for i in range(len(branches))},
                   key=lambda r: max(float(np.max(branches[i].amplitude))
                                     for i in range(len(branches)) if root(i) == r))
    labels = {1: ('large',), 2: ('small', 'large')}.get(
        len(roots), tuple(f'cycles{k + 1}' for k in range(len(roots))))
    fam_name = {r: labels[k] for k, r in enumerate(roots)}
    names: list[str] = []
    families: list[str] = []
    for i, b in enumerate(branches):
        base = fam_name[root(i)]
        size = sum(1 for j in range(len(branches)) if root(j) == root(i))
        name = base if size == 1 else f'{base}_{"stable" if b.stable else "unstable"}'
        k = 2
        while name in names:
            name = f'{base}_{"stable" if b.stable else "unstable"}{k}'
            k += 1
        names.append(name)
        families.append(base)
    return tuple(zip(families, names))


class TanhEnvelopePlant(OscillatorPlant[EnvelopeCoefficients]):
    """The tanh-envelope model of a limit-cycle table as a pitch plant (module docstring)."""

    def __init__(self, table: LimitCycleTable, *, acceleration_noise: float, speed: float,
                 source: Path | str | None = None) -> None:
        """Build the plant.

        Args:
            table: The model table.
            acceleration_noise: σ_a, rad s⁻² Hz⁻½.
            speed: V_o, m/s.
            source: Configuration file, for messages.
        """
        super().__init__(acceleration_noise=acceleration_noise, speed=speed, source=source)
        self.table = table
        labels = branch_names(table)
        self._names = tuple(name for _, name in labels)
        self._families = tuple(family for family, _ in labels)
        self._lo, self._hi = table.delta_e_range
        self._rows = np.array([(r.delta_e, r.theta_trim, r.omega) for r in table.rows]).T

    @classmethod
    def from_config(cls, cfg: RigConfig) -> TanhEnvelopePlant:
        """Build the plant of a rig whose ``plant_1dof.structure`` is ``tanh_envelope``.

        Raises:
            RigConfigError: Naming ``rig.plant_1dof.<key>`` on a missing or bad value, or a
                table that cannot be loaded.
        """
        data: Mapping[str, Any] | None = cfg.plant
        if data is None:
            raise RigConfigError(PATH, 'missing', source=cfg.source,
                                 expected='a plant_1dof: section with structure: tanh_envelope',
                                 fix='see config/rigs/hawk_tanh_envelope.yaml')
        p = _Reader(cfg.source)
        structure_keys(p, data, _KEYS, 'tanh_envelope')
        noise = acceleration_noise(p, data)
        name = data['table']
        if not isinstance(name, str) or not name:
            raise p.error(f'{PATH}.table', f'{name!r} is not a file name',
                          'the path of a limit-cycle table YAML',
                          'e.g. table: ../models/hawk_table1.yaml')
        path = Path(name)
        if not path.is_absolute():
            if cfg.source is None:
                raise p.error(f'{PATH}.table', f'relative path {name!r} without a rig file',
                              'an absolute path', 'load the rig from its file, or give an '
                              'absolute table path')
            path = Path(cfg.source).parent / path
        try:
            table = load_table(path)
        except TableError as exc:
            raise p.error(f'{PATH}.table', f'cannot use {path} ({exc})',
                          'a valid limit-cycle table', 'correct the path or the table') from exc
        return cls(table, acceleration_noise=noise, speed=cfg.air.speed, source=cfg.source)

    # ---- growth law ----------------------------------------------------------------------

    def _clip(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        clipped: NDArray[np.float64] = np.clip(np.asarray(delta_e, float), self._lo, self._hi)
        return clipped

    def trim(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Trim (fixed-point) pitch angle θ_trim(δe), rad (the table's, linear in δe)."""
        trim: NDArray[np.float64] = np.interp(self._clip(delta_e), self._rows[0], self._rows[1])
        return trim

    def omega(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        """Pitch frequency ω(δe), rad/s (the table's, linear in δe)."""
        omega: NDArray[np.float64] = np.interp(self._clip(delta_e), self._rows[0],
                                               self._rows[2])
        return omega

    def coefficients(self, delta_e: ArrayLike) -> EnvelopeCoefficients:
        """Table parameters at δe (rad): arrays of the shape of δe (scalar: shape (1,))."""
        d = self._clip(delta_e)
        prm = self.table.parameters_at(d)
        shape = d.shape
        return EnvelopeCoefficients(prm.theta_trim.reshape(shape),
                                    prm.omega.reshape(shape), prm)

    def growth(self, r2: ArrayLike, coef: EnvelopeCoefficients) -> NDArray[np.float64]:
        """λ = Ψ'/Ψ of the model at amplitude Ψ = √r2, 1/s (0 beyond the bounding cycle)."""
        psi_nd = np.sqrt(np.asarray(r2, float))
        shape = np.broadcast_shapes(psi_nd.shape, coef.trim.shape)
        psi = np.broadcast_to(psi_nd, shape).ravel()
        prm = coef.parameters
        a, a_u, divergent = select_envelope(psi, np.zeros_like(psi), prm)
        k = np.broadcast_to(prm.k, a.shape)
        a = np.where(divergent, 0.0, a)
        a_u = np.where(divergent, 1.0, a_u)
        kd = np.where(divergent, 0.0, 2.0 * k / (a_u - a))  # K/Δ
        return _lam(psi, a, a_u, kd, a * a_u).reshape(shape)

    def fast_growth(self, coef: EnvelopeCoefficients) -> FastGrowth:
        """λ(Ψ², i) in plain floats: the A_u rule and λ written out for one sample."""
        sets = coef.parameters.sets
        amps = sets.amplitudes.tolist()
        count = sets.count.tolist()
        k_l: list[float] = np.broadcast_to(coef.parameters.k, sets.count.shape).tolist()
        sqrt = math.sqrt

        def g(r2: float, i: int) -> float:
            psi = sqrt(r2)
            row: list[float] = amps[i]
            n = count[i]
            j = 0
            while j + 1 < n and row[j + 1] <= psi:
                j += 1
            if j >= n - 1:
                return 0.0  # beyond a_max: harmonic fallback
            lower, upper = row[j], row[j + 1]
            if (n - 1 - j) % 2 == 1:  # the lower set is stable
                a, a_u = lower, upper
            else:
                a, a_u = upper, lower
            kd = 2.0 * k_l[i] / (a_u - a)
            if a == 0.0 or a_u == 0.0:
                return kd * (psi - a - a_u)
            return kd * (psi - a) * (psi - a_u) / psi

        return g

    # ---- analysis ----------------------------------------------------------------------------

    def _branch_at(self, delta_e: float) -> dict[float, str]:
        out = {}
        for name, b in zip(self._names, self.table.branches):
            amp = b.evaluate_scalar(delta_e)
            if math.isfinite(amp):
                out[amp] = name
        return out

    def invariant_sets(self, delta_e: float) -> tuple[InvariantSet, ...]:
        """Fixed point and cycles of the table at one δe (the bounding cycle left out).

        Returns:
            The sets sorted by amplitude; the amplitude decay rate is ±2K (the envelope's
            asymptotic rate; negative: growth).
        """
        d = float(self._clip(float(delta_e)))
        prm = self.table.parameters_at(d)
        n = int(prm.sets.count[0])
        k2 = 2.0 * float(prm.k[0])
        names = self._branch_at(d)
        sets = []
        for amp, stable in zip(prm.sets.amplitudes[0, :n - 1].tolist(),
                               prm.sets.stable[0, :n - 1].tolist()):
            rate = k2 if stable else -k2
            if amp == 0.0:
                sets.append(InvariantSet('fixed_point', 'trim', 0.0, bool(stable), rate))
            else:
                sets.append(InvariantSet('cycle', names[amp], float(amp), bool(stable), rate))
        return tuple(sets)

    def ground_truth(self) -> OscillatorGroundTruth:
        """The table's Hopf points and folds, with their branches and the hysteresis band."""
        points: list[BifurcationPoint] = []
        for b in self.table.bifurcations:
            x = b.delta_e
            family, br, end = next(
                (fam, br, end) for fam, br in zip(self._families, self.table.branches)
                for end in (0, -1)
                if (br.start_event, br.end_event)[end] == b.kind and br.delta_e[end] == x)
            if b.kind == 'hopf':
                kind = (BifurcationKind.HOPF_SUPERCRITICAL if br.stable
                        else BifurcationKind.HOPF_SUBCRITICAL)
                amp = 0.0
            else:
                kind = BifurcationKind.CYCLIC_FOLD
                amp = float(br.amplitude[end])
            points.append(BifurcationPoint(kind, family, x, float(self.trim(x)), amp))
        band = None
        for fold in (p for p in points if p.kind == BifurcationKind.CYCLIC_FOLD):
            sub = [p for p in points
                   if p.kind == BifurcationKind.HOPF_SUBCRITICAL and p.branch == fold.branch]
            if sub:
                band = (fold.delta_e, sub[0].delta_e)
                break
        return OscillatorGroundTruth(self, points, band)

