"""Launch-free ROS 2 test harness: a private context, a unique domain, spin-until helpers."""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from numpy.typing import NDArray
from psr_interfaces.msg import RigSample
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from psr_ros.nodes.common import DEFAULT_NAMESPACE

# Domains 0 (everyone's default) and the top of the range are never used. A test holds an
# exclusive lock on its domain for as long as it runs, so two test runs on one machine (two
# checkouts, a developer and CI) never share a domain: a shared one lets one run's service
# calls (rig/arm!) reach the other run's nodes.
_DOMAIN_FIRST, _DOMAIN_COUNT = 10, 90
_LOCK_DIR = Path(tempfile.gettempdir()) / 'psr_ros_test_domains'
_domain_counter = itertools.count(os.getpid())


@contextlib.contextmanager
def reserved_domain() -> Iterator[int]:
    """A ROS domain id that no other test on this machine uses until the block ends."""
    _LOCK_DIR.mkdir(exist_ok=True)
    for _ in range(_DOMAIN_COUNT):
        domain = _DOMAIN_FIRST + next(_domain_counter) % _DOMAIN_COUNT
        handle = open(_LOCK_DIR / f'{domain}.lock', 'w')  # noqa: SIM115 - held for the block
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f'all {_DOMAIN_COUNT} test domains are in use on this machine')


@dataclass(frozen=True)
class ReceivedColumns:
    """RigSamples a test subscriber received, as the columns the sweep analyses read."""

    stamp: NDArray[np.float64]
    seq: NDArray[np.uint32]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    delta_e_cmd: NDArray[np.float64]
    status: NDArray[np.uint16]


def received_columns(samples: Sequence[RigSample]) -> ReceivedColumns:
    """Columns of received samples, stamped with the rig clock (``rig_stamp``)."""
    def column(field: str, dtype: type) -> Any:
        return np.array([getattr(m, field) for m in samples], dtype=dtype)

    return ReceivedColumns(
        stamp=np.array([m.rig_stamp.sec + m.rig_stamp.nanosec * 1e-9 for m in samples]),
        seq=column('seq', np.uint32), theta=column('theta', np.float64),
        q=column('q', np.float64), delta_e=column('delta_e', np.float64),
        delta_e_cmd=column('delta_e_cmd', np.float64), status=column('status', np.uint16))


class RosHarness:
    """Nodes in one private context, spun by one executor.

    Args:
        domain_id: ROS domain of the context.
    """

    def __init__(self, domain_id: int) -> None:
        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes: list[Node] = []
        # In the nodes' default namespace, so relative names reach them as in a graph.
        self.probe = self.add(Node('test_probe', namespace=DEFAULT_NAMESPACE, context=self.context))

    def add(self, node: Node) -> Any:
        """Put a node (created with `context=harness.context`) on the executor."""
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until `predicate()` is true or `timeout` seconds pass; returns the predicate."""
        deadline = time.monotonic() + timeout
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return predicate()
            self.executor.spin_once(timeout_sec=min(0.05, remaining))
        return True

    def spin_for(self, duration: float) -> None:
        """Spin for `duration` seconds."""
        self.spin_until(lambda: False, duration)

    def collect(self, msg_type: type, topic: str, depth: int = 1000,
                reliable: bool = True) -> list[Any]:
        """Subscribe the probe node to `topic`; returns the list the messages are appended to."""
        received: list[Any] = []
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self.probe.create_subscription(msg_type, topic, received.append, qos)
        return received

    def wait_for_messages(self, received: list[Any], count: int = 1, timeout: float = 10.0) -> bool:
        """Spin until `received` holds at least `count` messages."""
        return self.spin_until(lambda: len(received) >= count, timeout)

    def call(self, srv_type: type, name: str, request: Any, timeout: float = 10.0) -> Any:
        """Call a service from the probe node, spinning the executor meanwhile."""
        client = self.probe.create_client(srv_type, name)
        if not self.spin_until(client.service_is_ready, timeout):
            raise TimeoutError(f'service {name} did not appear within {timeout} s')
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout):
            raise TimeoutError(f'service {name} did not answer within {timeout} s')
        return future.result()

    def close(self) -> None:
        for node in self._nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        self.context.try_shutdown()
