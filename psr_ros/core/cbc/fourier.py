"""Fourier projection over whole periods of a known phase, with noise-determined errors.

Control-based continuation measures a periodic response by its Fourier coefficients over whole
periods of the reference phase (Barton & Sieber, "Systematic experimental exploration of
bifurcations with noninvasive control"; Renson, Barton & Neild, "Experimental tracking of
limit-point bifurcations and backbone curves using control-based continuation"). The phase is
the controller's own (integrated ω), so it is exact; the projection is a least-squares fit of
``x(φ) = a₀ + Re Σ_k c_k e^{ikφ}`` over the samples of the whole periods, and its standard
errors come from the scatter of the same fit made period by period (batch means), which is
what the tunnel turbulence and the sensor noise leave in each coefficient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.errors import AnalysisError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

__all__ = ['FourierSeries', 'HarmonicEstimate', 'batch_mean', 'project', 'project_periods']

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FourierSeries:
    """``x(φ) = mean + Re Σ_{k=1..n} harmonics[k-1] e^{ikφ}`` (so c_k = a_k − i b_k).

    Attributes:
        mean: a₀, in the unit of x.
        harmonics: c_1 .. c_n, complex, in the unit of x.
    """

    mean: float
    harmonics: tuple[complex, ...]

    @property
    def order(self) -> int:
        return len(self.harmonics)

    @property
    def amplitude(self) -> float:
        """|c_1|: the first-harmonic amplitude."""
        return abs(self.harmonics[0]) if self.harmonics else 0.0

    def evaluate(self, phase: ArrayLike) -> NDArray[np.float64]:
        """x at the phases φ (rad), vectorised."""
        ph = np.asarray(phase, float)
        k = np.arange(1, self.order + 1)
        c = np.asarray(self.harmonics, complex)
        values: NDArray[np.float64] = \
            self.mean + np.real(np.exp(1j * np.multiply.outer(ph, k)) @ c)
        return values

    def with_harmonic(self, k: int, value: complex) -> FourierSeries:
        """The same series with c_k replaced (k >= 1)."""
        h = list(self.harmonics)
        h[k - 1] = complex(value)
        return FourierSeries(self.mean, tuple(h))


@dataclass(frozen=True)
class HarmonicEstimate:
    """A projection and its standard errors.

    Attributes:
        series: The coefficients over all whole periods.
        mean_stderr: Standard error of a₀.
        harmonic_stderr: Standard error of each |c_k| direction (the larger of the real and
            imaginary parts' standard errors), per harmonic.
        periods: Whole periods used.
    """

    series: FourierSeries
    mean_stderr: float
    harmonic_stderr: tuple[float, ...]
    periods: int


def _design(phase: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    k = np.arange(1, order + 1)
    arg = np.multiply.outer(phase, k)
    return np.hstack([np.ones((phase.size, 1)), np.cos(arg), np.sin(arg)])


def _fit(phase: NDArray[np.float64], x: NDArray[np.float64], order: int,
         ) -> NDArray[np.float64]:
    coef = np.linalg.lstsq(_design(phase, order), x, rcond=None)[0]
    return coef.astype(np.float64, copy=False)


def _series(coef: NDArray[np.float64], order: int) -> FourierSeries:
    a, b = coef[1:order + 1], coef[order + 1:]
    return FourierSeries(float(coef[0]), tuple(complex(ai, -bi) for ai, bi in zip(a, b)))


def _whole(phase: NDArray[np.float64]) -> int:
    return int(math.floor((phase[-1] - phase[0]) / _TWO_PI + 1e-9))


def project(phase: ArrayLike, x: ArrayLike, order: int) -> FourierSeries:
    """Fourier coefficients of x over the whole periods of φ from its first sample.

    Args:
        phase: Reference phase at each sample, rad, increasing.
        x: Samples.
        order: Highest harmonic.

    Returns:
        The series.

    Raises:
        AnalysisError: Less than one whole period.
    """
    ph = np.asarray(phase, float)
    xa = np.asarray(x, float)
    n = _whole(ph)
    if n < 1:
        raise AnalysisError('Fourier projection: the record spans less than one whole period')
    keep = ph < ph[0] + n * _TWO_PI
    return _series(_fit(ph[keep], xa[keep], order), order)


def project_periods(phase: ArrayLike, x: ArrayLike, order: int) -> HarmonicEstimate:
    """Fourier coefficients over whole periods with standard errors from the per-period scatter.

    Args:
        phase: Reference phase, rad, increasing.
        x: Samples.
        order: Highest harmonic.

    Returns:
        The estimate; with a single period the standard errors are inf.

    Raises:
        AnalysisError: Less than one whole period.
    """
    ph = np.asarray(phase, float)
    xa = np.asarray(x, float)
    n = _whole(ph)
    if n < 1:
        raise AnalysisError('Fourier projection: the record spans less than one whole period')
    cycle = np.floor((ph - ph[0]) / _TWO_PI + 1e-12).astype(int)
    keep = cycle < n
    coef_all = _fit(ph[keep], xa[keep], order)
    if n == 1:
        inf = (math.inf,) * order
        return HarmonicEstimate(_series(coef_all, order), math.inf, inf, 1)
    per = np.array([_fit(ph[cycle == i], xa[cycle == i], order) for i in range(n)])
    se = per.std(axis=0, ddof=1) / math.sqrt(n)
    harm = tuple(float(max(se[1 + k], se[1 + order + k])) for k in range(order))
    return HarmonicEstimate(_series(coef_all, order), float(se[0]), harm, n)


def batch_mean(x: ArrayLike, batches: int = 8) -> tuple[float, float]:
    """Mean of a record and its standard error from the means of ``batches`` equal blocks.

    Batch means carry the record's own correlation (the turbulence is low-pass) into the error,
    which the plain σ/√n would not.
    """
    xa = np.asarray(x, float)
    m = xa.size // batches
    if m < 1:
        return float(np.mean(xa)), math.inf
    blocks = xa[:m * batches].reshape(batches, m).mean(axis=1)
    return float(np.mean(xa)), float(blocks.std(ddof=1) / math.sqrt(batches))
