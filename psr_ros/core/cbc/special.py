"""Special points of controlled branches, each with a standard error from its fit.

- Hopf points: the amplitude → 0 limit of a cycle branch, by a least-squares fit of the
  normal form ``δe = δe_H + c₁ A² (+ c₂ A⁴)`` to controlled cycles well above the turbulence
  (Barton & Sieber, "Systematic experimental exploration of bifurcations with noninvasive
  control"); supercritical when those cycles are stable, subcritical when unstable. The
  equilibrium branch's eigenvalue crossing gives an independent ``cross_check``.
- Cyclic folds: the turning point of δe₀ along the amplitude, by a parabola ``δe = δe_f +
  c (A − A_f)²`` through the points about the extreme (Renson, Barton & Neild,
  "Experimental tracking of limit-point bifurcations and backbone curves using control-based
  continuation").
- Folds of equilibria: the same in θ along the equilibrium branch.

Standard errors come from the fits' covariance scaled by their residual scatter (and never
below what the points' own standard errors imply).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.cbc.result import SpecialPoint

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.cbc.result import Branch

__all__ = ['cyclic_folds', 'eigenvalue_crossings', 'equilibrium_folds', 'hopf_points']

_DEG = math.pi / 180.0


def _lstsq(design: NDArray[np.float64], y: NDArray[np.float64], sigma: NDArray[np.float64],
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted least squares with the covariance scaled by the reduced χ² (if above 1)."""
    w = 1.0 / np.maximum(sigma, 1e-12)
    a = design * w[:, None]
    b = y * w
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    dof = max(1, y.size - design.shape[1])
    chi2 = float(np.sum((a @ coef - b) ** 2)) / dof
    cov: NDArray[np.float64] = np.linalg.pinv(a.T @ a) * max(chi2, 1.0)
    return coef.astype(np.float64, copy=False), cov


def eigenvalue_crossings(branch: Branch, persistence: int = 2) -> list[tuple[float, float]]:
    """(δe, ω) where the equilibria's estimated growth rate changes sign, interpolated.

    The estimate is noisy near zero, so a crossing counts only if the sign holds for
    ``persistence`` points on each side.
    """
    pts = [p for p in branch.points if math.isfinite(p.growth_rate)]
    signs = [p.growth_rate > 0 for p in pts]
    out = []
    for i in range(persistence - 1, len(pts) - persistence):
        left, right = signs[i - persistence + 1:i + 1], signs[i + 1:i + 1 + persistence]
        if len(set(left)) == 1 and len(set(right)) == 1 and left[0] != right[0]:
            a, b = pts[i], pts[i + 1]
            u = a.growth_rate / (a.growth_rate - b.growth_rate)
            out.append((a.delta_e + u * (b.delta_e - a.delta_e),
                        a.omega + u * (b.omega - a.omega)))
    return out


def hopf_points(branch: Branch, index: int, fit_range: tuple[float, float],
                crossings: list[tuple[float, float]] | None = None) -> list[SpecialPoint]:
    """Hopf points at the small-amplitude ends of a cycle branch.

    Args:
        branch: A cycle branch.
        index: Its index in the result.
        fit_range: (lowest, highest) amplitude of the points used in the fit, rad.
        crossings: Equilibrium eigenvalue crossings for the cross-check.

    Returns:
        One point per end of the branch that approaches zero amplitude with enough points.
    """
    pts = list(branch.points)
    out: list[SpecialPoint] = []
    if len(pts) < 3:
        return out
    lo, hi = fit_range
    # Each end: the run of points from the end while the amplitude stays below ``hi``.
    for end in (pts, pts[::-1]):
        run = []
        for p in end:
            if p.amplitude > hi:
                break
            run.append(p)
        sel = [p for p in run if p.amplitude >= lo]
        if len(sel) < 3 or min(p.amplitude for p in run) > 0.5 * (lo + hi):
            continue
        if out and len(run) == len(pts):
            break   # the whole branch is in the fit range: its two ends are one fit, one point
        a2 = np.array([p.amplitude ** 2 for p in sel])
        de = np.array([p.delta_e for p in sel])
        sig = np.array([p.delta_e_stderr if math.isfinite(p.delta_e_stderr) and
                        p.delta_e_stderr > 0 else 0.05 * _DEG for p in sel])
        cols = [np.ones_like(a2), a2] + ([a2 ** 2] if len(sel) >= 6 else [])
        coef, cov = _lstsq(np.column_stack(cols), de, sig)
        stab = [p.stable for p in sel if p.stable is not None]
        stable = sum(stab) >= 0.5 * len(stab) if stab else None
        kind = (BifurcationKind.HOPF_SUPERCRITICAL if stable
                else BifurcationKind.HOPF_SUBCRITICAL)
        delta_h = float(coef[0])
        check = math.nan
        if crossings:
            check = min((c[0] for c in crossings), key=lambda c: abs(c - delta_h))
        om = float(np.polyval(np.polyfit(a2, [p.omega for p in sel], 1), 0.0))
        out.append(SpecialPoint(kind, delta_h, float(math.sqrt(cov[0, 0])),
                                float(np.mean([p.theta for p in sel])), 0.0, om, index,
                                check, len(sel)))
    return out


