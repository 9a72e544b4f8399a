"""Limit-cycle model estimator node: one ModelEstimate per RigSample.

For every sample on ``rig/sample`` the node runs the tanh-envelope model of
``psr_ros.core.limit_cycle.model`` at the sample's tailplane angle and publishes on
``estimator/estimate`` (stamp = the sample's stamp) the model state at this sample (theta_ddot,
C_m, trim, A, A_u, omega, K, tau, phi), the prediction of the next sample (theta, q) by the
exact frozen-parameter flow over dt, and the innovations (measured minus the prediction made
at the previous sample; nan when there is none).

Modes:
    one_step: the prediction starts from the measured state of each sample.
    free_run: the prediction starts from the model's own previous prediction, so the model runs
        free from the state measured when it was anchored (the first sample, after a seq gap,
        after a skipped sample or on ``estimator/reanchor``) and is driven only by the measured
        delta_e.

Samples with non-finite theta, q or delta_e, and samples whose delta_e the table does not cover,
are skipped (no estimate) and counted. A skipped sample or a seq gap breaks the prediction
chain: the next sample has no innovation and a free run re-anchors there. Innovation RMS,
rates, latency and the skip counters go to /diagnostics every ``diagnostics_period`` seconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray
from psr_interfaces.msg import ModelEstimate, RigSample
from std_srvs.srv import Trigger

from psr_ros.core.limit_cycle.model import predict_next
from psr_ros.core.limit_cycle.table import LimitCycleTable, TableError, load_table
from psr_ros.core.rig.config import RigConfig, load_rig_config
from psr_ros.nodes.common import (
    COMMAND_QOS,
    DIAGNOSTICS,
    ESTIMATOR_ESTIMATE,
    RIG_SAMPLE,
    SAMPLE_QOS,
    ParameterizedNode,
    ParameterSpec,
    run_node,
)
from psr_ros.nodes.diagnostics import OK, STALE, WARN, RigRateMonitor, StatusBuilder
from psr_ros.paths import config_directory

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

ESTIMATOR_REANCHOR = 'estimator/reanchor'
MODES = ('one_step', 'free_run')

_SEQ_MASK = 0xFFFFFFFF
_NAN = math.nan


def _path_check(name: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if not isinstance(value, str) or not value.strip():
            return f'{name} = {value!r} does not name a YAML file'
        return None
    return check


@dataclass
class _Window:
    """Counters over one diagnostics period (reset after each report)."""

    samples: int = 0
    estimates: int = 0
    innovations: int = 0
    sum_sq_theta: float = 0.0
    sum_sq_q: float = 0.0
    processing_sum: float = 0.0     # s
    age_sum: float = 0.0            # s
    skipped: int = 0
    gaps: int = 0


@dataclass
class EstimatorCounters:
    """Totals since start-up.

    Attributes:
        samples: Samples received.
        estimates: Estimates published.
        skipped_non_finite: Samples skipped for a non-finite theta, q or delta_e.
        skipped_out_of_table: Samples skipped because the table does not cover their delta_e.
        seq_gaps: Seq gaps (and samples flagged STATUS_SEQ_GAP) seen.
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


