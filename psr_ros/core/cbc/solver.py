"""Noninvasiveness solvers: controlled equilibria and cycles that the feedback no longer changes.

Equilibria (Sieber & Krauskopf, "Control based bifurcation analysis for experiments"). With a
constant reference θ* the deflection settles to a constant mean δ̄ and θ to θ̄; the rig then
sits on an open-loop equilibrium at δ̄ whatever θ*, since a constant deflection is just a
parameter value. The measured pair (δ̄, θ̄) is the branch point; δe₀ is predicted from the
branch so that θ̄ ≈ θ* and the mean feedback (the invasiveness) stays small.

Cycles (Barton & Sieber, "Systematic experimental exploration of bifurcations with
noninvasive control"). With ``θ*(φ) = a₀ + A cos φ + Σ_{k≥2} c_k e^{ikφ}`` the feedback is
noninvasive when θ follows θ* in every harmonic k ≥ 1: then every harmonic of the control
vanishes and the deflection is constant, so the rig is on an open-loop cycle at δe₀. The
phase condition is that the reference's first harmonic is a pure cosine of amplitude A, the
continuation parameter. The higher harmonics are solved by the derivative-free fixed-point
iteration ``c_k ← θ_k`` (k ≥ 2) and a₀ ← θ̄; the first harmonic's two real equations
``θ₁ − A = 0`` by a Newton-Broyden iteration in (δe₀, ω) on Fourier coefficients measured over
whole periods, its Jacobian from finite differences on the rig. A point has converged when the
invasive harmonics are within ``z_converged`` standard errors (the noise-determined level,
measured from the period-to-period scatter) or below ``tolerance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.cbc.experiment import Reference
from psr_ros.core.cbc.fourier import FourierSeries, batch_mean, project_periods
from psr_ros.core.cbc.stability import open_loop_eigenvalues, power_damping

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.cbc.experiment import ControlledRig, Record

__all__ = [
    'CycleMeasurement',
    'CycleSolution',
    'CycleState',
    'EquilibriumSolution',
    'MeasurementOptions',
    'measure_cycle',
    'measure_equilibrium',
    'solve_cycle',
]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class MeasurementOptions:
    """Timing and tolerances of the measurements (s, rad).

    Attributes:
        settle: Hold after a reference change before recording, s.
        ramp: Blend to a new reference over this time (within the settle), s.
        equilibrium_record: Record length at an equilibrium, s.
        step_amplitude: Deflection steps at equilibria (square wave on δe₀), rad.
        step_period: Their period, s.
        cycle_periods: Whole periods recorded per cycle measurement.
        harmonics: Highest harmonic of the cycle references.
        z_converged: Converged when the invasive harmonics are within this many standard
            errors of zero.
        tolerance: ... or below this, rad of θ.
        max_iterations: Measurements per cycle point before giving up.
        fd_amplitude: Finite-difference step of A, rad.
        fd_delta_e: Of δe₀, rad.
        fd_omega: Of ω, rad/s.
        max_step_delta_e: Largest Newton step in δe₀, rad.
        max_step_omega: Largest Newton step in ω, rad/s.
        settled_delta_e: Accept the averaged zero when it moves less than this in δe₀, rad.
        settled_omega: ... and less than this in ω, rad/s.
        probe_amplitude: Amplitude offset of the stability probe, rad (0: no probe).
    """

    settle: float = 4.0
    ramp: float = 1.0
    equilibrium_record: float = 12.0
    step_amplitude: float = 0.5 * _DEG
    step_period: float = 2.0
    cycle_periods: int = 16
    harmonics: int = 4
    z_converged: float = 2.0
    tolerance: float = 0.02 * _DEG
    max_iterations: int = 9
    fd_amplitude: float = 0.5 * _DEG
    fd_delta_e: float = 0.4 * _DEG
    fd_omega: float = 0.3
    max_step_delta_e: float = 0.6 * _DEG
    max_step_omega: float = 0.4
    settled_delta_e: float = 0.03 * _DEG
    settled_omega: float = 0.02
    probe_amplitude: float = 0.6 * _DEG


@dataclass(frozen=True)
class EquilibriumSolution:
    """A controlled equilibrium.

    Attributes:
        theta_ref: θ* used, rad.
        delta_e0: δe₀ used, rad.
        delta_e: Mean measured deflection, rad, and its standard error.
        theta: Mean pitch, rad, and its standard error.
        eigenvalues: Open-loop eigenvalue estimate (leading first).
        growth_stderr: Standard error of the leading real part, 1/s.
        residual: |mean feedback| = |K_p (θ* − θ̄)|, rad.
        noise_level: Its standard error, |K_p| × that of θ̄, rad.
        rig_time: s.
    """

    theta_ref: float
    delta_e0: float
    delta_e: tuple[float, float]
    theta: tuple[float, float]
    eigenvalues: tuple[complex, ...]
    growth_stderr: float
    residual: float
    noise_level: float
    rig_time: float


def measure_equilibrium(ctl: ControlledRig, theta_ref: float, delta_e0: float,
                        opts: MeasurementOptions) -> EquilibriumSolution:
    """Hold θ*, let it settle, record with small reference steps, and estimate the point.

    Raises:
        CbcAbortError: On divergence (the rig is then safe).
    """
    t0 = ctl.rig_time
    ref = Reference.constant(theta_ref, delta_e0)
    ctl.run(ref, opts.settle, ramp=opts.ramp)
    n = int(round(opts.equilibrium_record / ctl.dt))
    half = max(1, int(round(0.5 * opts.step_period / ctl.dt)))
    # A symmetric square wave: its mean is zero over whole periods, so θ̄ is unbiased.
    offsets = np.where((np.arange(n) // half) % 2 == 0, opts.step_amplitude,
                       -opts.step_amplitude)
    periods = n // (2 * half)
    if periods:
        offsets = offsets[:periods * 2 * half]
    rec = ctl.run(ref, offsets.size * ctl.dt, record=True, offsets=offsets)
    assert rec is not None
    th = batch_mean(rec.theta)
    de = batch_mean(rec.delta_e)
    model = ctl.design.model
    period = 2 * math.pi / math.sqrt(max(model.stiffness, 1e-6))
    est = open_loop_eigenvalues(*_synchronous_average(rec, 2 * half), ctl.dt,
                                model.servo.delay, 0.2 * period)
    residual = abs(ctl.design.gains.proportional * (theta_ref - th[0]))
    noise = abs(ctl.design.gains.proportional) * th[1]
    return EquilibriumSolution(theta_ref, delta_e0, de, th, est.eigenvalues, est.stderr_real,
                               residual, noise, ctl.rig_time - t0)


def _synchronous_average(rec: Record, period: int,
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """θ, q, δe averaged over the periods of the deflection steps, two periods long.

    The turbulence is uncorrelated with the steps' phase, so the average keeps the response to
    the steps and removes most of the disturbance that would bias a regression on the raw
    record; the loop is linear about the equilibrium, so the averages obey the same dynamics.
    Repeating the periodic average once gives the regression its horizon.
    """
    n = rec.theta.size // period
    out = []
    for x in (rec.theta, rec.q, rec.delta_e):
        avg = x[:n * period].reshape(n, period).mean(axis=0)
        out.append(np.concatenate([avg, avg]))
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class CycleMeasurement:
    """One measurement of a controlled cycle.

    Attributes:
        amplitude: Reference first-harmonic amplitude A, rad.
        delta_e0: δe₀, rad.
        omega: ω, rad/s.
        theta: Response harmonics.
        theta_stderr: Their standard errors per harmonic, rad.
        delta_e_mean: Mean measured deflection, rad, and its standard error.
        mismatch: θ₁ − A, complex, rad.
        higher_mismatch: Largest |θ_k − c_k|, k >= 2, rad.
        invasiveness: Largest |harmonic k >= 1| of the measured deflection, rad.
        invasiveness_stderr: Its noise level, rad.
        damping: Plant amplitude damping from the power balance, 1/s.
        saturated: Samples clamped by the envelope.
    """

    amplitude: float
    delta_e0: float
    omega: float
    theta: FourierSeries
    theta_stderr: tuple[float, ...]
    delta_e_mean: tuple[float, float]
    mismatch: complex
    higher_mismatch: float
    invasiveness: float
    invasiveness_stderr: float
    damping: float
    saturated: int

    @property
    def outputs(self) -> NDArray[np.float64]:
        """(Re, Im of the mismatch, damping): the quantities the Jacobian relates."""
        return np.array([self.mismatch.real, self.mismatch.imag, self.damping])


def measure_cycle(ctl: ControlledRig, amplitude: float, delta_e0: float, omega: float,
                  centre: float, higher: tuple[complex, ...], opts: MeasurementOptions,
                  ) -> CycleMeasurement:
    """Run the reference ``centre + A cos φ + Σ higher`` at (δe₀, ω) and measure the response.

    Raises:
        CbcAbortError: On divergence.
    """
    harm = (complex(amplitude),) + tuple(higher) + (0j,) * (opts.harmonics - 1 - len(higher))
    ref = Reference(FourierSeries(centre, harm[:opts.harmonics]), omega, delta_e0)
    ctl.run(ref, opts.settle, ramp=opts.ramp)
    duration = opts.cycle_periods * 2 * math.pi / omega + 2 * ctl.dt
    rec = ctl.run(ref, duration, record=True)
    assert rec is not None
    est = project_periods(rec.phase, rec.theta, opts.harmonics)
    dest = project_periods(rec.phase, rec.delta_e, opts.harmonics)
    mism = est.series.harmonics[0] - amplitude
    higher_m = max((abs(est.series.harmonics[k] - harm[k]) for k in range(1, opts.harmonics)),
                   default=0.0)
    inv = max(abs(c) for c in dest.series.harmonics)
    inv_se = max(dest.harmonic_stderr)
    delay = round(ctl.design.model.servo.delay / ctl.dt)
    damping = power_damping(rec.phase, rec.q, rec.delta_e, ctl.design.model.effectiveness, delay)
    return CycleMeasurement(amplitude, delta_e0, omega, est.series, est.harmonic_stderr,
                            (dest.series.mean, dest.mean_stderr), mism, higher_m, inv, inv_se,
                            damping, rec.saturated)


@dataclass
class CycleState:
    """What carries over between cycle points: reference shape and the Jacobian.

    Attributes:
        centre: a₀, rad.
        higher: c_2 .. c_n of the reference, rad.
        jacobian: d(Re r, Im r, D)/d(A, δe₀, ω), 3 x 3, or None before the first estimate.
    """

    centre: float
    higher: tuple[complex, ...] = ()
    jacobian: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class CycleSolution:
    """A cycle point from ``solve_cycle``.

    Attributes:
        converged: The invasive harmonics reached the noise level (or the tolerance).
        x: (A, δe₀, ω) at the last measurement.
        measurement: The last measurement.
        iterations: Measurements made (finite differences included).
        rig_time: s.
        damping_slope: dD/dA at fixed δe₀ and ω, 1/s per rad (> 0: stable), from the probe
            (nan without one).
        history: Every measurement of the point.
        averaged: x is the zero of the model averaged over the measurements, not the last one.
        delta_e_stderr: Standard error of δe₀ as the zero of the mismatch: the first
            harmonic's noise carried through the Jacobian's (δe₀, ω) block at fixed A, rad
            (inf where that block is singular). Near a Hopf point the mismatch hardly
            depends on δe₀, and this is large.
    """

    converged: bool
    x: tuple[float, float, float]
    measurement: CycleMeasurement
    iterations: int
    rig_time: float
    damping_slope: float
    history: tuple[CycleMeasurement, ...] = field(default=(), repr=False)
    averaged: bool = False
    delta_e_stderr: float = math.nan


def _converged(m: CycleMeasurement, opts: MeasurementOptions) -> bool:
    se1 = m.theta_stderr[0]
    se_hi = max(m.theta_stderr[1:], default=0.0)
    ok1 = abs(m.mismatch) <= max(opts.z_converged * se1 * math.sqrt(2.0), opts.tolerance)
    ok_hi = m.higher_mismatch <= max(opts.z_converged * se_hi * math.sqrt(2.0), opts.tolerance)
    return ok1 and ok_hi


def _finite_differences(ctl: ControlledRig, x: NDArray[np.float64], base: CycleMeasurement,
                        state: CycleState, opts: MeasurementOptions,
                        ) -> tuple[NDArray[np.float64], list[CycleMeasurement]]:
    steps = (opts.fd_amplitude, opts.fd_delta_e, opts.fd_omega)
    jac = np.zeros((3, 3))
    made = []
    for j, h in enumerate(steps):
        xp = x.copy()
        xp[j] += h
        m = measure_cycle(ctl, xp[0], xp[1], xp[2], state.centre, state.higher, opts)
        made.append(m)
        jac[:, j] = (m.outputs - base.outputs) / h
    return jac, made


def solve_cycle(ctl: ControlledRig, guess: tuple[float, float, float], state: CycleState,
                opts: MeasurementOptions, *, tangent: NDArray[np.float64] | None = None,
                scale: NDArray[np.float64] | None = None) -> CycleSolution:
    """Correct a cycle point until the control is noninvasive.

    Without ``tangent`` the amplitude is held (natural parameter); with it, the pseudo-
    arclength condition ``tangent · S (x − guess) = 0`` (S = diag(scale) on (A, δe₀)) joins
    the two mismatch equations and A is solved for too.

    Args:
        ctl: The controlled rig.
        guess: (A, δe₀, ω) predicted.
        state: Reference shape and Jacobian; updated in place (fixed-point and Broyden).
        opts: Measurement options.
        tangent: Unit tangent in scaled (A, δe₀), or None.
        scale: Scales of (A, δe₀) for the arclength, 1/rad.

    Returns:
        The solution (``converged`` False if the iteration budget ran out).

    Raises:
        CbcAbortError: On divergence.
    """
    t0 = ctl.rig_time
    x = np.array(guess, float)
    x_pred = x.copy()
    history: list[CycleMeasurement] = []
    m = measure_cycle(ctl, x[0], x[1], x[2], state.centre, state.higher, opts)
    history.append(m)
    if state.jacobian is None:
        state.jacobian, fd = _finite_differences(ctl, x, m, state, opts)
        history.extend(fd)
    converged = False
    averaged = False
    while True:
        # Fixed-point update of the reference's centre and higher harmonics.
        state.centre = m.theta.mean
        state.higher = tuple(m.theta.harmonics[1:])
        if _converged(m, opts):
            converged = True
            break
        if len(history) >= opts.max_iterations:
            break
        jac, r, x_ref = _affine_model(history, state.jacobian, m, x)
        if tangent is None:
            a = jac[:2, 1:]
            try:
                step = np.linalg.solve(a, -r - jac[:2, 0] * (x[0] - x_ref[0]))
            except np.linalg.LinAlgError:
                break
            target = x_ref + np.array([x[0] - x_ref[0], step[0], step[1]])
        else:
            s = np.asarray(scale, float)
            row = np.array([tangent[0] * s[0], tangent[1] * s[1], 0.0])
            a = np.vstack([jac[:2, :], row])
            rhs = -np.array([r[0], r[1], row @ (x_ref - x_pred)])
            try:
                target = x_ref + np.linalg.solve(a, rhs)
            except np.linalg.LinAlgError:
                break
        dx = target - x
        if len(history) >= 5 and abs(dx[1]) < opts.settled_delta_e and \
                abs(dx[2]) < opts.settled_omega:
            # The averaged model's zero no longer moves by more than the noise: accept it.
            x = target
            averaged = True
            converged = True
            break
        dx[1] = float(np.clip(dx[1], -opts.max_step_delta_e, opts.max_step_delta_e))
        dx[2] = float(np.clip(dx[2], -opts.max_step_omega, opts.max_step_omega))
        if tangent is not None:
            # A = 0 (the equilibrium) is noninvasive at every δe₀: a corrector free in A must
            # not slide down to it, so A moves by at most half of itself per step.
            reach = min(5 * opts.fd_amplitude, 0.5 * x[0])
            dx[0] = float(np.clip(dx[0], -reach, reach))
        x_new = x + dx
        if x_new[0] <= 0.0:
            x_new[0] = 0.5 * x[0]
        m_new = measure_cycle(ctl, x_new[0], x_new[1], x_new[2], state.centre, state.higher,
                              opts)
        history.append(m_new)
        # Broyden's rank-one update of the Jacobian with the measured change.
        dxa = x_new - x
        if float(dxa @ dxa) > 0:
            dy = m_new.outputs - m.outputs
            jb = state.jacobian
            state.jacobian = jb + np.outer(dy - jb @ dxa, dxa) / float(dxa @ dxa)
        x, m = x_new, m_new
    if converged and tangent is not None and x[0] < 0.5 * x_pred[0]:
        converged = False   # it fell toward the trivial solution: the branch retries shorter
    slope = math.nan
    if converged and opts.probe_amplitude > 0.0:
        slope, probes = _stability_probe(ctl, x, state, opts)
        history.extend(probes)
    return CycleSolution(converged, (float(x[0]), float(x[1]), float(x[2])), m, len(history),
                         ctl.rig_time - t0, slope, tuple(history), averaged,
                         zero_stderr(state.jacobian, m.theta_stderr[0]))


def zero_stderr(jacobian: NDArray[np.float64] | None, mismatch_stderr: float) -> float:
    """Standard error of δe₀ at the mismatch's zero for A held: ``(J⁻¹ Σ J⁻ᵀ)₀₀``, rad.

    Args:
        jacobian: d(Re r, Im r, D)/d(A, δe₀, ω); its (δe₀, ω) block of the two mismatch rows
            is used.
        mismatch_stderr: Standard error of each of Re r and Im r, rad.
    """
    if jacobian is None or not math.isfinite(mismatch_stderr):
        return math.nan
    block = np.asarray(jacobian, float)[:2, 1:]
    try:
        inverse = np.linalg.inv(block)
    except np.linalg.LinAlgError:
        return math.inf
    return float(mismatch_stderr * math.sqrt(float(inverse[0] @ inverse[0])))


def _stability_probe(ctl: ControlledRig, x: NDArray[np.float64], state: CycleState,
                     opts: MeasurementOptions) -> tuple[float, list[CycleMeasurement]]:
    """dD/dA at fixed (δe₀, ω) by a central difference about the converged amplitude.

    The plant's amplitude damping D (power balance) vanishes on the cycle; its slope in A says
    whether energy is lost above the cycle and gained below it (stable) or the reverse.
    """
    h = min(opts.probe_amplitude, 0.5 * x[0])
    made = [measure_cycle(ctl, x[0] + sgn * h, x[1], x[2], state.centre, state.higher, opts)
            for sgn in (1.0, -1.0)]
    return (made[0].damping - made[1].damping) / (2.0 * h), made


def _affine_model(history: list[CycleMeasurement], jacobian: NDArray[np.float64],
                  last: CycleMeasurement, x: NDArray[np.float64],
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mismatch model ``r ≈ r̄ + J (x − x̄)``: least squares over this point's measurements.

    Each measurement carries its own noise; fitting the affine model to all of them (the
    finite-difference ones included) averages it, where a Newton step from the last one alone
    would follow it. With too few or too clustered measurements, the Broyden Jacobian at the
    last measurement.
    """
    xs = np.array([(h.amplitude, h.delta_e0, h.omega) for h in history])
    ys = np.array([h.outputs for h in history])
    if len(history) >= 5:
        centre = xs.mean(axis=0)
        design = np.column_stack([np.ones(len(xs)), xs - centre])
        spread = np.linalg.svd(design[:, 1:], compute_uv=False)
        if spread.min() > 0.0:
            coef, *_ = np.linalg.lstsq(design, ys, rcond=1e-8)
            jac = coef[1:].T.copy()
            # Directions the measurements did not explore keep the Broyden estimate.
            for j in range(3):
                if np.ptp(xs[:, j]) < 1e-12:
                    jac[:, j] = jacobian[:, j]
            return jac, coef[0][:2], centre
    return jacobian, np.array([last.mismatch.real, last.mismatch.imag]), x.copy()
