"""A supercritical Hopf onset from the stationary density of the envelope in each bin.

Near a Hopf point the pitch oscillation about the trim follows the Hopf normal form,
ż = (μ + iω) z − ℓ |z|² z plus the turbulence. With additive white noise σ on each
component of z the stationary density of the squared envelope R = |z|² is

    p(R) ∝ exp(a R − β R²),    a = μ / σ²,    β = ℓ / (2 σ²),

on both sides of the onset: an exponential where the fixed point is stable (a < 0, mean −1/a,
the damped oscillator's linear response) and a Gaussian bump at R = a / 2β past it (the
square-root law). The slope of the log density at R = 0 is a, whose sign changes exactly at
the Hopf point, whatever the saturation. The analysis takes a = κ u, linear in the distance
u = side (δe − δe_H) (positive on the cycle side), as the growth rate μ is near a generic Hopf
point, and β constant. The band-passed envelope also carries a floor c on the fixed-point side
(sensor noise, the off-resonance response to the gusts), so there the mean is c + 1/(κ |u|)
and a = κ u / (1 + c κ |u|).

``fit_density_onset`` fits (δe_H, κ, β, c) to every sample of every bin at once by maximum
likelihood. The samples of a bin are correlated (the envelope relaxes over seconds), so the
likelihood is a composite one: its estimate is consistent, but its curvature does not give
the error. The sweep analysis takes that from a moving-block bootstrap of the bins
(``sweep.events``). Unlike the mean squared envelope's shapes (``onset_fit``), the density
separates the cycle's bump from the fixed point's wander bin by bin, so the onset does not
depend on how the noise rounds the mean: on the Hawk twin and on the Stuart–Landau plant of
``docs/test_plants.md`` it locates the onsets within 0.1 deg on average, where the shapes'
midpoint is 0.12-0.67 deg off (``bench/eval_sweep_accuracy.py``).

The premise is a fixed point that slows down as the Hopf point approaches. The alternative,
``constant_damping=True``, keeps the fixed point's damping up to the onset, as the
tanh-envelope plant does (its model prescribes the envelope's rate): there the fixed side's
exponential has one mean c at every δe (a = −1/c), and the cycle side is as above. Both have
four parameters, so their likelihoods compare directly. On 12 records per plant at the
paper's rate and twice it, the slowing fixed point wins by 85-960 (log-likelihood, composite)
on the Hawk twin and the Stuart-Landau plant (one Hawk record at twice the rate: −45), and
loses by 70-480 at the tanh-envelope plant's small-cycle onset. The analysis takes the
density's onset only where it wins. At that plant's large-cycle onset it wins on about half
the records, and there the onset lands up to 1 deg late, where the cycles rise above the
wander (``bench/eval_sweep_accuracy.py``; the README states the calibration).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import minimize

from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'DensityOnsetFit',
    'EnvelopeSamples',
    'fit_density_onset',
]

_DEG = math.pi / 180.0
_GRID = 1500  # quadrature points of the normalising integral over R
_LOG_BOUND = 10.0  # |log κ|, |log β| bounds (internal units: deg, deg²)
_LOG_FLOOR = (-12.0, 3.0)  # bounds of log c (deg²)
_STARTS = ((0.0, math.log(0.3)), (0.0, math.log(3.0)),  # (log κ, log β)
           (math.log(10.0), math.log(0.3)), (math.log(10.0), math.log(3.0)))
_FLOOR_STARTS = (math.log(0.02), math.log(0.2))  # log c: sensor floor, a stable trim's wander


@dataclass(frozen=True)
class EnvelopeSamples:
    """The squared-envelope samples of the bins one fit uses, reduced to what it needs.

    Attributes:
        delta_e: Bin centres, rad.
        count: Samples per bin.
        sum_r: Σ R per bin, deg².
        sum_r2: Σ R² per bin, deg⁴.
        r_max: Largest R of any bin, deg² (sets the quadrature range).
    """

    delta_e: NDArray[np.float64]
    count: NDArray[np.float64]
    sum_r: NDArray[np.float64]
    sum_r2: NDArray[np.float64]
    r_max: float

    @classmethod
    def from_envelopes(cls, delta_e: Sequence[float],
                       envelopes: Sequence[NDArray[np.float64]]) -> EnvelopeSamples:
        """From each bin's centre (rad) and envelope samples (rad).

        Raises:
            InputError: For fewer than 4 bins, a bin without samples or mismatched lengths.
        """
        if len(delta_e) != len(envelopes) or len(envelopes) < 4:
            raise InputError('fit_density_onset needs at least 4 bins, each with its envelope '
                             'samples')
        squares = [(np.asarray(e, float) / _DEG) ** 2 for e in envelopes]
        if any(s.size == 0 or not np.all(np.isfinite(s)) for s in squares):
            raise InputError('fit_density_onset needs finite envelope samples in every bin')
        return cls(np.asarray(delta_e, float),
                   np.array([s.size for s in squares], float),
                   np.array([s.sum() for s in squares]),
                   np.array([(s * s).sum() for s in squares]),
                   max(float(s.max()) for s in squares))

    def subset(self, rows: NDArray[np.int64]) -> EnvelopeSamples:
        """The bins at ``rows`` (repeats allowed: a bootstrap resample)."""
        return EnvelopeSamples(self.delta_e[rows], self.count[rows], self.sum_r[rows],
                               self.sum_r2[rows], self.r_max)


@dataclass(frozen=True)
class DensityOnsetFit:
    """The normal form's envelope density fitted to the bins around an onset.

    Attributes:
        delta_e: The onset δe_H, rad.
        slope: κ, the log density's slope at R = 0 per rad of u, 1/(rad² rad).
        saturation: β, 1/rad⁴.
        floor: c, rad².
        side: +1 if the cycles lie above the onset, −1 below.
        cost: Negative log-likelihood per sample (R in deg²).
        n_bins: Bins fitted.
        n_samples: Samples fitted.
        delta_e_range: (low, high) of the bins fitted, rad.
        constant_damping: Fitted with the fixed point's damping constant up to the onset.
        at_bound: Whether δe_H ended at the end of its allowed range (not located).
        evidence: Log-likelihood (composite) by which this fit beats the constant-damping
            one on the same samples, nan until compared (a screening number).
    """

    delta_e: float
    slope: float
    saturation: float
    floor: float
    side: int
    cost: float
    n_bins: int
    n_samples: int
    delta_e_range: tuple[float, float]
    constant_damping: bool = False
    at_bound: bool = False
    evidence: float = math.nan

    def mean_square(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted mean squared envelope E[R] at δe, rad² (for figures)."""
        x = np.atleast_1d(np.asarray(delta_e, float))
        u = self.side * (x - self.delta_e) / _DEG
        k = self.slope * _DEG ** 3
        c = self.floor / _DEG ** 2
        beta = self.saturation * _DEG ** 4
        a, _ = _slope_at_zero(u, k, c, self.constant_damping)
        # R up to well past each bin's bump (peak + 8 widths) or 20 exponential means
        bump = np.maximum(a, 0.0) / (2.0 * beta) + 8.0 / math.sqrt(2.0 * beta)
        tail = 20.0 / np.maximum(-a, 1e-9)
        top = float(np.max(np.where(a < 0.0, np.minimum(tail, bump), bump)))
        grid = np.linspace(0.0, top + 1.0, _GRID)
        e = a[:, None] * grid[None, :] - beta * (grid * grid)[None, :]
        w = np.exp(e - e.max(axis=1, keepdims=True))
        mean: NDArray[np.float64] = (w * grid).sum(axis=1) / w.sum(axis=1) * _DEG ** 2
        return mean


