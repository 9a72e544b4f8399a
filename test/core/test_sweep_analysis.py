"""Tests of the sweep analysis against the emulator's documented ground truth."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers.sweep_cases import DEG, PAPER_RATE, round_trip, round_trip_analysis

from psr_ros.core.bag.columns import read_columns
from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.emulation.sweep_simulation import (
    SweepProfile,
    default_rig,
    simulate_record,
    write_bag,
)
from psr_ros.core.rig.config import load_rig_config
from psr_ros.core.sweep.analysis import analyze_sweep
from psr_ros.core.sweep.events import analyze_bins
from psr_ros.core.sweep.features import sweep_direction
from psr_ros.core.sweep.online import OnlineOrbitDiagram
from psr_ros.core.sweep.onset_fit import NORMAL_FORM, ROUNDED_RAMP, onset_shape
from psr_ros.core.sweep.options import SweepAnalysisOptions
from psr_ros.core.sweep.phase_plane import phase_portrait
from psr_ros.core.sweep.quasi_static import max_quasi_static_rate
from psr_ros.core.sweep.results import (
    BifurcationEvent,
    BinSummary,
    BinTrace,
    OnsetFit,
    SweepAnalysis,
)
from psr_ros.errors import AnalysisError, InputError
from psr_ros.paths import config_directory


def _events(kind: str, direction: int) -> list[float]:
    return [e.delta_e / DEG for e in round_trip_analysis().bifurcations
            if e.type == kind and e.direction == direction]


def test_fast_engine_is_the_plant() -> None:
    prof = SweepProfile.steps([-10.0 * DEG, -20.0 * DEG], 2.0)
    fast = simulate_record(prof, seed=3, engine='fast')
    ref = simulate_record(prof, seed=3, engine='plant')
    assert np.max(np.abs(fast.theta_true - ref.theta_true)) < 1e-12
    assert np.max(np.abs(fast.q_true - ref.q_true)) < 1e-10
    assert np.array_equal(fast.theta, ref.theta)  # same seeds, same sensor readings


def test_the_test_sweep_is_quasi_static() -> None:
    gt = Plant1Dof.from_config(default_rig()).ground_truth()
    limit = max_quasi_static_rate(gt, (-25.0 * DEG, 0.0))
    assert limit.check(PAPER_RATE) == ''
    assert 'exceeds' in limit.check(10.0 * PAPER_RATE)
    assert 0.0 < limit.sigma_min < 0.5
    assert len(limit.excluded) == 4


def test_jumps_match_ground_truth() -> None:
    sub = _events('hopf_subcritical', 1)
    fold = _events('cyclic_fold', -1)
    assert len(sub) == 1 and abs(sub[0] + 19.5) <= 0.3
    assert len(fold) == 1 and abs(fold[0] + 21.0) <= 0.3
    assert not _events('hopf_subcritical', -1) and not _events('cyclic_fold', 1)


def test_hysteresis_band_matches_ground_truth() -> None:
    bands = round_trip_analysis().hysteresis
    assert len(bands) == 1
    assert abs(bands[0].delta_e_low / DEG + 21.0) <= 0.3
    assert abs(bands[0].delta_e_high / DEG + 19.5) <= 0.3


@pytest.mark.parametrize('direction', [-1, 1])
def test_supercritical_onsets_by_square_root_law(direction: int) -> None:
    onsets = sorted(_events('hopf_supercritical', direction))
    assert len(onsets) == 2
    large, small = onsets
    assert abs(large + 7.5) <= 0.5
    assert abs(small + 2.5) <= 0.5
    ev = [e for e in round_trip_analysis().bifurcations if e.type == 'hopf_supercritical'
          and e.direction == direction]
    sides = {round(e.delta_e / DEG): e.cycles_on for e in ev}
    assert sides.get(-8) == 'lower' or sides.get(-7) == 'lower'
    assert all(e.fit is not None and e.fit.gain > 0 for e in ev)


def test_orbit_points_follow_the_attractors() -> None:
    a = round_trip_analysis()
    gt = Plant1Dof.from_config(default_rig()).ground_truth()
    kinds = {p.kind for p in a.points}
    assert kinds == {'fixed_point', 'cycle_max', 'cycle_min'}
    assert {p.direction for p in a.points} == {-1, 1}
    for p in a.points:
        x = p.delta_e
        trim = float(gt.trim(x))
        # Cycles above ~1.5 deg are classified; smaller ones hide in the turbulence (as in
        # the paper, which saw the large cycle only from about -12 deg).
        if p.kind == 'fixed_point' and -19.0 * DEG < x < -11.0 * DEG:
            pytest.fail(f'fixed point inside the large-cycle range at {x / DEG:.2f} deg')
        if p.kind == 'cycle_max' and -18.5 * DEG < x < -13.0 * DEG:
            amp = float(gt.branch_amplitude('large_stable', x))
            assert abs(p.theta - (trim + amp)) < 0.6 * DEG
        if p.kind == 'fixed_point' and x < -22.0 * DEG:
            assert abs(p.theta - trim) < 0.3 * DEG
    # Inside the hysteresis band the two directions sit on different attractors.
    band = [b for b in a.bins if -20.7 * DEG < b.delta_e < -19.9 * DEG]
    assert {b.kind for b in band if b.direction == -1} == {'cycle'}
    assert {b.kind for b in band if b.direction == 1} == {'fixed_point'}


def test_frequencies_from_the_spectra() -> None:
    gt = Plant1Dof.from_config(default_rig()).ground_truth()
    for b in round_trip_analysis().bins:
        if b.kind == 'cycle' and b.amplitude > 2.0 * DEG:
            assert abs(b.omega - float(gt.omega(b.delta_e))) < 0.25


def test_json_document_contract() -> None:
    doc = round_trip_analysis().to_dict()
    assert set(doc) >= {'points', 'bifurcations', 'hysteresis'}
    p = doc['points'][0]
    assert set(p) == {'delta_e_deg', 'theta_deg', 'kind', 'direction'}
    assert all(b['type'] in ('hopf_supercritical', 'hopf_subcritical', 'cyclic_fold', 'fold')
               and b['direction'] in (-1, 1) for b in doc['bifurcations'])
    assert set(doc['hysteresis'][0]) == {'delta_e_low_deg', 'delta_e_high_deg'}
    # Every located point carries its error bar and the records it comes from.
    for b in doc['bifurcations']:
        assert b['standard_error_deg'] > 0.0 and b['n_records'] == 1
        low, high = b['ci95_deg']
        assert low < b['delta_e_deg'] < high
        assert high - low == pytest.approx(2 * 1.96 * b['standard_error_deg'], abs=5e-4)
        assert b['error_method'] in ('density+bootstrap+model', 'bootstrap+model',
                                     'precursor+bootstrap', 'bins+transit', 'bins')


def test_pooled_records_are_counted_and_narrow_the_onset() -> None:
    one = _synthetic_onset_bins(-7.5 * DEG, 0.324 * DEG, 0.6 * DEG, 0.04 * DEG ** 2)
    rng = np.random.default_rng(3)

    def noisy(bins: list[BinSummary], sd: float) -> list[BinSummary]:
        # 20 % scatter per record's bin, as the cycle side of a live record shows.
        return [replace(b, amplitude_rms=b.amplitude_rms * math.sqrt(
            max(0.05, 1.0 + sd * rng.standard_normal()))) for b in bins]

    single = analyze_bins(noisy(one, 0.2))
    pooled = analyze_bins([b for _ in range(4) for b in noisy(one, 0.2)])
    e1 = next(e for e in single.bifurcations if e.type == 'hopf_supercritical')
    e4 = next(e for e in pooled.bifurcations if e.type == 'hopf_supercritical')
    assert e1.n_records == 1 and e4.n_records == 4
    assert e1.error is not None and e4.error is not None
    assert e4.error.statistical < e1.error.statistical


def test_direction_from_command_trend() -> None:
    t = np.arange(0.0, 300.0, 0.01)
    prof = SweepProfile.round_trip(0.0, -2.0 * DEG, 0.02 * DEG, settle=60.0, turn_dwell=60.0)
    d = sweep_direction(t, prof.command(t), 20.0, 0.01 * DEG)
    assert np.all(d[t < 45.0] == 0)  # settling
    assert np.all(d[(t > 75.0) & (t < 150.0)] == -1)
    assert np.all(d[(t > 175.0) & (t < 195.0)] == 0)  # the turning dwell
    assert np.all(d[(t > 225.0) & (t < 280.0)] == 1)


def test_online_matches_offline_bins() -> None:
    rec = round_trip()
    sel = (rec.delta_e < -12.0 * DEG) & (rec.delta_e > -16.0 * DEG)
    idx = np.flatnonzero(sel)
    idx = idx[idx < np.argmin(rec.delta_e)]  # the decreasing leg
    diagram = OnlineOrbitDiagram()
    points = []
    for i in idx:
        points += diagram.update(rec.t[i], rec.theta[i], rec.q[i], rec.delta_e[i], -1)
    points += diagram.flush()
    assert diagram.bins and all(p.direction == -1 for p in points)
    offline = {b.index: b for b in round_trip_analysis().direction_bins(-1)}
    compared = 0
    for b in diagram.bins[1:-1]:  # the first and last are partial
        ref = offline[b.index]
        assert b.kind == ref.kind == 'cycle'
        assert abs(b.amplitude - ref.amplitude) < 0.1 * DEG
        compared += 1
    assert compared >= 10
    assert {p.kind for p in points} == {'cycle_max', 'cycle_min'}


def test_bag_round_trip_and_phase_portrait(tmp_path: Path) -> None:
    prof = SweepProfile.steps([-20.0 * DEG], 30.0)
    rec = simulate_record(prof, seed=2)
    bag = write_bag(rec, tmp_path / 'dwell')
    cols = read_columns(bag)
    assert np.array_equal(cols.theta, rec.theta) and np.array_equal(cols.delta_e_cmd,
                                                                    rec.delta_e_cmd)
    por = phase_portrait(cols, -20.0 * DEG)
    assert por.histogram.sum() == por.theta.size > 2500
    with pytest.raises(InputError, match='recorded δe spans'):
        phase_portrait(cols, -5.0 * DEG)


def test_no_sweep_is_an_analysis_error() -> None:
    rec = simulate_record(SweepProfile.steps([-5.0 * DEG], 30.0), seed=1)
    with pytest.raises(AnalysisError):
        analyze_sweep(rec.columns())
    with pytest.raises(InputError):
        SweepAnalysisOptions(q_tol=-1.0)


def test_table_quasi_static_rate() -> None:
    from psr_ros.core.limit_cycle.table import load_table
    from psr_ros.paths import config_directory

    table = load_table(config_directory() / 'models' / 'hawk_table1.yaml')
    limit = max_quasi_static_rate(table)
    # Every attractor of the tanh model relaxes at 2K; the slowest row has K = 0.4 1/s.
    assert math.isclose(limit.sigma_min, 0.8, rel_tol=0.05)
    assert limit.rate == pytest.approx(0.8 * 0.25 * DEG / 3.0, rel=0.05)


def _synthetic_onset_bins(onset: float, gain: float, width: float, floor: float,
                          shape: str = ROUNDED_RAMP, records: int = 1) -> list[BinSummary]:
    """Bins of both directions whose mean squared envelope is one onset shape, exactly."""
    bins = []
    for direction in (-1, 1):
        for index in range(-44, -11):  # -11 .. -2.75 deg
            x = index * 0.25 * DEG
            # Cycles below the onset, as the Hawk's large cycle.
            mean_square = gain * float(onset_shape(shape, np.array(-(x - onset)), width)) + floor
            skeleton = gain * max(0.0, -(x - onset))
            cycle = skeleton > 0.1 * DEG ** 2
            trace = BinTrace(*(np.zeros(2) for _ in range(4)))
            bins.append(BinSummary(
                direction, index, x, 1800, 18.0, 0.0, 0.0, 0.0, 0.5,
                amplitude=math.sqrt(mean_square), amplitude_rms=math.sqrt(mean_square),
                steadiness=0.8 if cycle else 0.4,
                amplitude_periodic=math.sqrt(mean_square - 0.5 * floor), omega=7.0,
                theta_max=math.nan, theta_min=math.nan, kind='', trace=trace,
                records=records))
    return bins


def test_onset_fit_is_not_pulled_by_the_rounding() -> None:
    # Turbulence rounds the ramp symmetrically about the onset: the visible cycles start
    # about a degree early and a line through them would put the onset there.
    bins = _synthetic_onset_bins(-7.5 * DEG, 0.324 * DEG, 1.0 * DEG, 0.07 * DEG ** 2)
    onsets = [e for e in analyze_bins(bins).bifurcations if e.type == 'hopf_supercritical']
    assert {e.direction for e in onsets} == {-1, 1}
    for e in onsets:
        assert e.fit is not None and e.fit.joint
        assert abs(e.fit.delta_e / DEG + 7.5) < 0.05
        assert e.fit.gain / DEG == pytest.approx(0.324, rel=0.05)
        assert e.fit.width / DEG == pytest.approx(1.0, rel=0.1)
        assert e.cycles_on == 'lower'


@pytest.mark.parametrize('shape', [ROUNDED_RAMP, NORMAL_FORM])
def test_an_onset_of_either_shape_lies_inside_its_interval(shape: str) -> None:
    # The two shapes bracket the plants' onsets: whichever the data follow, the reported onset
    # (their fits' midpoint) holds the truth within its model error, and the fit of that
    # shape finds it.
    bins = _synthetic_onset_bins(-7.5 * DEG, 0.324 * DEG, 0.6 * DEG, 0.04 * DEG ** 2, shape)
    onsets = [e for e in analyze_bins(bins).bifurcations if e.type == 'hopf_supercritical']
    assert len(onsets) == 2
    for e in onsets:
        assert e.fit is not None and e.fit.alternative is not None and e.error is not None
        own = e.fit.delta_e if shape == ROUNDED_RAMP else e.fit.alternative.delta_e
        assert abs(own / DEG + 7.5) < 0.05
        assert e.delta_e == pytest.approx(0.5 * (e.fit.delta_e + e.fit.alternative.delta_e))
        assert e.error.model >= 0.5 * abs(e.fit.delta_e - e.fit.alternative.delta_e)
        low, high = e.error.ci95
        assert low <= -7.5 * DEG <= high
        assert e.error.standard_error == pytest.approx(math.hypot(e.error.statistical,
                                                                  e.error.model))


def test_a_normal_form_onset_is_found_behind_its_wanders_tail() -> None:
    # The Stuart-Landau plant slows down critically at its Hopf point: the turbulence-driven
    # wander keeps the envelope above three floors for 1.5 deg before the onset, and its
    # cycles become steady 1-2 deg past it. On this record a line through A² started in that
    # tail and led to no onset (as on 8 of 30 records at this rate); the noisy normal form
    # fitted over the look-back finds it, inside its interval.
    rig = load_rig_config(config_directory() / 'rigs' / 'stuart_landau_super.yaml')
    (hopf,) = [p.delta_e for p in plant_from_config(rig).ground_truth().points
               if p.kind == 'hopf_supercritical']
    profile = SweepProfile.round_trip(0.0, -25.0 * DEG, 2.0 * PAPER_RATE)
    res = analyze_sweep(simulate_record(profile, rig, seed=5).columns())
    onsets = [e for e in res.bifurcations
              if e.type == 'hopf_supercritical' and abs(e.delta_e - hopf) < 3.0 * DEG]
    assert {e.direction for e in onsets} == {-1, 1}
    for e in onsets:
        assert e.error is not None
        low, high = e.error.ci95
        assert low <= hopf <= high
        # Its fixed point slows down as the normal form's: the envelope density locates it.
        assert e.error.method == 'density+bootstrap+model'
        assert e.fit is not None and e.fit.density is not None
        assert e.delta_e == e.fit.density.delta_e
        assert e.fit.density.evidence > 0.0


def test_an_onset_without_critical_slowing_keeps_the_shapes() -> None:
    # The tanh-envelope plant's fixed point keeps its damping up to the small cycle's onset:
    # the envelope samples are more likely under that than under a fixed point that slows
    # down, so the analysis does not take the density's onset (0.19 deg late on 30 records)
    # and keeps the shapes' midpoint (within 0.01 deg on average).
    rig = load_rig_config(config_directory() / 'rigs' / 'hawk_tanh_envelope.yaml')
    (hopf,) = [p.delta_e for p in plant_from_config(rig).ground_truth().points
               if p.kind == 'hopf_supercritical' and p.branch == 'small']
    profile = SweepProfile.round_trip(0.0, -6.0 * DEG, 2.0 * PAPER_RATE)
    res = analyze_sweep(simulate_record(profile, rig, seed=2).columns())
    onsets = [e for e in res.bifurcations
              if e.type == 'hopf_supercritical' and abs(e.delta_e - hopf) < 1.0 * DEG]
    assert onsets
    for e in onsets:
        assert e.error is not None and e.error.method == 'bootstrap+model'
        assert e.fit is not None and e.fit.density is None
        assert abs(e.delta_e - hopf) < 0.1 * DEG


def _subcritical_on(rig_name: str, seed: int, start: float = 0.0,
                    ) -> tuple[float, BifurcationEvent, SweepAnalysis]:
    """The true subcritical Hopf of a test plant and the increasing leg's, from a round trip
    start → −25 deg → start (rad) at twice the paper's rate."""
    rig = load_rig_config(config_directory() / 'rigs' / f'{rig_name}.yaml')
    (hopf,) = [p.delta_e for p in plant_from_config(rig).ground_truth().points
               if p.kind == 'hopf_subcritical']
    profile = SweepProfile.round_trip(start, -25.0 * DEG, 2.0 * PAPER_RATE)
    res = analyze_sweep(simulate_record(profile, rig, seed=seed).columns())
    (sub,) = [e for e in res.bifurcations if e.type == 'hopf_subcritical']
    return hopf, sub, res


