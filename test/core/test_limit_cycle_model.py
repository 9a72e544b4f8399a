"""Tests of the tanh-envelope estimator, its time stepping and the Eq. 4 reference."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.limit_cycle.model import (
    EnvelopeParameters,
    FixedSetsModel,
    RigConstants,
    attractors,
    estimate,
    pitching_moment_coefficient,
    predict_next,
    simulate,
    simulate_direct_eq4,
    simulate_explicit,
    solve_envelope,
    vector_field,
)
from psr_ros.core.limit_cycle.table import (
    LimitCycleTable,
    TableError,
    TableWarning,
    load_table,
)
from psr_ros.core.rig.config import load_rig_config

HAWK = Path(__file__).resolve().parents[2] / 'config' / 'models' / 'hawk_table1.yaml'
d = math.radians
TRIM_20 = d(22.8)


@pytest.fixture(scope='module')
def hawk() -> LimitCycleTable:
    return load_table(HAWK)


def analytic(t: np.ndarray, a: float, a_u: float, k: float, om: float,
             phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 2 and its exact derivatives, written independently of the estimator's lambda form."""
    delta = 0.5 * (a_u - a)
    th_k = np.tanh(k * t)
    sech2 = 1.0 - th_k**2
    psi = a_u - delta * (1.0 + th_k)
    dpsi = -k * delta * sech2
    ddpsi = 2.0 * k * k * delta * sech2 * th_k
    chi = om * t + phi
    theta = psi * np.sin(chi)
    theta_dot = dpsi * np.sin(chi) + psi * om * np.cos(chi)
    theta_ddot = -om * om * theta + 2.0 * dpsi * om * np.cos(chi) + ddpsi * np.sin(chi)
    return theta, theta_dot, theta_ddot


def envelope_amplitude(theta_rel: np.ndarray, q: np.ndarray, omega: float) -> np.ndarray:
    return np.sqrt(theta_rel**2 + (q / omega) ** 2)


# -- the paper's examples -------------------------------------------------------------------


def test_fig10_per_step_decays_direct_eq4_keeps_oscillating() -> None:
    def params(t: float) -> EnvelopeParameters:
        return EnvelopeParameters(theta_trim=0.0, a=d(5.0) if t < 5.0 else 0.0, a_u=d(20.0),
                                  k=1.0, omega=6.0)

    dt, n = 0.01, 2000
    per_step = simulate_explicit(params, d(15.0), 0.0, dt, n)
    direct = simulate_direct_eq4(params, d(15.0), 0.0, dt, n)
    before = per_step.t < 5.0
    late = per_step.t > 17.0
    # Both agree while A is fixed: decay from 15 deg onto the 5-deg cycle.
    np.testing.assert_allclose(direct.theta[before], per_step.theta[before], atol=d(0.01))
    assert np.degrees(np.abs(per_step.theta[(per_step.t > 4.0) & before]).max()) == \
        pytest.approx(5.0, abs=0.05)
    # After the switch the per-step method decays to the fixed point ...
    assert np.degrees(np.abs(per_step.theta[late]).max()) < 0.05
    assert np.all(per_step.valid)
    # ... while the direct integration of Eq. 4 keeps oscillating at about 5 deg.
    assert np.degrees(np.abs(direct.theta[late]).max()) == pytest.approx(5.0, abs=0.25)


@pytest.mark.parametrize(('theta_rel_deg', 'final_deg'), [(2.0, 0.0), (5.0, 6.4), (8.0, 6.4)])
def test_fig8_releases_at_minus_20(hawk: LimitCycleTable, theta_rel_deg: float,
                                   final_deg: float) -> None:
    res = simulate(hawk, TRIM_20 + d(theta_rel_deg), 0.0, d(-20.0), 0.01, 2500)
    last = slice(-200, None)
    amp = np.degrees(envelope_amplitude(res.theta[last] - TRIM_20, res.q[last], 8.6))
    np.testing.assert_allclose(amp, final_deg, atol=0.02)
    assert np.degrees(res.amplitude_target[-1]) == pytest.approx(final_deg)