def _turning_points(x: NDArray[np.float64], y: NDArray[np.float64],
                    sigma: NDArray[np.float64], half_width: int,
                    ) -> list[tuple[float, float, float, int]]:
    """Extremes of y along a branch parameterised by x: (y_f, se, x_f, points)."""
    out = []
    for i in range(1, y.size - 1):
        if (y[i] - y[i - 1]) * (y[i + 1] - y[i]) < 0:
            lo, hi = max(0, i - half_width), min(y.size, i + half_width + 1)
            if hi - lo < 4:
                continue
            xs, ys, ss = x[lo:hi], y[lo:hi], sigma[lo:hi]
            xc = x[i]
            design = np.column_stack([np.ones(xs.size), xs - xc, (xs - xc) ** 2])
            coef, cov = _lstsq(design, ys, ss)
            c0, c1, c2 = coef
            # A wiggle of noise is no fold: the curvature must be significant and the vertex
            # inside the fitted points.
            if c2 == 0.0 or abs(c2) < 2.0 * math.sqrt(max(cov[2, 2], 0.0)):
                continue
            xv = -c1 / (2 * c2)
            if not xs.min() <= xc + xv <= xs.max():
                continue
            yv = c0 - c1 * c1 / (4 * c2)
            # Delta method: gradient of the vertex value in (c0, c1, c2).
            grad = np.array([1.0, -c1 / (2 * c2), c1 * c1 / (4 * c2 * c2)])
            se = float(math.sqrt(max(grad @ cov @ grad, 0.0)))
            out.append((float(yv), se, float(xc + xv), hi - lo))
    return out


def cyclic_folds(branch: Branch, index: int, half_width: int = 3) -> list[SpecialPoint]:
    """Turning points of δe₀ in the amplitude along a cycle branch."""
    pts = branch.points
    if len(pts) < 4:
        return []
    amp = np.array([p.amplitude for p in pts])
    de = np.array([p.delta_e for p in pts])
    sig = np.array([p.delta_e_stderr if math.isfinite(p.delta_e_stderr) and
                    p.delta_e_stderr > 0 else 0.05 * _DEG for p in pts])
    out = []
    for yv, se, xf, n in _turning_points(amp, de, sig, half_width):
        near = min(pts, key=lambda p: abs(p.amplitude - xf))
        out.append(SpecialPoint(BifurcationKind.CYCLIC_FOLD, yv, se, near.theta, xf, near.omega,
                                index, math.nan, n))
    return out


def equilibrium_folds(branch: Branch, index: int, half_width: int = 3) -> list[SpecialPoint]:
    """Turning points of δe in θ along an equilibrium branch (ordered by θ)."""
    pts = sorted(branch.points, key=lambda p: p.theta)
    if len(pts) < 4:
        return []
    th = np.array([p.theta for p in pts])
    de = np.array([p.delta_e for p in pts])
    sig = np.array([max(p.delta_e_stderr, 1e-6) for p in pts])
    out = []
    for yv, se, xf, n in _turning_points(th, de, sig, half_width):
        out.append(SpecialPoint(BifurcationKind.FOLD, yv, se, xf, 0.0, math.nan, index,
                                math.nan, n))
    return out
