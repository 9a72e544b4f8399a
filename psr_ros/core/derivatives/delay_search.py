"""`identify`: the two-tier output-error identification of one record (inner fits at fixed
delays, the outer search over the delay), the result's error bars, fit quality and
experimental loads; and `model_from_config`, the model it fits.

The procedure is the two-tier optimisation of Gatto 2009, "Application of a pendulum support
test rig for aircraft stability derivative estimation" (Sec. III.D): an inner bounded
nonlinear least-squares fit of the derivatives of Eq. 14 to the measured pitch θ and heave γ
at a fixed transport delay, driven by the *measured* tailplane angle, and an outer search over
the delay (0.01-0.4 s) for the smallest cost. The inner fit uses
``scipy.optimize.least_squares(method='trf')`` with the paper's tolerances (1e-6 relative
cost change, 1000 function evaluations).

The delay grid is coarse (``delay_step``), fitted with a coarser integration and a looser
tolerance, each fit warm-started from its neighbour; only the bracket around the best grid
point is refined (bounded Brent) with the full-accuracy fit.

Error bars follow the output-error Cramér-Rao bound of Klein & Morelli (SIDPAC's ``oe``):
``Cov = M⁻¹``, ``M = Σ_j S_jᵀ S_j / σ̂_j²`` with the per-output noise variance σ̂_j² estimated
from the residuals, i.e. ``s² (JᵀJ)⁻¹`` for equally weighted outputs, computed from the SVD of
the scaled Jacobian rather than by forming and inverting JᵀJ. The delay's standard error comes
from the curvature of the profile cost: for whitened residuals the profile cost is a negative
log-likelihood, so ``σ_τ² = s² / J''(τ)``.

Units: SI, angles in rad, derivatives per rad; times in s.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.derivatives.output_error import Problem
from psr_ros.core.derivatives.psr2dof import (
    Psr2DofError,
    Psr2DofModel,
)
from psr_ros.core.derivatives.records import IdentificationError, RigRecord
from psr_ros.core.derivatives.results import (
    PARAMETER_NAMES,
    ExperimentalLoads,
    FitQuality,
    IdentificationOptions,
    IdentificationResult,
    InnerFit,
    ParameterEstimate,
    Progress,
    ProgressCallback,
    WhitenessTest,
)
from psr_ros.errors import AnalysisError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.rig.config import RigConfig

__all__ = ['experimental_loads', 'identify', 'model_from_config', 'whiteness']

Z95 = 1.959963984540054
"""Two-sided 95 % normal quantile (N is in the tens of thousands, so t ≈ normal)."""


class _Identifier:
    """State shared by the fits of one identification (warm starts, cached fits)."""

    def __init__(self, record: RigRecord, model: Psr2DofModel,
                 options: IdentificationOptions, progress: ProgressCallback | None) -> None:
        self.options = options
        self.model = model
        self.progress = progress
        self.free = tuple(n for n in PARAMETER_NAMES if n not in options.fix)
        self.fixed = {n: float(v) for n, v in options.fix.items()}
        self.lower = np.array([options.bounds_of(n)[0] for n in self.free])
        self.upper = np.array([options.bounds_of(n)[1] for n in self.free])
        # Both resolutions must see the same samples, so the record is cut to a whole number
        # of (coarse and fine) RK4 steps; at most a few samples at the end are dropped.
        step = math.lcm(int(options.stride), int(options.coarse_stride))
        n_use = 1 + ((record.n - 1) // step) * step
        if n_use < 4 * step + 1:
            raise IdentificationError(
                f'{record.source or "record"}: {record.n} samples are too few for a fit '
                f'(need several seconds of data)')
        self.record = record if n_use == record.n else replace(
            record, t=record.t[:n_use], theta=record.theta[:n_use],
            gamma=record.gamma[:n_use], delta_e=record.delta_e[:n_use],
            q=None if record.q is None else record.q[:n_use],
            gamma_dot=None if record.gamma_dot is None else record.gamma_dot[:n_use])
        start = np.array([model.aero[n] for n in self.free], dtype=float)
        # A start on or outside a bound would stall TRF; nudge it just inside.
        span = self.upper - self.lower
        self.start: NDArray[np.float64] = np.clip(start, self.lower + 1e-6 * span,
                                                  self.upper - 1e-6 * span)
        self.fits: list[InnerFit] = []
        self._solutions: dict[tuple[str, float], tuple[NDArray[np.float64], InnerFit]] = {}

    def nearest_start(self, delay: float) -> NDArray[np.float64]:
        """Warm start: the solution at the nearest delay already fitted (fine preferred)."""
        if not self._solutions:
            return self.start
        best = min(self._solutions.items(),
                   key=lambda kv: (abs(kv[0][1] - delay), kv[0][0] != 'fine'))
        return best[1][0]

    def fit(self, delay: float, level: str,
            start: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], InnerFit]:
        """Inner fit at a fixed delay ('coarse' grid or 'fine' accuracy), cached by delay."""
        from scipy.optimize import least_squares

        key = (level, round(float(delay), 12))
        if key in self._solutions:
            return self._solutions[key]
        o = self.options
        coarse = level == 'coarse'
        stride = o.coarse_stride if coarse else o.stride
        decimate = o.coarse_decimate if coarse else o.decimate
        prob = Problem(self.model, self.record, self.free, self.fixed, delay, stride,
                        decimate, o)
        x0 = self.nearest_start(delay) if start is None else start
        r0 = prob.residuals(x0)
        if not np.all(np.isfinite(r0)):
            x0 = self.start
            if not np.all(np.isfinite(prob.residuals(x0))):
                raise AnalysisError(
                    f'the model diverges or cannot trim with the starting derivatives at '
                    f'delay {delay:.4f} s: check the rig configuration aero values')
        res = least_squares(prob.residuals, x0, jac=prob.jacobian, bounds=(self.lower, self.upper),
                            method='trf', ftol=o.coarse_ftol if coarse else o.ftol,
                            xtol=1e-10, gtol=1e-10,
                            max_nfev=o.coarse_max_nfev if coarse else o.max_nfev, x_scale='jac')
        cost = float(res.cost)
        if coarse:
            # Score the grid point on the accurate scale (all samples, fine integration), so
            # that coarse and refined points of the delay profile are comparable.
            fine = Problem(self.model, self.record, self.free, self.fixed, delay, o.stride,
                            o.decimate, o)
            r = fine.residuals(res.x)
            cost = 0.5 * float(r @ r) * o.decimate if np.all(np.isfinite(r)) else math.inf
        else:
            cost *= float(decimate)
        at_bound = tuple(n for n, a in zip(self.free, res.active_mask) if a != 0)
        inner = InnerFit(delay=float(delay), values=dict(zip(self.free, map(float, res.x))),
                         cost=cost, nfev=prob.nfev, njev=prob.njev,
                         level=level, success=bool(res.success), message=str(res.message),
                         at_bound=at_bound)
        self.fits.append(inner)
        self._solutions[key] = (res.x.copy(), inner)
        return res.x.copy(), inner

    def report(self, stage: str, done: int, total: int, inner: InnerFit) -> None:
        if self.progress is not None:
            self.progress(Progress(stage=stage, done=done, total=total, delay=inner.delay,
                                   cost=inner.cost,
                                   message=f'{stage} {done}/{total}: delay '
                                           f'{inner.delay * 1e3:.2f} ms, cost {inner.cost:.6g}'))

    def grid(self) -> NDArray[np.float64]:
        o = self.options
        if o.delay_max - o.delay_min < 1e-12:
            return np.array([o.delay_min])
        count = max(2, int(math.ceil((o.delay_max - o.delay_min) / o.delay_step - 1e-9)) + 1)
        return np.linspace(o.delay_min, o.delay_max, count)

    def search(self) -> tuple[float, NDArray[np.float64], InnerFit, float]:
        """Both tiers; returns (delay, x, final fit, delay std error)."""
        from scipy.optimize import minimize_scalar

        o = self.options
        grid = self.grid()
        if grid.size == 1:
            x, inner = self.fit(float(grid[0]), 'fine', self.start)
            self.report('refine', 1, 1, inner)
            return float(grid[0]), x, inner, math.nan
        # Tier 2, coarse: sweep outwards from the configured delay so that each fit starts
        # from its neighbour's solution (the derivatives change slowly with the delay).
        first = int(np.argmin(np.abs(grid - self.model.constants.delay)))
        order = [first, *range(first + 1, grid.size), *range(first - 1, -1, -1)]
        costs = np.empty(grid.size)
        for done, i in enumerate(order, 1):
            start = self.start if done == 1 else None
            _, inner = self.fit(float(grid[i]), 'coarse', start)
            costs[i] = inner.cost if inner.success or math.isfinite(inner.cost) else math.inf
            self.report('grid', done, grid.size, inner)
        best = int(np.argmin(costs))
        lo = float(grid[max(best - 1, 0)])
        hi = float(grid[min(best + 1, grid.size - 1)])
        # Tier 2, refinement: bounded Brent on the accurate profile inside the bracket.
        count = [0]

        def profile(d: float) -> float:
            _, inner = self.fit(float(d), 'fine')
            count[0] += 1
            self.report('refine', count[0], 12, inner)
            return inner.cost

        opt = minimize_scalar(profile, bounds=(lo, hi), method='bounded',
                              options={'xatol': o.delay_tol})
        delay = float(opt.x)
        x, inner = self.fit(delay, 'fine')
        return delay, x, inner, self.curvature_std(delay, inner, x)

    def curvature_std(self, delay: float, inner: InnerFit, x: NDArray[np.float64]) -> float:
        """σ_τ from the profile's second difference about the optimum (s² / J'')."""
        o = self.options
        prob = Problem(self.model, self.record, self.free, self.fixed, delay, o.stride,
                        o.decimate, o)
        r = prob.residuals(x)
        dof = max(r.size - len(self.free) - 1, 1)
        s2 = float(r @ r) / dof
        # Step from the linearised (CRB) prediction of σ_τ, so that the cost rise is a few s²
        # (well above the inner fits' 1e-6 tolerance, small enough to stay quadratic).
        eps = 1e-4  # s: the response is smooth in the delay (see Psr2DofModel.simulate)
        r_p = Problem(self.model, self.record, self.free, self.fixed, delay + eps, o.stride,
                       o.decimate, o).residuals(x)
        r_m = Problem(self.model, self.record, self.free, self.fixed, max(delay - eps, 0.0),
                       o.stride, o.decimate, o).residuals(x)
        jt = (r_p - r_m) / (delay + eps - max(delay - eps, 0.0))
        jp = prob.jacobian(x)
        # Profile information = Schur complement of the joint information matrix.
        q, _ = np.linalg.qr(jp)
        jt_perp = jt - q @ (q.T @ jt)
        info = float(jt_perp @ jt_perp) / s2 if s2 > 0 else math.inf
        sigma_lin = 1.0 / math.sqrt(info) if info > 0 else o.delay_step
        h = min(max(3.0 * sigma_lin, 2e-4), 0.5 * o.delay_step)
        lo_d = max(delay - h, 0.0)
        hi_d = delay + h
        _, f_m = self.fit(lo_d, 'fine')
        self.report('curvature', 1, 2, f_m)
        _, f_p = self.fit(hi_d, 'fine')
        self.report('curvature', 2, 2, f_p)
        hm, hp = delay - lo_d, hi_d - delay
        curv = 2.0 * ((f_p.cost - inner.cost) / hp + (f_m.cost - inner.cost) / hm) / (hp + hm)
        if not (curv > 0.0 and math.isfinite(curv)):
            return math.nan
        # cost = ½ Σ r²: J'' of ½ Σ r² relates to σ_τ² = s² / J''.
        return math.sqrt(s2 / curv)


