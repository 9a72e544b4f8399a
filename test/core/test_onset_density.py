"""The envelope density's onset (psr_ros.core.sweep.onset_density), against oracles that share
no code with it: the Hopf normal form and a constant-rate switch, integrated as stochastic
differential equations, and samples drawn from the density by inverting its distribution."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from psr_ros.core.sweep.onset_density import EnvelopeSamples, fit_density_onset
from psr_ros.errors import InputError

DEG = math.pi / 180.0
HOPF = -9.5  # deg
CENTRES = np.arange(-3.0, 1.01, 0.25)  # u = side (δe − δe_H), deg: 3 deg fixed side, 1 cycle


def _stationary_envelopes(growth: Callable[[np.ndarray, np.ndarray], np.ndarray],
                          u: np.ndarray, seed: int, duration: float = 400.0,
                          noise: float = 0.15) -> list[np.ndarray]:
    """Envelope samples (deg, 10 Hz) of ż = g(|z|², u) z + noise, one chain per bin.

    Euler-Maruyama in the complex amplitude (deg), additive isotropic noise ``noise``
    deg/√s per component, 100 s of burn-in.
    """
    rng = np.random.default_rng(seed)
    dt, every = 0.05, 2
    z = np.zeros(u.size, complex) + 0.1
    out = []
    steps_burn = int(100.0 / dt)
    for n in range(steps_burn + int(duration / dt)):
        r = (z * z.conjugate()).real
        kick = rng.standard_normal(u.size) + 1j * rng.standard_normal(u.size)
        z = z + growth(r, u) * z * dt + noise * math.sqrt(dt) * kick
        if n >= steps_burn and n % every == 0:
            out.append(np.abs(z))
    samples = np.array(out)
    return [samples[:, i] for i in range(u.size)]


def _normal_form(r: np.ndarray, u: np.ndarray) -> np.ndarray:
    # μ = 0.4 1/s per deg of u, cycles A² = 0.49 u deg² (the Stuart-Landau test plant's).
    mu = 0.4 * u
    return mu - (0.4 / 0.49) * r


def _constant_rate_switch(r: np.ndarray, u: np.ndarray) -> np.ndarray:
    # The fixed point keeps a 0.5 1/s damping up to the onset, and is as unstable past it:
    # no slowing down, as the tanh-envelope model prescribes its envelope rate.
    radius = 0.49 * np.maximum(u, 0.25)
    return np.where(u <= 0.0, -0.5, 0.5 * (1.0 - r / radius))


def _data(side: int, growth: Callable[[np.ndarray, np.ndarray], np.ndarray],
          seed: int) -> EnvelopeSamples:
    # Two sweep directions: two independent chains per bin.
    u = np.concatenate([CENTRES, CENTRES])
    envelopes = _stationary_envelopes(growth, u, seed)
    delta_e = (HOPF + side * u) * DEG
    return EnvelopeSamples.from_envelopes(list(delta_e), [e * DEG for e in envelopes])


@pytest.mark.parametrize('side', [-1, 1])
def test_the_onset_of_a_noisy_normal_form_is_its_hopf_point(side: int) -> None:
    data = _data(side, _normal_form, seed=11 if side < 0 else 12)
    start = (HOPF - side * 0.6) * DEG  # a first estimate 0.6 deg on the fixed-point side
    fit = fit_density_onset(data, side, start, 1.5 * DEG)
    assert not fit.at_bound
    assert abs(fit.delta_e / DEG - HOPF) < 0.1
    # a = μ/σ² per deg of u, σ = 0.15 deg/√s the noise per component (a stable trim's R is
    # exponential with mean σ²/|μ|).
    assert fit.slope * DEG ** 3 == pytest.approx(0.4 / 0.15 ** 2, rel=0.2)
    # Its fixed point slows down: more likely than one that keeps its damping.
    constant = fit_density_onset(data, side, fit.delta_e, 1.5 * DEG, constant_damping=True)
    assert constant.cost > fit.cost


def test_a_fixed_point_that_keeps_its_damping_is_told_apart() -> None:
    data = _data(-1, _constant_rate_switch, seed=13)
    slowing = fit_density_onset(data, -1, HOPF * DEG, 1.5 * DEG)
    constant = fit_density_onset(data, -1, HOPF * DEG, 1.5 * DEG, constant_damping=True)
    assert constant.cost < slowing.cost
    assert constant.constant_damping and not slowing.constant_damping
    # The switch's own model finds its onset; the normal form's lands late, on the cycles.
    assert abs(constant.delta_e / DEG - HOPF) < 0.15
    assert slowing.delta_e / DEG < constant.delta_e / DEG


def _draw(a: float, beta: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """n samples of R (deg²) from p(R) ∝ exp(a R − β R²) by inverting its distribution."""
    top = max(a, 0.0) / (2.0 * beta) + 10.0 / math.sqrt(2.0 * beta)  # exp(-50) beyond
    grid = np.linspace(0.0, top, 20001)
    cdf = np.cumsum(np.exp(a * grid - beta * grid ** 2 - max(0.0, a * a / (4.0 * beta))))
    cdf /= cdf[-1]
    return np.interp(rng.uniform(size=n), cdf, grid)


def test_independent_draws_from_the_density_give_back_its_parameters() -> None:
    rng = np.random.default_rng(5)
    kappa, beta = 3.0, 2.5  # 1/deg² per deg, 1/deg⁴
    u = np.concatenate([CENTRES, CENTRES])
    r = [_draw(kappa * v, beta, 2000, rng) for v in u]
    data = EnvelopeSamples.from_envelopes(list((HOPF - u) * DEG),
                                          [np.sqrt(x) * DEG for x in r])
    fit = fit_density_onset(data, -1, (HOPF + 0.5) * DEG, 1.5 * DEG)
    assert fit.delta_e / DEG == pytest.approx(HOPF, abs=0.03)
    assert fit.slope * DEG ** 3 == pytest.approx(kappa, rel=0.1)
    assert fit.saturation * DEG ** 4 == pytest.approx(beta, rel=0.1)
    assert fit.floor < 0.01 * DEG ** 2
    # Its mean squared envelope is the bins' mean of R.
    means = np.array([x.mean() for x in r])
    model = fit.mean_square((HOPF - u) * DEG) / DEG ** 2
    assert np.allclose(model, means, rtol=0.15)


def test_a_bad_request_names_what_to_fix() -> None:
    envelopes = [np.full(20, 0.01)] * 6
    data = EnvelopeSamples.from_envelopes([0.0, 0.01, 0.02, 0.03, 0.04, 0.05], envelopes)
    with pytest.raises(InputError, match='side'):
        fit_density_onset(data, 0, 0.02, 0.01)
    with pytest.raises(InputError, match='reach'):
        fit_density_onset(data, 1, 0.02, 0.0)
    with pytest.raises(InputError, match='at least 4 bins'):
        EnvelopeSamples.from_envelopes([0.0, 0.01], envelopes[:2])
    with pytest.raises(InputError, match='finite envelope samples'):
        EnvelopeSamples.from_envelopes([0.0, 0.01, 0.02, 0.03],
                                       envelopes[:3] + [np.array([math.nan])])
