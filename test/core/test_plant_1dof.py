"""Tests of the 1-DOF Hawk plant: designed attractors, bifurcations, turbulence and sensors."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from psr_ros.core.emulation.plant_energy_radius import (
    Gust,
    Plant1Dof,
    SensorModel,
    TunnelTurbulence,
    quantise,
)
from psr_ros.core.rig.config import RigConfig, RigConfigError, load_rig_config, rig_config_from_dict

DEG = math.pi / 180.0
HAWK = Path(__file__).resolve().parents[2] / 'config' / 'rigs' / 'hawk_1dof.yaml'
DT = 0.01  # the rig's 100 Hz


@pytest.fixture(scope='module')
def cfg() -> RigConfig:
    return load_rig_config(HAWK)


@pytest.fixture(scope='module')
def plant(cfg: RigConfig) -> Plant1Dof:
    return Plant1Dof.from_config(cfg)


def _radius(plant: Plant1Dof, x: np.ndarray, delta_e: Any) -> np.ndarray:
    """Energy radius about the trim (= cycle amplitude on a cycle), rad."""
    return np.hypot(x[0] - plant.trim(delta_e), x[1] / plant.omega(delta_e))


# Table 1 (reconstructed): δe, trim, [(amplitude, stable)], ω; all deg except ω (rad/s).
TABLE1 = [
    (0.0, 5.3, [(0.0, False), (2.0, True)], 5.8),
    (-5.0, 12.5, [(0.0, True)], 6.2),
    (-10.0, 18.5, [(0.0, False), (0.9, True)], 7.7),
    (-15.0, 20.9, [(0.0, False), (5.5, True)], 8.6),
    (-20.0, 22.8, [(0.0, True), (3.6, False), (6.4, True)], 8.6),
    (-25.0, 25.6, [(0.0, True)], 8.6),
]


def test_ground_truth_reproduces_table1(plant: Plant1Dof) -> None:
    gt = plant.ground_truth()
    for de, trim, sets, omega in TABLE1:
        got = gt.sets(de * DEG)
        assert [(round(s.amplitude / DEG, 6), s.stable) for s in got] == \
            [(pytest.approx(a, abs=1e-6), st) for a, st in sets], de
        assert float(gt.trim(de * DEG)) == pytest.approx(trim * DEG, abs=1e-9)
        assert float(gt.omega(de * DEG)) == pytest.approx(omega, abs=1e-9)
        # Stabilities alternate outwards and the outermost set attracts (bounded far field).
        flags = [s.stable for s in got]
        assert all(a != b for a, b in zip(flags, flags[1:])) and flags[-1]


def test_bifurcation_points(plant: Plant1Dof) -> None:
    gt = plant.ground_truth()
    got = [(p.kind, p.branch, round(p.delta_e / DEG, 9)) for p in gt.points]
    assert got == [('hopf_supercritical', 'small', -2.5), ('hopf_supercritical', 'large', -7.5),
                   ('hopf_subcritical', 'large', -19.5), ('cyclic_fold', 'large', -21.0)]
    assert gt.hysteresis == pytest.approx((-21.0 * DEG, -19.5 * DEG))
    fold = gt.points[-1]
    assert fold.amplitude == pytest.approx(6.8 * DEG)
    assert fold.theta == pytest.approx(float(gt.trim(-21.0 * DEG)))
    # Each point is where the set structure actually changes, and nowhere else.
    grid = np.arange(-30.0, 10.0 + 1e-9, 0.05)
    sig = [tuple((s.branch, s.stable) for s in gt.sets(d * DEG)) for d in grid]
    changes = [0.5 * (grid[i] + grid[i + 1]) for i in range(len(grid) - 1) if sig[i] != sig[i + 1]]
    assert changes == pytest.approx([-21.0, -19.5, -7.5, -2.5], abs=0.03)


def test_branch_amplitudes_and_square_root_laws(plant: Plant1Dof) -> None:
    gt = plant.ground_truth()
    mu = np.array([1e-4, 1e-3, 1e-2, 0.1])
    # Supercritical Hopfs: A² / μ tends to the designed gain (0.324 and 1.6 deg²/deg).
    a = gt.branch_amplitude('large_stable', (-7.5 - mu) * DEG) / DEG
    assert a**2 / mu == pytest.approx(np.full(4, 0.324), rel=2e-3)
    a = gt.branch_amplitude('small', (-2.5 + mu) * DEG) / DEG
    assert a**2 / mu == pytest.approx(np.full(4, 1.6), rel=1e-9)
    # Subcritical Hopf: the unstable cycle grows from zero below -19.5, as a square root.
    a = gt.branch_amplitude('large_unstable', (-19.5 - mu) * DEG) / DEG
    slope = a**2 / mu
    assert slope[0] == pytest.approx(slope[1], rel=0.01) and slope[0] > 1.0
    # Cyclic fold: both branches meet at 6.8 deg with a square-root split.
    st = gt.branch_amplitude('large_stable', (-21.0 + mu) * DEG) / DEG
    un = gt.branch_amplitude('large_unstable', (-21.0 + mu) * DEG) / DEG
    assert st[0] == pytest.approx(6.8, abs=0.02) and un[0] == pytest.approx(6.8, abs=0.02)
    assert np.all(st > un)
    split = (st**2 - un**2) / np.sqrt(mu)
    assert split == pytest.approx(np.full(4, split[0]), rel=0.02)
    # Absent branches are NaN.
    assert np.isnan(gt.branch_amplitude('large_stable', -22.0 * DEG))
    assert np.isnan(gt.branch_amplitude('large_unstable', -19.0 * DEG))
    assert np.isnan(gt.branch_amplitude('small', -3.0 * DEG))
    assert gt.fixed_point_stable(np.array([-25, -20.5, -19, -5, 0]) * DEG).tolist() == \
        [True, True, False, True, False]


def test_simulation_converges_to_designed_attractors(plant: Plant1Dof) -> None:
    gt = plant.ground_truth()
    des = np.array([0.0, -5.0, -10.0, -15.0, -19.0, -20.0, -20.5, -22.0, -25.0, 8.0]) * DEG
    radii = np.array([0.2, 1.5, 3.0, 4.5, 6.0, 9.0, 15.0]) * DEG
    phases = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])  # start off the θ axis too
    de, r0 = (a.ravel() for a in np.meshgrid(des, radii, indexing='ij'))
    ph = np.tile(phases, len(des))
    om = plant.omega(de)
    x0 = np.stack([plant.trim(de) + r0 * np.cos(ph), -om * r0 * np.sin(ph)])
    _, xs = plant.simulate(x0, de, 40.0, DT)
    final = _radius(plant, xs[-1], de)
    for i in range(len(de)):
        sets = gt.sets(float(de[i]))
        # The attractor whose basin holds r0: between the enclosing unstable sets.
        inside = [s for s in sets if s.amplitude <= r0[i]]
        outside = [s for s in sets if s.amplitude > r0[i]]
        pick = inside[-1] if inside and inside[-1].stable else outside[0]
        assert pick.stable
        if pick.amplitude == 0.0:
            assert final[i] < 0.02 * DEG, (de[i] / DEG, r0[i] / DEG, final[i] / DEG)
        else:
            assert final[i] == pytest.approx(pick.amplitude, rel=0.02), (de[i] / DEG, r0[i] / DEG)
        # The cycle is a circle: max θ over the last period is trim + amplitude.
    tail = xs[-int(2 * math.pi / 5.0 / DT) - 2:, 0]
    assert np.max(tail, axis=0) - plant.trim(de) == pytest.approx(final, abs=0.02 * DEG)


def test_hysteresis_band(plant: Plant1Dof) -> None:
    gt = plant.ground_truth()
    kinds = {d: [(s.branch, round(s.amplitude / DEG, 2)) for s in gt.attractors(d * DEG)]
             for d in (-19.0, -20.5, -22.0)}
    assert kinds[-19.0] == [('large_stable', 5.82)]
    assert kinds[-20.5] == [('trim', 0.0), ('large_stable', 6.83)]
    assert kinds[-22.0] == [('trim', 0.0)]
    # Just inside / outside the unstable cycle at -20.5: the basins split there.
    a_u = float(gt.branch_amplitude('large_unstable', -20.5 * DEG))
    r0 = np.array([0.97, 1.03]) * a_u
    x0 = np.stack([plant.trim(-20.5 * DEG) + r0, np.zeros(2)])
    _, xs = plant.simulate(x0, -20.5 * DEG, 40.0, DT)
    final = _radius(plant, xs[-1], -20.5 * DEG) / DEG
    assert final[0] < 0.02
    assert final[1] == pytest.approx(6.83, rel=0.01)
    # Quasi-static sweeps both ways: jumps at the fold (down) and the subcritical Hopf (up).
    down = np.arange(-15.0, -25.0, -0.01) * DEG
    amp, _ = gt.sweep(down)
    assert down[np.argmax(amp == 0.0)] / DEG == pytest.approx(-21.0, abs=0.011)
    up = down[::-1]
    amp, names = gt.sweep(up)
    assert up[np.argmax(amp > 0.0)] / DEG == pytest.approx(-19.5, abs=0.011)
    assert names[-1] == 'large_stable'


def test_frequencies_match_omega(plant: Plant1Dof) -> None:
    des = np.array([0.0, -10.0, -15.0, -20.0]) * DEG
    gt = plant.ground_truth()
    amp = np.array([gt.attractors(float(d))[-1].amplitude for d in des])
    x0 = np.stack([plant.trim(des) + amp, np.zeros(4)])  # start on the cycle
    t, xs = plant.simulate(x0, des, 12.0, DT)
    for i in range(4):
        s = xs[:, 0, i] - float(plant.trim(des[i]))
        k = np.where((s[:-1] < 0.0) & (s[1:] >= 0.0))[0]
        tc = t[k] - s[k] * DT / (s[k + 1] - s[k])  # interpolated upward crossings
        period = np.mean(np.diff(tc))
        assert 2 * math.pi / period == pytest.approx(float(plant.omega(des[i])), rel=2e-3)
        # On the designed cycle the radius stays put (an exact invariant circle).
        r = _radius(plant, xs[:, :, i].T, des[i])
        assert np.ptp(r) < 1e-5 * amp[i]


def test_supercritical_onset_by_simulation(plant: Plant1Dof) -> None:
    gt = plant.ground_truth()
    des = np.array([-8.0, -8.5, -9.5]) * DEG
    target = gt.branch_amplitude('large_stable', des)
    de = np.repeat(des, 2)
    r0 = np.repeat(target, 2) * np.tile([0.5, 1.6], 3)
    x0 = np.stack([plant.trim(de) + r0, np.zeros(6)])
    _, xs = plant.simulate(x0, de, 30.0, DT)
    final = _radius(plant, xs[-1], de)
    assert final == pytest.approx(np.repeat(target, 2), rel=0.02)
    # A² linear in δe, extrapolating to the designed Hopf at -7.5 deg.
    slope, icpt = np.polyfit(de / DEG, (final / DEG) ** 2, 1)
    assert -icpt / slope == pytest.approx(-7.5, abs=0.1)


def test_pitch_moment_coefficient_and_rhs(plant: Plant1Dof, cfg: RigConfig) -> None:
    theta = np.linspace(0.1, 0.5, 5)[:, None]
    q = np.linspace(-1.0, 1.0, 4)[None, :]
    cm = plant.pitch_moment_coefficient(theta, q, -15 * DEG)
    assert cm.shape == (5, 4)
    qsc = cfg.air.dynamic_pressure * cfg.model.wing_area * cfg.model.chord
    x = np.stack(np.broadcast_arrays(theta, q))
    acc = plant.rhs(0.0, x, -15 * DEG)[1]
    assert acc == pytest.approx(cm * qsc / cfg.model.pitch_inertia)
    assert plant.rhs(0.0, [0.3, 0.1], -15 * DEG).shape == (2,)
    # Static stability about the trim, C_m = 0 at the trim.
    tr = float(plant.trim(-15 * DEG))
    assert plant.pitch_moment_coefficient(tr, 0.0, -15 * DEG) == pytest.approx(0.0, abs=1e-15)
    assert plant.pitch_moment_coefficient(tr + 0.01, 0.0, -15 * DEG) < 0.0
    # The airspeed gust scales C_m by (V/V_o)², the α gust shifts the angle.
    g = Gust(airspeed_ratio=1.1, alpha=0.01)
    assert plant.pitch_moment_coefficient(0.3, 0.2, -15 * DEG, g) == pytest.approx(
        1.21 * plant.pitch_moment_coefficient(0.31, 0.2, -15 * DEG))


def test_aero_section_is_the_plant_linearisation(plant: Plant1Dof, cfg: RigConfig) -> None:
    lin = plant.linear_derivatives(cfg.aero.delta_e_ref)
    for key in ('alpha_ref', 'Cma', 'Cmq', 'Cme'):
        assert getattr(cfg.aero, key) == pytest.approx(lin[key], rel=2e-3), key
    assert cfg.aero.Cm0 == lin['Cm0'] == 0.0


def test_gimbal_stops_bound_the_motion(plant: Plant1Dof, cfg: RigConfig) -> None:
    x0 = np.array([[0.0], [12.0]])  # 690 deg/s towards the stop
    _, xs = plant.simulate(x0, -5 * DEG, 3.0, DT, substeps=4)
    assert np.max(xs[:, 0]) < cfg.limits.theta + 10 * DEG
    assert np.all(np.isfinite(xs))


def test_turbulence_statistics_and_seed() -> None:
    a = TunnelTurbulence(0.02, 1.0, 0.003, seed=7, size=400)
    b = TunnelTurbulence(0.02, 1.0, 0.003, seed=7, size=400)
    ga = [a.advance(DT) for _ in range(200)]
    gb = [b.advance(DT) for _ in range(200)]
    assert np.array_equal(ga[-1].alpha, gb[-1].alpha)
    u = np.array([g.airspeed_ratio for g in ga]) - 1.0
    al = np.array([g.alpha for g in ga])
    assert u.std() == pytest.approx(0.02, rel=0.05)
    assert al.std() == pytest.approx(0.003, rel=0.05)
    # Lag-one correlation of the exact update: exp(-2π f_c dt).
    rho1 = np.mean(u[1:] * u[:-1]) / np.mean(u * u)
    assert rho1 == pytest.approx(math.exp(-2 * math.pi * DT), abs=0.01)
    quiet = TunnelTurbulence.from_config(None, seed=1).advance(DT)
    assert (quiet.airspeed_ratio, quiet.alpha) == (1.0, 0.0)


def test_sensor_model(cfg: RigConfig) -> None:
    lsb = 2 * cfg.sensors.theta_range / 2**16
    assert quantise([0.0, 0.4 * lsb, 0.6 * lsb, 10.0], cfg.sensors.theta_range, 16) == \
        pytest.approx([0.0, 0.0, lsb, (2**15 - 1) * lsb])
    sensors = SensorModel(cfg.sensors, seed=3)
    m = sensors.measure(np.full(20000, 0.3), np.zeros(20000))
    assert m.gamma is None
    assert m.theta.mean() == pytest.approx(0.3, abs=2 * lsb)
    assert m.theta.std() == pytest.approx(cfg.sensors.theta_noise, rel=0.05)
    assert m.q.std() == pytest.approx(cfg.sensors.q_noise, rel=0.05)
    assert np.allclose(np.round(m.theta / lsb), m.theta / lsb)


def _plant_raw() -> dict[str, Any]:
    return yaml.safe_load(HAWK.read_text(encoding='utf-8'))


BROKEN_PLANT = [
    (('omega',), [5.8, 6.2], 'rig.plant_1dof.omega', 'rad/s'),
    (('damping_gain',), [1.0] * 8 + [-1.0], 'rig.plant_1dof.damping_gain[8]', '1/s'),
    (('delta_e_deg',), [0.0] * 9, 'rig.plant_1dof.delta_e_deg', 'deg'),
    (('large_cycle', 'fold_deg'), -18.0, 'rig.plant_1dof.large_cycle.subcritical_hopf_deg',
     'fold_deg < subcritical_hopf_deg'),
    (('large_cycle', 'fold_width_deg'), 'wide', 'rig.plant_1dof.large_cycle.fold_width_deg',
     'deg'),
    (('small_cycle', 'reference', 'delta_e_deg'), -4.0,
     'rig.plant_1dof.small_cycle.reference.delta_e_deg', 'deg'),
    (('large_cycle', 'unstable_amplitude', 'amplitude_deg'), 7.0,
     'rig.plant_1dof.large_cycle.unstable_amplitude.amplitude_deg', 'deg'),
    (('stops', 'spring'), 1.0, 'rig.plant_1dof.stops.spring', 'unknown key'),
    # A wild target makes an unplanned bifurcation: caught by the design check.
    (('large_cycle', 'stable_amplitude', 'amplitude_deg'), [0.9, 5.5, 8.0, 6.4],
     'rig.plant_1dof.large_cycle', 'configured'),
]


@pytest.mark.parametrize(('keys', 'value', 'path', 'text'), BROKEN_PLANT,
                         ids=[b[2] for b in BROKEN_PLANT])
def test_broken_plant_section(keys: tuple[str, ...], value: Any, path: str, text: str) -> None:
    data = copy.deepcopy(_plant_raw())
    node = data['rig']['plant_1dof']
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    cfg = rig_config_from_dict(data, source='/tmp/rigs/hawk_broken.yaml')
    with pytest.raises(RigConfigError) as info:
        Plant1Dof.from_config(cfg)
    msg = str(info.value)
    assert f' {path}:' in msg and '/tmp/rigs/hawk_broken.yaml' in msg and text in msg, msg


def test_rig_without_plant_section() -> None:
    data = copy.deepcopy(_plant_raw())
    del data['rig']['plant_1dof']
    with pytest.raises(RigConfigError, match='rig.plant_1dof: missing'):
        Plant1Dof.from_config(rig_config_from_dict(data))