def test_fig8_batch_equals_single(hawk: LimitCycleTable) -> None:
    theta0 = TRIM_20 + np.radians([2.0, 5.0, 8.0])
    batch = simulate(hawk, theta0, np.zeros(3), d(-20.0), 0.01, 300)
    single = simulate(hawk, theta0[1], 0.0, d(-20.0), 0.01, 300)
    assert batch.theta.shape == (301, 3) and single.theta.shape == (301,)
    np.testing.assert_allclose(batch.theta[:, 1], single.theta, atol=1e-12)


def test_stable_cycle_amplitude_preserved(hawk: LimitCycleTable) -> None:
    # 100 s at 100 Hz is about 137 periods of the 6.4-deg cycle.
    res = simulate(hawk, TRIM_20 + d(6.4), 0.0, d(-20.0), 0.01, 10000)
    peaks = np.degrees(np.abs(res.theta - TRIM_20))
    assert peaks.max() == pytest.approx(6.4, rel=0.01)
    assert peaks[-100:].max() == pytest.approx(6.4, rel=0.01)
    amp = np.degrees(envelope_amplitude(res.theta - TRIM_20, res.q, 8.6))
    np.testing.assert_allclose(amp, 6.4, rtol=0.01)


def test_explicit_euler_would_inflate_the_cycle(hawk: LimitCycleTable) -> None:
    # The paper's Eqs. 12-13 read as explicit Euler on the same vector field: unusable.
    dt = 0.01
    theta, q = TRIM_20 + d(6.4), 0.0
    peak = 0.0
    for _ in range(2000):
        acc = float(vector_field(hawk, theta, q, d(-20.0))[0])
        theta, q = theta + q * dt, q + acc * dt
        peak = max(peak, abs(theta - TRIM_20))
    assert math.degrees(peak) > 6.4 * 1.1


def test_tailplane_step_follows_new_attractor(hawk: LimitCycleTable) -> None:
    # Discontinuous parameter change (as Fig. 10, through the table): on the -20 deg cycle,
    # then the tailplane steps to -25 deg where only the fixed point exists.
    n = 3000
    de = np.where(np.arange(n + 1) * 0.01 < 5.0, d(-20.0), d(-25.0))
    res = simulate(hawk, TRIM_20 + d(6.4), 0.0, de, 0.01, n)
    assert np.degrees(np.abs(res.theta[-100:] - d(25.6)).max()) < 0.05
    assert res.delta_e[-1] == pytest.approx(d(-25.0))


def test_fig10_through_a_rows_only_table() -> None:
    # Fig. 10 as a table whose rows alone say A = 5 deg at delta_e = 0 and the fixed point alone
    # at -1 deg: the loader infers a supercritical Hopf at -0.5 deg. A step of the tailplane
    # to -1 deg decays the cycle to the fixed point; to -0.25 deg, inside the Hopf, it settles
    # on the smaller cycle (2.5 deg, interpolated from 0 at the Hopf), with no hysteresis.
    def row(delta_e_deg: float, sets: list[list[object]]) -> dict[str, object]:
        return {'delta_e_deg': delta_e_deg, 'trim_deg': 0.0, 'omega': 6.0, 'k': 1.0,
                'sets': sets}

    doc = {'limit_cycle_model': {'a_max_deg': 20.0, 'rows': [
        row(0.0, [[0.0, 'U'], [5.0, 'S']]), row(-1.0, [[0.0, 'S']])]}}
    with pytest.warns(TableWarning, match='supercritical Hopf at delta_e_deg=-0.5'):
        table = LimitCycleTable.from_mapping(doc)
    dt, n = 0.01, 2000
    t = np.arange(n + 1) * dt
    for after_deg, late_amplitude_deg in ((-1.0, 0.0), (-0.25, 2.5), (-0.6, 0.0)):
        de = np.where(t < 5.0, 0.0, d(after_deg))
        res = simulate(table, d(15.0), 0.0, de, dt, n)
        assert np.all(res.valid)
        on_cycle = np.degrees(np.abs(res.theta[(res.t > 4.0) & (res.t < 5.0)]).max())
        assert on_cycle == pytest.approx(5.0, abs=0.05)
        late = np.degrees(np.abs(res.theta[res.t > 17.0]).max())
        assert late == pytest.approx(late_amplitude_deg, abs=0.05)
    kinds = [(a.kind, round(math.degrees(a.amplitude), 9)) for a in attractors(table, d(-0.25))]
    assert kinds == [('limit_cycle', 2.5)]
    assert [a.kind for a in attractors(table, d(-0.75))] == ['fixed_point']


