"""Damping dwells: doublets from the command, free-response fits, dwell errors, Hopf location."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record
from psr_ros.core.rig.config import DampingDwellsConfig, load_rig_config
from psr_ros.core.sweep.damping_dwells import (
    DwellOptions,
    analyze_dwells,
    find_doublets,
    fit_free_response,
    group_onsets,
    locate_hopf,
)
from psr_ros.errors import AnalysisError, InputError

DEG = math.pi / 180.0
HAWK = load_rig_config(Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'hawk_1dof.yaml')
PLANT = Plant1Dof.from_config(HAWK)
SMALL_HOPF = PLANT.params.small_hopf
QUIET = dict(turbulence=False, sensors=False)


def spec(**change: float) -> DampingDwellsConfig:
    base = DampingDwellsConfig(amplitude=0.05 * DEG, half_period=0.5, spacing=10.0,
                               doublets_per_dwell=3)
    return replace(base, **change)


def record(levels: list[float], dwells: DampingDwellsConfig, seed: int = 0, **kw: bool):
    profile = SweepProfile.damping_dwells([x * DEG for x in levels], dwells, rate=0.25 * DEG,
                                          start=-5.0 * DEG, settle=5.0)
    return simulate_record(profile, HAWK, seed=seed, **kw)


def linear_truth(delta_e: float) -> tuple[float, float]:
    """σ = D(0)/2 and the damped frequency of the plant's linearisation, from its C_m."""
    d = PLANT.linear_derivatives(delta_e)
    qsc = PLANT.qsc
    omega2 = -d['Cma'] * qsc / HAWK.model.pitch_inertia
    d0 = -d['Cmq'] * qsc * HAWK.model.chord / (2.0 * HAWK.air.speed * HAWK.model.pitch_inertia)
    sigma = 0.5 * d0
    return sigma, math.sqrt(omega2 - sigma * sigma)


def test_doublets_are_found_from_the_command_alone() -> None:
    rec = record([-3.0, -3.5], spec(amplitude=0.5 * DEG), seed=2)
    found = find_doublets(rec.columns())
    assert len(found) == 6, 'three per level; the ramps between levels are not doublets'
    assert [round(d.level / DEG, 6) for d in found] == [-3.0] * 3 + [-3.5] * 3
    opts = DwellOptions()
    for d in found:
        assert d.amplitude == pytest.approx(0.5 * DEG)
        assert d.half_period == pytest.approx(0.5, abs=0.011)
        assert d.t_free - d.t_start == pytest.approx(1.0, abs=0.011)
        t = rec.columns().stamp
        assert t[d.start] - d.t_free == pytest.approx(opts.guard, abs=0.011)
        # The free response runs to the next command change: the spacing, less the guard.
        assert (d.stop - d.start) / 100.0 == pytest.approx(10.0 - opts.guard, abs=0.02)
        assert d.delta_e == pytest.approx(d.level, abs=1e-4 * DEG)


def test_a_disarmed_stretch_cuts_the_free_response() -> None:
    cols = record([-3.0], spec(), seed=1).columns()
    found = find_doublets(cols)
    status = cols.status.copy()
    cut = found[1].start + 300
    status[cut] = 8   # e-stop: the rest of this response is unusable
    cols = replace(cols, status=status)
    again = find_doublets(cols)
    assert again[1].stop == cut
    assert again[0].stop == found[0].stop and again[2].stop == found[2].stop


@pytest.mark.parametrize('level', [-3.0, -6.0])
def test_noise_free_record_recovers_the_linear_sigma_and_omega(level: float) -> None:
    rec = record([level], spec(), **QUIET)
    sigma, omega = linear_truth(level * DEG)
    landau = analyze_dwells(rec.columns()).dwells[0]
    assert landau.sigma == pytest.approx(sigma, rel=2e-3)
    assert landau.omega == pytest.approx(omega, rel=5e-4)
    assert landau.n_doublets == 3 and landau.sigma_se < 1e-3 * sigma
    # A plain damped sinusoid is biased by the damping's growth with amplitude even at 0.05 deg.
    linear = analyze_dwells(rec.columns(), DwellOptions(model='linear')).dwells[0]
    assert linear.sigma > sigma * 1.01


