"""Output-error identification of the 2-DOF rig's aerodynamic derivatives.

The procedure is the two-tier optimisation of Gatto 2009, "Application of a pendulum support
test rig for aircraft stability derivative estimation" (Sec. III.D): an inner bounded
nonlinear least-squares fit of the derivatives of Eq. 14 to the measured pitch θ and heave γ
at a fixed transport delay, driven by the *measured* tailplane angle, and an outer search over
the delay (0.01-0.4 s) for the smallest cost. The inner fit uses
``scipy.optimize.least_squares(method='trf')`` with the paper's tolerances (1e-6 relative
cost change, 1000 function evaluations).

What makes it fast (one 20 s, 1 kHz record in seconds rather than minutes):

* The Jacobian is not finite-differenced through the simulation. The forward sensitivity
  equations ``Ṡ = A(t) S + B(t)`` (A = ∂f/∂x, B = ∂f/∂p along the trajectory) are linear, so
  A and B are evaluated vectorised (exactly, by the complex step of
  ``Psr2DofModel.sensitivities``) at every RK4 stage of the nominal run, each
  step's affine RK4 map ``S ← Φ S + Γ`` is formed for all steps at once, and only the
  4 x n_p recursion runs in Python. One Jacobian costs about two simulations instead of
  n_p + 1.
* The simulation runs RK4 at ``stride`` sample periods (the dynamics are below 1 Hz; the
  samples in between are Hermite-filled by ``Psr2DofModel.simulate``).
* The delay grid is coarse (``delay_step``), fitted with a coarser integration and a looser
  tolerance, each fit warm-started from its neighbour; only the bracket around the best grid
  point is refined (bounded Brent) with the full-accuracy fit.

Error bars follow the output-error Cramér-Rao bound of Klein & Morelli (SIDPAC's ``oe``):
``Cov = M⁻¹``, ``M = Σ_j S_jᵀ S_j / σ̂_j²`` with the per-output noise variance σ̂_j² estimated
from the residuals, i.e. ``s² (JᵀJ)⁻¹`` for equally weighted outputs, computed from the SVD of
the scaled Jacobian rather than by forming and inverting JᵀJ. The delay's standard error comes
from the curvature of the profile cost: for whitened residuals the profile cost is a negative
log-likelihood, so ``σ_τ² = s² / J''(τ)``.

Units: SI, angles in rad, derivatives per rad; times in s.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np

from psr_ros.core.derivatives.psr2dof import (
    Psr2DofConstants,
    Psr2DofError,
    Psr2DofModel,
    SimResult,
    held_input,
)
from psr_ros.core.derivatives.psr2dof import (
    _stage_inputs as _rk4_stage_inputs,  # simulate's exact inputs
)
from psr_ros.core.rig.config import AERO_NAMES
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.bag.columns import RigSampleColumns
    from psr_ros.core.rig.config import RigConfig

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

# Parameters that move the static trim (the rate and speed terms vanish at rest).
_TRIM_PARAMETERS = frozenset({'CL0', 'CLa', 'CLe', 'Cm0', 'Cma', 'Cme', 'CD0', 'k'})

Z95 = 1.959963984540054
"""Two-sided 95 % normal quantile (N is in the tens of thousands, so t ≈ normal)."""


MAX_DELAY_GRID = 1000
"""Most coarse-grid delays one identification may try (the paper's 0.01-0.4 s at 20 ms: 20)."""


class IdentificationError(InputError):
    """A record, option or configuration cannot be identified; the message says the fix."""


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RigRecord:
    """A measured (or synthetic) rig record on a uniform time grid.

    Attributes:
        t: Sample times, s (uniform).
        theta: Pitch angle θ, rad.
        gamma: Heave angle γ, rad.
        delta_e: Measured tailplane angle η, rad.
        q: Pitch rate, rad/s (optional, used only for the experimental loads).
        gamma_dot: Heave rate, rad/s (optional, likewise).
        source: Where the record came from (bag path or a description).
        t_offset: Time of ``t[0]`` from the start of the source record, s.
        notes: Anything done to the data on loading (resampling, trimming).
    """

    t: NDArray[np.float64]
    theta: NDArray[np.float64]
    gamma: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    q: NDArray[np.float64] | None = None
    gamma_dot: NDArray[np.float64] | None = None
    source: str = ''
    t_offset: float = 0.0
    notes: tuple[str, ...] = ()

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return float(self.t[-1] - self.t[0]) / (self.t.size - 1)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    def window(self, t_start: float = 0.0, t_end: float = 0.0) -> RigRecord:
        """The part between t_start and t_end (s from this record's start; 0, 0 = all).

        Raises:
            IdentificationError: If the window is empty, reversed or outside the record.
        """
        if t_start == 0.0 and t_end == 0.0:
            return self
        span = float(self.t[-1] - self.t[0])
        end = span if t_end == 0.0 else float(t_end)
        if not (math.isfinite(t_start) and math.isfinite(end)) or t_start < 0.0 or end <= t_start:
            raise IdentificationError(
                f'window t_start={t_start} s, t_end={t_end} s is empty or reversed: give '
                f'0 <= t_start < t_end <= {span:.3f} s (0, 0 = the whole record)')
        if t_start >= span or end > span + 0.5 * self.dt:
            raise IdentificationError(
                f'window {t_start}-{end} s lies outside the record, which is {span:.3f} s '
                f'long: give 0 <= t_start < t_end <= {span:.3f} s')
        rel = self.t - self.t[0]
        keep = (rel >= t_start - 1e-9) & (rel <= end + 1e-9)

        def cut(a: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
            return None if a is None else a[keep]

        return replace(self, t=self.t[keep], theta=self.theta[keep], gamma=self.gamma[keep],
                       delta_e=self.delta_e[keep], q=cut(self.q),
                       gamma_dot=cut(self.gamma_dot), t_offset=self.t_offset + t_start)

    def with_bias(self, theta: float = 0.0, gamma: float = 0.0,
                  delta_e: float = 0.0) -> RigRecord:
        """The record with constant biases added to the measured signals, rad."""
        return replace(self, theta=self.theta + theta, gamma=self.gamma + gamma,
                       delta_e=self.delta_e + delta_e)


def record_from_columns(cols: RigSampleColumns, source: str = '') -> RigRecord:
    """Build a record from ``bag_columns.RigSampleColumns``.

    Samples with a non-finite θ, γ or η are dropped; a grid that is not uniform within 1 %
    (lost samples) is resampled onto a uniform grid at the median period, and the record's
    ``notes`` say so: the measured motion by linear interpolation, the tailplane angle by
    holding each sample (the rig holds it between samples, and so does the model).

    Args:
        cols: The columns (``stamp_ns`` or ``stamp``, ``theta``, ``gamma``, ``delta_e``,
            ``q``, ``gamma_dot``).
        source: Description of the source (the bag path).

    Returns:
        The record, times from 0 at the first sample.

    Raises:
        IdentificationError: If fewer than 100 usable samples remain.
    """
    stamp_ns = getattr(cols, 'stamp_ns', None)
    if stamp_ns is not None and len(stamp_ns):
        # From the exact integer stamps: float seconds since the epoch keep only ~0.2 µs.
        ns = np.asarray(stamp_ns, dtype=np.int64)
        t = (ns - ns.min()).astype(float) * 1e-9
    else:
        t = np.asarray(cols.stamp, dtype=float)
    arrays = {k: np.asarray(getattr(cols, k), dtype=float)
              for k in ('theta', 'gamma', 'delta_e', 'q', 'gamma_dot')}
    ok = np.isfinite(t) & np.isfinite(arrays['theta']) & np.isfinite(arrays['gamma']) & \
        np.isfinite(arrays['delta_e'])
    notes: list[str] = []
    if not np.all(ok):
        notes.append(f'dropped {int(np.sum(~ok))} samples with non-finite theta/gamma/delta_e')
    t = t[ok]
    arrays = {k: v[ok] for k, v in arrays.items()}
    order = np.argsort(t, kind='stable')
    t = t[order]
    arrays = {k: v[order] for k, v in arrays.items()}
    if t.size < 100:
        raise IdentificationError(
            f'{source or "record"}: only {t.size} usable RigSample messages; a fit needs a '
            f'record of at least 100 samples (seconds of data at the rig rate)')
    t = t - t[0]
    steps = np.diff(t)
    dt = float(np.median(steps))
    if dt <= 0.0:
        raise IdentificationError(f'{source or "record"}: sample stamps do not increase')
    if np.max(np.abs(steps - dt)) > 0.01 * dt:
        n = int(round(t[-1] / dt)) + 1
        grid = np.arange(n) * dt
        arrays = {k: held_input(t, v, grid) if k == 'delta_e' else np.interp(grid, t, v)
                  for k, v in arrays.items()}
        notes.append(f'non-uniform stamps resampled onto a uniform {dt * 1e3:.4g} ms grid')
        t = grid
    return RigRecord(t=t, theta=arrays['theta'], gamma=arrays['gamma'],
                     delta_e=arrays['delta_e'], q=arrays['q'], gamma_dot=arrays['gamma_dot'],
                     source=source, notes=tuple(notes))


def load_record(bag_path: str | Path, t_start: float = 0.0, t_end: float = 0.0,
                topic: str | None = None) -> RigRecord:
    """Read a RigSample topic of a bag into a record, optionally windowed.

    Args:
        bag_path: Bag directory or storage file.
        t_start: Window start, s from the first sample (0, 0 = the whole record).
        t_end: Window end, s from the first sample.
        topic: RigSample topic (default ``/psr/rig/sample`` or the only RigSample topic).

    Returns:
        The record.

    Raises:
        IdentificationError: If the bag is missing or unreadable, has no RigSample topic, or
            the window lies outside the record.
    """
    from psr_ros.core.bag.columns import read_columns
    from psr_ros.core.bag.storage import BagError

    path = Path(bag_path)
    if not path.exists():
        raise IdentificationError(f'bag {path} does not exist: give a recorded bag directory '
                                  f'or .mcap/.db3 file')
    try:
        cols = read_columns(path, topic)
    except BagError as err:
        raise IdentificationError(f'{err}; record /psr/rig/sample (psr_interfaces/msg/'
                                  f'RigSample) to identify from it') from err
    return record_from_columns(cols, str(path)).window(t_start, t_end)


# --------------------------------------------------------------------------------------------
# Options and results
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# The output-error problem at one delay
# --------------------------------------------------------------------------------------------


class _Problem:
    """Residuals and forward-sensitivity Jacobian of the fit at one delay and resolution."""

    def __init__(self, base: Psr2DofModel, record: RigRecord, free: Sequence[str],
                 fixed: Mapping[str, float], delay: float, stride: int, decimate: int,
                 options: IdentificationOptions) -> None:
        self.base = base
        self.record = record
        self.free = tuple(free)
        self.fixed = dict(fixed)
        self.delay = float(delay)
        self.stride = int(stride)
        self.t = record.t
        self.de = record.delta_e
        n = record.n
        self.h = record.dt * self.stride
        self.n_steps = (n - 1) // self.stride
        if self.n_steps * self.stride != n - 1:
            raise AnalysisError('internal: record length is not a multiple of the stride')
        self.stages = _rk4_stage_inputs(self.t, self.de, self.delay, self.h, self.n_steps)
        self.idx = np.arange(0, n, int(decimate))
        self.weights = (1.0 / options.noise[0], 1.0 / options.noise[1])
        self.y_theta = record.theta[self.idx]
        self.y_gamma = record.gamma[self.idx]
        self.initial = options.initial
        # Where each residual sample sits between RK4 nodes (for the sensitivity Hermite fill).
        self.node = np.minimum(self.idx // self.stride, self.n_steps - 1)
        self.frac = (self.idx - self.node * self.stride) / self.stride
        self._cache_key: bytes | None = None
        self._cache: tuple[Psr2DofModel, SimResult | None, NDArray[np.float64]] | None = None
        self.nfev = 0
        self.njev = 0

    def aero(self, x: NDArray[np.float64]) -> dict[str, float]:
        values = dict(self.fixed)
        values.update({n: float(v) for n, v in zip(self.free, x)})
        return values

    def x0_state(self, model: Psr2DofModel) -> NDArray[np.float64]:
        if self.initial == 'measured':
            r = self.record
            q0 = 0.0 if r.q is None else float(r.q[0])
            gd0 = 0.0 if r.gamma_dot is None else float(r.gamma_dot[0])
            return np.array([r.gamma[0], gd0, r.theta[0], q0])
        trim = model.trim(float(self.de[0]))
        if not trim.success:
            # Outside the optimiser's good region: a NaN start makes least_squares back off.
            return np.full(4, np.nan)
        return trim.state

    def run(self, x: NDArray[np.float64]
            ) -> tuple[Psr2DofModel, SimResult | None, NDArray[np.float64]]:
        """Model, simulation (None if the start cannot trim) and start state at x (cached)."""
        key = np.asarray(x, dtype=float).tobytes()
        if key == self._cache_key and self._cache is not None:
            return self._cache
        model = self.base.with_aero(self.aero(x))
        x0 = self.x0_state(model)
        sim = None
        if np.all(np.isfinite(x0)):
            sim = model.simulate(self.t, self.de, x0=x0, delay=self.delay, stride=self.stride)
        self._cache_key, self._cache = key, (model, sim, x0)
        return model, sim, x0

    def residuals(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        self.nfev += 1
        _, sim, _ = self.run(x)
        if sim is None or not sim.success:
            return np.full(2 * self.idx.size, np.nan)
        wt, wg = self.weights
        return np.concatenate([wt * (sim.theta[self.idx] - self.y_theta),
                               wg * (sim.gamma[self.idx] - self.y_gamma)])

    def jacobian(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Forward-sensitivity Jacobian of the residuals, (2 n_idx, n_free)."""
        self.njev += 1
        model, sim, x0 = self.run(x)
        p = len(self.free)
        if sim is None or not sim.success:
            return np.zeros((2 * self.idx.size, p))
        s = self.stride
        h = self.h
        k = self.n_steps
        nodes = np.vstack([sim.gamma[::s], sim.gamma_dot[::s], sim.theta[::s], sim.q[::s]])
        st = self.stages
        # The midpoint states by Hermite from the node derivatives, each end of a step with the
        # input on its own side of an edge at the node.
        d_left = model.derivatives(nodes[:, :-1], st.held_start)
        d_right = model.derivatives(nodes[:, 1:], st.held_end)
        mid = _hermite(nodes[:, :-1], nodes[:, 1:], d_left, d_right, 0.5, h)
        # A = ∂f/∂x and B = ∂f/∂p exactly (complex step) at every RK4 stage (each step's
        # start, midpoint and end) with the step's input, in one vectorised evaluation. A
        # step's end and the next one's start share a state but not their input where the
        # held input changes (∂f/∂CLe, for one, jumps with an edge).
        pts = np.concatenate([nodes[:, :-1], mid, nodes[:, 1:]], axis=1)
        eta_pts = np.concatenate([st.start, st.mid, st.end])
        dyn = model.sensitivities(pts, eta_pts, self.free)
        a = np.moveaxis(dyn.a, -1, 0)
        b = np.moveaxis(dyn.b_aero, -1, 0)
        values = self.aero(x)
        # Initial-state sensitivity: the start is the trim, which moves with some parameters.
        s0 = np.zeros((4, p))
        if self.initial == 'trim':
            for j, name in enumerate(self.free):
                if name not in _TRIM_PARAMETERS:
                    continue
                eps = 1e-7 * max(1.0, abs(values[name]))
                bumped_model = model.with_aero({name: values[name] + eps})
                s0[:, j] = (self.x0_state(bumped_model) - x0) / eps
        a0, am, a1 = a[:k], a[k:2 * k], a[2 * k:]
        b0, bm, b1 = b[:k], b[k:2 * k], b[2 * k:]
        phi = _rk4_affine(a0, am, a1, np.broadcast_to(np.eye(4), (k, 4, 4)), None, None, None, h)
        gam = _rk4_affine(a0, am, a1, np.zeros((k, 4, p)), b0, bm, b1, h)
        sens = np.empty((k + 1, 4, p))
        sens[0] = s0
        cur = s0
        # The only sequential part: k small (4 x 4)(4 x p) products.
        for i in range(k):
            cur = phi[i] @ cur + gam[i]
            sens[i + 1] = cur
        # Samples between nodes: Hermite with dS_γ/dt = S_γ̇ and dS_θ/dt = S_q.
        j0 = self.node
        fr = self.frac[:, None]
        s_gamma = _hermite(sens[j0, 0], sens[j0 + 1, 0], sens[j0, 1], sens[j0 + 1, 1], fr, h)
        s_theta = _hermite(sens[j0, 2], sens[j0 + 1, 2], sens[j0, 3], sens[j0 + 1, 3], fr, h)
        wt, wg = self.weights
        return np.vstack([wt * s_theta, wg * s_gamma])


def _hermite(y0: Any, y1: Any, d0: Any, d1: Any, s: Any, h: float) -> Any:
    """Cubic Hermite interpolation at fraction(s) s of a step h."""
    s2 = s * s
    s3 = s2 * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1)


def _rk4_affine(a0: NDArray[np.float64], am: NDArray[np.float64], a1: NDArray[np.float64],
                s: NDArray[np.float64], b0: NDArray[np.float64] | None,
                bm: NDArray[np.float64] | None, b1: NDArray[np.float64] | None,
                h: float) -> NDArray[np.float64]:
    """One RK4 step of Ṡ = A S + B for every step at once (stacks of matrices).

    With S = I and B = 0 this is the step's transition matrix Φ; with S = 0 it is the forced
    part Γ, so that S_{k+1} = Φ_k S_k + Γ_k.
    """
    h2 = 0.5 * h

    def plus(m: NDArray[np.float64], bb: NDArray[np.float64] | None) -> NDArray[np.float64]:
        return m if bb is None else m + bb

    k1 = plus(a0 @ s, b0)
    k2 = plus(am @ (s + h2 * k1), bm)
    k3 = plus(am @ (s + h2 * k2), bm)
    k4 = plus(a1 @ (s + h * k3), b1)
    return s + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


# --------------------------------------------------------------------------------------------
# The two tiers
# --------------------------------------------------------------------------------------------


class _Identifier:
    """State shared by the fits of one identification (warm starts, cached fits)."""

    def __init__(self, record: RigRecord, model: Psr2DofModel,
                 options: IdentificationOptions, progress: ProgressCallback | None) -> None:
        self.options = options
        self.model = model
        self.progress = progress
        self.free = tuple(n for n in PARAMETER_NAMES if n not in options.fix)
        self.fixed = {n: float(v) for n, v in options.fix.items()}
        self.lower = np.array([options.bounds_of(n)[0] for n in self.free])
        self.upper = np.array([options.bounds_of(n)[1] for n in self.free])
        # Both resolutions must see the same samples, so the record is cut to a whole number
        # of (coarse and fine) RK4 steps; at most a few samples at the end are dropped.
        step = math.lcm(int(options.stride), int(options.coarse_stride))
        n_use = 1 + ((record.n - 1) // step) * step
        if n_use < 4 * step + 1:
            raise IdentificationError(
                f'{record.source or "record"}: {record.n} samples are too few for a fit '
                f'(need several seconds of data)')
        self.record = record if n_use == record.n else replace(
            record, t=record.t[:n_use], theta=record.theta[:n_use],
            gamma=record.gamma[:n_use], delta_e=record.delta_e[:n_use],
            q=None if record.q is None else record.q[:n_use],
            gamma_dot=None if record.gamma_dot is None else record.gamma_dot[:n_use])
        start = np.array([model.aero[n] for n in self.free], dtype=float)
        # A start on or outside a bound would stall TRF; nudge it just inside.
        span = self.upper - self.lower
        self.start: NDArray[np.float64] = np.clip(start, self.lower + 1e-6 * span,
                                                  self.upper - 1e-6 * span)
        self.fits: list[InnerFit] = []
        self._solutions: dict[tuple[str, float], tuple[NDArray[np.float64], InnerFit]] = {}

    def nearest_start(self, delay: float) -> NDArray[np.float64]:
        """Warm start: the solution at the nearest delay already fitted (fine preferred)."""
        if not self._solutions:
            return self.start
        best = min(self._solutions.items(),
                   key=lambda kv: (abs(kv[0][1] - delay), kv[0][0] != 'fine'))
        return best[1][0]

    def fit(self, delay: float, level: str,
            start: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], InnerFit]:
        """Inner fit at a fixed delay ('coarse' grid or 'fine' accuracy), cached by delay."""
        from scipy.optimize import least_squares

        key = (level, round(float(delay), 12))
        if key in self._solutions:
            return self._solutions[key]
        o = self.options
        coarse = level == 'coarse'
        stride = o.coarse_stride if coarse else o.stride
        decimate = o.coarse_decimate if coarse else o.decimate
        prob = _Problem(self.model, self.record, self.free, self.fixed, delay, stride,
                        decimate, o)
        x0 = self.nearest_start(delay) if start is None else start
        r0 = prob.residuals(x0)
        if not np.all(np.isfinite(r0)):
            x0 = self.start
            if not np.all(np.isfinite(prob.residuals(x0))):
                raise AnalysisError(
                    f'the model diverges or cannot trim with the starting derivatives at '
                    f'delay {delay:.4f} s: check the rig configuration aero values')
        res = least_squares(prob.residuals, x0, jac=prob.jacobian, bounds=(self.lower, self.upper),
                            method='trf', ftol=o.coarse_ftol if coarse else o.ftol,
                            xtol=1e-10, gtol=1e-10,
                            max_nfev=o.coarse_max_nfev if coarse else o.max_nfev, x_scale='jac')
        cost = float(res.cost)
        if coarse:
            # Score the grid point on the accurate scale (all samples, fine integration), so
            # that coarse and refined points of the delay profile are comparable.
            fine = _Problem(self.model, self.record, self.free, self.fixed, delay, o.stride,
                            o.decimate, o)
            r = fine.residuals(res.x)
            cost = 0.5 * float(r @ r) * o.decimate if np.all(np.isfinite(r)) else math.inf
        else:
            cost *= float(decimate)
        at_bound = tuple(n for n, a in zip(self.free, res.active_mask) if a != 0)
        inner = InnerFit(delay=float(delay), values=dict(zip(self.free, map(float, res.x))),
                         cost=cost, nfev=prob.nfev, njev=prob.njev,
                         level=level, success=bool(res.success), message=str(res.message),
                         at_bound=at_bound)
        self.fits.append(inner)
        self._solutions[key] = (res.x.copy(), inner)
        return res.x.copy(), inner

    def report(self, stage: str, done: int, total: int, inner: InnerFit) -> None:
        if self.progress is not None:
            self.progress(Progress(stage=stage, done=done, total=total, delay=inner.delay,
                                   cost=inner.cost,
                                   message=f'{stage} {done}/{total}: delay '
                                           f'{inner.delay * 1e3:.2f} ms, cost {inner.cost:.6g}'))

    def grid(self) -> NDArray[np.float64]:
        o = self.options
        if o.delay_max - o.delay_min < 1e-12:
            return np.array([o.delay_min])
        count = max(2, int(math.ceil((o.delay_max - o.delay_min) / o.delay_step - 1e-9)) + 1)
        return np.linspace(o.delay_min, o.delay_max, count)

    def search(self) -> tuple[float, NDArray[np.float64], InnerFit, float]:
        """Both tiers; returns (delay, x, final fit, delay std error)."""
        from scipy.optimize import minimize_scalar

        o = self.options
        grid = self.grid()
        if grid.size == 1:
            x, inner = self.fit(float(grid[0]), 'fine', self.start)
            self.report('refine', 1, 1, inner)
            return float(grid[0]), x, inner, math.nan
        # Tier 2, coarse: sweep outwards from the configured delay so that each fit starts
        # from its neighbour's solution (the derivatives change slowly with the delay).
        first = int(np.argmin(np.abs(grid - self.model.constants.delay)))
        order = [first, *range(first + 1, grid.size), *range(first - 1, -1, -1)]
        costs = np.empty(grid.size)
        for done, i in enumerate(order, 1):
            start = self.start if done == 1 else None
            _, inner = self.fit(float(grid[i]), 'coarse', start)
            costs[i] = inner.cost if inner.success or math.isfinite(inner.cost) else math.inf
            self.report('grid', done, grid.size, inner)
        best = int(np.argmin(costs))
        lo = float(grid[max(best - 1, 0)])
        hi = float(grid[min(best + 1, grid.size - 1)])
        # Tier 2, refinement: bounded Brent on the accurate profile inside the bracket.
        count = [0]

        def profile(d: float) -> float:
            _, inner = self.fit(float(d), 'fine')
            count[0] += 1
            self.report('refine', count[0], 12, inner)
            return inner.cost

        opt = minimize_scalar(profile, bounds=(lo, hi), method='bounded',
                              options={'xatol': o.delay_tol})
        delay = float(opt.x)
        x, inner = self.fit(delay, 'fine')
        return delay, x, inner, self.curvature_std(delay, inner, x)

    def curvature_std(self, delay: float, inner: InnerFit, x: NDArray[np.float64]) -> float:
        """σ_τ from the profile's second difference about the optimum (s² / J'')."""
        o = self.options
        prob = _Problem(self.model, self.record, self.free, self.fixed, delay, o.stride,
                        o.decimate, o)
        r = prob.residuals(x)
        dof = max(r.size - len(self.free) - 1, 1)
        s2 = float(r @ r) / dof
        # Step from the linearised (CRB) prediction of σ_τ, so that the cost rise is a few s²
        # (well above the inner fits' 1e-6 tolerance, small enough to stay quadratic).
        eps = 1e-4  # s: the response is smooth in the delay (see Psr2DofModel.simulate)
        r_p = _Problem(self.model, self.record, self.free, self.fixed, delay + eps, o.stride,
                       o.decimate, o).residuals(x)
        r_m = _Problem(self.model, self.record, self.free, self.fixed, max(delay - eps, 0.0),
                       o.stride, o.decimate, o).residuals(x)
        jt = (r_p - r_m) / (delay + eps - max(delay - eps, 0.0))
        jp = prob.jacobian(x)
        # Profile information = Schur complement of the joint information matrix.
        q, _ = np.linalg.qr(jp)
        jt_perp = jt - q @ (q.T @ jt)
        info = float(jt_perp @ jt_perp) / s2 if s2 > 0 else math.inf
        sigma_lin = 1.0 / math.sqrt(info) if info > 0 else o.delay_step
        h = min(max(3.0 * sigma_lin, 2e-4), 0.5 * o.delay_step)
        lo_d = max(delay - h, 0.0)
        hi_d = delay + h
        _, f_m = self.fit(lo_d, 'fine')
        self.report('curvature', 1, 2, f_m)
        _, f_p = self.fit(hi_d, 'fine')
        self.report('curvature', 2, 2, f_p)
        hm, hp = delay - lo_d, hi_d - delay
        curv = 2.0 * ((f_p.cost - inner.cost) / hp + (f_m.cost - inner.cost) / hm) / (hp + hm)
        if not (curv > 0.0 and math.isfinite(curv)):
            return math.nan
        # cost = ½ Σ r²: J'' of ½ Σ r² relates to σ_τ² = s² / J''.
        return math.sqrt(s2 / curv)


def identify(record: RigRecord, model: Psr2DofModel,
             options: IdentificationOptions | None = None, *,
             progress: ProgressCallback | None = None) -> IdentificationResult:
    """Identify the aerodynamic derivatives and the transport delay from one record.

    Args:
        record: The measured record (θ, γ, η on a uniform grid; it should start at rest at the
            trim of its first tailplane sample unless ``options.initial == 'measured'``).
        model: The rig model; its aero values are the starting guess and the values of
            the fixed parameters not given in ``options.fix``.
        options: Settings (defaults: the paper's delay range and tolerances).
        progress: Called after every inner fit.

    Returns:
        The result. A final fit that did not converge is returned with ``success=False``.

    Raises:
        IdentificationError: If the options or the record are unusable.
        AnalysisError: If the model cannot be simulated from the starting derivatives.
    """
    started = time.perf_counter()
    opts = (options or IdentificationOptions()).validated()
    if record.n < 100:
        raise IdentificationError(f'{record.source or "record"}: {record.n} samples are too '
                                  f'few; a fit needs seconds of data')
    check_delay_range(opts, record)
    try:
        ident = _Identifier(record, model, opts, progress)
        delay, x, inner, delay_se = ident.search()
    except Psr2DofError as err:
        raise IdentificationError(str(err)) from err
    return _finish(ident, delay, x, inner, delay_se, started)


def check_delay_range(options: IdentificationOptions, record: RigRecord) -> None:
    """Refuse a delay range the record cannot support (before anything is allocated for it).

    Raises:
        IdentificationError: If delay_max is not below half the record, naming both.
    """
    duration = float(record.t[-1] - record.t[0])
    if options.delay_max >= 0.5 * duration:
        raise IdentificationError(
            f'delay_max {options.delay_max:g} s is not below half the record '
            f'({duration:.3g} s long): the delayed input would leave too little of it to fit. '
            f'Give delay_max < {0.5 * duration:.3g} s (the paper scans 0.01-0.4 s)')


def _finish(ident: _Identifier, delay: float, x: NDArray[np.float64], inner: InnerFit,
            delay_se: float, started: float) -> IdentificationResult:
    """Error bars, fit quality and the fitted response at the optimum."""
    o = ident.options
    rec = ident.record
    prob = _Problem(ident.model, rec, ident.free, ident.fixed, delay, o.stride, o.decimate, o)
    r = prob.residuals(x)
    jac = prob.jacobian(x)
    m = prob.idx.size
    p = len(ident.free)
    wt, wg = prob.weights
    e_theta = r[:m] / wt
    e_gamma = r[m:] / wg
    dof_scale = 2 * m / max(2 * m - p - 1, 1)
    sig_t = math.sqrt(float(e_theta @ e_theta) / m * dof_scale)
    sig_g = math.sqrt(float(e_gamma @ e_gamma) / m * dof_scale)
    cov = _crb_covariance(jac, m, (1.0 / (sig_t * wt), 1.0 / (sig_g * wg)))
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = 0.0
    np.fill_diagonal(corr, 1.0)

    values = dict(ident.fixed)
    values.update(zip(ident.free, map(float, x)))
    estimates = []
    for name in PARAMETER_NAMES:
        lo, hi = o.bounds_of(name)
        if name in ident.fixed:
            v = ident.fixed[name]
            estimates.append(ParameterEstimate(name, v, 0.0, (v, v), False, True, (lo, hi)))
            continue
        j = ident.free.index(name)
        v = float(x[j])
        s = float(se[j])
        tol = 1e-6 * (hi - lo)
        on_bound = name in inner.at_bound or v - lo <= tol or hi - v <= tol
        estimates.append(ParameterEstimate(name, v, s, (v - Z95 * s, v + Z95 * s), on_bound,
                                           False, (lo, hi)))

    model = ident.model.with_aero(values)
    sim = model.simulate(rec.t, rec.delta_e, x0=prob.x0_state(model), delay=delay,
                         stride=o.stride)
    fit = FitQuality(
        r2_theta=_r2(rec.theta[prob.idx], e_theta), r2_gamma=_r2(rec.gamma[prob.idx], e_gamma),
        rms_theta=float(np.sqrt(np.mean(e_theta**2))),
        rms_gamma=float(np.sqrt(np.mean(e_gamma**2))),
        whiteness_theta=whiteness(e_theta), whiteness_gamma=whiteness(e_gamma))
    profile: dict[float, float] = {}
    for f in ident.fits:
        if f.level == 'coarse':
            profile.setdefault(round(f.delay, 12), f.cost)
    for f in ident.fits:
        if f.level == 'fine':
            profile[round(f.delay, 12)] = f.cost
    delay_at_bound = (o.delay_max > o.delay_min
                      and min(delay - o.delay_min, o.delay_max - delay) <= 2 * o.delay_tol)
    notes = []
    if not inner.success:
        notes.append(f'final fit did not converge: {inner.message}')
    bound_names = [e.name for e in estimates if e.at_bound]
    if bound_names:
        notes.append(f'on a bound: {", ".join(bound_names)}')
    if delay_at_bound:
        notes.append('delay on the edge of the search range: widen it')
    notes.extend(rec.notes)
    return IdentificationResult(
        parameters=tuple(estimates), delay=delay, delay_std_error=delay_se,
        delay_at_bound=delay_at_bound, cost=float(0.5 * r @ r) * o.decimate,
        n_samples=int(m), covariance=cov, correlation=corr, free_names=ident.free, fit=fit,
        delay_profile=tuple(sorted(profile.items())), fits=tuple(ident.fits), record=rec,
        simulation=sim, experimental=experimental_loads(rec, ident.model),
        noise_estimate=(sig_t, sig_g), options=o, elapsed=time.perf_counter() - started,
        success=inner.success, message='; '.join(notes) or 'converged')


def _crb_covariance(jac: NDArray[np.float64], m: int,
                    scale: tuple[float, float]) -> NDArray[np.float64]:
    """(J̃ᵀJ̃)⁻¹ from the SVD of the noise-scaled Jacobian J̃ (never forming JᵀJ).

    Args:
        jac: Weighted residual Jacobian, θ rows first (m each).
        m: Rows per output.
        scale: Per-output factors turning weighted residuals into unit-variance ones.
    """
    jt = np.vstack([jac[:m] * scale[0], jac[m:] * scale[1]])
    _, sv, vt = np.linalg.svd(jt, full_matrices=False)
    with np.errstate(divide='ignore'):
        inv = np.where(sv > sv[0] * 1e-13, 1.0 / sv**2, np.inf)
    cov: NDArray[np.float64] = (vt.T * inv) @ vt
    if np.any(np.isinf(inv)):
        # Unidentifiable directions: give the parameters that load on them infinite errors.
        bad = np.any(np.abs(vt[np.isinf(inv)]) > 1e-8, axis=0)
        cov = (vt.T[:, ~np.isinf(inv)] * inv[~np.isinf(inv)]) @ vt[~np.isinf(inv)]
        cov[bad, :] = np.inf
        cov[:, bad] = np.inf
    return cov


def _r2(y: NDArray[np.float64], e: NDArray[np.float64]) -> float:
    ss_tot = float(np.sum((y - np.mean(y)) ** 2))
    return 1.0 - float(e @ e) / ss_tot if ss_tot > 0 else math.nan


def whiteness(e: NDArray[np.float64], lags: int = 100) -> WhitenessTest:
    """Autocorrelation (Ljung-Box) test of a residual sequence.

    Args:
        e: Residuals.
        lags: Lags tested (samples; 100 = 0.1 s at 1 kHz).

    Returns:
        The test.
    """
    from scipy.stats import chi2

    n = e.size
    lags = int(min(lags, max(n // 4, 1)))
    x = e - np.mean(e)
    size = 1 << int(math.ceil(math.log2(2 * n)))
    spec = np.fft.rfft(x, size)
    acf = np.fft.irfft(spec * np.conj(spec), size)[: lags + 1]
    if acf[0] <= 0.0:
        return WhitenessTest(lags, math.nan, math.nan, math.nan, math.nan, False)
    rho = acf[1:] / acf[0]
    bound = Z95 / math.sqrt(n)
    q = float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    p = float(chi2.sf(q, lags))
    return WhitenessTest(lags=lags, bound=bound,
                         fraction_outside=float(np.mean(np.abs(rho) > bound)),
                         ljung_box_q=q, p_value=p, white=p > 0.01)


def experimental_loads(record: RigRecord, model: Psr2DofModel,
                       window: float = 0.15) -> ExperimentalLoads:
    """R_γ and C_m reconstructed from the measured motion (as in Gatto Figs. 10-11).

    ``R_γ = (I_γ γ̈ + gravity moment(γ) - Q_st(γ, γ̇)) / r`` and
    ``C_m = I_yy θ̈ / (½ ρ V² S c̄)`` with the local airspeed from γ̇ (the strut tare at the
    airspeed the model's ``tare_speed`` names, the model's own by default, as in the equations
    of motion), the rates and accelerations from Savitzky-Golay derivatives.

    Args:
        record: The measured record.
        model: The rig model (constants only are used).
        window: Savitzky-Golay window, s.

    Returns:
        The loads on the record's samples.
    """
    from scipy.signal import savgol_filter

    c = model.constants
    dt = record.dt
    n_win = max(5, int(round(window / dt)) | 1)
    n_win = min(n_win, record.n - (1 - record.n % 2))
    if n_win < 5:
        nan = np.full(record.n, np.nan)
        return ExperimentalLoads(record.t, nan, nan)
    g = record.gamma
    gd = savgol_filter(g, n_win, 3, deriv=1, delta=dt)
    gdd = savgol_filter(g, n_win, 3, deriv=2, delta=dt)
    tdd = savgol_filter(record.theta, n_win, 3, deriv=2, delta=dt)
    a_net = c.pendulum_moment - c.counterbalance_moment * math.cos(c.phi)
    grav = a_net * np.sin(g) + c.counterbalance_moment * math.sin(c.phi) * np.cos(g)
    q_st = model.tare_moment(g, gd)
    r_gamma = (c.heave_inertia * gdd + grav - q_st) / c.r
    u = c.speed - c.r * gd * np.cos(g)
    w = c.r * gd * np.sin(g)
    qbar = 0.5 * c.density * (u * u + w * w)
    with np.errstate(divide='ignore', invalid='ignore'):
        cm = c.pitch_inertia * tdd / (qbar * c.wing_area * c.chord)
    return ExperimentalLoads(record.t, r_gamma, cm)


# --------------------------------------------------------------------------------------------
# Campaigns and sensitivity (worker processes)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelSpec:
    """What a worker process needs to rebuild a model (the model itself holds closures).

    Attributes:
        constants: Rig constants.
        aero: Aerodynamic parameters (starting values).
        tare_speed: Dynamic pressure of the strut tare, one of ``psr2dof.TARE_SPEEDS``.
    """

    constants: Psr2DofConstants
    aero: Mapping[str, float]
    tare_speed: str = 'model'

    @classmethod
    def of(cls, model: Psr2DofModel) -> ModelSpec:
        """The spec of a built model."""
        return cls(model.constants, dict(model.aero), model.tare_speed)

    def build(self) -> Psr2DofModel:
        """The model."""
        return Psr2DofModel(self.constants, self.aero, tare_speed=self.tare_speed)


def model_from_config(cfg: RigConfig) -> Psr2DofModel:
    """The 2-DOF model of a configured rig, with identification-friendly errors.

    Raises:
        IdentificationError: If the rig is not a 2-DOF pendulum rig.
    """
    try:
        return Psr2DofModel.from_config(cfg)
    except Psr2DofError as err:
        raise IdentificationError(f'{err}: identification needs a 2-DOF rig configuration '
                                  f'(dof: 2 with strut and counterbalance)') from err


def impulse_amplitude(record: RigRecord) -> float:
    """Signed peak tailplane deflection from its initial (trim) value, rad."""
    dev = record.delta_e - record.delta_e[0]
    return float(dev[int(np.argmax(np.abs(dev)))])


@dataclass(frozen=True)
class CampaignEntry:
    """One record of a campaign.

    Attributes:
        source: The record's source.
        amplitude: Impulse amplitude (signed peak η deviation from trim), rad.
        result: Its identification, or None if it failed.
        error: Why it failed ('' if not).
    """

    source: str
    amplitude: float
    result: IdentificationResult | None
    error: str = ''


@dataclass(frozen=True)
class CampaignResult:
    """Derivatives of many records against impulse amplitude (Gatto Figs. 7-8).

    Attributes:
        entries: One per record, sorted by amplitude.
        elapsed: Wall time, s.
    """

    entries: tuple[CampaignEntry, ...]
    elapsed: float

    def to_dict(self) -> dict[str, Any]:
        """JSON document: per record amplitude, delay and every derivative with its error."""
        rows = []
        for e in self.entries:
            row: dict[str, Any] = {'source': e.source, 'amplitude_deg': math.degrees(e.amplitude),
                                   'error': e.error}
            if e.result is not None:
                doc = e.result.to_dict()
                row.update({'parameters': doc['parameters'], 'delay': doc['delay'],
                            'cost': doc['cost'], 'fit': doc['fit'],
                            'success': e.result.success})
            rows.append(row)
        return {'records': rows, 'parameter_names': list(PARAMETER_NAMES),
                'elapsed_s': self.elapsed}


def _identify_job(args: tuple[RigRecord, ModelSpec, IdentificationOptions]) -> CampaignEntry:
    record, spec, options = args
    try:
        result = identify(record, spec.build(), options)
        return CampaignEntry(record.source, impulse_amplitude(record), result)
    except (InputError, AnalysisError) as err:
        return CampaignEntry(record.source, impulse_amplitude(record), None, str(err))


Job = TypeVar('Job')
JobResult = TypeVar('JobResult')


class JobMap(Protocol):
    """How campaigns and sensitivity analyses run their jobs: called like the builtin ``map``
    (``map_jobs(fn, jobs)``), it yields ``fn(job)`` for every job in job order. The builtin
    ``map`` runs them here, :func:`process_job_map` in local worker processes (the default),
    and ``psr_ros.dask_jobs.dask_job_map`` on a Dask cluster. ``fn`` and the jobs are
    picklable."""

    def __call__(self, fn: Callable[[Job], JobResult], jobs: Sequence[Job], /,
                 ) -> Iterable[JobResult]: ...


def process_job_map(workers: int) -> JobMap:
    """A JobMap over up to ``workers`` spawned local processes (in-process for 1 job or worker).

    Args:
        workers: Most worker processes.

    Returns:
        The JobMap.
    """

    def run(fn: Callable[[Job], JobResult], jobs: Sequence[Job]) -> Iterator[JobResult]:
        count = max(1, min(int(workers), len(jobs)))
        if count == 1:
            yield from map(fn, jobs)
            return
        import multiprocessing

        # 'spawn': a forked copy of a process holding ROS threads or locks can deadlock.
        with ProcessPoolExecutor(max_workers=count,
                                 mp_context=multiprocessing.get_context('spawn')) as pool:
            yield from pool.map(fn, jobs)

    return run


def identify_campaign(records: Sequence[RigRecord], model: Psr2DofModel,
                      options: IdentificationOptions | None = None, *,
                      map_jobs: JobMap | None = None) -> CampaignResult:
    """Identify many records in parallel worker processes (or on a cluster).

    Args:
        records: The records (e.g. impulses of several amplitudes).
        model: The rig model (starting values).
        options: Settings; ``max_workers`` local processes are used unless ``map_jobs`` is
            given.
        map_jobs: Runs the per-record identifications (default: ``process_job_map``);
            the results do not depend on which.

    Returns:
        The campaign, entries sorted by impulse amplitude. A record that fails is kept with
        its error message.

    Note:
        Workers are *spawned* (a forked copy of a process holding ROS or BLAS threads can
        deadlock), so a script calling this must guard its entry with
        ``if __name__ == '__main__':``.
    """
    started = time.perf_counter()
    opts = (options or IdentificationOptions()).validated()
    if not records:
        raise IdentificationError('a campaign needs at least one record')
    spec = ModelSpec.of(model)
    run = map_jobs or process_job_map(opts.max_workers)
    entries = list(run(_identify_job, [(r, spec, opts) for r in records]))
    entries.sort(key=lambda e: e.amplitude)
    return CampaignResult(tuple(entries), time.perf_counter() - started)


SENSITIVITY_VARIABLES: tuple[str, ...] = (
    'r', 'M_mod', 'I_yy', 'V_o', 'M_cb', 'x', 'r_st_cg', 'r_st_cp', 'gamma', 'delta_e', 'alpha',
)
"""Variables perturbed in the sensitivity analysis (Gatto Fig. 12)."""

_CONSTANT_FIELDS = {
    'r': 'r', 'M_mod': 'mass_model', 'I_yy': 'pitch_inertia', 'V_o': 'speed',
    'M_cb': 'mass_cb', 'x': 'cb_x', 'r_st_cg': 'r_st', 'r_st_cp': 'r_cp',
}


@dataclass(frozen=True)
class SensitivityCase:
    """One perturbed re-identification.

    Attributes:
        variable: Perturbed variable (``SENSITIVITY_VARIABLES``).
        fraction: Signed relative perturbation (e.g. -0.05).
        perturbation: Absolute change applied (SI unit of the variable; rad for signals).
        values: Re-identified parameters by name.
        delay: Delay used or re-identified, s.
        changes: values - base values, by name.
        relative: changes / base value, i.e. new/base - 1 (nan where the base is 0).
        success: Whether the re-identification converged.
        error: Why it failed ('' if not).
    """

    variable: str
    fraction: float
    perturbation: float
    values: Mapping[str, float]
    delay: float
    changes: Mapping[str, float]
    relative: Mapping[str, float]
    success: bool
    error: str = ''


@dataclass(frozen=True)
class SensitivityResult:
    """Sensitivity of the derivatives to ±fraction changes of rig variables and signals.

    Attributes:
        base: The unperturbed identification.
        fraction: Relative perturbation size (0.05 = ±5 %).
        cases: Two per variable (minus, plus), in ``variables`` order.
        variables: Variables analysed.
        refine_delay: Whether each case re-searched the delay near the base delay.
        elapsed: Wall time, s.
    """

    base: IdentificationResult
    fraction: float
    cases: tuple[SensitivityCase, ...]
    variables: tuple[str, ...]
    refine_delay: bool
    elapsed: float

    def to_dict(self) -> dict[str, Any]:
        """JSON document: base values and, per variable, the changes at -/+ fraction."""
        out: dict[str, Any] = {
            'fraction': self.fraction,
            'refine_delay': self.refine_delay,
            'base': {'parameters': self.base.values(), 'delay': self.base.delay},
            'variables': {},
            'elapsed_s': self.elapsed,
        }
        for case in self.cases:
            key = 'minus' if case.fraction < 0 else 'plus'
            entry = out['variables'].setdefault(case.variable, {})
            entry[key] = {'perturbation': case.perturbation, 'delay': _num(case.delay),
                          'changes': {k: _num(v) for k, v in case.changes.items()},
                          'relative': {k: _num(v) for k, v in case.relative.items()},
                          'success': case.success, 'error': case.error}
        return out


def _sensitivity_job(args: tuple[str, float, float, RigRecord, ModelSpec,
                                 IdentificationOptions, Mapping[str, float]]) -> SensitivityCase:
    variable, fraction, amount, record, spec, options, base_values = args
    constants = spec.constants
    rec = record
    if variable in _CONSTANT_FIELDS:
        name = _CONSTANT_FIELDS[variable]
        constants = replace(constants, **{name: getattr(constants, name) + amount})
    elif variable == 'gamma':
        rec = record.with_bias(gamma=amount)
    elif variable == 'delta_e':
        rec = record.with_bias(delta_e=amount)
    else:
        # α is not measured; at rest α = θ, so a bias on α is a bias on the measured θ.
        rec = record.with_bias(theta=amount)
    model = Psr2DofModel(constants, {**spec.aero, **base_values}, tare_speed=spec.tare_speed)
    try:
        res = identify(rec, model, options)
    except (InputError, AnalysisError) as err:
        nan = {n: math.nan for n in PARAMETER_NAMES}
        return SensitivityCase(variable, fraction, amount, nan, math.nan, nan, nan, False,
                               str(err))
    values = res.values()
    changes = {n: values[n] - base_values[n] for n in PARAMETER_NAMES}
    relative = {n: changes[n] / base_values[n] if base_values[n] != 0 else math.nan
                for n in PARAMETER_NAMES}
    return SensitivityCase(variable, fraction, amount, values, res.delay, changes, relative,
                           res.success)


def sensitivity_analysis(record: RigRecord, model: Psr2DofModel,
                         base: IdentificationResult | None = None, *,
                         fraction: float = 0.05,
                         variables: Sequence[str] = SENSITIVITY_VARIABLES,
                         options: IdentificationOptions | None = None,
                         refine_delay: bool = False,
                         map_jobs: JobMap | None = None) -> SensitivityResult:
    """Re-identify with each variable perturbed by ±fraction (Gatto Sec. IV.B.4, Fig. 12).

    Rig constants (r, M_mod, I_yy, V_o, M_cb, x, r_st,cg, r_st,cp) are scaled by
    (1 ± fraction). The signals γ, δe and α get a constant bias of ± fraction times the mean
    magnitude of the measured signal over the record (α through θ: α is not measured and
    equals θ at rest), which is how a calibration offset would enter.

    Args:
        record: The record.
        model: The rig model.
        base: The unperturbed identification (run here if None).
        fraction: Relative perturbation.
        variables: Which of ``SENSITIVITY_VARIABLES`` to perturb.
        options: Identification settings of the base run; the perturbed runs keep its delay
            fixed (or search ± one grid step around it with ``refine_delay``) and start from
            its values.
        refine_delay: Re-search the delay near the base delay for every case.
        map_jobs: Runs the perturbed identifications (default: ``process_job_map`` over
            ``options.max_workers``); the results do not depend on which.

    Returns:
        The analysis.

    Raises:
        IdentificationError: For an unknown variable or unusable options.
    """
    started = time.perf_counter()
    opts = (options or IdentificationOptions()).validated()
    unknown = sorted(set(variables) - set(SENSITIVITY_VARIABLES))
    if unknown:
        raise IdentificationError(f'unknown sensitivity variable(s) {", ".join(unknown)}: '
                                  f'choose from {", ".join(SENSITIVITY_VARIABLES)}')
    if not 0.0 < fraction < 1.0:
        raise IdentificationError('fraction must lie in (0, 1), e.g. 0.05 for ±5 %')
    if base is None:
        base = identify(record, model, opts)
    base_values = base.values()
    if refine_delay:
        half = opts.delay_step
        case_opts = replace(opts, delay_min=max(base.delay - half, 0.0),
                            delay_max=base.delay + half, delay_step=half)
    else:
        case_opts = replace(opts, delay_min=base.delay, delay_max=base.delay)
    case_opts = replace(case_opts, fix={**opts.fix})
    c = model.constants
    spec = ModelSpec(replace(c, delay=base.delay), dict(model.aero), model.tare_speed)
    jobs = []
    for variable in variables:
        for sign in (-1.0, 1.0):
            if variable in _CONSTANT_FIELDS:
                amount = sign * fraction * getattr(c, _CONSTANT_FIELDS[variable])
            else:
                signal = {'gamma': record.gamma, 'delta_e': record.delta_e,
                          'alpha': record.theta}[variable]
                amount = sign * fraction * float(np.mean(np.abs(signal)))
            jobs.append((variable, sign * fraction, amount, record, spec, case_opts,
                         base_values))
    run = map_jobs or process_job_map(opts.max_workers)
    cases = list(run(_sensitivity_job, jobs))
    return SensitivityResult(base=base, fraction=fraction, cases=tuple(cases),
                             variables=tuple(variables), refine_delay=refine_delay,
                             elapsed=time.perf_counter() - started)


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


__all__ = [
    'DEFAULT_BOUNDS', 'PARAMETER_NAMES', 'SENSITIVITY_VARIABLES', 'CampaignEntry',
    'CampaignResult', 'ExperimentalLoads', 'FitQuality', 'IdentificationError',
    'IdentificationOptions', 'IdentificationResult', 'InnerFit', 'Job', 'JobMap', 'JobResult',
    'ModelSpec', 'ParameterEstimate', 'Progress', 'RigRecord', 'SensitivityCase',
    'SensitivityResult', 'WhitenessTest', 'experimental_loads', 'identify', 'identify_campaign',
    'impulse_amplitude', 'load_record', 'model_from_config', 'parse_fix', 'process_job_map',
    'record_from_columns', 'sensitivity_analysis', 'whiteness',
]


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
