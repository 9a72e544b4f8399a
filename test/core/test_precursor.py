"""Tests of the subcritical Hopf's precursor: where the fixed point's wander diverges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psr_ros.core.sweep.precursor import fit_precursor
from psr_ros.errors import InputError

DEG = math.pi / 180.0


def _wander(hopf_deg: float, side: int, floor: float, gain: float, shape: float,
            seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Bins 0.25-8 deg before a Hopf: E[A²] = c + K/x with gamma-distributed bin means.

    A bin's mean squared envelope averages a few independent stretches of the wander, so its
    relative error is 1/√shape (written out here, not taken from the analysis).
    """
    rng = np.random.default_rng(seed)
    x_deg = np.arange(0.5, 8.01, 0.25)
    delta_e = (hopf_deg - side * x_deg) * DEG
    mean = floor + gain / (x_deg * DEG)
    return delta_e, mean * rng.gamma(shape, 1.0 / shape, x_deg.size)


@pytest.mark.parametrize('side', [1, -1])
def test_the_divergence_of_a_noisy_wander_is_found_where_it_is(side: int) -> None:
    hopf = -19.5
    found = []
    for seed in range(20):
        x, y = _wander(hopf, side, 0.01 * DEG ** 2, 0.3 * DEG ** 3, 20.0, seed)
        jump = (hopf - side * 0.5) * DEG
        low, high = sorted((jump - side * 0.5 * DEG, jump + side * 3.0 * DEG))
        fit = fit_precursor(x, y, side, low, high)
        assert fit is not None and not fit.at_edge and fit.significance > 20.0
        found.append(fit.hopf / DEG - hopf)
    assert abs(float(np.mean(found))) < 0.05
    assert float(np.std(found)) < 0.2


def _ornstein_uhlenbeck_bins(hopf_deg: float, side: int, seed: int,
                             ) -> tuple[np.ndarray, np.ndarray]:
    """Mean |z|² of bins of a noisy linear oscillator whose damping vanishes at the Hopf.

    An oracle that shares nothing with the fit or the emulator plants: each bin (36 s, as a
    0.25-deg bin at the paper's sweep rate) simulates dz = −σ z dt + √(2D) dW exactly (its
    AR(1) discretisation), σ = s (δe_H − δe) side, plus a white sensor floor, so that
    E|z|² = c + D/σ follows from the Fokker-Planck equation, not from the law under test.
    """
    rng = np.random.default_rng(seed)
    x_deg = np.arange(0.5, 8.01, 0.25)
    sigma = 1.0 * x_deg                     # 1/s: 1 1/s per deg of δe
    intensity, floor = 0.04 * DEG ** 2, 0.01 * DEG ** 2   # D (rad²/s) and c (rad²)
    dt, steps = 0.01, 3600
    decay = np.exp(-sigma * dt)
    kick = np.sqrt(intensity / sigma * (1.0 - decay ** 2) / 2.0)   # per real component
    z = np.sqrt(intensity / sigma / 2.0) * (rng.standard_normal(x_deg.size)
                                            + 1j * rng.standard_normal(x_deg.size))
    total = np.zeros(x_deg.size)
    for _ in range(steps):
        z = decay * z + kick * (rng.standard_normal(x_deg.size)
                                + 1j * rng.standard_normal(x_deg.size))
        sensed = z + math.sqrt(floor / 2.0) * (rng.standard_normal(x_deg.size)
                                               + 1j * rng.standard_normal(x_deg.size))
        total += np.abs(sensed) ** 2
    return (hopf_deg - side * x_deg) * DEG, total / steps


@pytest.mark.parametrize('side', [1, -1])
def test_the_hopf_of_a_simulated_linear_wander_is_found(side: int) -> None:
    hopf = -12.0
    found = []
    for seed in range(16):
        x, y = _ornstein_uhlenbeck_bins(hopf, side, seed)
        jump = (hopf - side * 0.5) * DEG
        low, high = sorted((jump - side * 0.5 * DEG, jump + side * 3.0 * DEG))
        fit = fit_precursor(x, y, side, low, high)
        assert fit is not None and not fit.at_edge and fit.significance > 20.0
        found.append(fit.hopf / DEG - hopf)
    # Unbiased: the mean is within 0.01 deg of the truth, its own standard error 0.04 deg
    # (spread 0.15 deg over the 16 records).
    assert abs(float(np.mean(found))) < 0.1, np.round(found, 3)
    assert float(np.std(found)) < 0.25, np.round(found, 3)


def test_a_wander_that_does_not_grow_is_not_significant() -> None:
    rng = np.random.default_rng(3)
    x = np.arange(-27.0, -19.74, 0.25) * DEG
    fs = []
    for _ in range(20):
        y = 0.07 * DEG ** 2 * rng.gamma(20.0, 1.0 / 20.0, x.size)
        fit = fit_precursor(x, y, 1, -20.0 * DEG, -16.5 * DEG)
        assert fit is not None
        fs.append(fit.significance)
    assert max(fs) < 20.0


def test_the_fitted_curve_is_the_law() -> None:
    x, y = _wander(-10.0, -1, 0.02 * DEG ** 2, 0.2 * DEG ** 3, 1e9, 0)
    fit = fit_precursor(x, y, -1, -13.0 * DEG, -9.5 * DEG)
    assert fit is not None
    assert fit.hopf == pytest.approx(-10.0 * DEG, abs=0.011 * DEG)
    np.testing.assert_allclose(fit.mean_square(x), y, rtol=0.02)


def test_bad_input_names_what_is_wrong() -> None:
    x, y = _wander(-19.5, 1, 0.0, 0.3 * DEG ** 3, 20.0, 0)
    with pytest.raises(InputError, match='at least 4 bins'):
        fit_precursor(x[:3], y[:3], 1, -20.0 * DEG, -17.0 * DEG)
    with pytest.raises(InputError, match='positive mean squares'):
        fit_precursor(x, -y, 1, -20.0 * DEG, -17.0 * DEG)
    with pytest.raises(InputError, match='high > low'):
        fit_precursor(x, y, 1, -17.0 * DEG, -20.0 * DEG)
    # No candidate past every bin: nothing to locate.
    assert fit_precursor(x, y, 1, -40.0 * DEG, -30.0 * DEG) is None
