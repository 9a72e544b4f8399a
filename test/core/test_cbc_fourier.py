"""Fourier projection over whole periods and its noise-determined standard errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from psr_ros.core.cbc.fourier import FourierSeries, batch_mean, project, project_periods
from psr_ros.errors import AnalysisError


def test_projection_recovers_the_harmonics_of_a_non_integer_sampled_signal() -> None:
    phase = 0.3 + 0.0713 * np.arange(2000)
    true = FourierSeries(0.2, (0.1 - 0.05j, 0.0, 0.01j))
    x = true.evaluate(phase)
    got = project(phase, x, 3)
    assert got.mean == pytest.approx(0.2, abs=1e-12)
    assert np.allclose(got.harmonics, true.harmonics, atol=1e-12)


def test_standard_errors_match_the_scatter_of_white_noise() -> None:
    rng = np.random.default_rng(4)
    phase = np.arange(100 * 64) * (2 * math.pi / 64)
    errors = []
    ses = []
    for _ in range(40):
        x = np.cos(phase) + 0.1 * rng.standard_normal(phase.size)
        est = project_periods(phase, x, 2)
        errors.append(est.series.harmonics[0].real - 1.0)
        ses.append(est.harmonic_stderr[0])
    assert np.std(errors) == pytest.approx(np.mean(ses), rel=0.35)


def test_less_than_a_period_is_an_error() -> None:
    with pytest.raises(AnalysisError, match='less than one whole period'):
        project(np.linspace(0, 3, 50), np.zeros(50), 1)


def test_batch_mean_error_reflects_correlation() -> None:
    rng = np.random.default_rng(1)
    white = rng.standard_normal(8000)
    slow = np.convolve(white, np.ones(200) / 200, mode='same')
    _, se_slow = batch_mean(slow)
    assert se_slow > 3 * slow.std() / math.sqrt(slow.size)
