"""What every psr_ros node shares: declared parameters, QoS profiles, topic names, main()."""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

DEFAULT_NAMESPACE = 'psr'
"""Namespace of a node started alone (``ros2 run``); ``-r __ns:=/other`` still wins."""

# Topic and service names, relative to the node's namespace (default /psr).
RIG_SAMPLE = 'rig/sample'
RIG_JOINT_STATES = 'rig/joint_states'
TAILPLANE_COMMAND = 'tailplane/command'
ESTIMATOR_ESTIMATE = 'estimator/estimate'
SWEEP_STATUS = 'sweep/status'
SWEEP_POINTS = 'sweep/points'
RIG_ARM = 'rig/arm'
RIG_ESTOP = 'rig/estop'
RIG_RESET_ESTOP = 'rig/reset_estop'
SWEEP_START = 'sweep/start'
SWEEP_ABORT = 'sweep/abort'
SWEEP_RUN = 'sweep/run'
FIT_IDENTIFY = 'fit/identify'
FIT_BUILD_MODEL = 'fit/build_model'
FIT_DERIVATIVES = 'fit/derivatives'
FIT_LIMIT_CYCLE_MODEL = 'fit/limit_cycle_model'
DIAGNOSTICS = '/diagnostics'
SPIN_PERIOD = 0.1  # s; the longest a stop request waits for the spin loop

# Rig samples: reliable with a deep queue, so a recorder that stalls for a few seconds at
# 1 kHz loses nothing (a depth-10 reliable queue was seen to drop under CPU starvation).
SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Commands and status: reliable, shallow; only the latest matters.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE)
# Results of a run (continuation points): reliable and kept for late joiners, so a recorder
# or a plot that subscribes after the first points (discovery under load) still gets them.
RESULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Mirrors for plotting tools: best effort, never back-pressure the driver.
MIRROR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.BEST_EFFORT)


INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1  # the span of an integer parameter


@dataclass(frozen=True)
class ParameterSpec:
    """A declared parameter: default, description, optional range, choices and check.

    The spec is the one source of a parameter: the node declares it from here, and the README
    tables are generated from it (tools/parameter_docs.py).

    Attributes:
        name: Parameter name.
        default: Default value (its type is the parameter's type).
        description: What it means, with its unit.
        minimum: Lower bound for numbers (inclusive), or None.
        maximum: Upper bound for numbers (inclusive), or None.
        read_only: Fixed after start-up (the documentation says so).
        choices: For strings: the only accepted values (empty: any string).
        check: Extra validation: returns an error text, or None when the value is fine.

    Raises:
        ValueError: The spec contradicts itself (a default outside its range or choices,
            fractional bounds on an integer, choices on a non-string).
    """

    name: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()
    check: Callable[[Any], str | None] | None = None

    def __post_init__(self) -> None:
        # A contradictory spec would only show when an operator sets a value: fail at import.
        if self.choices and not isinstance(self.default, str):
            raise ValueError(f'parameter {self.name}: choices need a string default')
        if self._is_integer:
            for bound in (self.minimum, self.maximum):
                if bound is not None and bound != int(bound):
                    raise ValueError(f'parameter {self.name}: integer bound {bound} is not an '
                                     'integer')
        # Not `check`: it may read files (a rig config) that need not exist at import.
        problem = self._declared_problem(self.default)
        if problem:
            raise ValueError(f'parameter {self.name}: the default is invalid: {problem}')

    @property
    def _is_integer(self) -> bool:
        return isinstance(self.default, int) and not isinstance(self.default, bool)

    @property
    def documentation(self) -> str:
        """The description with the choices and the read-only note, as users read it."""
        text = self.description
        if self.choices:
            text += f'; one of: {", ".join(self.choices)}'
        if self.read_only:
            text += '; read-only: set at start-up'
        return text

    def descriptor(self) -> ParameterDescriptor:
        descriptor = ParameterDescriptor(description=self.documentation,
                                         read_only=self.read_only)
        bounded = self.minimum is not None or self.maximum is not None
        if isinstance(self.default, float) and bounded:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(self.minimum if self.minimum is not None else -sys.float_info.max),
                to_value=float(self.maximum if self.maximum is not None else sys.float_info.max),
                step=0.0)]
        elif self._is_integer and bounded:
            descriptor.integer_range = [IntegerRange(
                from_value=int(self.minimum) if self.minimum is not None else INT64_MIN,
                to_value=int(self.maximum) if self.maximum is not None else INT64_MAX,
                step=1)]
        if self.choices:
            # ROS descriptors have no enumeration field; free text is the convention.
            descriptor.additional_constraints = f'one of: {", ".join(self.choices)}'
        return descriptor

    def problem(self, value: Any) -> str | None:
        """Why `value` is unacceptable, or None."""
        problem = self._declared_problem(value)
        if problem is None and self.check is not None:
            problem = self.check(value)
        return problem

    def _declared_problem(self, value: Any) -> str | None:
        """What the range and the choices refuse in `value`, or None."""
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.minimum is not None and value < self.minimum:
                return f'{self.name} = {value} is below the minimum {self.minimum}'
            if self.maximum is not None and value > self.maximum:
                return f'{self.name} = {value} is above the maximum {self.maximum}'
        if self.choices and value not in self.choices:
            return f'{self.name} = {value!r} is not one of: {", ".join(self.choices)}'
        return None


