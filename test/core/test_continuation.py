"""Continuation: a textbook case with a known answer, the estimator's table, the emulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from psr_ros.core.continuation.cycles import continue_cycles, switch_at_hopf
from psr_ros.core.continuation.diagram import bifurcation_diagram
from psr_ros.core.continuation.equilibria import continue_equilibria, first_lyapunov_coefficient
from psr_ros.core.continuation.problems import emulator_problem, estimator_problem
from psr_ros.core.continuation.types import (
    ContinuationOptions,
    ContinuationProblem,
    ContinuationResult,
)
from psr_ros.core.limit_cycle.table import LimitCycleTable, load_table
from psr_ros.paths import config_directory

DEG = math.pi / 180.0

# Bautin normal form in Cartesian form: r' = r (p + B2 r^2 - r^4), phase' = W.
B2, W = 1.0, 2.0


def _bautin(x: np.ndarray, p: float) -> np.ndarray:
    r2 = x[0] * x[0] + x[1] * x[1]
    g = p + B2 * r2 - r2 * r2
    # An equilibrium branch that is not just x = 0 would be nicer, but the point of the case
    # is that every number below is known in closed form.
    return np.stack([g * x[0] - W * x[1], W * x[0] + g * x[1]])


BAUTIN = ContinuationProblem(_bautin, 2, (1.0, 1.0), 0.1, (-1.0, 1.0), 0, 'Bautin')


@pytest.fixture(scope='module')
def bautin() -> ContinuationResult:
    opts = ContinuationOptions(user_parameters=(-0.1, 0.0))
    return bifurcation_diagram(BAUTIN, [0.0, 0.0], -0.5, (-0.5, 0.3), opts)


def test_bautin_hopf_and_cyclic_fold(bautin):
    assert bautin.success, bautin.message
    types = {s.type: s for s in bautin.special_points}
    hopf = types['hopf_subcritical']
    assert abs(hopf.parameter) < 1e-8
    assert hopf.frequency == pytest.approx(W, rel=1e-8)
    # Kuznetsov's l1 with |q| = 1 in these coordinates is 2 B2 / W.
    assert hopf.lyapunov_coefficient == pytest.approx(2.0 * B2 / W, rel=1e-3)
    fold = types['cyclic_fold']
    assert fold.parameter == pytest.approx(-B2**2 / 4.0, abs=1e-8)
    assert fold.amplitude == pytest.approx(math.sqrt(B2 / 2.0), abs=1e-6)


def test_bautin_cycles_and_multipliers(bautin):
    eq, cyc = bautin.branches
    assert eq.kind == 'equilibrium' and cyc.kind == 'cycle'
    assert np.all(eq.stable == (eq.parameter < 0.0))
    for p in (-0.1, 0.0):
        for rho in ((B2 + s * math.sqrt(B2**2 + 4.0 * p)) / 2.0 for s in (1.0, -1.0)):
            if rho <= 0.0:
                continue
            i = np.flatnonzero((cyc.parameter == p) & np.isclose(cyc.amplitude, math.sqrt(rho),
                                                                 rtol=1e-6))
            assert i.size == 1, (p, rho)
            # Non-trivial multiplier exp(T d(r')/dr) = exp(T 2 rho (B2 - 2 rho)).
            mu = math.exp(2.0 * math.pi / W * 2.0 * rho * (B2 - 2.0 * rho))
            assert abs(cyc.spectrum[i[0], 1]) == pytest.approx(mu, rel=1e-4)
            assert abs(cyc.spectrum[i[0], 0] - 1.0) < 1e-6
            assert cyc.stable[i[0]] == (mu < 1.0)
            assert cyc.period[i[0]] == pytest.approx(2.0 * math.pi / W, rel=1e-9)


def test_lyapunov_sign_supercritical():
    def rhs(x: np.ndarray, p: float) -> np.ndarray:
        r2 = x[0] ** 2 + x[1] ** 2
        return np.stack([(p - r2) * x[0] - x[1], x[0] + (p - r2) * x[1]])

    pr = ContinuationProblem(rhs, 2, (1.0, 1.0), 0.1, (-1.0, 1.0))
    assert first_lyapunov_coefficient(pr, [0.0, 0.0], 0.0) == pytest.approx(-2.0, rel=1e-3)


def test_failures_are_reported_not_raised():
    res = continue_equilibria(BAUTIN, [5.0, 5.0], 0.2, options=ContinuationOptions(max_newton=2))
    assert not res.success and not res.branches and 'no equilibrium' in res.message
    res = continue_equilibria(BAUTIN, [0.0, 0.0], -0.5, options=ContinuationOptions(max_steps=3))
    assert not res.success and 'max_steps' in res.message
    with pytest.raises(ValueError):
        ContinuationProblem(_bautin, 2, (1.0,), 0.1, (-1.0, 1.0))


def test_switch_at_hopf_alone(bautin):
    hopf = next(s for s in bautin.special_points if s.type.startswith('hopf'))
    res = switch_at_hopf(BAUTIN, hopf, (-0.5, 0.3), ContinuationOptions())
    assert res.success and res.branches[0].kind == 'cycle'
    assert res.branches[0].status == 'parameter_bound'


# ---- the estimator's tanh-envelope model --------------------------------------------------


@pytest.fixture(scope='module')
def table() -> LimitCycleTable:
    return load_table(config_directory() / 'models' / 'hawk_table1.yaml')


@pytest.fixture(scope='module')
def estimator_diagram(table: LimitCycleTable) -> ContinuationResult:
    setup = estimator_problem(table)
    lo, hi = table.delta_e_range
    opts = ContinuationOptions(user_parameters=tuple(r.delta_e for r in table.rows))
    return bifurcation_diagram(setup.problem, setup.equilibrium_guess(lo), lo, (lo, hi), opts)


def test_estimator_reproduces_table_bifurcations(table, estimator_diagram):
    res = estimator_diagram
    assert res.success, res.message
    found = res.special_points
    for bif in table.bifurcations:
        kind = 'cyclic_fold' if bif.kind == 'fold' else 'hopf'
        near = [s for s in found if s.type.startswith(kind)
                and abs(s.parameter - bif.delta_e) < 0.05 * DEG]
        assert len(near) == 1, (bif, [(s.type, s.parameter / DEG) for s in found])
        if kind == 'hopf':
            # Cycles on the side where the fixed point is stable make a subcritical Hopf.
            want = 'hopf_subcritical' if bif.delta_e == -19.5 * DEG else 'hopf_supercritical'
            assert near[0].type == want
            assert not near[0].smooth  # eigenvalues jump from -2K to +2K
    assert len(found) == len(table.bifurcations)


def test_estimator_reproduces_table_rows(table, estimator_diagram):
    eq = estimator_diagram.branches[0]
    cycles = [b for b in estimator_diagram.branches if b.kind == 'cycle']
    for row in table.rows:
        i = np.flatnonzero(eq.parameter == row.delta_e)
        assert i.size == 1
        assert eq.theta[i[0]] == pytest.approx(row.theta_trim, abs=1e-9)
        assert eq.stable[i[0]] == row.stable[0]
        for amp, stable in zip(row.amplitudes[1:], row.stable[1:]):
            hits = [(b.amplitude[j], b.stable[j]) for b in cycles
                    for j in np.flatnonzero(b.parameter == row.delta_e)
                    if abs(b.amplitude[j] - amp) < 0.01 * amp]
            assert len(hits) == 1, (row.delta_e / DEG, amp / DEG)
            assert hits[0][1] == stable


# ---- the emulator's plant ---------------------------------------------------------------


def test_emulator_matches_ground_truth():
    from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
    from psr_ros.core.rig.config import load_rig_config

    plant = Plant1Dof.from_config(load_rig_config(config_directory() / 'rigs' / 'hawk_1dof.yaml'))
    setup = emulator_problem(plant)
    lo, hi = -25.0 * DEG, 0.0
    res = bifurcation_diagram(setup.problem, setup.equilibrium_guess(lo), lo, (lo, hi))
    assert res.success, res.message
    truth = plant.ground_truth()
    assert len(res.special_points) == len(truth.points)
    for gt in truth.points:
        sp = min(res.special_points, key=lambda s: abs(s.parameter - gt.delta_e))
        assert sp.type == gt.kind
        assert sp.parameter == pytest.approx(gt.delta_e, abs=1e-4 * DEG)
        assert sp.theta == pytest.approx(gt.theta, abs=1e-6)
        assert sp.amplitude == pytest.approx(gt.amplitude, abs=1e-4 * DEG)
        if sp.type.startswith('hopf'):
            assert sp.smooth and sp.criticality_from == 'lyapunov'
    # Every cycle point lies on one of the plant's exact branches, with its stability.
    for b in res.branches[1:]:
        for p, a, st in zip(b.parameter, b.amplitude, b.stable):
            sets = [s for s in truth.sets(float(p)) if s.kind == 'cycle']
            best = min(sets, key=lambda s: abs(s.amplitude - a))
            assert best.amplitude == pytest.approx(a, rel=1e-4)
            assert best.stable == st


def test_continue_cycles_from_a_guess():
    s = np.arange(16) / 16.0
    guess = 1.05 * np.stack([np.cos(2 * math.pi * s), np.sin(2 * math.pi * s)], axis=1)
    res = continue_cycles(BAUTIN, guess, 3.0, 0.0, (-0.5, 0.3))
    assert res.success, res.message
    assert [sp.type for sp in res.special_points] == ['cyclic_fold']
    assert res.special_points[0].parameter == pytest.approx(-0.25, abs=1e-8)
    # One end at the bound, the other where the unstable cycle shrinks onto the origin.
    msg = res.branches[0].message
    assert 'parameter bound' in msg and 'Hopf' in msg


def _peaked(x: np.ndarray, p: float) -> np.ndarray:
    # Equilibrium x0 = 3 - 30 |p|: a corner of about 160 deg in the scaled norm, as a
    # linearly interpolated table makes where a branch peaks between two rows.
    return np.stack([-(x[0] - (3.0 - 30.0 * abs(p))), -x[1]])


def test_a_corner_sharper_than_a_right_angle_is_crossed() -> None:
    problem = ContinuationProblem(_peaked, 2, (1.0, 1.0), 0.1, (-0.2, 0.2), 0, 'peaked')
    result = continue_equilibria(problem, [0.0, 0.0], -0.1, (-0.1, 0.1))
    assert result.success, result.message
    (branch,) = result.branches
    p, x = branch.parameter, branch.states[:, 0]
    assert p.min() == pytest.approx(-0.1) and p.max() == pytest.approx(0.1)
    assert np.allclose(x, 3.0 - 30.0 * np.abs(p), atol=1e-8)


# Rössler system x' = -y - z, y' = x + a y, z' = b + z (x - c), a = b = 0.2: its cycle
# period-doubles near c = 2.83 (the first step of the textbook cascade). The check below is
# independent of the continuation: brute-force integration and the Poincaré section y = 0.
ROSSLER_AB = 0.2


def _rossler(x: np.ndarray, c: float) -> np.ndarray:
    a = b = ROSSLER_AB
    return np.stack([-x[1] - x[2], x[0] + a * x[1], b + x[2] * (x[0] - c)])


ROSSLER = ContinuationProblem(_rossler, 3, (1.0, 1.0, 1.0), 0.1, (1.5, 4.0), 0, 'Rössler')


def _upward(t: float, x: np.ndarray) -> float:
    return x[1]


_upward.direction = 1.0  # type: ignore[attr-defined]


def _section_returns(c: float, x0: np.ndarray, duration: float) -> np.ndarray:
    """States where the orbit from x0 crosses y = 0 upwards (rows x, y, z), in time order."""
    sol = solve_ivp(lambda t, x: _rossler(x, c), (0.0, duration), x0, rtol=1e-10,
                    atol=1e-12, events=_upward)
    return sol.y_events[0]


@pytest.fixture(scope='module')
def rossler_cycles() -> tuple[ContinuationResult, np.ndarray]:
    """The cycle branch through the settled orbit at c = 2.5, and a point of that orbit."""
    c0 = 2.5
    settled = _section_returns(c0, np.array([1.0, 1.0, 0.0]), 300.0)[-1]
    sol = solve_ivp(lambda t, x: _rossler(x, c0), (0.0, 20.0), settled, rtol=1e-10,
                    atol=1e-12, dense_output=True, events=_upward)
    period = float(next(t for t in sol.t_events[0] if t > 1.0))
    profile = sol.sol(period * np.arange(64) / 64).T
    opts = ContinuationOptions(ds=0.05, ds_max=0.2, mesh_points=64)
    return continue_cycles(ROSSLER, profile, period, c0, (2.0, 3.2), opts), settled


def test_period_doubling_is_located_where_the_orbit_doubles(
        rossler_cycles: tuple[ContinuationResult, np.ndarray]) -> None:
    res, settled = rossler_cycles
    assert res.success, res.message
    pds = [sp for sp in res.special_points if sp.type == 'period_doubling']
    assert len(pds) == 1
    c_pd = pds[0].parameter
    assert 2.7 < c_pd < 2.95
    # Below it the section's two alternating return points merge (the alternation decays),
    # above it they stay apart.
    def alternation(c: float) -> np.ndarray:
        x = _section_returns(c, settled, 400.0)[:, 0]
        return np.abs(np.diff(x))[-21:]

    below, above = alternation(c_pd - 0.15), alternation(c_pd + 0.1)
    assert below[-1] < 0.01 and below[-1] < 0.3 * below[0]
    assert above[-1] > 0.1 and above[-1] == pytest.approx(above[0], rel=0.05)
    # The branch loses stability there: stable below, unstable above.
    b = res.branches[0]
    assert np.all(b.stable[b.parameter < c_pd - 0.01])
    assert not np.any(b.stable[b.parameter > c_pd + 0.01])


def test_floquet_multiplier_matches_the_section_map(
        rossler_cycles: tuple[ContinuationResult, np.ndarray]) -> None:
    res, settled = rossler_cycles
    b = res.branches[0]
    i = int(np.argmin(np.abs(b.parameter - 2.5)))
    c = float(b.parameter[i])
    # The critical multiplier from the continuation's monodromy matrix ...
    mu = b.spectrum[i][np.argmin(b.spectrum[i].real)].real
    # ... against the decay of a kick across successive section returns (the other
    # nontrivial multiplier is negligible for this strongly contracting flow).
    fixed = _section_returns(c, settled, 300.0)[-1]
    kicked = fixed + np.array([0.02, 0.0, 0.0])
    x = _section_returns(c, kicked, 60.0)[:, 0]
    d = x - _section_returns(c, fixed, 60.0)[: x.size, 0]
    ratios = d[3:8] / d[2:7]
    assert mu == pytest.approx(float(np.median(ratios)), abs=0.02)
    assert -1.0 < mu < -0.5
