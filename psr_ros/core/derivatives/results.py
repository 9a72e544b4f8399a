"""The identification's parameters, options (:class:`IdentificationOptions`, ``--fix``
parsing) and result dataclasses (:class:`IdentificationResult` and its parts), and writing
the result documents as JSON (``derivatives.json``, ``identification.json``)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from psr_ros.core.derivatives.psr2dof import SimResult
from psr_ros.core.derivatives.records import IdentificationError, RigRecord
from psr_ros.core.rig.config import AERO_NAMES

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'DEFAULT_BOUNDS', 'PARAMETER_NAMES', 'ExperimentalLoads', 'FitQuality',
    'IdentificationOptions', 'IdentificationResult', 'InnerFit', 'ParameterEstimate', 'Progress',
    'WhitenessTest', 'parse_fix',
]

PARAMETER_NAMES: tuple[str, ...] = tuple(AERO_NAMES)
"""Identifiable parameters, named as the rig configuration's ``aero`` keys."""

DEFAULT_BOUNDS: Mapping[str, tuple[float, float]] = {
    'CL0': (-2.0, 2.0),
    'CLV': (-5.0, 5.0),
    'CLa': (-10.0, 20.0),
    'CLq': (-200.0, 200.0),
    'CLe': (-10.0, 10.0),
    'Cm0': (-1.0, 1.0),
    'CmV': (-5.0, 5.0),
    'Cma': (-20.0, 10.0),
    'Cmq': (-200.0, 100.0),
    'Cme': (-10.0, 10.0),
    'CD0': (0.0, 1.0),
    'k': (0.0, 5.0),
}
"""Default bounds of the fit, per rad where angular: wide, only excluding the unphysical."""

MAX_DELAY_GRID = 1000
"""Most coarse-grid delays one identification may try (the paper's 0.01-0.4 s at 20 ms: 20)."""


@dataclass(frozen=True)
class IdentificationOptions:
    """Settings of a two-tier identification.

    Attributes:
        delay_min: Smallest transport delay searched, s.
        delay_max: Largest transport delay searched, s (equal to delay_min: fixed delay).
        delay_step: Spacing of the coarse delay grid, s.
        delay_tol: Absolute tolerance of the refined delay, s.
        ftol: Relative cost change that ends an inner fit (the paper's 1e-6).
        max_nfev: Function evaluations allowed per inner fit (the paper's 1000).
        coarse_ftol: ftol of the coarse-grid fits (they only have to rank the delays).
        stride: Sample periods per RK4 step of the accurate fits.
        coarse_stride: Sample periods per RK4 step on the coarse grid.
        decimate: Use every ``decimate``-th sample in the accurate fits' residuals.
        coarse_decimate: Likewise on the coarse grid; the default keeps only the RK4 nodes,
            which makes a grid fit ~5x cheaper.
        coarse_max_nfev: max_nfev of the coarse-grid fits.
        fix: Parameters held at given values, e.g. ``{'CLV': 0.0}``.
        bounds: Bounds replacing the defaults for some parameters, (lower, upper).
        noise: Residual weights σ_θ, σ_γ (rad): each output's residual is divided by its σ.
            Only the ratio matters to the estimates; the error bars use the noise estimated
            from the residuals.
        initial: ``'trim'`` (start from the model's trim at the first tailplane sample; the
            record must begin at rest) or ``'measured'`` (the first measured θ, q, γ, γ̇).
        max_workers: Worker processes for campaigns and sensitivity analyses (<= 2 here).
    """

    delay_min: float = 0.01
    delay_max: float = 0.4
    delay_step: float = 0.02
    delay_tol: float = 1e-5
    ftol: float = 1e-6
    max_nfev: int = 1000
    coarse_ftol: float = 1e-3
    stride: int = 5
    coarse_stride: int = 20
    decimate: int = 1
    coarse_decimate: int = 20
    coarse_max_nfev: int = 20
    fix: Mapping[str, float] = field(default_factory=dict)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    noise: tuple[float, float] = (1e-3, 1e-3)
    initial: str = 'trim'
    max_workers: int = 2

    def validated(self) -> IdentificationOptions:
        """Return self after checking every value.

        Raises:
            IdentificationError: Naming the offending option and the fix.
        """
        if not (0.0 <= self.delay_min <= self.delay_max) or not math.isfinite(self.delay_max):
            raise IdentificationError(
                f'delay range {self.delay_min}-{self.delay_max} s is invalid: give '
                f'0 <= delay_min <= delay_max (s), e.g. 0.01-0.4')
        if self.delay_step <= 0.0 or self.delay_tol <= 0.0:
            raise IdentificationError('delay_step and delay_tol must be positive (s)')
        if (self.delay_max - self.delay_min) / self.delay_step > MAX_DELAY_GRID:
            raise IdentificationError(
                f'delay range {self.delay_min:g}-{self.delay_max:g} s at delay_step '
                f'{self.delay_step:g} s is more than {MAX_DELAY_GRID} coarse fits: narrow the '
                'range or coarsen delay_step')
        if not (0.0 < self.ftol < 1.0 and 0.0 < self.coarse_ftol < 1.0):
            raise IdentificationError('ftol and coarse_ftol must lie in (0, 1)')
        if self.max_nfev < 1 or self.coarse_max_nfev < 1:
            raise IdentificationError('max_nfev and coarse_max_nfev must be >= 1')
        for name in ('stride', 'coarse_stride', 'decimate', 'coarse_decimate'):
            if int(getattr(self, name)) < 1:
                raise IdentificationError(f'{name} must be an integer >= 1')
        unknown = sorted((set(self.fix) | set(self.bounds)) - set(PARAMETER_NAMES))
        if unknown:
            raise IdentificationError(
                f'unknown parameter(s) {", ".join(unknown)}: use the rig aero keys '
                f'{", ".join(PARAMETER_NAMES)}')
        if len(self.fix) == len(PARAMETER_NAMES):
            raise IdentificationError('every parameter is fixed: nothing left to identify')
        for name, (lo, hi) in self.bounds.items():
            if not lo < hi:
                raise IdentificationError(f'bounds of {name} must satisfy lower < upper')
        for name, value in self.fix.items():
            if not math.isfinite(float(value)):
                raise IdentificationError(f'fixed value of {name} must be finite')
        if len(self.noise) != 2 or min(self.noise) <= 0.0:
            raise IdentificationError('noise must be two positive σ values (θ, γ), rad')
        if self.initial not in ('trim', 'measured'):
            raise IdentificationError("initial must be 'trim' or 'measured'")
        if self.max_workers < 1:
            raise IdentificationError('max_workers must be >= 1')
        return self

    def bounds_of(self, name: str) -> tuple[float, float]:
        """Bounds of one parameter (option override, else the default)."""
        lo, hi = self.bounds.get(name, DEFAULT_BOUNDS[name])
        return float(lo), float(hi)


