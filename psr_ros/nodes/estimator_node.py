"""Limit-cycle model estimator node: one ModelEstimate per RigSample.

For every sample on ``rig/sample`` the node steps ``psr_ros.core.limit_cycle.online``'s
estimator (the tanh-envelope model at the sample's tailplane angle) and publishes on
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
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray
from psr_interfaces.msg import ModelEstimate, RigSample
from std_srvs.srv import Trigger

from psr_ros.core.limit_cycle.model import RigConstants
from psr_ros.core.limit_cycle.online import (
    MODES,
    EstimatorCounters,
    OnlineEstimator,
    SampleSkipped,
)
from psr_ros.core.limit_cycle.table import LimitCycleTable, load_table
from psr_ros.core.rig.config import RigConfig, load_rig_config
from psr_ros.nodes.common import (
    COMMAND_QOS,
    DIAGNOSTICS,
    ESTIMATOR_ESTIMATE,
    RIG_SAMPLE,
    SAMPLE_QOS,
    ParameterizedNode,
    ParameterSpec,
    events_executor,
    run_node,
)
from psr_ros.nodes.diagnostics import OK, STALE, WARN, RigRateMonitor, StatusBuilder
from psr_ros.paths import config_directory

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

ESTIMATOR_REANCHOR = 'estimator/reanchor'
_NAN = math.nan


def _path_check(name: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if not isinstance(value, str) or not value.strip():
            return f'{name} = {value!r} does not name a YAML file'
        return None
    return check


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
        self.estimator = OnlineEstimator(self.table, _cm_per_theta_ddot(self.rig),
                                         self.rig.sample_period,
                                         self.param('mode'), float(self.param('dt')))
        self._window_start = time.monotonic()
        # Host-side sums of the period: acquisition-to-estimate age and processing time, s.
        self._age_sum = self._processing_sum = 0.0
        self._rate_monitor = RigRateMonitor(self.rig.sample_rate_hz)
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
            f'{self.mode} estimator on {self.table.source} (delta_e '
            f'[{math.degrees(lo):g}, {math.degrees(hi):g}] deg), rig {self.rig.name}, dt '
            f'{"measured" if self.estimator.fixed_dt == 0.0 else f"{self.estimator.fixed_dt:g} s"}')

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
            self.estimator.restart(table=self.table)
            self.get_logger().info(f'table {self.table.source} applied; prediction restarted')
        if 'rig_config' in changed:
            self.rig = self._take_pending('rig_config', changed['rig_config'], load_rig_config)
            self.estimator.cm_per_theta_ddot = _cm_per_theta_ddot(self.rig)
            self._rate_monitor = RigRateMonitor(self.rig.sample_rate_hz)
            self.get_logger().info(f'rig configuration {self.rig.source} applied')
        if 'mode' in changed and changed['mode'] != self.mode:
            self.estimator.restart(mode=changed['mode'])
            self.get_logger().info(f'mode {self.mode} applied; prediction restarted')
        if 'dt' in changed:
            self.estimator.fixed_dt = float(changed['dt'])
        if 'diagnostics_period' in changed:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(changed['diagnostics_period'],
                                                        self.publish_diagnostics)

    def _take_pending(self, name: str, value: str, loader: Any) -> Any:
        pending = self._pending.pop(name, None)
        if pending is not None and pending[0] == value:
            return pending[1]
        return loader(value)

    # -- samples -----------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        """The mode in force, 'one_step' or 'free_run'."""
        return self.estimator.mode

    @property
    def dt(self) -> float:
        """The prediction step the next sample will use, s."""
        return self.estimator.dt

    @property
    def counters(self) -> EstimatorCounters:
        """Totals since start-up."""
        return self.estimator.counters

    def _on_sample(self, sample: RigSample) -> None:
        start = time.perf_counter()
        estimate = self.process_sample(sample)
        if estimate is None:
            return
        self.estimate_pub.publish(estimate)
        self._processing_sum += time.perf_counter() - start
        # Both ROS time: the age is how long acquisition-to-estimate took on the host.
        stamp = sample.header.stamp
        now_ns = self.get_clock().now().nanoseconds
        self._age_sum += 1e-9 * (now_ns - (stamp.sec * 1_000_000_000 + stamp.nanosec))

    def process_sample(self, sample: RigSample) -> ModelEstimate | None:
        """Advance the estimator by one sample (no publishing).

        Args:
            sample: The rig sample.

        Returns:
            The estimate, or None if the sample was skipped. The message object is reused by
            the next call: copy it to keep it.
        """
        rig_stamp = sample.rig_stamp
        stamp_ns = rig_stamp.sec * 1_000_000_000 + rig_stamp.nanosec
        self._rate_monitor.tick(1e-9 * stamp_ns)
        step = self.estimator.step(sample.seq, stamp_ns,
                                   bool(sample.status & RigSample.STATUS_SEQ_GAP),
                                   sample.theta, sample.q, sample.delta_e)
        if isinstance(step, SampleSkipped):
            self._warn(step.kind, step.message)
            return None
        out = self._out
        out.header.stamp = sample.header.stamp
        out.header.frame_id = sample.header.frame_id
        out.theta, out.q = step.theta, step.q
        out.theta_ddot, out.cm, out.delta_e = step.theta_ddot, step.cm, step.delta_e
        out.theta_trim = step.theta_trim
        out.amplitude_target, out.amplitude_from = step.amplitude_target, step.amplitude_from
        out.omega, out.k, out.tau, out.phi = step.omega, step.k, step.tau, step.phi
        out.innovation_theta, out.innovation_q = step.innovation_theta, step.innovation_q
        return out

    def _warn(self, kind: str, text: str) -> None:
        # At most one warning of each kind a second: a bad stream at 1 kHz must not flood.
        now = time.monotonic()
        if now - self._last_warning.get(kind, -math.inf) >= 1.0:
            self._last_warning[kind] = now
            self.get_logger().warning(text)

    def _on_reanchor(self, request: Trigger.Request,
                     response: Trigger.Response) -> Trigger.Response:
        if self.mode != 'free_run':
            response.success = False
            response.message = (f"mode is {self.mode!r}: re-anchoring applies to 'free_run' "
                                'only (set the mode parameter)')
            return response
        self.estimator.request_anchor()
        response.success = True
        response.message = 'the free run re-anchors to the measured state of the next sample'
        return response

    # -- diagnostics -------------------------------------------------------------------------

    def diagnostics(self) -> DiagnosticArray:
        """The report of the period since the last call (its counters are reset)."""
        now = time.monotonic()
        elapsed = max(now - self._window_start, 1e-9)
        window = self.estimator.take_window()
        self._window_start = now
        counters = self.counters
        age_sum, processing_sum = self._age_sum, self._processing_sum
        self._age_sum = self._processing_sum = 0.0
        rms_theta, rms_q = window.innovation_rms()

        def mean_ms(total: float) -> float:
            return 1e3 * total / window.estimates if window.estimates else _NAN

        report = StatusBuilder(f'{self.get_name()}: model innovations', self.rig.name)
        if window.samples == 0:
            report.summary(STALE, 'no samples')
        else:
            report.summary(OK, self.mode)
            if window.skipped or window.gaps:
                report.summary(WARN, f'{window.skipped} sample(s) skipped, {window.gaps} seq '
                                     'gap(s)')
            self._rate_monitor.check(report)
        values: Sequence[tuple[str, Any]] = (
            ('mode', self.mode),
            ('table', self.table.source),
            ('dt', f'{self.dt:.6g}'),
            ('period', f'{elapsed:.3f}'),
            ('samples', window.samples),
            ('estimates', window.estimates),
            ('rate_hz', f'{window.estimates / elapsed:.1f}'),
            ('innovations', window.innovations),
            ('innovation_theta_rms', f'{rms_theta:.6g}'),
            ('innovation_q_rms', f'{rms_q:.6g}'),
            ('processing_latency_mean_ms', f'{mean_ms(processing_sum):.4g}'),
            ('sample_age_mean_ms', f'{mean_ms(age_sum):.4g}'),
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


def _cm_per_theta_ddot(rig: RigConfig) -> float:
    return RigConstants.from_config(rig).cm_per_theta_ddot


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run psr_ros estimator_node``; returns the exit code."""
    return run_node(lambda: EstimatorNode(), args, executor_factory=events_executor)


if __name__ == '__main__':
    raise SystemExit(main())
