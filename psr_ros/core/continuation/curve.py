"""Pseudo-arclength continuation of equilibria and periodic orbits in one parameter.

Generic over any autonomous ODE ``x' = f(x, p)`` of dimension n >= 2 whose right-hand side
accepts a stack of states (shape (n, m)) at one parameter value. The results are dataclasses
with success flags and messages, in the manner of ``scipy.optimize``; nothing is printed.

Method (AUTO-like, written here because no maintained Python package offers Floquet
multipliers, Lyapunov coefficients, folds of cycles and period doublings together):

* Curves are followed by pseudo-arclength continuation in a *scaled* norm: every state is
  divided by its typical magnitude (``ContinuationProblem.state_scale``) and the parameter by
  ``param_scale``. On a cycle branch the state part is the RMS of the whole orbit profile, so
  the arclength is dominated by the amplitude wherever the branch is steep in the parameter:
  the step is then effectively taken in amplitude and never has to collapse (the paper by
  Davidson, Lowenberg & di Bernardo, "Experimental analysis and modelling of limit cycles in a
  dynamic wind-tunnel rig", needed a 1e-9 deg minimum step in AUTO on its unstable cycle).
* Steps adapt to the Newton iteration count and to the turn of the tangent; a step that fails
  is halved down to ``ds_min``, below which the branch is reported unfinished with the reason.
* Periodic orbits are solved by trigonometric (Fourier pseudo-spectral) collocation on M
  equispaced points of the normalised period, with an integral phase condition. All M points
  go to the right-hand side in one vectorised call, and the Jacobian of f at all of them in one
  more (central differences), so a Newton step costs three calls. The spectral tail of each
  accepted orbit is checked and M doubled when it is not resolved. For the near-harmonic
  orbits of the rig models (exact circles in ``(theta, theta_dot/omega)``) this is exact.
* Stability: eigenvalues of the Jacobian at equilibria; Floquet multipliers of cycles from the
  monodromy matrix, integrated by RK4 along the spectrally interpolated orbit.
* Special points are located by bracketing the sign change of a test function along the
  arclength (each trial point corrected back onto the branch): folds (parameter component of
  the tangent), Hopf points (sum of the critical pair's real parts, i.e. the trace for n = 2
  and the bialternate-product determinant for n > 2; neutral saddles are rejected), cyclic
  folds (tangent on a cycle branch) and period doublings (a real multiplier through -1).
* Hopf points get the first Lyapunov coefficient l1 (Kuznetsov's formula with multilinear
  forms by finite differences, in the scaled coordinates with |q| = 1): l1 < 0 supercritical,
  l1 > 0 subcritical. Where the eigenvalues *jump* across the imaginary axis instead of
  crossing it (a vector field that is only C1 at the equilibrium, like the tanh-envelope
  model), l1 does not exist; the Hopf is then classified from the cycle branch born there
  (cycles on the side where the equilibrium is stable: subcritical).
* Branch switching at a Hopf point starts the cycle branch along the critical eigenvector.

This module holds the nonlinear systems on the curve, the curve following with its special
points, and the packing of followed points into branches. ``continuation.types`` has the
problem, options and results; ``continuation.equilibria`` (with l1), ``continuation.cycles`` and
``continuation.diagram`` are the entry points. All quantities are SI units and radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.continuation.types import (
    BOUND,
    HOPF_END,
    MAX_STEPS,
    STEP_FAILED,
    ContinuationBranch,
    ContinuationOptions,
    ContinuationProblem,
    SpecialPoint,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray


# ---- the nonlinear systems on the curve -------------------------------------------------------


class Counter:
    """Counts right-hand-side calls and turns domain errors into NaN results."""

    def __init__(self, problem: ContinuationProblem) -> None:
        self.problem = problem
        self.calls = 0

    def __call__(self, x: NDArray[np.float64], p: float) -> NDArray[np.float64]:
        self.calls += 1
        lo, hi = self.problem.param_bounds
        if not (lo - 1e-12 <= p <= hi + 1e-12):
            return np.full(x.shape, np.nan)
        try:
            return np.asarray(self.problem.rhs(x, float(min(max(p, lo), hi))), dtype=float)
        except (ValueError, ArithmeticError):
            # Outside the model's domain: the corrector treats NaN as a failed step.
            return np.full(x.shape, np.nan)


def jacobians(f: Counter, x: NDArray[np.float64], p: float, h: NDArray[np.float64]
               ) -> NDArray[np.float64]:
    """Jacobians of f at m states x (n, m) by central differences in one call: (m, n, n)."""
    n, m = x.shape
    # Stack [x + h_k e_k, x - h_k e_k] for every k: one call with 2 n m states.
    pert = np.repeat(x[None, :, :], 2 * n, axis=0)
    for k in range(n):
        pert[2 * k, k] += h[k]
        pert[2 * k + 1, k] -= h[k]
    vals = f(pert.transpose(1, 0, 2).reshape(n, 2 * n * m), p).reshape(n, 2 * n, m)
    jac = np.empty((m, n, n))
    for k in range(n):
        jac[:, :, k] = ((vals[:, 2 * k] - vals[:, 2 * k + 1]) / (2.0 * h[k])).T
    return jac


def _dfdp(f: Counter, x: NDArray[np.float64], p: float, hp: float,
          bounds: tuple[float, float], f0: NDArray[np.float64], side: float
          ) -> NDArray[np.float64]:
    """df/dp at states x (f0 = f(x, p)).

    Central differences where f is smooth in p. Where the two one-sided differences disagree,
    f jumps or kinks in p within the step (a table row, or a set that appears or vanishes, as
    at the tanh-envelope model's cyclic fold): then the difference towards ``side`` (the sign
    of the direction to the last accepted point, where the branch is known to exist) is used.
    """
    lo, hi = bounds
    up, dn = min(p + hp, hi), max(p - hp, lo)
    fu, fd = f(x, up), f(x, dn)
    if up == p or dn == p:
        return (fu - fd) / (up - dn)
    d_up = (fu - f0) / (up - p)
    d_dn = (f0 - fd) / (p - dn)
    scale = np.abs(d_up) + np.abs(d_dn)
    jump = np.abs(d_up - d_dn) > 0.1 * scale + 1e-8 * (1.0 + np.abs(f0)) / hp
    if not np.any(jump):
        return 0.5 * (d_up + d_dn)
    if side == 0.0:
        return 0.5 * (d_up + d_dn)
    return d_up if side > 0.0 else d_dn


def _remember(system: _EquilibriumSystem | _CycleSystem, p: float) -> None:
    if p != system.p_ref:
        system.p_prev, system.p_ref = system.p_ref, p


def _side(system: _EquilibriumSystem | _CycleSystem) -> float:
    # Near a fold of a non-smooth model the missing side lies ahead; the branch is known to
    # exist in the direction it came from.
    d = system.p_prev - system.p_ref
    return math.copysign(1.0, d) if d != 0.0 and math.isfinite(d) else 0.0


class _EquilibriumSystem:
    """f(x, p) = 0; unknowns y = [x, p]."""

    kind = 'equilibrium'

    def __init__(self, f: Counter, opts: ContinuationOptions) -> None:
        pr = f.problem
        self.f = f
        self.n = pr.dim
        self.xs = np.asarray(pr.state_scale, dtype=float)
        self.h = opts.fd_step * self.xs
        self.hp = opts.fd_step * pr.param_scale
        self.weights = np.concatenate([1.0 / self.xs**2, [1.0 / pr.param_scale**2]])
        self.p_ref = math.nan
        self.p_prev = math.nan

    def set_reference(self, y: NDArray[np.float64]) -> None:
        """Remember the last accepted parameters (the side of one-sided differences)."""
        _remember(self, float(y[-1]))

    def side(self, p: float) -> float:
        """Direction the branch came from in the parameter (0 if unknown)."""
        return _side(self)

    def residual_jacobian(self, y: NDArray[np.float64]
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """F (n,) and dF/dy (n, n + 1)."""
        x, p = y[:-1, None], float(y[-1])
        fx = self.f(x, p)[:, 0]
        jx = jacobians(self.f, x, p, self.h)[0]
        fp = _dfdp(self.f, x, p, self.hp, self.f.problem.param_bounds, fx[:, None],
                   self.side(p))[:, 0]
        return fx, np.column_stack([jx, fp])

    def spectrum(self, y: NDArray[np.float64], jac: NDArray[np.float64]
                 ) -> tuple[NDArray[np.complex128], bool]:
        """Eigenvalues (sorted by real part, largest first) and stability."""
        ev = np.linalg.eigvals(jac[:, :-1])
        ev = ev[np.argsort(-ev.real)]
        return ev.astype(complex), bool(np.all(ev.real < 0.0))


def _diff_matrix(m: int) -> NDArray[np.float64]:
    """Fourier differentiation matrix on m equispaced points of [0, 1) (m even)."""
    j = np.arange(m)
    k = j[:, None] - j[None, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        d = math.pi * np.where(k % 2 == 0, 1.0, -1.0) / np.tan(math.pi * k / m)
    d[k == 0] = 0.0
    return d


def _resample(u: NDArray[np.float64], m_new: int) -> NDArray[np.float64]:
    """Trigonometric interpolation of a periodic profile (M, n) onto m_new points."""
    m = u.shape[0]
    c = np.fft.rfft(u, axis=0)
    out = np.zeros((m_new // 2 + 1, u.shape[1]), dtype=complex)
    keep = min(c.shape[0], out.shape[0])
    out[:keep] = c[:keep]
    if m % 2 == 0 and keep == c.shape[0] and m_new > m:
        # The Nyquist mode of the coarse mesh splits between +-m/2 on the finer one.
        out[keep - 1] *= 0.5
    fine: NDArray[np.float64] = np.fft.irfft(out, n=m_new, axis=0) * (m_new / m)
    return fine


class _CycleSystem:
    """Periodic orbits by Fourier collocation; unknowns y = [U (M n), T, p]."""

    kind = 'cycle'

    def __init__(self, f: Counter, opts: ContinuationOptions, m: int) -> None:
        pr = f.problem
        self.f = f
        self.n = pr.dim
        self.m = m
        self.xs = np.asarray(pr.state_scale, dtype=float)
        self.h = opts.fd_step * self.xs
        self.hp = opts.fd_step * pr.param_scale
        self.d = _diff_matrix(m)
        self.dk = np.kron(self.d, np.eye(self.n))
        # Profile part: mean over the mesh, so ||U||^2 is the orbit's mean square (scaled).
        w_u = np.tile(1.0 / self.xs**2, m) / m
        self.weights = np.concatenate([w_u, [1e-4], [1.0 / pr.param_scale**2]])
        self.phase_row = np.zeros(m * self.n)
        self.ref = np.zeros(m * self.n)
        self.p_ref = math.nan
        self.p_prev = math.nan

    def side(self, p: float) -> float:
        """Direction the branch came from in the parameter (0 if unknown)."""
        return _side(self)

    def profile(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The orbit (M, n)."""
        return y[: self.m * self.n].reshape(self.m, self.n)

    def set_reference(self, y: NDArray[np.float64]) -> None:
        """Phase condition: integral of <U - U_ref, U_ref'> over the period is zero."""
        u = self.profile(y)
        du = self.d @ u
        _remember(self, float(y[-1]))
        self.ref = u.ravel().copy()
        self.phase_row = (du / self.xs**2).ravel() / self.m

    def residual_jacobian(self, y: NDArray[np.float64]
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """F (M n + 1) and dF/dy (M n + 1, M n + 2)."""
        m, n = self.m, self.n
        u = self.profile(y)
        period, p = float(y[-2]), float(y[-1])
        x = u.T
        fu = self.f(x, p).T
        jac = jacobians(self.f, x, p, self.h)
        fp = _dfdp(self.f, x, p, self.hp, self.f.problem.param_bounds, fu.T,
                   self.side(p)).T
        res = np.empty(m * n + 1)
        res[:-1] = (self.d @ u - period * fu).ravel()
        res[-1] = self.phase_row @ (u.ravel() - self.ref)
        big = np.zeros((m * n + 1, m * n + 2))
        big[:-1, :-2] = self.dk
        for j in range(m):
            big[j * n:(j + 1) * n, j * n:(j + 1) * n] -= period * jac[j]
        big[:-1, -2] = -fu.ravel()
        big[:-1, -1] = -period * fp.ravel()
        big[-1, :-2] = self.phase_row
        return res, big

    def monodromy(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Monodromy matrix: RK4 on Phi' = T J(s) Phi over the orbit refined to 4M points."""
        u = self.profile(y)
        period, p = float(y[-2]), float(y[-1])
        k = 4 * self.m
        fine = _resample(u, k)
        jac = jacobians(self.f, fine.T, p, self.h) * period
        # RK4 with step 2/k uses the Jacobians at the mesh points exactly (stages s, s + h/2,
        # s + h), so nothing has to be interpolated.
        h = 2.0 / k
        phi = np.eye(self.n)
        for i in range(0, k, 2):
            a0, a1, a2 = jac[i], jac[i + 1], jac[(i + 2) % k]
            k1 = a0 @ phi
            k2 = a1 @ (phi + 0.5 * h * k1)
            k3 = a1 @ (phi + 0.5 * h * k2)
            k4 = a2 @ (phi + h * k3)
            phi = phi + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return phi

    def spectrum(self, y: NDArray[np.float64], jac: NDArray[np.float64]
                 ) -> tuple[NDArray[np.complex128], bool]:
        """Floquet multipliers (trivial one first) and stability."""
        mu = np.linalg.eigvals(self.monodromy(y)).astype(complex)
        i1 = int(np.argmin(np.abs(mu - 1.0)))
        rest = np.delete(mu, i1)
        rest = rest[np.argsort(-np.abs(rest))]
        return np.concatenate([[mu[i1]], rest]), bool(np.all(np.abs(rest) < 1.0))

    def tail(self, y: NDArray[np.float64]) -> float:
        """Largest Fourier amplitude in the upper half of the spectrum, relative (scaled)."""
        c = np.abs(np.fft.rfft(self.profile(y) / self.xs, axis=0))[1:]
        top = float(np.max(c)) if c.size else 0.0
        if top == 0.0:
            return 0.0
        return float(np.max(c[c.shape[0] // 2:])) / top


_System = _EquilibriumSystem | _CycleSystem


# ---- curve following ----------------------------------------------------------------------


@dataclass
class Point:
    y: NDArray[np.float64]
    tangent: NDArray[np.float64]
    jac: NDArray[np.float64]
    spectrum: NDArray[np.complex128]
    stable: bool
    mesh: int = 0


def _dot(system: _System, a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    return float(np.sum(system.weights * a * b))


def tangent(system: _System, jac: NDArray[np.float64], prev: NDArray[np.float64] | None
             ) -> NDArray[np.float64]:
    """Unit (scaled) null vector of the Jacobian, oriented along ``prev``."""
    size = jac.shape[1]
    if prev is None:
        # Null vector by SVD, in scaled variables so that the choice is unit independent.
        s = 1.0 / np.sqrt(system.weights)
        _, _, vt = np.linalg.svd(jac * s[None, :])
        t = vt[-1] * s
    else:
        a = np.vstack([jac, system.weights * prev])
        rhs = np.zeros(size)
        rhs[-1] = 1.0
        try:
            t = np.linalg.solve(a, rhs)
        except np.linalg.LinAlgError:
            return tangent(system, jac, None)
    unit: NDArray[np.float64] = t / math.sqrt(_dot(system, t, t))
    if prev is not None and _dot(system, unit, prev) < 0.0:
        unit = -unit
    return unit


def correct(system: _System, guess: NDArray[np.float64], opts: ContinuationOptions, *,
             tangent: NDArray[np.float64] | None = None,
             anchor: NDArray[np.float64] | None = None,
             fix_param: float | None = None
             ) -> tuple[NDArray[np.float64], NDArray[np.float64], int, bool]:
    """Newton with one extra equation: the hyperplane <y - anchor, tangent> = 0 or p fixed.

    Returns:
        (y, jacobian at y, iterations, converged).
    """
    y = guess.copy()
    if fix_param is not None:
        y[-1] = fix_param
    size = y.size
    row = np.zeros(size)
    if fix_param is None:
        row = system.weights * tangent
    else:
        row[-1] = 1.0
    for it in range(1, opts.max_newton + 1):
        res, jac = system.residual_jacobian(y)
        if not np.all(np.isfinite(res)) or not np.all(np.isfinite(jac)):
            return y, jac, it, False
        if fix_param is None:
            if anchor is None:
                raise ValueError('correct: the hyperplane needs an anchor')
            extra = row @ (y - anchor)
        else:
            extra = y[-1] - fix_param
        a = np.vstack([jac, row])
        try:
            dy = np.linalg.solve(a, -np.concatenate([res, [extra]]))
        except np.linalg.LinAlgError:
            return y, jac, it, False
        y = y + dy
        step = math.sqrt(_dot(system, dy, dy))
        if not math.isfinite(step) or step > 1e3:
            return y, jac, it, False
        if step < opts.newton_tol:
            res, jac = system.residual_jacobian(y)
            ok = bool(np.all(np.isfinite(res)) and np.all(np.isfinite(jac)))
            return y, jac, it, ok
    return y, jac, opts.max_newton, False


def _locate(system: _System, a: Point, b: Point, ds: float, test: Callable[[Point], float],
            opts: ContinuationOptions) -> tuple[Point, bool]:
    """Point between a and b where ``test`` changes sign (bisection-secant on arclength).

    Returns:
        (point, smooth): smooth is False where the test function jumps rather than crossing.
    """
    ga, gb = test(a), test(b)
    lo, hi, glo, ghi = 0.0, 1.0, ga, gb
    best = b
    for _ in range(80):
        if hi - lo < opts.locate_tol:
            break
        # Illinois-like: secant inside the bracket, bisection when it stalls near an end.
        sigma = lo - glo * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
        if not (lo + 0.1 * (hi - lo) < sigma < hi - 0.1 * (hi - lo)):
            sigma = 0.5 * (lo + hi)
        pt = _point_at(system, a, ds * sigma, opts)
        if pt is None:
            break
        g = test(pt)
        best = pt
        if g == 0.0:
            lo = hi = sigma
            break
        if (g > 0.0) == (glo > 0.0):
            lo, glo = sigma, g
        else:
            hi, ghi = sigma, g
    scale = max(abs(ga), abs(gb))
    smooth = abs(test(best)) < 1e-3 * scale if scale > 0.0 else True
    return best, smooth


def _point_at(system: _System, a: Point, ds: float, opts: ContinuationOptions) -> Point | None:
    """The branch point at arclength ds from a (along a's tangent), with its tangent."""
    pred = a.y + ds * a.tangent
    system.set_reference(a.y)
    y, jac, _, ok = correct(system, pred, opts, tangent=a.tangent, anchor=pred)
    if not ok:
        return None
    t = tangent(system, jac, a.tangent)
    spec, stable = system.spectrum(y, jac)
    return Point(y, t, jac, spec, stable, getattr(system, 'm', 0))


def _hopf_test(pt: Point) -> float:
    """Sum of real parts over all eigenvalue pairs, up to a positive factor; n = 2: trace."""
    ev = pt.spectrum
    if ev.size == 2:
        return float(np.sum(ev.real))
    # det of the bialternate product 2J (.) I is the product of (l_i + l_j), i < j.
    i, j = np.triu_indices(ev.size, 1)
    return float(np.real(np.prod(ev[i] + ev[j])))


def _pd_test(pt: Point) -> float:
    """Product of (mu + 1) over the non-trivial multipliers: changes sign at mu = -1."""
    return float(np.real(np.prod(pt.spectrum[1:] + 1.0)))


def fold_test(pt: Point) -> float:
    return float(pt.tangent[-1])


@dataclass
class Trace:
    points: list[Point] = field(default_factory=list)
    events: list[tuple[BifurcationKind, Point, bool]] = field(default_factory=list)
    status: str = MAX_STEPS
    message: str = ''


def follow(system: _System, start: Point, direction: float, bounds: tuple[float, float],
            opts: ContinuationOptions,
            tests: Mapping[BifurcationKind, Callable[[Point], float]],
            ) -> Trace:
    """Follow a branch from ``start`` along ``direction * start.tangent``."""
    tr = Trace()
    cur = replace(start, tangent=start.tangent * direction)
    tr.points.append(cur)
    ds = opts.ds
    lo, hi = bounds
    user = sorted(opts.user_parameters)
    for _ in range(opts.max_steps):
        # Limit the step so the parameter moves at most max_param_step.
        tp = abs(cur.tangent[-1])
        if tp > 0.0 and math.isfinite(opts.max_param_step):
            ds = min(ds, opts.max_param_step / tp)
        new = None
        at_bound = False
        fold_jump: Point | None = None
        tried_jump = tried_corner = False
        while new is None:
            pred = cur.y + ds * cur.tangent
            system.set_reference(cur.y)
            fix = None
            if pred[-1] > hi or pred[-1] < lo:
                # Land exactly on the bound (natural parameter) from the interpolated guess.
                target = hi if pred[-1] > hi else lo
                frac = (target - cur.y[-1]) / (pred[-1] - cur.y[-1])
                pred = cur.y + frac * ds * cur.tangent
                fix = target
            if fix is None:
                y, jac, its, ok = correct(system, pred, opts, tangent=cur.tangent, anchor=pred)
            else:
                y, jac, its, ok = correct(system, pred, opts, fix_param=fix)
            if ok:
                dist = math.sqrt(_dot(system, y - cur.y, y - cur.y))
                t = tangent(system, jac, cur.tangent)
                turn = _dot(system, t, cur.tangent)
                # A large turn at a large step means the corrector may have jumped branches;
                # at small steps it is a genuine corner (the piecewise-linear tables).
                if dist > 3.0 * ds + 1e-12 or (turn < opts.min_cos_turn and ds > 1e3 * opts.ds_min):
                    ok = False
                # A corrector that moves as far as the step itself has left the predicted
                # branch for a neighbour (two cycles close together near a fold).
                moved = y - pred
                if fix is None and math.sqrt(_dot(system, moved, moved)) > 0.5 * ds + 1e-12:
                    ok = False
            if ok:
                spec, stable = system.spectrum(y, jac)
                new = Point(y, t, jac, spec, stable, getattr(system, 'm', 0))
                at_bound = fix is not None
                break
            if not tried_jump and abs(cur.tangent[-1]) * math.sqrt(system.weights[-1]) < 0.3:
                # Near a turning point the corrector may fail because f is not smooth in p
                # there (the branch's far side exists, the field beyond the fold differs):
                # cross the fold at fixed p instead of creeping up to it.
                tried_jump = True
                jumped = _jump_fold(system, tr.points, opts)
                if jumped is not None:
                    new, fold_jump = jumped
                    its = opts.max_newton
                    break
            ds *= 0.5
            if ds < opts.ds_min and not tried_corner:
                # A corner of a field only continuous in p (a tabulated model's rows) can turn
                # the branch by more than a right angle, where no hyperplane normal to the old
                # tangent meets the new side. The parameter still moves on, so step it.
                tried_corner = True
                crossed = _cross_corner(system, cur, opts)
                if crossed is not None:
                    new, its, ds = crossed, 4, opts.ds  # start afresh past the corner
                    break
            if ds < opts.ds_min:
                tr.status = STEP_FAILED
                tr.message = (f'step fell below ds_min = {opts.ds_min:g} at parameter '
                              f'{cur.y[-1]:.6g} (corrector did not converge)')
                return tr
        collapsed = isinstance(system, _CycleSystem) and _cycle_collapsed(system, cur, new, opts)
        # Special points between cur and new (none where a cycle crossed zero amplitude: the
        # turn there is the Hopf point at the branch's end, not a fold).
        for name, test in tests.items() if not collapsed else ():
            g0, g1 = test(cur), test(new)
            finite = math.isfinite(g0) and math.isfinite(g1)
            if not finite or g0 == 0.0 or (g0 > 0.0) == (g1 > 0.0):
                continue
            if fold_jump is not None:
                # Nothing can be corrected between the two sides; the fold is the vertex.
                pt, smooth = (fold_jump if test is fold_test else new), False
            elif at_bound:
                pt, smooth = new, False
            else:
                pt, smooth = _locate(system, cur, new, ds, test, opts)
            tr.events.append((name, pt, smooth))
        # User points (exact parameter values) strictly inside the step.
        p0, p1 = cur.y[-1], new.y[-1]
        for v in user:
            if min(p0, p1) < v < max(p0, p1):
                guess = cur.y + (v - p0) / (p1 - p0) * (new.y - cur.y)
                system.set_reference(cur.y)
                y, jac, _, ok = correct(system, guess, opts, fix_param=v)
                if ok:
                    spec, stable = system.spectrum(y, jac)
                    tr.points.append(Point(y, tangent(system, jac, cur.tangent), jac, spec,
                                            stable, getattr(system, 'm', 0)))
        if collapsed and not _mirrored(system, cur, new):
            # Negligible amplitude: keep the point. A mirrored orbit (the cycle passed through
            # zero amplitude and came back half a period shifted) would only retrace the branch.
            tr.points.append(new)
        elif not collapsed:
            tr.points.append(new)
        if collapsed:
            tr.status = HOPF_END
            tr.message = f'cycle shrank onto an equilibrium (Hopf) at parameter {new.y[-1]:.6g}'
            return tr
        if at_bound:
            tr.status = BOUND
            tr.message = f'reached the parameter bound {new.y[-1]:.6g}'
            return tr
        # Grow easy steps, shrink hard ones.
        if its <= 3:
            ds = min(1.6 * ds, opts.ds_max)
        elif its >= 6:
            ds = max(0.5 * ds, opts.ds_min)
        cur = new
    tr.status = MAX_STEPS
    tr.message = f'stopped after max_steps = {opts.max_steps} at parameter {cur.y[-1]:.6g}'
    return tr


def _cross_corner(system: _System, cur: Point, opts: ContinuationOptions) -> Point | None:
    """One natural-parameter step past a corner of the branch, or None.

    Steps of ``ds``, ``ds/10`` and ``ds/100`` in the parameter along the direction the branch
    was moving, each corrected at fixed parameter from the tangent's prediction. Not for
    turning points (the parameter cannot move on there): those are left to ``_jump_fold``.
    """
    tp = float(cur.tangent[-1])
    if abs(tp) * math.sqrt(system.weights[-1]) < 0.3:
        return None
    ref = np.zeros_like(cur.tangent)
    ref[-1] = math.copysign(1.0, tp)  # the parameter keeps its direction across a corner
    for dp in (opts.ds, 0.1 * opts.ds, 0.01 * opts.ds):
        guess = cur.y + (dp / abs(tp)) * cur.tangent
        system.set_reference(cur.y)
        y, jac, _, ok = correct(system, guess, opts, fix_param=float(cur.y[-1] + math.copysign(
            dp, tp)))
        if not ok:
            continue
        d = y - cur.y
        if math.sqrt(_dot(system, d, d)) > 10.0 * dp / abs(tp):
            continue  # landed on another branch
        t = tangent(system, jac, ref)
        spec, stable = system.spectrum(y, jac)
        return Point(y, t, jac, spec, stable, getattr(system, 'm', 0))
    return None


def _jump_fold(system: _System, points: list[Point], opts: ContinuationOptions
               ) -> tuple[Point, Point] | None:
    """Cross a turning point ahead at fixed parameter (for fields non-smooth in p there).

    A quadratic through the last three points in arclength gives the vertex s* of p(s); the
    point mirrored about it, s' = 2 s* - s, has the same parameter and lies on the far side.
    It is corrected with p fixed, which needs no derivative in p.

    Returns:
        (far-side point, estimate of the fold point), or None if no turn is ahead.
    """
    if len(points) < 3:
        return None
    a, b, c = points[-3:]
    s_b = -math.sqrt(_dot(system, c.y - b.y, c.y - b.y))
    s_a = s_b - math.sqrt(_dot(system, b.y - a.y, b.y - a.y))
    s_pts = np.array([s_a, s_b, 0.0])
    ys = np.array([a.y, b.y, c.y])
    if len({a.mesh, b.mesh, c.mesh}) != 1 or s_b == 0.0 or s_a == s_b:
        return None
    coef = np.polyfit(s_pts, ys, 2)  # (3, size): y(s) = c0 s^2 + c1 s + c2
    c2p, c1p = coef[0, -1], coef[1, -1]
    if c2p == 0.0:
        return None
    s_star = -c1p / (2.0 * c2p)
    if not 0.0 < s_star < 3.0 * abs(s_b):
        return None
    s_far = 2.0 * s_star
    guess = coef[0] * s_far**2 + coef[1] * s_far + coef[2]
    vertex = coef[0] * s_star**2 + coef[1] * s_star + coef[2]
    system.set_reference(c.y)
    y, jac, _, ok = correct(system, guess, opts, fix_param=float(c.y[-1]))
    if not ok:
        return None
    d = y - c.y
    dist = math.sqrt(_dot(system, d, d))
    if dist < 0.5 * s_far or _dot(system, d, c.tangent) <= 0.0:
        return None
    # Beyond the vertex the tangent keeps its state part and reverses its parameter part.
    ref = c.tangent.copy()
    ref[-1] = -ref[-1]
    t = tangent(system, jac, ref)
    spec, stable = system.spectrum(y, jac)
    far = Point(y, t, jac, spec, stable, c.mesh)
    # The vertex again, now interpolated between both sides (exact for a parabola p(s)).
    s3 = np.array([s_b, 0.0, dist])
    coef = np.polyfit(s3, np.array([b.y, c.y, y]), 2)
    if coef[0, -1] != 0.0:
        s_star = -coef[1, -1] / (2.0 * coef[0, -1])
        if 0.0 < s_star < dist:
            vertex = coef[0] * s_star**2 + coef[1] * s_star + coef[2]
    tv = c.tangent.copy()
    tv[-1] = 0.0
    fold = Point(vertex, tv / math.sqrt(_dot(system, tv, tv)), c.jac, c.spectrum, c.stable,
                  c.mesh)
    return far, fold


def _signed_amplitude(system: _CycleSystem, y: NDArray[np.float64],
                      mode: NDArray[np.float64]) -> float:
    u = system.profile(y)
    dev = (u - u.mean(axis=0)) / system.xs
    return float(np.sum(dev * mode))


def _mirrored(system: _System, a: Point, b: Point) -> bool:
    """b is a's branch come back through zero amplitude (signed projection changed sign)."""
    if not isinstance(system, _CycleSystem):
        return False
    ua = system.profile(a.y)
    mode = (ua - ua.mean(axis=0)) / system.xs
    return _signed_amplitude(system, a.y, mode) > 0.0 >= _signed_amplitude(system, b.y, mode)


def _cycle_collapsed(system: _CycleSystem, a: Point, b: Point, opts: ContinuationOptions
                     ) -> bool:
    """True when the cycle passed through zero amplitude (or became negligible)."""
    ua = system.profile(a.y)
    mode = (ua - ua.mean(axis=0)) / system.xs
    norm = math.sqrt(float(np.sum(mode * mode)))
    if norm == 0.0:
        return False
    mode = mode / norm
    sa = _signed_amplitude(system, a.y, mode)
    sb = _signed_amplitude(system, b.y, mode)
    k = system.f.problem.output_index
    amp_b = 0.5 * float(np.ptp(system.profile(b.y)[:, k])) / system.xs[k]
    return (sa > 0.0 and sb <= 0.0) or amp_b < opts.collapse_amplitude


# ---- packing results --------------------------------------------------------------------------


def _cycle_extrema(u: NDArray[np.float64], k: int) -> tuple[float, float]:
    fine = _resample(u[:, k:k + 1], max(8 * u.shape[0], 256))[:, 0]
    return float(fine.max()), float(fine.min())


def _branch(kind: str, points: list[Point], k: int, n: int, status: str, success: bool,
            message: str) -> ContinuationBranch:
    par = np.array([pt.y[-1] for pt in points])
    if kind == 'equilibrium':
        states = np.array([pt.y[:-1] for pt in points])
        th = states[:, k]
        return ContinuationBranch(kind, par, states, th, th.copy(), th.copy(),
                                  np.zeros_like(th), np.full(th.size, np.nan),
                                  np.array([pt.stable for pt in points]),
                                  np.array([pt.spectrum for pt in points]), (), status, success,
                                  message)
    profiles = tuple(pt.y[:-2].reshape(-1, n) for pt in points)
    ext = np.array([_cycle_extrema(u, k) for u in profiles])
    tmax, tmin = ext[:, 0], ext[:, 1]
    return ContinuationBranch(kind, par, np.array([u[0] for u in profiles]),
                              0.5 * (tmax + tmin), tmax, tmin, 0.5 * (tmax - tmin),
                              np.array([pt.y[-2] for pt in points]),
                              np.array([pt.stable for pt in points]),
                              np.array([pt.spectrum for pt in points]), profiles, status,
                              success, message)


def _merge(kind: str, back: Trace, fwd: Trace, k: int, n: int) -> ContinuationBranch:
    """One branch from the two directions (back reversed, then forward)."""
    pts = list(reversed(back.points[1:])) + fwd.points if back.points else fwd.points
    ends = [t for t in (back, fwd) if t.points]
    ok = all(t.status in (BOUND, HOPF_END) for t in ends)
    msg = '; '.join(t.message for t in ends if t.message)
    status = next((t.status for t in ends if t.status not in (BOUND, HOPF_END)),
                  ends[-1].status)
    return _branch(kind, pts, k, n, status, ok, msg)


def _special(kind_name: str, pt: Point, system: _System, branch_index: int, smooth: bool,
             k: int) -> SpecialPoint:
    if isinstance(system, _CycleSystem):
        u = system.profile(pt.y)
        tmax, tmin = _cycle_extrema(u, k)
        return SpecialPoint(kind_name, float(pt.y[-1]), 0.5 * (tmax + tmin), 0.5 * (tmax - tmin),
                            u[0].copy(), branch_index, period=float(pt.y[-2]), smooth=smooth)
    x = pt.y[:-1].copy()
    return SpecialPoint(kind_name, float(pt.y[-1]), float(x[k]), 0.0, x, branch_index,
                        smooth=smooth)