class EstimatorNode(ParameterizedNode):
    """The model estimator. See the module docstring and the README for topics and parameters."""

    PARAMETERS = (
        ParameterSpec('table', str(config_directory() / 'models' / 'hawk_table1.yaml'),
                      'limit-cycle model table (YAML, config/models/); a new file is loaded '
                      'and validated before it replaces the current one',
                      check=_path_check('table')),
        ParameterSpec('rig_config', str(config_directory() / 'rigs' / 'hawk_1dof.yaml'),
                      'rig YAML: pitch inertia, wing area, chord, air density and speed for '
                      'C_m; sample rate for the first dt', check=_path_check('rig_config')),
        ParameterSpec('mode', 'one_step',
                      "'one_step': predict from each measured state; 'free_run': a model "
                      'simulation anchored to the measured state, driven by measured delta_e',
                      choices=MODES),
        ParameterSpec('dt', 0.0, 'prediction step, rig s; 0 = the measured sample spacing (the '
                      'rig sample period until two consecutive samples arrived)',
                      minimum=0.0, maximum=10.0),
        ParameterSpec('diagnostics_period', 1.0, 'wall seconds between /diagnostics reports',
                      minimum=0.05, maximum=3600.0),
    )

    def __init__(self, **kwargs: Any) -> None:
        """Load the table and rig configuration, then create topics, service and timer.

        Raises:
            TableError: The table cannot be loaded (the message names the file and field).
            RigConfigError: The rig configuration cannot be loaded.
            ValueError: A parameter value is invalid.
        """
        super().__init__('estimator', **kwargs)
        self.table: LimitCycleTable = load_table(self.param('table'))
        self.rig: RigConfig = load_rig_config(self.param('rig_config'))
        self._pending: dict[str, tuple[str, Any]] = {}
        self._cm_factor = _cm_factor(self.rig)
        self._mode = self.param('mode')
        self._dt_param = float(self.param('dt'))
        self._dt_measured = self.rig.sample_period
        self.counters = EstimatorCounters()
        self._window = _Window()
        self._window_start = time.monotonic()
        # The prediction made at the last sample for the next one, or None.
        self._prediction: tuple[float, float] | None = None
        self._last_seq: int | None = None
        self._last_stamp_ns = 0
        self._rate_monitor = RigRateMonitor(self.rig.sample_rate_hz)
        self._anchor_requested = True
        self._last_warning: dict[str, float] = {}
        self._out = ModelEstimate()

        self.estimate_pub = self.create_publisher(ModelEstimate, ESTIMATOR_ESTIMATE, SAMPLE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, COMMAND_QOS)
        self.create_subscription(RigSample, RIG_SAMPLE, self._on_sample, SAMPLE_QOS)
        self.create_service(Trigger, ESTIMATOR_REANCHOR, self._on_reanchor)
        self._diagnostics_timer = self.create_timer(self.param('diagnostics_period'),
                                                    self.publish_diagnostics)
        lo, hi = self.table.delta_e_range
        self.get_logger().info(
            f'{self._mode} estimator on {self.table.source} (delta_e '
            f'[{math.degrees(lo):g}, {math.degrees(hi):g}] deg), rig {self.rig.name}, dt '
            f'{"measured" if self._dt_param == 0.0 else f"{self._dt_param:g} s"}')

    # -- parameters ------------------------------------------------------------------------

    def check_parameter(self, name: str, value: Any) -> str | None:
        """Load a new table or rig file before accepting it; the reason names file and field."""
        try:
            if name == 'table':
                self._pending[name] = (value, load_table(value))
            elif name == 'rig_config':
                self._pending[name] = (value, load_rig_config(value))
        except (ValueError, OSError) as error:
            return str(error)
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        """Apply accepted changes; a new table or mode restarts the prediction chain."""
        if 'table' in changed:
            self.table = self._take_pending('table', changed['table'], load_table)
            self._restart('table', self.table.source)
        if 'rig_config' in changed:
            self.rig = self._take_pending('rig_config', changed['rig_config'], load_rig_config)
            self._cm_factor = _cm_factor(self.rig)
            self._rate_monitor = RigRateMonitor(self.rig.sample_rate_hz)
            self.get_logger().info(f'rig configuration {self.rig.source} applied')
        if 'mode' in changed and changed['mode'] != self._mode:
            self._mode = changed['mode']
            self._restart('mode', self._mode)
        if 'dt' in changed:
            self._dt_param = float(changed['dt'])
        if 'diagnostics_period' in changed:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(changed['diagnostics_period'],
                                                        self.publish_diagnostics)

    def _take_pending(self, name: str, value: str, loader: Any) -> Any:
        pending = self._pending.pop(name, None)
        if pending is not None and pending[0] == value:
            return pending[1]
        return loader(value)

    def _restart(self, what: str, value: str) -> None:
        self._prediction = None
        self._anchor_requested = True
        self.get_logger().info(f'{what} {value} applied; prediction restarted')

    # -- samples -----------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        """The mode in force, 'one_step' or 'free_run'."""
        return self._mode

    @property
    def dt(self) -> float:
        """The prediction step the next sample will use, s."""
        return self._dt_param if self._dt_param > 0.0 else self._dt_measured

    def _on_sample(self, sample: RigSample) -> None:
        start = time.perf_counter()
        estimate = self.process_sample(sample)
        if estimate is None:
            return
        self.estimate_pub.publish(estimate)
        window = self._window
        window.processing_sum += time.perf_counter() - start
        # Both ROS time: the age is how long acquisition-to-estimate took on the host.
        stamp = sample.header.stamp
        now_ns = self.get_clock().now().nanoseconds
        window.age_sum += 1e-9 * (now_ns - (stamp.sec * 1_000_000_000 + stamp.nanosec))

    def process_sample(self, sample: RigSample) -> ModelEstimate | None:
        """Advance the estimator by one sample (no publishing).

        Args:
            sample: The rig sample.

        Returns:
            The estimate, or None if the sample was skipped. The message object is reused by
            the next call: copy it to keep it.
        """
        counters = self.counters
        window = self._window
        counters.samples += 1
        window.samples += 1
        # The sample spacing is the rig's own clock's, not the host's arrival jitter.
        rig_stamp = sample.rig_stamp
        stamp_ns = rig_stamp.sec * 1_000_000_000 + rig_stamp.nanosec
        seq = sample.seq
        last_seq = self._last_seq
        self._last_seq = seq
        consecutive = last_seq is not None and seq == ((last_seq + 1) & _SEQ_MASK) \
            and not sample.status & RigSample.STATUS_SEQ_GAP
        if last_seq is not None and not consecutive:
            counters.seq_gaps += 1
            window.gaps += 1
        if consecutive and stamp_ns > self._last_stamp_ns:
            self._dt_measured = 1e-9 * (stamp_ns - self._last_stamp_ns)
        self._last_stamp_ns = stamp_ns
        self._rate_monitor.tick(1e-9 * stamp_ns)

        theta, q, delta_e = sample.theta, sample.q, sample.delta_e
        prediction = self._prediction if consecutive else None
        self._prediction = None
        if not (math.isfinite(theta) and math.isfinite(q) and math.isfinite(delta_e)):
            counters.skipped_non_finite += 1
            window.skipped += 1
            self._warn('non_finite',
                       f'sample seq {seq} has a non-finite theta, q or delta_e: skipped')
            return None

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
            self._warn('out_of_table', f'sample seq {seq} skipped: {error}')
            return None
        if prediction is None:
            innovation_theta = innovation_q = _NAN
        else:
            innovation_theta = theta - prediction[0]
            innovation_q = q - prediction[1]
            window.innovations += 1
            window.sum_sq_theta += innovation_theta * innovation_theta
            window.sum_sq_q += innovation_q * innovation_q
        est = result.estimate
        next_theta = float(result.theta[0])
        next_q = float(result.theta_dot[0])
        self._prediction = (next_theta, next_q)
        theta_ddot = float(est.theta_ddot[0])
        if est.divergent[0]:
            counters.outside_model += 1

        out = self._out
        out.header.stamp = sample.header.stamp
        out.header.frame_id = sample.header.frame_id
        out.theta = next_theta
        out.q = next_q
        out.theta_ddot = theta_ddot
        out.cm = self._cm_factor * theta_ddot
        out.delta_e = delta_e
        out.theta_trim = float(est.theta_trim[0])
        out.amplitude_target = float(est.amplitude_target[0])
        out.amplitude_from = float(est.amplitude_from[0])
        out.omega = float(est.omega[0])
        out.k = float(est.k[0])
        out.tau = float(est.tau[0])
        out.phi = float(est.phi[0])
        out.innovation_theta = innovation_theta
        out.innovation_q = innovation_q
        counters.estimates += 1
        window.estimates += 1
        return out

    def _warn(self, kind: str, text: str) -> None:
        # At most one warning of each kind a second: a bad stream at 1 kHz must not flood.
        now = time.monotonic()
        if now - self._last_warning.get(kind, -math.inf) >= 1.0:
            self._last_warning[kind] = now
            self.get_logger().warning(text)

    def _on_reanchor(self, request: Trigger.Request,
                     response: Trigger.Response) -> Trigger.Response:
        if self._mode != 'free_run':
            response.success = False
            response.message = (f"mode is {self._mode!r}: re-anchoring applies to 'free_run' "
                                'only (set the mode parameter)')
            return response
        self._anchor_requested = True
        response.success = True
        response.message = 'the free run re-anchors to the measured state of the next sample'
        return response

    # -- diagnostics -------------------------------------------------------------------------

    def diagnostics(self) -> DiagnosticArray:
        """The report of the period since the last call (its counters are reset)."""
        now = time.monotonic()
        elapsed = max(now - self._window_start, 1e-9)
        window, self._window = self._window, _Window()
        self._window_start = now
        counters = self.counters

        def rms(sum_sq: float) -> float:
            return math.sqrt(sum_sq / window.innovations) if window.innovations else _NAN

        def mean_ms(total: float) -> float:
            return 1e3 * total / window.estimates if window.estimates else _NAN

        report = StatusBuilder(f'{self.get_name()}: model innovations', self.rig.name)
        if window.samples == 0:
            report.summary(STALE, 'no samples')
        else:
            report.summary(OK, self._mode)
            if window.skipped or window.gaps:
                report.summary(WARN, f'{window.skipped} sample(s) skipped, {window.gaps} seq '
                                     'gap(s)')
            self._rate_monitor.check(report)
        values: Sequence[tuple[str, Any]] = (
            ('mode', self._mode),
            ('table', self.table.source),
            ('dt', f'{self.dt:.6g}'),
            ('period', f'{elapsed:.3f}'),
            ('samples', window.samples),
            ('estimates', window.estimates),
            ('rate_hz', f'{window.estimates / elapsed:.1f}'),
            ('innovations', window.innovations),
            ('innovation_theta_rms', f'{rms(window.sum_sq_theta):.6g}'),
            ('innovation_q_rms', f'{rms(window.sum_sq_q):.6g}'),
            ('processing_latency_mean_ms', f'{mean_ms(window.processing_sum):.4g}'),
            ('sample_age_mean_ms', f'{mean_ms(window.age_sum):.4g}'),
            ('total_samples', counters.samples),
            ('total_estimates', counters.estimates),
            ('total_skipped_non_finite', counters.skipped_non_finite),
            ('total_skipped_out_of_table', counters.skipped_out_of_table),
            ('total_seq_gaps', counters.seq_gaps),
            ('total_outside_model', counters.outside_model),
            ('total_reanchors', counters.reanchors),
        )
        report.extend(values)
        return report.array(self)

    def publish_diagnostics(self) -> None:
        """Publish the period's report on /diagnostics."""
        self.diagnostics_pub.publish(self.diagnostics())


def _cm_factor(rig: RigConfig) -> float:
    """I / (1/2 rho V^2 S c): C_m per unit theta_ddot (s^2/rad)."""
    model = rig.model
    return model.pitch_inertia / (rig.air.dynamic_pressure * model.wing_area * model.chord)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run psr_ros estimator_node``; returns the exit code."""
    return run_node(lambda: EstimatorNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