def test_landau_decay_takes_out_the_amplitude_dependence() -> None:
    # At 0.5 deg the response is ~1.2 deg, where the damping is several times D(0)/2.
    rec = record([-6.0], spec(amplitude=0.5 * DEG), **QUIET)
    sigma, _ = linear_truth(-6.0 * DEG)
    landau = analyze_dwells(rec.columns()).dwells[0]
    linear = analyze_dwells(rec.columns(), DwellOptions(model='linear')).dwells[0]
    assert landau.sigma == pytest.approx(sigma, rel=0.01)
    assert linear.sigma > 1.4 * sigma
    assert landau.fit.gamma > 0, 'damping grows with amplitude on the fixed-point side'


def test_white_noise_errors_of_a_free_response_fit_are_calibrated() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 6.0, 0.01)
    truth = np.array([0.4, 6.3, 0.01, 0.02, -0.01])
    clean = truth[2] + np.exp(-truth[0] * t) * (truth[3] * np.cos(truth[1] * t)
                                                + truth[4] * np.sin(truth[1] * t))
    z = []
    for _ in range(150):
        fit = fit_free_response(t, clean + 0.002 * rng.standard_normal(t.size),
                                DwellOptions(model='linear'))
        assert fit.success and not fit.on_bound
        z.append([(fit.sigma - truth[0]) / fit.sigma_se, (fit.omega - truth[1]) / fit.omega_se])
    z = np.array(z)
    assert np.all(np.abs(z.mean(axis=0)) < 0.3)
    assert np.all((0.8 < z.std(axis=0)) & (z.std(axis=0) < 1.25))


def test_free_response_fit_refuses_unusable_input() -> None:
    with pytest.raises(InputError):
        fit_free_response(np.arange(5.0), np.zeros(5))
    with pytest.raises(InputError):
        fit_free_response(np.arange(20.0), np.full(20, np.nan))


def test_line_zero_and_fieller_interval() -> None:
    x = np.array([-3.75, -3.5, -3.25, -3.0]) * DEG
    sigma = 0.6 / DEG * (SMALL_HOPF - x)   # zero at the small Hopf, 0.6 1/s per deg
    se = np.full(4, 0.05)
    hopf = locate_hopf(x, sigma, se, model='linear')
    assert hopf.success and hopf.model == 'linear' and hopf.side == -1
    assert hopf.delta_e == pytest.approx(SMALL_HOPF, abs=1e-12)
    lo, hi = hopf.interval
    assert lo < hopf.delta_e < hi
    # Line through four points: var of the zero = var(a + b u0)/b² (delta method).
    assert hopf.delta_e_se == pytest.approx(float(hopf.sigma_se(np.array(SMALL_HOPF)))
                                            / abs(hopf.slope))
    # A flat, noisy line has no bounded interval.
    flat = locate_hopf(x, np.array([0.5, 0.45, 0.5, 0.45]), np.full(4, 0.1), model='linear')
    assert not (math.isfinite(flat.interval[0]) and math.isfinite(flat.interval[1]))


def test_hopf_interval_is_calibrated_on_synthetic_dwells() -> None:
    rng = np.random.default_rng(7)
    x = np.array([-7.0, -6.75, -6.5, -6.25]) * DEG
    truth = -7.5 * DEG
    se = np.array([0.06, 0.05, 0.05, 0.05])
    z, cover = [], []
    for _ in range(600):
        sigma = 0.55 / DEG * (x - truth) + se * rng.standard_normal(4)
        h = locate_hopf(x, sigma, se, model='linear')
        z.append((h.delta_e - truth) / h.delta_e_se)
        cover.append(h.interval[0] <= truth <= h.interval[1])
    assert 0.9 < np.std(z) < 1.1
    assert 0.93 < np.mean(cover) < 0.97


def test_auto_model_takes_the_parabola_when_the_evidence_asks() -> None:
    x = np.linspace(-7.0, -5.0, 9) * DEG
    u = (x - (-7.5 * DEG)) / DEG
    curved = 0.5 * u - 0.12 * u * u
    se = np.full(x.size, 0.01)
    assert locate_hopf(x, curved, se).model == 'quadratic'
    straight = locate_hopf(x, 0.5 * u, se)
    assert straight.model == 'linear' and straight.delta_e == pytest.approx(-7.5 * DEG)
    quad = locate_hopf(x, curved, se)
    assert quad.delta_e == pytest.approx(-7.5 * DEG, abs=1e-9) and quad.side == 1


