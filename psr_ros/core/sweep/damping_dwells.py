"""Damping dwells: locate supercritical Hopf onsets from the fixed point's measured damping.

Flutter-test practice on the pitch rig: hold the tailplane at a level on the fixed-point side
of an onset, superpose small tailplane doublets, measure the decay rate σ of each free response
and extrapolate σ(δe) to zero, where the fixed point loses its stability (Davidson, Lowenberg &
di Bernardo 2003, "Experimental analysis and modelling of limit cycles in a dynamic wind-tunnel
rig", locate the same onsets from quasi-static sweeps instead).

Pipeline (one function per step, SI units and radians throughout):

1. ``find_doublets``: the doublets of a record, from the commanded deflection alone: a
   plateau at the held level, two short opposite plateaus (+a, then -a about the level, the
   second as long as the first) and the level again. The free response is the held level after
   the doublet, from ``guard`` seconds after its last edge (servo delay and lag) to the next
   command change.
2. ``fit_free_response``: bounded nonlinear least squares of a damped sinusoid plus offset,
   ``θ = c + e^(-σt) (A cos ωt + B sin ωt)``, or of the Landau decay of a Hopf normal form,
   whose amplitude obeys ``ȧ = -σ a - γ a³`` (near a supercritical Hopf the fixed point's
   damping grows with the amplitude, so a finite response decays faster than σ says). Returns a
   ``FreeResponseFit`` (scipy.optimize-style: ``x``, ``cost``, ``success``, ``message``) whose
   standard errors assume white residuals.
3. ``estimate_dwell``: all doublets of one level. Their free responses are averaged (same input,
   same deterministic response; the turbulence-driven wander, narrow-band at the same frequency
   as the response, averages out as 1/√n) and the mean is fitted. The standard errors of σ and
   ω come from the delete-one-doublet jackknife: the doublets are independent when the spacing
   lets each response decay, whatever the residuals' colour, which the white-noise errors of
   step 2 are not.
4. ``locate_hopf``: weighted least squares of σ against δe (line or parabola, or the one with
   the lower AICc) and its zero on the side where σ falls, with the delta-method standard error
   and the Fieller interval (the δe where zero damping is not rejected; it is exact for a line
   with normal errors, and unbounded when the slope is not significant).
5. ``analyze_dwells``: records in, ``DwellAnalysis`` out; levels more than ``max_gap`` apart
   form separate onset groups (one plan may serve both ends of a stable fixed-point range).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtri

from psr_ros.core.rig.guard import GuardFlag
from psr_ros.core.sweep.analysis import sweep_records
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.sweep.options import SweepColumns

__all__ = [
    'Doublet',
    'DwellAnalysis',
    'DwellEstimate',
    'DwellOptions',
    'FreeResponseFit',
    'HopfLocation',
    'analyze_dwells',
    'estimate_dwell',
    'find_doublets',
    'fit_free_response',
    'group_onsets',
    'locate_hopf',
]

_DEG = math.pi / 180.0
# RigSample status bits that make a sample unusable: a stop hit, the e-stop, the command
# watchdog, a stale link, lost frames (a gap breaks the common time base of the mean response).
_STALE_LINK, _SEQ_GAP = 32, 128
_UNUSABLE = int(GuardFlag.LIMIT_THETA | GuardFlag.LIMIT_GAMMA | GuardFlag.ESTOP
                | GuardFlag.WATCHDOG) | _STALE_LINK | _SEQ_GAP

ResponseModel = Literal['linear', 'landau']
HopfModel = Literal['auto', 'linear', 'quadratic']


@dataclass(frozen=True)
class DwellOptions:
    """Analysis settings (SI units).

    Attributes:
        model: Free-response model: ``linear`` (damped sinusoid) or ``landau`` (amplitude-
            dependent decay of the Hopf normal form; one more parameter, γ).
        guard: Time after a doublet's last edge before its free response is fitted, s (servo
            delay and lag: the surface must be back at the level).
        window: Free-response length fitted, s; None: ``window_decays`` / σ̂ (iterated),
            within [min_window, max_window] and what the record holds.
        window_decays: e-folds of the envelope the adaptive window spans. Beyond a few the
            window holds only turbulence-driven wander, which a slower fitted decay can absorb.
        min_window: Shortest usable free response, s (shorter ones are dropped).
        max_window: Longest window, s.
        min_doublets: Doublets a level needs for an estimate (the jackknife needs >= 3).
        level_tol: Held levels closer than this are one dwell, rad.
        edge_tol: Smallest command change that counts as an edge, rad.
        min_amplitude: Smallest doublet amplitude recognised, rad (a sweep's ramp steps are
            smaller and never alternate).
        max_half_period: Longest doublet half-period recognised, s.
        sigma_bounds: Bounds of the fitted decay rate, 1/s.
        omega_bounds: Bounds of the fitted damped frequency, rad/s (the Hawk's pitch
            frequency is 5-8.6 rad/s).
        hopf_model: σ(δe) model: ``linear``, ``quadratic`` or ``auto`` (lower AICc).
        max_gap: Levels further apart than this belong to different onsets, rad.
        confidence: Level of the Fieller interval.
    """

    model: ResponseModel = 'landau'
    guard: float = 0.15
    window: float | None = None
    window_decays: float = 3.0
    min_window: float = 2.0
    max_window: float = 30.0
    min_doublets: int = 3
    level_tol: float = 0.02 * _DEG
    edge_tol: float = 1e-4 * _DEG
    min_amplitude: float = 0.02 * _DEG
    max_half_period: float = 5.0
    sigma_bounds: tuple[float, float] = (-2.0, 10.0)
    omega_bounds: tuple[float, float] = (2.0, 20.0)
    hopf_model: HopfModel = 'auto'
    max_gap: float = 0.75 * _DEG
    confidence: float = 0.95

    def __post_init__(self) -> None:
        """Check the settings.

        Raises:
            InputError: A setting that cannot work (the message names it).
        """
        if self.model not in ('linear', 'landau'):
            raise InputError(f'DwellOptions.model: {self.model!r} is not linear or landau')
        if self.hopf_model not in ('auto', 'linear', 'quadratic'):
            raise InputError(f'DwellOptions.hopf_model: {self.hopf_model!r} is not auto, '
                             'linear or quadratic')
        if self.window is not None and not self.window > 0:
            raise InputError(f'DwellOptions.window: {self.window} s must be > 0 (or None)')
        if not 0 < self.min_window <= self.max_window:
            raise InputError('DwellOptions: need 0 < min_window <= max_window [s]')
        if self.min_doublets < 3:
            raise InputError('DwellOptions.min_doublets: the jackknife needs at least 3')
        if not 0 < self.confidence < 1:
            raise InputError(f'DwellOptions.confidence: {self.confidence} is not in (0, 1)')
        lo, hi = self.sigma_bounds
        wlo, whi = self.omega_bounds
        if not (lo < hi and 0 < wlo < whi):
            raise InputError('DwellOptions: sigma_bounds and omega_bounds need low < high '
                             '(and omega > 0)')
        if self.guard < 0 or self.window_decays <= 0 or self.max_gap <= 0:
            raise InputError('DwellOptions: guard >= 0, window_decays > 0 and max_gap > 0')


# ---- step 1: doublets --------------------------------------------------------------------------


@dataclass(frozen=True)
class Doublet:
    """One doublet found in a record and its free response.

    Attributes:
        record: Index of the record among those analysed.
        level: Held (commanded) deflection, rad.
        amplitude: Signed first excursion from the level, rad (the second is -amplitude).
        half_period: Duration of the first excursion, s.
        t_start: Time of the first edge, s (record stamps).
        t_free: Time of the last edge (back at the level), s.
        start: Sample index where the fitted free response begins (t_free + guard).
        stop: Sample index one past the last sample at the level.
        delta_e: Mean measured deflection over the free response, rad.
    """

    record: int
    level: float
    amplitude: float
    half_period: float
    t_start: float
    t_free: float
    start: int
    stop: int
    delta_e: float


def _plateaus(cmd: NDArray[np.float64], tol: float) -> list[tuple[int, int, float]]:
    """Runs of a constant command as (first index, one past the last, value)."""
    if cmd.size == 0:
        return []
    edges = np.flatnonzero(np.abs(np.diff(cmd)) > tol) + 1
    bounds = np.r_[0, edges, cmd.size]
    return [(int(a), int(b), float(cmd[a])) for a, b in zip(bounds[:-1], bounds[1:])]


def find_doublets(cols: SweepColumns, options: DwellOptions | None = None,
                  record: int = 0) -> tuple[Doublet, ...]:
    """The doublets of a record and the extent of their free responses.

    Args:
        cols: RigSample columns (``bag_columns.read_columns`` or a simulated record).
        options: Settings (edge and amplitude tolerances, guard).
        record: Index stored in each doublet.

    Returns:
        The doublets whose free response is usable (good status, no lost samples), in time
        order.
    """
    opts = options or DwellOptions()
    t = np.asarray(cols.stamp, float)
    cmd = np.asarray(cols.delta_e_cmd, float)
    bad = (np.asarray(cols.status).astype(np.int64) & _UNUSABLE) != 0
    measured = np.asarray(cols.delta_e, float)
    runs = _plateaus(cmd, opts.edge_tol)
    out: list[Doublet] = []
    for k in range(len(runs) - 3):
        (_, _, before), (a1, b1, up), (a2, b2, down), (a3, b3, after) = runs[k:k + 4]
        amp = up - before
        if (abs(amp) < opts.min_amplitude or abs(after - before) > opts.edge_tol
                or abs((down - before) + amp) > 0.1 * abs(amp)):
            continue
        h1, h2 = t[b1] - t[a1], t[b2] - t[a2]
        if not (0 < h1 <= opts.max_half_period and abs(h2 - h1) <= 0.1 * h1 + 1.5 * (
                t[a1] - t[a1 - 1])):
            continue
        start = int(np.searchsorted(t, t[a3] + opts.guard, side='left'))
        stop = b3
        if start >= stop:
            continue
        used = slice(a1, stop)
        if np.any(bad[used]):
            bad_at = a1 + int(np.argmax(bad[used]))
            stop = bad_at   # the response up to the first unusable sample may still serve
            if stop - start < 8:
                continue
        dt = np.diff(t[start:stop])
        if dt.size and dt.max() > 1.5 * float(np.median(dt)):
            stop = start + int(np.argmax(dt > 1.5 * float(np.median(dt)))) + 1
        out.append(Doublet(record, before, amp, float(h1), float(t[a1]), float(t[a3]),
                           start, stop, float(np.mean(measured[start:stop]))))
    return tuple(out)


# ---- step 2: one free response -----------------------------------------------------------------


@dataclass(frozen=True)
class FreeResponseFit:
    """Fit of a free response, scipy.optimize style.

    Attributes:
        model: ``linear`` or ``landau``.
        x: Fitted parameters [σ, ω, c, A, B] (+ γ for ``landau``).
        sigma: Decay rate σ of small responses, 1/s (> 0: the fixed point is stable).
        omega: Damped frequency ω, rad/s.
        gamma: Landau coefficient γ, 1/(s rad²) (nan for ``linear``): the amplitude obeys
            ȧ = -σ a - γ a³.
        amplitude: Initial amplitude √(A² + B²), rad.
        offset: c, rad.
        sigma_se: Standard error of σ assuming white residuals, 1/s.
        omega_se: Standard error of ω assuming white residuals, rad/s.
        gamma_se: Standard error of γ (nan for ``linear``).
        cost: Half the sum of squared residuals, rad².
        rms: Residual root mean square, rad.
        n: Samples fitted.
        nfev: Function evaluations.
        status: ``least_squares`` status.
        success: The optimiser converged with finite errors.
        message: What happened.
        on_bound: σ, ω or γ ended on a bound (the errors then mean little).
    """

    model: str
    x: tuple[float, ...]
    sigma: float
    omega: float
    gamma: float
    amplitude: float
    offset: float
    sigma_se: float
    omega_se: float
    gamma_se: float
    cost: float
    rms: float
    n: int
    nfev: int
    status: int
    success: bool
    message: str
    on_bound: bool = False

    def predict(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted response at times t since the window start, rad."""
        return _response(np.asarray(t, float), np.asarray(self.x), self.model == 'landau')