def test_delta_e_as_function_of_time(hawk: LimitCycleTable) -> None:
    res = simulate(hawk, TRIM_20, 0.0, lambda t: d(-20.0) - d(0.1) * t, 0.01, 100)
    assert res.delta_e[-1] == pytest.approx(d(-20.1))
    with pytest.raises(TableError):
        simulate(hawk, TRIM_20, 0.0, lambda t: d(-24.0) - d(1.0) * t, 0.01, 200)


# -- the estimator against the analytic envelope ------------------------------------------------


@pytest.mark.parametrize(('a_deg', 'a_u_deg', 'k'), [(5.0, 20.0, 1.0), (6.4, 3.6, 1.0),
                                                     (0.0, 8.0, 0.8), (4.0, 1e-9, 0.5)])
def test_phase_branch_and_acceleration(a_deg: float, a_u_deg: float, k: float) -> None:
    om, phi = 6.0, 0.7
    t = np.linspace(-2.0, 2.0, 801)
    theta, theta_dot, theta_ddot = analytic(t, d(a_deg), d(a_u_deg), k, om, phi)
    prm = EnvelopeParameters(theta_trim=d(10.0), a=d(a_deg), a_u=d(a_u_deg), k=k, omega=om)
    est = solve_envelope(theta + d(10.0), theta_dot, prm)
    assert np.all(est.valid)
    chi = om * t + phi
    back = np.cos(chi) < 0.0
    assert back.sum() > 300
    # On the cos(chi) < 0 half an arcsin phase would flip the sign of the cos term.
    np.testing.assert_allclose(est.theta_ddot[back], theta_ddot[back], atol=1e-9)
    np.testing.assert_allclose(est.theta_ddot, theta_ddot, atol=1e-9)
    np.testing.assert_allclose(np.cos(est.chi), np.cos(chi), atol=1e-9)
    np.testing.assert_allclose(np.sin(est.chi), np.sin(chi), atol=1e-9)
    np.testing.assert_allclose(est.tau, t, atol=1e-6)
    np.testing.assert_allclose(np.cos(est.phi), math.cos(phi), atol=1e-6)


def test_acceleration_matches_finite_differences() -> None:
    a, a_u, k, om, phi = d(6.4), d(50.0), 1.0, 8.6, -2.0
    h = 1e-4
    t = np.linspace(-1.5, 1.5, 301)
    theta, theta_dot, _ = analytic(t, a, a_u, k, om, phi)
    plus = analytic(t + h, a, a_u, k, om, phi)[0]
    minus = analytic(t - h, a, a_u, k, om, phi)[0]
    fd = (plus - 2.0 * theta + minus) / h**2
    prm = EnvelopeParameters(theta_trim=0.0, a=a, a_u=a_u, k=k, omega=om)
    est = solve_envelope(theta, theta_dot, prm)
    np.testing.assert_allclose(est.theta_ddot, fd, atol=1e-4 * np.abs(fd).max())


def test_table_estimate_selects_bracketing_sets(hawk: LimitCycleTable) -> None:
    theta = TRIM_20 + np.radians([1.0, 5.0, 8.0, 60.0])
    est = estimate(hawk, theta, np.zeros(4), d(-20.0))
    np.testing.assert_allclose(np.degrees(est.amplitude_target[:3]), [0.0, 6.4, 6.4])
    np.testing.assert_allclose(np.degrees(est.amplitude_from), [3.6, 3.6, 50.0, 50.0])
    assert est.valid.tolist() == [True, True, True, False]
    assert est.divergent.tolist() == [False, False, False, True]
    assert math.isnan(est.amplitude_target[3])
    # Outside a_max: flagged, finite, undamped harmonic fallback.
    assert est.theta_ddot[3] == pytest.approx(-(8.6**2) * d(60.0))


