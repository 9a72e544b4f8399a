"""What a sweep analysis reads and how it is set: the record columns (``SweepColumns``), the
status bits that make a sample unusable, and the analysis settings (``SweepAnalysisOptions``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'SweepAnalysisOptions',
    'SweepColumns',
]

_DEG = math.pi / 180.0

# RigSample status bits that make a sample unusable: stop hit, e-stop, watchdog, stale link.
BAD_STATUS = 2 | 4 | 8 | 16 | 32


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
        onset_window: Reach of an onset's first estimate (the noisy normal form, or a line
            through A²) on the cycle side of where the class changed, rad; transitions closer
            than this are one onset, and onsets of the two directions closer than this are
            one Hopf point.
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
