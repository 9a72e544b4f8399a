"""Serialisable results of a control-based continuation run (SI units, radians).

``CbcResult.to_dict`` gives plain JSON types: ``branches[]`` (kind and ``points[]`` with
delta_e, theta, amplitude, omega, stable, residual, harmonics) and ``special_points[]`` (kind,
delta_e and its standard error); ``CbcResult.from_dict`` reads it back.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from psr_ros.core.bifurcation_kind import BifurcationKind

__all__ = ['Branch', 'BranchKind', 'BranchPoint', 'CbcResult', 'SpecialPoint']

BranchKind = Literal['equilibrium', 'cycle']


@dataclass(frozen=True)
class BranchPoint:
    """A converged point of a controlled branch (an open-loop equilibrium or cycle).

    Attributes:
        delta_e: Mean tailplane deflection (the parameter value), rad.
        theta: Mean pitch angle (the equilibrium, or the cycle's centre), rad.
        amplitude: First-harmonic amplitude of θ, rad (0 for equilibria).
        omega: Cycle angular frequency, rad/s (for equilibria: the imaginary part of the
            estimated open-loop eigenvalue, nan if none).
        stable: Open-loop stability estimate (None if it could not be told).
        residual: Invasiveness left: the largest harmonic k >= 1 of the control (cycles), or
            the mean feedback (equilibria), rad of tailplane.
        noise_level: Its noise-determined standard error, rad.
        delta_e_stderr: Standard error of delta_e, rad.
        theta_stderr: Standard error of theta, rad.
        amplitude_stderr: Standard error of amplitude, rad.
        harmonics: (a_k, b_k) of θ for k = 1..n (θ = θ̄ + Σ a_k cos kφ + b_k sin kφ), rad.
        growth_rate: Estimated open-loop decay rate of perturbations, 1/s (negative: they grow;
            equilibria: −Re λ; cycles: the amplitude-damping slope), nan if not estimated.
        rig_time: Rig time spent on the point, s.
    """

    delta_e: float
    theta: float
    amplitude: float
    omega: float
    stable: bool | None
    residual: float
    noise_level: float
    delta_e_stderr: float = math.nan
    theta_stderr: float = math.nan
    amplitude_stderr: float = math.nan
    harmonics: tuple[tuple[float, float], ...] = ()
    growth_rate: float = math.nan
    rig_time: float = 0.0


@dataclass(frozen=True)
class Branch:
    """A branch traced under control.

    Attributes:
        kind: ``equilibrium`` or ``cycle``.
        points: The points in continuation order.
        message: How it ended.
    """

    kind: BranchKind
    points: tuple[BranchPoint, ...]
    message: str = ''


@dataclass(frozen=True)
class SpecialPoint:
    """A located bifurcation with its standard error.

    Attributes:
        kind: ``hopf_supercritical``, ``hopf_subcritical``, ``cyclic_fold`` or ``fold``.
        delta_e: Location, rad.
        delta_e_stderr: Its standard error, rad (from the fit's covariance).
        theta: θ there (the equilibrium, or the cycle centre), rad.
        amplitude: Cycle amplitude there (0 at a Hopf), rad.
        omega: Frequency there, rad/s.
        branch: Index of the branch it was found on.
        cross_check: δe of the same point by an independent route (a Hopf: the equilibrium
            branch's eigenvalue crossing), rad; nan if none.
        points_used: Branch points in the fit.
    """

    kind: BifurcationKind
    delta_e: float
    delta_e_stderr: float
    theta: float
    amplitude: float
    omega: float
    branch: int
    cross_check: float = math.nan
    points_used: int = 0


@dataclass(frozen=True)
class CbcResult:
    """Outcome of a control-based continuation run.

    Attributes:
        branches: The branches (equilibria first).
        special_points: Located bifurcations.
        rig_time: Rig time used under control, s.
        controller: One-line summary of the feedback and its margins.
        success: Every planned stage finished (no abort).
        message: Summary, naming any stage that could not be finished and why.
    """

    branches: tuple[Branch, ...]
    special_points: tuple[SpecialPoint, ...]
    rig_time: float
    controller: str
    success: bool
    message: str = ''
    notes: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready types (nan stays a float nan; use ``allow_nan`` when dumping)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CbcResult:
        """The inverse of ``to_dict``."""
        branches = tuple(
            Branch(b['kind'], tuple(BranchPoint(**{**p, 'harmonics': tuple(
                tuple(h) for h in p['harmonics'])}) for p in b['points']), b.get('message', ''))
            for b in data['branches'])
        specials = tuple(SpecialPoint(**{**s, 'kind': BifurcationKind(s['kind'])})
                         for s in data['special_points'])
        return cls(branches, specials, float(data['rig_time']), data['controller'],
                   bool(data['success']), data.get('message', ''), tuple(data.get('notes', ())))
