"""Figure of a damping-dwell analysis (degrees on the δe axes), drawn from ``DwellAnalysis``.

``damping_figure``: the decay rate σ of each level with its 95 % error bar, each onset's fit
(solid over its levels, dashed where it is extrapolated) with the onset and its Fieller
interval on the zero line (top); the mean free response of every level with its fit (bottom).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from psr_ros.core.sweep.damping_dwells import DwellAnalysis

__all__ = ['damping_figure']


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=120, layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def damping_figure(analysis: DwellAnalysis) -> Figure:
    """σ against δe with the extrapolation to zero (top), mean free responses (bottom)."""
    fig = _figure(9.0, 8.0)
    ax, ax2 = fig.subplots(2, 1, height_ratios=(3, 2.2))
    x = np.degrees([d.delta_e for d in analysis.dwells])
    y = np.array([d.sigma for d in analysis.dwells])
    e = 1.96 * np.array([d.sigma_se for d in analysis.dwells])
    ax.errorbar(x, y, yerr=e, fmt='o', ms=4, color='k', capsize=3,
                label='dwell: σ of the mean free response (95 %)')
    ax.axhline(0.0, color='0.5', lw=0.8)
    for h, group in zip(analysis.onsets, analysis.groups):
        levels = np.array([analysis.dwells[i].delta_e for i in group])
        lo, hi = levels.min(), levels.max()
        if h.success:
            far = h.delta_e
            lo, hi = min(lo, far), max(hi, far)
        span = np.linspace(lo, hi, 300)
        inside = (span >= levels.min()) & (span <= levels.max())
        fit = h.sigma(span)
        band = 1.96 * h.sigma_se(span)
        ax.fill_between(np.degrees(span), fit - band, fit + band, color='tab:blue', alpha=0.15,
                        lw=0)
        ax.plot(np.degrees(span[inside]), fit[inside], '-', color='tab:blue', lw=1.2)
        ax.plot(np.degrees(span), np.where(inside, np.nan, fit), '--', color='tab:blue', lw=1.0)
        if not h.success:
            continue
        low, high = (math.degrees(v) if math.isfinite(v) else np.nan for v in h.interval)
        left = low if math.isfinite(low) else math.degrees(lo)
        right = high if math.isfinite(high) else math.degrees(hi)
        ax.plot([left, right], [0.0, 0.0], '-', color='tab:red', lw=3, alpha=0.6,
                solid_capstyle='butt')
        ax.plot(math.degrees(h.delta_e), 0.0, 'D', color='tab:red', ms=7)
        ax.annotate(f'onset {math.degrees(h.delta_e):.2f} ± {math.degrees(h.delta_e_se):.2f} '
                    f'deg ({h.model})', (math.degrees(h.delta_e), 0.0), xytext=(0, 10),
                    textcoords='offset points', fontsize=8, color='tab:red', ha='center')
    # Frame the levels and the onsets: an unbounded interval or error band runs off the edge.
    marks = list(x) + [math.degrees(h.delta_e) for h in analysis.onsets if h.success]
    ax.set_xlim(max(marks) + 0.75, min(marks) - 0.75)
    top = float(np.max(y + e)) if y.size else 1.0
    ax.set_ylim(-0.25 * top, 1.25 * top)
    ax.plot([], [], '-', color='tab:blue', label='weighted fit (dashed: extrapolated)')
    ax.plot([], [], 'D-', color='tab:red', label='zero of σ with its 95 % Fieller interval')
    ax.set_xlabel('δe (deg)')
    ax.set_ylabel('decay rate σ (1/s)')
    ax.set_title('Damping dwells: the fixed point\'s decay rate, extrapolated to zero')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='best')

    step = 0.0
    for d in analysis.dwells:
        step = max(step, 2.2 * math.degrees(d.fit.amplitude))
    for k, d in enumerate(analysis.dwells):
        tau = np.arange(len(d.mean_response), dtype=np.float64) * d.sample_period
        shift = k * step
        ax2.plot(tau, np.degrees(np.asarray(d.mean_response) - d.fit.offset) + shift,
                 color='0.6', lw=2.0)
        ax2.plot(tau, np.degrees(d.fit.predict(tau) - d.fit.offset) + shift, 'k-', lw=0.8)
        ax2.annotate(f'{math.degrees(d.delta_e):.2f} deg, n = {d.n_doublets}',
                     (tau[-1], shift), fontsize=7, ha='right', va='bottom')
    ax2.set_title(f'Mean free response per level (grey) and its {analysis.options.model} '
                  'decay fit (black)', fontsize=9)
    ax2.set_xlabel('time after the doublet (s)')
    ax2.set_ylabel('θ − offset (deg), shifted per level')
    ax2.grid(alpha=0.3)
    return fig
