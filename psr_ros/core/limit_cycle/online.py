"""The limit-cycle model run on a sample stream: one prediction per sample, with innovations.

`OnlineEstimator.step` takes one rig sample (frame counter, rig time, θ, q, δe) and returns the
model's state at it and its prediction of the next sample (``predict_next``: the exact
frozen-parameter flow over dt), or why the sample was skipped.

Modes:
    one_step: the prediction starts from the measured state of each sample.
    free_run: it starts from the model's own previous prediction, so the model runs free from
        the state measured when it was anchored (the first sample, after a frame gap, after a
        skipped sample, or on request) and is driven only by the measured δe.

A skipped sample (non-finite θ, q or δe, or a δe the table does not cover) or a gap in the
frame counter breaks the prediction chain: the next sample has no innovation, and a free run
re-anchors there. The step dt is the rig's own sample spacing (rig time) unless fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from psr_ros.core.limit_cycle.model import predict_next
from psr_ros.core.limit_cycle.table import LimitCycleTable, TableError

__all__ = ['MODES', 'EstimatorCounters', 'EstimatorWindow', 'OnlineEstimate', 'OnlineEstimator',
           'SampleSkipped']

Mode = Literal['one_step', 'free_run']
MODES: tuple[Mode, ...] = ('one_step', 'free_run')
_SEQ_MASK = 0xFFFFFFFF


@dataclass
class EstimatorCounters:
    """Totals since start-up.

    Attributes:
        samples: Samples received.
        estimates: Estimates made.
        skipped_non_finite: Samples skipped for a non-finite theta, q or delta_e.
        skipped_out_of_table: Samples skipped because the table does not cover their delta_e.
        seq_gaps: Frame-counter gaps (and samples flagged as following a gap) seen.
        outside_model: Estimates whose state lay outside the model (beyond a_max).
        reanchors: Free-run anchorings (start, gap, skip or request).
    """

    samples: int = 0
    estimates: int = 0
    skipped_non_finite: int = 0
    skipped_out_of_table: int = 0
    seq_gaps: int = 0
    outside_model: int = 0
    reanchors: int = 0


@dataclass
class EstimatorWindow:
    """Counts and innovation sums over one report period (``OnlineEstimator.take_window``)."""

    samples: int = 0
    estimates: int = 0
    innovations: int = 0
    sum_sq_theta: float = 0.0
    sum_sq_q: float = 0.0
    skipped: int = 0
    gaps: int = 0

    def innovation_rms(self) -> tuple[float, float]:
        """RMS of the θ (rad) and q (rad/s) innovations of the period (nan if none)."""
        if not self.innovations:
            return math.nan, math.nan
        return (math.sqrt(self.sum_sq_theta / self.innovations),
                math.sqrt(self.sum_sq_q / self.innovations))


@dataclass(frozen=True)
class OnlineEstimate:
    """The model at one sample and its prediction of the next (SI units, rad).

    Attributes:
        theta: Predicted θ at the next sample.
        q: Predicted q at the next sample, rad/s.
        theta_ddot: Model pitch acceleration at this sample, rad/s².
        cm: Pitching-moment coefficient at this sample.
        delta_e: The sample's measured deflection.
        theta_trim, amplitude_target, amplitude_from, omega, k, tau, phi: The model's trim,
            target and current envelope amplitude, frequency (rad/s), growth gain, envelope
            time and phase at this sample.
        innovation_theta: Measured θ minus the previous sample's prediction (nan: none).
        innovation_q: The same for q, rad/s.
        outside_model: The state lies beyond the model's bounding cycle a_max.
    """

    theta: float
    q: float
    theta_ddot: float
    cm: float
    delta_e: float
    theta_trim: float
    amplitude_target: float
    amplitude_from: float
    omega: float
    k: float
    tau: float
    phi: float
    innovation_theta: float
    innovation_q: float
    outside_model: bool


@dataclass(frozen=True)
class SampleSkipped:
    """A sample the model could not take, and why.

    Attributes:
        kind: ``'non_finite'`` or ``'out_of_table'``.
        message: One line for the log.
    """

    kind: Literal['non_finite', 'out_of_table']
    message: str


class OnlineEstimator:
    """The model fed sample by sample (see the module docstring).

    Args:
        table: The limit-cycle model table.
        cm_per_theta_ddot: C_m per unit θ̈, s²/rad (I / (½ ρ V² S c)).
        sample_period: The rig's nominal sample period, s: dt until two consecutive samples
            measured it.
        mode: ``'one_step'`` or ``'free_run'``.
        dt: Fixed prediction step, s; 0: the measured sample spacing.
    """

    def __init__(self, table: LimitCycleTable, cm_per_theta_ddot: float, sample_period: float,
                 mode: Mode = 'one_step', dt: float = 0.0) -> None:
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        self.table = table
        self.cm_per_theta_ddot = cm_per_theta_ddot
        self._mode: Mode = mode
        self.fixed_dt = float(dt)
        self._dt_measured = sample_period
        self.counters = EstimatorCounters()
        self.window = EstimatorWindow()
        # The prediction made at the last sample for the next one, or None.
        self._prediction: tuple[float, float] | None = None
        self._last_seq: int | None = None
        self._last_stamp_ns = 0
        self._anchor_requested = True

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def dt(self) -> float:
        """The prediction step the next sample will use, s."""
        return self.fixed_dt if self.fixed_dt > 0.0 else self._dt_measured

    def restart(self, *, table: LimitCycleTable | None = None, mode: Mode | None = None) -> None:
        """Take a new table or mode; the prediction chain starts again at the next sample."""
        if mode is not None:
            if mode not in MODES:
                raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
            self._mode = mode
        if table is not None:
            self.table = table
        self._prediction = None
        self._anchor_requested = True

    def request_anchor(self) -> None:
        """Anchor a free run to the measured state of the next sample."""
        self._anchor_requested = True

    def take_window(self) -> EstimatorWindow:
        """The period's counts since the last call (a new period starts)."""
        window, self.window = self.window, EstimatorWindow()
        return window

    def step(self, seq: int, rig_stamp_ns: int, gap_flagged: bool, theta: float, q: float,
             delta_e: float) -> OnlineEstimate | SampleSkipped:
        """Advance the model by one sample.

        Args:
            seq: The rig's frame counter (32-bit, wrapping).
            rig_stamp_ns: The sample's rig time, ns.
            gap_flagged: The driver flagged frames lost before this sample.
            theta: Measured θ, rad.
            q: Measured q, rad/s.
            delta_e: Measured deflection, rad.
        """
        counters, window = self.counters, self.window
        counters.samples += 1
        window.samples += 1
        last_seq, self._last_seq = self._last_seq, seq
        consecutive = (last_seq is not None and seq == ((last_seq + 1) & _SEQ_MASK)
                       and not gap_flagged)
        if last_seq is not None and not consecutive:
            counters.seq_gaps += 1
            window.gaps += 1
        # The sample spacing is the rig clock's, not the host's arrival jitter.
        if consecutive and rig_stamp_ns > self._last_stamp_ns:
            self._dt_measured = 1e-9 * (rig_stamp_ns - self._last_stamp_ns)
        self._last_stamp_ns = rig_stamp_ns

        prediction = self._prediction if consecutive else None
        self._prediction = None
        if not (math.isfinite(theta) and math.isfinite(q) and math.isfinite(delta_e)):
            counters.skipped_non_finite += 1
            window.skipped += 1
            return SampleSkipped('non_finite', f'sample seq {seq} has a non-finite theta, q or '
                                               'delta_e: skipped')
        if self._mode == 'free_run' and prediction is not None and not self._anchor_requested:
            start_theta, start_q = prediction
        else:
            start_theta, start_q = theta, q
            if self._mode == 'free_run':
                counters.reanchors += 1
            self._anchor_requested = False
        try:
            result = predict_next(start_theta, start_q, delta_e, self.dt, self.table)
        except TableError as error:
            counters.skipped_out_of_table += 1
            window.skipped += 1
            self._anchor_requested = True
            return SampleSkipped('out_of_table', f'sample seq {seq} skipped: {error}')
        if prediction is None:
            innovation_theta = innovation_q = math.nan
        else:
            innovation_theta, innovation_q = theta - prediction[0], q - prediction[1]
            window.innovations += 1
            window.sum_sq_theta += innovation_theta * innovation_theta
            window.sum_sq_q += innovation_q * innovation_q
        est = result.estimate
        next_theta, next_q = float(result.theta[0]), float(result.theta_dot[0])
        self._prediction = (next_theta, next_q)
        theta_ddot = float(est.theta_ddot[0])
        outside = bool(est.divergent[0])
        if outside:
            counters.outside_model += 1
        counters.estimates += 1
        window.estimates += 1
        return OnlineEstimate(
            theta=next_theta, q=next_q, theta_ddot=theta_ddot,
            cm=self.cm_per_theta_ddot * theta_ddot, delta_e=delta_e,
            theta_trim=float(est.theta_trim[0]), amplitude_target=float(est.amplitude_target[0]),
            amplitude_from=float(est.amplitude_from[0]), omega=float(est.omega[0]),
            k=float(est.k[0]), tau=float(est.tau[0]), phi=float(est.phi[0]),
            innovation_theta=innovation_theta, innovation_q=innovation_q, outside_model=outside)
