"""Tests of the 2-DOF pendulum support rig dynamics: invariants, signs, trim, responses, tare."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.derivatives import psr2dof as m
from psr_ros.core.rig.config import RigConfig, load_rig_config, rig_config_from_dict

DEG = math.pi / 180.0
SHIPPED = Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'm2370_2dof.yaml'

# Paper's strut tare polynomials (Gatto 2009, Table 1; γ in rad).
PAPER_LIFT = (0.844, 0.001, -0.927, -0.018)
PAPER_DRAG = (-0.845, 0.017, 0.791)

AERO = {
    'CL0': -0.087,
    'CLV': 0.0,
    'CLa': 3.1,
    'CLq': 5.0,
    'CLe': 0.5,
    'Cm0': 0.0,
    'CmV': 0.0,
    'Cma': -1.5,
    'Cmq': -10.0,
    'Cme': -0.8,
    'CD0': 0.075,
    'k': 0.236,
    'alpha_ref': -1.6 * DEG,
    'delta_e_ref': -1.6 * DEG,
}


def local_config(**aero: float) -> RigConfig:
    """The M2370 rig numbers (with ``aero`` overriding derivatives) through the loader."""
    return rig_config_from_dict({
        'rig': {
            'name': 'test_2dof',
            'dof': 2,
            'sample_rate_hz': 1000.0,
            'air': {'density': 1.225, 'speed': 26.0},
            'model': {'mass': 10.0, 'pitch_inertia': 1.653, 'wing_area': 0.30, 'chord': 0.40},
            'strut': {
                'pivot_to_model': 1.26,
                'mass': 5.18,
                'cg_from_pivot': 0.31,
                'cp_from_pivot': 0.63,
                'frontal_area': 0.0381 * 1.26,
                'lift_poly': list(PAPER_LIFT),
                'drag_poly': list(PAPER_DRAG),
            },
            'counterbalance': {'mass': 40.0 / 9.80665, 'x': 0.525, 'z': 0.10},
            'aero': {**AERO, **aero},
            'servo': {'delay': 0.05, 'rate_limit': 5.0, 'min': -0.4, 'max': 0.4},
            'sensors': {'theta_noise': 1e-3, 'q_noise': 1e-2, 'gamma_noise': 1e-3, 'adc_bits': 16},
            'limits': {'theta': 0.785, 'gamma': 0.785},
        }
    })


def shipped_config() -> RigConfig:
    """The shipped M2370 configuration."""
    return load_rig_config(SHIPPED)


@pytest.fixture(scope='module')
def model() -> m.Psr2DofModel:
    return m.Psr2DofModel.from_config(local_config())


def impulse(t: np.ndarray, start: float, width: float, base: float, amp: float) -> np.ndarray:
    """Square tailplane impulse on a trim value, rad."""
    return np.where((t >= start) & (t < start + width), base + amp, base)


def modes(model: m.Psr2DofModel, trim: m.TrimResult) -> tuple[complex, complex]:
    """(short-period, heave) eigenvalues of the linearisation at trim, by frequency."""
    a, _ = model.jacobian(trim.state, trim.delta_e)
    eig = np.linalg.eigvals(a)
    upper = sorted((e for e in eig if e.imag > 0), key=lambda e: -abs(e))
    assert len(upper) == 2, f'expected two oscillatory modes, got {eig}'
    return upper[0], upper[1]


# ---- invariants with the aerodynamics off ---------------------------------------------------


def test_energy_is_conserved_with_aero_off(model: m.Psr2DofModel) -> None:
    free = m.Psr2DofModel(model.constants, model.aero, aero_off=True)
    t = np.arange(10001) * 1e-3
    x0 = [0.4, 0.8, 0.1, 0.7]
    res = free.simulate(t, np.zeros_like(t), x0=x0, delay=0.0)
    energy = free.energy(res.state)
    g_eq = m.wind_off_heave_angle(free.constants)
    floor = free.energy([g_eq, 0.0, 0.0, 0.0])
    drift = np.max(np.abs(energy - energy[0])) / (energy[0] - floor)
    assert res.success
    assert drift < 1e-6
    assert np.ptp(res.gamma) > 0.5  # a genuinely large swing, not a trivial one
    np.testing.assert_allclose(res.q, 0.7, rtol=0, atol=1e-12)  # pitch is a free rotor


def test_small_oscillation_heave_frequency_matches_analytic() -> None:
    cfg = local_config()
    free = m.Psr2DofModel.from_config(cfg, aero_off=True)
    omega = m.heave_frequency_small(cfg)
    g_eq = m.wind_off_heave_angle(cfg)
    t = np.arange(20001) * 1e-3
    res = free.simulate(t, np.zeros_like(t), x0=[g_eq + 1e-4, 0.0, 0.0, 0.0], delay=0.0)
    y = res.gamma - g_eq
    # Upward zero crossings, linearly interpolated, give the period to well below 1e-5.
    i = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    crossings = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    period = np.mean(np.diff(crossings))
    assert 2 * math.pi / period == pytest.approx(omega, rel=1e-5)
    # And the closed form itself: ω² = R / I_γ with the counterbalance tilting the pendulum.
    c = free.constants
    a_net = c.pendulum_moment - c.counterbalance_moment * math.cos(c.phi)
    stiffness = math.hypot(a_net, c.counterbalance_moment * math.sin(c.phi))
    assert omega == pytest.approx(math.sqrt(stiffness / c.heave_inertia), rel=1e-12)
    assert g_eq < 0.0  # wind off, the aft counterbalance swings the model forward


def test_counterbalance_geometry_matches_the_paper() -> None:
    c = m.Psr2DofConstants.from_config(local_config())
    assert c.r_cb == pytest.approx(math.hypot(0.525, 0.10))
    assert c.phi == pytest.approx(math.atan2(0.525, 0.10))
    # At γ = 0 the counterbalance moment is M_cb g x and it drives γ̈ < 0 (bottom forward).
    free = m.Psr2DofModel(c, AERO, aero_off=True)
    gdd = free.derivatives([0.0, 0.0, 0.0, 0.0], 0.0)[1]
    assert gdd == pytest.approx(-c.mass_cb * c.gravity * 0.525 / c.heave_inertia, rel=1e-12)


# ---- signs of the aerodynamic loads -----------------------------------------------------------


def test_drag_pushes_the_model_aft() -> None:
    # Pure drag, no lift, no counterbalance: the corrected Q_mod must swing the model aft.
    no_lift = {'CL0': 0.0, 'CLa': 0.0, 'CLq': 0.0, 'CLe': 0.0, 'CLV': 0.0, 'CD0': 0.1, 'k': 0.0}
    cfg = replace(local_config(**no_lift), counterbalance=None)
    for strut_area in (0.0, cfg.strut.frontal_area):
        cfg = replace(cfg, strut=replace(cfg.strut, frontal_area=strut_area))
        rig = m.Psr2DofModel.from_config(cfg)
        trim = rig.trim(rig.aero['delta_e_ref'])
        assert trim.success
        assert trim.gamma > 0.0
        # Released from γ = 0 at rest, the model starts moving aft.
        assert rig.derivatives([0.0, 0.0, trim.theta, 0.0], trim.delta_e)[1] > 0.0
    # Without the strut, the balance is the closed form (M_mod r + M_st r_st) g tan γ = r q̄ S C_D.
    cfg = replace(cfg, strut=replace(cfg.strut, frontal_area=0.0))
    rig = m.Psr2DofModel.from_config(cfg)
    c = rig.constants
    expected = math.atan(c.r * 0.5 * c.density * c.speed**2 * c.wing_area * 0.1 / c.pendulum_moment)
    assert rig.trim(0.0).gamma == pytest.approx(expected, rel=1e-9)
    # The printed bracket [C_L sin γ - C_D cos γ] would have given the mirror image.
    assert expected > 0.0


def test_lift_towards_the_floor_restores_an_aft_swing(model: m.Psr2DofModel) -> None:
    # Positive C_L points to the floor for the inverted model: at γ > 0 it pulls back to γ = 0.
    up = model.with_aero({'CL0': 0.5, 'CLa': 0.0, 'CD0': 0.0, 'k': 0.0, 'CLe': 0.0})
    down = model.with_aero({'CL0': -0.5, 'CLa': 0.0, 'CD0': 0.0, 'k': 0.0, 'CLe': 0.0})
    state = [0.2, 0.0, 0.0, 0.0]
    assert up.evaluate(state, 0.0).q_gamma_model < 0.0
    assert down.evaluate(state, 0.0).q_gamma_model > 0.0


def test_algebraic_loop_is_solved_exactly() -> None:
    # Large lift damping and a moving, swung-out state make the γ̈ -> α̇ -> C_L loop matter.
    rig = m.Psr2DofModel.from_config(local_config(CLq=40.0, Cmq=-30.0))
    c = rig.constants
    state = np.array([0.5, 1.5, 0.1, -0.8])
    out = rig.evaluate(state, 0.05)
    g = state[0]
    gravity = c.pendulum_moment * math.sin(g) + c.counterbalance_moment * math.sin(c.phi - g)
    # The returned γ̈ satisfies the heave equation with the C_L it produces.
    residual = c.heave_inertia * out.gamma_ddot + gravity - out.q_gamma_model - out.q_gamma_strut
    assert abs(residual) < 1e-12 * c.heave_inertia * max(1.0, abs(out.gamma_ddot))
    # And it is the fixed point that repeated substitution converges to.
    gdd = 0.0
    for _ in range(50):
        u = c.speed - c.r * state[1] * math.cos(g)
        w = c.r * state[1] * math.sin(g)
        v2 = u * u + w * w
        gfp_dot = (
            c.r
            * (
                c.speed * math.sin(g) * gdd
                + state[1] ** 2 * (c.speed * math.cos(g) - c.r * state[1])
            )
            / v2
        )
        alpha = state[2] + math.atan2(w, u)
        a = rig.aero
        cl = (
            a['CL0']
            + a['CLV'] * (math.sqrt(v2) / c.speed - 1)
            + a['CLa'] * (alpha - a['alpha_ref'])
            + a['CLq'] * (2 * state[3] + gfp_dot) * c.chord / (2 * math.sqrt(v2))
            + a['CLe'] * (0.05 - a['delta_e_ref'])
        )
        cd = a['CD0'] + a['k'] * cl * cl
        beta = g + math.atan2(w, u)
        q_mod = (
            c.r * 0.5 * c.density * v2 * c.wing_area * (cd * math.cos(beta) - cl * math.sin(beta))
        )
        gdd = (q_mod + out.q_gamma_strut - gravity) / c.heave_inertia
    assert gdd == pytest.approx(out.gamma_ddot, rel=1e-12)


def test_alpha_dot_matches_the_trajectory() -> None:
    # Independent check of the closed-form γ̇_fp (and so of the α̇ fed to the rate terms):
    # differentiate γ_fp = α - θ along a simulated, strongly swinging trajectory.
    rig = m.Psr2DofModel.from_config(local_config(CLq=40.0))
    t = np.arange(2001) * 1e-3
    res = rig.simulate(t, np.full_like(t, -1.6 * DEG), x0=[0.4, 2.0, 0.0, 0.5], delay=0.0)
    out = rig.evaluate(res.state, res.delta_e)
    gfp = res.alpha - res.theta
    numeric = np.gradient(gfp, t)[5:-5]
    np.testing.assert_allclose(out.alpha_dot[5:-5] - res.q[5:-5], numeric, rtol=0, atol=1e-5)
    assert np.ptp(numeric) > 0.05  # the check is not vacuous


def test_derivatives_scalar_and_vector_paths_agree(model: m.Psr2DofModel) -> None:
    rng = np.random.default_rng(1)
    states = rng.normal(scale=[0.3, 0.5, 0.2, 1.0], size=(5, 4)).T
    de = rng.normal(scale=0.1, size=5)
    vec = model.derivatives(states, de)
    for i in range(5):
        np.testing.assert_allclose(
            model.derivatives(states[:, i], de[i]), vec[:, i], rtol=1e-13, atol=1e-13
        )


# ---- trim -------------------------------------------------------------------------------------


def test_trim_residuals_vanish(model: m.Psr2DofModel) -> None:
    trim = model.trim(-1.6 * DEG)
    assert trim.success, trim.message
    assert abs(trim.residual_gamma_ddot) < 1e-12
    assert abs(trim.residual_q_dot) < 1e-12
    assert trim.cm == pytest.approx(0.0, abs=1e-14)
    assert trim.theta == trim.alpha == pytest.approx(-1.6 * DEG)
    assert trim.heave_stiffness > 0.0
    # The errata's 40 N at ~0.525 m puts the static heave angle near the paper's 0.5 deg.
    assert 0.2 * DEG < trim.gamma < 0.8 * DEG
    np.testing.assert_allclose(model.derivatives(trim.state, trim.delta_e), 0.0, atol=1e-12)


def test_trim_with_shipped_config() -> None:
    cfg = shipped_config()
    rig = m.Psr2DofModel.from_config(cfg)
    de = cfg.aero.delta_e_ref
    trim = rig.trim(de)
    assert trim.success, trim.message
    assert abs(trim.residual_gamma_ddot) < 1e-10
    assert abs(trim.residual_q_dot) < 1e-10
    assert trim.gamma == pytest.approx(0.5 * DEG, abs=0.15 * DEG)
    assert trim.alpha == pytest.approx(-1.6 * DEG, abs=0.2 * DEG)
    short, heave = modes(rig, trim)
    assert short.real < 0.0
    assert heave.real < 0.0


def test_rig_config_aero_is_replaced_or_overridden() -> None:
    cfg = local_config()
    rig = m.Psr2DofModel.from_config(cfg)
    assert rig.constants == m.Psr2DofConstants.from_config(cfg)
    assert rig.aero == {**rig.aero, **AERO}
    # An AeroConfig replaces all parameters, a mapping overrides some.
    stiffer = m.Psr2DofModel.from_config(cfg, aero=cfg.aero.replace(Cma=-2.0))
    assert stiffer.aero['Cma'] == -2.0
    assert m.Psr2DofModel.from_config(cfg, aero={'Cmq': -5.0}).aero['Cmq'] == -5.0
    assert m.heave_frequency_small(cfg) == pytest.approx(m.heave_frequency_small(rig.constants))


def test_trim_reports_failure() -> None:
    rig = m.Psr2DofModel.from_config(local_config(Cma=0.0))
    assert not rig.trim(0.0).success


# ---- dynamic responses -------------------------------------------------------------------------


def test_impulse_gives_damped_short_period_and_slower_heave(model: m.Psr2DofModel) -> None:
    trim = model.trim(-1.6 * DEG)
    short, heave = modes(model, trim)
    f_short = short.imag / (2 * math.pi)
    f_heave = heave.imag / (2 * math.pi)
    assert 1.0 < f_short < 3.0
    assert short.real < 0.0 and heave.real < 0.0
    assert f_heave < 0.5 * f_short

    t = np.arange(20001) * 1e-3
    de = impulse(t, 1.0, 0.2, trim.delta_e, 10 * DEG)
    res = model.simulate(t, de, delay=0.0)
    assert res.success
    dtheta = res.theta - trim.theta
    dgamma = res.gamma - trim.gamma
    # Positive tailplane is nose-down (Cme < 0): θ drops first.
    assert dtheta[np.argmax(np.abs(dtheta))] < 0.0
    # θ's oscillation after the pulse runs at the short-period frequency (zero-crossing spacing).
    after = (t > 1.25) & (t < 4.0)
    y = dtheta[after]
    crossings = t[after][:-1][np.sign(y[:-1]) != np.sign(y[1:])]
    assert crossings.size >= 4
    assert 1.0 / (2.0 * np.mean(np.diff(crossings))) == pytest.approx(f_short, rel=0.1)
    # Damped: the short period is gone within a few seconds ...
    assert np.max(np.abs(dtheta[t > 6.0])) < 0.01 * np.max(np.abs(dtheta))
    # ... while heave rings on at its own, slower frequency with light (drag) damping, decaying
    # at the rate the linearisation predicts.
    early = np.max(np.abs(dgamma[(t > 2.0) & (t < 7.0)]))
    late = np.max(np.abs(dgamma[(t > 15.0) & (t < 20.0)]))
    assert late / early == pytest.approx(math.exp(heave.real * 13.0), rel=0.15)
    assert np.argmax(np.abs(dgamma)) > np.argmax(np.abs(dtheta))
    # Airspeed stays near V_o (the rig mostly surges: ΔV ≈ -r γ̇).
    np.testing.assert_allclose(res.V, 26.0 - 1.26 * res.gamma_dot * np.cos(res.gamma), rtol=1e-3)


def test_tare_at_the_model_airspeed_damps_heave() -> None:
    # The paper's Eqs. 8 and 12 evaluate the strut tare at the model's own V, which falls as
    # the model swings aft: d Q_st / d γ̇ = -2 r cos γ Q_st / V_o at rest. The freestream
    # (static) and strut-c.p. variants are departures with less of that damping.
    cfg = local_config()
    paper = m.Psr2DofModel.from_config(cfg)
    assert paper.tare_speed == 'model'
    variants = {speed: m.Psr2DofModel.from_config(cfg, tare_speed=speed)
                for speed in ('freestream', 'strut_cp')}
    trim = paper.trim(-1.6 * DEG)
    _, heave = modes(paper, trim)
    c = paper.constants
    q_st = paper.tare_moment(trim.gamma)
    damping = {}
    for speed, variant in variants.items():
        trim_v = variant.trim(-1.6 * DEG)
        assert trim_v.gamma == pytest.approx(trim.gamma, rel=1e-12)  # at rest V = V_o
        damping[speed] = modes(variant, trim_v)[1].real
    assert heave.real < damping['strut_cp'] < damping['freestream'] < 0.0
    for speed, radius in (('freestream', c.r), ('strut_cp', c.r - c.r_cp)):
        extra = 2.0 * radius * math.cos(trim.gamma) * q_st / c.speed
        assert damping[speed] - heave.real == pytest.approx(extra / (2 * c.heave_inertia),
                                                            rel=0.05), speed
    with pytest.raises(m.Psr2DofError, match='tare_speed'):
        m.Psr2DofModel.from_config(cfg, tare_speed='local')


def test_impulse_with_shipped_config() -> None:
    cfg = shipped_config()
    rig = m.Psr2DofModel.from_config(cfg)
    trim = rig.trim(cfg.aero.delta_e_ref)
    short, heave = modes(rig, trim)
    # The shipped Cma = -0.35 puts the short period at ~0.47 Hz (3.2 rad/s undamped), just
    # above the heave mode (0.39 Hz); both damped.
    assert 0.3 < short.imag / (2 * math.pi) < 3.5
    assert heave.imag < short.imag
    assert short.real < 0.0
    assert heave.real < 0.0
    t = np.arange(20001) / cfg.sample_rate_hz
    res = rig.simulate(t, impulse(t, 1.0, 0.2, trim.delta_e, 10 * DEG))
    assert res.success
    assert np.max(np.abs(res.theta[t > 15.0] - trim.theta)) < 1 * DEG


def test_delay_shifts_the_response_exactly(model: m.Psr2DofModel) -> None:
    t = np.arange(8001) * 1e-3
    trim = model.trim(-1.6 * DEG)
    de = impulse(t, 0.5, 0.2, trim.delta_e, 10 * DEG)
    shift = 100  # samples: 0.1 s
    for stride in (1, 5):
        base = model.simulate(t, de, x0=trim.state, delay=0.0, stride=stride)
        late = model.simulate(t, de, x0=trim.state, delay=shift * 1e-3, stride=stride)
        for name in ('gamma', 'gamma_dot', 'theta', 'q', 'cm'):
            a = getattr(late, name)[shift:]
            b = getattr(base, name)[:-shift]
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11, err_msg=name)
        np.testing.assert_allclose(late.theta[:shift], trim.theta, atol=1e-12)


def test_response_is_smooth_in_the_delay(model: m.Psr2DofModel) -> None:
    # Off-grid delays put tailplane kinks inside RK4 steps; the input quadrature must keep
    # the response (and so an identification cost) smooth in the delay.
    t = np.arange(4001) * 1e-3
    trim = model.trim(-1.6 * DEG)
    de = impulse(t, 0.5, 0.2, trim.delta_e, 10 * DEG)
    runs = [
        model.simulate(t, de, x0=trim.state, delay=d, stride=5).theta
        for d in (0.0500, 0.0503, 0.0506)
    ]
    first = np.max(np.abs(runs[2] - runs[0]))
    second = np.max(np.abs(runs[2] - 2 * runs[1] + runs[0]))
    assert first > 0.0
    assert second < 0.02 * first


def test_stride_and_substeps_agree_with_the_reference(model: m.Psr2DofModel) -> None:
    t = np.arange(20001) * 1e-3
    trim = model.trim(-1.6 * DEG)
    de = impulse(t, 1.0, 0.2, trim.delta_e, 10 * DEG)
    ref = model.simulate(t, de, delay=0.05, substeps=4)
    base = model.simulate(t, de, delay=0.05)
    fast = model.simulate(t, de, delay=0.05, stride=5)
    assert np.max(np.abs(base.theta - ref.theta)) < 1e-10
    # 0.0003 deg: far below the rig's ±0.5 deg calibration and its sensor noise.
    assert np.max(np.abs(fast.theta - ref.theta)) < 1e-5
    assert np.max(np.abs(fast.gamma - ref.gamma)) < 1e-5
    assert fast.step == pytest.approx(5e-3)


def test_step_matches_simulate(model: m.Psr2DofModel) -> None:
    t = np.arange(201) * 1e-3
    x0 = np.array([0.05, 0.2, -0.1, 0.3])
    res = model.simulate(t, np.full_like(t, 0.02), x0=x0, delay=0.0)
    x = x0
    for _ in range(200):
        x = model.step(x, 0.02, 1e-3)
    np.testing.assert_allclose(x, res.state[:, -1], rtol=0, atol=1e-14)


def test_default_initial_state_is_trim(model: m.Psr2DofModel) -> None:
    t = np.arange(1001) * 1e-3
    res = model.simulate(t, np.full_like(t, -1.6 * DEG))
    trim = model.trim(-1.6 * DEG)
    np.testing.assert_allclose(res.gamma, trim.gamma, atol=1e-12)
    np.testing.assert_allclose(res.theta, trim.theta, atol=1e-12)
    assert res.delay == 0.05  # the configured servo delay


def test_divergence_is_reported_not_raised(model: m.Psr2DofModel) -> None:
    t = np.arange(20001) * 1e-3
    de = impulse(t, 1.0, 0.2, -1.6 * DEG, 10 * DEG)
    res = model.simulate(t, de, x0=[0.0, 0.0, 0.0, 0.0], aero={'Cma': 60.0, 'Cmq': 0.0})
    assert not res.success
    assert 'diverged' in res.message


def test_aero_override_leaves_the_model_untouched(model: m.Psr2DofModel) -> None:
    t = np.arange(501) * 1e-3
    de = np.full_like(t, 0.0)
    x0 = [0.0, 0.0, 0.0, 0.0]
    a = model.simulate(t, de, x0=x0, aero={'Cm0': 0.01})
    b = model.simulate(t, de, x0=x0)
    assert model.aero['Cm0'] == 0.0
    assert not np.allclose(a.theta, b.theta)
    with pytest.raises(m.Psr2DofError):
        model.simulate(t, de, x0=x0, aero={'Cmalpha': 1.0})


def test_input_validation(model: m.Psr2DofModel) -> None:
    t = np.arange(10) * 1e-3
    with pytest.raises(m.Psr2DofError):
        model.simulate(t, np.zeros(9))
    with pytest.raises(m.Psr2DofError):
        model.simulate(np.r_[t[:5], t[5:] + 0.01], np.zeros(10))
    cfg = replace(local_config(), strut=None)
    with pytest.raises(m.Psr2DofError):
        m.Psr2DofModel.from_config(cfg)


# ---- strut tare -------------------------------------------------------------------------------


def test_tare_fit_recovers_the_paper_polynomials() -> None:
    gamma = np.arange(-40, 41, 10) * DEG  # the paper's tare angles
    qbar, area = 414.0, 0.048
    lift = np.polyval(PAPER_LIFT, gamma) * qbar * area
    drag = np.polyval(PAPER_DRAG, gamma) * qbar * area
    fit = m.fit_strut_tare(gamma, lift, drag, qbar, area)
    np.testing.assert_allclose(fit.lift_poly, PAPER_LIFT, atol=1e-12)
    np.testing.assert_allclose(fit.drag_poly, PAPER_DRAG, atol=1e-12)
    assert fit.lift_residual_ss < 1e-20 and fit.drag_residual_ss < 1e-20
    assert fit.to_config_dict() == {
        'lift_poly': list(fit.lift_poly),
        'drag_poly': list(fit.drag_poly),
    }
    # With balance noise (±2.5 %), still close, and the residuals say how close.
    rng = np.random.default_rng(7)
    scatter = 1 + 0.01 * rng.standard_normal((2, 45))
    noisy = m.fit_strut_tare(
        np.repeat(gamma, 5),
        np.repeat(lift, 5) * scatter[0],
        np.repeat(drag, 5) * scatter[1],
        np.full(45, qbar),
        area,
    )
    np.testing.assert_allclose(noisy.drag_poly, PAPER_DRAG, atol=0.02)
    np.testing.assert_allclose(noisy.lift_poly, PAPER_LIFT, atol=0.05)
    assert 0.0 < noisy.drag_rms < 0.02
    with pytest.raises(m.Psr2DofError):
        m.fit_strut_tare(gamma[:3], lift[:3], drag[:3], qbar, area)


def test_tare_moment_uses_the_corrected_sign(model: m.Psr2DofModel) -> None:
    c = model.constants
    # At γ = 0 only strut drag acts, pushing aft.
    q0 = 0.5 * c.density * c.speed**2
    assert model.tare_moment(0.0) == pytest.approx(c.r_cp * q0 * c.strut_area * 0.791)
    # It scales with the model's V², and it is what the equations of motion use.
    for state in ([0.2, 0.0, 0.0, 0.0], [0.2, 1.5, 0.1, -0.4]):
        out = model.evaluate(state, 0.0)
        assert model.tare_moment(state[0], state[1]) == pytest.approx(
            out.q_gamma_strut, rel=1e-12)
        assert out.q_gamma_strut == pytest.approx(
            model.tare_moment(state[0]) * (out.V / c.speed) ** 2, rel=1e-12)
    freestream = m.Psr2DofModel(c, model.aero, tare_speed='freestream')
    assert freestream.tare_moment(0.2, 1.5) == pytest.approx(model.tare_moment(0.2), rel=1e-15)


def test_gimbal_angle() -> None:
    assert m.gimbal_angle(0.3, 0.1) == pytest.approx(0.2)
