"""Figures of the tanh-envelope limit-cycle model: time history, phase plane, C_m surface.

Everything is drawn from the result dataclasses of ``psr_ros.core.limit_cycle.offline``
(nothing is computed here but unit conversion) on a ``matplotlib.figure.Figure`` with the Agg
canvas, so no pyplot global state is touched and no display is needed. Angles are shown in
degrees.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from psr_ros.core.limit_cycle.offline import CmSurface, ModelInvariantSet, SimulationHistory

__all__ = [
    'cm_surface_figure',
    'save_cm_surface_figure',
    'save_simulation_figure',
    'simulation_figure',
]

_DPI = 120


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    return figure


def _draw_sets(ax: Axes, sets: tuple[ModelInvariantSet, ...]) -> None:
    """The invariant sets as ellipses in the (theta, q) plane: solid stable, dashed unstable."""
    chi = np.linspace(0.0, 2.0 * math.pi, 241)
    for s in sets:
        color = 'tab:green' if s.stable else 'tab:red'
        line_style = '-' if s.stable else '--'
        label = f'{"stable" if s.stable else "unstable"} {math.degrees(s.amplitude):.2g} deg'
        if s.amplitude == 0.0:
            ax.plot([math.degrees(s.centre)], [0.0], 'o', mfc='none' if not s.stable else None,
                    color=color, label=f'{"stable" if s.stable else "unstable"} trim')
            continue
        ax.plot(np.degrees(s.centre + s.amplitude * np.sin(chi)),
                np.degrees(s.amplitude * s.omega * np.cos(chi)), label=label, color=color,
                lw=1.0, ls=line_style)


def simulation_figure(history: SimulationHistory) -> Figure:
    """Time histories (delta_e, theta, q, C_m) and the phase plane of a simulation.

    Args:
        history: The simulation.

    Returns:
        The figure (Agg canvas attached).
    """
    sim = history.simulation
    figure = _new_figure(11.0, 7.0)
    grid = figure.add_gridspec(4, 2, width_ratios=(1.6, 1.0))
    axes = [figure.add_subplot(grid[i, 0]) for i in range(4)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
    rows = ((np.degrees(sim.delta_e), 'delta_e [deg]'), (np.degrees(sim.theta), 'theta [deg]'),
            (np.degrees(sim.q), 'q [deg/s]'), (history.cm, 'C_m [-]'))
    for ax, (values, label) in zip(axes, rows):
        ax.plot(sim.t, values, lw=0.9)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel('t [s]')
    axes[0].set_title(f'Model simulation ({Path(history.table).name})')

    phase = figure.add_subplot(grid[:, 1])
    phase.plot(np.degrees(sim.theta), np.degrees(sim.q), lw=0.8, color='tab:blue',
               label='trajectory')
    phase.plot([math.degrees(sim.theta[0])], [math.degrees(sim.q[0])], 'k>', label='start')
    _draw_sets(phase, history.sets)
    phase.set_xlabel('theta [deg]')
    phase.set_ylabel('q [deg/s]')
    phase.set_title(f'Phase plane (sets at delta_e = {math.degrees(sim.delta_e[-1]):.3g} deg)')
    phase.grid(True, alpha=0.3)
    phase.legend(fontsize='small', loc='upper right')
    return figure


def cm_surface_figure(surface: CmSurface) -> Figure:
    """C_m(theta, q) and the same with the average theta-gradient removed (Fig. 9a, 9b).

    Args:
        surface: The surface.

    Returns:
        The figure (Agg canvas attached).
    """
    figure = _new_figure(12.0, 5.5)
    theta_deg, q_deg = np.meshgrid(np.degrees(surface.theta), np.degrees(surface.q))
    panels = (
        (surface.cm, 'C_m [-]', '(a) C_m(theta, q)'),
        (surface.cm_residual, 'C_m - (dC_m/dtheta) (theta - trim) [-]',
         f'(b) average theta-gradient removed ({surface.theta_gradient:.3g} /rad)'),
    )
    for i, (values, zlabel, title) in enumerate(panels):
        ax = figure.add_subplot(1, 2, i + 1, projection='3d')
        ax.plot_surface(theta_deg, q_deg, values, cmap='viridis', linewidth=0,
                        antialiased=True, rcount=60, ccount=60)
        ax.set_xlabel('theta [deg]')
        ax.set_ylabel('q [deg/s]')
        ax.set_zlabel(zlabel)
        ax.set_title(title, fontsize='medium')
    figure.suptitle(f'Model pitching moment at delta_e = {math.degrees(surface.delta_e):.3g} deg '
                    f'({Path(surface.table).name})')
    return figure


def save_simulation_figure(history: SimulationHistory, path: Path) -> None:
    """Render ``simulation_figure`` to a file (format from the suffix, e.g. .png, .pdf)."""
    simulation_figure(history).savefig(path)


def save_cm_surface_figure(surface: CmSurface, path: Path) -> None:
    """Render ``cm_surface_figure`` to a file (format from the suffix, e.g. .png, .pdf)."""
    cm_surface_figure(surface).savefig(path)