def _slope_at_zero(u: NDArray[np.float64], k: float, c: float, constant_damping: bool,
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """a(u), the log density's slope at R = 0, and the fixed side's 1 + cκ|u| (internal units)."""
    den = 1.0 + c * k * np.maximum(-u, 0.0)
    if constant_damping:
        return np.where(u < 0.0, -1.0 / c, k * u), den
    return k * u / den, den


class _Likelihood:
    """The composite negative log-likelihood per sample and its gradient (internal units)."""

    def __init__(self, data: EnvelopeSamples, side: int, constant_damping: bool) -> None:
        self.data = data
        self.side = side
        self.constant_damping = constant_damping
        self.x = data.delta_e / _DEG
        self.grid = np.linspace(0.0, 3.0 * data.r_max + 1.0, _GRID)
        self.step = float(self.grid[1] - self.grid[0])
        # trapezoid rule: a fixed point's exponential density is largest at R = 0
        self.weights = np.ones(_GRID)
        self.weights[[0, -1]] = 0.5
        self.total = float(data.count.sum())

    def slope_at_zero(self, p: NDArray[np.float64],
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                                 NDArray[np.float64]]:
        """a per bin and its derivatives by δe_H, log κ and log c."""
        xh, log_k, _, log_c = p
        k, c = math.exp(log_k), math.exp(log_c)
        u = self.side * (self.x - xh)
        fixed = u < 0.0
        a, den = _slope_at_zero(u, k, c, self.constant_damping)
        if self.constant_damping:
            return (a, np.where(fixed, 0.0, -self.side * k), np.where(fixed, 0.0, a),
                    np.where(fixed, -a, 0.0))
        return (a, -self.side * np.where(fixed, k / den ** 2, k), np.where(fixed, a / den, a),
                np.where(fixed, -a * (den - 1.0) / den, 0.0))

    def __call__(self, p: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        beta = math.exp(p[2])
        a, da_dxh, da_dlog_k, da_dlog_c = self.slope_at_zero(p)
        g = self.grid
        e = a[:, None] * g[None, :] - beta * (g * g)[None, :]
        top = e.max(axis=1)
        w = np.exp(e - top[:, None]) * self.weights
        z = w.sum(axis=1)
        log_z = top + np.log(z * self.step)
        mean_r = (w * g).sum(axis=1) / z
        mean_r2 = (w * g * g).sum(axis=1) / z
        d = self.data
        ll = a * d.sum_r - beta * d.sum_r2 - d.count * log_z
        dll_da = d.sum_r - d.count * mean_r
        grad = np.array([np.dot(dll_da, da_dxh), np.dot(dll_da, da_dlog_k),
                         beta * float(np.sum(d.count * mean_r2 - d.sum_r2)),
                         np.dot(dll_da, da_dlog_c)])
        return -float(ll.sum()) / self.total, -grad / self.total


def fit_density_onset(data: EnvelopeSamples, side: int, start: float, reach: float,
                      constant_damping: bool = False,
                      warm: DensityOnsetFit | None = None) -> DensityOnsetFit:
    """Maximum-likelihood onset of the noisy normal form's envelope density.

    Args:
        data: The bins' squared-envelope samples (``EnvelopeSamples.from_envelopes``).
        side: +1 if the cycles lie above the onset, −1 below.
        start: First estimate of δe_H, rad; the onset is looked for within start ± reach.
        reach: rad.
        constant_damping: Fit the alternative whose fixed point keeps its damping up to the
            onset instead of slowing down.
        warm: A previous fit to start from alone (a bootstrap resample's refit), instead
            of the starts over κ, β and c.

    Returns:
        The fit (``at_bound`` if δe_H ends at start ± reach).

    Raises:
        InputError: For a side other than ±1 or a non-positive reach.
    """
    if side not in (-1, 1):
        raise InputError(f'fit_density_onset side must be +1 or -1, got {side!r}')
    if not reach > 0.0:
        raise InputError(f'fit_density_onset reach must be positive, got {reach!r} rad')
    nll = _Likelihood(data, side, constant_damping)
    x0, dx = start / _DEG, reach / _DEG
    bounds = [(x0 - dx, x0 + dx), (-_LOG_BOUND, _LOG_BOUND), (-_LOG_BOUND, _LOG_BOUND),
              _LOG_FLOOR]
    if warm is not None:
        first = [[warm.delta_e / _DEG, math.log(warm.slope * _DEG ** 3),
                  math.log(warm.saturation * _DEG ** 4),
                  math.log(max(warm.floor / _DEG ** 2, math.exp(_LOG_FLOOR[0])))]]
    else:
        first = [[x0, lk, lb, lc] for lk, lb in _STARTS for lc in _FLOOR_STARTS]
    best = None
    for p0 in first:
        p = np.clip(np.array(p0, float), [b[0] for b in bounds], [b[1] for b in bounds])
        r = minimize(nll, p, jac=True, method='L-BFGS-B', bounds=bounds)
        if best is None or r.fun < best.fun:
            best = r
    assert best is not None
    xh, log_k, log_b, log_c = (float(v) for v in best.x)
    at_bound = min(xh - bounds[0][0], bounds[0][1] - xh) < 1e-3
    return DensityOnsetFit(xh * _DEG, math.exp(log_k) / _DEG ** 3, math.exp(log_b) / _DEG ** 4,
                           math.exp(log_c) * _DEG ** 2, side, float(best.fun),
                           int(data.delta_e.size), int(data.count.sum()),
                           (float(data.delta_e.min()), float(data.delta_e.max())),
                           constant_damping, at_bound)
