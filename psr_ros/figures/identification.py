"""Figures of the derivative identification: fit, residuals, delay profile, loads, summaries.

Drawn from the result dataclasses of ``psr_ros.core.derivatives.results`` and ``.campaigns``
(nothing is computed here but unit conversion and plotting decimation) on
``matplotlib.figure.Figure`` objects with the Agg canvas, so no pyplot state is touched and the
figures can be made from a service thread. Angles are shown in degrees, times in s.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from psr_ros.core.derivatives.campaigns import CampaignResult, SensitivityResult
    from psr_ros.core.derivatives.psr2dof import TareFit
    from psr_ros.core.derivatives.results import IdentificationResult

__all__ = [
    'campaign_figure',
    'fit_figure',
    'loads_figure',
    'save_identification_figures',
    'save_identification_report',
    'sensitivity_figure',
    'tare_figure',
]

_DPI = 110
_MAX_POINTS = 4000  # per plotted line: enough for the eye, keeps rendering under a second


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    return figure


def _thin(n: int) -> slice:
    return slice(None, None, max(1, n // _MAX_POINTS))


def fit_figure(result: IdentificationResult) -> Figure:
    """Measured vs fitted θ and γ, their residuals, and the delay cost profile.

    Args:
        result: The identification.

    Returns:
        The figure.
    """
    rec, sim = result.record, result.simulation
    t = rec.t - rec.t[0] + rec.t_offset
    s = _thin(t.size)
    fig = _new_figure(9.0, 9.5)
    axes = fig.subplots(5, 1)
    for ax, name, meas, model in ((axes[0], 'theta', rec.theta, sim.theta),
                                  (axes[1], 'gamma', rec.gamma, sim.gamma)):
        ax.plot(t[s], np.degrees(meas[s]), color='0.6', lw=0.8, label='measured')
        ax.plot(t[s], np.degrees(model[s]), color='tab:blue', lw=1.2, label='fitted model')
        r2 = result.fit.r2_theta if name == 'theta' else result.fit.r2_gamma
        ax.set_ylabel(f'{name} (deg)')
        ax.set_title(f'{name}: R² = {r2:.5f}', fontsize=9, loc='left')
        ax.legend(fontsize=8, loc='upper right')
    axes[2].plot(t[s], np.degrees(rec.theta[s] - sim.theta[s]), lw=0.6, color='tab:red')
    axes[2].set_ylabel('theta resid. (deg)')
    axes[3].plot(t[s], np.degrees(rec.gamma[s] - sim.gamma[s]), lw=0.6, color='tab:red')
    axes[3].set_ylabel('gamma resid. (deg)')
    axes[3].set_xlabel('t (s)')
    prof = np.array(result.delay_profile)
    coarse = {round(f.delay, 12) for f in result.fits if f.level == 'coarse'}
    fine = {round(f.delay, 12) for f in result.fits if f.level == 'fine'}
    ax = axes[4]
    if prof.size:
        is_fine = np.array([round(d, 12) in fine for d in prof[:, 0]])
        is_coarse = np.array([round(d, 12) in coarse and not f
                              for d, f in zip(prof[:, 0], is_fine)])
        ax.semilogy(prof[is_coarse, 0] * 1e3, prof[is_coarse, 1], 'o', ms=4, mfc='none',
                    color='tab:gray', label='coarse grid')
        ax.semilogy(prof[is_fine, 0] * 1e3, prof[is_fine, 1], '.', color='tab:blue',
                    label='refinement')
    se = result.delay_std_error
    label = f'delay {result.delay * 1e3:.2f} ms'
    if math.isfinite(se):
        label += f' ± {se * 1e3:.2f} ms'
    ax.axvline(result.delay * 1e3, color='tab:green', lw=1.0, label=label)
    ax.set_xlabel('transport delay (ms)')
    ax.set_ylabel('cost')
    ax.legend(fontsize=8)
    return fig


def loads_figure(result: IdentificationResult) -> Figure:
    """Tangential strut force R_γ and C_m, experimental vs model (Gatto Figs. 10-11).

    Args:
        result: The identification.

    Returns:
        The figure.
    """
    rec, sim, exp = result.record, result.simulation, result.experimental
    t = rec.t - rec.t[0] + rec.t_offset
    s = _thin(t.size)
    fig = _new_figure(9.0, 5.5)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t[s], exp.r_gamma[s], color='0.6', lw=0.8, label='experimental (from motion)')
    ax1.plot(t[s], sim.r_gamma[s], color='tab:blue', lw=1.2, label='model')
    ax1.set_ylabel('R_gamma (N)')
    ax1.legend(fontsize=8)
    ax2.plot(t[s], exp.cm[s], color='0.6', lw=0.8, label='experimental (from motion)')
    ax2.plot(t[s], sim.cm[s], color='tab:blue', lw=1.2, label='model')
    ax2.set_ylabel('C_m')
    ax2.set_xlabel('t (s)')
    ax2.legend(fontsize=8)
    return fig


def save_identification_figures(result: IdentificationResult, out_dir: Path | str) -> list[Path]:
    """Write ``fit.png`` and ``loads.png`` into out_dir; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in (('fit.png', fit_figure), ('loads.png', loads_figure)):
        path = out / name
        make(result).savefig(path)
        paths.append(path)
    return paths


