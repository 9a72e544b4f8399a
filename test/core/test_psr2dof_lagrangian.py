"""An independent oracle for the 2-DOF equations of motion, derived symbolically.

The equations are rebuilt here from Gatto 2009, "Application of a pendulum support test rig
for aircraft stability derivative estimation", term by term: positions (Eq. 1), their rates
(Eq. 2), kinetic and potential energy (Eqs. 3-5), Lagrange's equations (Eqs. 6-7), the model's
airspeed (Eq. 8), the generalised forces of the model and strut loads (Eqs. 8 and 10-13) by
virtual work, and the aerodynamic model (Eq. 14). sympy differentiates; nothing is taken from
``psr_ros.core.derivatives.psr2dof`` but the rig's numbers. The hand-written right-hand side and its
sensitivities must agree with the oracle on thousands of random states to 1e-10.

Each deliberate departure from the printed paper is a named switch of ``Departures``; the
defaults are the project's (corrected) equations, and every switch is shown to matter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sympy as sp

from psr_ros.core.derivatives.psr2dof import AERO_KEYS, Psr2DofConstants, Psr2DofModel
from psr_ros.core.rig.config import load_rig_config

RIG = Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'm2370_2dof.yaml'
N_STATES = 4000
RTOL = 1e-10

# Every term exercised: derivatives away from the shipped defaults, none of them zero.
AERO = {
    'CL0': -0.087, 'CLV': 0.3, 'CLa': 2.9, 'CLq': 2.5, 'CLe': 0.30,
    'Cm0': 0.01, 'CmV': -0.05, 'Cma': -0.18, 'Cmq': -3.0, 'Cme': -0.50,
    'CD0': 0.070, 'k': 0.25, 'alpha_ref': -0.0279253, 'delta_e_ref': -0.0279253,
}


@dataclass(frozen=True)
class Departures:
    """Where the project's equations deliberately depart from the printed paper.

    Attributes:
        PRINTED_HEAVE_FORCE_SIGN: Use the printed brackets of Eqs. 8, 11 and 12,
            ``[C_L sin γ - C_D cos γ]``, which make drag pull the model upstream. False: the
            generalised force is the virtual work of the loads.
        WIND_AXES: Resolve the model's lift and drag along and across its relative wind
            (which the rig's own motion tilts by γ_fp). False: in tunnel axes, as the
            printed brackets do.
        DELTA_V_OVER_V0: Normalise ΔV by V_o in Eq. 14, so that C_LV and C_mV are derivatives
            about the reference condition. False: by the local V, as printed.
    """

    PRINTED_HEAVE_FORCE_SIGN: bool = False
    WIND_AXES: bool = True
    DELTA_V_OVER_V0: bool = True


@dataclass(frozen=True)
class Oracle:
    """Lambdified equations of motion: the heave residual and the explicit pitch equation.

    ``heave(x, γ̈, p)`` is Lagrange's γ equation, left minus right side, which holds
    implicitly in γ̈ (α̇ contains γ̈); ``pitch(x, γ̈, p)`` is θ̈. ``x`` = (γ, γ̇, θ, θ̇, η),
    ``p`` the ``AERO_KEYS`` values; the ``d_*`` functions return gradients with respect to
    (x, p), the ``*_gdd`` ones the partial derivative in γ̈.
    """

    heave: Callable[..., Any]
    heave_gdd: Callable[..., Any]
    pitch: Callable[..., Any]
    pitch_gdd: Callable[..., Any]
    d_heave: Callable[..., Any] | None
    d_pitch: Callable[..., Any] | None


def derive(c: Psr2DofConstants, dep: Departures, with_gradients: bool) -> Oracle:
    """Derive the equations of motion of the rig with constants ``c`` (Gatto Eqs. 1-14)."""
    t = sp.Symbol('t')
    gamma = sp.Function('gamma')(t)
    theta = sp.Function('theta')(t)
    eta = sp.Symbol('eta')
    p = {name: sp.Symbol(name) for name in AERO_KEYS}
    num = sp.Float
    r, r_st, r_cp = num(c.r), num(c.r_st), num(c.r_cp)
    m_mod, m_st, m_cb = num(c.mass_model), num(c.mass_strut), num(c.mass_cb)
    x_cb, z_cb, g = num(c.cb_x), num(c.cb_z), num(c.gravity)
    i_yy, area, chord, area_st = num(c.pitch_inertia), num(c.wing_area), num(c.chord), \
        num(c.strut_area)
    rho, v_o = num(c.density), num(c.speed)

    # Eq. 1 (the counterbalance at (-x, z) when γ = 0).
    r_cb = sp.sqrt(x_cb**2 + z_cb**2)
    phi = sp.atan2(x_cb, z_cb)
    pos_mod = sp.Matrix([-r * sp.sin(gamma), -r * sp.cos(gamma)])
    pos_st = sp.Matrix([-r_st * sp.sin(gamma), -r_st * sp.cos(gamma)])
    pos_cb = sp.Matrix([-r_cb * sp.sin(phi - gamma), r_cb * sp.cos(phi - gamma)])
    pos_cp = sp.Matrix([-r_cp * sp.sin(gamma), -r_cp * sp.cos(gamma)])
    # Eqs. 2-5: point masses (the strut's as the paper and the code model it), the model's
    # pitch inertia about its gimbal, potential zero at pivot height.
    vel_mod, vel_st, vel_cb = (pos.diff(t) for pos in (pos_mod, pos_st, pos_cb))
    kinetic = (m_mod * vel_mod.dot(vel_mod) + m_cb * vel_cb.dot(vel_cb)
               + m_st * vel_st.dot(vel_st) + i_yy * theta.diff(t)**2) / 2
    potential = g * (m_mod * pos_mod[1] + m_cb * pos_cb[1] + m_st * pos_st[1])
    lagrangian = kinetic - potential

    # Eq. 8: the model's airspeed V = sqrt((V_o + Ẋ_mod)² + Ż_mod²); the air moves past the
    # model along -(u, w). α of the inverted model is θ plus the relative wind's angle.
    u = v_o + vel_mod[0]
    w = vel_mod[1]
    speed = sp.sqrt(u**2 + w**2)
    alpha = theta + sp.atan2(w, u)
    q = theta.diff(t)
    alpha_dot = alpha.diff(t)
    # Eq. 14.
    dv = (speed - v_o) / (v_o if dep.DELTA_V_OVER_V0 else speed)
    rate = (q + alpha_dot) * chord / (2 * speed)
    d_alpha = alpha - p['alpha_ref']
    d_eta = eta - p['delta_e_ref']
    cl = p['CL0'] + p['CLV'] * dv + p['CLa'] * d_alpha + p['CLq'] * rate + p['CLe'] * d_eta
    cm = p['Cm0'] + p['CmV'] * dv + p['Cma'] * d_alpha + p['Cmq'] * rate + p['Cme'] * d_eta
    cd = p['CD0'] + p['k'] * cl**2
    qbar = rho * speed**2 / 2
    # Load directions: drag along the air's motion past the body, lift 90 deg from it towards
    # the tunnel floor (the inverted model's lift). The strut tare was measured static in the
    # freestream, so its lift and drag are in tunnel axes.
    downstream = sp.Matrix([-1, 0])
    floor = sp.Matrix([0, -1])
    if dep.WIND_AXES:
        drag_dir = -sp.Matrix([u, w]) / speed
        lift_dir = sp.Matrix([-drag_dir[1], drag_dir[0]])
    else:
        drag_dir, lift_dir = downstream, floor
    force_mod = qbar * area * (cd * drag_dir + cl * lift_dir)
    cl_st = sp.Poly(c.lift_poly, gamma).as_expr()
    cd_st = sp.Poly(c.drag_poly, gamma).as_expr()
    # Eq. 12: the tare at the same V as the model's loads.
    force_st = qbar * area_st * (cd_st * downstream + cl_st * floor)
    # Eq. 10: generalised forces by virtual work (the printed brackets have the opposite sign).
    sign = -1 if dep.PRINTED_HEAVE_FORCE_SIGN else 1
    q_gamma = sign * (force_mod.dot(pos_mod.diff(gamma)) + force_st.dot(pos_cp.diff(gamma)))
    q_theta = qbar * area * chord * cm  # Eq. 13

    # Eq. 6.
    def lagrange(coord: Any) -> Any:
        return lagrangian.diff(coord.diff(t)).diff(t) - lagrangian.diff(coord)

    heave = lagrange(gamma) - q_gamma
    pitch_lhs = lagrange(theta)
    names = sp.symbols('g gd th q gdd tdd')
    g_s, gd_s, th_s, q_s, gdd_s, tdd_s = names
    to_symbols = [(gamma.diff(t, 2), gdd_s), (theta.diff(t, 2), tdd_s),
                  (gamma.diff(t), gd_s), (theta.diff(t), q_s), (gamma, g_s), (theta, th_s)]
    heave = heave.subs(to_symbols)
    # I_yy θ̈ = Q_θ: the θ equation is linear in θ̈ with the pitch inertia alone in front of
    # it (no γ-θ inertial coupling), so θ̈ is explicit.
    pitch_residual = sp.expand((pitch_lhs - q_theta).subs(to_symbols), deep=False)
    inertia = pitch_residual.diff(tdd_s)
    assert not inertia.free_symbols and float(inertia) == pytest.approx(c.pitch_inertia)
    pitch = -pitch_residual.subs(tdd_s, 0) / inertia
    assert not heave.has(tdd_s)

    inputs = [g_s, gd_s, th_s, q_s, eta]
    params = [p[n] for n in AERO_KEYS]
    args = [*inputs, gdd_s, *params]

    def fn(expr: Any) -> Callable[..., Any]:
        return sp.lambdify(args, expr, modules='numpy', cse=True)

    d_heave = d_pitch = None
    if with_gradients:
        wrt = [*inputs, *params]
        d_heave = fn([heave.diff(v) for v in wrt])
        d_pitch = fn([pitch.diff(v) for v in wrt])
    return Oracle(heave=fn(heave), heave_gdd=fn(heave.diff(gdd_s)), pitch=fn(pitch),
                  pitch_gdd=fn(pitch.diff(gdd_s)), d_heave=d_heave, d_pitch=d_pitch)


def solve(oracle: Oracle, x: np.ndarray, p: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """γ̈ by Newton on the implicit heave equation, then θ̈; arrays over the states."""
    gdd = np.zeros(x.shape[1])
    for _ in range(30):
        step = oracle.heave(*x, gdd, *p) / oracle.heave_gdd(*x, gdd, *p)
        gdd = gdd - step
        if np.max(np.abs(step)) <= 1e-15 * max(1.0, float(np.max(np.abs(gdd)))):
            break
    return gdd, oracle.pitch(*x, gdd, *p)


def broadcast(values: list[Any], n: int) -> np.ndarray:
    """lambdify returns constants as scalars: give every gradient entry the states' length."""
    return np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in values])


