"""The quasi-static criterion: the fastest sweep that keeps the rig on its attractors
(``max_quasi_static_rate``, the limit the sweep node enforces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'QuasiStaticLimit',
    'max_quasi_static_rate',
]

_DEG = math.pi / 180.0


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
