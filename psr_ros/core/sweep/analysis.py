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
   between the two attractors (``_locate_jump``), not at a bin. Where the fixed point's wander
   grows towards a subcritical jump, the turbulence carried the state across early, and the
   Hopf is where that wander diverges (``precursor``). A continuous change between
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

``analyze_sweep`` (this module) runs all of it on RigSample columns
(``bag_columns.read_columns``). Steps 1-4 are in ``sweep.features``, steps 5-6 in
``sweep.events`` (``analyze_bins``); the settings are in ``sweep.options`` and the result types
in ``sweep.results``. ``OnlineOrbitDiagram`` (``sweep.online``) is the same per-bin computation
fed one sample at a time (the sweep node publishes its points as BifurcationPoint messages) and
ends in the same event analysis. ``max_quasi_static_rate`` (``sweep.quasi_static``) is the
sweep-rate limit the sweep node enforces; ``phase_portrait`` (``sweep.phase_plane``) the
phase-plane density at one deflection.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NoReturn

import numpy as np
from scipy.ndimage import uniform_filter1d

from psr_ros.core.progress import progress_bar
from psr_ros.core.sweep.events import analyze_bins
from psr_ros.core.sweep.features import (
    Features,
    oscillation_features,
    summarize_bin,
    sweep_direction,
)
from psr_ros.core.sweep.options import BAD_STATUS, SweepAnalysisOptions, SweepColumns
from psr_ros.core.sweep.results import BinSummary, StationarySamples, SweepAnalysis
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray
    from tqdm import tqdm
    from typing_extensions import TypeIs

__all__ = [
    'analyze_sweep',
    'sweep_records',
]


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
    good = (np.asarray(cols.status).astype(np.int64) & BAD_STATUS) == 0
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
