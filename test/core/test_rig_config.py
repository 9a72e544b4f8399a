"""Tests of rig configuration loading and validation."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from psr_ros.core.rig.config import (
    AERO_NAMES,
    AeroConfig,
    RigConfig,
    RigConfigError,
    load_rig_config,
    rig_config_from_dict,
)
from psr_ros.errors import InputError

RIGS = Path(__file__).resolve().parents[2] / 'config' / 'rigs'
HAWK = RIGS / 'hawk_1dof.yaml'
M2370 = RIGS / 'm2370_2dof.yaml'
DEG = math.pi / 180.0


def _raw(path: Path) -> dict[str, Any]:
    return yaml.safe_load(path.read_text(encoding='utf-8'))


@pytest.fixture(scope='module')
def hawk_raw() -> dict[str, Any]:
    return _raw(HAWK)


@pytest.fixture(scope='module')
def m2370_raw() -> dict[str, Any]:
    return _raw(M2370)


def test_hawk_loads() -> None:
    cfg = load_rig_config(HAWK)
    assert isinstance(cfg, RigConfig)
    assert (cfg.name, cfg.dof, cfg.sample_rate_hz) == ('hawk_1dof', 1, 100.0)
    assert cfg.source == HAWK
    assert cfg.model.pitch_inertia == pytest.approx(0.0343)
    assert cfg.model.wing_area == pytest.approx(0.078)
    assert cfg.model.chord == pytest.approx(0.135)
    assert cfg.air.speed == 20.0 and cfg.air.dynamic_pressure == pytest.approx(245.0)
    assert cfg.strut is None and cfg.counterbalance is None
    assert cfg.sensors.theta_noise == pytest.approx(0.05 * DEG, rel=1e-4)
    assert cfg.sensors.q_noise == pytest.approx(0.25 * DEG, rel=1e-4)
    assert cfg.sensors.adc_bits == 16 and isinstance(cfg.sensors.adc_bits, int)
    assert cfg.servo.min < cfg.servo.safe < cfg.servo.max
    assert cfg.turbulence is not None and cfg.turbulence.intensity == pytest.approx(0.02)
    assert cfg.plant is not None and 'large_cycle' in cfg.plant
    assert cfg.sample_period == pytest.approx(0.01)


def test_m2370_loads() -> None:
    cfg = load_rig_config(M2370)
    assert (cfg.name, cfg.dof, cfg.sample_rate_hz) == ('m2370_2dof', 2, 1000.0)
    assert cfg.strut is not None and cfg.counterbalance is not None
    assert cfg.strut.pivot_to_model == 1.26 and cfg.strut.cg_from_pivot == 0.31
    assert cfg.strut.mass == 5.18
    assert cfg.strut.frontal_area == pytest.approx(0.0381 * 1.65)
    assert cfg.strut.lift_poly == (0.844, 0.001, -0.927, -0.018)
    assert cfg.strut.drag_poly == (-0.845, 0.017, 0.791)
    # "a 40 N weight": its mass follows with the one site gravity.
    assert cfg.site.gravity == 9.80665
    assert cfg.counterbalance.weight == 40.0
    assert cfg.counterbalance.mass == 40.0 / cfg.site.gravity
    assert cfg.model.pitch_inertia == 1.653 and cfg.air.speed == 26.0
    assert cfg.limits.theta == pytest.approx(45 * DEG, rel=1e-6)
    assert cfg.limits.gamma == pytest.approx(45 * DEG, rel=1e-6)
    assert cfg.aero.alpha_ref == pytest.approx(-1.6 * DEG, rel=1e-5)
    assert cfg.aero.CD0 == 0.075 and cfg.aero.k == 0.236
    assert cfg.plant is None


def test_m2370_static_heave_angle_half_degree() -> None:
    # Static heave balance at trim (alpha = eta = refs, so C_m = 0 and C_L = CL0), written
    # out independently of the 2-DOF module: gravity + counterbalance = model + strut drag.
    cfg = load_rig_config(M2370)
    s, cb, a = cfg.strut, cfg.counterbalance, cfg.aero
    assert s is not None and cb is not None
    g = cfg.site.gravity
    qbar = cfg.air.dynamic_pressure
    cl = a.CL0
    cd = a.CD0 + a.k * cl**2

    def residual(gam: float) -> float:
        cl_st = sum(c * gam**i for i, c in enumerate(reversed(s.lift_poly)))
        cd_st = sum(c * gam**i for i, c in enumerate(reversed(s.drag_poly)))
        q_aero = (s.pivot_to_model * qbar * cfg.model.wing_area
                  * (cd * math.cos(gam) - cl * math.sin(gam))
                  + s.cp_from_pivot * qbar * s.frontal_area
                  * (cd_st * math.cos(gam) - cl_st * math.sin(gam)))
        grav = (cfg.model.mass * s.pivot_to_model + s.mass * s.cg_from_pivot) * g * math.sin(gam)
        counter = cb.mass * g * (cb.x * math.cos(gam) - cb.z * math.sin(gam))
        return grav + counter - q_aero

    from scipy.optimize import brentq

    gamma = brentq(residual, -0.3, 0.3)
    assert gamma == pytest.approx(0.5 * DEG, abs=0.05 * DEG)


def test_aero_helpers() -> None:
    aero = load_rig_config(M2370).aero
    assert AERO_NAMES == ('CL0', 'CLV', 'CLa', 'CLq', 'CLe', 'Cm0', 'CmV', 'Cma', 'Cmq', 'Cme',
                          'CD0', 'k')
    d = aero.as_dict()
    assert list(d) == [*AERO_NAMES, 'alpha_ref', 'delta_e_ref']
    assert list(aero.derivatives()) == list(AERO_NAMES)
    changed = aero.replace(Cma=-1.0, k=0.1)
    assert isinstance(changed, AeroConfig)
    assert (changed.Cma, changed.k, changed.Cmq) == (-1.0, 0.1, aero.Cmq)
    assert aero.Cma == -0.35  # the original is untouched
    with pytest.raises(RigConfigError, match='rig.aero.Cxx'):
        aero.replace(Cxx=1.0)


def test_frozen_and_read_only() -> None:
    cfg = load_rig_config(HAWK)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.servo.delay = 1.0  # type: ignore[misc]
    assert cfg.plant is not None
    with pytest.raises(TypeError):
        cfg.plant['fold'] = 1.0  # type: ignore[index]
    assert isinstance(cfg.plant['delta_e_deg'], tuple)


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    keys = path.split('.')

    def mutate(d: dict[str, Any]) -> None:
        node = d
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return mutate


def _delete(path: str) -> Callable[[dict[str, Any]], None]:
    keys = path.split('.')

    def mutate(d: dict[str, Any]) -> None:
        node = d
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]
    return mutate


# (which rig, mutation, key path that must be named, text that must appear: unit or expectation)
BROKEN = [
    ('hawk', _delete('rig.servo.rate_limit'), 'rig.servo.rate_limit', 'rad/s'),
    ('hawk', _set('rig.model.mass', -1.8), 'rig.model.mass', 'kg'),
    ('hawk', _set('rig.model.pitch_inertia', 0), 'rig.model.pitch_inertia', 'kg m^2'),
    ('hawk', _set('rig.servo.min', 0.2), 'rig.servo.min', 'min < max'),
    ('hawk', _set('rig.servo.safe', 0.3), 'rig.servo.safe', 'rad'),
    ('hawk', _set('rig.dof', 3), 'rig.dof', '1 or 2'),
    ('hawk', _set('rig.dof', True), 'rig.dof', '1 or 2'),
    ('hawk', _set('rig.air.speed', '20 m/s'), 'rig.air.speed', 'm/s'),
    ('hawk', _set('rig.air.temperature', 288.0), 'rig.air.temperature', 'unknown key'),
    ('hawk', _set('rig.foo', {}), 'rig.foo', 'unknown key'),
    ('hawk', _set('rig.sensors.adc_bits', 12.5), 'rig.sensors.adc_bits', 'bits'),
    ('hawk', _set('rig.sensors.q_noise', -0.1), 'rig.sensors.q_noise', 'rad/s'),
    ('hawk', _set('rig.limits.theta', 40.0), 'rig.limits.theta', 'rad'),
    ('hawk', _set('rig.aero.Cma', float('nan')), 'rig.aero.Cma', 'per rad'),
    ('hawk', _delete('rig.aero.delta_e_ref'), 'rig.aero.delta_e_ref', 'rad'),
    ('hawk', _set('rig.turbulence.bandwidth', 0.0), 'rig.turbulence.bandwidth', 'Hz'),
    ('hawk', _set('rig.strut', {'mass': 1.0}), 'rig.strut', 'dof: 2'),
    ('hawk', _set('rig.sample_rate_hz', -100), 'rig.sample_rate_hz', 'Hz'),
    ('hawk', _set('rig.servo', [1, 2]), 'rig.servo', 'mapping'),
    ('hawk', _set('rig.name', 'my rig!'), 'rig.name', 'identifier'),
    ('m2370', _delete('rig.strut'), 'rig.strut', 'add a strut'),
    ('m2370', _delete('rig.counterbalance'), 'rig.counterbalance', 'counterbalance'),
    ('m2370', _set('rig.strut.mass', -5.18), 'rig.strut.mass', 'kg'),
    ('m2370', _set('rig.strut.lift_poly', 'abc'), 'rig.strut.lift_poly', 'list'),
    ('m2370', _set('rig.strut.drag_poly', [1.0, None]), 'rig.strut.drag_poly[1]', 'number'),
    ('m2370', _set('rig.counterbalance.x', 'far'), 'rig.counterbalance.x', 'm'),
    ('m2370', _set('rig.counterbalance.mass', 4.0), 'rig.counterbalance.weight', 'both'),
    ('m2370', _delete('rig.counterbalance.weight'), 'rig.counterbalance.mass', 'neither'),
    ('m2370', _set('rig.counterbalance.weight', -40.0), 'rig.counterbalance.weight', 'N'),
    ('m2370', _set('rig.site.gravity', 32.2), 'rig.site.gravity', 'm/s^2'),
    ('m2370', _set('rig.site.g', 9.81), 'rig.site.g', 'unknown key'),
    ('m2370', _set('rig.limits.gamma', 0.0), 'rig.limits.gamma', 'rad'),
    ('m2370', _set('rig.plant_1dof', {'a': 1}), 'rig.plant_1dof', 'dof: 1'),
]


@pytest.mark.parametrize(('rig', 'mutate', 'key', 'text'), BROKEN,
                         ids=[f'{b[0]}:{b[2]}' for b in BROKEN])
def test_broken_config_names_key_and_file(rig: str, mutate: Callable[[dict[str, Any]], None],
                                          key: str, text: str, hawk_raw: dict[str, Any],
                                          m2370_raw: dict[str, Any]) -> None:
    data = copy.deepcopy(hawk_raw if rig == 'hawk' else m2370_raw)
    mutate(data)
    with pytest.raises(RigConfigError) as info:
        rig_config_from_dict(data, source='/tmp/rigs/broken.yaml')
    msg = str(info.value)
    assert f' {key}:' in msg, msg
    assert '/tmp/rigs/broken.yaml' in msg
    assert text in msg, msg
    assert 'expected' in msg
    assert info.value.key_path == key
    assert isinstance(info.value, ValueError) and isinstance(info.value, InputError)


def test_missing_top_level_rig() -> None:
    with pytest.raises(RigConfigError, match=r'<dict>: rig: missing'):
        rig_config_from_dict({'rigs': {}})


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    missing = tmp_path / 'nope.yaml'
    with pytest.raises(RigConfigError, match='nope.yaml'):
        load_rig_config(missing)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('rig: [unclosed\n', encoding='utf-8')
    with pytest.raises(RigConfigError, match='bad.yaml.*not valid YAML'):
        load_rig_config(bad)
    empty = tmp_path / 'empty.yaml'
    empty.write_text('', encoding='utf-8')
    with pytest.raises(RigConfigError, match='empty'):
        load_rig_config(empty)


def test_optional_keys_default(hawk_raw: dict[str, Any]) -> None:
    data = copy.deepcopy(hawk_raw)
    for key in ('safe', 'overshoot', 'time_constant'):
        del data['rig']['servo'][key]
    for key in ('theta_range', 'q_range', 'gamma_range'):
        del data['rig']['sensors'][key]
    del data['rig']['turbulence']
    del data['rig']['plant_1dof']
    cfg = rig_config_from_dict(data)
    assert (cfg.servo.safe, cfg.servo.overshoot, cfg.servo.time_constant) == (0.0, 0.0, 0.0)
    assert cfg.sensors.theta_range == pytest.approx(math.pi / 2)
    assert cfg.turbulence is None and cfg.plant is None and cfg.source is None
    assert cfg.site.gravity == 9.80665  # standard gravity without a site section


def test_counterbalance_as_mass_or_weight(m2370_raw: dict[str, Any]) -> None:
    # One counterbalance, given either way, at a site of its own g: the same mass and weight.
    by_weight = copy.deepcopy(m2370_raw)
    by_weight['rig']['site'] = {'gravity': 9.81}
    by_mass = copy.deepcopy(by_weight)
    del by_mass['rig']['counterbalance']['weight']
    by_mass['rig']['counterbalance']['mass'] = 40.0 / 9.81
    a = rig_config_from_dict(by_weight).counterbalance
    b = rig_config_from_dict(by_mass).counterbalance
    assert a is not None and b is not None
    assert a.mass == pytest.approx(b.mass, rel=1e-15)
    assert a.weight == pytest.approx(b.weight, rel=1e-15) and a.weight == 40.0
    no_site = copy.deepcopy(by_weight)
    del no_site['rig']['site']
    cb = rig_config_from_dict(no_site).counterbalance
    assert cb is not None and cb.mass == 40.0 / 9.80665


def test_hawk_damping_dwells_load_in_si() -> None:
    dwells = load_rig_config(HAWK).damping_dwells
    assert dwells is not None
    assert dwells.amplitude == pytest.approx(0.5 * DEG)
    assert (dwells.half_period, dwells.spacing, dwells.doublets_per_dwell) == (0.5, 8.0, 25)
    assert isinstance(dwells.doublets_per_dwell, int)
    assert dwells.duration == pytest.approx(8.0 + 25 * (1.0 + 8.0))


def test_damping_dwells_are_optional(hawk_raw: dict[str, Any]) -> None:
    data = copy.deepcopy(hawk_raw)
    del data['rig']['damping_dwells']
    assert rig_config_from_dict(data).damping_dwells is None


# (mutation, key path that must be named, text that must appear)
DWELLS_BROKEN = [
    (_delete('rig.damping_dwells.spacing'), 'rig.damping_dwells.spacing', 'missing'),
    (_set('rig.damping_dwells.amplitude', 0.5), 'rig.damping_dwells.amplitude', 'unknown key'),
    (_set('rig.damping_dwells.amplitude_deg', -0.5), 'rig.damping_dwells.amplitude_deg',
     'deg'),
    # 2 x 25 deg spans the 40 deg servo travel.
    (_set('rig.damping_dwells.amplitude_deg', 25.0), 'rig.damping_dwells.amplitude_deg',
     'servo travel'),
    # 8 |Cme/Cma| 3 deg = 31 deg of pitch: more than half the 40 deg stops.
    (_set('rig.damping_dwells.amplitude_deg', 3.0), 'rig.damping_dwells.amplitude_deg',
     'gimbal stop'),
    # The servo needs 0.09 s (3 time constants) to settle an edge: a 0.2 s excursion is short.
    (_set('rig.damping_dwells.half_period', 0.2), 'rig.damping_dwells.half_period',
     'rate_limit'),
    (_set('rig.damping_dwells.spacing', 3.0), 'rig.damping_dwells.spacing', 'doublet lengths'),
    (_set('rig.damping_dwells.doublets_per_dwell', 2), 'rig.damping_dwells.doublets_per_dwell',
     '>= 3'),
    (_set('rig.damping_dwells.doublets_per_dwell', 7.5),
     'rig.damping_dwells.doublets_per_dwell', 'integer'),
    (_set('rig.damping_dwells', [0.5, 0.5]), 'rig.damping_dwells', 'mapping'),
]


@pytest.mark.parametrize(('mutate', 'key', 'text'), DWELLS_BROKEN,
                         ids=[f'{b[1]}:{b[2]}' for b in DWELLS_BROKEN])
def test_broken_damping_dwells_name_the_field_and_fix(
        mutate: Callable[[dict[str, Any]], None], key: str, text: str,
        hawk_raw: dict[str, Any]) -> None:
    data = copy.deepcopy(hawk_raw)
    mutate(data)
    with pytest.raises(RigConfigError) as info:
        rig_config_from_dict(data, source='/tmp/rigs/broken.yaml')
    msg = str(info.value)
    assert info.value.key_path == key, msg
    assert text in msg and 'expected' in msg, msg


def test_a_slower_servo_needs_longer_doublets(hawk_raw: dict[str, Any]) -> None:
    # The check follows the servo: the same doublets are refused on a servo 20x slower.
    data = copy.deepcopy(hawk_raw)
    rig_config_from_dict(data)
    data['rig']['servo']['rate_limit'] = 0.25
    with pytest.raises(RigConfigError, match='half_period'):
        rig_config_from_dict(data)
