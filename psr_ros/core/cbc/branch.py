"""Continuation of controlled branches: equilibria in θ*, cycles by pseudo-arclength in (A, δe).

Equilibria are stepped in the reference θ* (Sieber & Krauskopf, "Control based bifurcation
analysis for experiments"): every θ* is a controlled equilibrium, so the curve θ(δe) is traced
through its unstable parts and around folds in δe. δe₀ is predicted by secant extrapolation.

Cycles are continued by pseudo-arclength in the plane of the first-harmonic amplitude A and
δe₀ (scaled to degrees), with ω solved along: a secant predictor, the corrector of
``solver.solve_cycle`` with the arclength condition, and step control (grow after an easy
point, halve after a failed one). Because A is an unknown of the corrector, the branch passes
the cyclic fold (a turning point of δe₀ in A) and reaches the unstable cycles (Renson, Barton
& Neild, "Experimental tracking of limit-point bifurcations and backbone curves using
control-based continuation").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.cbc.experiment import CbcAbortError, Reference
from psr_ros.core.cbc.result import Branch, BranchPoint
from psr_ros.core.cbc.solver import (
    CycleState,
    MeasurementOptions,
    measure_equilibrium,
    solve_cycle,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from numpy.typing import NDArray

    from psr_ros.core.cbc.experiment import ControlledRig
    from psr_ros.core.cbc.solver import CycleSolution, EquilibriumSolution

__all__ = ['ContinuationOptions', 'continue_cycles', 'continue_equilibria',
           'move_to_equilibrium']

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class ContinuationOptions:
    """Branch extents and step control (rad, rad/s, s).

    Attributes:
        delta_e_range: (low, high) deflections to explore, rad.
        theta_step: Largest θ* step along the equilibrium branch, rad.
        max_delta_e_step: Largest δe spacing of equilibria, rad (smaller θ* steps where the
            trim is flat).
        small_amplitude: Below this cycle amplitude the arclength step is at most
            ``arclength_small`` (dense points for the Hopf fits), rad.
        arclength_small: That step, deg.
        amplitude_start: First cycle amplitude from a Hopf point, rad.
        amplitude_min: A cycle branch ends below this amplitude (at a Hopf point), rad.
        amplitude_max: ... or above this one, rad.
        arclength_step: Initial pseudo-arclength step, in degrees of (A, δe).
        arclength_min: Smallest step before the branch is given up, deg.
        arclength_max: Largest step, deg.
        max_points: Points per cycle branch at most.
        max_rig_time: Rig-time budget of the whole run, s.
    """

    delta_e_range: tuple[float, float]
    theta_step: float = 0.6 * _DEG
    max_delta_e_step: float = 0.6 * _DEG
    small_amplitude: float = 2.4 * _DEG
    arclength_small: float = 0.3
    amplitude_start: float = 1.0 * _DEG
    amplitude_min: float = 0.45 * _DEG
    amplitude_max: float = 12.0 * _DEG
    arclength_step: float = 0.5
    arclength_min: float = 0.15
    arclength_max: float = 0.9
    max_points: int = 80
    max_rig_time: float = 7200.0


def _equilibrium_point(sol: EquilibriumSolution) -> BranchPoint:
    lead = sol.eigenvalues[0]
    return BranchPoint(delta_e=sol.delta_e[0], theta=sol.theta[0], amplitude=0.0,
                       omega=abs(lead.imag), stable=bool(lead.real < 0.0),
                       residual=sol.residual, noise_level=sol.noise_level,
                       delta_e_stderr=sol.delta_e[1], theta_stderr=sol.theta[1],
                       amplitude_stderr=0.0, growth_rate=-lead.real, rig_time=sol.rig_time)


def move_to_equilibrium(ctl: ControlledRig, delta_e: float, opts: ContinuationOptions,
                        meas: MeasurementOptions, tolerance: float | None = None) -> None:
    """Walk the controlled rig along its equilibria to the one at ``delta_e``, unrecorded.

    θ* steps by at most ``theta_step`` (predicted from the model's trim slope, corrected by the
    mean deflection measured after each settle), so the rig never leaves its branch on the way.

    Args:
        tolerance: Stop when the mean deflection is this close, rad (default a quarter of
            ``max_delta_e_step``).

    Raises:
        CbcAbortError: On divergence (the rig is then safe), or if the target is not reached.
    """
    tol = 0.25 * opts.max_delta_e_step if tolerance is None else tolerance
    ref = ctl.reference
    assert ref is not None, 'engage the rig first'
    theta, de0 = ref.series.mean, ref.delta_e0
    slope = _trim_slope(ctl)
    reach = abs(delta_e - de0) / max(opts.theta_step * abs(slope), 1e-9)
    for _ in range(int(reach) + 12):
        hold = Reference.constant(theta, de0)
        ctl.run(hold, meas.settle, ramp=meas.ramp)
        rec = ctl.run(hold, 1.0, record=True)
        assert rec is not None
        de_mean = float(np.mean(rec.delta_e))
        error = delta_e - de_mean
        if abs(error) <= tol:
            return
        step = float(np.clip(error / slope, -opts.theta_step, opts.theta_step))
        theta += step
        de0 = de_mean + step * slope
    raise CbcAbortError(f'the equilibrium at δe = {math.degrees(delta_e):.2f} deg was not '
                        f'reached (mean deflection {math.degrees(de_mean):.2f} deg)')


def continue_equilibria(ctl: ControlledRig, opts: ContinuationOptions,
                        meas: MeasurementOptions, *, direction: float | None = None,
                        on_point: Callable[[BranchPoint], None] | None = None) -> Branch:
    """Trace the equilibrium branch across ``delta_e_range`` from where the rig is.

    Starting at the engaged state, θ* steps one way until the mean deflection leaves the
    range, then the loop moves (unrecorded) back to the start and steps the other way.

    Args:
        direction: Step θ* this way only (+1 or −1), from one end of the range to the other;
            None: both ways from where the rig is.
        on_point: Called with every point as it is measured.

    Returns:
        The branch, ordered by δe; its message says how each side ended.
    """
    lo, hi = opts.delta_e_range
    start_ref = ctl.reference
    assert start_ref is not None, 'engage the rig first'
    theta0, de0 = start_ref.series.mean, start_ref.delta_e0
    first = measure_equilibrium(ctl, theta0, de0, meas)
    if on_point is not None:
        on_point(_equilibrium_point(first))
    sides: list[list[EquilibriumSolution]] = []
    notes = []
    for sign in ((1.0, -1.0) if direction is None else (float(np.sign(direction)),)):
        sols = [first]
        while True:
            if ctl.rig_time > opts.max_rig_time:
                notes.append('rig-time budget reached')
                break
            last = sols[-1]
            step = opts.theta_step
            if len(sols) >= 2:
                a, b = sols[-2], sols[-1]
                slope = (b.delta_e[0] - a.delta_e[0]) / (b.theta[0] - a.theta[0])
                # Where the trim is flat in δe, smaller θ* steps keep the δe spacing.
                step = min(step, opts.max_delta_e_step / max(abs(slope), 1e-6))
                theta_ref = last.theta_ref + sign * step
                guess = b.delta_e[0] + slope * (theta_ref - b.theta[0])
            else:
                theta_ref = last.theta_ref + sign * step
                guess = last.delta_e[0] + sign * step * _trim_slope(ctl)
            try:
                sol = measure_equilibrium(ctl, theta_ref, guess, meas)
            except CbcAbortError as error:
                if not ctl.recover_from_aborts:
                    raise
                notes.append(str(error))
                ctl.engage()
                break
            sols.append(sol)
            if on_point is not None:
                on_point(_equilibrium_point(sol))
            if not lo <= sol.delta_e[0] <= hi:
                break
        sides.append(sols)
        if sign > 0 and direction is None:
            # Back to the start, unrecorded, before the other side.
            ctl.run(Reference.constant(theta0, de0), meas.settle + 2.0, ramp=2.0)
    ordered = sides[1][:0:-1] + sides[0] if len(sides) == 2 else sides[0]
    points = [_equilibrium_point(s) for s in ordered]
    points.sort(key=lambda p: p.delta_e)
    return Branch('equilibrium', tuple(points), '; '.join(notes) or 'range covered')


def _trim_slope(ctl: ControlledRig) -> float:
    """dδe/dθ of the model's trim, ω²/b (to predict the first step)."""
    m = ctl.design.model
    return m.stiffness / m.effectiveness


