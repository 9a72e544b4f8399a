"""Per-sample features of a sweep record and per-bin statistics: the sweep direction, the
band-passed oscillation and its envelope, the bin summaries and their classification.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from scipy.fft import next_fast_len
from scipy.ndimage import median_filter
from scipy.signal import butter, hilbert, sosfiltfilt

from psr_ros.core.sweep.options import SweepAnalysisOptions
from psr_ros.core.sweep.results import FIXED_POINT, BinSummary, BinTrace

if TYPE_CHECKING:
    from _typeshed import DataclassInstance
    from numpy.typing import NDArray

__all__ = [
    'oscillation_features',
    'summarize_bin',
    'sweep_direction',
]

_DataclassT = TypeVar('_DataclassT', bound='DataclassInstance')

_TRACE_RATE = 10.0  # Hz: decimated envelope trace kept per bin for locating jumps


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
    return [replaced(b, kind='cycle' if c > 0.5 else FIXED_POINT) for b, c in zip(bins, smooth)]


def replaced(b: _DataclassT, **changes: Any) -> _DataclassT:
    return replace(b, **changes)
