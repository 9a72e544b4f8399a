"""Launch-free ROS 2 test harness: a private context, a unique domain, spin-until helpers."""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

# Domains 0 (everyone's default) and the top of the range are never used. Each pytest worker
# process draws from its own slice so parallel runs on a shared machine do not cross-talk.
_DOMAIN_FIRST, _DOMAIN_SLICE, _SLICES = 10, 20, 10
_domain_counter = itertools.count()


def next_domain_id() -> int:
    """A ROS domain id not used by any other test of this run (nor, most likely, of another)."""
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0').lstrip('gw') or '0'
    slice_index = (int(worker) + os.getpid()) % _SLICES
    return _DOMAIN_FIRST + slice_index * _DOMAIN_SLICE + next(_domain_counter) % _DOMAIN_SLICE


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
        self.probe = self.add(Node('test_probe', context=self.context))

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