def _cycle_point(sol: CycleSolution) -> BranchPoint:
    m = sol.measurement
    amp, de0, om = sol.x
    harm = tuple((float(c.real), float(-c.imag)) for c in m.theta.harmonics)
    # Where the non-invasive δe₀ is (from the mismatch's noise and its sensitivity to δe₀),
    # and how well the record measures the mean deflection there.
    se_de = math.hypot(m.delta_e_mean[1], sol.delta_e_stderr) \
        if math.isfinite(sol.delta_e_stderr) else m.delta_e_mean[1]
    stable = None if not math.isfinite(sol.damping_slope) else bool(sol.damping_slope > 0.0)
    return BranchPoint(delta_e=de0 if sol.averaged else m.delta_e_mean[0], theta=m.theta.mean,
                       amplitude=amp, omega=om, stable=stable, residual=m.invasiveness,
                       noise_level=m.invasiveness_stderr, delta_e_stderr=se_de,
                       theta_stderr=math.nan, amplitude_stderr=m.theta_stderr[0],
                       harmonics=harm, growth_rate=sol.damping_slope * amp,
                       rig_time=sol.rig_time)


def continue_cycles(ctl: ControlledRig, start: tuple[float, float, float], centre: float,
                    opts: ContinuationOptions, meas: MeasurementOptions, *,
                    on_point: Callable[[BranchPoint], None] | None = None) -> Branch:
    """Continue a cycle branch from (A, δe₀, ω) near a Hopf point, A increasing first.

    Args:
        ctl: The controlled rig (engaged, on the equilibrium at the start's δe₀).
        start: Initial (A, δe₀, ω).
        centre: Initial cycle centre (the equilibrium θ there), rad.
        opts: Extents and step control.
        meas: Measurement options.
        on_point: Called with every converged point as it is measured.

    Returns:
        The branch; its message says how it ended (Hopf reached, range left, budget, abort).
    """
    lo, hi = opts.delta_e_range
    scale = np.array([1.0 / _DEG, 1.0 / _DEG])
    state = CycleState(centre=centre)
    points: list[BranchPoint] = []
    sols: list[CycleSolution] = []
    ds = opts.arclength_step
    message = 'point budget reached'
    guess = np.array(start, float)
    tangent = None
    failures = 0
    while len(points) < opts.max_points:
        if ctl.rig_time > opts.max_rig_time:
            message = 'rig-time budget reached'
            break
        try:
            sol = solve_cycle(ctl, tuple(guess), state, meas, tangent=tangent,
                              scale=scale if tangent is not None else None)
        except CbcAbortError as error:
            if not ctl.recover_from_aborts:
                raise
            message = str(error)
            ctl.engage()
            break
        if not sol.converged:
            failures += 1
            ds *= 0.5
            state.jacobian = None  # refresh by finite differences
            if ds < opts.arclength_min or not sols or failures > 3:
                message = 'corrector failed to converge at the smallest step'
                break
            guess, tangent = _next_step(sols, ds, scale, opts)
            continue
        failures = 0
        sols.append(sol)
        points.append(_cycle_point(sol))
        if on_point is not None:
            on_point(points[-1])
        amp, de0, _ = sol.x
        if amp < opts.amplitude_min and len(sols) > 2:
            message = 'amplitude fell to the Hopf point'
            break
        if not lo <= de0 <= hi:
            message = 'left the deflection range'
            break
        if amp > opts.amplitude_max:
            message = 'amplitude limit reached'
            break
        if sol.iterations <= 3:
            ds = min(ds * 1.4, opts.arclength_max)
        if len(sols) == 1:
            # Second point by natural parameter (A up), then secant predictions.
            guess = np.array([amp + min(ds, opts.arclength_small) * _DEG, de0, sol.x[2]])
            tangent = None
            continue
        guess, tangent = _next_step(sols, ds, scale, opts)
    return Branch('cycle', tuple(points), message)


