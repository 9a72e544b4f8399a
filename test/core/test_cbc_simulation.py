"""Offline CBC against the emulator plants: the emulated rig, equilibria, unstable cycles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.cbc.branch import ContinuationOptions, continue_cycles, continue_equilibria
from psr_ros.core.cbc.controller import design_controller
from psr_ros.core.cbc.emulated_rig import SimulatedRig
from psr_ros.core.cbc.experiment import CbcAbortError, ControlledRig, Reference
from psr_ros.core.cbc.result import Branch, BranchPoint, CbcResult
from psr_ros.core.cbc.run import CbcPlan, simulate_cbc
from psr_ros.core.cbc.solver import CycleState, MeasurementOptions, solve_cycle
from psr_ros.core.cbc.special import hopf_points
from psr_ros.core.rig.config import load_rig_config

RIGS = Path(__file__).resolve().parents[2] / 'config' / 'rigs'
DEG = math.pi / 180.0


def _rig(name: str):
    return load_rig_config(RIGS / f'{name}.yaml')


@pytest.mark.parametrize('name', ['hawk_1dof', 'stuart_landau_sub'])
def test_the_emulated_rig_follows_the_plant_step(name: str) -> None:
    rig = _rig(name)
    sim = SimulatedRig(rig, turbulence=False, sensors=False, process_noise=False,
                       initial_delta_e=-15 * DEG)
    plant = sim.plant
    x = plant.initial_state(-15 * DEG) if hasattr(plant, 'initial_state') else \
        np.array([float(plant.trim(-15 * DEG)), 0.0])
    sim.set_command(-15 * DEG)
    # A step of the command: the servo moves, the flow sees it 20 ms late.
    sim.set_command(-14 * DEG)
    got = [sim.read() for _ in range(300)]
    assert got[-1].delta_e == pytest.approx(-14 * DEG, abs=1e-4)
    # Against the plant's own RK4 step with the same effective deflection.
    sim2 = SimulatedRig(rig, turbulence=False, sensors=False, process_noise=False,
                        initial_delta_e=-15 * DEG)
    servo = sim2._servo
    for reading in got:
        servo.step(-14 * DEG)
        x = plant.step(x, servo.effective, rig.sample_period)
        assert x[0] == pytest.approx(reading.theta, abs=1e-7)


def _controlled(name: str, seed: int) -> tuple[ControlledRig, SimulatedRig]:
    rig = _rig(name)
    sim = SimulatedRig(rig, seed=seed)
    ctl = ControlledRig(sim, design_controller(rig), rig)
    ctl.engage()
    return ctl, sim


@pytest.mark.parametrize('name, delta_e, guess', [
    ('hawk_1dof', -20.0, -20.4),         # unstable cycle 3.6 deg inside the hysteresis band
    ('stuart_landau_sub', -13.0, -12.6),  # unstable cycle 2.17 deg
])
def test_the_known_unstable_cycle_is_recovered(name: str, delta_e: float, guess: float) -> None:
    ctl, sim = _controlled(name, seed=2)
    gt = sim.plant.ground_truth()
    amp = float(gt.branch_amplitude('large_unstable', delta_e * DEG))
    centre = float(gt.trim(guess * DEG))
    ctl.run(Reference.constant(centre, guess * DEG), 6.0, ramp=4.0)
    sol = solve_cycle(ctl, (amp, guess * DEG, float(gt.omega(guess * DEG)) - 0.2),
                      CycleState(centre=centre), MeasurementOptions())
    assert sol.converged
    assert abs(sol.x[1] / DEG - delta_e) < 0.25
    assert abs(sol.x[2] - float(gt.omega(delta_e * DEG))) < 0.15
    assert sol.damping_slope < 0.0  # unstable: the plant's damping falls with amplitude
    assert sol.measurement.invasiveness < 0.3 * DEG


def test_equilibria_through_the_unstable_trims_match_the_plant() -> None:
    ctl, sim = _controlled('hawk_1dof', seed=5)
    gt = sim.plant.ground_truth()
    rig = sim.rig
    start = -11.0 * DEG
    ctl.run(Reference.constant(float(gt.trim(start)), start), 8.0, ramp=6.0)
    opts = ContinuationOptions((-13.0 * DEG, -9.0 * DEG), theta_step=0.8 * DEG)
    meas = MeasurementOptions(settle=3.0, equilibrium_record=8.0)
    branch = continue_equilibria(ctl, opts, meas)
    de = np.array([p.delta_e for p in branch.points])
    th = np.array([p.theta for p in branch.points])
    assert de.min() < -13.0 * DEG and de.max() > -9.0 * DEG
    assert np.max(np.abs(th - gt.trim(de))) < 0.1 * DEG
    # On (-19.5, -7.5) deg the trim is open-loop unstable: most estimates must say so.
    inside = [p.stable for p in branch.points if -12.5 * DEG < p.delta_e < -9.5 * DEG]
    assert sum(not s for s in inside) >= 0.6 * len(inside)
    assert rig.servo.min <= min(de)


def test_divergence_aborts_and_returns_to_safe() -> None:
    ctl, sim = _controlled('hawk_1dof', seed=1)
    far = Reference.constant(float(sim.plant.trim(sim.rig.servo.safe)) + 10 * DEG,
                             sim.rig.servo.safe)
    with pytest.raises(CbcAbortError, match='loss of lock'):
        ctl.run(far, 5.0)
    assert sim._command == sim.rig.servo.safe


def test_a_whole_run_on_the_stuart_landau_plant_serialises() -> None:
    rig = _rig('stuart_landau_sub')
    plan = CbcPlan(ContinuationOptions((-15.0 * DEG, -11.5 * DEG), theta_step=1.2 * DEG),
                   MeasurementOptions(settle=3.0, equilibrium_record=6.0), cycles=False)
    result = simulate_cbc(rig, plan, seed=3)
    assert result.success
    eq = result.branches[0]
    assert eq.kind == 'equilibrium' and len(eq.points) >= 3
    text = json.dumps(result.to_dict())
    back = CbcResult.from_dict(json.loads(text))
    assert back == result
    assert result.rig_time > 0


def test_a_branch_wholly_inside_the_hopf_fit_range_gives_one_hopf_point() -> None:
    """Both ends of a short branch are the same fit: one Hopf point, not two copies."""
    amplitudes = np.array([1.0, 1.3, 1.6, 1.9]) * DEG
    points = tuple(BranchPoint(delta_e=-12.0 * DEG - 0.1 * a * a / DEG, theta=0.0,
                               amplitude=float(a), omega=7.0, stable=False, residual=0.0,
                               noise_level=0.0, delta_e_stderr=0.01 * DEG)
                   for a in amplitudes)
    found = hopf_points(Branch('cycle', points), 0, (0.5 * DEG, 3.0 * DEG))
    assert len(found) == 1
    assert found[0].delta_e == pytest.approx(-12.0 * DEG, abs=1e-6)
    assert found[0].kind == BifurcationKind.HOPF_SUBCRITICAL


def test_a_cycle_branch_from_a_hopf_point_keeps_its_amplitude_and_honest_errors() -> None:
    """Near the Hopf point A is held (a corrector free in A slid to A = 0, the equilibrium,
    noninvasive everywhere), and each point's δe error bar covers the true branch."""
    ctl, sim = _controlled('stuart_landau_sub', seed=0)
    gt = sim.plant.ground_truth()
    hopf = -12.0 * DEG
    omega = float(gt.omega(hopf))
    ctl.run(Reference.constant(float(gt.trim(hopf)), hopf), 8.0, ramp=4.0)
    opts = ContinuationOptions((-15.0 * DEG, -11.5 * DEG), max_points=7)
    branch = continue_cycles(ctl, (opts.amplitude_start, hopf, omega), float(gt.trim(hopf)),
                             opts, MeasurementOptions())
    amplitudes = [p.amplitude for p in branch.points]
    assert len(amplitudes) == 7, branch.message
    assert min(amplitudes) >= opts.amplitude_start - 1e-9, 'A never slides below its start'
    assert amplitudes[-1] > 2.0 * DEG
    z, bars = [], []
    for p in branch.points:
        crossings = gt.delta_e_at_amplitude('large_unstable', p.amplitude, -15.0 * DEG, hopf)
        truth = float(crossings[0]) if crossings.size else math.nan
        z.append((p.delta_e - truth) / p.delta_e_stderr)
        bars.append(p.delta_e_stderr)
    # The bars cover the truth (they were the deflection's record noise alone, 0.01 deg,
    # 20-60 times too small), and they say something: at the Hopf point the mismatch hardly
    # depends on δe₀, so one bar may be wide there, not the typical one.
    assert np.mean(np.abs(z) <= 2.5) >= 0.7, np.round(z, 1)
    assert np.median(bars) < 1.0 * DEG