def test_scalar_path_matches_vector_path(hawk: LimitCycleTable) -> None:
    rng = np.random.default_rng(1)
    n = 400
    de = rng.uniform(d(-25.0), 0.0, n)
    theta = rng.uniform(d(-5.0), d(50.0), n)
    q = rng.uniform(-4.0, 4.0, n)
    vec = estimate(hawk, theta, q, de)
    for i in range(0, n, 9):
        one = estimate(hawk, theta[i], q[i], de[i])
        for name in ('psi', 'theta_ddot', 'chi', 'lam', 'amplitude_from'):
            assert getattr(one, name)[0] == pytest.approx(getattr(vec, name)[i], abs=1e-12)
        assert one.valid[0] == vec.valid[i]


# -- degenerate cases ---------------------------------------------------------------------------


def test_root_target_zero() -> None:
    prm = EnvelopeParameters(theta_trim=0.0, a=0.0, a_u=d(20.0), k=1.0, omega=6.0)
    est = solve_envelope(np.radians([3.0, 0.0, -1e-9]), np.array([0.5, -1e-3, 0.0]), prm)
    assert np.all(est.valid) and np.all(est.psi > 0.0) and np.all(np.isfinite(est.theta_ddot))
    at_rest = solve_envelope(0.0, 0.0, prm)
    assert at_rest.valid[0] and at_rest.on_set[0]
    assert at_rest.psi[0] == 0.0 and at_rest.theta_ddot[0] == 0.0


def test_root_growth_from_unstable_fixed_point() -> None:
    # A_u -> 0+: growth out of an unstable fixed point; p = 0 exactly and p tiny.
    for a_u in (0.0, 1e-15, 1e-9):
        prm = EnvelopeParameters(theta_trim=0.0, a=d(6.0), a_u=a_u, k=1.0, omega=8.0)
        est = solve_envelope(d(0.01), 0.0, prm)
        assert est.valid[0] and a_u < est.psi[0] < d(6.0)
        assert est.lam[0] > 0.0 and np.isfinite(est.theta_ddot[0])
        res = simulate_explicit(prm, d(0.01), 0.0, 0.01, 1500)
        assert np.degrees(np.abs(res.theta[-100:]).max()) == pytest.approx(6.0, abs=0.02)


def test_root_pure_harmonic() -> None:
    prm = EnvelopeParameters(theta_trim=0.0, a=d(5.0), a_u=d(5.0), k=1.0, omega=6.0)
    est = solve_envelope(d(3.0), 0.1, prm)
    assert est.valid[0]
    assert est.psi[0] == pytest.approx(math.hypot(d(3.0), 0.1 / 6.0))
    assert est.theta_ddot[0] == pytest.approx(-36.0 * d(3.0))


def test_state_exactly_on_a_cycle(hawk: LimitCycleTable) -> None:
    model = FixedSetsModel(theta_trim=0.0, omega=8.6, k=1.0, amplitudes=(0.0, d(3.6), d(6.4),
                                                                         d(50.0)))
    for theta, q in ((d(6.4), 0.0), (0.0, -8.6 * d(6.4)), (d(3.6), 0.0)):
        est = estimate(model, theta, q, 0.0)
        assert est.on_set[0] and est.valid[0]
        assert est.psi[0] == math.hypot(theta, q / 8.6) and est.lam[0] == 0.0
        assert est.theta_ddot[0] == -(8.6**2) * theta
        assert abs(est.tau[0]) == math.inf
    # Through the table the trim round-off puts the state within an ulp of the cycle.
    est = estimate(hawk, TRIM_20 + d(6.4), 0.0, d(-20.0))
    assert est.valid[0] and est.psi[0] == pytest.approx(d(6.4), rel=1e-12)
    assert est.theta_ddot[0] == pytest.approx(-(8.6**2) * d(6.4), rel=1e-9)
    # On the unstable cycle the state stays (no perturbation, no drift).
    res = simulate(hawk, TRIM_20 + d(3.6), 0.0, d(-20.0), 0.01, 500)
    amp = np.degrees(envelope_amplitude(res.theta - TRIM_20, res.q, 8.6))
    np.testing.assert_allclose(amp, 3.6, rtol=1e-9)