@dataclass(frozen=True)
class ParameterEstimate:
    """One identified (or fixed) derivative.

    Attributes:
        name: Rig config aero key.
        value: Estimate (per rad where angular).
        std_error: Cramér-Rao standard error (0 for a fixed parameter, inf if unidentifiable).
        ci95: 95 % confidence interval, value ± 1.96 std_error.
        at_bound: Whether the estimate sits on a bound (its error bar is then not meaningful).
        fixed: Whether the parameter was held fixed.
        bounds: (lower, upper) used.
    """

    name: str
    value: float
    std_error: float
    ci95: tuple[float, float]
    at_bound: bool
    fixed: bool
    bounds: tuple[float, float]


@dataclass(frozen=True)
class WhitenessTest:
    """Residual whiteness by the normalised autocorrelation (lags 1..L samples).

    Attributes:
        lags: Number of lags tested.
        bound: ±1.96/√N band of a white sequence's autocorrelation.
        fraction_outside: Fraction of lags outside the band (~0.05 for white residuals).
        ljung_box_q: Ljung-Box statistic over the lags.
        p_value: χ²(L) upper-tail probability of Q.
        white: Whether the residuals pass (p_value > 0.01).
    """

    lags: int
    bound: float
    fraction_outside: float
    ljung_box_q: float
    p_value: float
    white: bool


@dataclass(frozen=True)
class FitQuality:
    """How well the fitted model reproduces the record.

    Attributes:
        r2_theta: Coefficient of determination of θ (1 - SS_res/SS_tot).
        r2_gamma: Likewise of γ.
        rms_theta: RMS θ residual, rad.
        rms_gamma: RMS γ residual, rad.
        whiteness_theta: Whiteness test of the θ residuals.
        whiteness_gamma: Whiteness test of the γ residuals.
    """

    r2_theta: float
    r2_gamma: float
    rms_theta: float
    rms_gamma: float
    whiteness_theta: WhitenessTest
    whiteness_gamma: WhitenessTest


