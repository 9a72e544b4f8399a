"""Fit service node: stability derivatives from a recorded bag, on request.

Services (relative to the node namespace, default ``/psr``):
    ``fit/derivatives`` (psr_interfaces/srv/FitDerivatives): runs the two-tier output-error
        identification of ``psr_ros.core.identification`` on the RigSample topic of
        ``bag_path`` (window ``t_start``-``t_end`` s from the record start, 0, 0 = all; delay
        range ``delay_min``-``delay_max`` s, 0, 0 = 0.01-0.4 s) with the rig configuration
        ``rig_config`` (empty: the ``rig_config`` parameter). It writes the report
        (``derivatives.json``, ``identification.json``, figures) into a new folder under
        ``report_dir`` and answers with the estimates (in ``PARAMETER_NAMES`` order, fixed
        ones included with std_error 0), the delay and its standard error, the cost and the
        report path. A request that cannot be served (missing bag, no RigSample topic, window
        outside the record, bad rig configuration key) gets ``success: false`` and a message
        that says what to fix; nothing is raised into the executor.
    ``fit/limit_cycle_model`` (BuildLimitCycleModel): builds the tanh-envelope model table
        from quasi-static sweep bags (as ``psr model build``) and writes it to ``output_table``,
        a path inside ``report_dir`` (relative paths are taken from it; default: a new file
        there). A path that leaves ``report_dir``, or names an existing file without
        ``overwrite``, is refused before anything is read or created.

Topics:
    ``fit/progress`` (std_msgs/String): one JSON object per inner fit while a request runs:
        ``{"bag", "stage" (grid|refine|curvature|done), "done", "total", "delay" (s),
        "cost", "message"}``.

Concurrency: each service has its own mutually exclusive callback group and ``main`` spins a
``MultiThreadedExecutor``, so a fit that takes seconds occupies one executor thread while
parameters, progress and other services stay live; fit requests are served one at a time.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from psr_interfaces.srv import BuildLimitCycleModel, FitDerivatives
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from std_msgs.msg import String

from psr_ros.core.identification import (
    IdentificationOptions,
    Progress,
    identify,
    load_record,
    model_from_config,
)
from psr_ros.core.rig_config import load_rig_config
from psr_ros.errors import InputError, PsrError
from psr_ros.nodes.common import (
    COMMAND_QOS,
    FIT_DERIVATIVES,
    FIT_LIMIT_CYCLE_MODEL,
    ParameterizedNode,
    ParameterSpec,
    run_node,
)
from psr_ros.paths import confined_output

if TYPE_CHECKING:
    from collections.abc import Sequence

    from psr_ros.core.identification import IdentificationResult

FIT_PROGRESS = 'fit/progress'


def _check_dir(value: Any) -> str | None:
    if not isinstance(value, str) or not value.strip():
        return 'report_dir must name a folder'
    return None


class FitNode(ParameterizedNode):
    """Serves derivative identifications of recorded bags."""

    PARAMETERS = (
        ParameterSpec('report_dir', 'log/psr/fits',
                      'folder under which each request gets its report folder',
                      check=_check_dir),
        ParameterSpec('rig_config', '',
                      'rig YAML used when a request leaves rig_config empty (empty here: every '
                      'request must name one)'),
        ParameterSpec('write_figures', True, 'draw fit.png and loads.png with each report'),
        ParameterSpec('delay_step', 0.02, 'coarse transport-delay grid spacing, s of record time',
                      minimum=1e-4, maximum=0.2),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs.pop('node_name', 'fit_node'), **kwargs)
        self._progress_pub = self.create_publisher(String, FIT_PROGRESS, COMMAND_QOS)
        self._fit_group = MutuallyExclusiveCallbackGroup()
        self.create_service(FitDerivatives, FIT_DERIVATIVES, self._on_fit_derivatives,
                            callback_group=self._fit_group)
        self._create_limit_cycle_service()
        self._busy = threading.Lock()
        self.last_result: IdentificationResult | None = None

    def _create_limit_cycle_service(self) -> None:
        """``fit/limit_cycle_model`` on its own group: a table build and a fit run side by side."""
        self.create_service(BuildLimitCycleModel, FIT_LIMIT_CYCLE_MODEL,
                            self._on_build_limit_cycle_model,
                            callback_group=MutuallyExclusiveCallbackGroup())

    def _failed(self, response: Any, service: str, error: Exception) -> Any:
        """Fill a failed response: a bad request is rejected, anything else is a bug."""
        response.success = False
        if isinstance(error, PsrError):
            response.message = str(error)
            self.get_logger().warning(f'{service} rejected: {error}')
        else:
            response.message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(response.message)
        return response

    def _on_build_limit_cycle_model(
            self, request: BuildLimitCycleModel.Request,
            response: BuildLimitCycleModel.Response) -> BuildLimitCycleModel.Response:
        """Build the estimator's table from sweep bags (what `psr model build` does)."""
        from psr_ros.core.bag_columns import BagColumnsError, read_columns, reported_ramping
        from psr_ros.core.model_builder import build_model, write_table

        try:
            if not request.bag_paths:
                raise InputError('bag_paths is empty: give one or more sweep bags')
            missing = [b for b in request.bag_paths if not Path(b).exists()]
            if missing:
                raise InputError(f'bag(s) not found: {", ".join(missing)}')
            output = confined_output(
                self.param('report_dir'), request.output_table,
                f'limit_cycle_{time.strftime("%Y%m%d-%H%M%S")}.yaml', field='output_table',
                suffixes=('.yaml', '.yml'), overwrite=request.overwrite)
            try:
                records = [read_columns(b) for b in request.bag_paths]
            except BagColumnsError as error:
                raise InputError(str(error)) from error
            build = build_model(records, sources=list(request.bag_paths),
                                ramping=[reported_ramping(b) for b in request.bag_paths])
            output.parent.mkdir(parents=True, exist_ok=True)
            write_table(build, output)
        except Exception as error:  # a bug must not kill the service either; report it
            return self._failed(response, 'fit/limit_cycle_model', error)
        response.success, response.table_path = True, str(output)
        response.message = (f'{len(build.rows_delta_e)} rows, {len(build.table.bifurcations)} '
                            f'bifurcations from {len(records)} bag(s)')
        return response

    # ---- fit/derivatives ----------------------------------------------------------------------

    def _on_fit_derivatives(self, request: FitDerivatives.Request,
                            response: FitDerivatives.Response) -> FitDerivatives.Response:
        with self._busy:
            try:
                result, report = self._fit(request)
            except Exception as err:  # a bug must not kill the service either; report it
                return self._failed(response, 'fit/derivatives', err)
        response.success = bool(result.success)
        response.message = (f'identified in {result.elapsed:.1f} s: {result.message}'
                            if result.success else f'did not converge: {result.message}')
        response.names = [p.name for p in result.parameters]
        response.values = [float(p.value) for p in result.parameters]
        response.std_errors = [float(p.std_error) for p in result.parameters]
        response.delay = float(result.delay)
        response.delay_std_error = float(result.delay_std_error)
        response.cost = float(result.cost)
        response.report_path = str(report)
        return response

    def _fit(self, request: FitDerivatives.Request) -> tuple[IdentificationResult, Path]:
        rig = request.rig_config or str(self.param('rig_config'))
        if not rig:
            raise _RequestError('rig_config is empty: give the rig YAML path in the request '
                                '(or set the node parameter rig_config)')
        if not request.bag_path:
            raise _RequestError('bag_path is empty: give a recorded bag directory')
        cfg = load_rig_config(rig)
        model = model_from_config(cfg)
        d_min, d_max = float(request.delay_min), float(request.delay_max)
        if d_min == 0.0 and d_max == 0.0:
            d_min, d_max = IdentificationOptions.delay_min, IdentificationOptions.delay_max
        options = IdentificationOptions(
            delay_min=d_min, delay_max=d_max, delay_step=float(self.param('delay_step')),
            noise=(float(cfg.sensors.theta_noise), float(cfg.sensors.gamma_noise))).validated()
        record = load_record(request.bag_path, float(request.t_start), float(request.t_end))
        bag = request.bag_path

        def progress(p: Progress) -> None:
            self._publish_progress(bag, p)

        result = identify(record, model, options, progress=progress)
        self.last_result = result
        folder = Path(str(self.param('report_dir'))) / (
            f'{Path(bag).name or "bag"}-{time.strftime("%Y%m%d-%H%M%S")}'
            f'-{int(time.time() * 1e3) % 1000:03d}')
        from psr_ros.cli.identify import write_identification_report

        report = write_identification_report(result, folder,
                                             figures=bool(self.param('write_figures')))
        self._publish_progress(bag, Progress('done', 1, 1, result.delay, result.cost,
                                             f'done: report {report}'))
        return result, report

    def _publish_progress(self, bag: str, p: Progress) -> None:
        doc = {'bag': bag, 'stage': p.stage, 'done': p.done, 'total': p.total,
               'delay': p.delay if math.isfinite(p.delay) else None,
               'cost': p.cost if math.isfinite(p.cost) else None, 'message': p.message}
        self._progress_pub.publish(String(data=json.dumps(doc)))


class _RequestError(PsrError):
    """A request field is missing or unusable."""

    exit_code = 2


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run psr_ros fit_node``; returns the exit code."""
    return run_node(lambda: FitNode(), args,
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=3))


if __name__ == '__main__':
    raise SystemExit(main())