def test_a_subcritical_hopf_is_located_where_the_wander_diverges_not_at_the_early_jump(
) -> None:
    # The Stuart-Landau plant's fixed point slows down critically: the turbulence carries the
    # state over the shrinking unstable cycle 0.6 deg before the Hopf, where the bin rule's
    # interval (0.15 deg) does not reach it. The wander's growth still points at the Hopf.
    hopf, sub, res = _subcritical_on('stuart_landau_sub', 6)
    assert sub.error is not None and sub.error.method == 'precursor+bootstrap'
    low, high = sub.error.ci95
    assert low <= hopf <= high
    assert sub.jump < hopf - 3.0 * 0.145 * DEG < sub.delta_e - 0.2 * DEG
    # The hysteresis band ends where the directions part, at the jump, and the document
    # keeps both locations.
    (band,) = res.hysteresis
    assert band.delta_e_high == pytest.approx(sub.jump)
    (doc,) = [b for b in res.to_dict()['bifurcations'] if b['type'] == 'hopf_subcritical']
    assert doc['jump_delta_e_deg'] == pytest.approx(math.degrees(sub.jump), abs=1e-4)
    assert doc['delta_e_deg'] == pytest.approx(math.degrees(sub.delta_e), abs=1e-4)


def test_a_jump_without_critical_slowing_stays_the_hopf() -> None:
    # The tanh-envelope plant's fixed point keeps its damping up to the Hopf: its wander does
    # not grow, the jump is the Hopf (within 0.05 deg) and the bin rule its error. The round
    # trip covers the cycles' band and 4-5 deg on either side, not the onsets.
    hopf, sub, _ = _subcritical_on('hawk_tanh_envelope', 1, start=-14.0 * DEG)
    assert sub.error is not None and sub.error.method == 'bins+transit'
    assert sub.delta_e == sub.jump
    assert abs(sub.delta_e - hopf) < 0.05 * DEG