def _envelope_factor(t: NDArray[np.float64], sigma: float,
                     gamma_a2: float) -> NDArray[np.float64]:
    """a(t)/a0 of ȧ = -σ a - γ a³: e^(-σt) / √(1 + γ a0² (1 - e^(-2σt))/σ)."""
    x = 2.0 * sigma * t
    growth = -np.expm1(-x) / sigma if abs(sigma) > 1e-12 else 2.0 * t
    factor: NDArray[np.float64] = \
        np.exp(-sigma * t) / np.sqrt(np.maximum(1.0 + gamma_a2 * growth, 1e-12))
    return factor


def _response(t: NDArray[np.float64], p: NDArray[np.float64],
              landau: bool) -> NDArray[np.float64]:
    sigma, omega, c, a, b = p[:5]
    if landau:
        env = _envelope_factor(t, sigma, p[5] * (a * a + b * b))
    else:
        env = np.exp(-sigma * t)
    response: NDArray[np.float64] = c + env * (a * np.cos(omega * t) + b * np.sin(omega * t))
    return response


def _linear_part(t: NDArray[np.float64], y: NDArray[np.float64], sigma: float,
                 omega: float) -> tuple[NDArray[np.float64], float]:
    """(c, A, B) for fixed σ, ω by linear least squares, and the residual sum of squares."""
    e = np.exp(-sigma * t)
    basis = np.column_stack([np.ones_like(t), e * np.cos(omega * t), e * np.sin(omega * t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    r = basis @ coef - y
    return coef, float(r @ r)


def _start_guess(t: NDArray[np.float64], y: NDArray[np.float64], opts: DwellOptions,
                 ) -> NDArray[np.float64]:
    """σ, ω, c, A, B from a coarse search (variable projection over a σ-ω grid)."""
    fs = 1.0 / float(np.median(np.diff(t)))
    n = max(4096, 4 * y.size)
    spectrum = np.abs(np.fft.rfft((y - y.mean()) * np.hanning(y.size), n))
    freq = 2.0 * np.pi * np.fft.rfftfreq(n, 1.0 / fs)
    lo, hi = opts.omega_bounds
    band = (freq >= lo) & (freq <= hi)
    if not np.any(band):
        raise InputError('fit_free_response: the record cannot resolve omega_bounds')
    peak = float(freq[band][np.argmax(spectrum[band])])
    step = 2.0 * np.pi * fs / n
    s_lo, s_hi = opts.sigma_bounds
    best: tuple[float, float, float, NDArray[np.float64]] | None = None
    for omega in np.clip(peak + step * np.arange(-6, 7), lo, hi):
        for sigma in np.clip((0.05, 0.15, 0.3, 0.6, 1.2, 2.5), max(s_lo, 0.0), s_hi):
            coef, rss = _linear_part(t, y, float(sigma), float(omega))
            if best is None or rss < best[0]:
                best = (rss, float(sigma), float(omega), coef)
    assert best is not None
    _, sigma, omega, coef = best
    return np.array([sigma, omega, coef[0], coef[1], coef[2]])


def fit_free_response(t: NDArray[np.float64], theta: NDArray[np.float64],
                      options: DwellOptions | None = None,
                      x0: Sequence[float] | None = None) -> FreeResponseFit:
    """Fit a decaying oscillation (one free response, or a mean of several).

    Args:
        t: Times since the start of the free response, s (uniform or not).
        theta: Pitch angle, rad.
        options: Model and bounds.
        x0: Start [σ, ω, c, A, B] (+ γ); None: a coarse σ-ω search.

    Returns:
        The fit. Its standard errors assume white residuals; for turbulence-driven (coloured)
        residuals use ``estimate_dwell``'s jackknife errors instead.

    Raises:
        InputError: Fewer than 8 samples or non-finite data.
    """
    opts = options or DwellOptions()
    t = np.asarray(t, float)
    y = np.asarray(theta, float)
    if t.size < 8 or t.size != y.size or not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise InputError('fit_free_response: need >= 8 finite samples of t and theta')
    landau = opts.model == 'landau'
    p0 = np.asarray(x0, float) if x0 is not None else _start_guess(t, y, opts)
    if landau and p0.size == 5:
        p0 = np.r_[p0, 0.0]
    p0 = p0[:6] if landau else p0[:5]
    s_lo, s_hi = opts.sigma_bounds
    w_lo, w_hi = opts.omega_bounds
    lower = [s_lo, w_lo, -np.inf, -np.inf, -np.inf]
    upper = [s_hi, w_hi, np.inf, np.inf, np.inf]
    if landau:
        a2 = max(float(p0[3] ** 2 + p0[4] ** 2), 1e-12)
        g_max = 50.0 * s_hi / a2   # γ a0² up to 50 σ_max: far beyond any physical response
        lower.append(-0.5 * s_hi / a2)
        upper.append(g_max)
    p0 = np.clip(p0, np.array(lower) + 1e-12, np.array(upper) - 1e-12)
    def residual(p: NDArray[np.float64]) -> NDArray[np.float64]:
        difference: NDArray[np.float64] = _response(t, p, landau) - y
        return difference

    sol = least_squares(residual, p0, bounds=(lower, upper), x_scale='jac', method='trf')
    resid = sol.fun
    dof = max(1, t.size - p0.size)
    s2 = float(resid @ resid) / dof
    errors = np.full(p0.size, np.nan)
    try:
        jacobian = np.asarray(sol.jac, dtype=float)
        cov = np.linalg.inv(jacobian.T @ jacobian) * s2
        errors = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        pass
    x = sol.x
    nonlinear = [0, 1] + ([5] if landau else [])
    span = np.array(upper) - np.array(lower)
    near = [abs(x[i] - lower[i]) < 1e-6 * span[i] or abs(upper[i] - x[i]) < 1e-6 * span[i]
            for i in nonlinear]
    ok = bool(sol.success) and bool(np.all(np.isfinite(errors[nonlinear])))
    message = sol.message if ok else f'{sol.message} (standard errors not finite)'
    if any(near):
        message += '; a parameter ended on its bound'
    return FreeResponseFit(
        model=opts.model, x=tuple(float(v) for v in x), sigma=float(x[0]), omega=float(x[1]),
        gamma=float(x[5]) if landau else math.nan,
        amplitude=float(math.hypot(x[3], x[4])), offset=float(x[2]),
        sigma_se=float(errors[0]), omega_se=float(errors[1]),
        gamma_se=float(errors[5]) if landau else math.nan,
        cost=float(sol.cost), rms=float(math.sqrt(2.0 * sol.cost / t.size)), n=int(t.size),
        nfev=int(sol.nfev), status=int(sol.status), success=ok, message=message,
        on_bound=any(near))


# ---- step 3: one dwell -------------------------------------------------------------------------


@dataclass(frozen=True)
class DwellEstimate:
    """Damping of the fixed point at one held level, from all its doublets.

    Attributes:
        level: Held (commanded) deflection, rad.
        delta_e: Mean measured deflection over the free responses, rad.
        sigma: Decay rate of small responses, fitted to the mean free response, 1/s. The
            turbulence-driven wander adds to it: with the response w = s + n (mean s, wander
            n of E|n|² = N), the Landau term γ|w|²w averages to about γ(|s|² + 2N)s, so the
            mean decays at σ + 2γN (the damping a turbulent tunnel shows, not the rig's own).
        sigma_se: Its delete-one-doublet jackknife standard error, 1/s.
        omega: Damped frequency, rad/s.
        omega_se: Its jackknife standard error, rad/s.
        n_doublets: Doublets averaged.
        window: Length of the free responses fitted, s.
        amplitude: Mean doublet amplitude (signed first excursion), rad.
        fit: Fit of the mean free response.
        mean_response: The mean free response fitted, rad (the figure draws it).
        sample_period: Of the mean response, s.
        noise_power: Mean squared amplitude N of the turbulence-driven wander about the mean
            response, rad² (2 var(q)/ω², the narrow-band part the damping acts on).
        doublets: The doublets used.
    """

    level: float
    delta_e: float
    sigma: float
    sigma_se: float
    omega: float
    omega_se: float
    n_doublets: int
    window: float
    amplitude: float
    fit: FreeResponseFit
    mean_response: tuple[float, ...] = field(repr=False)
    sample_period: float
    noise_power: float
    doublets: tuple[Doublet, ...] = field(repr=False)


class _Stack:
    """Free responses of one level on a common time base, with sums for the jackknife."""

    def __init__(self, theta: NDArray[np.float64], q: NDArray[np.float64]) -> None:
        self.n = theta.shape[0]
        self.theta = theta
        self.q = q
        self.sum_theta = theta.sum(axis=0)
        self.sum_q = q.sum(axis=0)
        self.sum_q2 = (q * q).sum(axis=0)

    def mean_theta(self, length: int, drop: int | None = None) -> NDArray[np.float64]:
        total = self.sum_theta[:length] - (self.theta[drop, :length] if drop is not None else 0)
        mean: NDArray[np.float64] = total / (self.n - (drop is not None))
        return mean

    def noise_power(self, length: int, omega: float) -> float:
        """2 var(q)/ω² about the mean, averaged over the window (unbiased in the count)."""
        s1, s2 = self.sum_q[:length], self.sum_q2[:length]
        var = (s2 - s1 * s1 / self.n) / (self.n - 1)
        return float(2.0 * np.mean(var) / omega ** 2)


def estimate_dwell(doublets: Sequence[Doublet], records: Sequence[SweepColumns],
                   options: DwellOptions | None = None) -> DwellEstimate:
    """σ and ω at one level from the mean of its free responses, jackknife errors.

    Args:
        doublets: Doublets of one level (``find_doublets``), from any of the records.
        records: The records they index.
        options: Settings.

    Returns:
        The estimate.

    Raises:
        AnalysisError: Fewer than ``min_doublets`` free responses of ``min_window``.
    """
    opts = options or DwellOptions()
    level = float(np.mean([d.level for d in doublets])) if doublets else math.nan
    periods = []
    for d in doublets:
        t = np.asarray(records[d.record].stamp, float)[d.start:d.stop]
        periods.append(float(np.median(np.diff(t))) if t.size > 2 else math.nan)
    dt = float(np.nanmedian(periods)) if np.any(np.isfinite(periods)) else math.nan
    usable = [i for i, d in enumerate(doublets)
              if math.isfinite(dt) and (d.stop - d.start) * dt >= opts.min_window - 1e-9
              and abs(periods[i] - dt) < 0.01 * dt]
    if len(usable) < opts.min_doublets:
        raise AnalysisError(f'dwell at {level / _DEG:.3f} deg: {len(usable)} usable free '
                            f'responses of >= {opts.min_window:g} s, need {opts.min_doublets}')
    used = tuple(doublets[i] for i in usable)
    cap = min(min(d.stop - d.start for d in used), int(round(opts.max_window / dt)))

    def column(d: Doublet, name: str) -> NDArray[np.float64]:
        return np.asarray(getattr(records[d.record], name), float)[d.start:d.start + cap]

    stack = _Stack(np.array([column(d, 'theta') for d in used]),
                   np.array([column(d, 'q') for d in used]))
    n = stack.n

    def window_samples(sigma: float) -> int:
        w = opts.window if opts.window is not None else opts.window_decays / max(sigma, 1e-3)
        return int(np.clip(round(w / dt), round(opts.min_window / dt), cap))

    length = window_samples(1.0)
    fit: FreeResponseFit | None = None
    for _ in range(4 if opts.window is None else 1):
        tau = np.arange(length, dtype=np.float64) * dt
        fit = fit_free_response(tau, stack.mean_theta(length), opts)
        new = window_samples(fit.sigma)
        if new == length:
            break
        length = new
    assert fit is not None
    tau = np.arange(length, dtype=np.float64) * dt
    noise = stack.noise_power(length, fit.omega)
    replicas = []
    for k in range(n):
        rep = fit_free_response(tau, stack.mean_theta(length, k), opts, x0=fit.x)
        replicas.append(rep.x[:2])
    r = np.array(replicas)
    jk = np.sqrt((n - 1) / n * np.sum((r - r.mean(axis=0)) ** 2, axis=0))
    return DwellEstimate(
        level=level, delta_e=float(np.mean([d.delta_e for d in used])),
        sigma=fit.sigma, sigma_se=float(jk[0]), omega=fit.omega, omega_se=float(jk[1]),
        n_doublets=n, window=length * dt,
        amplitude=float(np.mean([d.amplitude for d in used])), fit=fit,
        mean_response=tuple(float(v) for v in stack.mean_theta(length)), sample_period=dt,
        noise_power=noise, doublets=used)


# ---- step 4: the onset -------------------------------------------------------------------------


@dataclass(frozen=True)
class HopfLocation:
    """Zero of the extrapolated damping σ(δe): the onset where the fixed point loses stability.

    Attributes:
        delta_e: The onset, rad (nan if not found).
        delta_e_se: Delta-method standard error, rad.
        interval: Fieller interval at ``confidence``, rad (±inf where unbounded).
        confidence: Its level.
        model: ``linear`` or ``quadratic``.
        coefficients: σ(δe) = Σ c_k (δe - centre)^k, ascending powers, 1/s per rad^k.
        covariance: Of the coefficients.
        centre: Reference δe of the polynomial, rad.
        slope: dσ/dδe at the onset, 1/s per rad.
        side: +1 if the fixed point is stable above the onset (σ rises with δe), -1 below.
        chi2: Weighted residual sum of squares.
        dof: Residual degrees of freedom.
        aicc: Of each model tried.
        levels: δe of the dwells used, rad.
        success: An onset was found on the falling side of the fit.
        message: What happened.
    """

    delta_e: float
    delta_e_se: float
    interval: tuple[float, float]
    confidence: float
    model: str
    coefficients: tuple[float, ...]
    covariance: tuple[tuple[float, ...], ...]
    centre: float
    slope: float
    side: int
    chi2: float
    dof: int
    aicc: dict[str, float]
    levels: tuple[float, ...]
    success: bool
    message: str

    def sigma(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fitted σ(δe), 1/s."""
        u = np.asarray(delta_e, float) - self.centre
        sigma: NDArray[np.float64] = np.polynomial.polynomial.polyval(
            u, np.asarray(self.coefficients))
        return sigma

    def sigma_se(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """Standard error of the fitted σ(δe), 1/s."""
        u = np.asarray(delta_e, float) - self.centre
        basis = np.stack([u ** k for k in range(len(self.coefficients))], axis=-1)
        cov = np.asarray(self.covariance)
        variance = np.einsum('...i,ij,...j->...', basis, cov, basis)
        se: NDArray[np.float64] = np.sqrt(np.maximum(variance, 0.0))
        return se


def _wls(u: NDArray[np.float64], y: NDArray[np.float64], w: NDArray[np.float64],
         degree: int) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    basis = np.stack([u ** k for k in range(degree + 1)], axis=1)
    a = basis * np.sqrt(w)[:, None]
    cov = np.linalg.inv(a.T @ a).astype(np.float64, copy=False)
    beta = cov @ (a.T @ (y * np.sqrt(w)))
    r = (basis @ beta - y) * np.sqrt(w)
    return beta, cov, float(r @ r)


def _aicc(chi2: float, n: int, k: int) -> float:
    return chi2 + 2 * k + (2 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else math.inf)


def locate_hopf(delta_e: Sequence[float], sigma: Sequence[float], sigma_se: Sequence[float],
                model: HopfModel = 'auto', confidence: float = 0.95) -> HopfLocation:
    """Zero of σ(δe) by weighted least squares, with its standard error and Fieller interval.

    The errors of σ are taken as known (weights 1/se²), so the interval uses the normal
    quantile. The zero is the root nearest the data on the side where σ falls: the direction
    in which the fixed point loses its damping.

    Args:
        delta_e: Dwell levels (measured δe), rad.
        sigma: Decay rates, 1/s.
        sigma_se: Their standard errors, 1/s (finite, > 0).
        model: ``linear``, ``quadratic`` (needs 3 levels) or ``auto``: the lower AICc.
        confidence: Interval level.

    Returns:
        The location (``success`` False with the reason if there is no zero).

    Raises:
        InputError: Fewer than 2 levels, or errors that are not finite and positive.
    """
    x = np.asarray(delta_e, float)
    y = np.asarray(sigma, float)
    se = np.asarray(sigma_se, float)
    if x.size < 2 or x.size != y.size or x.size != se.size:
        raise InputError('locate_hopf: need >= 2 levels with one sigma and one error each')
    if not (np.all(np.isfinite(se)) and np.all(se > 0) and np.all(np.isfinite(y))):
        raise InputError('locate_hopf: sigma must be finite and its errors finite and > 0')
    centre = float(np.mean(x))
    u = x - centre
    w = 1.0 / se ** 2
    degrees = {'linear': 1, 'quadratic': 2}
    tried = ['linear', 'quadratic'] if model == 'auto' else [model]
    fits = {}
    for name in tried:
        k = degrees[name] + 1
        if x.size < k:
            continue
        beta, cov, chi2 = _wls(u, y, w, degrees[name])
        fits[name] = (beta, cov, chi2, _aicc(chi2, x.size, k))
    if not fits:
        raise InputError(f'locate_hopf: a {model} fit needs {degrees.get(model, 1) + 1} levels')
    chosen = min(fits, key=lambda m: (fits[m][3], degrees[m]))
    beta, cov, chi2, _ = fits[chosen]
    aicc = {m: float(f[3]) for m, f in fits.items()}
    poly = np.polynomial.Polynomial(beta)
    # The falling side: where the fit at the data's edge slopes toward zero.
    slope_lo, slope_hi = poly.deriv()(u.min()), poly.deriv()(u.max())
    y_lo, y_hi = poly(u.min()), poly(u.max())
    side = 1 if y_lo < y_hi else -1
    edge, edge_slope = (u.min(), slope_lo) if side == 1 else (u.max(), slope_hi)
    roots = poly.roots()
    real = roots[np.abs(roots.imag) < 1e-9 * max(1.0, float(np.max(np.abs(roots))))].real
    candidates = sorted(real, key=lambda r: abs(r - edge))
    z = float(ndtri(0.5 + 0.5 * confidence))
    located = partial(HopfLocation, confidence=confidence, model=chosen,
                      coefficients=tuple(map(float, beta)),
                      covariance=tuple(tuple(map(float, row)) for row in cov), centre=centre,
                      side=side, chi2=chi2, dof=int(x.size - beta.size), aicc=aicc,
                      levels=tuple(map(float, x)))
    if not candidates or side * edge_slope <= 0:
        return located(math.nan, math.nan, (-math.inf, math.inf), slope=math.nan,
                       success=False, message='the fitted damping does not fall towards '
                       'zero at the edge of the levels')
    root = float(candidates[0])
    slope = float(poly.deriv()(root))
    grad = -np.array([root ** k for k in range(beta.size)]) / slope
    se_root = float(math.sqrt(max(float(grad @ cov @ grad), 0.0)))
    interval = _fieller(beta, cov, root, z)
    return located(root + centre, se_root, (interval[0] + centre, interval[1] + centre),
                   slope=slope, success=True, message=f'{chosen} fit of {x.size} levels')


def _fieller(beta: NDArray[np.float64], cov: NDArray[np.float64], root: float,
             z: float) -> tuple[float, float]:
    """The interval around root where σ̂(u)² <= z² var σ̂(u) (a polynomial inequality)."""
    k = beta.size
    p = np.polynomial.Polynomial(beta)
    var = np.polynomial.Polynomial([0.0])
    for i in range(k):
        for j in range(k):
            var = var + np.polynomial.Polynomial([0.0] * (i + j) + [cov[i, j]])
    h = p * p - z * z * var
    roots = h.roots()
    real = np.sort(roots[np.abs(roots.imag) < 1e-9 * max(1.0, float(np.max(np.abs(roots))))].real)
    below = real[real < root]
    above = real[real > root]
    return (float(below.max()) if below.size else -math.inf,
            float(above.min()) if above.size else math.inf)


# ---- step 5: records in, onsets out ------------------------------------------------------------


@dataclass(frozen=True)
class DwellAnalysis:
    """Result of a damping-dwell analysis.

    Attributes:
        dwells: Per-level estimates, by ascending δe.
        onsets: One location per group of adjacent levels.
        groups: Indices into ``dwells`` of each onset's levels.
        skipped: Levels that contribute to no onset and why (too few usable responses, or
            alone in their group).
        options: Settings used.
        n_doublets: Doublets found in all records.
        sources: Names of the records analysed.
    """

    dwells: tuple[DwellEstimate, ...]
    onsets: tuple[HopfLocation, ...]
    groups: tuple[tuple[int, ...], ...]
    skipped: tuple[tuple[float, str], ...]
    options: DwellOptions
    n_doublets: int
    sources: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The JSON document: angles in degrees, rates in 1/s, frequencies in rad/s."""
        def deg(v: float) -> float | None:
            return round(math.degrees(v), 5) if math.isfinite(v) else None

        def num(v: float, digits: int = 5) -> float | None:
            return round(v, digits) if math.isfinite(v) else None

        return {
            'dwells': [{'delta_e_deg': deg(d.delta_e), 'level_deg': deg(d.level),
                        'sigma': num(d.sigma), 'sigma_se': num(d.sigma_se),
                        'omega': num(d.omega), 'omega_se': num(d.omega_se),
                        'doublets': d.n_doublets, 'window_s': num(d.window, 3),
                        'doublet_amplitude_deg': deg(d.amplitude),
                        'initial_amplitude_deg': deg(d.fit.amplitude),
                        'noise_amplitude_deg': deg(math.sqrt(d.noise_power)),
                        **({'gamma_per_s_deg2': num(d.fit.gamma * _DEG ** 2)}
                           if d.fit.model == 'landau' else {})}
                       for d in self.dwells],
            'onsets': [{'delta_e_deg': deg(h.delta_e), 'standard_error_deg': deg(h.delta_e_se),
                        'interval_deg': [deg(h.interval[0]), deg(h.interval[1])],
                        'confidence': h.confidence, 'model': h.model,
                        'stable_side': 'above' if h.side > 0 else 'below',
                        'slope_per_s_deg': num(h.slope * _DEG),
                        'chi2': num(h.chi2, 3), 'dof': h.dof,
                        'levels_deg': [deg(v) for v in h.levels],
                        'success': h.success, 'message': h.message}
                       for h in self.onsets],
            'skipped': [{'level_deg': deg(v), 'reason': why} for v, why in self.skipped],
            'options': {'model': self.options.model, 'hopf_model': self.options.hopf_model,
                        'guard_s': self.options.guard, 'window_s': self.options.window,
                        'window_decays': self.options.window_decays,
                        'max_gap_deg': deg(self.options.max_gap)},
            'doublets_found': self.n_doublets,
            'sources': list(self.sources),
        }


def _by_level(doublets: Sequence[Doublet], tol: float) -> list[list[Doublet]]:
    """Doublets grouped by held level (levels within tol are one)."""
    groups: list[list[Doublet]] = []
    for d in sorted(doublets, key=lambda d: d.level):
        if groups and abs(d.level - groups[-1][0].level) <= tol:
            groups[-1].append(d)
        else:
            groups.append([d])
    return groups


def group_onsets(delta_e: Sequence[float], max_gap: float) -> tuple[tuple[int, ...], ...]:
    """Indices of ascending levels, split where adjacent levels are more than max_gap apart."""
    order = np.argsort(np.asarray(delta_e, float))
    groups: list[list[int]] = []
    for i in order:
        if groups and delta_e[i] - delta_e[groups[-1][-1]] > max_gap:
            groups.append([int(i)])
        elif groups:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    return tuple(tuple(g) for g in groups)


def analyze_dwells(records: SweepColumns | Sequence[SweepColumns],
                   options: DwellOptions | None = None, *,
                   sources: Sequence[str] = ()) -> DwellAnalysis:
    """Dwell damping and Hopf onsets of one or more records of dwell plans.

    Args:
        records: RigSample columns; doublets at the same level in several records are pooled.
        options: Settings.
        sources: Record names for the result.

    Returns:
        The analysis.

    Raises:
        AnalysisError: No doublets, or no level with enough usable free responses.
    """
    opts = options or DwellOptions()
    recs = sweep_records(records)
    found: list[Doublet] = []
    for i, cols in enumerate(recs):
        found += find_doublets(cols, opts, record=i)
    if not found:
        raise AnalysisError('no doublets found in the records (the command shows none)')
    dwells: list[DwellEstimate] = []
    skipped: list[tuple[float, str]] = []
    for group in _by_level(found, opts.level_tol):
        try:
            dwells.append(estimate_dwell(group, recs, opts))
        except AnalysisError as error:
            skipped.append((group[0].level, str(error)))
    if not dwells:
        raise AnalysisError('no level has enough usable free responses: '
                            + '; '.join(why for _, why in skipped))
    dwells.sort(key=lambda d: d.delta_e)
    groups = group_onsets([d.delta_e for d in dwells], opts.max_gap)
    onsets = []
    kept = []
    for g in groups:
        if len(g) < 2:
            skipped.append((dwells[g[0]].level, 'a single level in its group: no extrapolation'))
            continue
        sel = [dwells[i] for i in g]
        onsets.append(locate_hopf([d.delta_e for d in sel], [d.sigma for d in sel],
                                  [d.sigma_se for d in sel], opts.hopf_model, opts.confidence))
        kept.append(g)
    return DwellAnalysis(tuple(dwells), tuple(onsets), tuple(kept), tuple(skipped), opts,
                         len(found), tuple(sources))
