"""The orbit diagram built one sample at a time (``OnlineOrbitDiagram``, the sweep node's
view), summarised per bin like the offline analysis.
"""

from __future__ import annotations

import math

import numpy as np

from psr_ros.core.sweep.analysis import _sample_rate
from psr_ros.core.sweep.events import analyze_bins
from psr_ros.core.sweep.features import (
    Features,
    _raw_kind,
    oscillation_features,
    replaced,
    summarize_bin,
)
from psr_ros.core.sweep.options import SweepAnalysisOptions
from psr_ros.core.sweep.results import FIXED_POINT, BinSummary, OrbitPoint, SweepAnalysis

__all__ = [
    'OnlineOrbitDiagram',
]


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
        s = replaced(s, kind=kind)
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
