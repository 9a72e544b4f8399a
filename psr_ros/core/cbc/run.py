"""A full control-based continuation run through the rig interface, and its offline simulation.

``run_cbc`` is the whole procedure against any ``RigInterface``: take over the rig at its safe
deflection, trace the equilibrium branch across the range (stabilised, unstable parts
included), start a cycle branch at every Hopf candidate (the equilibria's eigenvalue
crossings) not already covered, continue it by pseudo-arclength through its folds, locate the
special points, and return the rig to safe. ``simulate_cbc`` runs it against the emulated rig
(``SimulatedRig``) after checking the controller on the emulator plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.cbc.branch import (
    ContinuationOptions,
    continue_cycles,
    continue_equilibria,
    move_to_equilibrium,
)
from psr_ros.core.cbc.controller import design_controller, verify_on_plant
from psr_ros.core.cbc.emulated_rig import SimulatedRig
from psr_ros.core.cbc.experiment import (
    CbcAbortError,
    CbcStoppedError,
    ControlledRig,
    Reference,
)
from psr_ros.core.cbc.report import special_points_of
from psr_ros.core.cbc.result import Branch, CbcResult
from psr_ros.core.cbc.solver import MeasurementOptions
from psr_ros.core.cbc.special import eigenvalue_crossings

if TYPE_CHECKING:
    from collections.abc import Callable

    from psr_ros.core.cbc.controller import ControllerDesign
    from psr_ros.core.cbc.result import BranchKind, BranchPoint
    from psr_ros.core.cbc.rig_interface import RigInterface
    from psr_ros.core.rig.config import RigConfig

__all__ = ['CbcPlan', 'run_cbc', 'simulate_cbc']

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class CbcPlan:
    """What a run explores and how carefully.

    Attributes:
        continuation: Branch extents and step control.
        measurement: Settling, record lengths and convergence tolerances.
        hopf_fit: (lowest, highest) amplitude of the cycles in a Hopf fit, rad.
        cycle_starts: Hopf candidates (δe, rad) to start cycle branches from; None: the
            equilibrium branch's eigenvalue crossings.
        cycles: Trace cycle branches at all (False: the equilibrium branch only).
        start: δe of the equilibrium branch's start, rad: the rig walks there along its
            equilibria (unrecorded), then the branch is traced one way, to the end of
            ``delta_e_range`` farther from it. None: both ways from the safe deflection.
    """

    continuation: ContinuationOptions
    measurement: MeasurementOptions = field(default_factory=MeasurementOptions)
    hopf_fit: tuple[float, float] = (0.5 * _DEG, 2.2 * _DEG)
    cycle_starts: tuple[float, ...] | None = None
    cycles: bool = True
    start: float | None = None


def _covered(branches: list[Branch], delta_e: float, tol: float) -> bool:
    """A cycle branch already reached small amplitude near this δe."""
    for b in branches:
        if b.kind != 'cycle' or not b.points:
            continue
        for p in (b.points[0], b.points[-1]):
            if abs(p.delta_e - delta_e) < tol and p.amplitude < 2.0 * _DEG:
                return True
    return False


def run_cbc(rig: RigInterface, config: RigConfig, design: ControllerDesign, plan: CbcPlan, *,
            on_point: Callable[[int, BranchPoint], None] | None = None,
            should_stop: Callable[[], bool] | None = None,
            recover_from_aborts: bool = True) -> CbcResult:
    """Run control-based continuation on a rig.

    Args:
        rig: The rig interface (at its safe deflection).
        config: Rig configuration (servo envelope, stops).
        design: An accepted controller (``design_controller``/``check_controller``).
        plan: What to explore.
        on_point: Called with (branch index, point) for every converged point as it is
            measured (equilibria are branch 0, cycle branches follow in order).
        should_stop: Asked before every sample; True ends the run (the rig made safe) with
            what has been measured so far.
        recover_from_aborts: After a divergence, re-engage and go on with the next stage (an
            emulated rig); False: a divergence ends the run.

    Returns:
        Branches, special points and the rig time used. The rig is left safe.
    """
    ctl = ControlledRig(rig, design, config)
    ctl.should_stop = should_stop
    ctl.recover_from_aborts = recover_from_aborts
    opts, meas = plan.continuation, plan.measurement
    branches: list[Branch] = []
    notes: list[str] = []
    success = True
    # Points as they come, so that a run ended mid-branch still returns what it measured.
    partial: list[BranchPoint] = []
    current: list[BranchKind] = ['equilibrium']

    def record(point: BranchPoint) -> None:
        partial.append(point)
        if on_point is not None:
            on_point(len(branches), point)

    try:
        ctl.engage(config.servo.safe)
        direction = None
        if plan.start is not None:
            move_to_equilibrium(ctl, plan.start, opts, meas)
            lo, hi = opts.delta_e_range
            far = lo if abs(lo - plan.start) > abs(hi - plan.start) else hi
            slope = design.model.stiffness / design.model.effectiveness
            direction = math.copysign(1.0, (far - plan.start) / slope)
        eq = continue_equilibria(ctl, opts, meas, direction=direction, on_point=record)
        partial.clear()
        branches.append(eq)
        crossings = eigenvalue_crossings(eq)
        starts = list(plan.cycle_starts) if plan.cycle_starts is not None else \
            [c[0] for c in crossings]
        if plan.cycles:
            for de_h in starts:
                if ctl.rig_time > opts.max_rig_time:
                    notes.append('rig-time budget reached before all cycle branches')
                    success = False
                    break
                if _covered(branches, de_h, 1.0 * _DEG):
                    continue
                near = min(eq.points, key=lambda p: abs(p.delta_e - de_h))
                omega = near.omega if math.isfinite(near.omega) and near.omega > 0 else \
                    math.sqrt(design.model.stiffness)
                current[0] = 'cycle'
                # Move onto the equilibrium there before the cycle reference starts.
                ctl.run(Reference.constant(near.theta, de_h), meas.settle + 2.0, ramp=3.0)
                branch = continue_cycles(ctl, (opts.amplitude_start, de_h, omega), near.theta,
                                         opts, meas, on_point=record)
                partial.clear()
                branches.append(branch)
                if 'aborted' in branch.message:
                    success = False
    except (CbcAbortError, CbcStoppedError) as error:
        notes.append(str(error))
        success = False
        if partial:
            points = sorted(partial, key=lambda p: p.delta_e) if current[0] == 'equilibrium' \
                else list(partial)
            branches.append(Branch(current[0], tuple(points), str(error)))
    finally:
        ctl.make_safe()
    specials = special_points_of(branches, plan.hopf_fit)
    return CbcResult(tuple(branches), tuple(specials), ctl.rig_time, design.summary(), success,
                     '; '.join(notes) or 'done', tuple(b.message for b in branches))


def simulate_cbc(config: RigConfig, plan: CbcPlan, *, seed: int = 0, turbulence: bool = True,
                 sensors: bool = True) -> CbcResult:
    """Offline CBC against the emulator plant of a rig configuration.

    The controller is designed from the configuration, checked on its linear model and on the
    emulator plant's trims across the plan's range, and only then run.

    Raises:
        ControllerRefusedError: If the controller fails a check (nothing has run).
    """
    design = design_controller(config)
    rig = SimulatedRig(config, seed=seed, turbulence=turbulence, sensors=sensors)
    lo, hi = plan.continuation.delta_e_range
    verify_on_plant(design, rig.plant, config, np.linspace(lo, hi, 21))
    return run_cbc(rig, config, design, plan)
