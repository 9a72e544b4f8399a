"""Figures of the sweep analysis and of the model built from it (degrees on every axis).

Drawn from the result dataclasses only (``SweepAnalysis``, ``PhasePortrait``, ``ModelBuild``,
``ValidationResult``) on an Agg ``Figure``, without pyplot state:

- ``bifurcation_figure``: the orbit diagram, both sweep directions overlaid (the paper's
  Fig. 2), with the located bifurcations and hysteresis bands, and the cycle amplitude² with
  the square-root fits underneath;
- ``phase_figure``: phase-plane density at one dwell deflection (Fig. 3) and its θ time history
  (Fig. 4);
- ``model_figure``: the model's trim curve and invariant sets against the diagram (Figs. 11-12);
- ``validation_figure``: measured and simulated time histories (Fig. 14).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from psr_ros.core.bifurcation_kind import BifurcationKind

if TYPE_CHECKING:
    from psr_ros.core.limit_cycle.builder import ModelBuild, ValidationResult
    from psr_ros.core.sweep.phase_plane import PhasePortrait
    from psr_ros.core.sweep.results import SweepAnalysis

__all__ = ['bifurcation_figure', 'model_figure', 'phase_figure', 'save', 'validation_figure']

_DPI = 120
_DIR_STYLE = {-1: ('tab:blue', 'v', 'decreasing δe'), 1: ('tab:red', '^', 'increasing δe')}
_EVENT_MARK: dict[str, str] = {
    BifurcationKind.HOPF_SUPERCRITICAL: 'o', BifurcationKind.HOPF_SUBCRITICAL: 's',
    BifurcationKind.CYCLIC_FOLD: 'D', BifurcationKind.FOLD: 'X'}


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=_DPI, layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: str | Path) -> Path:
    """Write a figure as PNG; returns the path."""
    p = Path(path)
    fig.savefig(p, format='png')
    return p


def bifurcation_figure(analysis: SweepAnalysis) -> Figure:
    """Orbit diagram of both directions (top) and the periodic amplitude² per bin (bottom)."""
    fig = _figure(9.0, 7.5)
    ax, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.4))
    st = analysis.stationary
    if st.delta_e.size:
        ax.plot(np.degrees(st.delta_e), np.degrees(st.theta), ',', color='0.75',
                label=f'|q| < {math.degrees(analysis.options.q_tol):g} deg/s samples')
    for d, (color, marker, label) in _DIR_STYLE.items():
        pts = [p for p in analysis.points if p.direction == d]
        fx = [p for p in pts if p.kind == 'fixed_point']
        cy = [p for p in pts if p.kind != 'fixed_point']
        ax.plot([math.degrees(p.delta_e) for p in fx], [math.degrees(p.theta) for p in fx],
                marker, ms=3.5, color=color, ls='none', label=f'{label}: fixed point')
        ax.plot([math.degrees(p.delta_e) for p in cy], [math.degrees(p.theta) for p in cy],
                marker, ms=3.5, mfc='none', color=color, ls='none',
                label=f'{label}: cycle max/min')
        bins = analysis.direction_bins(d)
        x = np.degrees([b.delta_e for b in bins])
        ax2.plot(x, np.degrees(np.degrees([b.amplitude_rms ** 2 for b in bins])), marker, ms=3,
                 color=color, ls='none', label=label)
    for h in analysis.hysteresis:
        for a in (ax, ax2):
            a.axvspan(math.degrees(h.delta_e_low), math.degrees(h.delta_e_high),
                      color='gold', alpha=0.25, lw=0)
    drawn: set[int] = set()  # a joint onset fit is one point of both directions
    for e in analysis.bifurcations:
        color = _DIR_STYLE[e.direction][0]
        ax.plot(math.degrees(e.delta_e), math.degrees(e.theta), _EVENT_MARK[e.type], ms=9,
                mfc='none', mew=1.6, color=color)
        if e.fit is not None and e.fit.joint:
            if id(e.fit) in drawn:
                continue
            drawn.add(id(e.fit))
            color = 'k'
        ax.annotate(f'{e.type.replace("_", " ")}\n{math.degrees(e.delta_e):.2f}',
                    (math.degrees(e.delta_e), math.degrees(e.theta)), fontsize=7,
                    xytext=(4, -14 if e.direction < 0 else 8), textcoords='offset points',
                    color=color)
        if e.fit is not None:
            f = e.fit
            xs = np.linspace(f.delta_e_range[0], f.delta_e_range[1], 200)
            ax2.plot(np.degrees(xs), np.degrees(np.degrees(f.mean_square(xs))), '-',
                     color=color, lw=1.0)
            if f.alternative is not None:  # the normal-form shape: the onset's model error
                ax2.plot(np.degrees(xs), np.degrees(np.degrees(f.alternative.mean_square(xs))),
                         ':', color=color, lw=1.0)
            if f.density is not None:  # the envelope density that located the onset
                xd = np.linspace(f.density.delta_e_range[0], f.density.delta_e_range[1], 200)
                ax2.plot(np.degrees(xd), np.degrees(np.degrees(f.density.mean_square(xd))),
                         '-.', color=color, lw=1.5)
        if e.precursor is not None:  # the fixed point's wander up to where it diverges
            p = e.precursor
            far = p.delta_e_range[0] if p.side > 0 else p.delta_e_range[1]
            xs = np.linspace(far, p.hopf - p.side * math.radians(0.1), 200)
            ax2.plot(np.degrees(xs), np.degrees(np.degrees(p.mean_square(xs))), '--',
                     color=color, lw=1.0)
        if e.error is not None and math.isfinite(e.error.standard_error):
            low, high = (math.degrees(v) for v in e.error.ci95)
            ax.plot([low, high], [math.degrees(e.theta)] * 2, '-', color=color, lw=2.0,
                    alpha=0.6)
    ax.set_ylabel('θ (deg)')
    ax.set_title('Experimental orbit diagram (yellow: hysteresis; bars: 95 % intervals)')
    ax.legend(fontsize=7, loc='best', markerscale=1.5)
    ax.grid(alpha=0.3)
    ax2.set_xlabel('δe (deg)')
    ax2.set_ylabel('mean squared envelope (deg²)')
    # Logarithmic, so that the onset fits (tenths of a deg²) show beside cycles of tens.
    ax2.set_yscale('log')
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    ax.invert_xaxis()  # (shared by both panels) the sweeps start at 0 and go negative
    return fig


def phase_figure(portrait: PhasePortrait) -> Figure:
    """Phase-plane density (lighter = more time) and the θ time history at one δe."""
    fig = _figure(9.0, 4.2)
    ax, ax2 = fig.subplots(1, 2, width_ratios=(1.1, 1.6))
    h = portrait.histogram
    ext = [math.degrees(v) for v in portrait.extent]
    ax.imshow(h.T + 0.5, origin='lower', extent=ext, aspect='auto', cmap='gray',
              norm=LogNorm(vmin=0.5, vmax=max(float(h.max()), 1.0) + 0.5))
    ax.set_xlabel('θ (deg)')
    ax.set_ylabel('q (deg/s)')
    ax.set_title(f'δe = {math.degrees(portrait.delta_e):.2f} deg, {portrait.duration:.0f} s',
                 fontsize=9)
    t = portrait.t - portrait.t[0]
    th = np.degrees(portrait.theta)
    if t.size > 2:  # separate visits of the deflection are not joined by a line
        gap = np.flatnonzero(np.diff(t) > 5.0 * np.median(np.diff(t))) + 1
        t = np.insert(t, gap, np.nan)
        th = np.insert(th, gap, np.nan)
    ax2.plot(t, th, lw=0.6, color='k')
    ax2.set_xlabel('t (s)')
    ax2.set_ylabel('θ (deg)')
    ax2.grid(alpha=0.3)
    return fig


def model_figure(build: ModelBuild) -> Figure:
    """Built model: trim and invariant sets (stable solid, unstable dashed) over the diagram."""
    fig = _figure(9.0, 5.5)
    ax = fig.subplots()
    for p in build.analysis.points:
        ax.plot(math.degrees(p.delta_e), math.degrees(p.theta), '.', ms=2.5,
                color=_DIR_STYLE[p.direction][0], alpha=0.5)
    t = build.table
    lo, hi = t.delta_e_range
    grid = np.linspace(lo, hi, 600)
    prm = t.parameters_at(grid)
    trim = np.asarray(prm.theta_trim)
    amps = prm.sets.amplitudes
    stab = prm.sets.stable
    n = prm.sets.count
    fp_stable = stab[:, 0]
    x = np.degrees(grid)
    ax.plot(x, np.where(fp_stable, np.degrees(trim), np.nan), 'k-', lw=1.4,
            label='trim (stable)')
    ax.plot(x, np.where(~fp_stable, np.degrees(trim), np.nan), 'k--', lw=1.0,
            label='trim (unstable)')
    for j in range(1, amps.shape[1]):
        present = (j < n - 1) & np.isfinite(amps[:, j])
        for stable, style in ((True, '-'), (False, '--')):
            sel = present & (stab[:, j] == stable)
            a = np.where(sel, amps[:, j], np.nan)
            for sign in (1.0, -1.0):
                ax.plot(x, np.degrees(trim + sign * a), style, lw=1.2,
                        color='tab:green' if stable else 'tab:purple')
    ax.plot([], [], '-', color='tab:green', label='stable cycle (max/min)')
    ax.plot([], [], '--', color='tab:purple', label='unstable cycle')
    for b in t.bifurcations:
        ax.axvline(math.degrees(b.delta_e), color='0.6', lw=0.8, ls=':')
    ax.set_xlabel('δe (deg)')
    ax.set_ylabel('θ (deg)')
    ax.invert_xaxis()
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title('Model table against the experimental diagram')
    return fig


def validation_figure(result: ValidationResult) -> Figure:
    """Re-anchored segments: measured (grey) and model (black) θ, one panel per segment."""
    n = max(len(result.overlays), 1)
    cols = 2 if n > 1 else 1
    rows = math.ceil(n / cols)
    fig = _figure(9.0, 2.2 * rows + 0.6)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, ov in zip(axes, result.overlays):
        ax.plot(ov.t, np.degrees(ov.theta_measured), color='0.55', lw=0.9, label='measured')
        ax.plot(ov.t, np.degrees(ov.theta_model), 'k-', lw=1.0, label='model')
        ax.set_title(f'δe = {math.degrees(ov.delta_e):.1f} deg', fontsize=9)
        ax.set_ylabel('θ (deg)')
        ax.grid(alpha=0.3)
    for ax in axes[len(result.overlays):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7)
    for ax in axes[-cols:]:
        ax.set_xlabel('t (s)')
    fig.suptitle(f'Model validation: RMS θ error {math.degrees(result.rms_theta):.2f} deg, '
                 f'q {math.degrees(result.rms_q):.1f} deg/s over {result.n_segments} segments '
                 f'of {result.segment_duration:g} s', fontsize=10)
    return fig