def relative_error(value: np.ndarray, truth: np.ndarray) -> float:
    """Worst |value - truth| over the states, relative to the largest |truth| of that entry.

    Per entry (the last axis runs over the states), so that an entry that crosses zero is
    judged against its own size, not against zero.
    """
    scale = np.max(np.abs(truth), axis=-1, keepdims=True)
    scale = np.where(scale > 0.0, scale, 1.0)
    return float(np.max(np.abs(value - truth) / scale))


@pytest.fixture(scope='module')
def constants() -> Psr2DofConstants:
    return Psr2DofConstants.from_config(load_rig_config(RIG))


@pytest.fixture(scope='module')
def oracle(constants: Psr2DofConstants) -> Oracle:
    return derive(constants, Departures(), with_gradients=True)


@pytest.fixture(scope='module')
def states() -> np.ndarray:
    """Random states and tailplane angles well beyond an impulse response's range."""
    rng = np.random.default_rng(2009)
    low = np.array([-0.6, -1.5, -0.5, -2.0, -0.35])
    high = -low
    return rng.uniform(low, high, size=(N_STATES, 5)).T


def test_right_hand_side_matches_the_lagrangian(oracle: Oracle, constants: Psr2DofConstants,
                                                 states: np.ndarray) -> None:
    model = Psr2DofModel(constants, AERO)
    p = [AERO[n] for n in AERO_KEYS]
    gdd, tdd = solve(oracle, states, p)
    f = model.derivatives(states[:4], states[4])
    assert relative_error(f[1], gdd) < RTOL
    assert relative_error(f[3], tdd) < RTOL
    # The emulator's scalar path is the same equations.
    scalar = np.array([model.derivatives(states[:4, i], states[4, i]) for i in range(200)]).T
    assert relative_error(scalar[1], gdd[:200]) < RTOL
    assert relative_error(scalar[3], tdd[:200]) < RTOL