@dataclass(frozen=True)
class InnerFit:
    """One fixed-delay fit.

    Attributes:
        delay: Transport delay, s.
        values: Free parameter values at the end, by name.
        cost: ½ Σ (weighted residual)² over all samples with the accurate integration (a
            coarse fit's solution is re-scored so).
        nfev: Residual evaluations.
        njev: Jacobian evaluations.
        level: ``'coarse'`` (grid) or ``'fine'`` (refinement, final).
        success: Whether least_squares reported convergence.
        message: least_squares' message.
        at_bound: Names of free parameters on a bound.
    """

    delay: float
    values: Mapping[str, float]
    cost: float
    nfev: int
    njev: int
    level: str
    success: bool
    message: str
    at_bound: tuple[str, ...] = ()


@dataclass(frozen=True)
class ExperimentalLoads:
    """Loads reconstructed from the measured motion (Gatto Figs. 10-11, 'experimental').

    γ̈ and θ̈ come from a Savitzky-Golay second derivative (0.15 s window, cubic), so they are
    smoothed; the paper notes the same unsteadiness from differentiating γ twice.

    Attributes:
        t: Sample times, s.
        r_gamma: Tangential strut force from the model, R_γ = Q_mod / r, N.
        cm: Pitching-moment coefficient, I_yy θ̈ / (q̄ S c̄) with the local q̄.
    """

    t: NDArray[np.float64]
    r_gamma: NDArray[np.float64]
    cm: NDArray[np.float64]


@dataclass(frozen=True)
class Progress:
    """A progress report from a running identification.

    Attributes:
        stage: ``'grid'``, ``'refine'``, ``'curvature'`` or ``'done'``.
        done: Fits completed in this stage.
        total: Fits planned in this stage (an estimate for ``'refine'``).
        delay: Delay of the last fit, s.
        cost: Cost of the last fit.
        message: One line for a human.
    """

    stage: str
    done: int
    total: int
    delay: float
    cost: float
    message: str


ProgressCallback = Callable[[Progress], None]


