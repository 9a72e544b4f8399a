"""Bifurcation diagram of a continuation run, in the manner of Fig. 13 of Davidson, Lowenberg
& di Bernardo, "Experimental analysis and modelling of limit cycles in a dynamic wind-tunnel
rig" (2003): theta against delta_e, stable branches solid and unstable dashed, cycles drawn by
their maximum and minimum, experimental points in grey.

Drawn from a ``ContinuationResult`` (nothing is computed here but unit conversion and the
split into stability runs) on a ``matplotlib.figure.Figure`` with the Agg canvas.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from psr_ros.core.bifurcation_kind import BifurcationKind

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from psr_ros.core.continuation.types import ContinuationBranch, ContinuationResult

__all__ = ['continuation_figure', 'save_continuation_figure']

_DPI = 120
_MARKERS: dict[str, tuple[str, str, str]] = {
    BifurcationKind.HOPF_SUPERCRITICAL: ('o', 'tab:blue', 'supercritical Hopf'),
    BifurcationKind.HOPF_SUBCRITICAL: ('o', 'tab:red', 'subcritical Hopf'),
    BifurcationKind.HOPF: ('o', 'tab:purple', 'Hopf'),
    BifurcationKind.FOLD: ('s', 'tab:orange', 'fold'),
    BifurcationKind.CYCLIC_FOLD: ('D', 'tab:orange', 'cyclic fold'),
    BifurcationKind.PERIOD_DOUBLING: ('^', 'tab:green', 'period doubling'),
}


def _runs(stable: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j] of equal stability, sharing their end points (no gaps drawn)."""
    edges = np.flatnonzero(np.diff(stable.astype(int)) != 0)
    starts = np.concatenate([[0], edges + 1])
    ends = np.concatenate([edges + 1, [stable.size - 1]])
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def _draw_branch(ax: Axes, branch: ContinuationBranch, colour: str) -> None:
    x = np.degrees(branch.parameter)
    # Each run goes from its first point to the first point of the next run, so the curve is
    # continuous; the style is that of the run.
    for a, b in _runs(branch.stable):
        style = '-' if branch.stable[a] else '--'
        sl = slice(a, b + 1)
        if branch.kind == 'equilibrium':
            ax.plot(x[sl], np.degrees(branch.theta[sl]), style, color='k', lw=1.2)
        else:
            ax.plot(x[sl], np.degrees(branch.theta_max[sl]), style, color=colour, lw=1.2)
            ax.plot(x[sl], np.degrees(branch.theta_min[sl]), style, color=colour, lw=1.2)


def continuation_figure(result: ContinuationResult,
                        overlay: Sequence[dict[str, Any]] | None = None,
                        title: str = '') -> Figure:
    """The bifurcation diagram.

    Args:
        result: The continuation result.
        overlay: Experimental points ``{"delta_e_deg", "theta_deg", ...}`` drawn in grey.
        title: Figure title.

    Returns:
        The figure (Agg canvas attached).
    """
    figure = Figure(figsize=(7.0, 5.0), dpi=_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    if overlay:
        xs = [p['delta_e_deg'] for p in overlay if 'delta_e_deg' in p and 'theta_deg' in p]
        ys = [p['theta_deg'] for p in overlay if 'delta_e_deg' in p and 'theta_deg' in p]
        ax.plot(xs, ys, 'o', color='0.6', ms=3.5, label='experiment', zorder=1)
    colours = ['tab:blue', 'tab:red', 'tab:green', 'tab:purple', 'tab:brown', 'tab:olive']
    n_cyc = 0
    for branch in result.branches:
        colour = 'k'
        if branch.kind == 'cycle':
            colour = colours[n_cyc % len(colours)]
            n_cyc += 1
        _draw_branch(ax, branch, colour)
    seen: set[str] = set()
    for sp in result.special_points:
        marker, colour, label = _MARKERS.get(sp.type, ('x', 'k', sp.type))
        ys = [sp.theta] if sp.amplitude == 0.0 else [sp.theta + sp.amplitude,
                                                       sp.theta - sp.amplitude]
        ax.plot([math.degrees(sp.parameter)] * len(ys), np.degrees(ys), marker, color=colour,
                mfc='none', ms=7, label=None if label in seen else label, zorder=3)
        seen.add(label)
    ax.plot([], [], '-', color='k', label='stable')
    ax.plot([], [], '--', color='k', label='unstable')
    ax.set_xlabel('tailplane angle δe (deg)')
    ax.set_ylabel('pitch angle θ (deg); cycles: max and min')
    ax.invert_xaxis()  # as the sweep figures: δe falls to the right, as the sweeps leave 0
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc='best')
    return figure


def save_continuation_figure(result: ContinuationResult, path: str | Path,
                             overlay: Sequence[dict[str, Any]] | None = None,
                             title: str = '') -> Path:
    """Render ``continuation_figure`` to a PNG.

    Args:
        result: The continuation result.
        path: Output file.
        overlay: Experimental points, see ``continuation_figure``.
        title: Figure title.

    Returns:
        The path written.
    """
    out = Path(path)
    continuation_figure(result, overlay, title).savefig(out)
    return out
