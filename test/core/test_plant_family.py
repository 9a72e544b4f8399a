"""The 1-DOF plant family: structure selection, validation, the emulator and the simulator."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.linalg import solve_continuous_lyapunov

from psr_ros.core.emulation.plant_energy_radius import Gust, Plant1Dof
from psr_ros.core.emulation.plant_family import plant_from_config, plant_structure
from psr_ros.core.emulation.plant_stuart_landau import StuartLandauPlant
from psr_ros.core.emulation.plant_tanh_envelope import TanhEnvelopePlant
from psr_ros.core.emulation.rig_physics import HawkPitchPlant, OscillatorPitchPlant, build_plant
from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record
from psr_ros.core.rig.config import RigConfigError, load_rig_config, rig_config_from_dict

DEG = math.pi / 180.0
RIGS = Path(__file__).resolve().parents[2] / 'config' / 'rigs'
NEW_RIGS = ('stuart_landau_super', 'stuart_landau_sub', 'hawk_tanh_envelope')
DT = 0.01


def _raw(name: str) -> dict[str, Any]:
    return yaml.safe_load((RIGS / f'{name}.yaml').read_text(encoding='utf-8'))


def _cfg(data: dict[str, Any], name: str = 'broken') -> Any:
    # A source in the shipped folder, so the tanh plant's relative table path resolves.
    return rig_config_from_dict(data, source=RIGS / f'{name}.yaml')


@pytest.mark.parametrize(('name', 'cls', 'structure'), [
    ('hawk_1dof', Plant1Dof, 'energy_radius'),
    ('stuart_landau_super', StuartLandauPlant, 'stuart_landau'),
    ('stuart_landau_sub', StuartLandauPlant, 'stuart_landau'),
    ('hawk_tanh_envelope', TanhEnvelopePlant, 'tanh_envelope'),
])
def test_structure_selects_the_plant(name: str, cls: type, structure: str) -> None:
    cfg = load_rig_config(RIGS / f'{name}.yaml')
    assert plant_structure(cfg) == structure
    assert type(plant_from_config(cfg)) is cls


def test_energy_radius_is_the_default_and_can_be_named() -> None:
    data = _raw('hawk_1dof')
    implicit = plant_from_config(_cfg(copy.deepcopy(data))).ground_truth().points
    data['rig']['plant_1dof']['structure'] = 'energy_radius'
    cfg = _cfg(data)
    assert plant_from_config(cfg).ground_truth().points == implicit
    assert Plant1Dof.from_config(cfg).ground_truth().points == implicit


def test_plant1dof_refuses_other_structures() -> None:
    cfg = load_rig_config(RIGS / 'stuart_landau_super.yaml')
    with pytest.raises(RigConfigError, match=r'rig\.plant_1dof\.structure: .*plant_from_config'):
        Plant1Dof.from_config(cfg)


def test_shared_sections_are_the_hawk_rigs() -> None:
    hawk = _raw('hawk_1dof')['rig']
    for name in NEW_RIGS:
        rig = _raw(name)['rig']
        for key in ('air', 'model', 'aero', 'sensors', 'limits', 'turbulence'):
            assert rig[key] == hawk[key], (name, key)
        servo = dict(rig['servo'])
        safe = servo.pop('safe')
        assert servo == {k: v for k, v in hawk['servo'].items() if k != 'safe'}, name
        # The disarmed rig rests on a stable trim with no cycle.
        gt = plant_from_config(load_rig_config(RIGS / f'{name}.yaml')).ground_truth()
        assert [s.branch for s in gt.attractors(safe)] == ['trim'], name


BROKEN = [
    ('stuart_landau_super', 'structure', 'energy', 'rig.plant_1dof.structure',
     'energy_radius, stuart_landau, tanh_envelope'),
    ('stuart_landau_super', 'criticality', 'critical', 'rig.plant_1dof.criticality',
     'supercritical, subcritical'),
    ('stuart_landau_super', 'cycles_on', 'left', 'rig.plant_1dof.cycles_on', 'lower, higher'),
    ('stuart_landau_super', 'hopf_deg', None, 'rig.plant_1dof.hopf_deg', 'deg'),
    ('stuart_landau_super', 'fold_deg', -14.0, 'rig.plant_1dof.fold_deg', 'unknown key'),
    ('stuart_landau_super', 'growth_slope_per_deg', -0.4,
     'rig.plant_1dof.growth_slope_per_deg', 'not positive'),
    ('stuart_landau_super', 'onset_gain_deg2_per_deg', 'big',
     'rig.plant_1dof.onset_gain_deg2_per_deg', 'deg^2/deg'),
    ('stuart_landau_super', 'acceleration_noise', -0.01, 'rig.plant_1dof.acceleration_noise',
     'negative'),
    ('stuart_landau_super', 'trim_deg', [5.3, 12.5], 'rig.plant_1dof.trim_deg', 'deg'),
    ('stuart_landau_sub', 'onset_gain_deg2_per_deg', 0.49,
     'rig.plant_1dof.onset_gain_deg2_per_deg', 'unknown key'),
    ('stuart_landau_sub', 'fold_deg', -12.0, 'rig.plant_1dof.fold_deg', 'hysteresis band'),
    ('stuart_landau_sub', 'fold_amplitude_deg', 0.0, 'rig.plant_1dof.fold_amplitude_deg',
     'not positive'),
    ('hawk_tanh_envelope', 'table', 'no_such_table.yaml', 'rig.plant_1dof.table',
     'no_such_table.yaml'),
    ('hawk_tanh_envelope', 'table', 3, 'rig.plant_1dof.table', 'not a file name'),
    ('hawk_tanh_envelope', 'omega', [5.8], 'rig.plant_1dof.omega', 'unknown key'),
]


@pytest.mark.parametrize(('name', 'key', 'value', 'path', 'text'), BROKEN,
                         ids=[f'{b[0]}:{b[1]}={b[2]}' for b in BROKEN])
def test_broken_plant_section(name: str, key: str, value: Any, path: str, text: str) -> None:
    data = _raw(name)
    section = data['rig']['plant_1dof']
    if value is None:
        del section[key]
    else:
        section[key] = value
    with pytest.raises(RigConfigError) as info:
        plant_from_config(_cfg(data))
    msg = str(info.value)
    assert f' {path}:' in msg and 'broken.yaml' in msg and text in msg, msg


def test_relative_table_needs_a_rig_file() -> None:
    with pytest.raises(RigConfigError, match=r'rig\.plant_1dof\.table: relative path'):
        plant_from_config(rig_config_from_dict(_raw('hawk_tanh_envelope')))


@pytest.mark.parametrize('name', NEW_RIGS)
def test_build_plant_picks_the_oscillator_rig_plant(name: str) -> None:
    rig = load_rig_config(RIGS / f'{name}.yaml')
    a, b = build_plant(rig, seed=4), build_plant(rig, seed=4)
    assert type(a) is OscillatorPitchPlant
    assert isinstance(a.plant, type(plant_from_config(rig)))
    xa = a.initial_state(-5.0 * DEG)
    xb = b.initial_state(-5.0 * DEG)
    assert xa == pytest.approx([float(a.plant.trim(-5.0 * DEG)), 0.0, 0.0])
    for _ in range(300):
        xa = a.advance(xa, -5.0 * DEG, DT)
        xb = b.advance(xb, -5.0 * DEG, DT)
    assert np.array_equal(xa, xb)  # seeded: noise and turbulence reproduce
    assert 0.0 < abs(xa[0] - float(a.plant.trim(-5.0 * DEG))) < 2.0 * DEG  # it was disturbed
    theta, q, gamma, _, speed = a.measure(xa)
    assert theta == pytest.approx(xa[0], abs=0.5 * DEG) and q == pytest.approx(xa[1], abs=0.1)
    assert gamma == 0.0 and speed == pytest.approx(20.0, rel=0.1)


def test_build_plant_keeps_the_hawk_plant() -> None:
    plant = build_plant(load_rig_config(RIGS / 'hawk_1dof.yaml'))
    assert type(plant) is HawkPitchPlant and type(plant.plant) is Plant1Dof


@pytest.mark.parametrize('name', NEW_RIGS)
def test_simulate_record_fast_path_is_the_plant(name: str) -> None:
    rig = load_rig_config(RIGS / f'{name}.yaml')
    prof = SweepProfile.steps([-5.0 * DEG, -13.0 * DEG, -20.5 * DEG, -1.0 * DEG], 5.0)
    fast = simulate_record(prof, rig, seed=3, engine='fast')
    ref = simulate_record(prof, rig, seed=3, engine='plant')
    assert len(fast) == 2000 and np.all(np.isfinite(fast.theta))
    assert np.max(np.abs(fast.theta_true - ref.theta_true)) < 1e-12
    assert np.max(np.abs(fast.q_true - ref.q_true)) < 1e-10
    assert np.array_equal(fast.theta, ref.theta)  # same seeds, same sensor readings
    quiet = simulate_record(prof, rig, seed=3, process_noise=False)
    assert np.max(np.abs(quiet.theta_true - fast.theta_true)) > 1e-4  # the noise acts


# A stable cycle and a stable trim of each shipped test plant, deg.
CYCLE = {'stuart_landau_super': -15.0, 'stuart_landau_sub': -10.0, 'hawk_tanh_envelope': -15.0}
TRIM = {'stuart_landau_super': 0.0, 'stuart_landau_sub': -25.0, 'hawk_tanh_envelope': -25.0}


@pytest.mark.parametrize('name', NEW_RIGS)
def test_pitch_rate_is_the_derivative_of_theta(name: str) -> None:
    rig = load_rig_config(RIGS / f'{name}.yaml')
    plant = plant_from_config(rig)
    de = CYCLE[name] * DEG
    cycle = plant.ground_truth().attractors(de)[-1].amplitude
    rec = simulate_record(SweepProfile.steps([de], 20.0), rig, turbulence=False, sensors=False,
                          servo=False, process_noise=False,
                          initial_state=(float(plant.trim(de)) + 0.7 * cycle, 0.0))
    dtheta = np.gradient(rec.theta_true, DT)[1:-1]
    scale = float(plant.omega(de)) * cycle
    assert np.max(np.abs(dtheta - rec.q_true[1:-1])) < 2e-3 * scale


def test_white_acceleration_noise_intensity() -> None:
    rig = load_rig_config(RIGS / 'stuart_landau_super.yaml')
    plant = plant_from_config(rig)
    assert isinstance(plant, StuartLandauPlant)
    de = -3.0 * DEG
    rec = simulate_record(SweepProfile.steps([de], 600.0), rig, seed=5, turbulence=False,
                          sensors=False, servo=False)
    x = rec.theta_true[1000:] - float(plant.trim(de))
    # Stationary variance of the linearised plant with white noise of density σ_a / ω on ẏ.
    mu, om = float(plant.mu(de)), float(plant.omega(de))
    sigma = plant.acceleration_noise / om
    cov = solve_continuous_lyapunov(np.array([[mu, -om], [om, mu]]),
                                    -np.diag([0.0, sigma * sigma]))
    assert x.std() == pytest.approx(math.sqrt(cov[0, 0]), rel=0.08)
    quiet = simulate_record(SweepProfile.steps([de], 10.0), rig, turbulence=False,
                            sensors=False, servo=False, process_noise=False)
    assert np.max(np.abs(quiet.theta_true - float(plant.trim(de)))) < 1e-15


@pytest.mark.parametrize('name', NEW_RIGS)
def test_gust_enters_as_in_plant1dof(name: str) -> None:
    plant = plant_from_config(load_rig_config(RIGS / f'{name}.yaml'))
    de = TRIM[name] * DEG
    trim = float(plant.trim(de))
    # The α gust shifts the relative angle: the model settles at trim - α.
    x = plant.initial_state(de)
    for _ in range(2000):
        x = plant.step(x, de, DT, Gust(1.0, 0.01))
    assert x[0] == pytest.approx(trim - 0.01, abs=1e-6)
    # V/V_o scales the aerodynamic moment by its square: ω by s, the decay rate by s².
    rate = -plant.ground_truth().sets(de)[0].rate
    for s in (1.0, 1.15):
        x = plant.state_from(trim + 1e-4, 0.0, de)
        th = []
        for _ in range(500):
            x = plant.step(x, de, DT, Gust(s, 0.0))
            th.append(x[0] - trim)
        th = np.array(th)
        up = np.where((th[:-1] < 0.0) & (th[1:] >= 0.0))[0]
        period = np.mean(np.diff(up - th[up] / (th[up + 1] - th[up])) * DT)
        assert 2 * math.pi / period == pytest.approx(s * float(plant.omega(de)), rel=5e-3)
        # Decay of the maxima, one per period.
        tops = [i + int(np.argmax(th[i:j])) for i, j in zip(up[:-1], up[1:])]
        growth = np.polyfit(np.array(tops) * DT, np.log(th[tops]), 1)[0]
        assert growth == pytest.approx(s * s * rate, rel=0.03)
