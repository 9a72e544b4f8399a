"""Experimental bifurcation analysis of quasi-static tailplane sweeps (orbit diagrams).

Davidson, Lowenberg & di Bernardo 2003, "Experimental analysis and modelling of limit cycles
in a dynamic wind-tunnel rig", Sec. IV: sweep δe slowly enough for the rig to stay on its
attractors, keep the stationary samples (|q| below a tolerance band, 2 deg/s) as fixed points
and the extremes of the oscillation as limit cycles, and read the bifurcations off the two
sweep directions (Fig. 2): a supercritical Hopf as a continuous onset, a subcritical Hopf and a
cyclic fold as jumps, and a hysteresis band between them.

Pipeline (one function per step, SI units and radians throughout):

1. ``sweep_direction``: −1 / +1 / 0 per sample from the commanded δe (``delta_e_cmd``): the
   sign of its change over a centred window (``direction_window``, 20 s). Samples where the
   command does not move over the window (settling, turning dwells, dwell records) get 0 and
   are left out of the orbit diagram. A stepped sweep counts as moving if its steps are closer
   than the window.
2. ``oscillation_features``: a zero-phase band-pass of θ around the pitch frequencies (0.3-3 Hz
   default: the Hawk's ω is 5-8.6 rad/s) and its Hilbert envelope: the periodic amplitude. The
   low-frequency turbulence wander is outside the band, so a cycle of a few tenths of a degree
   is measured by its periodicity rather than by θ's max - min.
3. Binning in δe (measured, smoothed over 1 s) per direction; ``summarize_bin`` gives each bin's
   centre, fixed-point θ (median of the |q| < q_tol samples), envelope statistics, frequency
   (zero-crossing rate) and cycle extremes (θ at the q sign changes).
4. ``classify``: a bin is a cycle when its envelope is large enough for the oscillation to
   leave the |q| band (amplitude ω > q_tol) *and* steady: the 10th percentile of the envelope
   is at least ``steadiness`` (0.65) of its median. Turbulence-driven wander about a fixed
   point has a Rayleigh-like envelope (ratio ≈ 0.4) however large it grows near a Hopf point;
   a limit cycle's envelope is nearly constant. A 3-bin majority filter removes single flips.
5. Events per direction: a jump of the amplitude by more than ``jump_min`` (1.5 deg) within
   two bins is a subcritical Hopf (fixed point -> cycle) or a cyclic fold (cycle -> fixed
   point or smaller cycle); it is located in time on the envelope, where it crosses midway
   between the two attractors (``_locate_jump``), not at a bin. A continuous change between
   fixed point and cycle is a supercritical Hopf, located by the square-root law:
   ``A²(δe) = g max(0, ±(δe − δe_H))`` (onset gain g) is fitted over the bins near the onset
   and extrapolated to zero amplitude, not read from the first visible bin. Near the onset the
   damping vanishes, and the turbulence-driven wander raises the mean squared envelope on both
   sides of it alike, so the fit model is that ramp rounded by a Gaussian blur, on a constant
   floor (``OnsetFit``); a line through the visible cycles would put the onset on the
   fixed-point side. When both directions see the onset (a supercritical Hopf has no
   hysteresis) they are fitted together. Jumps between fixed points (θ discontinuity) are
   reported as folds.
6. Hysteresis: δe bins visited in both directions whose classes disagree; each band's edges are
   moved onto the jumps that bound it.

``analyze_sweep`` runs all of it on RigSample columns (``bag_columns.read_columns``);
``OnlineOrbitDiagram`` is the same per-bin computation fed one sample at a time (the sweep
node publishes its points as BifurcationPoint messages) and ends in the same event analysis.
``max_quasi_static_rate`` is the sweep-rate limit the sweep node enforces.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal, NoReturn, Protocol, TypeVar

import numpy as np
from scipy.fft import next_fast_len
from scipy.ndimage import median_filter, uniform_filter1d
from scipy.optimize import least_squares
from scipy.signal import butter, hilbert, sosfiltfilt
from scipy.special import ndtr

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.progress import progress_bar
from psr_ros.core.sweep.onset_fit import (
    NORMAL_FORM,
    ROUNDED_RAMP,
    OnsetCurve,
    block_resamples,
    fit_curve,
    onset_shape,
)
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance
    from numpy.typing import NDArray
    from tqdm import tqdm
    from typing_extensions import TypeIs

__all__ = [
    'BifurcationEvent',
    'BinSummary',
    'HysteresisBand',
    'LocationUncertainty',
    'OnlineOrbitDiagram',
    'OrbitPoint',
    'PhasePortrait',
    'QuasiStaticLimit',
    'SweepAnalysis',
    'SweepAnalysisOptions',
    'SweepColumns',
    'analyze_sweep',
    'analyze_bins',
    'max_quasi_static_rate',
    'oscillation_features',
    'phase_portrait',
    'summarize_bin',
    'sweep_direction',
    'sweep_records',
]

_DEG = math.pi / 180.0
_DataclassT = TypeVar('_DataclassT', bound='DataclassInstance')
FIXED_POINT = 'fixed_point'
CYCLE_MAX = 'cycle_max'
CYCLE_MIN = 'cycle_min'
# RigSample status bits that make a sample unusable: stop hit, e-stop, watchdog, stale link.
_BAD_STATUS = 2 | 4 | 8 | 16 | 32
_TRACE_RATE = 10.0  # Hz: decimated envelope trace kept per bin for locating jumps
# Onset fit: the floor comes from fixed-point bins this far from the onset (rad), where the
# turbulence-driven wander no longer grows; re-centring stops after _ONSET_ITERATIONS and
# never moves the onset further than _ONSET_MAX_SHIFT from the first estimate (rad).
_FLOOR_BAND = (1.75 * _DEG, 3.5 * _DEG)
_ONSET_ITERATIONS = 4
_ONSET_MAX_SHIFT = 1.0 * _DEG
_ONSET_FALLBACK_START = 0.5 * _DEG  # behind the transition, when the line finds no start
_Z95 = 1.959963984540054  # two-sided 95 % normal quantile
_MODEL_WINDOWS = (0.75, 1.25)  # cycle-side windows (× the option) of an onset's model error


class SweepColumns(Protocol):
    """What the analysis reads from a record (``RigSampleColumns`` satisfies it)."""

    stamp: NDArray[np.float64]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    delta_e_cmd: NDArray[np.float64]
    status: NDArray[Any]


@dataclass(frozen=True)
class SweepAnalysisOptions:
    """Analysis settings (SI units).

    Attributes:
        q_tol: Pitch-rate tolerance band of stationary samples, rad/s (paper: 2 deg/s).
        bin_width: δe bin width, rad.
        direction_window: Window over which the commanded δe must change to count as a sweep,
            s (centred).
        direction_threshold: Smallest command change over the window that counts, rad.
        band: Pass band of the oscillation filter, Hz (low, high).
        delta_e_smoothing: Moving-average length applied to the measured δe before binning, s.
        steadiness: Minimum p10/median of the envelope for a cycle.
        min_bin_duration: Bins shorter than this are dropped, s.
        jump_min: Smallest amplitude change within two bins that counts as a jump, rad.
        fold_theta_min: Smallest fixed-point θ change within two bins that counts as a fold,
            rad.
        onset_window: Reach of an onset's first estimate (a line through A²) on the cycle
            side of where the class changed, rad; transitions closer than this are one onset,
            and onsets of the two directions closer than this are one Hopf point.
        onset_cycle_window: Extent of the onset fit (``OnsetFit``) on the cycle side, rad.
        onset_fixed_window: Extent of the onset fit on the fixed-point side, rad.
        onset_rounding_max: Largest rounding width w of the onset fit, rad (``OnsetFit``):
            a wider rounding would trade against the onset's location.
        onset_bootstrap: Bootstrap replicates of each onset fit for its statistical error
            (0: none; the onset then has no standard error).
        bootstrap_block: Consecutive bins per bootstrap block.
        bootstrap_seed: Seed of the bootstrap, so that an analysis is reproducible.
        jump_transit_fraction: The part of a jump's transit (the δe the envelope takes from
            a quarter to three quarters of the way between the attractors) that is its
            standard error; see ``LocationUncertainty``.
    """

    q_tol: float = 2.0 * _DEG
    bin_width: float = 0.25 * _DEG
    direction_window: float = 20.0
    direction_threshold: float = 0.01 * _DEG
    band: tuple[float, float] = (0.3, 3.0)
    delta_e_smoothing: float = 1.0
    steadiness: float = 0.65
    min_bin_duration: float = 2.0
    jump_min: float = 1.5 * _DEG
    fold_theta_min: float = 2.0 * _DEG
    onset_window: float = 2.5 * _DEG
    onset_cycle_window: float = 2.0 * _DEG
    onset_fixed_window: float = 2.5 * _DEG
    onset_rounding_max: float = 1.25 * _DEG
    onset_bootstrap: int = 100
    bootstrap_block: int = 2
    bootstrap_seed: int = 0
    jump_transit_fraction: float = 0.5

    def __post_init__(self) -> None:
        """Validate.

        Raises:
            InputError: On a non-positive tolerance, bin, window or an invalid band.
        """
        for name in ('q_tol', 'bin_width', 'direction_window', 'min_bin_duration', 'jump_min',
                     'onset_window', 'onset_cycle_window', 'onset_fixed_window',
                     'onset_rounding_max'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f'sweep analysis option {name} must be > 0, got {v!r}')
        if self.onset_bootstrap < 0 or self.bootstrap_block < 1:
            raise InputError('sweep analysis options onset_bootstrap must be >= 0 and '
                             f'bootstrap_block >= 1, got {self.onset_bootstrap!r}, '
                             f'{self.bootstrap_block!r}')
        if not (math.isfinite(self.jump_transit_fraction) and self.jump_transit_fraction > 0):
            raise InputError('sweep analysis option jump_transit_fraction must be > 0, got '
                             f'{self.jump_transit_fraction!r}')
        lo, hi = self.band
        if not 0.0 < lo < hi:
            raise InputError(f'sweep analysis band must be 0 < low < high Hz, got {self.band}')


# ---- results ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class OrbitPoint:
    """One point of the orbit diagram (a BifurcationPoint message).

    Attributes:
        delta_e: Tailplane angle, rad (mean measured deflection of the bin).
        theta: Pitch angle, rad.
        kind: ``fixed_point``, ``cycle_max`` or ``cycle_min``.
        direction: −1 decreasing δe, +1 increasing.
    """

    delta_e: float
    theta: float
    kind: str
    direction: int


@dataclass(frozen=True)
class BinTrace:
    """Decimated time series of one bin (for locating jumps between bins).

    Attributes:
        t: Time, s.
        delta_e: Smoothed measured δe, rad.
        envelope: Oscillation envelope, rad.
        centre: Low-frequency θ, rad.
    """

    t: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    envelope: NDArray[np.float64]
    centre: NDArray[np.float64]


@dataclass(frozen=True)
class BinSummary:
    """Statistics of the samples of one δe bin in one sweep direction.

    Attributes:
        direction: −1 or +1.
        index: Bin number: the bin spans (index ∓ 1/2) × bin width.
        delta_e: Mean smoothed measured δe of the samples, rad.
        n: Number of samples.
        duration: Time spent in the bin, s.
        t_start: First sample time, s.
        theta_centre: Mean low-frequency θ (the cycle centre or the fixed point), rad.
        theta_fixed: Median θ of the samples with |q| < q_tol, rad (nan if none).
        stationary_fraction: Fraction of samples with |q| < q_tol.
        amplitude: Median oscillation envelope, rad.
        amplitude_rms: Root-mean-square envelope, rad (its square is the fitted A²).
        steadiness: 10th percentile / median of the envelope.
        amplitude_periodic: Amplitude of the periodic part, rad, by the envelope moments:
            for a sinusoid of amplitude A in narrow-band Gaussian noise (a Rician envelope)
            A⁴ = 2 E[env²]² − E[env⁴], which is 0 for noise alone however strong.
        omega: Oscillation frequency from the zero-crossing rate, rad/s (nan if none).
        theta_max: Median θ at the oscillation maxima, rad (nan if none).
        theta_min: Median θ at the oscillation minima, rad (nan if none).
        kind: ``fixed_point`` or ``cycle`` (after the majority filter).
        trace: Decimated time series (not compared or printed).
        records: Sweep passes the bin holds: one per record, more when records are pooled
            (their bins of the same direction and index are merged) or a record repeats a
            sweep.
    """

    direction: int
    index: int
    delta_e: float
    n: int
    duration: float
    t_start: float
    theta_centre: float
    theta_fixed: float
    stationary_fraction: float
    amplitude: float
    amplitude_rms: float
    steadiness: float
    amplitude_periodic: float
    omega: float
    theta_max: float
    theta_min: float
    kind: str
    trace: BinTrace = field(compare=False, repr=False)
    records: int = 1

    def points(self) -> list[OrbitPoint]:
        """The bin's orbit-diagram points: one fixed point, or the cycle's max and min."""
        d = self.direction
        if self.kind == FIXED_POINT:
            th = self.theta_fixed if math.isfinite(self.theta_fixed) else self.theta_centre
            return [OrbitPoint(self.delta_e, th, FIXED_POINT, d)]
        hi = self.theta_max if math.isfinite(self.theta_max) else \
            self.theta_centre + self.amplitude
        lo = self.theta_min if math.isfinite(self.theta_min) else \
            self.theta_centre - self.amplitude
        return [OrbitPoint(self.delta_e, hi, CYCLE_MAX, d),
                OrbitPoint(self.delta_e, lo, CYCLE_MIN, d)]


@dataclass(frozen=True)
class OnsetFit:
    """Square-root-law fit of a continuous onset.

    The cycle's A² = g max(0, s (δe − δe_H)) (the square-root law) as a sweep through
    turbulence measures it: the bins' mean squared envelope follows that ramp rounded over a
    width w, ``g E[max(0, s (δe − δe_H) + w ε)]`` with ε standard normal, on top of a
    constant floor c (sensor noise, off-resonance wander). Near the onset the damping
    vanishes on both sides, so the turbulence-driven wander raises A² above the ramp about
    equally on the fixed-point and on the cycle side; a symmetric rounding keeps δe_H where
    the two asymptotes (c, and the ramp) meet, while a plain line through the visible cycles
    would put it on the fixed-point side.

    Attributes:
        delta_e: Onset δe_H, rad: where the ramp starts.
        gain: g, rad²/rad.
        floor: c, rad² (the median of the fixed-point bins beyond the fit window).
        side: s: +1 if the cycles exist above δe_H, −1 below.
        rms: Fit residual, rad².
        n_bins: Bins used.
        delta_e_range: (low, high) of the bins used, rad.
        width: w, rad.
        delta_e_se: Standard error of δe_H from the fit's curvature, rad (bins taken as
            independent; it does not describe the onset's error: see ``LocationUncertainty``).
        joint: Fitted to both sweep directions together.
        alternative: The noisy-normal-form shape fitted to the same window (``onset_fit``),
            whose onset sets the model error; None until the error is computed.
    """

    delta_e: float
    gain: float
    floor: float
    side: int
    rms: float
    n_bins: int
    delta_e_range: tuple[float, float]
    width: float
    delta_e_se: float
    joint: bool = False
    alternative: OnsetCurve | None = None

    def amplitude(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fitted cycle amplitude √(g max(0, s (δe − δe_H))), rad."""
        return np.sqrt(self.gain * np.maximum(0.0, self.side * (delta_e - self.delta_e)))

    def mean_square(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted mean squared envelope (rounded ramp + floor), rad²."""
        u = self.side * (np.asarray(delta_e, float) - self.delta_e)
        return self.gain * _rounded_ramp(u, self.width) + self.floor


@dataclass(frozen=True)
class LocationUncertainty:
    """Uncertainty of a located bifurcation.

    Supercritical Hopf (``method='bootstrap+model'``): the statistical error is the standard
    deviation of the onset over a moving-block bootstrap of the bins of each sweep direction,
    the whole fit (window re-centring included) repeated on each resample; the model error is
    half the range of the onsets of the rounded ramp and the noisy normal form (``onset_fit``:
    the two shapes bracket the test plants, and no record tells them apart), each on the
    default, a shorter and a longer cycle-side window (``_onset_error``). Jumps
    (``method='bins+transit'``): a noise-driven escape makes the jump early or late by up to
    about a bin (0.1-0.16 deg spread on the Hawk plant, 0.01 deg on the tanh-envelope
    plant, whose fixed point does not slow down), taken as uniform over the two bins around
    it (w/√3), with the part ``jump_transit_fraction`` of the δe the envelope took to cross
    between the attractors in quadrature. No record measures the escape's spread itself, so
    this rule is conservative where the noise is weak. Folds of the fixed-point branch
    (``method='bins'``): uniform over the two bins around it.

    ``bench/eval_sweep_accuracy.py`` measures the calibration of both (z-scores, coverage)
    over emulated records of every test plant; the README carries the table.

    Attributes:
        standard_error: √(statistical² + model²), rad (nan if it could not be estimated).
        ci95: δe ∓ 1.96 standard errors, rad.
        statistical: Statistical part, rad.
        model: Model part, rad (0 for jumps).
        method: ``bootstrap+model``, ``bins+transit`` or ``bins``.
        replicates: Bootstrap resamples that located the onset (0 for jumps).
    """

    standard_error: float
    ci95: tuple[float, float]
    statistical: float
    model: float
    method: str
    replicates: int = 0

    @classmethod
    def combine(cls, delta_e: float, statistical: float, model: float, method: str,
                replicates: int = 0) -> LocationUncertainty:
        """The error of a location from its two parts."""
        se = math.hypot(statistical, model)
        ci = (delta_e - _Z95 * se, delta_e + _Z95 * se) if math.isfinite(se) else \
            (math.nan, math.nan)
        return cls(se, ci, statistical, model, method, replicates)


@dataclass(frozen=True)
class BifurcationEvent:
    """A bifurcation located in one sweep direction.

    Attributes:
        type: ``hopf_supercritical``, ``hopf_subcritical``, ``cyclic_fold`` or ``fold``.
        delta_e: Location, rad.
        theta: Fixed-point (trim) θ there, the centre of the cycles, rad.
        direction: −1 or +1.
        amplitude_before: Envelope amplitude on the branch left behind, rad.
        amplitude_after: Envelope amplitude of the branch reached, rad.
        cycles_on: ``lower`` / ``higher``: side in δe of the cycle (Hopf points), else ''.
        fit: The square-root fit (supercritical Hopf), else None.
        t: Time of the jump, s (nan for a fitted onset).
        fit_single: This direction's own fit when ``fit`` is the joint one, else None.
        error: The location's uncertainty (None until ``analyze_bins`` computes it).
        n_records: Records whose bins located the event (several when records are pooled).
    """

    type: str
    delta_e: float
    theta: float
    direction: int
    amplitude_before: float
    amplitude_after: float
    cycles_on: str = ''
    fit: OnsetFit | None = None
    t: float = math.nan
    fit_single: OnsetFit | None = None
    error: LocationUncertainty | None = None
    n_records: int = 1


@dataclass(frozen=True)
class HysteresisBand:
    """δe interval where the two sweep directions end on different attractors.

    Attributes:
        delta_e_low: Low edge, rad.
        delta_e_high: High edge, rad.
    """

    delta_e_low: float
    delta_e_high: float


@dataclass(frozen=True)
class StationarySamples:
    """A subsample of the raw |q| < q_tol samples (the grey cloud of the paper's Fig. 2).

    Attributes:
        delta_e: rad.
        theta: rad.
        direction: −1 / +1.
    """

    delta_e: NDArray[np.float64]
    theta: NDArray[np.float64]
    direction: NDArray[np.int8]


@dataclass(frozen=True)
class SweepAnalysis:
    """Result of a sweep analysis.

    Attributes:
        bins: Per-direction bin summaries, each direction in sweep order.
        points: Orbit-diagram points (from the bins).
        bifurcations: Located bifurcations, by direction then δe.
        hysteresis: Hysteresis bands.
        stationary: Raw stationary samples for plotting.
        options: Settings used.
        n_samples: Samples read.
        n_used: Samples in the diagram (moving command, good status).
        sources: Names of the records analysed.
    """

    bins: tuple[BinSummary, ...]
    points: tuple[OrbitPoint, ...]
    bifurcations: tuple[BifurcationEvent, ...]
    hysteresis: tuple[HysteresisBand, ...]
    stationary: StationarySamples
    options: SweepAnalysisOptions
    n_samples: int = 0
    n_used: int = 0
    sources: tuple[str, ...] = ()

    def direction_bins(self, direction: int) -> tuple[BinSummary, ...]:
        """The bins of one direction, in sweep order."""
        return tuple(b for b in self.bins if b.direction == direction)

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (degrees): points, bifurcations, hysteresis (+ extras)."""
        def deg(x: float) -> float:
            return round(math.degrees(x), 4)

        def deg_or_none(x: float) -> float | None:
            return deg(x) if math.isfinite(x) else None

        def error(e: BifurcationEvent) -> dict[str, Any]:
            err = e.error
            if err is None:
                return {'standard_error_deg': None, 'ci95_deg': None, 'n_records': e.n_records}
            return {'standard_error_deg': deg_or_none(err.standard_error),
                    'ci95_deg': [deg_or_none(err.ci95[0]), deg_or_none(err.ci95[1])]
                    if math.isfinite(err.standard_error) else None,
                    'error_parts_deg': {'statistical': deg_or_none(err.statistical),
                                        'model': deg_or_none(err.model)},
                    'error_method': err.method, 'n_records': e.n_records}

        return {
            'points': [{'delta_e_deg': deg(p.delta_e), 'theta_deg': deg(p.theta),
                        'kind': p.kind, 'direction': p.direction} for p in self.points],
            'bifurcations': [
                {'type': e.type, 'delta_e_deg': deg(e.delta_e), 'theta_deg': deg(e.theta),
                 'direction': e.direction,
                 'amplitude_before_deg': deg(e.amplitude_before),
                 'amplitude_after_deg': deg(e.amplitude_after),
                 **({'cycles_on': e.cycles_on} if e.cycles_on else {}),
                 **error(e),
                 **({'onset_gain_deg2_per_deg': round(e.fit.gain / _DEG, 5),
                     'onset_standard_error_deg': error(e)['standard_error_deg'],
                     'onset_normal_form_deg': deg(e.fit.alternative.delta_e)
                     if e.fit.alternative is not None else None,
                     'fit_range_deg': [deg(e.fit.delta_e_range[0]),
                                       deg(e.fit.delta_e_range[1])]} if e.fit else {})}
                for e in self.bifurcations],
            'hysteresis': [{'delta_e_low_deg': deg(h.delta_e_low),
                            'delta_e_high_deg': deg(h.delta_e_high)} for h in self.hysteresis],
            'bins': [{'delta_e_deg': deg(b.delta_e), 'direction': b.direction, 'kind': b.kind,
                      'theta_centre_deg': deg(b.theta_centre),
                      'amplitude_deg': deg(b.amplitude), 'omega': round(b.omega, 4)
                      if math.isfinite(b.omega) else None, 'duration_s': round(b.duration, 2)}
                     for b in self.bins],
            'options': {'q_tol_deg_per_s': deg(self.options.q_tol),
                        'bin_deg': deg(self.options.bin_width),
                        'direction_window_s': self.options.direction_window,
                        'band_hz': list(self.options.band)},
            'samples': {'read': self.n_samples, 'used': self.n_used},
            'sources': list(self.sources),
        }


# ---- per-sample features ---------------------------------------------------------------------


def sweep_direction(t: NDArray[np.float64], delta_e_cmd: NDArray[np.float64], window: float,
                    threshold: float) -> NDArray[np.int8]:
    """Sweep direction per sample from the commanded δe trend.

    Args:
        t: Sample times, s (increasing).
        delta_e_cmd: Commanded δe, rad.
        window: Centred window, s.
        threshold: Smallest change over the window that counts as moving, rad.

    Returns:
        −1 (decreasing), +1 (increasing) or 0 (stationary) per sample.
    """
    half = 0.5 * window
    hi = np.interp(t + half, t, delta_e_cmd)
    lo = np.interp(t - half, t, delta_e_cmd)
    d = hi - lo
    out = np.zeros(t.size, dtype=np.int8)
    out[d > threshold] = 1
    out[d < -threshold] = -1
    return out


@dataclass(frozen=True)
class Features:
    """Per-sample oscillation features of a record.

    Attributes:
        oscillation: Band-passed θ, rad.
        envelope: Its Hilbert envelope, rad.
        centre: θ minus the oscillation (low-frequency part), rad.
    """

    oscillation: NDArray[np.float64]
    envelope: NDArray[np.float64]
    centre: NDArray[np.float64]


def oscillation_features(theta: NDArray[np.float64], sample_rate: float,
                         band: tuple[float, float]) -> Features:
    """Band-pass θ (2nd-order Butterworth, zero phase) and take its Hilbert envelope.

    Args:
        theta: Pitch angle, rad.
        sample_rate: Hz.
        band: Pass band, Hz.

    Returns:
        The features (same length as theta).
    """
    n = theta.size
    hi = min(band[1], 0.45 * sample_rate)
    if n < 32:
        z = np.zeros(n)
        return Features(z, z.copy(), theta.astype(float))
    sos = butter(2, [band[0], hi], btype='band', fs=sample_rate, output='sos')
    pad = min(n - 1, int(3 * sample_rate / band[0]))
    bp = sosfiltfilt(sos, theta - np.mean(theta), padlen=pad)
    env = np.abs(hilbert(bp, N=next_fast_len(n))[:n])
    return Features(bp, env, theta - bp)


def _zero_crossings(x: NDArray[np.float64]) -> int:
    s = np.signbit(x)
    return int(np.count_nonzero(s[1:] != s[:-1]))


def summarize_bin(direction: int, index: int, t: NDArray[np.float64],
                  theta: NDArray[np.float64], q: NDArray[np.float64],
                  delta_e: NDArray[np.float64], feat: Features, q_tol: float,
                  sample_rate: float) -> BinSummary:
    """Statistics of one bin's samples (contiguous in time, or nearly so).

    Args:
        direction: −1 or +1.
        index: Bin number.
        t: Times, s.
        theta: θ, rad.
        q: q, rad/s.
        delta_e: Smoothed measured δe, rad.
        feat: Oscillation features of these samples.
        q_tol: Stationary band, rad/s.
        sample_rate: Hz.

    Returns:
        The summary, ``kind`` from the envelope alone (the majority filter comes later).
    """
    n = t.size
    env = feat.envelope
    osc = feat.oscillation
    duration = n / sample_rate
    stationary = np.abs(q) < q_tol
    theta_fixed = float(np.median(theta[stationary])) if np.any(stationary) else math.nan
    med = float(np.median(env))
    e2 = env * env
    m2 = float(np.mean(e2))
    m4 = float(np.mean(e2 * e2))
    p10 = float(np.percentile(env, 10))
    crossings = _zero_crossings(osc)
    omega = math.pi * crossings / duration if crossings >= 4 else math.nan
    # Extremes: q changes sign where the oscillation is well away from its centre (noise
    # crossings of q near the centre are not extremes).
    big = np.abs(osc[:-1]) > 0.5 * env[:-1]
    k_max = np.flatnonzero((q[:-1] > 0.0) & (q[1:] <= 0.0) & big & (osc[:-1] > 0))
    k_min = np.flatnonzero((q[:-1] < 0.0) & (q[1:] >= 0.0) & big & (osc[:-1] < 0))
    th_max = float(np.median(theta[k_max])) if k_max.size >= 2 else math.nan
    th_min = float(np.median(theta[k_min])) if k_min.size >= 2 else math.nan
    step = max(1, int(round(sample_rate / _TRACE_RATE)))
    # Decimate by block means so the trace keeps the envelope's level, not its ripple.
    m = (n // step) * step
    if m >= step:
        def dec(x: NDArray[np.float64]) -> NDArray[np.float64]:
            means: NDArray[np.float64] = x[:m].reshape(-1, step).mean(axis=1)
            return means
        trace = BinTrace(dec(t), dec(delta_e), dec(env), dec(feat.centre))
    else:
        trace = BinTrace(t.copy(), delta_e.copy(), env.copy(), feat.centre.copy())
    return BinSummary(
        direction=int(direction), index=int(index), delta_e=float(np.mean(delta_e)), n=int(n),
        duration=duration, t_start=float(t[0]), theta_centre=float(np.mean(feat.centre)),
        theta_fixed=theta_fixed, stationary_fraction=float(np.mean(stationary)),
        amplitude=med, amplitude_rms=float(np.sqrt(m2)),
        steadiness=p10 / med if med > 0 else 0.0,
        amplitude_periodic=float(max(0.0, 2.0 * m2 * m2 - m4) ** 0.25), omega=omega,
        theta_max=th_max,
        theta_min=th_min, kind='', trace=trace)


def _raw_kind(b: BinSummary, opts: SweepAnalysisOptions) -> bool:
    """True if the bin looks like a limit cycle."""
    om = b.omega if math.isfinite(b.omega) else 0.0
    return b.amplitude * om > opts.q_tol and b.steadiness >= opts.steadiness


def classify(bins: Sequence[BinSummary], opts: SweepAnalysisOptions) -> list[BinSummary]:
    """Set ``kind`` of one direction's bins (in sweep order), with a 3-bin majority filter."""
    if not bins:
        return []
    raw = np.array([_raw_kind(b, opts) for b in bins], dtype=float)
    smooth = median_filter(raw, size=3, mode='nearest') if raw.size >= 3 else raw
    return [_replace(b, kind='cycle' if c > 0.5 else FIXED_POINT) for b, c in zip(bins, smooth)]


def _replace(b: _DataclassT, **changes: Any) -> _DataclassT:
    return replace(b, **changes)


# ---- events ------------------------------------------------------------------------------------


def _rounded_ramp(u: NDArray[np.float64], width: float) -> NDArray[np.float64]:
    """E[max(0, u + width·ε)] for ε ~ N(0, 1): the ramp max(0, u) rounded over ``width``."""
    return onset_shape(ROUNDED_RAMP, u, width)


def _onset_lookback(opts: SweepAnalysisOptions) -> float:
    """How far behind the visible transition an onset is looked for, rad."""
    return opts.onset_window + 1.5 * _DEG


def _onset_data(bins: Sequence[BinSummary], x_t: float, side: int,
                opts: SweepAnalysisOptions, lo: float, hi: float) -> float | None:
    """First estimate of an onset first seen at x_t: the zero of a line through A².

    Along u = side (δe − x_t) (cycles at u > 0): the noise floor is the lower quartile of the
    mean squared envelope of the fixed-point bins behind x_t; the cycle branch starts at the
    first bin from which the envelope stays above 3 floors up to x_t (small cycles become
    visible before they are classified), and extends past x_t while each new bin continues
    the straight line of A² (the square-root law holds near the onset only).

    Returns:
        The line's zero δe, rad, or None if there are too few bins.
    """
    xs = np.array([b.delta_e for b in bins])
    ys = np.array([b.amplitude_periodic for b in bins]) ** 2
    ok = (xs >= lo) & (xs <= hi)
    xs, ys = xs[ok], ys[ok]
    kinds = np.array([b.kind for b in bins])[ok]
    o = np.argsort(side * xs)
    xs, ys, kinds = xs[o], ys[o], kinds[o]
    u = side * (xs - x_t)
    back = _onset_lookback(opts)
    floor_sel = (u < 0) & (u > -2.0 * back) & (kinds == FIXED_POINT)
    if np.count_nonzero(floor_sel) < 3:
        return None
    floor = float(np.percentile(ys[floor_sel], 25))
    reg = np.flatnonzero((u >= -back) & (u <= 1e-9))
    if reg.size == 0:
        return None
    above = ys[reg] >= 3.0 * floor
    start = None
    for a in range(reg.size):
        if above[a] and np.count_nonzero(~above[a:]) <= 1:
            start = int(reg[a])
            break
    if start is None:
        return None
    idx = list(range(start, int(reg[-1]) + 1))
    j = int(reg[-1]) + 1
    while j < xs.size and u[j] <= opts.onset_window:
        if len(idx) >= 4:
            c = np.polyfit(xs[idx], ys[idx], 1)
            r = ys[idx] - np.polyval(c, xs[idx])
            spread = max(float(np.sqrt(np.mean(r * r))), 0.05 * float(np.mean(ys[idx])))
            if abs(ys[j] - np.polyval(c, xs[j])) > 3.0 * spread:
                break
        idx.append(j)
        j += 1
    if len(idx) < 2:
        return None
    c = np.polyfit(xs[idx], ys[idx] - floor, 1)
    if c[0] == 0.0:
        return None
    return float(-c[1] / c[0])


def _fit_rounded_onset(x: NDArray[np.float64], y: NDArray[np.float64], side: int, x0: float,
                       gain: float, floor: float, max_width: float) -> OnsetFit:
    """Least-squares fit of A² = g·R(side (δe − δe_H); w) + floor to bins (rad, rad²)."""
    scale = max(float(np.max(y)), 1e-12)  # the fit works in units of the largest A²

    def res(p: NDArray[np.float64]) -> NDArray[np.float64]:
        xh, lg, lw = p
        return (math.exp(lg) * _rounded_ramp(side * (x - xh), math.exp(lw)) + floor - y) / scale

    def jac(p: NDArray[np.float64]) -> NDArray[np.float64]:
        # dR/du = Φ(u/w) and dR/dw = φ(u/w) for the rounded ramp R(u; w).
        xh, lg, lw = p
        g, w = math.exp(lg), math.exp(lw)
        u = side * (x - xh)
        z = u / w
        return np.column_stack([-side * g * ndtr(z), g * _rounded_ramp(u, w),
                                g * w * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)]) / scale

    lg0 = math.log(gain)
    lower = np.array([x0 - _ONSET_MAX_SHIFT, lg0 - math.log(4.0), math.log(0.1 * _DEG)])
    upper = np.array([x0 + _ONSET_MAX_SHIFT, lg0 + math.log(4.0), math.log(max_width)])
    best = None
    for w0 in (0.3 * _DEG, 0.8 * _DEG):
        p0 = np.clip([x0, lg0, math.log(w0)], lower + 1e-9, upper - 1e-9)
        r = least_squares(res, p0, jac=jac, bounds=(lower, upper),
                          x_scale=np.array([_DEG, 1.0, 1.0]))
        if best is None or r.cost < best.cost:
            best = r
    assert best is not None
    xh, lg, lw = best.x
    dof = max(1, x.size - 3)
    rms = math.sqrt(2.0 * best.cost / x.size) * scale
    try:
        cov = np.linalg.inv(best.jac.T @ best.jac) * (2.0 * best.cost / dof)
        se = math.sqrt(max(0.0, float(cov[0, 0])))
    except np.linalg.LinAlgError:
        se = math.nan
    return OnsetFit(float(xh), math.exp(lg), floor, side, rms, int(x.size),
                    (float(x.min()), float(x.max())), math.exp(lw), se)


def _located(fit: OnsetFit, opts: SweepAnalysisOptions, tightness: float = 1.0) -> bool:
    """Whether the fit places the onset within tightness × onset_window (one standard error).

    A class flicker in turbulence (no onset at all) gives a fit whose rounding trades freely
    against its location; real onsets of the emulated Hawk have standard errors of 0.1-1.6 deg.
    """
    return fit.delta_e_se <= tightness * opts.onset_window  # False for nan


def _refine_onset(bins: Sequence[BinSummary], x0: float, side: int, lo: float, hi: float,
                  opts: SweepAnalysisOptions) -> OnsetFit | None:
    """Fit the rounded square-root law on windows centred on the onset, re-centred until still.

    The window spans ``onset_fixed_window`` on the fixed-point side and ``onset_cycle_window`` on
    the cycle side of the current estimate; the floor (sensor noise, off-resonance wander) is
    the median A² of the fixed-point bins 1.75-3.5 deg from it, where the wander no longer
    grows. The estimate may move at most ``_ONSET_MAX_SHIFT`` from x0.
    """
    xs = np.array([b.delta_e for b in bins])
    ys = np.array([b.amplitude_rms for b in bins]) ** 2
    inside = (xs >= lo) & (xs <= hi)
    start = x = x0
    fit = None
    for _ in range(_ONSET_ITERATIONS):
        u = side * (xs - x)
        far = inside & (u <= -_FLOOR_BAND[0]) & (u >= -_FLOOR_BAND[1])
        sel = inside & (u >= -opts.onset_fixed_window) & (u <= opts.onset_cycle_window)
        cyc = sel & (u > 0.3 * opts.onset_cycle_window)
        if np.count_nonzero(far) < 3 or np.count_nonzero(cyc) < 3 or \
                np.count_nonzero(sel) < 6:
            return fit
        floor = float(np.median(ys[far]))
        xc = xs[cyc] - xs[cyc].mean()
        # (a resample may repeat one bin: no spread in δe, no slope)
        slope = abs(float(np.dot(xc, ys[cyc]) / np.dot(xc, xc))) if np.dot(xc, xc) > 0 else 0.0
        new = _fit_rounded_onset(xs[sel], ys[sel], side, x, max(slope, 0.05 * _DEG), floor,
                                 opts.onset_rounding_max)
        clipped = min(max(new.delta_e, start - _ONSET_MAX_SHIFT), start + _ONSET_MAX_SHIFT)
        fit = _replace(new, delta_e=clipped)
        moved = abs(clipped - x)
        x = clipped
        if moved < 0.01 * _DEG:
            break
    return fit


@dataclass(frozen=True)
class _OnsetSearch:
    """How one onset fit was made (kept for the joint fit and to repeat it in the bootstrap).

    Attributes:
        x_t: Boundary between the bins where the class changed, rad.
        side: +1 if the cycles lie above the onset, −1 below.
        lo: Lowest δe the fit may use, rad.
        hi: Highest δe the fit may use, rad.
        start: The first estimate the fit started from, rad.
        bins: The bins it was fitted to (one direction, or both for a joint fit).
    """

    x_t: float
    side: int
    lo: float
    hi: float
    start: float
    bins: tuple[BinSummary, ...] = ()


def _onset(bins: Sequence[BinSummary], k: int, direction: int,
           opts: SweepAnalysisOptions, stops: Sequence[float],
           ) -> tuple[BifurcationEvent, _OnsetSearch] | None:
    """Supercritical Hopf near the boundary of bins k, k+1 (sweep order).

    Returns:
        The event and its search region (for the joint fit of both directions), or None.
    """
    entering = bins[k + 1].kind == 'cycle'
    # Cycles lie on the sweep's side of the transition if it enters them, else behind it.
    side = direction if entering else -direction
    x_t = 0.5 * (bins[k].delta_e + bins[k + 1].delta_e)
    reach = 2.0 * _onset_lookback(opts)
    lo, hi = x_t - reach, x_t + reach
    for s in stops:  # do not reach across other events of this direction
        if s < x_t - 0.5 * opts.bin_width:
            lo = max(lo, s + opts.bin_width)
        elif s > x_t + 0.5 * opts.bin_width:
            hi = min(hi, s - opts.bin_width)
    # The onset lies behind where the cycles became visible, as far back as the line through
    # A² looks; a line through flickering bins can extrapolate far outside that, and then the
    # fit starts midway instead. Where the line finds no branch, or its start leads to no
    # located onset, the fit starts half a degree behind the transition (the small cycles of
    # a turbulent record are often visible only from there); an onset the line did not point
    # to must then be located twice as tightly, so that a class flicker far from any onset
    # (a fast sweep's lagging transient) does not become one.
    back = _onset_lookback(opts)
    line = _onset_data(bins, x_t, side, opts, lo, hi)
    starts = []
    if line is not None:
        starts.append((line if -back <= side * (line - x_t) <= opts.bin_width
                       else x_t - side * 0.5 * back, 1.0))
    starts.append((x_t - side * _ONSET_FALLBACK_START, 0.5))
    fit = x0 = None
    for x0, tightness in starts:
        if not lo <= x0 <= hi:
            continue
        fit = _refine_onset(bins, x0, side, lo, hi, opts)
        if fit is not None and lo <= fit.delta_e <= hi and _located(fit, opts, tightness):
            break
        fit = None
    if fit is None or x0 is None:
        return None
    a_cyc = bins[k + 1].amplitude if entering else bins[k].amplitude
    a_fix = bins[k].amplitude if entering else bins[k + 1].amplitude
    ev = BifurcationEvent(BifurcationKind.HOPF_SUPERCRITICAL, fit.delta_e,
                          _trim_at(bins, fit.delta_e),
                          direction, a_fix if entering else a_cyc,
                          a_cyc if entering else a_fix, 'higher' if side > 0 else 'lower', fit)
    return ev, _OnsetSearch(x_t, side, lo, hi, x0, tuple(bins))


def _joint_onsets(events: list[BifurcationEvent], searches: dict[int, _OnsetSearch],
                  bins_by_dir: dict[int, list[BinSummary]],
                  opts: SweepAnalysisOptions) -> list[BifurcationEvent]:
    """Refit each supercritical Hopf seen in both directions with both directions' bins.

    A supercritical Hopf has no hysteresis, so both sweeps measure the same branch; fitting
    them together halves the variance and cancels the opposite lags of the two directions.
    Both events then carry the joint location (the per-direction fit stays in ``fit_single``).
    """
    out = list(events)
    sup = [i for i, e in enumerate(out)
           if e.type == BifurcationKind.HOPF_SUPERCRITICAL and id(e) in searches]
    used: set[int] = set()
    for i in sup:
        for j in sup:
            ei, ej = out[i], out[j]
            if (j <= i or i in used or j in used or ei.direction == ej.direction
                    or ei.fit is None or ej.fit is None or ei.fit.side != ej.fit.side):
                continue
            si, sj = searches[id(ei)], searches[id(ej)]
            # Pair by where the cycles became visible (robust), not by the single fits.
            if abs(si.x_t - sj.x_t) > opts.onset_window:
                continue
            guess = 0.5 * (ei.fit.delta_e + ej.fit.delta_e)
            both = bins_by_dir[ei.direction] + bins_by_dir[ej.direction]
            fit = _refine_onset(both, guess, si.side, max(si.lo, sj.lo), min(si.hi, sj.hi),
                                opts)
            if fit is None or abs(fit.delta_e - guess) > opts.onset_window or \
                    not _located(fit, opts):
                continue
            fit = _replace(fit, joint=True)
            searches[id(fit)] = _OnsetSearch(0.5 * (si.x_t + sj.x_t), si.side,
                                             max(si.lo, sj.lo), min(si.hi, sj.hi), guess,
                                             tuple(both))
            for k in (i, j):
                e = out[k]
                th = _trim_at(bins_by_dir[e.direction], fit.delta_e)
                out[k] = _replace(e, delta_e=fit.delta_e, theta=th, fit=fit, fit_single=e.fit)
            used |= {i, j}
    return out


def _normal_form_onset(bins: Sequence[BinSummary], fit: OnsetFit,
                       opts: SweepAnalysisOptions) -> OnsetCurve | None:
    """The noisy normal form fitted on the rounded ramp's final window (``onset_fit``)."""
    xs = np.array([b.delta_e for b in bins])
    ys = np.array([b.amplitude_rms for b in bins]) ** 2
    u = fit.side * (xs - fit.delta_e)
    window = (u >= -opts.onset_fixed_window) & (u <= opts.onset_cycle_window)
    if np.count_nonzero(window) < 6:
        return None
    return fit_curve(NORMAL_FORM, xs[window], ys[window], fit.side, fit.delta_e,
                     _ONSET_MAX_SHIFT)


def _onset_error(fit: OnsetFit, search: _OnsetSearch, opts: SweepAnalysisOptions,
                 ) -> tuple[float, LocationUncertainty, OnsetCurve | None]:
    """The reported onset, its error (``LocationUncertainty``) and the normal-form fit.

    The onset is the midpoint of the rounded ramp's and the normal form's (``onset_fit``
    explains why both). The model error is half the range of the onsets both shapes give on
    cycle-side windows of 0.75, 1 and 1.25 times ``onset_cycle_window``: how far the cycle
    branch keeps to the square-root law is a property of the rig that one record does not
    settle. The bootstrap repeats both default fits on each resample.
    """
    bins = sorted((b for b in search.bins if search.lo <= b.delta_e <= search.hi),
                  key=lambda b: (b.direction, b.direction * b.delta_e))
    alternative = _normal_form_onset(bins, fit, opts)
    if alternative is None:
        return fit.delta_e, LocationUncertainty.combine(fit.delta_e, math.nan, math.nan,
                                                        'bootstrap+model'), None
    onset = 0.5 * (fit.delta_e + alternative.delta_e)
    variants = [fit.delta_e, alternative.delta_e]
    for factor in _MODEL_WINDOWS:
        varied = replace(opts, onset_cycle_window=factor * opts.onset_cycle_window)
        again = _refine_onset(bins, search.start, fit.side, search.lo, search.hi, varied)
        other = _normal_form_onset(bins, again, varied) if again is not None else None
        variants += [v.delta_e for v in (again, other) if v is not None]
    model = 0.5 * (max(variants) - min(variants))
    statistical = math.nan
    found = 0
    if opts.onset_bootstrap:
        rng = np.random.default_rng(opts.bootstrap_seed)
        strata = np.array([b.direction for b in bins])
        located = []
        for row in block_resamples(strata, opts.onset_bootstrap, opts.bootstrap_block, rng):
            resample = [bins[i] for i in row]
            again = _refine_onset(resample, search.start, fit.side, search.lo, search.hi, opts)
            other = _normal_form_onset(resample, again, opts) if again is not None else None
            if again is not None and other is not None:
                located.append(0.5 * (again.delta_e + other.delta_e))
        found = len(located)
        # An onset the resamples mostly fail to find has no meaningful spread.
        if found >= max(2, opts.onset_bootstrap // 2):
            statistical = float(np.std(located, ddof=1))
    return onset, LocationUncertainty.combine(onset, statistical, model, 'bootstrap+model',
                                              found), alternative


def _with_errors(events: list[BifurcationEvent], searches: dict[int, _OnsetSearch],
                 opts: SweepAnalysisOptions) -> list[BifurcationEvent]:
    """Locate every fitted onset at its shapes' midpoint with its error (a joint fit once)."""
    done: dict[int, tuple[OnsetFit, float, float, LocationUncertainty, int]] = {}
    out = []
    for e in events:
        if e.fit is None or id(e.fit) not in searches:
            out.append(e)
            continue
        if id(e.fit) not in done:
            search = searches[id(e.fit)]
            onset, err, alternative = _onset_error(e.fit, search, opts)
            u = e.fit.side * (np.array([b.delta_e for b in search.bins]) - onset)
            near = [b.records for b, v in zip(search.bins, u)
                    if -opts.onset_fixed_window <= v <= opts.onset_cycle_window]
            done[id(e.fit)] = (_replace(e.fit, alternative=alternative), onset,
                               _trim_at(search.bins, onset), err, max(near or [1]))
        fit, onset, theta, err, records = done[id(e.fit)]
        out.append(_replace(e, delta_e=onset, theta=theta, fit=fit, error=err,
                            n_records=records))
    return out


def _trim_at(bins: Sequence[BinSummary], x: float) -> float:
    """Trim θ at δe: interpolated between the nearest bins' centres."""
    xs = np.array([b.delta_e for b in bins])
    th = np.array([b.theta_centre for b in bins])
    order = np.argsort(xs)
    return float(np.interp(x, xs[order], th[order]))


def _concat_trace(bins: Sequence[BinSummary]) -> BinTrace:
    return BinTrace(*(np.concatenate([getattr(b.trace, f) for b in bins])
                      for f in ('t', 'delta_e', 'envelope', 'centre')))


def _locate_jump(bins: Sequence[BinSummary], k: int, a_old: float,
                 a_new: float) -> tuple[float, float, float]:
    """Where the state jumps between attractors, near the boundary of bins k, k+1.

    On the envelope trace (1-s moving average) of the bins around the jump: the first time the
    envelope crosses the level midway between the two attractors' amplitudes. That instant is
    well defined whatever the noise; the state leaves the old attractor a little earlier (a
    slow departure, or a turbulence-driven escape across the unstable cycle, which in the
    hysteresis band happens up to a few tenths of a degree before the bifurcation) and arrives
    later (the transient), and the midpoint sits between both.

    Returns:
        (δe, t) of the crossing and the transit: the δe between the crossings a quarter and
        three quarters of the way (the bins' boundary, nan and a bin width if the trace
        never crosses).
    """
    lo = max(0, k - 2)
    hi = min(len(bins), k + 4)
    tr = _concat_trace(bins[lo:hi])
    order = np.argsort(tr.t)
    t, de, env = tr.t[order], tr.delta_e[order], tr.envelope[order]
    env_s = uniform_filter1d(env, size=max(1, int(round(_TRACE_RATE))), mode='nearest')
    def crossing(fraction: float) -> int | None:
        level = a_old + fraction * (a_new - a_old)
        past = env_s >= level if a_new > a_old else env_s <= level
        cand = np.flatnonzero(past & (t >= bins[k].t_start))
        return int(cand[0]) if cand.size else None

    i = crossing(0.5)
    if i is None:
        return 0.5 * (bins[k].delta_e + bins[k + 1].delta_e), math.nan, abs(
            bins[k + 1].delta_e - bins[k].delta_e)
    early, late = crossing(0.25), crossing(0.75)
    transit = abs(float(de[late if late is not None else i] - de[early if early is not None
                                                                else i]))
    return float(de[i]), float(t[i]), transit


def _events(bins: list[BinSummary], direction: int, opts: SweepAnalysisOptions,
            searches: dict[int, _OnsetSearch] | None = None) -> list[BifurcationEvent]:
    """Jumps and onsets of one direction's classified bins (in sweep order)."""
    n = len(bins)
    if n < 3:
        return []
    amp = np.array([b.amplitude for b in bins])
    events: list[BifurcationEvent] = []
    # Jumps: the amplitude changes by jump_min across at most two bin boundaries.
    diff1 = np.abs(np.diff(amp))
    jumps: list[int] = []
    for k in range(n - 1):
        a0 = np.median(amp[max(0, k - 1): k + 1])
        a1 = np.median(amp[k + 1: min(n, k + 3)])
        if abs(a1 - a0) < opts.jump_min:
            continue
        # Keep the steepest boundary of a run of candidates.
        if jumps and k - jumps[-1] <= 2:
            if diff1[k] > diff1[jumps[-1]]:
                jumps[-1] = k
            continue
        jumps.append(k)
    for k in jumps:
        before = bins[max(0, k - 2): k + 1]
        after = bins[k + 1: min(n, k + 4)]
        # The bin at the boundary may hold part of the transient: use the quieter side bins.
        a_old = float(np.median([b.amplitude for b in before[:-1]] or [before[-1].amplitude]))
        a_new = float(np.median([b.amplitude for b in after[1:]] or [after[0].amplitude]))
        x, t_j, transit = _locate_jump(bins, k, a_old, a_new)
        old_cycle = before[0].kind == 'cycle' and a_old > opts.jump_min
        if a_new > a_old and not old_cycle:
            # The fixed point lost stability with no small cycle to take over: subcritical.
            # The unstable cycle born there exists on the side the sweep came from.
            typ, side = BifurcationKind.HOPF_SUBCRITICAL, 'lower' if direction > 0 else 'higher'
        else:
            typ, side = BifurcationKind.CYCLIC_FOLD, ''
        spread = math.hypot(opts.jump_transit_fraction * transit, opts.bin_width / math.sqrt(3.0))
        records = max(b.records for b in bins[max(0, k - 1): k + 2])
        events.append(BifurcationEvent(typ, x, _trim_at(bins, x), direction, a_old, a_new,
                                       side if typ == BifurcationKind.HOPF_SUBCRITICAL else '',
                                       t=t_j,
                                       error=LocationUncertainty.combine(x, spread, 0.0,
                                                                         'bins+transit'),
                                       n_records=records))
    # Folds of the fixed-point branch: θ jumps between consecutive fixed-point bins.
    for k in range(n - 2):
        b0, b2 = bins[k], bins[k + 2]
        if b0.kind == FIXED_POINT and b2.kind == FIXED_POINT and bins[k + 1].kind == FIXED_POINT:
            if abs(b2.theta_centre - b0.theta_centre) >= opts.fold_theta_min and \
                    not any(abs(j - k) <= 2 for j in jumps):
                x = bins[k + 1].delta_e
                # Somewhere within the bin either side of the middle one.
                err = LocationUncertainty.combine(x, 2.0 * opts.bin_width / math.sqrt(12.0),
                                                  0.0, 'bins')
                events.append(BifurcationEvent(BifurcationKind.FOLD, x, bins[k + 1].theta_centre,
                                               direction, b0.amplitude, b2.amplitude,
                                               error=err, n_records=bins[k + 1].records))
    # Continuous transitions between fixed point and cycle. Classification flickers where
    # small cycles sit in the turbulence, so transitions closer than onset_window to one that
    # located an onset are that onset; a transition where none was found leaves the next one
    # of the flicker to try.
    stops = [e.delta_e for e in events]
    visible: list[tuple[BifurcationEvent, float]] = []  # onsets and where their cycles appeared
    last = -math.inf
    for k in range(n - 1):
        if bins[k].kind == bins[k + 1].kind or any(abs(j - k) <= 2 for j in jumps):
            continue
        x_k = bins[k].delta_e
        if abs(x_k - last) <= opts.onset_window:
            continue
        found = _onset(bins, k, direction, opts, stops)
        if found is None:
            continue
        last = x_k
        ev, search = found
        # Two transitions whose fits land on one onset are that onset once; but transitions
        # far apart are two onsets even when a poor fit of one strays towards the other.
        if not any(e.type == ev.type and abs(e.delta_e - ev.delta_e) <= opts.onset_window
                   and abs(x - search.x_t) <= 2.0 * opts.onset_window
                   for e, x in visible):
            events.append(ev)
            visible.append((ev, search.x_t))
            if searches is not None:
                searches[id(ev)] = search
                searches[id(ev.fit)] = search
    return sorted(events, key=lambda e: -direction * e.delta_e)


def _hysteresis(by_dir: dict[int, list[BinSummary]], events: Sequence[BifurcationEvent],
                opts: SweepAnalysisOptions) -> list[HysteresisBand]:
    """Bins visited both ways whose classes disagree, edges moved onto the bounding jumps."""
    dn = {b.index: b for b in by_dir.get(-1, [])}
    up = {b.index: b for b in by_dir.get(1, [])}
    common = sorted(set(dn) & set(up))
    # Different attractors, not just a different verdict on a cycle hidden in the noise.
    bad = [i for i in common if dn[i].kind != up[i].kind
           and abs(dn[i].amplitude - up[i].amplitude) >= opts.jump_min]
    if not bad:
        return []
    runs: list[list[int]] = [[bad[0]]]
    for i in bad[1:]:
        if i - runs[-1][-1] <= 2:  # allow one agreeing bin inside a band (noise)
            runs[-1].append(i)
        else:
            runs.append([i])
    w = opts.bin_width
    jumps = [e.delta_e for e in events if BifurcationKind(e.type).is_jump]
    out = []
    for run in runs:
        lo = (run[0] - 0.5) * w
        hi = (run[-1] + 0.5) * w
        near_lo = [j for j in jumps if abs(j - lo) <= 1.5 * w]
        near_hi = [j for j in jumps if abs(j - hi) <= 1.5 * w]
        if near_lo:
            lo = min(near_lo, key=lambda j: abs(j - lo))
        if near_hi:
            hi = min(near_hi, key=lambda j: abs(j - hi))
        if hi > lo:
            out.append(HysteresisBand(float(lo), float(hi)))
    return out


def analyze_bins(bins: Iterable[BinSummary], opts: SweepAnalysisOptions | None = None,
                 stationary: StationarySamples | None = None, n_samples: int = 0,
                 n_used: int = 0, sources: Sequence[str] = ()) -> SweepAnalysis:
    """Classification, events and hysteresis from bin summaries (offline or online).

    Bins of the same direction and index (several records) are merged by duration weight.

    Args:
        bins: Bin summaries (``kind`` is recomputed).
        opts: Settings.
        stationary: Raw stationary samples for the figure.
        n_samples: Samples read.
        n_used: Samples binned.
        sources: Record names.

    Returns:
        The analysis.

    Raises:
        AnalysisError: If no bin is usable.
    """
    opts = opts or SweepAnalysisOptions()
    groups: dict[tuple[int, int], list[BinSummary]] = {}
    for b in bins:
        if b.duration >= opts.min_bin_duration and b.direction in (-1, 1):
            groups.setdefault((b.direction, b.index), []).append(b)
    if not groups:
        raise AnalysisError('no δe bin holds enough moving-sweep data: is the command '
                            'changing (delta_e_cmd), and is the record long enough?')
    merged = {key: _merge(group) for key, group in groups.items()}
    by_dir: dict[int, list[BinSummary]] = {}
    events: list[BifurcationEvent] = []
    searches: dict[int, _OnsetSearch] = {}
    for d in (-1, 1):
        seq = sorted((b for (dd, _), b in merged.items() if dd == d),
                     key=lambda b: d * b.index)
        seq = classify(seq, opts)
        by_dir[d] = seq
        events += _events(seq, d, opts, searches)
    events = _with_errors(_joint_onsets(events, searches, by_dir, opts), searches, opts)
    events.sort(key=lambda e: (e.direction, -e.direction * e.delta_e))
    hyst = _hysteresis(by_dir, events, opts)
    all_bins = tuple(by_dir[-1] + by_dir[1])
    points = tuple(p for b in all_bins for p in b.points())
    empty = StationarySamples(np.zeros(0), np.zeros(0), np.zeros(0, np.int8))
    return SweepAnalysis(all_bins, points, tuple(events), tuple(hyst), stationary or empty,
                         opts, n_samples, n_used, tuple(sources))


def _merge(group: list[BinSummary]) -> BinSummary:
    if len(group) == 1:
        return group[0]
    w = np.array([b.duration for b in group])
    w = w / w.sum()

    def avg(name: str) -> float:
        v = np.array([getattr(b, name) for b in group], dtype=float)
        ok = np.isfinite(v)
        return float(np.sum(v[ok] * w[ok]) / np.sum(w[ok])) if ok.any() else math.nan

    first = min(group, key=lambda b: b.t_start)
    trace = BinTrace(*(np.concatenate([getattr(b.trace, f) for b in group])
                       for f in ('t', 'delta_e', 'envelope', 'centre')))
    return BinSummary(
        first.direction, first.index, avg('delta_e'), sum(b.n for b in group),
        sum(b.duration for b in group), first.t_start, avg('theta_centre'), avg('theta_fixed'),
        avg('stationary_fraction'), avg('amplitude'),
        math.sqrt(avg('amplitude_rms') ** 2), avg('steadiness'), avg('amplitude_periodic'),
        avg('omega'), avg('theta_max'),
        avg('theta_min'), '', trace, sum(b.records for b in group))


# ---- offline ---------------------------------------------------------------------------------


def _sample_rate(stamp: NDArray[np.float64]) -> float:
    d = np.diff(stamp)
    d = d[d > 0]
    if d.size == 0:
        raise InputError('the record has no increasing stamps: cannot infer its sample rate')
    return 1.0 / float(np.median(d))


def _record_bins(cols: SweepColumns, opts: SweepAnalysisOptions,
                 progress: tqdm[NoReturn] | None = None,
                 ) -> tuple[list[BinSummary], StationarySamples, int]:
    t = np.asarray(cols.stamp, float)
    n = t.size
    if n < 64:
        raise InputError(f'the record has {n} samples: too short for a sweep analysis')
    fs = _sample_rate(t)
    theta = np.asarray(cols.theta, float)
    q = np.asarray(cols.q, float)
    good = (np.asarray(cols.status).astype(np.int64) & _BAD_STATUS) == 0
    direction = sweep_direction(t, np.asarray(cols.delta_e_cmd, float), opts.direction_window,
                                opts.direction_threshold)
    width = max(1, int(round(opts.delta_e_smoothing * fs)))
    de = uniform_filter1d(np.asarray(cols.delta_e, float), size=width, mode='nearest')
    feat = oscillation_features(theta, fs, opts.band)
    if progress is not None:
        progress.update(1)
    use = good & (direction != 0)
    index = np.floor(de / opts.bin_width + 0.5).astype(np.int64)
    idx = np.flatnonzero(use)
    bins: list[BinSummary] = []
    if idx.size:
        key_d = direction[idx].astype(np.int64)
        key_b = index[idx]
        order = np.lexsort((idx, key_b, key_d))
        idx = idx[order]
        kd, kb = key_d[order], key_b[order]
        cut = np.flatnonzero((np.diff(kd) != 0) | (np.diff(kb) != 0)) + 1
        for part in np.split(idx, cut):
            if part.size < 16:
                continue
            f = Features(feat.oscillation[part], feat.envelope[part], feat.centre[part])
            bins.append(summarize_bin(int(direction[part[0]]), int(index[part[0]]), t[part],
                                      theta[part], q[part], de[part], f, opts.q_tol, fs))
    stat = use & (np.abs(q) < opts.q_tol)
    sidx = np.flatnonzero(stat)
    if sidx.size > 20000:  # the figure needs a cloud, not every sample
        sidx = sidx[:: int(math.ceil(sidx.size / 20000))]
    stationary = StationarySamples(de[sidx], theta[sidx], direction[sidx])
    return bins, stationary, int(np.count_nonzero(use))


def _is_one_record(records: SweepColumns | Sequence[SweepColumns]) -> TypeIs[SweepColumns]:
    # A record is told apart from a sequence of them by its columns, so any object with the
    # columns (not only RigSampleColumns) passes as one.
    return hasattr(records, 'stamp')


def sweep_records(records: SweepColumns | Sequence[SweepColumns]) -> list[SweepColumns]:
    """One record or several, as a list of records."""
    return [records] if _is_one_record(records) else list(records)


def analyze_sweep(records: SweepColumns | Sequence[SweepColumns],
                  options: SweepAnalysisOptions | None = None, *, progress: bool = False,
                  sources: Sequence[str] = ()) -> SweepAnalysis:
    """Orbit diagram, bifurcations and hysteresis of one or more sweep records.

    Args:
        records: RigSample columns (``read_columns``) of the sweep(s); several records (e.g.
            the decreasing and the increasing run) are pooled.
        options: Settings.
        progress: Show a progress bar over the records (``psr_ros.core.progress``).
        sources: Record names for the result.

    Returns:
        The analysis.

    Raises:
        InputError: A record too short or without a time base.
        AnalysisError: No usable sweep data.
    """
    opts = options or SweepAnalysisOptions()
    recs = sweep_records(records)
    bar = progress_bar(len(recs), 'sweep analysis', 'record', progress)
    all_bins: list[BinSummary] = []
    clouds: list[StationarySamples] = []
    n_samples = n_used = 0
    try:
        for cols in recs:
            b, s, used = _record_bins(cols, opts, bar)
            all_bins += b
            clouds.append(s)
            n_samples += len(cols.stamp)
            n_used += used
    finally:
        bar.close()
    cloud = StationarySamples(np.concatenate([c.delta_e for c in clouds]),
                              np.concatenate([c.theta for c in clouds]),
                              np.concatenate([c.direction for c in clouds]))
    return analyze_bins(all_bins, opts, cloud, n_samples, n_used, sources)


# ---- online ----------------------------------------------------------------------------------


class OnlineOrbitDiagram:
    """The orbit diagram built one sample at a time (the sweep node's view).

    Samples of the current (direction, δe bin) are buffered; when the sweep moves on to the
    next bin (or stops, or reverses) the bin is summarised with the same code as the offline
    analysis and its points are returned. The oscillation filter runs over the bin plus a
    lookback of ``lookback`` seconds, so the envelope at the bin's start is settled.

    δe noise that flicks back across a bin edge does not close the bin: a bin closes only when
    a sample lands in a bin *ahead* in the sweep direction.
    """

    def __init__(self, options: SweepAnalysisOptions | None = None, lookback: float = 10.0,
                 delta_e_smoothing: int | None = None) -> None:
        """Create an empty diagram.

        Args:
            options: Settings (as offline).
            lookback: Filter lookback before each bin, s.
            delta_e_smoothing: Moving-average length on δe, samples (default: about
                ``options.delta_e_smoothing`` once the rate is known; 1 = none).
        """
        self.options = options or SweepAnalysisOptions()
        self.lookback = lookback
        self._smooth_n = delta_e_smoothing
        self._hist_t: list[float] = []
        self._hist_th: list[float] = []
        self._hist_q: list[float] = []
        self._hist_de: list[float] = []
        self._de_window: list[float] = []
        self._bin_start = -1  # index in the history of the current bin's first sample
        self._bin: tuple[int, int] | None = None
        self.bins: list[BinSummary] = []

    def _rate(self) -> float:
        return _sample_rate(np.asarray(self._hist_t[-200:]))

    def update(self, stamp: float, theta: float, q: float, delta_e: float,
               direction: int) -> list[OrbitPoint]:
        """Add one sample.

        Args:
            stamp: Sample time, s.
            theta: θ, rad.
            q: q, rad/s.
            delta_e: Measured δe, rad.
            direction: −1 / +1 while sweeping, 0 when stationary (the sample is not binned).

        Returns:
            The points of a bin completed by this sample (empty most of the time).
        """
        self._hist_t.append(float(stamp))
        self._hist_th.append(float(theta))
        self._hist_q.append(float(q))
        n_s = self._smooth_n or 1
        if self._smooth_n is None and len(self._hist_t) == 200:
            self._smooth_n = max(1, int(round(self.options.delta_e_smoothing * self._rate())))
        self._de_window.append(float(delta_e))
        if len(self._de_window) > n_s:
            del self._de_window[: len(self._de_window) - n_s]
        de = sum(self._de_window) / len(self._de_window)
        self._hist_de.append(de)
        i_now = len(self._hist_t) - 1
        out: list[OrbitPoint] = []
        d = int(direction)
        b = int(math.floor(de / self.options.bin_width + 0.5))
        if self._bin is not None:
            cd, cb = self._bin
            if d != cd or (d * (b - cb) > 0):
                out = self._close(i_now)
        if d in (-1, 1) and self._bin is None:
            self._bin = (d, b)
            self._bin_start = i_now
        self._trim_history()
        return out

    def _trim_history(self) -> None:
        # Keep the lookback before the open bin (or before now) and nothing older.
        if len(self._hist_t) < 4096:
            return
        keep_from = self._bin_start if self._bin is not None else len(self._hist_t) - 1
        t0 = self._hist_t[keep_from] - self.lookback
        cut = 0
        while cut < keep_from and self._hist_t[cut] < t0:
            cut += 1
        if cut > 2048:
            for h in (self._hist_t, self._hist_th, self._hist_q, self._hist_de):
                del h[:cut]
            self._bin_start -= cut

    def _close(self, end: int) -> list[OrbitPoint]:
        """Summarise the open bin [bin_start, end) and return its points."""
        assert self._bin is not None
        d, b = self._bin
        start = self._bin_start
        self._bin = None
        if end - start < 16:
            return []
        t = np.asarray(self._hist_t[:end])
        fs = _sample_rate(t[max(0, start - 200): end])
        j0 = int(np.searchsorted(t, t[start] - self.lookback))
        th = np.asarray(self._hist_th[j0:end])
        feat = oscillation_features(th, fs, self.options.band)
        k = start - j0
        f = Features(feat.oscillation[k:], feat.envelope[k:], feat.centre[k:])
        s = summarize_bin(d, b, t[start:end], th[k:], np.asarray(self._hist_q[start:end]),
                          np.asarray(self._hist_de[start:end]), f, self.options.q_tol, fs)
        if s.duration < self.options.min_bin_duration:
            return []
        # Online the majority filter has no successor bin yet: the point is published with the
        # bin's own verdict; ``analysis()`` applies the filter over all bins.
        kind = 'cycle' if _raw_kind(s, self.options) else FIXED_POINT
        s = _replace(s, kind=kind)
        self.bins.append(s)
        return s.points()

    def flush(self) -> list[OrbitPoint]:
        """Close the open bin (end of the run) and return its points."""
        if self._bin is None:
            return []
        return self._close(len(self._hist_t))

    def analysis(self) -> SweepAnalysis:
        """Classification, bifurcations and hysteresis of the bins so far (as offline).

        Raises:
            AnalysisError: If no bin is complete yet.
        """
        return analyze_bins(list(self.bins), self.options)


# ---- quasi-static criterion ------------------------------------------------------------------


@dataclass(frozen=True)
class QuasiStaticLimit:
    """The fastest sweep that keeps the rig on its attractors.

    Criterion: while the sweep crosses one δe bin the slowest attractor must relax by
    ``safety`` e-folds: ``rate ≤ σ_min Δδe / safety``, σ_min the smallest amplitude decay rate
    of any attractor over the δe range, excluding one bin either side of each bifurcation
    (there σ → 0 by critical slowing down, so no finite rate is quasi-static; the analysis
    locates those points by square-root fits and jump timing instead).

    Attributes:
        rate: Largest quasi-static sweep rate, rad/s.
        sigma_min: σ_min, 1/s.
        delta_e_limiting: Where σ_min occurs, rad.
        bin_width: Δδe, rad.
        safety: e-folds per bin.
        excluded: Bifurcation points excluded (rad).
    """

    rate: float
    sigma_min: float
    delta_e_limiting: float
    bin_width: float
    safety: float
    excluded: tuple[float, ...]

    def check(self, rate: float) -> str:
        """'' if the rate (rad/s, magnitude) is quasi-static, else the reason it is not."""
        if abs(rate) <= self.rate:
            return ''
        return (f'sweep rate {math.degrees(abs(rate)):.4g} deg/s exceeds the quasi-static limit '
                f'{math.degrees(self.rate):.4g} deg/s (slowest attractor decay '
                f'{self.sigma_min:.3g} 1/s at δe = {math.degrees(self.delta_e_limiting):.2f} '
                f'deg, bin {math.degrees(self.bin_width):g} deg, {self.safety:g} e-folds per bin)')


def _decay_rates(model: Any, grid: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                  tuple[float, ...]]:
    """Slowest attractor decay rate per δe (1/s) and the model's bifurcation points (rad)."""
    if hasattr(model, 'invariant_sets') and hasattr(model, 'ground_truth'):  # Plant1Dof
        sig = np.array([min(s.rate for s in model.invariant_sets(float(x)) if s.stable)
                        for x in grid])
        return sig, tuple(p.delta_e for p in model.ground_truth().points)
    if hasattr(model, 'attractors') and hasattr(model, 'points'):  # GroundTruth1Dof
        sig = np.array([min(s.rate for s in model.attractors(float(x))) for x in grid])
        return sig, tuple(p.delta_e for p in model.points)
    if hasattr(model, 'parameters_at'):  # LimitCycleTable: every set relaxes at 2K
        lo, hi = model.delta_e_range if hasattr(model, 'delta_e_range') else (grid[0], grid[-1])
        g = np.clip(grid, lo, hi)
        k = np.asarray(model.parameters_at(g).k, float)
        bif = tuple(b.delta_e for b in getattr(model, 'bifurcations', ()))
        return 2.0 * k, bif
    raise InputError('max_quasi_static_rate: need a Plant1Dof, a GroundTruth1Dof or a '
                     'LimitCycleTable')


def max_quasi_static_rate(model: Any, delta_e_range: tuple[float, float] | None = None,
                          bin_width: float = 0.25 * _DEG, safety: float = 3.0,
                          resolution: float = 0.05 * _DEG) -> QuasiStaticLimit:
    """Largest quasi-static sweep rate of a plant or a model table (see ``QuasiStaticLimit``).

    Args:
        model: ``Plant1Dof``, ``GroundTruth1Dof`` (exact decay rates) or ``LimitCycleTable``
            (the tanh model: every attractor relaxes at 2K).
        delta_e_range: (low, high) swept, rad (default: a table's range, or 0 to −25 deg).
        bin_width: Analysis bin Δδe, rad.
        safety: e-folds of relaxation required per bin.
        resolution: δe grid step of the search, rad.

    Returns:
        The limit.

    Raises:
        InputError: Unsupported model or bad arguments.
    """
    if not (bin_width > 0.0 and safety > 0.0 and resolution > 0.0):
        raise InputError('max_quasi_static_rate: bin_width, safety and resolution must be > 0')
    if delta_e_range is None:
        delta_e_range = getattr(model, 'delta_e_range', (-25.0 * _DEG, 0.0))
    lo, hi = sorted(delta_e_range)
    grid = np.arange(lo, hi + 0.5 * resolution, resolution)
    sig, bif = _decay_rates(model, grid)
    keep = np.ones(grid.size, bool)
    for x in bif:
        keep &= np.abs(grid - x) >= bin_width
    if not keep.any():
        raise InputError('max_quasi_static_rate: the range lies within one bin of bifurcations')
    i = int(np.argmin(np.where(keep, sig, np.inf)))
    s_min = float(sig[i])
    return QuasiStaticLimit(max(s_min, 0.0) * bin_width / safety, s_min, float(grid[i]),
                            bin_width, safety, tuple(x for x in bif if lo <= x <= hi))


def sweep_points(analysis: SweepAnalysis, kind: Literal['fixed_point', 'cycle_max',
                                                         'cycle_min'],
                 direction: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(δe, θ) arrays of one kind of point in one direction, rad (for plots and tests)."""
    pts = [p for p in analysis.points if p.kind == kind and p.direction == direction]
    return (np.array([p.delta_e for p in pts]), np.array([p.theta for p in pts]))


# ---- phase plane -----------------------------------------------------------------------------


@dataclass(frozen=True)
class PhasePortrait:
    """Time spent over the (θ, q) plane at one tailplane deflection (the paper's Fig. 3).

    Attributes:
        delta_e: Requested deflection, rad.
        half_width: Samples within ± this of it were used, rad.
        histogram: Sample counts, shape (n_theta, n_q).
        extent: (θ_min, θ_max, q_min, q_max), rad and rad/s.
        duration: Time covered, s.
        t: Times of the samples used, s (the time history, Fig. 4).
        theta: θ of the samples used, rad.
        q: q of the samples used, rad/s.
    """

    delta_e: float
    half_width: float
    histogram: NDArray[np.float64]
    extent: tuple[float, float, float, float]
    duration: float
    t: NDArray[np.float64]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]


def phase_portrait(cols: SweepColumns, delta_e: float, half_width: float = 0.125 * _DEG,
                   n_bins: int = 150) -> PhasePortrait:
    """Phase-plane density of the samples whose measured δe is within half_width of delta_e.

    Args:
        cols: RigSample columns (a dwell record, or a sweep: then the bin's samples).
        delta_e: Deflection, rad.
        half_width: Tolerance on the measured δe, rad.
        n_bins: Histogram cells per axis.

    Returns:
        The portrait.

    Raises:
        InputError: No sample at that deflection (the message gives the recorded range).
    """
    de = np.asarray(cols.delta_e, float)
    sel = np.abs(de - delta_e) <= half_width
    sel &= (np.asarray(cols.status).astype(np.int64) & _BAD_STATUS) == 0
    if np.count_nonzero(sel) < 50:
        raise InputError(
            f'no samples within ±{math.degrees(half_width):g} deg of δe = '
            f'{math.degrees(delta_e):g} deg (recorded δe spans {math.degrees(de.min()):.2f} to '
            f'{math.degrees(de.max()):.2f} deg)')
    t = np.asarray(cols.stamp, float)[sel]
    th = np.asarray(cols.theta, float)[sel]
    q = np.asarray(cols.q, float)[sel]
    pad_t = 0.05 * max(np.ptp(th), 1.0 * _DEG)
    pad_q = 0.05 * max(np.ptp(q), 5.0 * _DEG)
    ext = (float(th.min() - pad_t), float(th.max() + pad_t), float(q.min() - pad_q),
           float(q.max() + pad_q))
    h, _, _ = np.histogram2d(th, q, bins=n_bins, range=[ext[:2], ext[2:]])
    dt = float(np.median(np.diff(np.asarray(cols.stamp, float))))
    return PhasePortrait(float(delta_e), float(half_width), h, ext, t.size * dt, t, th, q)
