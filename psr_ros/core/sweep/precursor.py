"""The fixed point's wander ahead of a subcritical Hopf, and the Hopf it diverges at.

Ahead of a Hopf point the trim's damping vanishes linearly, σ = m·x with x the distance to
the Hopf in δe, and the turbulence drives it as a damped oscillator: its mean squared
envelope grows as the linear response,

    E[A²](δe) = c + K / x,    x = side · (δe_H − δe) > 0,

over a floor c (sensor noise, the off-resonance response). At a subcritical Hopf the same
turbulence carries the state over the shrinking unstable cycle before δe_H, so the jump a
sweep sees comes early (by 0.45-0.6 deg on the Stuart-Landau plant of
``docs/test_plants.md``; ``bench/eval_early_escape.py`` explains it as a Kramers escape),
while the wander's growth still points at δe_H. ``fit_precursor`` locates the divergence.

The fit is a gamma quasi-likelihood, since a bin's E[A²] averages a few independent
stretches of the wander and so has a relative error: for each δe_H on a grid, (c, K) ≥ 0 by
iteratively reweighted least squares with weights 1/μ², the residuals measured relative to
μ. (Weights 1/y from the data instead, in a diagnostic fit of the precursor alone on the 30
records per plant of ``bench/eval_sweep_accuracy.py``: the Hawk twin's Hopf at twice the
paper's rate +0.22 instead of +0.15 deg late, the Stuart-Landau plant's at the paper's rate
+0.01 instead of −0.08.) A rig whose fixed point does not slow down (the
tanh-envelope plant) shows no divergence; ``PrecursorFit.significance``, the F statistic of
K/x against a constant, tells the two apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'GRID_STEP',
    'PrecursorFit',
    'fit_precursor',
]

_DEG = math.pi / 180.0
GRID_STEP = 0.01 * _DEG  # default step of the δe_H grid, rad; its quantisation floors an error
_REWEIGHTS = 3  # IRLS passes after the first, whose weights come from the data
_NEAREST = 0.05 * _DEG  # a candidate δe_H at least this far past the nearest bin


@dataclass(frozen=True)
class PrecursorFit:
    """E[A²] = floor + gain / (side · (hopf − δe)) fitted to the fixed point's bins.

    Attributes:
        hopf: δe_H, rad.
        floor: c, rad².
        gain: K, rad³ (the noise intensity over the damping slope).
        side: +1 if the Hopf lies above the bins, −1 below.
        significance: F statistic of the divergence against E[A²] constant at the bins' mean
            (one degree of freedom; a screening number, not a calibrated test).
        at_edge: Whether δe_H is the first or last valid point of the grid (not located).
        n: Bins fitted.
        delta_e_range: Lowest and highest bin fitted, rad.
    """

    hopf: float
    floor: float
    gain: float
    side: int
    significance: float
    at_edge: bool
    n: int
    delta_e_range: tuple[float, float]

    def mean_square(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted E[A²] on the bins' side of the Hopf, rad²."""
        x = self.side * (self.hopf - np.asarray(delta_e, float))
        return self.floor + self.gain / x


def _profile(x: NDArray[np.float64], y: NDArray[np.float64], side: int,
             grid: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Relative residual cost, floor and gain for every δe_H of the grid (inf if invalid)."""
    dist = side * (grid[:, None] - x[None, :])
    f = np.where(dist > 0.0, 1.0 / np.maximum(dist, 1e-12), 0.0)
    w = np.broadcast_to(1.0 / (y * y), dist.shape)
    tiny = 1e-9 * float(y.max())
    for it in range(_REWEIGHTS + 1):
        s0, s1, s11 = w.sum(1), (w * f).sum(1), (w * f * f).sum(1)
        sy, s1y = (w * y).sum(1), (w * f * y).sum(1)
        det = s0 * s11 - s1 * s1
        with np.errstate(divide='ignore', invalid='ignore'):
            gain = (s0 * s1y - s1 * sy) / det
            floor = (sy - gain * s1) / s0
            # c ≥ 0 and K ≥ 0: where one would be negative, fit the other alone.
            neg_floor = floor < 0.0
            gain = np.where(neg_floor, s1y / s11, gain)
            floor = np.where(neg_floor, 0.0, floor)
            neg_gain = gain < 0.0
            floor = np.where(neg_gain, sy / s0, floor)
            gain = np.where(neg_gain, 0.0, gain)
        mu = np.maximum(np.nan_to_num(floor[:, None] + gain[:, None] * f), tiny)
        if it < _REWEIGHTS:
            w = 1.0 / (mu * mu)
    cost = (((y - mu) / mu) ** 2).sum(1)
    valid = np.isfinite(cost) & (dist.min(1) >= _NEAREST)
    return np.where(valid, cost, np.inf), floor, gain


def fit_precursor(delta_e: NDArray[np.float64], mean_square: NDArray[np.float64], side: int,
                  low: float, high: float, step: float = GRID_STEP) -> PrecursorFit | None:
    """Locate where the fixed point's wander diverges: δe_H on a grid over [low, high].

    Args:
        delta_e: Fixed-point bins' centres, rad (all on one side of the Hopf).
        mean_square: Their mean squared envelope, rad² (> 0).
        side: +1 if the Hopf lies above the bins (an increasing sweep reaches it), −1 below.
        low: Lowest δe_H of the grid, rad.
        high: Highest δe_H of the grid, rad.
        step: Grid step, rad.

    Returns:
        The fit, or None if no δe_H of the grid lies past every bin.

    Raises:
        InputError: For fewer than 4 bins, a non-positive mean square or high ≤ low.
    """
    x = np.asarray(delta_e, float)
    y = np.asarray(mean_square, float)
    if x.size < 4 or x.shape != y.shape:
        raise InputError('fit_precursor needs at least 4 bins, with one mean square each')
    if not np.all(y > 0.0):
        raise InputError('fit_precursor needs positive mean squares (rad²)')
    if not high > low:
        raise InputError(f'fit_precursor grid must have high > low, got {low!r}, {high!r}')
    grid = np.arange(low, high + 0.5 * step, step)
    cost, floor, gain = _profile(x, y, side, grid)
    if not np.isfinite(cost).any():
        return None
    i = int(np.argmin(cost))
    mean = float(y.mean())
    constant = float((((y - mean) / mean) ** 2).sum())
    dof = max(1, x.size - 3)
    significance = (constant - float(cost[i])) / max(float(cost[i]) / dof, 1e-300)
    finite = np.flatnonzero(np.isfinite(cost))
    at_edge = i in (int(finite[0]), int(finite[-1]))
    return PrecursorFit(float(grid[i]), float(floor[i]), float(gain[i]), side, significance,
                        at_edge, int(x.size), (float(x.min()), float(x.max())))