class ParameterizedNode(Node):
    """A Node whose parameters are declared from specs and validated on every change.

    Subclasses list PARAMETERS and may override `on_parameters_changed` to apply new values.
    A node created without a namespace lives in DEFAULT_NAMESPACE, so the names of one started
    alone match the graph's (/psr/rig/sample, ...).
    Initial values that fail validation raise ValueError at start-up, naming the parameter.
    """

    PARAMETERS: Sequence[ParameterSpec] = ()

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        # rcl applies a __ns remapping over this default, as for any ROS 2 node.
        kwargs.setdefault('namespace', DEFAULT_NAMESPACE)
        super().__init__(node_name, **kwargs)
        self._specs = {spec.name: spec for spec in self.PARAMETERS}
        for spec in self.PARAMETERS:
            self.declare_parameter(spec.name, spec.default, spec.descriptor())
        for spec in self.PARAMETERS:
            problem = spec.problem(self.get_parameter(spec.name).value)
            if problem:
                raise ValueError(f'{self.get_name()}: parameter {problem}')
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def param(self, name: str) -> Any:
        """Current value of a declared parameter."""
        return self.get_parameter(name).value

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            if spec is None:
                continue
            problem = spec.problem(parameter.value)
            if problem is None:
                problem = self.check_parameter(parameter.name, parameter.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        self.on_parameters_changed({p.name: p.value for p in parameters})

    def check_parameter(self, name: str, value: Any) -> str | None:
        """Node-specific validation of a new value; returns an error text or None."""
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        """Apply accepted parameter changes (called after validation succeeded)."""


def diagnostic_array(node: Node, status: DiagnosticStatus,
                     values: Iterable[tuple[str, object]]) -> DiagnosticArray:
    """One /diagnostics report: `status` with its key/value pairs, stamped with node time."""
    status.values = [KeyValue(key=key, value=str(value)) for key, value in values]
    array = DiagnosticArray(status=[status])
    array.header.stamp = node.get_clock().now().to_msg()
    return array


async def sleep_async(node: Node, seconds: float) -> None:
    """Yield to the executor for `seconds` (a coroutine callback waiting without blocking it).

    The waiting coroutine holds its own callback group, so the timer that wakes it gets a group
    of its own; the coroutine's callback must not be in the node's default group either, or
    every other default-group callback waits with it.
    """
    done: Future = Future()
    timer = node.create_timer(seconds, lambda: done.done() or done.set_result(None),
                              callback_group=ReentrantCallbackGroup())
    try:
        await done
    finally:
        node.destroy_timer(timer)


async def wait_until_async(node: Node, predicate: Callable[[], bool], timeout: float,
                           poll: float = 0.01) -> bool:
    """Poll `predicate` without blocking the executor; returns it after at most `timeout` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return predicate()
        await sleep_async(node, poll)
    return True


def events_executor() -> Executor:
    """rclpy's EventsExecutor, for the nodes that take every rig sample.

    SingleThreadedExecutor rebuilds its wait set in Python for every callback: about 0.4 ms
    of CPU a message, half a core at a 1200 Hz sample stream, where the EventsExecutor
    (callbacks dispatched from C++) takes 0.07 ms raw and 0.15 ms deserialized
    (bench/bench_executors.py). Still marked experimental in Jazzy; used by the nodes whose
    entities it covers (subscriptions, timers, services, the lifecycle).
    """
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None,
             executor_factory: Callable[[], Executor] = SingleThreadedExecutor) -> int:
    """The body of every node's main(): init, spin, clean shutdown on Ctrl-C or SIGTERM.

    SIGINT and SIGTERM only set a flag that the spin loop checks every SPIN_PERIOD: rclpy's
    own handlers shut the context down under a running executor, which then fails in whatever
    it was doing (a take, a wait set) instead of stopping.

    Returns:
        0 on a requested shutdown, 1 if the node could not start (the reason is logged).
    """
    rclpy.init(args=None if args is None else list(args),
               signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    node: Node | None = None
    try:
        try:
            node = factory()
        except (ValueError, OSError, ParameterException) as error:
            rclpy.logging.get_logger('psr_ros').fatal(str(error))
            return 1
        executor = executor_factory()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