def test_sensitivities_match_the_lagrangian(oracle: Oracle, constants: Psr2DofConstants,
                                            states: np.ndarray) -> None:
    model = Psr2DofModel(constants, AERO)
    p = [AERO[n] for n in AERO_KEYS]
    n = states.shape[1]
    gdd, _ = solve(oracle, states, p)
    assert oracle.d_heave is not None and oracle.d_pitch is not None
    d_heave = broadcast(oracle.d_heave(*states, gdd, *p), n)
    d_pitch = broadcast(oracle.d_pitch(*states, gdd, *p), n)
    # Implicit function theorem on the heave equation, then the chain rule into θ̈.
    d_gdd = -d_heave / oracle.heave_gdd(*states, gdd, *p)
    d_tdd = d_pitch + oracle.pitch_gdd(*states, gdd, *p) * d_gdd
    sens = model.sensitivities(states[:4], states[4], AERO_KEYS)
    got_gdd = np.concatenate([sens.a[1], sens.b_delta_e[1][None], sens.b_aero[1]])
    got_tdd = np.concatenate([sens.a[3], sens.b_delta_e[3][None], sens.b_aero[3]])
    assert relative_error(got_gdd, d_gdd) < RTOL
    assert relative_error(got_tdd, d_tdd) < RTOL
    # The kinematic rows: d γ/dt = γ̇, d θ/dt = θ̇.
    np.testing.assert_array_equal(sens.a[0], np.eye(4)[1][:, None] * np.ones(n))
    np.testing.assert_array_equal(sens.a[2], np.eye(4)[3][:, None] * np.ones(n))
    # The linearisation the mode analysis uses is the same.
    a, b = model.jacobian(states[:4, 0], states[4, 0])
    np.testing.assert_array_equal(a, sens.a[:, :, 0])
    np.testing.assert_array_equal(b, sens.b_delta_e[:, 0])


