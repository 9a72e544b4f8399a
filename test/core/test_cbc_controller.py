"""CBC feedback design: accepted designs keep their margins; weak or wrong gains are refused."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.cbc.controller import (
    ControllerRefusedError,
    FeedbackGains,
    FeedbackLaw,
    check_controller,
    design_controller,
    verify_on_plant,
)
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.rig.config import RigConfig, load_rig_config

RIGS = Path(__file__).resolve().parents[2] / 'config' / 'rigs'


@pytest.fixture(scope='module')
def hawk() -> RigConfig:
    return load_rig_config(RIGS / 'hawk_1dof.yaml')


def test_design_from_the_rig_keeps_the_configured_margins(hawk) -> None:
    design = design_controller(hawk)
    cfg = hawk.cbc
    assert design.gains.derivative < 0 and design.gains.proportional < 0  # Cme < 0
    for _, _, m in design.cases:
        assert m.stable
        assert m.phase_margin >= cfg.phase_margin
        assert m.gain_margin >= cfg.gain_margin


def test_a_too_weak_controller_is_refused_before_it_runs(hawk) -> None:
    weak = dataclasses.replace(hawk, cbc=dataclasses.replace(hawk.cbc, added_damping=0.5))
    with pytest.raises(ControllerRefusedError, match=r'K_d = .* too weak .*Fix: \|K_d\| in'):
        design_controller(weak)


def test_a_derivative_gain_of_the_wrong_sign_is_refused(hawk) -> None:
    with pytest.raises(ControllerRefusedError, match='K_d = 0.1 .*removes pitch damping'):
        check_controller(FeedbackGains(-0.07, 0.1), hawk)


def test_a_controller_too_strong_for_the_servo_delay_is_refused(hawk) -> None:
    with pytest.raises(ControllerRefusedError, match=r'K_d = .*(phase margin|destabilise)'):
        check_controller(FeedbackGains(-0.07, -0.5), hawk)


def test_the_emulator_plant_check_refuses_a_range_beyond_the_design() -> None:
    rig = load_rig_config(RIGS / 'stuart_landau_sub.yaml')
    design = design_controller(rig)
    plant = plant_from_config(rig)
    verify_on_plant(design, plant, rig, np.radians([-20.0, -15.0, -11.0]))
    with pytest.raises(ControllerRefusedError, match='on the emulator plant at δe = -4.00 deg'):
        verify_on_plant(design, plant, rig, np.radians([-15.0, -4.0]))


def test_the_law_stays_inside_the_envelope_and_rate_limit() -> None:
    law = FeedbackLaw(FeedbackGains(-1.0, 0.0), -0.5, 0.17, 5.0, 0.01, 0.0)
    out = [law.command(0.0, law.feedback(1.0, 0.0, 0.0, 0.0)) for _ in range(200)]
    assert max(abs(b - a) for a, b in zip([0.0] + out, out)) <= 0.05 + 1e-12
    assert min(out) == pytest.approx(-0.5)
    assert law.saturated > 0
    assert math.isfinite(out[-1])