def identify(record: RigRecord, model: Psr2DofModel,
             options: IdentificationOptions | None = None, *,
             progress: ProgressCallback | None = None) -> IdentificationResult:
    """Identify the aerodynamic derivatives and the transport delay from one record.

    Args:
        record: The measured record (θ, γ, η on a uniform grid; it should start at rest at the
            trim of its first tailplane sample unless ``options.initial == 'measured'``).
        model: The rig model; its aero values are the starting guess and the values of
            the fixed parameters not given in ``options.fix``.
        options: Settings (defaults: the paper's delay range and tolerances).
        progress: Called after every inner fit.

    Returns:
        The result. A final fit that did not converge is returned with ``success=False``.

    Raises:
        IdentificationError: If the options or the record are unusable.
        AnalysisError: If the model cannot be simulated from the starting derivatives.
    """
    started = time.perf_counter()
    opts = (options or IdentificationOptions()).validated()
    if record.n < 100:
        raise IdentificationError(f'{record.source or "record"}: {record.n} samples are too '
                                  f'few; a fit needs seconds of data')
    check_delay_range(opts, record)
    try:
        ident = _Identifier(record, model, opts, progress)
        delay, x, inner, delay_se = ident.search()
    except Psr2DofError as err:
        raise IdentificationError(str(err)) from err
    return _finish(ident, delay, x, inner, delay_se, started)


