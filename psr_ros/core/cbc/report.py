"""The user-facing form of a CBC run: ``cbc.json`` (degrees) and branches rebuilt from points.

A run's converged points travel as ``CbcPoint`` messages (SI units, radians) and are recorded;
``branches_from_points`` rebuilds the branches from them and ``special_points_of`` locates the
special points again with ``psr_ros.core.cbc.special``, so the offline analysis of a recording
and the node's own result come from the same code. ``to_report`` writes either as the
``cbc.json`` document of the CLI: ``branches[]`` with ``kind`` and ``points[]``
(``delta_e_deg``, ``theta_deg``, ``amplitude_deg``, ``omega``, ``stable``, ``residual``, ...)
and ``special_points[]`` (``type``, ``delta_e_deg``, ``standard_error_deg``, ...).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, Protocol

from psr_ros.core.cbc.result import Branch, BranchKind, BranchPoint, SpecialPoint
from psr_ros.core.cbc.special import (
    cyclic_folds,
    eigenvalue_crossings,
    equilibrium_folds,
    hopf_points,
)

__all__ = ['DEFAULT_HOPF_FIT', 'KIND_CYCLE', 'KIND_EQUILIBRIUM', 'STABILITY_UNKNOWN',
           'PointMessage', 'branches_from_points', 'point_from_message', 'special_points_of',
           'to_report']

_DEG = math.pi / 180.0
DEFAULT_HOPF_FIT = (0.5 * _DEG, 2.2 * _DEG)
# The CbcPoint constants, so that this module needs no ROS message package.
KIND_EQUILIBRIUM, KIND_CYCLE = 0, 1
STABILITY_UNKNOWN, UNSTABLE, STABLE = -1, 0, 1


class PointMessage(Protocol):
    """What a CbcPoint (rclpy's or a bag reader's) offers."""

    branch_id: int
    kind: int
    delta_e: float
    delta_e_std_error: float
    theta: float
    amplitude: float
    amplitude_std_error: float
    omega: float
    harmonics_cos: Sequence[float]
    harmonics_sin: Sequence[float]
    residual: float
    noise_level: float
    stability: int
    rig_time: float


def stability_code(stable: bool | None) -> int:
    """CbcPoint's stability field of an estimate."""
    return STABILITY_UNKNOWN if stable is None else (STABLE if stable else UNSTABLE)


def point_from_message(message: PointMessage) -> tuple[int, BranchKind, BranchPoint]:
    """(branch id, kind, point) of a CbcPoint.

    The message carries no growth-rate estimate, so the rebuilt equilibria have none.
    """
    kind: BranchKind = 'cycle' if message.kind == KIND_CYCLE else 'equilibrium'
    stable = None if message.stability == STABILITY_UNKNOWN else \
        bool(message.stability == STABLE)
    harmonics = tuple((float(a), float(b)) for a, b in zip(message.harmonics_cos,
                                                           message.harmonics_sin))
    point = BranchPoint(delta_e=float(message.delta_e), theta=float(message.theta),
                        amplitude=float(message.amplitude), omega=float(message.omega),
                        stable=stable, residual=float(message.residual),
                        noise_level=float(message.noise_level),
                        delta_e_stderr=float(message.delta_e_std_error),
                        amplitude_stderr=float(message.amplitude_std_error),
                        harmonics=harmonics, rig_time=float(message.rig_time))
    return int(message.branch_id), kind, point


def branches_from_points(points: Iterable[tuple[int, BranchKind, BranchPoint]]) -> list[Branch]:
    """Branches in id order; equilibria ordered by δe, cycles in continuation order."""
    grouped: dict[int, tuple[BranchKind, list[BranchPoint]]] = {}
    for branch_id, kind, point in points:
        grouped.setdefault(branch_id, (kind, []))[1].append(point)
    out = []
    for branch_id in sorted(grouped):
        kind, pts = grouped[branch_id]
        if kind == 'equilibrium':
            pts = sorted(pts, key=lambda p: p.delta_e)
        out.append(Branch(kind, tuple(pts), 'rebuilt from the recorded points'))
    return out


def special_points_of(branches: Sequence[Branch],
                      hopf_fit: tuple[float, float] = DEFAULT_HOPF_FIT) -> list[SpecialPoint]:
    """Folds of equilibria, Hopf points and cyclic folds of the branches."""
    out: list[SpecialPoint] = []
    crossings: list[tuple[float, float]] = []
    for i, b in enumerate(branches):
        if b.kind == 'equilibrium':
            crossings = eigenvalue_crossings(b)
            out.extend(equilibrium_folds(b, i))
    for i, b in enumerate(branches):
        if b.kind == 'cycle':
            out.extend(hopf_points(b, i, hopf_fit, crossings))
            out.extend(cyclic_folds(b, i))
    return out


def _finite(value: float, scale: float = 1.0) -> float | None:
    return float(value * scale) if math.isfinite(value) else None


def _point(p: BranchPoint) -> dict[str, Any]:
    return {'delta_e_deg': math.degrees(p.delta_e), 'theta_deg': math.degrees(p.theta),
            'amplitude_deg': math.degrees(p.amplitude), 'omega': _finite(p.omega),
            'stable': p.stable, 'residual': _finite(p.residual, 1.0 / _DEG),
            'residual_noise': _finite(p.noise_level, 1.0 / _DEG),
            'delta_e_standard_error_deg': _finite(p.delta_e_stderr, 1.0 / _DEG),
            'amplitude_standard_error_deg': _finite(p.amplitude_stderr, 1.0 / _DEG),
            'rig_time_s': p.rig_time}


def to_report(branches: Sequence[Branch], special_points: Sequence[SpecialPoint], *,
              rig_time: float, success: bool, message: str, source: str = '') -> dict[str, Any]:
    """The ``cbc.json`` document (degrees; ``residual`` in degrees of tailplane; JSON types).

    Args:
        branches: The branches (equilibria first).
        special_points: Their special points.
        rig_time: Rig time used, s.
        success: Every planned stage finished.
        message: How the run ended.
        source: Where the points came from (a bag, a node's run).
    """
    return {
        'source': source, 'success': success, 'message': message, 'rig_time_s': rig_time,
        'branches': [{'kind': b.kind, 'message': b.message,
                      'points': [_point(p) for p in b.points]} for b in branches],
        'special_points': [{
            'type': s.kind, 'delta_e_deg': math.degrees(s.delta_e),
            'standard_error_deg': _finite(s.delta_e_stderr, 1.0 / _DEG),
            'theta_deg': math.degrees(s.theta), 'amplitude_deg': math.degrees(s.amplitude),
            'omega': _finite(s.omega), 'branch': s.branch,
            'cross_check_deg': _finite(s.cross_check, 1.0 / _DEG),
            'points_used': s.points_used} for s in special_points],
    }
