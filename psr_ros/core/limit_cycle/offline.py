"""The limit-cycle model offline: its invariant sets at a deflection, a simulated history with
its pitching moment, and the C_m surface over (θ, q) (Davidson, Lowenberg & di Bernardo 2003,
Figs. 9 and 14). SI units and radians; the command line and figures convert.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.limit_cycle.model import (
    RigConstants,
    SimulationResult,
    pitching_moment_coefficient,
    simulate,
    vector_field,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.limit_cycle.table import LimitCycleTable

__all__ = ['CmSurface', 'ModelInvariantSet', 'SimulationHistory', 'compute_cm_surface',
           'invariant_sets', 'run_simulation']


# -- results -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelInvariantSet:
    """One invariant set of the model at a delta_e.

    Attributes:
        amplitude: Amplitude (rad); 0 for the trim fixed point.
        stable: Attracting.
        centre: Trim angle it is centred on (rad).
        omega: Frequency (rad/s), the q half-axis of the cycle is amplitude * omega.
    """

    amplitude: float
    stable: bool
    centre: float
    omega: float


@dataclass(frozen=True)
class SimulationHistory:
    """A simulated time history with its pitching moment.

    Attributes:
        simulation: The core's time history (SI, rad).
        cm: Pitching-moment coefficient at each sample (dimensionless).
        sets: Invariant sets (cycles, fixed point, a_max excluded) at the final delta_e.
        table: Source of the table.
    """

    simulation: SimulationResult
    cm: NDArray[np.float64]
    sets: tuple[ModelInvariantSet, ...]
    table: str


@dataclass(frozen=True)
class CmSurface:
    """C_m(theta, q) of the model at one delta_e on a regular grid.

    Attributes:
        delta_e: Tailplane angle (rad).
        theta: Absolute pitch angles of the grid (rad), (n_theta,).
        q: Pitch rates of the grid (rad/s), (n_q,).
        cm: C_m at each (q, theta), shape (n_q, n_theta).
        theta_gradient: Average dC_m/dtheta over the grid: the theta slope of the
            least-squares plane C_m ~ c0 + c1 (theta - trim) + c2 q (1/rad).
        cm_residual: cm - theta_gradient * (theta - theta_trim), shape (n_q, n_theta).
        theta_trim: Trim (rad).
        sets: The invariant sets at delta_e.
        table: Source of the table.
    """

    delta_e: float
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    cm: NDArray[np.float64]
    theta_gradient: float
    cm_residual: NDArray[np.float64]
    theta_trim: float
    sets: tuple[ModelInvariantSet, ...]
    table: str


# -- computations --------------------------------------------------------------------------


def invariant_sets(table: LimitCycleTable, delta_e: float) -> tuple[ModelInvariantSet, ...]:
    """The fixed point and the cycles at delta_e (the bounding cycle a_max excluded).

    Args:
        table: The model table.
        delta_e: Tailplane angle (rad).

    Returns:
        The sets by increasing amplitude.
    """
    p = table.parameters_at(delta_e)
    n = int(p.sets.count[0])
    centre, omega = float(p.theta_trim[0]), float(p.omega[0])
    return tuple(ModelInvariantSet(float(a), bool(s), centre, omega)
                 for a, s in zip(p.sets.amplitudes[0, :n - 1], p.sets.stable[0, :n - 1]))


def run_simulation(table: LimitCycleTable, rig: RigConstants, delta_e: float, theta0: float,
                   q0: float, t_end: float, dt: float,
                   schedule: tuple[tuple[float, float], ...] = ()) -> SimulationHistory:
    """Simulate from (theta0, q0) with delta_e stepped at the schedule's times.

    Args:
        table: The model table.
        rig: Constants for C_m.
        delta_e: Tailplane angle before the first schedule step (rad).
        theta0: Initial absolute pitch angle (rad).
        q0: Initial pitch rate (rad/s).
        t_end: Duration (s), > 0.
        dt: Step (s), > 0.
        schedule: (t (s), delta_e (rad)) steps, t non-decreasing; each value holds from the
            first sample at or after its time.

    Returns:
        The history.

    Raises:
        TableError: A delta_e the table does not cover.
    """
    n_steps = max(int(math.ceil(t_end / dt - 1e-9)), 1)
    de = np.full(n_steps + 1, float(delta_e))
    for t_step, value in schedule:
        first = max(int(math.ceil(t_step / dt - 1e-9)), 0)
        de[first:] = value
    sim = simulate(table, theta0, q0, de, dt, n_steps)
    cm = pitching_moment_coefficient(sim.theta_ddot, rig.pitch_inertia, rig.density, rig.speed,
                                     rig.wing_area, rig.chord)
    return SimulationHistory(sim, cm, invariant_sets(table, float(de[-1])), table.source)


def compute_cm_surface(table: LimitCycleTable, rig: RigConstants, delta_e: float,
                       theta_half_range: float | None = None, q_half_range: float | None = None,
                       points: int = 81) -> CmSurface:
    """C_m of the model over theta and q around the trim (Davidson et al. 2003, Fig. 9).

    Args:
        table: The model table.
        rig: Constants for C_m.
        delta_e: Tailplane angle (rad).
        theta_half_range: Half width in theta about the trim (rad); default 1.5 times the
            largest cycle (at least 5 deg), kept inside a_max.
        q_half_range: Half width in q (rad/s); default omega * theta_half_range.
        points: Grid points per axis.

    Returns:
        The surface and its residual after removing the average theta-gradient.

    Raises:
        TableError: delta_e outside the table.
    """
    sets = invariant_sets(table, delta_e)
    trim, omega = sets[0].centre, sets[0].omega
    if theta_half_range is None:
        largest = max(s.amplitude for s in sets)
        theta_half_range = min(max(1.5 * largest, math.radians(5.0)), 0.99 * table.a_max)
    if q_half_range is None:
        q_half_range = omega * theta_half_range
    theta = trim + np.linspace(-theta_half_range, theta_half_range, points)
    q = np.linspace(-q_half_range, q_half_range, points)
    th_grid, q_grid = np.meshgrid(theta, q)
    acc = vector_field(table, th_grid.ravel(), q_grid.ravel(), delta_e).reshape(th_grid.shape)
    cm = pitching_moment_coefficient(acc, rig.pitch_inertia, rig.density, rig.speed,
                                     rig.wing_area, rig.chord)
    rel = th_grid - trim
    design = np.column_stack([np.ones(rel.size), rel.ravel(), q_grid.ravel()])
    coefficients = np.linalg.lstsq(design, cm.ravel(), rcond=None)[0]
    gradient = float(coefficients[1])
    return CmSurface(float(delta_e), theta, q, cm, gradient, cm - gradient * rel, trim, sets,
                     table.source)