@dataclass(frozen=True)
class IdentificationResult:
    """Outcome of a two-tier identification (everything the JSON and figures show).

    Attributes:
        parameters: Every parameter of ``PARAMETER_NAMES``, free and fixed, in that order.
        delay: Identified transport delay, s.
        delay_std_error: Its standard error from the profile-cost curvature, s (nan if the
            delay was fixed or the curvature is not positive).
        delay_at_bound: Whether the delay sits on the search range's edge.
        cost: Final cost, ½ Σ (r_j / σ_j)² with the ``noise`` weights.
        n_samples: Time samples used per output.
        covariance: Covariance of the free parameters (order ``free_names``).
        correlation: Their correlation matrix.
        free_names: Names of the free parameters.
        fit: Fit quality.
        delay_profile: (delay, cost) of every fit, sorted by delay; coarse-grid points are
            scored with the accurate residuals at their coarse solution (so they lie on or
            just above the accurate profile).
        fits: Every inner fit, in the order run.
        record: The record fitted.
        simulation: The fitted model's response (stride-1 reconstruction on the samples).
        experimental: Loads reconstructed from the measured motion.
        noise_estimate: σ̂_θ, σ̂_γ estimated from the residuals, rad.
        options: The options used.
        elapsed: Wall time, s.
        success: Whether the final fit converged.
        message: Summary and warnings.
    """

    parameters: tuple[ParameterEstimate, ...]
    delay: float
    delay_std_error: float
    delay_at_bound: bool
    cost: float
    n_samples: int
    covariance: NDArray[np.float64]
    correlation: NDArray[np.float64]
    free_names: tuple[str, ...]
    fit: FitQuality
    delay_profile: tuple[tuple[float, float], ...]
    fits: tuple[InnerFit, ...]
    record: RigRecord
    simulation: SimResult
    experimental: ExperimentalLoads
    noise_estimate: tuple[float, float]
    options: IdentificationOptions
    elapsed: float
    success: bool
    message: str

    def values(self) -> dict[str, float]:
        """All parameter values by name."""
        return {p.name: p.value for p in self.parameters}

    def std_errors(self) -> dict[str, float]:
        """All standard errors by name (0 for fixed parameters)."""
        return {p.name: p.std_error for p in self.parameters}

    def parameter(self, name: str) -> ParameterEstimate:
        """The estimate of one parameter."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The ``derivatives.json`` document (the CLI contract; non-finite numbers as None)."""
        return {
            'parameters': {
                p.name: {'value': _num(p.value), 'std_error': _num(p.std_error),
                         'ci95': [_num(p.ci95[0]), _num(p.ci95[1])], 'at_bound': p.at_bound}
                for p in self.parameters
            },
            'delay': {'value': _num(self.delay), 'std_error': _num(self.delay_std_error)},
            'cost': _num(self.cost),
            'n_samples': int(self.n_samples),
            'correlation': {'names': list(self.free_names),
                            'matrix': [[_num(v) for v in row] for row in self.correlation]},
            'fit': {'r2_theta': _num(self.fit.r2_theta), 'r2_gamma': _num(self.fit.r2_gamma)},
            'delay_profile': [[_num(d), _num(c)] for d, c in self.delay_profile],
        }

    def details(self) -> dict[str, Any]:
        """Everything else worth keeping next to the contract document."""
        def white(w: WhitenessTest) -> dict[str, Any]:
            return {'lags': w.lags, 'bound': _num(w.bound),
                    'fraction_outside': _num(w.fraction_outside),
                    'ljung_box_q': _num(w.ljung_box_q), 'p_value': _num(w.p_value),
                    'white': w.white}

        return {
            'source': self.record.source,
            't_offset': self.record.t_offset,
            'duration': float(self.record.t[-1] - self.record.t[0]),
            'fixed': {p.name: p.value for p in self.parameters if p.fixed},
            'bounds': {p.name: list(p.bounds) for p in self.parameters},
            'delay_at_bound': self.delay_at_bound,
            'noise_estimate': {'theta': self.noise_estimate[0], 'gamma': self.noise_estimate[1]},
            'fit': {'rms_theta': self.fit.rms_theta, 'rms_gamma': self.fit.rms_gamma,
                    'whiteness_theta': white(self.fit.whiteness_theta),
                    'whiteness_gamma': white(self.fit.whiteness_gamma)},
            'fits': [{'delay': f.delay, 'cost': _num(f.cost), 'level': f.level,
                      'nfev': f.nfev, 'njev': f.njev, 'success': f.success,
                      'at_bound': list(f.at_bound)} for f in self.fits],
            'options': {
                'delay_min': self.options.delay_min, 'delay_max': self.options.delay_max,
                'delay_step': self.options.delay_step, 'ftol': self.options.ftol,
                'max_nfev': self.options.max_nfev, 'stride': self.options.stride,
                'coarse_stride': self.options.coarse_stride,
                'noise': list(self.options.noise), 'initial': self.options.initial,
            },
            'notes': list(self.record.notes),
            'elapsed_s': self.elapsed,
            'success': self.success,
            'message': self.message,
        }


def _num(v: float) -> float | None:
    """A JSON-safe number: None for nan/inf."""
    v = float(v)
    return v if math.isfinite(v) else None


def parse_fix(items: Sequence[str]) -> dict[str, float]:
    """Parse ``NAME=VALUE`` items (rig aero keys, values per rad) into a dict.

    Raises:
        IdentificationError: For a malformed item, an unknown name or a non-number.
    """
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition('=')
        name = name.strip()
        if not sep or not name:
            raise IdentificationError(f'--fix {item!r} is not NAME=VALUE, e.g. CLV=0')
        if name not in PARAMETER_NAMES:
            raise IdentificationError(f'--fix {item!r}: unknown parameter {name!r}; use one of '
                                      f'{", ".join(PARAMETER_NAMES)}')
        try:
            v = float(value)
        except ValueError:
            raise IdentificationError(f'--fix {item!r}: {value!r} is not a number') from None
        if not math.isfinite(v):
            raise IdentificationError(f'--fix {item!r}: the value must be finite')
        out[name] = v
    return out


def write_json(path: Path, doc: object) -> None:
    """Write a result document as strict JSON (a nan is a bug in the document, not a value)."""
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + '\n', encoding='utf-8')


def write_identification_json(result: IdentificationResult, out_dir: Path | str) -> Path:
    """Write ``derivatives.json`` (the contract) and ``identification.json`` into ``out_dir``.

    Returns:
        Path of ``derivatives.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / 'derivatives.json'
    write_json(path, result.to_dict())
    write_json(out / 'identification.json', result.details())
    return path