def test_oracle_rejects_a_tare_at_the_freestream(oracle: Oracle, constants: Psr2DofConstants,
                                                 states: np.ndarray) -> None:
    # The check can fail: the tare at ½ρV_o² (the model's former default) is not the paper's.
    p = [AERO[n] for n in AERO_KEYS]
    gdd, _ = solve(oracle, states, p)
    for speed in ('freestream', 'strut_cp'):
        other = Psr2DofModel(constants, AERO, tare_speed=speed)
        assert relative_error(other.derivatives(states[:4], states[4])[1], gdd) > 1e-4, speed


@pytest.mark.parametrize('switch', ['PRINTED_HEAVE_FORCE_SIGN', 'WIND_AXES', 'DELTA_V_OVER_V0'])
def test_every_departure_from_the_printed_paper_matters(constants: Psr2DofConstants,
                                                         states: np.ndarray,
                                                         switch: str) -> None:
    # Flipping any one switch back to the printed paper gives equations the model does not
    # integrate, so each switch is a real departure (and the oracle sees it).
    flipped = replace(Departures(), **{switch: not getattr(Departures(), switch)})
    printed = derive(constants, flipped, with_gradients=False)
    model = Psr2DofModel(constants, AERO)
    p = [AERO[n] for n in AERO_KEYS]
    gdd, tdd = solve(printed, states, p)
    f = model.derivatives(states[:4], states[4])
    assert max(relative_error(f[1], gdd), relative_error(f[3], tdd)) > 1e-6
