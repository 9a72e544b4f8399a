"""Periodic-orbit branches, followed from a guessed orbit (``continue_cycles``) or started at a
Hopf point (``switch_at_hopf``), with their cyclic folds and period doublings.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.continuation.curve import (
    Counter,
    Point,
    Trace,
    _branch,
    _cycle_extrema,
    _CycleSystem,
    _dot,
    _pd_test,
    _resample,
    correct,
    fold_test,
    follow,
    jacobians,
    tangent,
)
from psr_ros.core.continuation.equilibria import _span, summary
from psr_ros.core.continuation.types import (
    BOUND,
    HOPF_END,
    STEP_FAILED,
    ContinuationOptions,
    ContinuationProblem,
    ContinuationResult,
    SpecialPoint,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'continue_cycles',
    'switch_at_hopf',
]


def _cycle_point(system: _CycleSystem, y: NDArray[np.float64], jac: NDArray[np.float64],
                 prev_tangent: NDArray[np.float64]) -> Point:
    t = tangent(system, jac, prev_tangent)
    spec, stable = system.spectrum(y, jac)
    return Point(y, t, jac, spec, stable, system.m)


def _follow_cycles(system: _CycleSystem, start: Point, bounds: tuple[float, float],
                   opts: ContinuationOptions) -> tuple[Trace, _CycleSystem]:
    """Follow a cycle branch in the direction of start.tangent, refining the mesh if needed."""
    tests = {BifurcationKind.CYCLIC_FOLD: fold_test, BifurcationKind.PERIOD_DOUBLING: _pd_test}
    total = Trace()
    cur = start
    steps_left = opts.max_steps
    while True:
        tr = follow(system, cur, 1.0, bounds, replace(opts, max_steps=steps_left), tests)
        # Mesh check on the points of this pass; refine and resume from the first bad one.
        bad = next((i for i, pt in enumerate(tr.points) if system.tail(pt.y) > opts.tail_tol),
                   None)
        if bad is None or system.m * 2 > opts.max_mesh_points:
            total.points += tr.points if not total.points else tr.points[1:]
            total.events += tr.events
            total.status, total.message = tr.status, tr.message
            if bad is not None:
                total.message += (f'; orbit not resolved by {system.m} mesh points near parameter '
                                  f'{tr.points[bad].y[-1]:.6g}')
            return total, system
        keep = tr.points[:max(bad, 1)]
        total.points += keep if not total.points else keep[1:]
        total.events += [e for e in tr.events
                         if _between(e[1].y[-1], keep[0].y[-1], keep[-1].y[-1])]
        steps_left = max(steps_left - len(keep), 1)
        last = keep[-1]
        new_sys = _CycleSystem(system.f, opts, 2 * system.m)
        y = _refined(system, new_sys, last.y)
        new_sys.set_reference(y)
        y, jac, _, ok = correct(new_sys, y, opts, fix_param=float(y[-1]))
        if not ok:
            total.status = STEP_FAILED
            total.message = f'mesh refinement to {new_sys.m} points failed at {y[-1]:.6g}'
            return total, system
        t = _refined(system, new_sys, last.tangent)
        cur = _cycle_point(new_sys, y, jac, t / math.sqrt(_dot(new_sys, t, t)))
        system = new_sys


def _between(v: float, a: float, b: float) -> bool:
    return min(a, b) <= v <= max(a, b)


def _refined(old: _CycleSystem, new: _CycleSystem, y: NDArray[np.float64]
             ) -> NDArray[np.float64]:
    u = _resample(old.profile(y), new.m)
    return np.concatenate([u.ravel(), y[-2:]])


def continue_cycles(problem: ContinuationProblem, profile: NDArray[np.float64], period: float,
                    p0: float, p_span: tuple[float, float] | None = None,
                    options: ContinuationOptions | None = None, *,
                    both_directions: bool = True) -> ContinuationResult:
    """Follow the periodic-orbit branch through a guessed orbit.

    Args:
        problem: The ODE.
        profile: Guess of the orbit on equispaced phases of one period, (M, n) (state units).
        period: Guess of the period (s).
        p0: Parameter of the guess (held fixed for the first correction).
        p_span: (lo, hi) to stay in; default the problem's bounds.
        options: Step control and mesh.
        both_directions: Follow both ways from the start (else increasing parameter first).

    Returns:
        One cycle branch with Floquet multipliers and its cyclic folds and period doublings.
    """
    t0 = time.perf_counter()
    opts = options or ContinuationOptions()
    f = Counter(problem)
    bounds = _span(problem, p_span)
    u = np.asarray(profile, dtype=float)
    m = max(opts.mesh_points, 8)
    m += m % 2
    u = _resample(u, m) if u.shape[0] != m else u
    system = _CycleSystem(f, opts, m)
    y0 = np.concatenate([u.ravel(), [period, p0]])
    system.set_reference(y0)
    y, jac, _, ok = correct(system, y0, opts, fix_param=float(p0))
    if not ok:
        return ContinuationResult((), (), False, f'no periodic orbit found near the guess at '
                                  f'parameter {p0:.6g}', f.calls, time.perf_counter() - t0)
    t = tangent(system, jac, None)
    if t[-1] < 0.0:
        t = -t
    start = _cycle_point(system, y, jac, t)
    fwd, _ = _follow_cycles(system, start, bounds, opts)
    back = Trace()
    if both_directions:
        sys_b = _CycleSystem(f, opts, m)
        back, _ = _follow_cycles(sys_b, replace(start, tangent=-start.tangent), bounds, opts)
    return _cycle_result(problem, back, fwd, f, t0, 0)


def _cycle_result(problem: ContinuationProblem, back: Trace, fwd: Trace, f: Counter,
                  t0: float, index: int) -> ContinuationResult:
    k, n = problem.output_index, problem.dim
    pts_b = back.points
    pts = list(reversed(pts_b[1:])) + fwd.points if pts_b else fwd.points
    ends = [t for t in (back, fwd) if t.points]
    ok = all(t.status in (BOUND, HOPF_END) for t in ends)
    msg = '; '.join(t.message for t in ends if t.message)
    status = next((t.status for t in ends if t.status not in (BOUND, HOPF_END)),
                  ends[-1].status)
    branch = _branch('cycle', pts, k, n, status, ok, msg)
    specials = []
    for trace in ends:
        for name, pt, smooth in trace.events:
            u = pt.y[:-2].reshape(-1, n)
            tmax, tmin = _cycle_extrema(u, k)
            specials.append(SpecialPoint(name, float(pt.y[-1]), 0.5 * (tmax + tmin),
                                         0.5 * (tmax - tmin), u[0].copy(), index,
                                         period=float(pt.y[-2]), smooth=smooth))
    specials.sort(key=lambda s: s.parameter)
    return ContinuationResult((branch,), tuple(specials), ok, summary((branch,)), f.calls,
                              time.perf_counter() - t0)


def switch_at_hopf(problem: ContinuationProblem, hopf: SpecialPoint,
                   p_span: tuple[float, float] | None = None,
                   options: ContinuationOptions | None = None) -> ContinuationResult:
    """Start the cycle branch born at a Hopf point and follow it to its end.

    The first orbit is the equilibrium plus a small multiple of the critical eigenvector's
    oscillation, corrected on the hyperplane that fixes that mode's amplitude (so it cannot
    fall back onto the equilibrium); the branch is then followed away from the Hopf point.

    Args:
        problem: The ODE.
        hopf: A Hopf point from ``continue_equilibria`` (its state, parameter and frequency).
        p_span: (lo, hi) to stay in; default the problem's bounds.
        options: Step control and mesh.

    Returns:
        The cycle branch (its ``message`` says where it ended) and its special points. The
        branch's first point is the first orbit off the Hopf point.
    """
    t0 = time.perf_counter()
    opts = options or ContinuationOptions()
    f = Counter(problem)
    bounds = _span(problem, p_span)
    x_h = np.asarray(hopf.state, dtype=float)
    p_h = float(hopf.parameter)
    xs = np.asarray(problem.state_scale, dtype=float)
    jac = jacobians(f, x_h[:, None], p_h, opts.fd_step * xs)[0]
    ev, vr = np.linalg.eig(jac)
    cands = np.flatnonzero(ev.imag > 0.0)
    if cands.size == 0:
        return ContinuationResult((), (), False, f'no complex eigenvalue pair at the Hopf point '
                                  f'{p_h:.6g}', f.calls, time.perf_counter() - t0)
    w = hopf.frequency if math.isfinite(hopf.frequency) else math.nan
    i = cands[np.argmin(np.abs(ev[cands].imag - w))] if math.isfinite(w) else \
        cands[np.argmin(np.abs(ev[cands].real))]
    omega = float(ev[i].imag)
    q = vr[:, i]
    m = max(opts.mesh_points, 8)
    m += m % 2
    system = _CycleSystem(f, opts, m)
    s = np.arange(m) / m
    mode = np.real(q[None, :] * np.exp(2j * math.pi * s)[:, None])
    y_h = np.concatenate([np.tile(x_h, m), [2.0 * math.pi / omega, p_h]])
    tau = np.concatenate([mode.ravel(), [0.0, 0.0]])
    tau = tau / math.sqrt(_dot(system, tau, tau))
    ds = opts.ds
    first = None
    while ds >= opts.ds_min:
        pred = y_h + ds * tau
        system.set_reference(pred)
        y, jc, _, ok = correct(system, pred, opts, tangent=tau, anchor=pred)
        if ok:
            first = _cycle_point(system, y, jc, tau)
            break
        ds *= 0.5
    if first is None:
        return ContinuationResult((), (), False, f'could not start the cycle branch at the Hopf '
                                  f'point {p_h:.6g}', f.calls, time.perf_counter() - t0)
    fwd, _ = _follow_cycles(system, first, bounds, opts)
    return _cycle_result(problem, Trace(), fwd, f, t0, 0)