def check_delay_range(options: IdentificationOptions, record: RigRecord) -> None:
    """Refuse a delay range the record cannot support (before anything is allocated for it).

    Raises:
        IdentificationError: If delay_max is not below half the record, naming both.
    """
    duration = float(record.t[-1] - record.t[0])
    if options.delay_max >= 0.5 * duration:
        raise IdentificationError(
            f'delay_max {options.delay_max:g} s is not below half the record '
            f'({duration:.3g} s long): the delayed input would leave too little of it to fit. '
            f'Give delay_max < {0.5 * duration:.3g} s (the paper scans 0.01-0.4 s)')


def _finish(ident: _Identifier, delay: float, x: NDArray[np.float64], inner: InnerFit,
            delay_se: float, started: float) -> IdentificationResult:
    """Error bars, fit quality and the fitted response at the optimum."""
    o = ident.options
    rec = ident.record
    prob = Problem(ident.model, rec, ident.free, ident.fixed, delay, o.stride, o.decimate, o)
    r = prob.residuals(x)
    jac = prob.jacobian(x)
    m = prob.idx.size
    p = len(ident.free)
    wt, wg = prob.weights
    e_theta = r[:m] / wt
    e_gamma = r[m:] / wg
    dof_scale = 2 * m / max(2 * m - p - 1, 1)
    sig_t = math.sqrt(float(e_theta @ e_theta) / m * dof_scale)
    sig_g = math.sqrt(float(e_gamma @ e_gamma) / m * dof_scale)
    cov = _crb_covariance(jac, m, (1.0 / (sig_t * wt), 1.0 / (sig_g * wg)))
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = 0.0
    np.fill_diagonal(corr, 1.0)

    values = dict(ident.fixed)
    values.update(zip(ident.free, map(float, x)))
    estimates = []
    for name in PARAMETER_NAMES:
        lo, hi = o.bounds_of(name)
        if name in ident.fixed:
            v = ident.fixed[name]
            estimates.append(ParameterEstimate(name, v, 0.0, (v, v), False, True, (lo, hi)))
            continue
        j = ident.free.index(name)
        v = float(x[j])
        s = float(se[j])
        tol = 1e-6 * (hi - lo)
        on_bound = name in inner.at_bound or v - lo <= tol or hi - v <= tol
        estimates.append(ParameterEstimate(name, v, s, (v - Z95 * s, v + Z95 * s), on_bound,
                                           False, (lo, hi)))

    model = ident.model.with_aero(values)
    sim = model.simulate(rec.t, rec.delta_e, x0=prob.x0_state(model), delay=delay,
                         stride=o.stride)
    fit = FitQuality(
        r2_theta=_r2(rec.theta[prob.idx], e_theta), r2_gamma=_r2(rec.gamma[prob.idx], e_gamma),
        rms_theta=float(np.sqrt(np.mean(e_theta**2))),
        rms_gamma=float(np.sqrt(np.mean(e_gamma**2))),
        whiteness_theta=whiteness(e_theta), whiteness_gamma=whiteness(e_gamma))
    profile: dict[float, float] = {}
    for f in ident.fits:
        if f.level == 'coarse':
            profile.setdefault(round(f.delay, 12), f.cost)
    for f in ident.fits:
        if f.level == 'fine':
            profile[round(f.delay, 12)] = f.cost
    delay_at_bound = (o.delay_max > o.delay_min
                      and min(delay - o.delay_min, o.delay_max - delay) <= 2 * o.delay_tol)
    notes = []
    if not inner.success:
        notes.append(f'final fit did not converge: {inner.message}')
    bound_names = [e.name for e in estimates if e.at_bound]
    if bound_names:
        notes.append(f'on a bound: {", ".join(bound_names)}')
    if delay_at_bound:
        notes.append('delay on the edge of the search range: widen it')
    notes.extend(rec.notes)
    return IdentificationResult(
        parameters=tuple(estimates), delay=delay, delay_std_error=delay_se,
        delay_at_bound=delay_at_bound, cost=float(0.5 * r @ r) * o.decimate,
        n_samples=int(m), covariance=cov, correlation=corr, free_names=ident.free, fit=fit,
        delay_profile=tuple(sorted(profile.items())), fits=tuple(ident.fits), record=rec,
        simulation=sim, experimental=experimental_loads(rec, ident.model),
        noise_estimate=(sig_t, sig_g), options=o, elapsed=time.perf_counter() - started,
        success=inner.success, message='; '.join(notes) or 'converged')


