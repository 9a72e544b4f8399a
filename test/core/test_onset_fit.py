"""The onset shapes, their profiled fit and the block bootstrap (psr_ros.core.sweep.onset_fit)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from psr_ros.core.sweep.onset_fit import (
    NORMAL_FORM,
    ROUNDED_RAMP,
    block_resamples,
    fit_curve,
    onset_shape,
)
from psr_ros.errors import InputError

DEG = math.pi / 180.0


@pytest.mark.parametrize('delta', [-2.0, -0.7, 0.0, 0.4, 1.5])
def test_normal_form_is_the_mean_of_the_noisy_normal_forms_stationary_density(
        delta: float) -> None:
    # p(u) ∝ exp((μ u − ℓ u²/2)/σ²) on u ≥ 0, with A² = μ/ℓ = g Δ and the blur w = σ/(g √ℓ)
    # in Δ units: integrate the density directly, in units g = 1, ℓ = 1.
    width = 0.6
    mu, sigma = delta, width

    def density(u: float) -> float:
        return math.exp((mu * u - 0.5 * u * u) / sigma ** 2)

    norm = quad(density, 0.0, 50.0)[0]
    mean = quad(lambda u: u * density(u), 0.0, 50.0)[0] / norm
    assert float(onset_shape(NORMAL_FORM, np.array(delta), width)) == pytest.approx(mean,
                                                                                    rel=1e-6)


@pytest.mark.parametrize('delta', [-1.5, 0.0, 0.9])
def test_rounded_ramp_is_the_ramp_averaged_over_a_gaussian_blur(delta: float) -> None:
    width = 0.8
    blurred = quad(lambda e: max(0.0, delta + width * e) * math.exp(-0.5 * e * e)
                   / math.sqrt(2.0 * math.pi), -12.0, 12.0, points=[-delta / width])[0]
    assert float(onset_shape(ROUNDED_RAMP, np.array(delta), width)) == pytest.approx(
        blurred, rel=1e-6, abs=1e-12)


def test_the_shapes_differ_in_their_fixed_point_tails() -> None:
    width = 0.5
    far = np.array([-3.0, -6.0])
    # The normal form's tail is the linear response of a damped oscillator, w²/|Δ| ...
    assert onset_shape(NORMAL_FORM, far, width) == pytest.approx(width ** 2 / np.abs(far),
                                                                rel=0.05)
    # ... the rounded ramp's vanishes like a Gaussian; both become the ramp on the cycle side.
    assert np.all(onset_shape(ROUNDED_RAMP, far, width) < 1e-6)
    for shape in (NORMAL_FORM, ROUNDED_RAMP):
        assert float(onset_shape(shape, np.array(5.0), width)) == pytest.approx(5.0, rel=1e-4)
    with pytest.raises(InputError, match='normal_form, rounded_ramp'):
        onset_shape('sigmoid', far, width)


@pytest.mark.parametrize('shape', [NORMAL_FORM, ROUNDED_RAMP])
def test_fit_curve_recovers_an_onset_of_its_shape(shape: str) -> None:
    x = np.arange(-11.0, -4.0, 0.25) * DEG
    onset, gain, width, floor = -7.53 * DEG, 0.3 * DEG, 0.55 * DEG, 0.05 * DEG ** 2
    y = floor + gain * onset_shape(shape, -(x - onset), width)
    curve = fit_curve(shape, x, y, -1, -7.0 * DEG, 1.5 * DEG)
    assert curve.delta_e / DEG == pytest.approx(-7.53, abs=0.011)
    assert curve.gain == pytest.approx(gain, rel=0.05)
    assert curve.floor == pytest.approx(floor, rel=0.25)  # trades with the tail of w
    # (the blur width is a grid value, 26 % apart)
    assert curve.mean_square(x) == pytest.approx(y, abs=0.02 * float(y.max()))


def test_fit_curve_keeps_the_floor_physical() -> None:
    x = np.arange(-11.0, -4.0, 0.25) * DEG
    y = 0.3 * DEG * np.maximum(0.0, -(x + 7.5 * DEG))  # no floor at all, a sharp ramp
    curve = fit_curve(ROUNDED_RAMP, x, y, -1, -7.5 * DEG, 1.0 * DEG)
    assert curve.floor >= 0.0
    assert curve.delta_e / DEG == pytest.approx(-7.5, abs=0.05)
    with pytest.raises(InputError, match='at least 3 bins'):
        fit_curve(ROUNDED_RAMP, x[:2], y[:2], -1, -7.5 * DEG, 1.0 * DEG)


def test_block_resamples_stay_in_their_stratum_in_consecutive_blocks() -> None:
    strata = np.array([-1] * 7 + [1] * 5)
    rows = block_resamples(strata, 500, 2, np.random.default_rng(1))
    assert rows.shape == (500, 12)
    assert np.all(strata[rows] == strata[None, :])  # each stratum keeps its size
    down = rows[:, :7]
    # Blocks of two consecutive bins (the last block cut to fit).
    assert np.all(down[:, 1:6:2] == down[:, 0:6:2] + 1)
    # Every bin is drawn, some more than once.
    assert set(np.unique(rows)) == set(range(12))
    assert any(len(set(r)) < 12 for r in rows)
