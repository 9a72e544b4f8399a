"""The diagram of a control-based continuation run (matplotlib Agg, degrees).

Top: θ against δe — equilibria, and each cycle's first-harmonic extremes θ̄ ± A — over the
orbit-diagram points of an open-loop sweep and the model's continuation when given. Bottom:
cycle amplitude A against δe. Stable solid, unstable dashed; special points marked.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from psr_ros.figures.sweep import _EVENT_MARK, _figure

__all__ = ['cbc_figure']

_COLOR = {'equilibrium': 'tab:blue', 'cycle': 'tab:red'}


def _runs(points: list[dict[str, Any]]) -> list[tuple[bool | None, list[dict[str, Any]]]]:
    """Consecutive points of equal stability; neighbouring runs share their end point."""
    runs: list[tuple[bool | None, list[dict[str, Any]]]] = []
    for p in points:
        if runs and runs[-1][0] == p['stable']:
            runs[-1][1].append(p)
        else:
            start = [runs[-1][1][-1]] if runs else []
            runs.append((p['stable'], start + [p]))
    return runs


def _style(stable: bool | None) -> str:
    return '-' if stable else ('--' if stable is False else ':')


def _plot_branch(ax: Axes, ax2: Axes, branch: dict[str, Any], label: str | None) -> None:
    color = _COLOR[branch['kind']]
    for i, (stable, run) in enumerate(_runs(branch['points'])):
        de = np.array([p['delta_e_deg'] for p in run])
        th = np.array([p['theta_deg'] for p in run])
        amp = np.array([p['amplitude_deg'] for p in run])
        style = _style(stable)
        name = label if i == 0 else None
        if branch['kind'] == 'equilibrium':
            ax.plot(de, th, style, color=color, marker='.', lw=1.6, label=name)
        else:
            ax.plot(de, th + amp, style, color=color, marker='.', lw=1.6, label=name)
            ax.plot(de, th - amp, style, color=color, marker='.', lw=1.6)
            ax2.plot(de, amp, style, color=color, marker='.', lw=1.6)


def _overlay_sweep(ax: Axes, sweep: dict[str, Any]) -> None:
    pts = [p for p in sweep.get('points', []) if isinstance(p, dict)]
    if pts:
        ax.plot([p['delta_e_deg'] for p in pts], [p['theta_deg'] for p in pts], '.',
                color='0.7', ms=3, label='open-loop sweep', zorder=0)


def _overlay_model(ax: Axes, ax2: Axes, model: dict[str, Any]) -> None:
    first = True
    for b in model.get('branches', []):
        pts = b.get('points', [])
        if not pts:
            continue
        de = np.array([p['delta_e_deg'] for p in pts])
        stable = np.array([bool(p.get('stable')) for p in pts])
        if b.get('kind') == 'cycle':
            curves = [(ax, [p.get('theta_max_deg', p['theta_deg']) for p in pts]),
                      (ax, [p.get('theta_min_deg', p['theta_deg']) for p in pts]),
                      (ax2, [p['amplitude_deg'] for p in pts])]
        else:
            curves = [(ax, [p['theta_deg'] for p in pts])]
        for axis, values in curves:
            y = np.asarray(values, float)
            for mask, style in ((stable, '-'), (~stable, '--')):
                axis.plot(de, np.where(mask, y, np.nan), style, color='0.35', lw=0.8,
                          label='model continuation' if first and axis is ax else None)
                first = first and axis is not ax
        first = False


def cbc_figure(report: dict[str, Any], sweep: dict[str, Any] | None = None,
               model: dict[str, Any] | None = None, title: str = '') -> Figure:
    """The figure of a ``cbc.json`` document.

    Args:
        report: The ``cbc.json`` document.
        sweep: A sweep analysis's ``bifurcation.json`` (its orbit points in grey), or None.
        model: A model continuation's ``continuation.json`` (thin grey lines), or None.
        title: Figure title.
    """
    fig: Figure = _figure(9.0, 7.5)
    ax, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.4))
    if sweep is not None:
        _overlay_sweep(ax, sweep)
    if model is not None:
        _overlay_model(ax, ax2, model)
    cycles = 0
    for b in report['branches']:
        if not b['points']:
            continue
        if b['kind'] == 'cycle':
            cycles += 1
        label = 'CBC equilibria' if b['kind'] == 'equilibrium' else \
            ('CBC cycles (θ̄ ± A)' if cycles == 1 else None)
        _plot_branch(ax, ax2, b, label)
    for s in report['special_points']:
        marker = _EVENT_MARK.get(s['type'], 'o')
        se = s.get('standard_error_deg')
        text = f"{s['type']} {s['delta_e_deg']:.2f}" + (f' ± {se:.2f}' if se else '') + ' deg'
        ax.plot(s['delta_e_deg'], s['theta_deg'], marker, color='k', mfc='none', ms=9,
                label=text)
    ax.plot([], [], '-', color='k', label='stable')
    ax.plot([], [], '--', color='k', label='unstable')
    ax.set_ylabel('θ, deg')
    ax.set_title(title or 'Control-based continuation')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='best')
    ax2.set_xlabel('δe, deg')
    ax2.set_ylabel('cycle amplitude A, deg')
    ax2.grid(alpha=0.3)
    return fig
