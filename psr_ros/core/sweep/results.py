"""The results of a sweep analysis: orbit points, bin summaries, onset fits, located
bifurcations with their uncertainties, hysteresis bands, and ``SweepAnalysis`` with its JSON.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from psr_ros.core.sweep.onset_density import DensityOnsetFit
from psr_ros.core.sweep.onset_fit import ROUNDED_RAMP, OnsetCurve, onset_shape
from psr_ros.core.sweep.options import SweepAnalysisOptions
from psr_ros.core.sweep.precursor import PrecursorFit

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'BifurcationEvent',
    'BinSummary',
    'HysteresisBand',
    'LocationUncertainty',
    'OrbitPoint',
    'SweepAnalysis',
]

_DEG = math.pi / 180.0

FIXED_POINT = 'fixed_point'
CYCLE_MAX = 'cycle_max'
CYCLE_MIN = 'cycle_min'

_Z95 = 1.959963984540054  # two-sided 95 % normal quantile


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
        density: The envelope density's fit (``onset_density``), which locates the onset
            where the fixed point slows down critically; None where it was not used.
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
    density: DensityOnsetFit | None = None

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

    Supercritical Hopf where the fixed point slows down critically
    (``method='density+bootstrap+model'``, ``onset_density``): the statistical error is the
    standard deviation of the envelope density's onset over a moving-block bootstrap of the
    bins it was fitted to, refitted on each resample; the model error is half the range of
    its onsets on a shorter and a longer window on either side. Elsewhere
    (``method='bootstrap+model'``): the statistical error is the standard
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
    this rule is conservative where the noise is weak. A subcritical Hopf located where the
    fixed point's wander diverges (``method='precursor+bootstrap'``, ``precursor``): the
    standard deviation of the divergence over a moving-block bootstrap of the fixed-point
    bins, the fit repeated on each resample. Folds of the fixed-point branch
    (``method='bins'``): uniform over the two bins around it.

    ``bench/eval_sweep_accuracy.py`` measures the calibration of both (z-scores, coverage)
    over emulated records of every test plant; the README carries the table.

    Attributes:
        standard_error: √(statistical² + model²), rad (nan if it could not be estimated).
        ci95: δe ∓ 1.96 standard errors, rad.
        statistical: Statistical part, rad.
        model: Model part, rad (0 for jumps).
        method: ``density+bootstrap+model``, ``bootstrap+model``, ``precursor+bootstrap``,
            ``bins+transit`` or ``bins``.
        replicates: Bootstrap resamples that located the point (0 for the bin rules).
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
        jump: Where the state jumped between attractors (a subcritical Hopf or a cyclic
            fold), rad, else nan. A cyclic fold is located there; a subcritical Hopf beyond
            it where the fixed point's wander shows where it diverges (``precursor``), since
            the turbulence carries the state across early.
        precursor: That divergence's fit where it located the subcritical Hopf, else None.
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
    jump: float = math.nan
    precursor: PrecursorFit | None = None

    @property
    def jumped_at(self) -> float:
        """Where the state left its attractor: the jump, or the location if there was none."""
        return self.jump if math.isfinite(self.jump) else self.delta_e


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
                 **({'jump_delta_e_deg': deg(e.jump)} if math.isfinite(e.jump) else {}),
                 **error(e),
                 **({'onset_gain_deg2_per_deg': round(e.fit.gain / _DEG, 5),
                     'onset_standard_error_deg': error(e)['standard_error_deg'],
                     'onset_normal_form_deg': deg(e.fit.alternative.delta_e)
                     if e.fit.alternative is not None else None,
                     'onset_rounded_ramp_deg': deg(e.fit.delta_e),
                     'onset_density_deg': deg(e.fit.density.delta_e)
                     if e.fit.density is not None else None,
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


def _rounded_ramp(u: NDArray[np.float64], width: float) -> NDArray[np.float64]:
    """E[max(0, u + width·ε)] for ε ~ N(0, 1): the ramp max(0, u) rounded over ``width``."""
    return onset_shape(ROUNDED_RAMP, u, width)


def sweep_points(analysis: SweepAnalysis, kind: Literal['fixed_point', 'cycle_max',
                                                         'cycle_min'],
                 direction: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(δe, θ) arrays of one kind of point in one direction, rad (for plots and tests)."""
    pts = [p for p in analysis.points if p.kind == kind and p.direction == direction]
    return (np.array([p.delta_e for p in pts]), np.array([p.theta for p in pts]))
