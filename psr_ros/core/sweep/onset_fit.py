"""Shapes of a noisy supercritical Hopf onset, and the block bootstrap of binned sweep data.

The rig's turbulence keeps the pitch oscillating about the fixed point, and that wander grows
as the fixed point's damping vanishes at a Hopf point. Near the onset the bins' mean squared
envelope E[A²](δe) is therefore the cycle's square-root law A² = g max(0, Δ) (Δ = ±(δe − δe_H),
positive on the cycle side) blurred by the noise, on top of a floor c (sensor noise and the
off-resonance response to the gusts). How the blur looks depends on the rig's structure beyond
the normal form; two shapes bracket what the test plants show (``docs/test_plants.md``,
``bench/eval_sweep_accuracy.py``):

- ``rounded_ramp``: the ramp averaged over a Gaussian blur of its argument,
  ``E[A²] = c + g E[max(0, Δ + w ε)]``, its excess symmetric about the onset. The Hawk plant's
  large cycle looks like this: its damping law leaves the normal form within the noise's reach
  (its cycle-side decay rate is 1.2 times the fixed point's 1 deg either side of the onset,
  not the normal form's 2).
- ``normal_form``: the stationary density of the Hopf normal form with additive noise,
  p(A²) ∝ exp((μ A² − ℓ A⁴/2)/σ²), whose mean is a truncated Gaussian's:
  ``E[A²] = c + g (Δ + w λ(Δ/w))``, λ(z) = φ(z)/Φ(z). Its fixed-point side falls off as the
  linear response of a damped oscillator, g w²/|Δ|, and its cycle side approaches the ramp
  exponentially. It is exact for a normal-form plant, and there it locates the small cycles'
  onsets of every test plant within 0.05 deg, where the rounded ramp is 0.1-0.2 deg off.

No single record tells the two apart (their fit costs differ by a few per cent), so the sweep
analysis reports the difference of their onsets as a model error (``sweep.events``). Where the
fixed point slows down critically the analysis locates the onset from the envelope's
stationary density instead (``onset_density``), which does not depend on how the noise rounds
the mean; the shapes' midpoint is then its first estimate.

``fit_curve`` fits one shape by profiling: for each onset on a grid and each blur width on a
logarithmic grid the floor and gain follow by linear least squares (floor ≥ 0, gain ≥ 0), so
there are no starting values or local minima. ``block_resamples`` draws the moving-block
bootstrap over the bins of each sweep direction with which the analysis measures the
statistical error of a fit, by repeating it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import log_ndtr, ndtr

from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'NORMAL_FORM',
    'ONSET_SHAPES',
    'ROUNDED_RAMP',
    'OnsetCurve',
    'block_resamples',
    'fit_curve',
    'onset_shape',
]

NORMAL_FORM = 'normal_form'
ROUNDED_RAMP = 'rounded_ramp'
ONSET_SHAPES = (NORMAL_FORM, ROUNDED_RAMP)

_DEG = math.pi / 180.0
_SQRT_2PI = math.sqrt(2.0 * math.pi)
_WIDTHS = np.geomspace(0.1, 1.25, 12) * _DEG  # the blur widths w tried by fit_curve


def onset_shape(shape: str, delta: NDArray[np.float64], width: float | NDArray[np.float64],
                ) -> NDArray[np.float64]:
    """The shape S(Δ; w) of E[A²] = c + g S (rad, for g in rad²/rad); Δ > 0 on the cycle side.

    Raises:
        InputError: For a shape not in ``ONSET_SHAPES``.
    """
    z = delta / width
    if shape == NORMAL_FORM:
        # Δ + w φ(z)/Φ(z), with the Mills ratio in logs so that it stays finite far out.
        normal_form: NDArray[np.float64] = \
            delta + width * np.exp(-0.5 * z * z - log_ndtr(z)) / _SQRT_2PI
        return normal_form
    if shape == ROUNDED_RAMP:
        ramp: NDArray[np.float64] = delta * ndtr(z) + width * np.exp(-0.5 * z * z) / _SQRT_2PI
        return ramp
    raise InputError(f'onset shape must be one of {", ".join(ONSET_SHAPES)}, got {shape!r}')


@dataclass(frozen=True)
class OnsetCurve:
    """One shape fitted to binned data: E[A²] = floor + gain · S(side (δe − delta_e); width).

    Attributes:
        shape: ``normal_form`` or ``rounded_ramp``.
        delta_e: The shape's onset, rad.
        gain: g, rad²/rad (the square-root law's A² per rad past the onset).
        width: w, rad.
        floor: c, rad².
        side: +1 if the cycles lie above the onset, −1 below.
        rms: Residual, rad².
    """

    shape: str
    delta_e: float
    gain: float
    width: float
    floor: float
    side: int
    rms: float

    def mean_square(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted mean squared envelope, rad²."""
        d = self.side * (np.asarray(delta_e, float) - self.delta_e)
        return self.floor + self.gain * onset_shape(self.shape, d, self.width)


def fit_curve(shape: str, delta_e: NDArray[np.float64], mean_square: NDArray[np.float64],
              side: int, centre: float, reach: float, step: float = 0.01 * _DEG,
              ) -> OnsetCurve:
    """Least-squares fit of one shape with its onset within ``reach`` of ``centre``.

    Args:
        shape: One of ``ONSET_SHAPES``.
        delta_e: Bin centres, rad.
        mean_square: The bins' mean squared envelope, rad².
        side: +1 if the cycles lie above the onset, −1 below.
        centre: Middle of the onset grid, rad.
        reach: Half-width of the onset grid, rad.
        step: Onset grid step, rad.

    Returns:
        The best (onset, width) of the grid with its floor and gain.

    Raises:
        InputError: For an unknown shape or fewer than 3 bins.
    """
    x = np.asarray(delta_e, float)
    y = np.asarray(mean_square, float)
    if x.size < 3 or x.shape != y.shape:
        raise InputError('fit_curve needs at least 3 bins, with one mean square each')
    onsets = centre + np.arange(-reach, reach + 0.5 * step, step)
    s = onset_shape(shape, side * (x[None, None, :] - onsets[:, None, None]),
                    _WIDTHS[None, :, None])                       # (onset, width, bin)
    n = float(x.size)
    s_mean = s.mean(axis=2)
    y_mean = float(y.mean())
    s_c = s - s_mean[..., None]
    gain = np.maximum((s_c * (y - y_mean)).sum(axis=2)
                      / np.maximum((s_c * s_c).sum(axis=2), 1e-300), 0.0)
    floor = y_mean - gain * s_mean
    # A floor below zero is unphysical: refit the gain through the origin there.
    through_zero = floor < 0.0
    gain = np.where(through_zero,
                    np.maximum((s * y).sum(axis=2) / np.maximum((s * s).sum(axis=2), 1e-300),
                               0.0), gain)
    floor = np.where(through_zero, 0.0, floor)
    sse = ((y - floor[..., None] - gain[..., None] * s) ** 2).sum(axis=2)
    i, j = np.unravel_index(int(np.argmin(sse)), sse.shape)
    return OnsetCurve(shape, float(onsets[i]), float(gain[i, j]), float(_WIDTHS[j]),
                      float(floor[i, j]), side, math.sqrt(float(sse[i, j]) / n))


def block_resamples(strata: NDArray[np.int64], replicates: int, block: int,
                    rng: np.random.Generator) -> NDArray[np.int64]:
    """Moving-block bootstrap: bin indices of each replicate, drawn within each stratum.

    Args:
        strata: Stratum (sweep direction) per bin; a stratum's bins in sweep order.
        replicates: Number of resamples.
        block: Consecutive bins per block (neighbouring bins share slow amplitude beats).
        rng: Random generator.

    Returns:
        (replicates, n) indices into the bins; each stratum keeps its size.
    """
    strata = np.asarray(strata)
    parts = []
    for label in np.unique(strata):
        idx = np.flatnonzero(strata == label)
        n = idx.size
        length = min(block, n)
        blocks = int(math.ceil(n / length))
        starts = rng.integers(0, n - length + 1, size=(replicates, blocks))
        picks = (starts[:, :, None] + np.arange(length)[None, None, :]).reshape(replicates, -1)
        parts.append(idx[picks[:, :n]])
    return np.concatenate(parts, axis=1)