def test_group_onsets_splits_at_gaps() -> None:
    levels = [x * DEG for x in (-7.0, -3.0, -6.5, -3.5, -6.0)]
    assert group_onsets(levels, 0.75 * DEG) == ((0, 2, 4), (3, 1))


def test_hopf_location_on_a_small_seeded_set() -> None:
    # The small onset from four levels 0.5-1.25 deg away, 25 doublets of 0.5 deg each (the rig
    # config's), in the rig's turbulence: each record's interval holds the truth, and pooling
    # four records shrinks the error.
    dwells = spec(amplitude=0.5 * DEG, spacing=8.0, doublets_per_dwell=25)
    records = {seed: record([-3.0, -3.25, -3.5, -3.75], dwells, seed=seed).columns()
               for seed in (1, 3, 4, 6)}
    errors = []
    for seed, cols in records.items():
        analysis = analyze_dwells(cols)
        assert len(analysis.onsets) == 1, seed
        h = analysis.onsets[0]
        assert h.success and h.side == -1, seed
        assert h.interval[0] < SMALL_HOPF < h.interval[1], seed
        assert abs(h.delta_e - SMALL_HOPF) < 2.5 * h.delta_e_se, seed
        errors.append(h.delta_e_se)
    pooled = analyze_dwells(list(records.values()))
    assert [d.n_doublets for d in pooled.dwells] == [100] * 4
    h = pooled.onsets[0]
    assert h.delta_e_se < min(errors)
    assert abs(h.delta_e - SMALL_HOPF) < 2.5 * h.delta_e_se


def test_noise_free_onsets_of_both_branches() -> None:
    rec = record([-3.0, -3.25, -3.5, -7.0, -6.75, -6.5], spec(), **QUIET)
    analysis = analyze_dwells(rec.columns())
    assert [len(g) for g in analysis.groups] == [3, 3]
    large, small = analysis.onsets   # ascending δe
    truth = {p.branch: p.delta_e for p in PLANT.ground_truth().points
             if p.kind == 'hopf_supercritical'}
    # Only σ(δe)'s curvature is left: a line through levels 0.5-1 deg away misses by < 0.1 deg.
    assert small.delta_e == pytest.approx(truth['small'], abs=0.1 * DEG)
    assert large.delta_e == pytest.approx(truth['large'], abs=0.1 * DEG)
    assert small.side == -1 and large.side == 1
    doc = analysis.to_dict()
    assert doc['onsets'][1]['delta_e_deg'] == pytest.approx(small.delta_e / DEG, abs=1e-4)
    assert doc['dwells'][0]['delta_e_deg'] == pytest.approx(-7.0, abs=1e-3)
    assert doc['onsets'][0]['stable_side'] == 'above'


def test_records_without_doublets_are_refused() -> None:
    rec = simulate_record(SweepProfile.steps([-3.0 * DEG], [30.0]), HAWK, **QUIET)
    with pytest.raises(AnalysisError, match='no doublets'):
        analyze_dwells(rec.columns())


def test_levels_with_too_few_doublets_are_skipped_with_the_reason() -> None:
    both = record([-3.0, -3.5], spec(), **QUIET).columns()
    more = record([-3.0], spec(), seed=1, **QUIET).columns()
    with pytest.raises(AnalysisError, match='need 4'):
        analyze_dwells(both, DwellOptions(min_doublets=4))
    pooled = analyze_dwells([both, more], DwellOptions(min_doublets=4))
    assert [round(d.level / DEG, 6) for d in pooled.dwells] == [-3.0]
    assert pooled.dwells[0].n_doublets == 6
    reasons = {round(v / DEG, 6): why for v, why in pooled.skipped}
    assert 'need 4' in reasons[-3.5]
    assert 'single level' in reasons[-3.0] and not pooled.onsets, 'one level: no extrapolation'