def _wander_bins(direction: int, hopf: float, jump: float, mixed_within: float,
                 ) -> tuple[list[BinSummary], float]:
    """Fixed-point bins of one direction up to a subcritical jump: E[A²] = c + K/x exactly,
    except that the bins within ``mixed_within`` of the jump hold a record on the cycle (as
    merged bins of pooled records do). Returns the bins and the midway envelope."""
    floor, gain = 0.01 * DEG ** 2, 0.3 * DEG ** 3
    cycle, wander = 5.7 * DEG, 0.5 * DEG
    bins = []
    for i, u in enumerate(np.arange(-7.5, -0.24, 0.25) * DEG):  # behind the jump
        x = jump + direction * u
        mixed = u > -mixed_within
        envelope = np.full(40, wander)
        if mixed:
            envelope[20:] = cycle
        mean_square = floor + gain / (direction * (hopf - x)) + (0.5 * cycle ** 2 if mixed
                                                                   else 0.0)
        bins.append(BinSummary(direction, i, float(x), 1800, 18.0, 0.0, 0.1 * x, 0.1 * x, 0.5,
                               amplitude=wander, amplitude_rms=math.sqrt(mean_square),
                               steadiness=0.4, amplitude_periodic=wander, omega=7.0,
                               theta_max=math.nan, theta_min=math.nan, kind='fixed_point',
                               trace=BinTrace(np.arange(40.0), np.full(40, x), envelope,
                                              np.zeros(40)), records=2))
    return bins, 0.5 * (wander + cycle)