def _crb_covariance(jac: NDArray[np.float64], m: int,
                    scale: tuple[float, float]) -> NDArray[np.float64]:
    """(J̃ᵀJ̃)⁻¹ from the SVD of the noise-scaled Jacobian J̃ (never forming JᵀJ).

    Args:
        jac: Weighted residual Jacobian, θ rows first (m each).
        m: Rows per output.
        scale: Per-output factors turning weighted residuals into unit-variance ones.
    """
    jt = np.vstack([jac[:m] * scale[0], jac[m:] * scale[1]])
    _, sv, vt = np.linalg.svd(jt, full_matrices=False)
    with np.errstate(divide='ignore'):
        inv = np.where(sv > sv[0] * 1e-13, 1.0 / sv**2, np.inf)
    cov: NDArray[np.float64] = (vt.T * inv) @ vt
    if np.any(np.isinf(inv)):
        # Unidentifiable directions: give the parameters that load on them infinite errors.
        bad = np.any(np.abs(vt[np.isinf(inv)]) > 1e-8, axis=0)
        cov = (vt.T[:, ~np.isinf(inv)] * inv[~np.isinf(inv)]) @ vt[~np.isinf(inv)]
        cov[bad, :] = np.inf
        cov[:, bad] = np.inf
    return cov


def _r2(y: NDArray[np.float64], e: NDArray[np.float64]) -> float:
    ss_tot = float(np.sum((y - np.mean(y)) ** 2))
    return 1.0 - float(e @ e) / ss_tot if ss_tot > 0 else math.nan


