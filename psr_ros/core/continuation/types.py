"""The data of a continuation run: the problem (an ODE with one parameter), the options (step
control, mesh) and the results (branches and their end states, special points).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'ContinuationBranch',
    'ContinuationOptions',
    'ContinuationProblem',
    'ContinuationResult',
    'SpecialPoint',
]

Rhs = Callable[['NDArray[np.float64]', float], 'NDArray[np.float64]']

# Branch end states (``ContinuationBranch.status``).
BOUND, HOPF_END, MAX_STEPS, STEP_FAILED, START_FAILED = (
    'parameter_bound', 'hopf', 'max_steps', 'step_too_small', 'start_failed')


@dataclass(frozen=True)
class ContinuationProblem:
    """An autonomous ODE ``x' = f(x, p)`` with one continuation parameter.

    Attributes:
        rhs: ``f(x, p)``: x of shape (n,) or (n, m) (m states at once), p a float (SI/rad);
            returns dx/dt with the shape of x. May raise ``ValueError`` outside its domain.
        dim: n.
        state_scale: Typical magnitude of each state (its unit), length n: sets the norm of the
            arclength and the finite-difference steps.
        param_scale: Typical parameter change (its unit), for the norm.
        param_bounds: Interval (lo, hi) where f may be evaluated.
        output_index: Index of the state reported as theta (the pitch angle).
        name: Label for messages.
    """

    rhs: Rhs
    dim: int
    state_scale: tuple[float, ...]
    param_scale: float
    param_bounds: tuple[float, float]
    output_index: int = 0
    name: str = ''

    def __post_init__(self) -> None:
        """Validate the sizes.

        Raises:
            ValueError: Inconsistent dimension, scales or bounds.
        """
        if self.dim < 2 or len(self.state_scale) != self.dim:
            raise ValueError('ContinuationProblem: need dim >= 2 and one state_scale per state')
        if not all(s > 0.0 for s in self.state_scale) or not self.param_scale > 0.0:
            raise ValueError('ContinuationProblem: scales must be > 0')
        lo, hi = self.param_bounds
        if not lo < hi:
            raise ValueError('ContinuationProblem: param_bounds must be (lo, hi) with lo < hi')
        if not 0 <= self.output_index < self.dim:
            raise ValueError('ContinuationProblem: output_index out of range')


@dataclass(frozen=True)
class ContinuationOptions:
    """Step control and discretisation; arclengths are in the scaled norm (dimensionless).

    Attributes:
        ds: Initial arclength step.
        ds_min: Smallest step before a branch is given up.
        ds_max: Largest step.
        max_param_step: Largest parameter change per step (parameter unit).
        max_steps: Steps per branch (each direction).
        newton_tol: Newton convergence, scaled norm of the update.
        max_newton: Newton iterations per correction.
        mesh_points: Initial collocation points per period (even).
        max_mesh_points: Upper limit when the mesh is refined.
        tail_tol: Largest relative Fourier amplitude allowed in the upper half of the spectrum.
        fd_step: Finite-difference step relative to the scales.
        locate_tol: Location tolerance of special points (fraction of the step).
        min_cos_turn: Smallest cosine between successive tangents for a regular step.
        collapse_amplitude: Cycle amplitude, relative to the scale of the output state,
            below which a cycle branch is taken to end at a Hopf point.
        user_parameters: Parameter values at which points are inserted exactly on every branch.
    """

    ds: float = 0.02
    ds_min: float = 1e-6
    ds_max: float = 0.1
    max_param_step: float = math.inf
    max_steps: int = 500
    newton_tol: float = 1e-9
    max_newton: int = 10
    mesh_points: int = 32
    max_mesh_points: int = 256
    tail_tol: float = 1e-7
    fd_step: float = 1e-6
    locate_tol: float = 1e-9
    min_cos_turn: float = 0.9
    collapse_amplitude: float = 1e-5
    user_parameters: tuple[float, ...] = ()


@dataclass(frozen=True)
class ContinuationBranch:
    """A continued branch; arrays along the branch (N points).

    Attributes:
        kind: ``'equilibrium'`` or ``'cycle'``.
        parameter: Parameter (SI/rad), (N,).
        states: Equilibria (N, n); for cycles the state at phase 0, (N, n).
        theta: Output state: equilibrium value, or the cycle's centre (max + min)/2, (N,).
        theta_max: Cycle maximum of the output state (the value itself for equilibria), (N,).
        theta_min: Cycle minimum, (N,).
        amplitude: (max - min)/2 of the output state; 0 for equilibria, (N,).
        period: Cycle period (s); nan for equilibria, (N,).
        stable: Asymptotic stability, (N,).
        spectrum: Eigenvalues (equilibria, 1/s) or Floquet multipliers (cycles), (N, n)
            complex, the trivial multiplier included.
        profiles: Cycle orbits on the collocation mesh, one (M, n) array per point (M may grow
            along the branch); empty for equilibria.
        status: ``'parameter_bound'``, ``'hopf'`` (cycle shrank onto an equilibrium),
            ``'max_steps'``, ``'step_too_small'`` or ``'start_failed'`` (for the last end
            reached; see ``message`` for both ends).
        success: The branch was followed to a natural end (bound or Hopf) in every direction.
        message: What happened at the ends, for the user.
    """

    kind: str
    parameter: NDArray[np.float64]
    states: NDArray[np.float64]
    theta: NDArray[np.float64]
    theta_max: NDArray[np.float64]
    theta_min: NDArray[np.float64]
    amplitude: NDArray[np.float64]
    period: NDArray[np.float64]
    stable: NDArray[np.bool_]
    spectrum: NDArray[np.complex128]
    profiles: tuple[NDArray[np.float64], ...]
    status: str
    success: bool
    message: str


@dataclass(frozen=True)
class SpecialPoint:
    """A located bifurcation.

    Attributes:
        type: ``'hopf_supercritical'``, ``'hopf_subcritical'``, ``'hopf'`` (criticality not
            yet known), ``'fold'``, ``'cyclic_fold'`` or ``'period_doubling'``.
        parameter: Location (SI/rad).
        theta: Output state there (cycle centre for cycle bifurcations).
        amplitude: Cycle amplitude of the output state (0 at equilibria).
        state: Full state (equilibrium, or the cycle at phase 0).
        branch: Index of the branch in ``ContinuationResult.branches`` it was found on.
        frequency: Hopf angular frequency (rad/s); nan otherwise.
        period: Cycle period (s); nan for equilibria.
        lyapunov_coefficient: First Lyapunov coefficient l1 (scaled coordinates, |q| = 1); nan
            where it does not exist (non-smooth) or does not apply.
        smooth: False where the test function jumped (a non-smooth bifurcation).
        criticality_from: ``'lyapunov'``, ``'cycle_branch'`` or ``''``.
        stable_side: For equilibrium points: +1 if the equilibrium is stable above
            ``parameter``, -1 below, 0 if on neither or both.
        message: Notes (e.g. a disagreement between l1 and the cycle branch).
    """

    type: str
    parameter: float
    theta: float
    amplitude: float
    state: NDArray[np.float64]
    branch: int
    frequency: float = math.nan
    period: float = math.nan
    lyapunov_coefficient: float = math.nan
    smooth: bool = True
    criticality_from: str = ''
    stable_side: int = 0
    message: str = ''


@dataclass(frozen=True)
class ContinuationResult:
    """Branches and special points of a continuation run.

    Attributes:
        branches: The branches.
        special_points: Located bifurcations, in the order found.
        success: Every branch reached a natural end (see ``ContinuationBranch.success``).
        message: Summary; names every branch that could not be finished and why.
        nfev: Right-hand-side calls (each with many states).
        elapsed: Wall time (s).
    """

    branches: tuple[ContinuationBranch, ...]
    special_points: tuple[SpecialPoint, ...]
    success: bool
    message: str
    nfev: int = 0
    elapsed: float = 0.0
