"""Fit service node: stability derivatives from a recorded bag, on request.

Services (relative to the node namespace, default ``/psr``):
    ``fit/derivatives`` (psr_interfaces/srv/FitDerivatives): runs the two-tier output-error
        identification of ``psr_ros.core.derivatives.delay_search`` on the RigSample topic of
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

Actions (the long jobs, with typed feedback and cancel; the services above are the same jobs
without feedback):
    ``fit/identify`` (psr_interfaces/action/Identify): goal and result as ``fit/derivatives``;
        feedback per inner fit of the delay search (stage grid|refine|curvature|report, done,
        total, delay, cost). Cancel stops the search at its next inner fit.
    ``fit/build_model`` (BuildModel): goal and result as ``fit/limit_cycle_model``; feedback
        per bag read. Cancel stops before the table is written.

Concurrency: each service has its own mutually exclusive callback group and ``main`` spins a
``MultiThreadedExecutor``, so a fit that takes seconds occupies one executor thread while
parameters, progress and other services stay live; fit requests are served one at a time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from diagnostic_msgs.msg import DiagnosticArray
from psr_interfaces.action import BuildModel, Identify
from psr_interfaces.srv import BuildLimitCycleModel, FitDerivatives
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import MultiThreadedExecutor

from psr_ros.core.derivatives.delay_search import identify, model_from_config
from psr_ros.core.derivatives.records import load_record
from psr_ros.core.derivatives.results import (
    IdentificationOptions,
    Progress,
    ProgressCallback,
)
from psr_ros.core.rig.config import load_rig_config
from psr_ros.errors import InputError, PsrError
from psr_ros.nodes.common import (
    DIAGNOSTICS,
    FIT_BUILD_MODEL,
    FIT_DERIVATIVES,
    FIT_IDENTIFY,
    FIT_LIMIT_CYCLE_MODEL,
    ParameterizedNode,
    ParameterSpec,
    run_node,
)
from psr_ros.nodes.diagnostics import OK, WARN, StatusBuilder
from psr_ros.paths import confined_output

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from psr_ros.core.derivatives.results import IdentificationResult
    from psr_ros.core.limit_cycle.builder import ModelBuild


_T = TypeVar('_T')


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
        ParameterSpec('diagnostics_period', 1.0, 'wall seconds between /diagnostics reports',
                      minimum=0.1),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs.pop('node_name', 'fit_node'), **kwargs)
        self._fit_group = MutuallyExclusiveCallbackGroup()
        self.create_service(FitDerivatives, FIT_DERIVATIVES, self._on_fit_derivatives,
                            callback_group=self._fit_group)
        self._identify_server = ActionServer(
            self, Identify, FIT_IDENTIFY, execute_callback=self._execute_identify,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            cancel_callback=lambda goal_handle: CancelResponse.ACCEPT,
            callback_group=self._fit_group)
        self._create_limit_cycle_service()
        self._busy = threading.Lock()
        self.last_result: IdentificationResult | None = None
        self._jobs = _JobLog()
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diagnostics_timer = self.create_timer(self.param('diagnostics_period'),
                                                    self.publish_diagnostics,
                                                    callback_group=MutuallyExclusiveCallbackGroup())

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if 'diagnostics_period' in changed:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(
                changed['diagnostics_period'], self.publish_diagnostics,
                callback_group=MutuallyExclusiveCallbackGroup())

    def diagnostics(self) -> DiagnosticArray:
        """What the node is doing, and how its last job ended."""
        jobs = self._jobs
        report = StatusBuilder(f'{self.get_name()}: fits', 'offline')
        running = ', '.join(sorted(jobs.running))
        if jobs.failing:
            report.summary(WARN, f'last job failed: {jobs.last_failure}')
        report.summary(OK, f'running {running}' if running else 'idle')
        report.extend([('running', running), ('jobs_done', jobs.done),
                       ('jobs_failed', jobs.failed), ('jobs_canceled', jobs.canceled),
                       ('last_failure', jobs.last_failure)])
        return report.array(self)

    def publish_diagnostics(self) -> None:
        self.diagnostics_pub.publish(self.diagnostics())

    def _create_limit_cycle_service(self) -> None:
        """The table build on its own group: a build and a fit run side by side."""
        group = MutuallyExclusiveCallbackGroup()
        self.create_service(BuildLimitCycleModel, FIT_LIMIT_CYCLE_MODEL,
                            self._on_build_limit_cycle_model, callback_group=group)
        self._build_server = ActionServer(
            self, BuildModel, FIT_BUILD_MODEL, execute_callback=self._execute_build_model,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            cancel_callback=lambda goal_handle: CancelResponse.ACCEPT, callback_group=group)

    def _failed(self, response: Any, service: str, error: Exception) -> Any:
        """Fill a failed response: a bad request is rejected, anything else is a bug."""
        self._jobs.failure(f'{service}: {error}')
        response.success = False
        if isinstance(error, PsrError):
            response.message = str(error)
            self.get_logger().warning(f'{service} rejected: {error}')
        else:
            response.message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(response.message)
        return response

    def _run_goal(self, goal_handle: ServerGoalHandle, action: str, result: Any,
                  work: Callable[[], _T]) -> _T | None:
        """An action's job: a cancel or a failure ends the goal (``result`` says why), None."""
        try:
            with self._jobs.job(action):
                value = work()
        except _Canceled as canceled:
            self._jobs.cancel()
            result.message = str(canceled)
            goal_handle.canceled()
            return None
        except Exception as error:  # a bug must not kill the server either; report it
            self._failed(result, action, error)
            goal_handle.abort()
            return None
        self._jobs.success()
        return value

    def _on_build_limit_cycle_model(
            self, request: BuildLimitCycleModel.Request,
            response: BuildLimitCycleModel.Response) -> BuildLimitCycleModel.Response:
        """Build the estimator's table from sweep bags (what `psr model build` does)."""
        try:
            with self._jobs.job(FIT_LIMIT_CYCLE_MODEL):
                output, build, n_bags = self._build_model(request)
        except Exception as error:  # a bug must not kill the service either; report it
            return self._failed(response, 'fit/limit_cycle_model', error)
        self._jobs.success()
        response.success, response.table_path = True, str(output)
        response.message = _build_message(build, n_bags)
        return response

    def _execute_build_model(self, goal_handle: ServerGoalHandle) -> BuildModel.Result:
        """The table build with feedback per bag read; cancel stops before writing."""
        result = BuildModel.Result()
        total = len(goal_handle.request.bag_paths)

        def step(stage: str, done: int) -> None:
            if goal_handle.is_cancel_requested:
                raise _Canceled(f'canceled by the {FIT_BUILD_MODEL} client at {stage}; no '
                                'table written')
            goal_handle.publish_feedback(BuildModel.Feedback(stage=stage, bags_read=done,
                                                             bags_total=total))

        built = self._run_goal(goal_handle, FIT_BUILD_MODEL, result,
                               lambda: self._build_model(goal_handle.request, step))
        if built is None:
            return result
        output, build, n_bags = built
        result.success, result.table_path = True, str(output)
        result.message = _build_message(build, n_bags)
        goal_handle.succeed()
        return result

    def _build_model(self, request: BuildLimitCycleModel.Request | BuildModel.Goal,
                     step: Callable[[str, int], None] | None = None,
                     ) -> tuple[Path, ModelBuild, int]:
        """Read the bags, build and write the table; ``step(stage, bags_read)`` reports."""
        from psr_ros.core.limit_cycle.builder import build_model_from_bags, write_table

        report = step or (lambda stage, done: None)
        if not request.bag_paths:
            raise InputError('bag_paths is empty: give one or more sweep bags')
        missing = [b for b in request.bag_paths if not Path(b).exists()]
        if missing:
            raise InputError(f'bag(s) not found: {", ".join(missing)}')
        output = confined_output(
            self.param('report_dir'), request.output_table,
            f'limit_cycle_{time.strftime("%Y%m%d-%H%M%S")}.yaml', field='output_table',
            suffixes=('.yaml', '.yml'), overwrite=request.overwrite)
        bags = list(request.bag_paths)
        build = build_model_from_bags(bags, on_stage=report)
        report('writing', len(bags))
        output.parent.mkdir(parents=True, exist_ok=True)
        write_table(build, output)
        return output, build, len(bags)

    # ---- fit/derivatives ----------------------------------------------------------------------

    def _on_fit_derivatives(self, request: FitDerivatives.Request,
                            response: FitDerivatives.Response) -> FitDerivatives.Response:
        with self._busy, self._jobs.job(FIT_DERIVATIVES):
            try:
                result, report = self._fit(request)
            except Exception as err:  # a bug must not kill the service either; report it
                return self._failed(response, 'fit/derivatives', err)
        self._jobs.success()
        _fill_fit(response, result, report)
        return response

    def _execute_identify(self, goal_handle: ServerGoalHandle) -> Identify.Result:
        """The identification with feedback per inner fit; cancel stops at the next one."""
        result = Identify.Result()

        def progress(p: Progress) -> None:
            if goal_handle.is_cancel_requested:
                raise _Canceled(f'canceled by the {FIT_IDENTIFY} client during the {p.stage} '
                                'stage; no report written')
            goal_handle.publish_feedback(Identify.Feedback(
                stage=p.stage, done=p.done, total=p.total, delay=p.delay, cost=p.cost,
                message=p.message))

        with self._busy:
            done = self._run_goal(goal_handle, FIT_IDENTIFY, result,
                                  lambda: self._fit(goal_handle.request, progress))
        if done is None:
            return result
        fit, report = done
        _fill_fit(result, fit, report)
        if fit.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    def _fit(self, request: FitDerivatives.Request | Identify.Goal,
             progress: ProgressCallback | None = None) -> tuple[IdentificationResult, Path]:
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
        result = identify(record, model, options, progress=progress)
        self.last_result = result
        if progress is not None:
            progress(Progress('report', 0, 1, result.delay, result.cost, 'writing the report'))
        folder = Path(str(self.param('report_dir'))) / (
            f'{Path(bag).name or "bag"}-{time.strftime("%Y%m%d-%H%M%S")}'
            f'-{int(time.time() * 1e3) % 1000:03d}')
        from psr_ros.figures.identification import save_identification_report

        report = save_identification_report(result, folder,
                                             figures=bool(self.param('write_figures')))
        return result, report