@pytest.mark.parametrize('direction', [1, -1])
def test_a_merged_bin_that_holds_cycles_is_left_out_of_the_precursor(direction: int) -> None:
    # Pooled records escape at different δe: the merged bins just before the pooled jump
    # hold some records' cycles. Their mean square belongs to neither attractor; kept, it
    # pulls the divergence onto the end of its grid at the jump, and the early jump stays.
    import psr_ros.core.sweep.events as ev

    hopf = -12.0 * DEG
    jump = hopf - direction * 0.6 * DEG
    bins, midway = _wander_bins(direction, hopf, jump, 0.8 * DEG)
    found = ev._precursor_hopf(bins, len(bins) - 1, jump, midway, direction, 0,
                               SweepAnalysisOptions())
    assert found is not None
    where, theta, error, fit = found
    assert where == pytest.approx(hopf, abs=0.011 * DEG)
    assert theta == pytest.approx(0.1 * hopf, abs=1e-6)  # the trim's line, extrapolated
    assert fit is not None and error.method == 'precursor+bootstrap'
    low, high = error.ci95
    assert low < where < high  # exact data still leave the grid's quantisation


def test_without_a_bootstrap_the_precursor_is_not_trusted() -> None:
    import psr_ros.core.sweep.events as ev

    bins, midway = _wander_bins(1, -12.0 * DEG, -12.6 * DEG, 0.0)
    for replicates in (0, 1):
        assert ev._precursor_hopf(bins, len(bins) - 1, -12.6 * DEG, midway, 1, 0,
                                  SweepAnalysisOptions(onset_bootstrap=replicates)) is None
    assert ev._precursor_hopf(bins, len(bins) - 1, -12.6 * DEG, midway, 1, 0,
                              SweepAnalysisOptions(onset_bootstrap=20)) is not None