def whiteness(e: NDArray[np.float64], lags: int = 100) -> WhitenessTest:
    """Autocorrelation (Ljung-Box) test of a residual sequence.

    Args:
        e: Residuals.
        lags: Lags tested (samples; 100 = 0.1 s at 1 kHz).

    Returns:
        The test.
    """
    from scipy.stats import chi2

    n = e.size
    lags = int(min(lags, max(n // 4, 1)))
    x = e - np.mean(e)
    size = 1 << int(math.ceil(math.log2(2 * n)))
    spec = np.fft.rfft(x, size)
    acf = np.fft.irfft(spec * np.conj(spec), size)[: lags + 1]
    if acf[0] <= 0.0:
        return WhitenessTest(lags, math.nan, math.nan, math.nan, math.nan, False)
    rho = acf[1:] / acf[0]
    bound = Z95 / math.sqrt(n)
    q = float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    p = float(chi2.sf(q, lags))
    return WhitenessTest(lags=lags, bound=bound,
                         fraction_outside=float(np.mean(np.abs(rho) > bound)),
                         ljung_box_q=q, p_value=p, white=p > 0.01)


def experimental_loads(record: RigRecord, model: Psr2DofModel,
                       window: float = 0.15) -> ExperimentalLoads:
    """R_γ and C_m reconstructed from the measured motion (as in Gatto Figs. 10-11).

    ``R_γ = (I_γ γ̈ + gravity moment(γ) - Q_st(γ, γ̇)) / r`` and
    ``C_m = I_yy θ̈ / (½ ρ V² S c̄)`` with the local airspeed from γ̇ (the strut tare at the
    airspeed the model's ``tare_speed`` names, the model's own by default, as in the equations
    of motion), the rates and accelerations from Savitzky-Golay derivatives.

    Args:
        record: The measured record.
        model: The rig model (constants only are used).
        window: Savitzky-Golay window, s.

    Returns:
        The loads on the record's samples.
    """
    from scipy.signal import savgol_filter

    c = model.constants
    dt = record.dt
    n_win = max(5, int(round(window / dt)) | 1)
    n_win = min(n_win, record.n - (1 - record.n % 2))
    if n_win < 5:
        nan = np.full(record.n, np.nan)
        return ExperimentalLoads(record.t, nan, nan)
    g = record.gamma
    gd = savgol_filter(g, n_win, 3, deriv=1, delta=dt)
    gdd = savgol_filter(g, n_win, 3, deriv=2, delta=dt)
    tdd = savgol_filter(record.theta, n_win, 3, deriv=2, delta=dt)
    a_net = c.pendulum_moment - c.counterbalance_moment * math.cos(c.phi)
    grav = a_net * np.sin(g) + c.counterbalance_moment * math.sin(c.phi) * np.cos(g)
    q_st = model.tare_moment(g, gd)
    r_gamma = (c.heave_inertia * gdd + grav - q_st) / c.r
    u = c.speed - c.r * gd * np.cos(g)
    w = c.r * gd * np.sin(g)
    qbar = 0.5 * c.density * (u * u + w * w)
    with np.errstate(divide='ignore', invalid='ignore'):
        cm = c.pitch_inertia * tdd / (qbar * c.wing_area * c.chord)
    return ExperimentalLoads(record.t, r_gamma, cm)


def model_from_config(cfg: RigConfig) -> Psr2DofModel:
    """The 2-DOF model of a configured rig, with identification-friendly errors.

    Raises:
        IdentificationError: If the rig is not a 2-DOF pendulum rig.
    """
    try:
        return Psr2DofModel.from_config(cfg)
    except Psr2DofError as err:
        raise IdentificationError(f'{err}: identification needs a 2-DOF rig configuration '
                                  f'(dof: 2 with strut and counterbalance)') from err