def _fill_fit(response: FitDerivatives.Response | Identify.Result,
              result: IdentificationResult, report: Path) -> None:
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


def _build_message(build: ModelBuild, n_bags: int) -> str:
    return (f'{len(build.rows_delta_e)} rows, {len(build.table.bifurcations)} bifurcations '
            f'from {n_bags} bag(s)')


@dataclass
class _JobLog:
    """What the node is running, and how its jobs ended (for /diagnostics)."""

    running: set[str] = field(default_factory=set)
    done: int = 0
    failed: int = 0
    canceled: int = 0
    last_failure: str = ''
    failing: bool = False   # the latest job to end failed

    @contextmanager
    def job(self, name: str) -> Iterator[None]:
        self.running.add(name)
        try:
            yield
        finally:
            self.running.discard(name)

    def success(self) -> None:
        self.done += 1
        self.failing = False

    def failure(self, text: str) -> None:
        self.failed += 1
        self.last_failure, self.failing = text, True

    def cancel(self) -> None:
        self.canceled += 1
        self.failing = False


class _Canceled(Exception):
    """The action client canceled the goal (raised out of a progress report)."""


class _RequestError(PsrError):
    """A request field is missing or unusable."""

    exit_code = 2


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run psr_ros fit_node``; returns the exit code."""
    return run_node(lambda: FitNode(), args,
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=3))


if __name__ == '__main__':
    raise SystemExit(main())
