"""The sample-by-sample estimator, without ROS: predictions, the chain's breaks, free runs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from psr_ros.core.limit_cycle.model import predict_next, simulate
from psr_ros.core.limit_cycle.online import OnlineEstimate, OnlineEstimator, SampleSkipped
from psr_ros.core.limit_cycle.table import load_table

TABLE = load_table(Path(__file__).resolve().parents[2] / 'config' / 'models' / 'hawk_table1.yaml')
DELTA_E = math.radians(-20.0)
DT = 0.01


def _stream(n: int) -> tuple[list[float], list[float]]:
    sim = simulate(TABLE, math.radians(29.0), 0.0, DELTA_E, DT, n - 1)
    return [float(x) for x in sim.theta], [float(x) for x in sim.q]


def _feed(est: OnlineEstimator, theta: list[float], q: list[float], first: int = 0,
          gap_at: int | None = None) -> list[OnlineEstimate | SampleSkipped]:
    out = []
    for k, (th, qq) in enumerate(zip(theta, q), start=first):
        out.append(est.step(k, round(k * DT * 1e9), k == gap_at, th, qq, DELTA_E))
    return out


def test_one_step_predicts_each_next_sample_from_the_measured_state() -> None:
    theta, q = _stream(20)
    est = OnlineEstimator(TABLE, 2.0, sample_period=DT)
    steps = _feed(est, theta, q)
    assert all(isinstance(s, OnlineEstimate) for s in steps)
    first = steps[0]
    assert isinstance(first, OnlineEstimate) and math.isnan(first.innovation_theta)
    expected = predict_next(theta[3], q[3], DELTA_E, DT, TABLE)
    fourth = steps[3]
    assert isinstance(fourth, OnlineEstimate)
    assert fourth.theta == pytest.approx(float(expected.theta[0]), abs=1e-12)
    assert fourth.cm == pytest.approx(2.0 * fourth.theta_ddot)
    # The stream is the model's own: every innovation is round-off.
    assert max(abs(s.innovation_theta) for s in steps[1:]
               if isinstance(s, OnlineEstimate)) < 1e-9
    assert est.dt == pytest.approx(DT) and est.counters.estimates == 20
    window = est.take_window()
    assert window.innovations == 19 and est.take_window().samples == 0


def test_a_gap_or_a_skipped_sample_breaks_the_chain() -> None:
    theta, q = _stream(12)
    est = OnlineEstimator(TABLE, 1.0, sample_period=DT)
    _feed(est, theta[:5], q[:5])
    after_gap = est.step(7, round(7 * DT * 1e9), False, theta[7], q[7], DELTA_E)
    assert isinstance(after_gap, OnlineEstimate) and math.isnan(after_gap.innovation_theta)
    assert est.counters.seq_gaps == 1
    skipped = est.step(8, round(8 * DT * 1e9), False, math.nan, q[8], DELTA_E)
    assert isinstance(skipped, SampleSkipped) and skipped.kind == 'non_finite'
    outside = est.step(9, round(9 * DT * 1e9), False, theta[9], q[9], math.radians(30.0))
    assert isinstance(outside, SampleSkipped) and outside.kind == 'out_of_table'
    resumed = est.step(10, round(10 * DT * 1e9), False, theta[10], q[10], DELTA_E)
    assert isinstance(resumed, OnlineEstimate) and math.isnan(resumed.innovation_theta)
    counters = est.counters
    assert (counters.skipped_non_finite, counters.skipped_out_of_table) == (1, 1)


def test_a_free_run_follows_its_own_prediction_until_anchored_again() -> None:
    theta, q = _stream(30)
    est = OnlineEstimator(TABLE, 1.0, sample_period=DT, mode='free_run')
    offset = [t + math.radians(0.5) for t in theta]   # the measurements, biased
    steps = _feed(est, offset[:10], q[:10])
    # Anchored at the first (biased) sample, then free: the innovation is the bias.
    last = steps[-1]
    assert isinstance(last, OnlineEstimate)
    assert abs(last.innovation_theta) > math.radians(0.1)
    assert est.counters.reanchors == 1
    est.request_anchor()
    anchored = est.step(10, round(10 * DT * 1e9), False, theta[10], q[10], DELTA_E)
    assert isinstance(anchored, OnlineEstimate) and est.counters.reanchors == 2
    est.restart(mode='one_step')
    assert est.mode == 'one_step'
    with pytest.raises(ValueError, match='mode'):
        est.restart(mode='sideways')  # type: ignore[arg-type]
