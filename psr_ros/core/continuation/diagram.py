"""The whole bifurcation diagram: the equilibrium branch, then the cycle branch of each of its
Hopf points, which classifies the Hopf points l1 cannot.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.continuation.cycles import switch_at_hopf
from psr_ros.core.continuation.equilibria import continue_equilibria, summary
from psr_ros.core.continuation.types import (
    HOPF_END,
    ContinuationBranch,
    ContinuationOptions,
    ContinuationProblem,
    ContinuationResult,
    SpecialPoint,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'bifurcation_diagram',
]


def bifurcation_diagram(problem: ContinuationProblem,
                        x0: Sequence[float] | NDArray[np.float64],
                        p0: float, p_span: tuple[float, float] | None = None,
                        options: ContinuationOptions | None = None,
                        max_cycle_branches: int = 8) -> ContinuationResult:
    """Equilibrium branch through (x0, p0), then the cycle branch of every Hopf point on it.

    A cycle branch that ends on another Hopf point of the equilibrium branch covers that one
    too (it is not switched at again). Non-smooth Hopf points are classified from their
    cycle branch.

    Args:
        problem: The ODE.
        x0: Guess of the equilibrium at p0.
        p0: Starting parameter.
        p_span: (lo, hi) to stay in.
        options: Step control and mesh.
        max_cycle_branches: Upper limit on switches.

    Returns:
        Branch 0 the equilibria, then the cycle branches; all special points.
    """
    t0 = time.perf_counter()
    opts = options or ContinuationOptions()
    eq = continue_equilibria(problem, x0, p0, p_span, opts)
    if not eq.branches:
        return replace(eq, elapsed=time.perf_counter() - t0)
    branches = list(eq.branches)
    specials = list(eq.special_points)
    nfev = eq.nfev
    hopfs = [i for i, s in enumerate(specials) if s.type.startswith('hopf')]
    covered: set[int] = set()
    notes: list[str] = []
    tol = 0.02 * problem.param_scale
    for i in hopfs:
        if i in covered or len(branches) > max_cycle_branches:
            continue
        covered.add(i)
        hp = specials[i]
        res = switch_at_hopf(problem, hp, p_span, opts)
        nfev += res.nfev
        if not res.branches:
            notes.append(res.message)
            continue
        cyc = res.branches[0]
        index = len(branches)
        branches.append(cyc)
        specials.extend(replace(s, branch=index) for s in res.special_points)
        specials[i] = _classify(hp, cyc, +1)
        if cyc.status == HOPF_END:
            # Which Hopf point did it end on?
            p_end = float(cyc.parameter[-1])
            cand = [j for j in hopfs if j != i and abs(specials[j].parameter - p_end) < tol]
            if cand:
                j = min(cand, key=lambda c: abs(specials[c].parameter - p_end))
                covered.add(j)
                specials[j] = _classify(specials[j], cyc, -1)
    branches_t = tuple(branches)
    message = summary(branches_t)
    if notes:
        message += '; ' + '; '.join(notes)
    ok = all(b.success for b in branches_t) and not notes
    specials.sort(key=lambda s: (s.branch, s.parameter))
    return ContinuationResult(branches_t, tuple(specials), ok, message, nfev,
                              time.perf_counter() - t0)


def _classify(hopf: SpecialPoint, cycle: ContinuationBranch, end: int) -> SpecialPoint:
    """Criticality from the side the cycles lie on; kept from l1 where that exists."""
    par = cycle.parameter if end > 0 else cycle.parameter[::-1]
    amps = cycle.amplitude if end > 0 else cycle.amplitude[::-1]
    # The first point off the Hopf whose parameter differs clearly tells the side.
    side = 0
    for p, a in zip(par, amps):
        if abs(p - hopf.parameter) > 1e-9 and a > 0.0:
            side = 1 if p > hopf.parameter else -1
            break
    if side == 0 or hopf.stable_side == 0:
        return hopf
    sub = side == hopf.stable_side
    typ = BifurcationKind.HOPF_SUBCRITICAL if sub else BifurcationKind.HOPF_SUPERCRITICAL
    if hopf.criticality_from == 'lyapunov':
        if typ != hopf.type:
            return replace(hopf, message=(hopf.message + '; ' if hopf.message else '')
                           + f'cycle branch suggests {typ} (l1 near a degenerate Hopf?)')
        return hopf
    return replace(hopf, type=typ, criticality_from='cycle_branch')
