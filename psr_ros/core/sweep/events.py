"""Bifurcations and hysteresis from classified bins: jumps, folds, square-root-law onsets with
their errors, and ``analyze_bins``, the back end of both the offline and the online analysis.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.optimize import least_squares
from scipy.special import ndtr

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.sweep.features import _TRACE_RATE, classify, replaced
from psr_ros.core.sweep.onset_density import (
    DensityOnsetFit,
    EnvelopeSamples,
    fit_density_onset,
)
from psr_ros.core.sweep.onset_fit import NORMAL_FORM, OnsetCurve, block_resamples, fit_curve
from psr_ros.core.sweep.options import SweepAnalysisOptions
from psr_ros.core.sweep.precursor import GRID_STEP, PrecursorFit, fit_precursor
from psr_ros.core.sweep.results import (
    FIXED_POINT,
    BifurcationEvent,
    BinSummary,
    BinTrace,
    HysteresisBand,
    LocationUncertainty,
    OnsetFit,
    StationarySamples,
    SweepAnalysis,
    _rounded_ramp,
)
from psr_ros.errors import AnalysisError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'analyze_bins',
]

_DEG = math.pi / 180.0

# Onset fit: the floor comes from fixed-point bins this far from the onset (rad), where the
# turbulence-driven wander no longer grows; re-centring stops after _ONSET_ITERATIONS and
# never moves the onset further than _ONSET_MAX_SHIFT from the first estimate (rad).
_FLOOR_BAND = (1.75 * _DEG, 3.5 * _DEG)
_ONSET_ITERATIONS = 4
_ONSET_MAX_SHIFT = 1.0 * _DEG
_ONSET_FALLBACK_START = 0.5 * _DEG  # behind the transition, when the line finds no start

_MODEL_WINDOWS = (0.75, 1.25)  # cycle-side windows (× the option) of an onset's model error

# Envelope-density onset (onset_density): its window (fixed side, cycle side; rad), the
# variants whose spread is its model error, and how far it may move from the shapes'
# midpoint. On the Hawk twin the onsets lie within 0.03 deg on average with a 0.75-deg cycle
# side, 0.08-0.13 deg off with 1 or 0.5 deg (30 records at 1x, bench/eval_sweep_accuracy.py);
# on the Stuart-Landau plant within 0.04 deg with any of them.
_DENSITY_WINDOW = (3.0 * _DEG, 0.75 * _DEG)
_DENSITY_VARIANTS = ((3.0 * _DEG, 0.5 * _DEG), (3.0 * _DEG, 1.0 * _DEG),
                     (2.5 * _DEG, 0.75 * _DEG), (3.5 * _DEG, 0.75 * _DEG))
_DENSITY_REACH = 1.5 * _DEG
_DENSITY_MAX_SHIFT = 3.0 * _DEG
_DENSITY_ITERATIONS = 6
_DENSITY_MIN_BINS = 3  # on each side of the onset
_DENSITY_MIN_SAMPLES = 10  # envelope samples per bin (1 s of its trace)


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


def _normal_form_start(bins: Sequence[BinSummary], x_t: float, side: int,
                       opts: SweepAnalysisOptions, lo: float, hi: float) -> float | None:
    """First estimate of an onset first seen at x_t: the noisy normal form over the look-back.

    Where the fixed point slows down critically, as a Hopf normal form's does, the wander the
    turbulence drives has a long tail on the fixed-point side (E[A²] − floor ∝ 1/|Δ|) which
    keeps the envelope above the line's threshold well before the onset, so that the line of
    ``_onset_data`` starts in the tail and its zero lands 1-2 deg on the fixed-point side
    (the Stuart-Landau plant of ``docs/test_plants.md``). The noisy normal form
    (``onset_fit``), fitted to every bin from twice the look-back behind x_t to
    ``onset_window`` past it, follows that tail. Its onset is looked for within the
    look-back, and kept only if it lies at least a blur width w (and a bin) behind the
    transition: the noisy normal form's envelope becomes steady enough for a cycle bin only
    that far past its onset. An onset closer to the transition had no tail
    behind it; the cycle branch left the square-root law inside the window and pulled the
    fit to where it steepens (the Hawk twin's large cycle stays small for 2.5 deg and then
    grows fast, the tanh-envelope plant's bends at the table's row 2 deg past its onset).
    Measured on 30 records per plant at 1x and 2x (``bench/eval_sweep_accuracy.py``): the
    Stuart-Landau plant's onset lies 1.0-3.8 w behind its transition, the large onsets of the
    Hawk twin and of the tanh-envelope plant at most 0.8 w.

    Returns:
        The fit's onset, rad, or None if there are fewer than 6 bins or it lies closer to the
        transition than that or within a bin of the look-back's far end.
    """
    back = _onset_lookback(opts)
    xs = np.array([b.delta_e for b in bins])
    ys = np.array([b.amplitude_rms for b in bins]) ** 2
    u = side * (xs - x_t)
    sel = (xs >= lo) & (xs <= hi) & (u >= -2.0 * back) & (u <= opts.onset_window)
    if np.count_nonzero(sel) < 6:
        return None
    curve = fit_curve(NORMAL_FORM, xs[sel], ys[sel], side, x_t - side * 0.5 * back, 0.5 * back)
    behind = side * (x_t - curve.delta_e)
    if not max(opts.bin_width, curve.width) <= behind <= back - opts.bin_width:
        return None
    return curve.delta_e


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
        jacobian = np.asarray(best.jac, dtype=float)
        cov = np.linalg.inv(jacobian.T @ jacobian) * (2.0 * best.cost / dof)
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
        fit = replaced(new, delta_e=clipped)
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
    # The onset lies behind where the cycles became visible, as far back as the look-back
    # reaches. The first estimate is the noisy normal form's over that region or, where it
    # finds none, the line through A²; a line through flickering bins can extrapolate far
    # outside the region, and then the fit starts midway instead. Where neither finds a
    # branch, or its start leads to no located onset, the fit starts half a degree behind the
    # transition (the small cycles of a turbulent record are often visible only from there);
    # an onset the first estimate did not point to must then be located twice as tightly, so
    # that a class flicker far from any onset (a fast sweep's lagging transient) does not
    # become one.
    back = _onset_lookback(opts)
    first = _normal_form_start(bins, x_t, side, opts, lo, hi)
    if first is None:
        first = _onset_data(bins, x_t, side, opts, lo, hi)
    starts = []
    if first is not None:
        starts.append((first if -back <= side * (first - x_t) <= opts.bin_width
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
            fit = replaced(fit, joint=True)
            searches[id(fit)] = _OnsetSearch(0.5 * (si.x_t + sj.x_t), si.side,
                                             max(si.lo, sj.lo), min(si.hi, sj.hi), guess,
                                             tuple(both))
            for k in (i, j):
                e = out[k]
                th = _trim_at(bins_by_dir[e.direction], fit.delta_e)
                out[k] = replaced(e, delta_e=fit.delta_e, theta=th, fit=fit, fit_single=e.fit)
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


def _density_data(bins: Sequence[BinSummary], centre: float, side: int, lo: float, hi: float,
                  window: tuple[float, float],
                  ) -> tuple[EnvelopeSamples, NDArray[np.int64]] | None:
    """The envelope samples of the bins within ``window`` of ``centre``, and each one's sweep
    direction (in the bins' order), or None if too few lie on either side."""
    fixed, cycle = window
    chosen = [b for b in bins if lo <= b.delta_e <= hi
              and b.trace.envelope.size >= _DENSITY_MIN_SAMPLES
              and -fixed <= side * (b.delta_e - centre) <= cycle]
    u = np.array([side * (b.delta_e - centre) for b in chosen])
    if np.count_nonzero(u < 0.0) < _DENSITY_MIN_BINS or \
            np.count_nonzero(u > 0.0) < _DENSITY_MIN_BINS:
        return None
    return (EnvelopeSamples.from_envelopes([b.delta_e for b in chosen],
                                           [b.trace.envelope for b in chosen]),
            np.array([b.direction for b in chosen], np.int64))


def _density_fit(bins: Sequence[BinSummary], start: float, side: int, lo: float, hi: float,
                 window: tuple[float, float],
                 ) -> tuple[DensityOnsetFit, EnvelopeSamples, NDArray[np.int64]] | None:
    """The envelope density's onset, its window re-centred on it until still.

    Each fit looks within ``_DENSITY_REACH`` of the window's centre, so the window can walk
    from a first estimate far on the fixed-point side (the shapes' midpoint is up to 1.8 deg
    early on the Stuart-Landau plant at twice the paper's rate), up to ``_DENSITY_MAX_SHIFT``.

    Returns:
        The fit, the samples it used and their sweep directions, or None if a window holds
        too few bins on either side, the onset walks further than ``_DENSITY_MAX_SHIFT``
        or it still lies at the edge of its reach after ``_DENSITY_ITERATIONS`` fits.
    """
    centre = start
    found = None
    for _ in range(_DENSITY_ITERATIONS):
        chosen = _density_data(bins, centre, side, lo, hi, window)
        if chosen is None:
            return None
        samples, directions = chosen
        fit = fit_density_onset(samples, side, centre, _DENSITY_REACH)
        moved = abs(fit.delta_e - centre)
        centre = fit.delta_e
        if abs(centre - start) > _DENSITY_MAX_SHIFT:
            return None
        found = None if fit.at_bound else (fit, samples, directions)
        if found is not None and moved < 0.05 * _DEG:
            break
    return found


def _density_onset(bins: Sequence[BinSummary], start: float, side: int, lo: float,
                   hi: float, opts: SweepAnalysisOptions,
                   ) -> tuple[DensityOnsetFit, LocationUncertainty] | None:
    """The onset where the envelope density's growth rate crosses zero, with its error.

    The statistical error is a moving-block bootstrap of the fitted bins (each sweep
    direction a stratum), the fit refitted on each resample from the full fit; the model
    error is half the range of the onsets on the ``_DENSITY_VARIANTS`` windows.

    Returns:
        The fit and its error, or None where it finds no onset or the samples are more
        likely under a fixed point that keeps its damping up to the onset
        (``fit_density_onset(constant_damping=True)``).
    """
    found = _density_fit(bins, start, side, lo, hi, _DENSITY_WINDOW)
    if found is None:
        return None
    fit, data, strata = found
    constant = fit_density_onset(data, side, fit.delta_e, _DENSITY_REACH,
                                 constant_damping=True)
    evidence = (constant.cost - fit.cost) * fit.n_samples
    if not evidence > 0.0:
        return None
    fit = replaced(fit, evidence=evidence)
    variants = [fit.delta_e]
    for window in _DENSITY_VARIANTS:
        again = _density_fit(bins, fit.delta_e, side, lo, hi, window)
        if again is not None:
            variants.append(again[0].delta_e)
    model = 0.5 * (max(variants) - min(variants))
    statistical = math.nan
    located: list[float] = []
    if opts.onset_bootstrap:
        rng = np.random.default_rng(opts.bootstrap_seed)
        for row in block_resamples(strata, opts.onset_bootstrap, opts.bootstrap_block, rng):
            again_fit = fit_density_onset(data.subset(row), side, fit.delta_e, _DENSITY_REACH,
                                          warm=fit)
            if not again_fit.at_bound:
                located.append(again_fit.delta_e)
        if len(located) >= max(2, opts.onset_bootstrap // 2):
            statistical = float(np.std(located, ddof=1))
    return fit, LocationUncertainty.combine(fit.delta_e, statistical, model,
                                            'density+bootstrap+model', len(located))


def _onset_error(fit: OnsetFit, search: _OnsetSearch, opts: SweepAnalysisOptions,
                 ) -> tuple[float, LocationUncertainty, OnsetCurve | None,
                            DensityOnsetFit | None]:
    """The reported onset, its error (``LocationUncertainty``), the normal-form shape's fit
    and the envelope density's fit (None where it was not used).

    Where the fixed point slows down critically the onset is the envelope density's
    (``_density_onset``), fitted from the shapes' midpoint. Elsewhere it is the midpoint of
    the rounded ramp's and the normal form's (``onset_fit`` explains why both). The model
    error is then half the range of the onsets both shapes give on cycle-side windows of
    0.75, 1 and 1.25 times ``onset_cycle_window``: how far the cycle branch keeps to the
    square-root law is a property of the rig that one record does not settle. The bootstrap
    repeats both default fits on each resample.
    """
    bins = sorted((b for b in search.bins if search.lo <= b.delta_e <= search.hi),
                  key=lambda b: (b.direction, b.direction * b.delta_e))
    alternative = _normal_form_onset(bins, fit, opts)
    onset = fit.delta_e if alternative is None else 0.5 * (fit.delta_e + alternative.delta_e)
    density = _density_onset(bins, onset, fit.side, search.lo, search.hi, opts)
    if density is not None:
        return density[0].delta_e, density[1], alternative, density[0]
    if alternative is None:
        return fit.delta_e, LocationUncertainty.combine(fit.delta_e, math.nan, math.nan,
                                                        'bootstrap+model'), None, None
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
                                              found), alternative, None


def _with_errors(events: list[BifurcationEvent], searches: dict[int, _OnsetSearch],
                 opts: SweepAnalysisOptions) -> list[BifurcationEvent]:
    """Locate every fitted onset (``_onset_error``) with its error (a joint fit once)."""
    done: dict[int, tuple[OnsetFit, float, float, LocationUncertainty, int]] = {}
    out = []
    for e in events:
        if e.fit is None or id(e.fit) not in searches:
            out.append(e)
            continue
        if id(e.fit) not in done:
            search = searches[id(e.fit)]
            onset, err, alternative, density = _onset_error(e.fit, search, opts)
            u = e.fit.side * (np.array([b.delta_e for b in search.bins]) - onset)
            near = [b.records for b, v in zip(search.bins, u)
                    if -opts.onset_fixed_window <= v <= opts.onset_cycle_window]
            done[id(e.fit)] = (replaced(e.fit, alternative=alternative, density=density), onset,
                               _trim_at(search.bins, onset), err, max(near or [1]))
        fit, onset, theta, err, records = done[id(e.fit)]
        out.append(replaced(e, delta_e=onset, theta=theta, fit=fit, error=err,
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


# Subcritical Hopf from the fixed point's wander (``precursor``): the bins from this far
# behind the jump up to a bin before it; the Hopf looked for from _PRECURSOR_GRID[0] behind
# the jump to _PRECURSOR_GRID[1] past it (rad); the divergence must carry an F statistic of
# at least _PRECURSOR_MIN_F against a constant wander. On the records of
# bench/eval_sweep_accuracy.py (30 per plant at 1x and 2x) it is 31-1750 where the fixed
# point slows down (the Hawk twin, the Stuart-Landau plant), at most 15 where it does not
# (the tanh-envelope plant, whose jump is its Hopf).
_PRECURSOR_REACH = 8.0 * _DEG
_PRECURSOR_GRID = (0.5 * _DEG, 3.0 * _DEG)
_PRECURSOR_MIN_F = 20.0
_PRECURSOR_MIN_LOCATED = 0.9  # share of the bootstrap resamples that must locate the Hopf


def _reaches(trace: BinTrace, level: float) -> bool:
    """Whether a bin's envelope, averaged over 1 s, reaches ``level`` (rad)."""
    if trace.envelope.size == 0:
        return False
    width = max(1, int(round(_TRACE_RATE)))
    return bool(np.any(uniform_filter1d(trace.envelope, size=width, mode='nearest') >= level))


def _precursor_hopf(bins: Sequence[BinSummary], k: int, jump: float, midway: float,
                    direction: int, floor_index: int, opts: SweepAnalysisOptions,
                    ) -> tuple[float, float, LocationUncertainty, PrecursorFit | None] | None:
    """A subcritical Hopf where the wander of the fixed point left at bins[k] diverges.

    The turbulence carries the state over the shrinking unstable cycle before the Hopf, so
    the jump is early where the fixed point slows down critically; its wander still points
    at the Hopf (``precursor``). Fitted to this direction's fixed-point bins from
    ``_PRECURSOR_REACH`` behind the jump (not before bins[floor_index], past the previous
    jump) up to a bin before it, leaving out any bin whose envelope (1-s average) reached
    ``midway`` between the attractors: pooled records escape at different δe, so their
    merged bins before the pooled jump may hold some records' cycles. The statistical error
    is the moving-block bootstrap of those bins, the fit repeated on each resample; without
    a bootstrap (``onset_bootstrap`` below 2) the gate cannot be checked and the jump stays.
    The trim θ at the Hopf is extrapolated along the last 2 deg of fixed-point bins.

    Returns:
        The Hopf, the trim there, its error and the fit, or None where the wander shows no
        divergence (too few bins, an F statistic below ``_PRECURSOR_MIN_F``, the Hopf at an
        end of its grid, or located by fewer than ``_PRECURSOR_MIN_LOCATED`` of the
        resamples).
    """
    chosen = [b for b in bins[floor_index:k + 1] if b.kind == FIXED_POINT
              and -_PRECURSOR_REACH <= direction * (b.delta_e - jump) <= -opts.bin_width
              and not _reaches(b.trace, midway)]
    if len(chosen) < 6 or opts.onset_bootstrap < 2:
        return None
    xs = np.array([b.delta_e for b in chosen])
    ys = np.array([b.amplitude_rms for b in chosen]) ** 2
    if not np.all(ys > 0.0):
        return None
    near, far = _PRECURSOR_GRID
    low, high = (jump - near, jump + far) if direction > 0 else (jump - far, jump + near)
    fit = fit_precursor(xs, ys, direction, low, high)
    if fit is None or fit.at_edge or fit.significance < _PRECURSOR_MIN_F:
        return None
    rng = np.random.default_rng(opts.bootstrap_seed)
    rows = block_resamples(np.zeros(xs.size, np.int64), opts.onset_bootstrap,
                           opts.bootstrap_block, rng)
    located = [f.hopf for f in (fit_precursor(xs[r], ys[r], direction, low, high)
                                for r in rows)
               if f is not None and not f.at_edge]
    # Resamples that put the Hopf at an end of the grid would be cut off the spread.
    if len(located) < max(2, math.ceil(_PRECURSOR_MIN_LOCATED * opts.onset_bootstrap)):
        return None
    statistical = math.hypot(float(np.std(located, ddof=1)), GRID_STEP / math.sqrt(12.0))
    near_jump = direction * (xs - xs[-1]) >= -2.0 * _DEG
    thetas = np.array([b.theta_centre for b in chosen])[near_jump]
    theta = (float(np.polyval(np.polyfit(xs[near_jump], thetas, 1), fit.hopf))
             if np.count_nonzero(near_jump) >= 2 else float(thetas[-1]))
    return fit.hopf, theta, LocationUncertainty.combine(
        fit.hopf, statistical, 0.0, 'precursor+bootstrap', len(located)), fit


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
        located: tuple[float, float, LocationUncertainty, PrecursorFit | None] = (
            x, _trim_at(bins, x), LocationUncertainty.combine(x, spread, 0.0, 'bins+transit'),
            None)
        if typ == BifurcationKind.HOPF_SUBCRITICAL:
            floor_index = max((j + 3 for j in jumps if j < k), default=0)
            located = _precursor_hopf(bins, k, x, 0.5 * (a_old + a_new), direction,
                                      floor_index, opts) or located
        where, theta, error, precursor = located
        events.append(BifurcationEvent(typ, where, theta, direction,
                                       a_old, a_new,
                                       side if typ == BifurcationKind.HOPF_SUBCRITICAL else '',
                                       t=t_j, error=error, n_records=records, jump=x,
                                       precursor=precursor))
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
    stops = [e.jumped_at for e in events]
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
    jumps = [e.jumped_at for e in events if BifurcationKind(e.type).is_jump]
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

    def avg(name: str, power: int = 1) -> float:
        v = np.array([getattr(b, name) for b in group], dtype=float) ** power
        ok = np.isfinite(v)
        return float(np.sum(v[ok] * w[ok]) / np.sum(w[ok])) if ok.any() else math.nan

    first = min(group, key=lambda b: b.t_start)
    trace = BinTrace(*(np.concatenate([getattr(b.trace, f) for b in group])
                       for f in ('t', 'delta_e', 'envelope', 'centre')))
    return BinSummary(
        first.direction, first.index, avg('delta_e'), sum(b.n for b in group),
        sum(b.duration for b in group), first.t_start, avg('theta_centre'), avg('theta_fixed'),
        avg('stationary_fraction'), avg('amplitude'),
        math.sqrt(avg('amplitude_rms', 2)), avg('steadiness'), avg('amplitude_periodic'),
        avg('omega'), avg('theta_max'),
        avg('theta_min'), '', trace, sum(b.records for b in group))
