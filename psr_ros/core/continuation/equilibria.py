"""Equilibrium branches (``continue_equilibria``: their folds and Hopf points) and the first
Lyapunov coefficient that tells a Hopf point's criticality.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.continuation.curve import (
    Counter,
    Point,
    Trace,
    _EquilibriumSystem,
    _hopf_test,
    _merge,
    _special,
    correct,
    fold_test,
    follow,
    jacobians,
    tangent,
)
from psr_ros.core.continuation.types import (
    ContinuationBranch,
    ContinuationOptions,
    ContinuationProblem,
    ContinuationResult,
    SpecialPoint,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'continue_equilibria',
    'first_lyapunov_coefficient',
]


# ---- equilibria -----------------------------------------------------------------------------


def _start_equilibrium(system: _EquilibriumSystem, x0: NDArray[np.float64], p0: float,
                       opts: ContinuationOptions) -> Point | None:
    y0 = np.concatenate([np.asarray(x0, dtype=float), [p0]])
    y, jac, _, ok = correct(system, y0, opts, fix_param=p0)
    if not ok:
        return None
    t = tangent(system, jac, None)
    # Orient towards increasing parameter (the caller picks the directions).
    if t[-1] < 0.0:
        t = -t
    spec, stable = system.spectrum(y, jac)
    return Point(y, t, jac, spec, stable)


def _hopf_valid(pt: Point, smooth: bool, a: Point, b: Point) -> tuple[bool, float]:
    """A genuine Hopf (not a neutral saddle): a complex pair at the point (or both sides)."""
    def pair_freq(p: Point) -> float:
        ev = p.spectrum
        cplx = ev[np.abs(ev.imag) > 1e-9 * (1.0 + np.abs(ev).max())]
        if cplx.size == 0:
            return math.nan
        return float(np.abs(cplx[np.argmin(np.abs(cplx.real))].imag))

    w = pair_freq(pt)
    if smooth:
        return math.isfinite(w), w
    wa, wb = pair_freq(a), pair_freq(b)
    return math.isfinite(wa) and math.isfinite(wb), w if math.isfinite(w) else 0.5 * (wa + wb)


def continue_equilibria(problem: ContinuationProblem, x0: Sequence[float] | NDArray[np.float64],
                        p0: float, p_span: tuple[float, float] | None = None,
                        options: ContinuationOptions | None = None) -> ContinuationResult:
    """Follow the equilibrium branch through (x0, p0) in both directions within p_span.

    Args:
        problem: The ODE.
        x0: Guess of the equilibrium at p0 (state units).
        p0: Starting parameter (SI/rad); corrected at fixed p0.
        p_span: (lo, hi) to stay in; default the problem's bounds (clipped to them).
        options: Step control.

    Returns:
        One branch with eigenvalues and stability, and its folds and Hopf points (Hopf
        criticality from l1 where it exists, else ``'hopf'``).
    """
    t0 = time.perf_counter()
    opts = options or ContinuationOptions()
    f = Counter(problem)
    system = _EquilibriumSystem(f, opts)
    bounds = _span(problem, p_span)
    start = _start_equilibrium(system, np.asarray(x0, dtype=float), float(p0), opts)
    if start is None:
        msg = f'no equilibrium found near the initial guess at parameter {p0:.6g}'
        return ContinuationResult((), (), False, msg, f.calls, time.perf_counter() - t0)
    tests = {BifurcationKind.FOLD: fold_test, BifurcationKind.HOPF: _hopf_test}
    back = follow(system, start, -1.0, bounds, opts, tests) if p0 > bounds[0] else Trace()
    fwd = follow(system, start, 1.0, bounds, opts, tests) if p0 < bounds[1] else Trace()
    k = problem.output_index
    branch = _merge('equilibrium', back, fwd, k, problem.dim)
    specials: list[SpecialPoint] = []
    for trace in (back, fwd):
        for name, pt, smooth in trace.events:
            sp = _special(name, pt, system, 0, smooth, k)
            if name == 'hopf':
                a, b = _neighbours(trace, pt)
                valid, w = _hopf_valid(pt, smooth, a, b)
                if not valid:
                    continue
                side = _stable_side(a, b)
                l1 = first_lyapunov_coefficient(problem, pt.y[:-1], float(pt.y[-1]),
                                                opts.fd_step) if smooth else math.nan
                typ, src = 'hopf', ''
                if math.isfinite(l1) and abs(l1) > 1e-8:
                    typ = (BifurcationKind.HOPF_SUBCRITICAL if l1 > 0.0
                           else BifurcationKind.HOPF_SUPERCRITICAL)
                    src = 'lyapunov'
                note = '' if smooth else ('non-smooth Hopf: the eigenvalues jump across the '
                                          'imaginary axis; l1 undefined')
                sp = replace(sp, type=typ, frequency=w, lyapunov_coefficient=l1,
                             criticality_from=src, stable_side=side, message=note)
            else:
                a, b = _neighbours(trace, pt)
                sp = replace(sp, stable_side=_stable_side(a, b))
            specials.append(sp)
    specials.sort(key=lambda s: s.parameter)
    return ContinuationResult((branch,), tuple(specials), branch.success,
                              summary((branch,)), f.calls, time.perf_counter() - t0)


def _neighbours(trace: Trace, pt: Point) -> tuple[Point, Point]:
    """The accepted points on either side of a located point (in parameter)."""
    ps = np.array([q.y[-1] for q in trace.points])
    p = pt.y[-1]
    below = [q for q, v in zip(trace.points, ps) if v < p]
    above = [q for q, v in zip(trace.points, ps) if v > p]
    a = max(below, key=lambda q: q.y[-1]) if below else pt
    b = min(above, key=lambda q: q.y[-1]) if above else pt
    return a, b


def _stable_side(below: Point, above: Point) -> int:
    if below.stable == above.stable:
        return 0
    return 1 if above.stable else -1


def _span(problem: ContinuationProblem, p_span: tuple[float, float] | None
          ) -> tuple[float, float]:
    lo, hi = problem.param_bounds
    if p_span is None:
        return lo, hi
    a, b = sorted(float(v) for v in p_span)
    return max(a, lo), min(b, hi)


def summary(branches: Sequence[ContinuationBranch]) -> str:
    bad = [f'{b.kind} branch {i} unfinished ({b.status}): {b.message}'
           for i, b in enumerate(branches) if not b.success]
    if not branches:
        return 'no branch computed'
    return '; '.join(bad) if bad else f'{len(branches)} branch(es) completed'


# ---- Lyapunov coefficient ---------------------------------------------------------------------


def first_lyapunov_coefficient(problem: ContinuationProblem,
                               x: Sequence[float] | NDArray[np.float64],
                               p: float, fd_step: float = 1e-6) -> float:
    """First Lyapunov coefficient l1 at a Hopf equilibrium (Kuznetsov's formula).

    Computed in the scaled coordinates z = x / state_scale with |q| = 1 and <p, q> = 1; the
    multilinear forms B and C come from central differences of f (step ~1e-3 of the scale
    for the third derivatives). Only the sign is coordinate independent.

    Args:
        problem: The ODE.
        x: The equilibrium (state units).
        p: The Hopf parameter value.
        fd_step: Step for the Jacobian, relative to the scales.

    Returns:
        l1 (negative: supercritical); nan if the critical pair cannot be identified.
    """
    xs = np.asarray(problem.state_scale, dtype=float)
    x = np.asarray(x, dtype=float)
    f = Counter(problem)

    def g(z: NDArray[np.float64]) -> NDArray[np.float64]:
        # Scaled field on stacks of scaled states (n, m).
        scaled: NDArray[np.float64] = f(x[:, None] + z * xs[:, None], p) / xs[:, None]
        return scaled

    n = problem.dim
    a = jacobians(f, x[:, None], p, fd_step * xs)[0] * xs[None, :] / xs[:, None]
    ev, vr = np.linalg.eig(a)
    cands = np.flatnonzero(ev.imag > 1e-9 * (1.0 + np.abs(ev).max()))
    if cands.size == 0:
        return math.nan
    i = cands[np.argmin(np.abs(ev[cands].real))]
    omega = float(ev[i].imag)
    q = vr[:, i] / np.linalg.norm(vr[:, i])
    evl, vl = np.linalg.eig(a.T)
    j = int(np.argmin(np.abs(evl - (-1j * omega))))
    pv = vl[:, j]
    pv = pv / np.conj(np.vdot(pv, q))  # <p, q> = conj(p) . q = 1
    h2, h3 = 1e-4, 2e-3

    def bform(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Symmetric bilinear form B(u, v) for real u, v."""
        z = np.stack([h2 * (u + v), h2 * (u - v), h2 * (-u + v), -h2 * (u + v)], axis=1)
        r = g(z)
        return (r[:, 0] - r[:, 1] - r[:, 2] + r[:, 3]) / (4.0 * h2 * h2)

    def bc(u: NDArray[np.complex128], v: NDArray[np.complex128]) -> NDArray[np.complex128]:
        """B for complex arguments by bilinearity."""
        ur, ui, vr_, vi = u.real, u.imag, v.real, v.imag
        b: NDArray[np.complex128] = ((bform(ur, vr_) - bform(ui, vi))
                                     + 1j * (bform(ur, vi) + bform(ui, vr_)))
        return b

    def cube(u: NDArray[np.float64]) -> NDArray[np.float64]:
        """C(u, u, u) for real u."""
        z = np.stack([2 * h3 * u, h3 * u, -h3 * u, -2 * h3 * u], axis=1)
        r = g(z)
        return (r[:, 0] - 2.0 * r[:, 1] + 2.0 * r[:, 2] - r[:, 3]) / (2.0 * h3**3)

    qa, qb = q.real, q.imag
    c_aab = (cube(qa + qb) - cube(qa - qb) - 2.0 * cube(qb)) / 6.0
    c_abb = (cube(qb + qa) - cube(qb - qa) - 2.0 * cube(qa)) / 6.0
    c_qqqb = cube(qa) + c_abb + 1j * (c_aab + cube(qb))
    b_qqb = bform(qa, qa) + bform(qb, qb)
    b_qq = bc(q, q)
    try:
        s1 = np.linalg.solve(a, b_qqb)
        shifted = np.asarray(2j * omega * np.eye(n) - a, dtype=np.complex128)
        s2 = np.linalg.solve(shifted, b_qq).astype(np.complex128, copy=False)
    except np.linalg.LinAlgError:
        return math.nan
    val = (np.vdot(pv, c_qqqb) - 2.0 * np.vdot(pv, bc(q, s1.astype(complex)))
           + np.vdot(pv, bc(q.conj(), s2)))
    return float(val.real / (2.0 * omega))
