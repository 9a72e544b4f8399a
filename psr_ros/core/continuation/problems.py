"""The project's models as continuation problems (``psr_ros.core.continuation.types``).

* ``estimator_problem``: the tanh-envelope model of Davidson, Lowenberg & di Bernardo,
  "Experimental analysis and modelling of limit cycles in a dynamic wind-tunnel rig" (2003),
  as the autonomous ODE theta'' = F(theta, theta'; delta_e) that its per-step estimator
  defines (``limit_cycle_model.vector_field``). Its cycles are exact circles of
  (theta - trim, theta'/omega) at the tabulated amplitudes and its fixed point is only C1 (the
  envelope Psi behaves like the radius), so its Hopf points are non-smooth: the eigenvalues
  jump from -2K to +2K at the tabulated location instead of crossing zero. F is C1 across
  every set's circle (the one-sided radial rates agree), which is all Newton needs.
* ``emulator_problem``: the 1-DOF physics twin ``Plant1Dof`` (smooth).
* ``psr2dof_problem``: the 2-DOF heave-pitch rig ``Psr2DofModel``, state [gamma, gamma',
  theta, theta']. The tailplane angle is a constant parameter here, so the servo's transport
  delay does not enter (delta_e(t - tau) = delta_e).

Each returns a ``ModelSetup``: the problem and a guess of the equilibrium at any delta_e.
All SI units and radians.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from psr_ros.core.continuation.types import ContinuationProblem
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.derivatives.psr2dof import Psr2DofModel
    from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
    from psr_ros.core.limit_cycle.table import LimitCycleTable

__all__ = [
    'ModelSetup',
    'emulator_problem',
    'estimator_problem',
    'load_derivatives',
    'psr2dof_problem',
]


@dataclass(frozen=True)
class ModelSetup:
    """A model ready for continuation.

    Attributes:
        problem: The ODE with its scales and delta_e bounds (rad).
        equilibrium_guess: delta_e (rad) -> a state near the equilibrium there.
        description: One line for reports.
    """

    problem: ContinuationProblem
    equilibrium_guess: Callable[[float], NDArray[np.float64]]
    description: str


def estimator_problem(table: LimitCycleTable) -> ModelSetup:
    """The tanh-envelope model's autonomous ODE, state [theta, theta_dot].

    Args:
        table: The limit-cycle table (``limit_cycle_table.load_table``).

    Returns:
        The setup; delta_e bounded by the table's rows.
    """
    from psr_ros.core.limit_cycle.model import vector_field

    def rhs(x: NDArray[np.float64], p: float) -> NDArray[np.float64]:
        th, thd = x[0], x[1]
        acc = vector_field(table, np.ravel(th), np.ravel(thd), p).reshape(np.shape(th))
        return np.stack([np.asarray(thd, dtype=float), acc])

    omega = max(r.omega for r in table.rows)
    lo, hi = table.delta_e_range

    def guess(p: float) -> NDArray[np.float64]:
        return np.array([float(table.parameters_at(p).theta_trim[0]), 0.0])

    # 0.1 rad (5.7 deg) in theta and the matching rate: a cycle of a few degrees moves the
    # scaled arclength as much as a few degrees of delta_e.
    problem = ContinuationProblem(rhs, 2, (0.1, 0.1 * omega), 0.1, (lo, hi), 0,
                                  f'tanh-envelope model {table.source}')
    return ModelSetup(problem, guess, f'tanh-envelope model of {Path(table.source).name}')


def emulator_problem(plant: Plant1Dof) -> ModelSetup:
    """The 1-DOF plant, state [theta, q].

    Args:
        plant: The plant (``Plant1Dof.from_config``).

    Returns:
        The setup; delta_e bounded by the plant's table knots.
    """
    def rhs(x: NDArray[np.float64], p: float) -> NDArray[np.float64]:
        return plant.rhs(0.0, x, p)

    knots = plant.params.delta_e
    lo, hi = min(knots), max(knots)
    omega = max(plant.params.omega)

    def guess(p: float) -> NDArray[np.float64]:
        return np.array([float(plant.trim(p)), 0.0])

    problem = ContinuationProblem(rhs, 2, (0.1, 0.1 * omega), 0.1, (lo, hi), 0,
                                  '1-DOF emulator plant')
    return ModelSetup(problem, guess, '1-DOF emulator plant')


def psr2dof_problem(model: Psr2DofModel, bounds: tuple[float, float]) -> ModelSetup:
    """The 2-DOF rig, state [gamma, gamma_dot, theta, theta_dot]; theta is reported.

    Args:
        model: The rig model (``Psr2DofModel.from_config``).
        bounds: delta_e interval (rad), e.g. the servo range.

    Returns:
        The setup.
    """
    def rhs(x: NDArray[np.float64], p: float) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return model.derivatives(x, p)
        return model.derivatives(x, np.full(x.shape[1:], p))

    def guess(p: float) -> NDArray[np.float64]:
        trim = model.trim(p)
        if not trim.success:
            return np.array([0.0, 0.0, float(p), 0.0])
        return np.asarray(trim.state, dtype=float)

    problem = ContinuationProblem(rhs, 4, (0.2, 0.5, 0.2, 1.0), 0.1, bounds, 2,
                                  '2-DOF pendulum support rig')
    return ModelSetup(problem, guess, '2-DOF pendulum support rig')


def load_derivatives(path: str | Path) -> dict[str, float]:
    """Identified aerodynamic derivatives from ``{"parameters": {"CLa": {"value": ...}}}``.

    Args:
        path: JSON file.

    Returns:
        Name -> value (per rad, SI).

    Raises:
        InputError: Unreadable file, bad JSON or a missing/non-numeric value.
    """
    p = Path(path)
    try:
        data: Any = json.loads(p.read_text(encoding='utf-8'))
    except OSError as exc:
        raise InputError(f'{p}: cannot read the derivatives ({exc.strerror}); fix: check the '
                         'path') from exc
    except json.JSONDecodeError as exc:
        raise InputError(f'{p}: not valid JSON ({exc}); fix: write {{"parameters": '
                         '{"CLa": {"value": ...}}}') from exc
    params = data.get('parameters') if isinstance(data, dict) else None
    if not isinstance(params, dict) or not params:
        raise InputError(f'{p}: field "parameters" missing or empty; fix: write '
                         '{"parameters": {"CLa": {"value": ...}, ...}}')
    out: dict[str, float] = {}
    for name, entry in params.items():
        value = entry.get('value') if isinstance(entry, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise InputError(f'{p}: parameters.{name}.value must be a finite number, got '
                             f'{value!r}')
        out[str(name)] = float(value)
    return out