def test_state_at_unstable_fixed_point(hawk: LimitCycleTable) -> None:
    est = estimate(hawk, d(20.9), 0.0, d(-15.0))
    assert est.on_set[0] and est.theta_ddot[0] == 0.0
    nxt = predict_next(d(20.9), 0.0, d(-15.0), 0.01, hawk)
    assert nxt.theta[0] == pytest.approx(d(20.9)) and nxt.theta_dot[0] == 0.0


def test_predict_next_is_exact_flow() -> None:
    a, a_u, k, om, phi = d(5.0), d(20.0), 1.0, 6.0, 0.3
    model = FixedSetsModel(theta_trim=0.0, omega=om, k=k, amplitudes=(0.0, a, a_u))
    t = np.linspace(-1.0, 1.0, 50)
    dt = 0.01
    theta, theta_dot, _ = analytic(t, a, a_u, k, om, phi)
    theta1, theta_dot1, _ = analytic(t + dt, a, a_u, k, om, phi)
    nxt = predict_next(theta, theta_dot, 0.0, dt, model)
    np.testing.assert_allclose(nxt.theta, theta1, atol=1e-12)
    np.testing.assert_allclose(nxt.theta_dot, theta_dot1, atol=1e-11)


# -- helpers -----------------------------------------------------------------------------------


def test_attractors(hawk: LimitCycleTable) -> None:
    at = attractors(hawk, d(-20.0))
    assert [a.kind for a in at] == ['fixed_point', 'limit_cycle']
    assert at[0].centre == pytest.approx(TRIM_20) and at[1].amplitude == pytest.approx(d(6.4))
    at = attractors(hawk, d(-15.0))
    assert [(a.kind, round(math.degrees(a.amplitude), 6)) for a in at] == [('limit_cycle', 5.5)]
    assert [a.kind for a in attractors(hawk, d(-25.0))] == ['fixed_point']


def test_vector_field_equals_estimator(hawk: LimitCycleTable) -> None:
    theta = TRIM_20 + np.radians([1.0, 4.0, 7.0])
    q = np.array([0.1, -0.2, 0.3])
    np.testing.assert_array_equal(vector_field(hawk, theta, q, d(-20.0)),
                                  estimate(hawk, theta, q, d(-20.0)).theta_ddot)


def test_pitching_moment_coefficient_hawk() -> None:
    # The Hawk rig (Sec. III): q_bar S c = 0.5 * 1.225 * 20^2 * 0.078 * 0.135 = 2.579850 N m.
    hawk = RigConstants.from_config(load_rig_config(
        Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'hawk_1dof.yaml'))
    cm = pitching_moment_coefficient(10.0, hawk.pitch_inertia, hawk.density, hawk.speed,
                                     hawk.wing_area, hawk.chord)
    assert float(cm) == pytest.approx(0.0343 * 10.0 / 2.579850, rel=1e-6)
    assert hawk.cm_per_theta_ddot == pytest.approx(0.0343 / 2.579850, rel=1e-6)
    doubled = pitching_moment_coefficient(10.0, 0.0343, 1.225, 40.0, 0.078, 0.135)
    assert float(doubled) == pytest.approx(float(cm) / 4.0)


def test_fixed_sets_model_validation() -> None:
    with pytest.raises(ValueError, match='amplitudes'):
        FixedSetsModel(theta_trim=0.0, omega=6.0, k=1.0, amplitudes=(0.0, 0.2, 0.1))
