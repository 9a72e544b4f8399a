"""Phase portraits: the time a record spends over the (θ, q) plane at one tailplane deflection
(the paper's Fig. 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.sweep.options import BAD_STATUS, SweepColumns
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'PhasePortrait',
    'phase_portrait',
]

_DEG = math.pi / 180.0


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
    sel &= (np.asarray(cols.status).astype(np.int64) & BAD_STATUS) == 0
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