def _grid(names: tuple[str, ...]) -> tuple[Figure, Any]:
    cols = 4
    rows = int(math.ceil(len(names) / cols))
    fig = _new_figure(3.0 * cols, 2.4 * rows)
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for ax in axes[len(names):]:
        ax.set_visible(False)
    return fig, axes


def sensitivity_figure(result: SensitivityResult) -> Figure:
    """Change of every derivative for ∓ perturbations of each variable (Gatto Fig. 12).

    Args:
        result: The sensitivity analysis.

    Returns:
        The figure (one panel per derivative, one bar pair per variable).
    """
    from psr_ros.core.derivatives.results import PARAMETER_NAMES

    fig, axes = _grid(PARAMETER_NAMES)
    variables = result.variables
    y = np.arange(len(variables))
    pct = 100.0 * result.fraction
    for ax, name in zip(axes, PARAMETER_NAMES):
        minus = [next((c.changes[name] for c in result.cases
                       if c.variable == v and c.fraction < 0), math.nan) for v in variables]
        plus = [next((c.changes[name] for c in result.cases
                      if c.variable == v and c.fraction > 0), math.nan) for v in variables]
        ax.barh(y - 0.2, minus, height=0.4, color='tab:blue', label=f'-{pct:g} %')
        ax.barh(y + 0.2, plus, height=0.4, color='tab:orange', label=f'+{pct:g} %')
        ax.axvline(0.0, color='k', lw=0.6)
        ax.set_yticks(y, variables, fontsize=7)
        ax.set_title(f'Δ{name}', fontsize=9)
        ax.tick_params(axis='x', labelsize=7)
    axes[0].legend(fontsize=7)
    return fig


def campaign_figure(result: CampaignResult) -> Figure:
    """Every derivative against impulse amplitude with 95 % error bars (Gatto Figs. 7-8).

    Args:
        result: The campaign.

    Returns:
        The figure.
    """
    from psr_ros.core.derivatives.results import PARAMETER_NAMES

    fig, axes = _grid(PARAMETER_NAMES)
    done = [e for e in result.entries if e.result is not None]
    amp = np.array([math.degrees(e.amplitude) for e in done])
    for ax, name in zip(axes, PARAMETER_NAMES):
        if done:
            est = [e.result.parameter(name) for e in done if e.result is not None]
            val = np.array([p.value for p in est])
            err = np.array([1.96 * p.std_error if math.isfinite(p.std_error) else 0.0
                            for p in est])
            ax.errorbar(amp, val, yerr=err, fmt='o', ms=4, capsize=2)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel('impulse amplitude (deg)', fontsize=7)
        ax.tick_params(labelsize=7)
    return fig


def tare_figure(gamma: np.ndarray, cl: np.ndarray, cd: np.ndarray, fit: TareFit) -> Figure:
    """Strut tare coefficients and their polynomial fits against heave angle.

    Args:
        gamma: Heave angles of the data, rad.
        cl: Measured C_L,st.
        cd: Measured C_D,st.
        fit: The fit.

    Returns:
        The figure.
    """
    fig = _new_figure(8.0, 3.6)
    ax1, ax2 = fig.subplots(1, 2)
    g = np.linspace(float(np.min(gamma)), float(np.max(gamma)), 200)
    ax1.plot(np.degrees(gamma), cl, 'o', color='tab:blue', label='data')
    ax1.plot(np.degrees(g), np.polyval(fit.lift_poly, g), color='tab:blue',
             label=f'cubic, rms {fit.lift_rms:.3g}')
    ax1.set_xlabel('gamma (deg)')
    ax1.set_ylabel('C_L,st')
    ax1.legend(fontsize=8)
    ax2.plot(np.degrees(gamma), cd, 'o', color='tab:red', label='data')
    ax2.plot(np.degrees(g), np.polyval(fit.drag_poly, g), color='tab:red',
             label=f'quadratic, rms {fit.drag_rms:.3g}')
    ax2.set_xlabel('gamma (deg)')
    ax2.set_ylabel('C_D,st')
    ax2.legend(fontsize=8)
    return fig


def save_identification_report(result: IdentificationResult, out_dir: Path | str,
                               figures: bool = True) -> Path:
    """The report folder: ``derivatives.json``, ``identification.json`` and the figures.

    Args:
        result: The identification.
        out_dir: Folder (created if missing).
        figures: Also draw ``fit.png`` and ``loads.png``.

    Returns:
        Path of ``derivatives.json``.
    """
    from psr_ros.core.derivatives.results import write_identification_json

    path = write_identification_json(result, out_dir)
    if figures:
        save_identification_figures(result, Path(out_dir))
    return path