def _next_step(sols: list[CycleSolution], ds: float, scale: np.ndarray,
               opts: ContinuationOptions) -> tuple[np.ndarray, np.ndarray | None]:
    """The next point's predicted (A, δe₀, ω) and the corrector's tangent (None: A held).

    Near a Hopf point (below ``small_amplitude``) the branch is single-valued in A (δe₀ =
    δe_H + c A²), so A is stepped by min(ds, arclength_small) deg the way the branch goes and
    held, δe₀ and ω extrapolated linearly in A: a corrector free in A slides toward A = 0, the
    equilibrium, which is noninvasive at every δe₀. Elsewhere the pseudo-arclength predictor
    and its tangent pass any turning point.
    """
    if len(sols) < 2:
        return _predict(sols, min(ds, opts.arclength_small), scale, None), None
    last, prev = np.array(sols[-1].x), np.array(sols[-2].x)
    tangent = _secant(sols, scale)
    if last[0] < opts.small_amplitude:
        change = last[0] - prev[0]
        step_a = math.copysign(min(ds, opts.arclength_small) * _DEG, change or 1.0)
        guess: NDArray[np.float64] = last + np.array([step_a, 0.0, 0.0]) \
            if abs(change) < 1e-3 * _DEG else last + (last - prev) * (step_a / change)
    else:
        guess = _predict(sols, ds, scale, tangent)
    return guess, None if guess[0] < opts.small_amplitude else tangent


def _secant(sols: list[CycleSolution], scale: np.ndarray) -> np.ndarray:
    a = np.array(sols[-2].x[:2]) * scale
    b = np.array(sols[-1].x[:2]) * scale
    t = b - a
    unit: NDArray[np.float64] = t / float(np.linalg.norm(t))
    return unit


def _predict(sols: list[CycleSolution], ds: float, scale: np.ndarray,
             tangent: np.ndarray | None) -> np.ndarray:
    last = np.array(sols[-1].x)
    if tangent is None or len(sols) < 2:
        first: NDArray[np.float64] = last + np.array([ds * _DEG, 0.0, 0.0])
        return first
    step = tangent * ds / scale
    om_slope = 0.0
    if len(sols) >= 2:
        a, b = np.array(sols[-2].x), np.array(sols[-1].x)
        dist = float(np.linalg.norm((b[:2] - a[:2]) * scale))
        om_slope = (b[2] - a[2]) / dist if dist > 0 else 0.0
    guess: NDArray[np.float64] = last + np.array([step[0], step[1], om_slope * ds])
    return guess
