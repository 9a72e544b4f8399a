"""Accuracy, error bars and plumbing of the two-tier output-error identification."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.derivatives.campaigns import (
    identify_campaign,
    impulse_amplitude,
    sensitivity_analysis,
)
from psr_ros.core.derivatives.delay_search import identify, model_from_config, whiteness
from psr_ros.core.derivatives.records import IdentificationError, RigRecord, load_record
from psr_ros.core.derivatives.results import (
    PARAMETER_NAMES,
    IdentificationOptions,
    IdentificationResult,
    parse_fix,
)
from psr_ros.core.emulation.excitation import impulse_record, impulse_signal, write_record_bag
from psr_ros.core.rig.config import load_rig_config

RIG = Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'm2370_2dof.yaml'
DELAY = 0.05   # s, truth of the records made with the shipped derivatives
NOISE_DEG = 0.05
WELL_DETERMINED = ('Cma', 'Cmq', 'Cme', 'CLa', 'CD0', 'k')
# A truth away from the shipped defaults (which are the fit's start): every derivative but
# CL0 and the zero speed derivatives differs, the short period is slower and less damped.
PAPER_TRUTH = {'Cma': -0.18, 'Cmq': -3.0, 'Cme': -0.50, 'CLa': 2.9, 'CLq': 2.5, 'CLe': 0.30,
               'CD0': 0.070, 'k': 0.25, 'CL0': -0.087, 'CLV': 0.0, 'Cm0': 0.0, 'CmV': 0.0}
PAPER_DELAY = 0.11  # s


@pytest.fixture(scope='module')
def model() -> object:
    return model_from_config(load_rig_config(RIG))


@pytest.fixture(scope='module')
def truth(model: object) -> dict[str, float]:
    return {n: model.aero[n] for n in PARAMETER_NAMES}


@pytest.fixture(scope='module')
def noisy(model: object) -> IdentificationResult:
    """One full two-tier identification (0.01-0.4 s) of a noisy 20 s, 1 kHz, +10 deg x 0.2 s
    impulse record of the paper's equations with ``PAPER_TRUTH``, started from the shipped
    derivatives as ``psr identify`` is."""
    record = impulse_record(model.with_aero(PAPER_TRUTH), delay=PAPER_DELAY,
                            noise_deg=NOISE_DEG, seed=1)
    return identify(record, model, IdentificationOptions())


def test_delay_within_3_standard_errors(noisy: IdentificationResult) -> None:
    assert noisy.success, noisy.message
    assert 0.0 < noisy.delay_std_error < 1e-3
    assert abs(noisy.delay - PAPER_DELAY) <= max(0.5e-3, 3.0 * noisy.delay_std_error)
    # The profile's minimum is the refined delay, and the grid spanned the whole range.
    profile = np.array(noisy.delay_profile)
    assert profile[:, 0].min() == pytest.approx(0.01) and profile[:, 0].max() == pytest.approx(0.4)
    assert noisy.cost <= profile[:, 1].min() * (1 + 1e-9)


def test_well_determined_derivatives_within_2_percent(noisy: IdentificationResult) -> None:
    for name in WELL_DETERMINED:
        value = noisy.parameter(name).value
        assert value == pytest.approx(PAPER_TRUTH[name], rel=0.02), name


def test_every_parameter_within_3_standard_errors(noisy: IdentificationResult) -> None:
    for p in noisy.parameters:
        assert math.isfinite(p.std_error) and p.std_error > 0.0, p.name
        assert abs(p.value - PAPER_TRUTH[p.name]) < 3.0 * p.std_error, p.name
        assert p.ci95[0] < p.value < p.ci95[1]
        assert not p.at_bound


def test_identified_delay_is_unbiased(model: object) -> None:
    # The rig holds each tailplane sample until the next, so the flow sees the held samples
    # a delay later; a model that interpolated them linearly would move each edge half a
    # sample early and find the delay 0.5 ms long. Records at delays on and between samples
    # (the truth integrated at 0.2 ms, so that every held edge falls on a step) with
    # antithetic noise pairs, which cancel the noise's first-order scatter, leave the bias.
    truth_model = model.with_aero(PAPER_TRUTH)
    rate, duration = 1000.0, 6.0
    t = np.arange(int(duration * rate) + 1) / rate
    base = truth_model.aero['delta_e_ref']
    de = impulse_signal(t, base, math.radians(10.0), 1.0, 0.2)
    trim = truth_model.trim(base)
    rng = np.random.default_rng(13)
    errors = []
    for delay in (0.1100, 0.1104):
        sim = truth_model.simulate(t, de, x0=trim.state, delay=delay, substeps=5)
        noise = rng.normal(0.0, math.radians(NOISE_DEG), (2, t.size))
        for sign in (1.0, -1.0):
            record = RigRecord(t=t, theta=sim.theta + sign * noise[0],
                               gamma=sim.gamma + sign * noise[1], delta_e=de)
            opts = IdentificationOptions(delay_min=0.095, delay_max=0.125,
                                         delay_step=0.015)
            result = identify(record, truth_model, opts)
            assert result.success, result.message
            errors.append(result.delay - delay)
    assert abs(float(np.mean(errors))) < 1e-4, errors


def test_fit_quality_and_noise_estimate(noisy: IdentificationResult) -> None:
    assert noisy.fit.r2_theta > 0.99 and noisy.fit.r2_gamma > 0.99
    # The residuals are the white sensor noise: its level is recovered and passes the test.
    for sigma in noisy.noise_estimate:
        assert math.degrees(sigma) == pytest.approx(NOISE_DEG, rel=0.05)
    assert noisy.fit.whiteness_theta.white and noisy.fit.whiteness_gamma.white
    corr = noisy.correlation
    np.testing.assert_allclose(np.diag(corr), 1.0)
    np.testing.assert_allclose(corr, corr.T, atol=1e-12)
    assert np.all(np.abs(corr) <= 1.0 + 1e-9)


def test_contract_document(noisy: IdentificationResult) -> None:
    doc = noisy.to_dict()
    assert set(doc) == {'parameters', 'delay', 'cost', 'n_samples', 'correlation', 'fit',
                        'delay_profile'}
    assert list(doc['parameters']) == list(PARAMETER_NAMES)
    for entry in doc['parameters'].values():
        assert set(entry) == {'value', 'std_error', 'ci95', 'at_bound'}
    assert set(doc['delay']) == {'value', 'std_error'}
    assert set(doc['fit']) == {'r2_theta', 'r2_gamma'}
    assert doc['correlation']['names'] == list(PARAMETER_NAMES)
    assert len(doc['correlation']['matrix']) == 12
    assert doc['n_samples'] == noisy.record.n


def test_noise_free_record_is_recovered_to_1e_4(model: object,
                                                truth: dict[str, float]) -> None:
    # Generated with the fit's own integration (stride 5), so there is no model error and the
    # optimum is the truth; the delay lies between grid points.
    record = impulse_record(model, delay=DELAY, noise_deg=0.0, stride=5)
    opts = IdentificationOptions(delay_min=0.02, delay_max=0.08, delay_step=0.025,
                                 delay_tol=1e-6)
    start = model.with_aero({n: 1.1 * model.aero[n] for n in PARAMETER_NAMES})
    result = identify(record, start, opts)
    assert result.delay == pytest.approx(DELAY, abs=1e-6)
    for name, true in truth.items():
        # Derivatives that are zero in the truth are compared against a 0.1 magnitude.
        tol = 1e-4 * (abs(true) if true != 0.0 else 0.1)
        assert abs(result.parameter(name).value - true) < tol, name


@pytest.mark.slow
def test_standard_errors_match_the_scatter_of_repeated_records(
        model: object, truth: dict[str, float]) -> None:
    records = [impulse_record(model, delay=DELAY, noise_deg=NOISE_DEG, seed=100 + i)
               for i in range(8)]
    opts = IdentificationOptions(delay_min=DELAY, delay_max=DELAY, max_workers=2)
    campaign = identify_campaign(records, model, opts)
    results = [e.result for e in campaign.entries]
    assert all(r is not None and r.success for r in results)
    for name in PARAMETER_NAMES:
        values = np.array([r.parameter(name).value for r in results])
        reported = np.mean([r.parameter(name).std_error for r in results])
        scatter = np.std(values, ddof=1)
        assert 0.5 < reported / scatter < 2.0, (name, reported, scatter)


def test_fixed_parameters_and_bounds(model: object, truth: dict[str, float]) -> None:
    record = impulse_record(model, delay=DELAY, noise_deg=NOISE_DEG, seed=3, duration=10.0)
    opts = IdentificationOptions(delay_min=DELAY, delay_max=DELAY,
                                 fix={'CLV': 0.0, 'CmV': 0.0},
                                 bounds={'CLq': (3.5, 10.0)})
    result = identify(record, model, opts)
    assert result.free_names == tuple(n for n in PARAMETER_NAMES if n not in ('CLV', 'CmV'))
    clv = result.parameter('CLV')
    assert (clv.value, clv.std_error, clv.fixed) == (0.0, 0.0, True)
    assert result.parameter('CLq').at_bound
    assert result.parameter('CLq').value == pytest.approx(3.5)
    assert 'on a bound: CLq' in result.message
    assert math.isnan(result.delay_std_error)   # the delay was fixed
    assert result.correlation.shape == (10, 10)


def test_sensitivity_to_pitch_inertia_is_exact(model: object) -> None:
    # C_m enters only as q̄ S c̄ C_m / I_yy, so a 5 % larger I_yy is matched exactly by 5 %
    # larger pitching-moment derivatives and leaves the lift ones unchanged.
    record = impulse_record(model, delay=DELAY, noise_deg=NOISE_DEG, seed=4, duration=10.0)
    opts = IdentificationOptions(delay_min=DELAY, delay_max=DELAY, max_workers=1)
    result = sensitivity_analysis(record, model, variables=('I_yy', 'delta_e'),
                                  options=opts)
    assert [(c.variable, c.fraction) for c in result.cases] == [
        ('I_yy', -0.05), ('I_yy', 0.05), ('delta_e', -0.05), ('delta_e', 0.05)]
    plus = result.cases[1]
    assert plus.success
    for name in ('Cma', 'Cmq', 'Cme'):
        assert plus.relative[name] == pytest.approx(0.05, abs=2e-4), name
    for name in ('CLa', 'CD0', 'k'):
        assert abs(plus.relative[name]) < 2e-3, name
    bias = result.cases[3]
    assert bias.perturbation == pytest.approx(0.05 * np.mean(np.abs(record.delta_e)))
    doc = result.to_dict()
    assert set(doc['variables']) == {'I_yy', 'delta_e'}
    assert set(doc['variables']['I_yy']) == {'minus', 'plus'}


def test_bag_round_trip_and_window(model: object, tmp_path: Path) -> None:
    record = impulse_record(model, delay=DELAY, noise_deg=NOISE_DEG, seed=5, duration=2.0)
    bag = write_record_bag(record, tmp_path / 'bag')
    loaded = load_record(bag)
    np.testing.assert_allclose(loaded.t, record.t, atol=1e-9)
    np.testing.assert_array_equal(loaded.theta, record.theta)
    np.testing.assert_array_equal(loaded.delta_e, record.delta_e)
    part = load_record(bag, 0.5, 1.5)
    assert part.n == 1001 and part.t_offset == 0.5
    with pytest.raises(IdentificationError, match='outside the record'):
        load_record(bag, 3.0, 4.0)
    with pytest.raises(IdentificationError, match='does not exist'):
        load_record(tmp_path / 'missing')


def test_input_errors(model: object) -> None:
    with pytest.raises(IdentificationError, match='unknown parameter'):
        parse_fix(['Cxx=1'])
    with pytest.raises(IdentificationError, match='NAME=VALUE'):
        parse_fix(['CLV'])
    with pytest.raises(IdentificationError, match='not a number'):
        parse_fix(['CLV=abc'])
    assert parse_fix(['CLV=0', 'Cmq=-6.5']) == {'CLV': 0.0, 'Cmq': -6.5}
    with pytest.raises(IdentificationError, match='delay range'):
        IdentificationOptions(delay_min=0.2, delay_max=0.1).validated()
    with pytest.raises(IdentificationError, match='coarse fits'):
        IdentificationOptions(delay_max=10.0, delay_step=1e-4).validated()
    with pytest.raises(IdentificationError, match='unknown parameter'):
        IdentificationOptions(bounds={'Cxx': (0, 1)}).validated()
    record = impulse_record(model, noise_deg=0.0, duration=2.0)
    with pytest.raises(IdentificationError, match='not below half the record'):
        identify(record, model, IdentificationOptions(delay_max=1.5))
    with pytest.raises(IdentificationError, match='unknown sensitivity'):
        sensitivity_analysis(record, model, variables=('mass',))


def test_whiteness_detects_coloured_residuals() -> None:
    rng = np.random.default_rng(0)
    white = rng.normal(size=20000)
    assert whiteness(white).white
    coloured = np.convolve(white, np.ones(20) / 20, mode='same')
    test = whiteness(coloured)
    assert not test.white and test.fraction_outside > 0.5


def test_impulse_signal_and_amplitude(model: object) -> None:
    t = np.arange(3001) * 1e-3
    de = impulse_signal(t, -0.02, math.radians(-5.0), start=1.0, duration=0.2)
    assert np.count_nonzero(de != -0.02) == 200
    rec = RigRecord(t=t, theta=t * 0, gamma=t * 0, delta_e=de)
    assert impulse_amplitude(rec) == pytest.approx(math.radians(-5.0))
