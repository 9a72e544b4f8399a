"""Ground truth of the Stuart-Landau and tanh-envelope test plants against an independent
noise-free integration: the equations are written out here from the rig YAML's numbers (or
the model table's sets), integrated with solve_ivp, and compared with ``ground_truth()``."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp
from scipy.interpolate import PchipInterpolator

from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record
from psr_ros.core.limit_cycle.table import load_table
from psr_ros.core.rig.config import load_rig_config

DEG = math.pi / 180.0
ROOT = Path(__file__).resolve().parents[2]
RIGS = ROOT / 'config' / 'rigs'

Growth = Callable[[float], float]  # g(|z|), 1/s, at one δe


def _section(name: str) -> dict[str, Any]:
    return yaml.safe_load((RIGS / f'{name}.yaml').read_text(encoding='utf-8'))['rig'][
        'plant_1dof']


def _gt(name: str) -> Any:
    return plant_from_config(load_rig_config(RIGS / f'{name}.yaml')).ground_truth()


def _omega(sec: dict[str, Any], delta_e: float) -> float:
    """ω(δe) from the YAML knots, PCHIP, held beyond the ends (rad/s)."""
    x = np.radians(sec['delta_e_deg'][::-1])
    d = float(np.clip(delta_e, x[0], x[-1]))
    return float(PchipInterpolator(x, sec['omega'][::-1])(d))


def _sl_growth(sec: dict[str, Any], delta_e: float) -> Growth:
    """The normal form's g(a) at δe, from the YAML's numbers (all converted here)."""
    m = sec['growth_slope_per_deg'] / DEG  # 1/(s rad)
    hopf = sec['hopf_deg'] * DEG
    if sec['criticality'] == 'supercritical':
        side = 1.0 if sec['cycles_on'] == 'higher' else -1.0
        mu = side * m * (delta_e - hopf)
        ell = m / (sec['onset_gain_deg2_per_deg'] * DEG)  # A² = (m/ℓ) |δe − δe_H|
        return lambda a: mu - ell * a * a
    fold = sec['fold_deg'] * DEG
    mu = m * (delta_e - hopf) * (1.0 if fold < hopf else -1.0)
    mu_f = -m * abs(fold - hopf)
    r_f = (sec['fold_amplitude_deg'] * DEG) ** 2
    b, c = -2.0 * mu_f / r_f, -mu_f / r_f**2  # g = μ + bR − cR² has a double root at R_f
    return lambda a: mu + b * a * a - c * a**4


def _tanh_growth(delta_e: float) -> Growth:
    """Ψ'/Ψ of the logistic envelope law between the table's sets at δe (A_u rule)."""
    table = load_table(ROOT / 'config' / 'models' / 'hawk_table1.yaml')
    prm = table.parameters_at(delta_e)
    n = int(prm.sets.count[0])
    amps = prm.sets.amplitudes[0, :n].tolist()
    stable = prm.sets.stable[0, :n].tolist()
    k = float(prm.k[0])

    def g(a: float) -> float:
        j = max(i for i in range(n) if amps[i] <= a)
        if j == n - 1:
            return 0.0
        lo, hi = amps[j], amps[j + 1]
        target, origin = (lo, hi) if stable[j] else (hi, lo)
        delta = 0.5 * (origin - target)
        dpsi = (k / delta) * (a - target) * (a - origin)  # Ψ' of the corrected Eq. 21
        return dpsi / a if a > 0.0 else -(k / delta) * (target + origin)

    return g


def _amplitude(g: Growth, omega: float, a0: float, duration: float,
               ) -> tuple[np.ndarray, np.ndarray]:
    """|z|(t) of ż = (g(|z|) + iω) z from z = a0 (solve_ivp, tight tolerances)."""
    def rhs(_t: float, s: np.ndarray) -> list[float]:
        x, y = s
        gg = g(math.hypot(x, y))
        return [gg * x - omega * y, omega * x + gg * y]

    t = np.linspace(0.0, duration, 401)
    sol = solve_ivp(rhs, (0.0, duration), [a0, 0.0], t_eval=t, rtol=1e-10, atol=1e-14,
                    method='DOP853')
    return t, np.hypot(sol.y[0], sol.y[1])


def _cycle(gt: Any, delta_e: float, branch: str) -> float:
    return float(gt.branch_amplitude(branch, delta_e))


def _growth_rate(g: Growth, omega: float, duration: float) -> float:
    """Exponential rate of a 1e-6 rad disturbance of the fixed point, 1/s."""
    t, a = _amplitude(g, omega, 1e-6, duration)
    return float(np.polyfit(t, np.log(a), 1)[0])


# ---- Stuart-Landau, supercritical ---------------------------------------------------------------

def test_supercritical_cycle_amplitudes() -> None:
    sec, gt = _section('stuart_landau_super'), _gt('stuart_landau_super')
    for d in (-10.0, -12.0, -15.0, -25.0):
        de = d * DEG
        want = _cycle(gt, de, 'large')
        g = _sl_growth(sec, de)
        for start in (0.3, 2.0):
            _, a = _amplitude(g, _omega(sec, de), start * want, 40.0)
            assert a[-1] == pytest.approx(want, rel=1e-6), (d, start)
        assert float(gt.omega(de)) == pytest.approx(_omega(sec, de), rel=1e-12)
    # Square-root law through the configured Hopf.
    de = np.array([-10.0, -11.0, -13.0]) * DEG
    a2 = (gt.branch_amplitude('large', de) / DEG) ** 2
    slope, icpt = np.polyfit(de / DEG, a2, 1)
    assert -icpt / slope == pytest.approx(sec['hopf_deg'], abs=1e-9)
    assert np.isnan(_cycle(gt, -9.0 * DEG, 'large'))


def test_supercritical_fixed_point_rate_changes_sign_at_the_hopf() -> None:
    sec, gt = _section('stuart_landau_super'), _gt('stuart_landau_super')
    hopf = sec['hopf_deg']
    (point,) = gt.points
    assert (point.kind, point.delta_e) == ('hopf_supercritical', pytest.approx(hopf * DEG))
    assert gt.hysteresis is None
    for d in (hopf + 0.3, hopf + 0.05, hopf - 0.05, hopf - 0.3):
        de = d * DEG
        rate = _growth_rate(_sl_growth(sec, de), _omega(sec, de), 20.0)
        fixed = gt.sets(de)[0]
        assert fixed.kind == 'fixed_point' and fixed.stable == (d > hopf)
        assert rate == pytest.approx(-fixed.rate, rel=1e-4)
        assert (rate < 0.0) == (d > hopf)


# ---- Stuart-Landau, subcritical ----------------------------------------------------------------

def test_subcritical_cycles_and_basins() -> None:
    sec, gt = _section('stuart_landau_sub'), _gt('stuart_landau_sub')
    assert [(p.kind, round(p.delta_e / DEG, 9)) for p in gt.points] == [
        ('hopf_subcritical', sec['hopf_deg']), ('cyclic_fold', sec['fold_deg'])]
    assert gt.hysteresis == pytest.approx((sec['fold_deg'] * DEG, sec['hopf_deg'] * DEG))
    for d in (-12.5, -13.0, -13.9):  # inside the band: trim S, unstable cycle, stable cycle
        de = d * DEG
        a_u, a_s = _cycle(gt, de, 'large_unstable'), _cycle(gt, de, 'large_stable')
        assert 0.0 < a_u < a_s
        g, om = _sl_growth(sec, de), _omega(sec, de)
        assert g(a_u) == pytest.approx(0.0, abs=1e-9) and g(a_s) == pytest.approx(0.0, abs=1e-9)
        _, inside = _amplitude(g, om, 0.98 * a_u, 200.0)
        _, outside = _amplitude(g, om, 1.02 * a_u, 200.0)
        assert inside[-1] < 1e-3 * a_u
        assert outside[-1] == pytest.approx(a_s, rel=1e-6)
    for d in (-11.0, -5.0, 0.0):  # above the Hopf: only the large cycle
        de = d * DEG
        _, a = _amplitude(_sl_growth(sec, de), _omega(sec, de), 1e-3, 100.0)
        assert a[-1] == pytest.approx(_cycle(gt, de, 'large_stable'), rel=1e-6)
        assert [s.branch for s in gt.attractors(de)] == ['large_stable']


def test_subcritical_fold() -> None:
    sec, gt = _section('stuart_landau_sub'), _gt('stuart_landau_sub')
    fold = sec['fold_deg']
    a_f = sec['fold_amplitude_deg'] * DEG
    assert gt.points[-1].amplitude == pytest.approx(a_f)
    # Just inside the band the large cycle survives near the fold amplitude; just outside it
    # does not exist, and the state falls through the fold's ghost to the trim.
    de_in, de_out = (fold + 0.02) * DEG, (fold - 0.02) * DEG
    _, a = _amplitude(_sl_growth(sec, de_in), _omega(sec, de_in), 1.3 * a_f, 200.0)
    assert a[-1] == pytest.approx(_cycle(gt, de_in, 'large_stable'), rel=1e-6)
    assert a[-1] == pytest.approx(a_f, rel=0.1)
    _, a = _amplitude(_sl_growth(sec, de_out), _omega(sec, de_out), 1.3 * a_f, 200.0)
    assert a[-1] < 1e-3 * a_f
    assert [s.branch for s in gt.attractors(de_out)] == ['trim']
    # A quasi-static sweep through the band jumps at the fold going down, at the Hopf going up.
    down = np.arange(-10.0, -16.0, -0.01) * DEG
    amp, _ = gt.sweep(down)
    assert down[np.argmax(amp == 0.0)] / DEG == pytest.approx(fold, abs=0.011)
    amp, _ = gt.sweep(down[::-1])
    assert down[::-1][np.argmax(amp > 0.0)] / DEG == pytest.approx(sec['hopf_deg'], abs=0.011)


def test_delta_e_at_amplitude_inverts_the_cycle_branches() -> None:
    sec, gt = _section('stuart_landau_sub'), _gt('stuart_landau_sub')
    lo, hi = -20.0 * DEG, 0.0
    for branch, amplitude in (('large_unstable', 2.0), ('large_stable', 5.0),
                              ('large_stable', 7.0)):
        a = amplitude * DEG
        found = gt.delta_e_at_amplitude(branch, a, lo, hi)
        assert found.size == 1, (branch, amplitude, found / DEG)
        # There the written equation has a cycle of that amplitude (to the grid's resolution).
        growth = _sl_growth(sec, float(found[0]))
        slope = abs(growth(1.01 * a) - growth(0.99 * a)) / (0.02 * a)
        assert abs(growth(a)) / slope < 1e-3 * a
    # The unstable cycle stays below the fold's amplitude; a range without the branch is empty.
    assert gt.delta_e_at_amplitude('large_unstable', 4.5 * DEG, lo, hi).size == 0
    assert gt.delta_e_at_amplitude('large_unstable', 2.0 * DEG, -11.0 * DEG, hi).size == 0


def test_subcritical_fixed_point_rate_changes_sign_at_the_hopf() -> None:
    sec, gt = _section('stuart_landau_sub'), _gt('stuart_landau_sub')
    hopf = sec['hopf_deg']
    for d in (hopf + 0.1, hopf - 0.1):
        de = d * DEG
        rate = _growth_rate(_sl_growth(sec, de), _omega(sec, de), 20.0)
        assert rate == pytest.approx(-gt.sets(de)[0].rate, rel=1e-4)
        assert (rate > 0.0) == (d > hopf) == (not bool(gt.fixed_point_stable(de)))


# ---- tanh envelope ------------------------------------------------------------------------------

TABLE1_SETS = {  # δe (deg): [(amplitude deg, stable)] of the table's rows, the trim first
    0.0: [(0.0, False), (2.0, True)],
    -5.0: [(0.0, True)],
    -10.0: [(0.0, False), (0.9, True)],
    -15.0: [(0.0, False), (5.5, True)],
    -20.0: [(0.0, True), (3.6, False), (6.4, True)],
    -25.0: [(0.0, True)],
}


def test_tanh_envelope_points_are_the_tables() -> None:
    gt = _gt('hawk_tanh_envelope')
    got = [(p.kind, p.branch, round(p.delta_e / DEG, 9), round(p.amplitude / DEG, 9))
           for p in gt.points]
    assert got == [('hopf_supercritical', 'small', -2.5, 0.0),
                   ('hopf_supercritical', 'large', -8.0, 0.0),
                   ('hopf_subcritical', 'large', -19.5, 0.0),
                   ('cyclic_fold', 'large', -21.0, 5.0)]
    assert gt.hysteresis == pytest.approx((-21.0 * DEG, -19.5 * DEG))
    for d, sets in TABLE1_SETS.items():
        assert [(round(s.amplitude / DEG, 9), s.stable) for s in gt.sets(d * DEG)] == sets


def test_tanh_envelope_cycles_by_integration() -> None:
    gt = _gt('hawk_tanh_envelope')
    for d, sets in TABLE1_SETS.items():
        de = d * DEG
        om = float(gt.omega(de))
        g = _tanh_growth(de)
        for amp, stable in sets[1:]:
            a = amp * DEG
            ts, lo = _amplitude(g, om, 0.9 * a, 40.0)
            _, hi = _amplitude(g, om, 1.1 * a, 40.0)
            if stable:  # attracts from both sides at the rate 2K
                assert lo[-1] == pytest.approx(a, rel=1e-6) and hi[-1] == pytest.approx(a, rel=1e-6)
                rate = -np.polyfit(ts[:100], np.log(np.abs(lo[:100] - a)), 1)[0]
                (cyc,) = [s for s in gt.sets(de) if s.amplitude == pytest.approx(a)]
                assert rate == pytest.approx(cyc.rate, rel=0.02)
            else:  # repels to the neighbouring sets
                assert lo[-1] < 1e-3 * a and hi[-1] == pytest.approx(6.4 * DEG, rel=1e-6)


def test_tanh_envelope_fixed_point_rate_changes_sign_at_the_hopfs() -> None:
    gt = _gt('hawk_tanh_envelope')
    for hopf in (-2.5, -8.0, -19.5):
        for d in (hopf + 0.1, hopf - 0.1):
            de = d * DEG
            rate = _growth_rate(_tanh_growth(de), float(gt.omega(de)), 2.0)
            fixed = gt.sets(de)[0]
            assert rate == pytest.approx(-fixed.rate, rel=1e-3)
            assert (rate > 0.0) == (not fixed.stable)
        assert gt.sets((hopf + 0.1) * DEG)[0].stable != gt.sets((hopf - 0.1) * DEG)[0].stable


def test_tanh_envelope_fold() -> None:
    gt = _gt('hawk_tanh_envelope')
    de_in, de_out = -20.98 * DEG, -21.02 * DEG
    a_in = _cycle(gt, de_in, 'large_stable')
    assert a_in == pytest.approx(5.0 * DEG, rel=0.1)
    _, a = _amplitude(_tanh_growth(de_in), float(gt.omega(de_in)), 1.2 * a_in, 30.0)
    assert a[-1] == pytest.approx(a_in, rel=1e-6)
    _, a = _amplitude(_tanh_growth(de_out), float(gt.omega(de_out)), 1.2 * a_in, 30.0)
    assert a[-1] < 1e-3 * a_in
    assert np.isnan(_cycle(gt, de_out, 'large_stable'))


# ---- the plants follow these equations -----------------------------------------------------

@pytest.mark.parametrize(('name', 'delta_e', 'start'), [
    ('stuart_landau_super', -15.0, 0.4),
    ('stuart_landau_sub', -13.0, 2.5),
    ('hawk_tanh_envelope', -20.0, 3.0),
])
def test_noise_free_plant_is_the_written_equation(name: str, delta_e: float,
                                                  start: float) -> None:
    rig = load_rig_config(RIGS / f'{name}.yaml')
    gt = _gt(name)
    de = delta_e * DEG
    g = _sl_growth(_section(name), de) if name.startswith('stuart') else _tanh_growth(de)
    om = float(gt.omega(de))
    trim = float(gt.trim(de))
    # Start at θ = trim + a0, y = 0 (so q = g(a0) a0), and integrate both ways for 10 s.
    a0 = start * DEG
    rec = simulate_record(SweepProfile.steps([de], 10.0), rig, turbulence=False,
                          sensors=False, servo=False, process_noise=False,
                          initial_state=(trim + a0, g(a0) * a0))

    def rhs(_t: float, s: np.ndarray) -> list[float]:
        x, y = s
        gg = g(math.hypot(x, y))
        return [gg * x - om * y, om * x + gg * y]

    sol = solve_ivp(rhs, (0.0, 10.0), [a0, 0.0], t_eval=rec.t, rtol=1e-11, atol=1e-14,
                    method='DOP853')
    assert np.max(np.abs(rec.theta_true - trim - sol.y[0])) < 1e-5  # RK4 at 100 Hz
    q = np.array([g(math.hypot(x, y)) * x - om * y for x, y in sol.y.T])
    assert np.max(np.abs(rec.q_true - q)) < 1e-4