def test_merged_bins_keep_the_mean_square_of_their_records() -> None:
    # The onset and precursor fits read A² = amplitude_rms²: a merged bin must carry the
    # records' mean square, not the square of their mean RMS (low by Jensen's inequality).
    import psr_ros.core.sweep.events as ev

    trace = BinTrace(*(np.zeros(2) for _ in range(4)))
    bins = [BinSummary(1, 3, 0.75 * DEG, 1800, duration, 0.0, 0.0, 0.0, 0.5, amplitude=rms,
                       amplitude_rms=rms, steadiness=0.4, amplitude_periodic=rms, omega=7.0,
                       theta_max=math.nan, theta_min=math.nan, kind='', trace=trace)
            for rms, duration in ((1.0 * DEG, 10.0), (3.0 * DEG, 30.0))]
    merged = ev._merge(bins)
    assert merged.amplitude_rms ** 2 == pytest.approx((0.25 * 1.0 + 0.75 * 9.0) * DEG ** 2)
    assert merged.amplitude == pytest.approx(2.5 * DEG) and merged.records == 2


def test_onsets_whose_cycles_appear_far_apart_stay_two(monkeypatch: pytest.MonkeyPatch) -> None:
    # A live record: the small cycle's own fit strayed to -3.97 deg, within onset_window of
    # the large cycle's -6.39, though their cycles appeared 7 deg apart (-1.76, -8.76).
    import psr_ros.core.sweep.events as ev

    kinds = ['cycle'] * 8 + ['fixed_point'] * 28 + ['cycle'] * 8  # 0 .. -10.75 deg, sweep down
    trace = BinTrace(*(np.zeros(2) for _ in range(4)))
    bins = [BinSummary(-1, -i, -i * 0.25 * DEG, 1800, 18.0, 0.0, 0.0, 0.0, 0.5, 0.01, 0.01,
                       0.8, 0.01, 7.0, math.nan, math.nan, kind, trace)
            for i, kind in enumerate(kinds)]
    fitted = {7: -3.97 * DEG, 35: -6.39 * DEG}  # transitions at -1.75 and -8.75 deg

    def onset(bins: list, k: int, direction: int, opts: object, stops: object) -> tuple:
        x = fitted[k]
        fit = OnsetFit(x, 0.3 * DEG, 0.0, 1 if k == 7 else -1, 0.0, 10, (x, x), 0.5 * DEG,
                       0.1 * DEG)
        event = BifurcationEvent('hopf_supercritical', x, 0.0, direction, 0.0, 0.0, fit=fit)
        return event, ev._OnsetSearch(bins[k].delta_e, fit.side, -30 * DEG, 10 * DEG, x)

    monkeypatch.setattr(ev, '_onset', onset)
    found = ev._events(bins, -1, SweepAnalysisOptions())
    assert sorted(round(e.delta_e / DEG, 2) for e in found) == [-6.39, -3.97]
