"""Benchmark: EstimatorNode latency at 1 kHz against a pass-through node doing no model work.

Not a test. Two measurements, each with its baseline in the same run:

1. In-process callback: the node's subscription callback called directly with RigSamples of a
   stream on the 6.4-deg cycle at delta_e = -20 deg (sample received -> estimate published,
   no executor, no DDS). Baseline: a callback that copies the sample into a ModelEstimate and
   publishes it.
2. Two processes over DDS: this process publishes RigSamples at the rate (sleep-to-deadline
   thread) and receives the estimates; the node under test runs in a child process with the
   executor of ``run_node``. Latency = estimate received - sample published, both on this
   process's monotonic clock. Baseline: the pass-through node in the same child set-up.

The differences (estimator - pass-through) are the model's cost. CPU is the child's
user + system time over the measured window, in % of one core.

Run: ``.venv/bin/python bench/bench_estimator_node.py [--rate 1000] [--duration 5]
[--callbacks 5000]``.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rclpy
from psr_interfaces.msg import ModelEstimate, RigSample
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from psr_ros.core.limit_cycle.model import simulate
from psr_ros.core.limit_cycle.table import load_table
from psr_ros.nodes.common import ESTIMATOR_ESTIMATE, RIG_SAMPLE, SAMPLE_QOS, run_node
from psr_ros.nodes.estimator_node import EstimatorNode

REPO = Path(__file__).resolve().parents[1]
TABLE = REPO / 'config' / 'models' / 'hawk_table1.yaml'
NAMESPACE = '/psr_bench'
DELTA_E = math.radians(-20.0)
WARMUP = 500


class PassThroughNode(Node):
    """Baseline: republish each sample as a ModelEstimate without any model work."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__('estimator', **kwargs)
        self._out = ModelEstimate()
        self.estimate_pub = self.create_publisher(ModelEstimate, ESTIMATOR_ESTIMATE, SAMPLE_QOS)
        self.create_subscription(RigSample, RIG_SAMPLE, self._on_sample, SAMPLE_QOS)

    def _on_sample(self, sample: RigSample) -> None:
        out = self._out
        out.header.stamp = sample.header.stamp
        out.header.frame_id = sample.header.frame_id
        out.theta = sample.theta
        out.q = sample.q
        out.delta_e = sample.delta_e
        self.estimate_pub.publish(out)


def samples(rate: float, n: int, t0_ns: int = 0) -> list[RigSample]:
    """n samples on the 6.4-deg cycle at -20 deg, stamped t0 + k / rate."""
    dt = 1.0 / rate
    table = load_table(TABLE)
    trim = float(table.parameters_at(DELTA_E).theta_trim[0])
    sim = simulate(table, trim + math.radians(6.4), 0.0, DELTA_E, dt, n - 1)
    out = []
    for k in range(n):
        msg = RigSample(seq=k, theta=float(sim.theta[k]), q=float(sim.q[k]), delta_e=DELTA_E,
                        delta_e_cmd=DELTA_E, airspeed=20.0)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t0_ns + round(k * dt * 1e9),
                                                               1_000_000_000)
        out.append(msg)
    return out


def percentiles(values_s: list[float] | np.ndarray, scale: float) -> tuple[float, float, float]:
    v = np.asarray(values_s) * scale
    if v.size == 0:
        return math.nan, math.nan, math.nan
    return float(np.percentile(v, 50)), float(np.percentile(v, 99)), float(v.max())


# -- 1. in-process callback ----------------------------------------------------------------


def callback_cost(node_factory: Callable[[Context], Node], stream: list[RigSample]) -> list[float]:
    """Seconds per subscription callback (sample in -> estimate published)."""
    context = Context()
    rclpy.init(context=context, domain_id=_domain() + 1)
    try:
        node = node_factory(context)
        callback = node._on_sample
        durations = []
        for i, msg in enumerate(stream):
            start = time.perf_counter()
            callback(msg)
            if i >= WARMUP:
                durations.append(time.perf_counter() - start)
        node.destroy_node()
        return durations
    finally:
        context.try_shutdown()


# -- 2. two processes ----------------------------------------------------------------------


def _domain() -> int:
    return int(os.environ.get('BENCH_ROS_DOMAIN_ID', 90 + os.getpid() % 8))


def _cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def across_processes(kind: str, rate: float, duration: float) -> dict[str, float]:
    """Run the node `kind` in a child; drive it at `rate` for `duration` s."""
    n = WARMUP + int(rate * duration)
    stream = samples(rate, n)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(_domain()),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    child = subprocess.Popen(
        [sys.executable, __file__, '--serve', kind, '--ros-args',
         '-r', f'__ns:={NAMESPACE}', '--log-level', 'warn'], env=env,
        stderr=(log := tempfile.TemporaryFile(mode='w+')))
    context = Context()
    rclpy.init(context=context, domain_id=_domain())
    node = Node('bench_driver', context=context, namespace=NAMESPACE)
    spin = SingleThreadedExecutor(context=context)
    spin.add_node(node)
    sent_ns = np.zeros(n, dtype=np.int64)
    received_ns = np.zeros(n, dtype=np.int64)
    period_ns = round(1e9 / rate)

    def on_estimate(msg: ModelEstimate) -> None:
        now = time.perf_counter_ns()
        k = round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / period_ns)
        if 0 <= k < n:
            received_ns[k] = now

    publisher = node.create_publisher(RigSample, RIG_SAMPLE, SAMPLE_QOS)
    node.create_subscription(ModelEstimate, ESTIMATOR_ESTIMATE, on_estimate, SAMPLE_QOS)
    try:
        deadline = time.monotonic() + 30.0
        while (publisher.get_subscription_count() == 0
               or node.count_publishers(f'{NAMESPACE}/{ESTIMATOR_ESTIMATE}') == 0):
            if time.monotonic() > deadline or child.poll() is not None:
                log.seek(0)
                raise RuntimeError(f'{kind} node did not come up:\n{log.read()}')
            spin.spin_once(timeout_sec=0.05)
        spin.spin_once(timeout_sec=0.5)
        cpu = {}

        def drive() -> None:
            start = time.perf_counter_ns()
            for k, msg in enumerate(stream):
                if k == WARMUP:
                    cpu['start'] = (_cpu_seconds(child.pid), time.monotonic())
                target = start + k * period_ns
                while (wait := target - time.perf_counter_ns()) > 0:
                    time.sleep(wait * 1e-9 if wait > 200_000 else 0)
                sent_ns[k] = time.perf_counter_ns()
                publisher.publish(msg)
            cpu['end'] = (_cpu_seconds(child.pid), time.monotonic())

        driver = threading.Thread(target=drive, daemon=True)
        driver.start()
        while driver.is_alive():
            spin.spin_once(timeout_sec=0.01)
        drain = time.monotonic() + 2.0
        while time.monotonic() < drain and np.count_nonzero(received_ns[WARMUP:]) < n - WARMUP:
            spin.spin_once(timeout_sec=0.01)
    finally:
        child.terminate()
        node.destroy_node()
        spin.shutdown()
        context.try_shutdown()
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            print(f'   ({kind} child ignored SIGTERM for 10 s: killed)', file=sys.stderr)
            child.kill()
            child.wait()
        log.close()   # the child's stderr: shown only if it failed to come up
    got = received_ns[WARMUP:] > 0
    latency = (received_ns[WARMUP:][got] - sent_ns[WARMUP:][got]) * 1e-9
    (c0, w0), (c1, w1) = cpu['start'], cpu['end']
    p50, p99, worst = percentiles(latency, 1e3)
    return {'received': int(got.sum()), 'lost': int((~got).sum()), 'p50': p50, 'p99': p99,
            'max': worst, 'cpu': 100.0 * (c1 - c0) / (w1 - w0)}


# -- child ---------------------------------------------------------------------------------


def serve(kind: str, ros_args: list[str]) -> int:
    # run_node's SingleThreadedExecutor, as the real executable. (rclpy.experimental's
    # EventsExecutor under run_node was tried: it spun at 100 % CPU, delivered nothing and
    # ignored SIGTERM.)
    factory: Callable[[], Node] = EstimatorNode if kind == 'estimator' else PassThroughNode
    return run_node(factory, ros_args)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=1000.0, help='sample rate, Hz')
    parser.add_argument('--duration', type=float, default=5.0, help='seconds per DDS run')
    parser.add_argument('--callbacks', type=int, default=5000,
                        help='in-process callbacks per variant')
    parser.add_argument('--serve', choices=('estimator', 'passthrough'), help=argparse.SUPPRESS)
    args, _ = parser.parse_known_args()   # the rest are --ros-args for a child
    if args.serve:
        return serve(args.serve, sys.argv)

    rate = args.rate
    table = str(TABLE)
    stream = samples(rate, WARMUP + args.callbacks)
    print(f'estimator node vs pass-through at {rate:g} Hz, on the 6.4-deg cycle at delta_e '
          f'-20 deg; {os.cpu_count()} cores\n')
    base = callback_cost(lambda c: PassThroughNode(context=c), stream)
    est = callback_cost(lambda c: EstimatorNode(
        context=c, parameter_overrides=[Parameter('table', value=table)]), stream)
    b, e = percentiles(base, 1e6), percentiles(est, 1e6)
    print(f'1. in-process callback, sample in -> estimate published ({len(base)} samples, us)')
    print(f'   {"variant":<14}{"p50":>9}{"p99":>9}{"max":>9}')
    print(f'   {"pass-through":<14}{b[0]:>9.1f}{b[1]:>9.1f}{b[2]:>9.1f}')
    print(f'   {"estimator":<14}{e[0]:>9.1f}{e[1]:>9.1f}{e[2]:>9.1f}')
    print(f'   {"difference":<14}{e[0] - b[0]:>9.1f}{e[1] - b[1]:>9.1f}{"":>9}')
    print(f'   estimator p99 {e[1] / 1e3:.3f} ms: goal < 1 ms {"met" if e[1] < 1e3 else "MISSED"}; '
          f'budget used at {rate:g} Hz: {e[0] * rate / 1e4:.1f} % of a core (p50)\n')

    runs = {kind: across_processes(kind, rate, args.duration)
            for kind in ('passthrough', 'estimator')}
    print(f'2. two processes over DDS, publish -> estimate received ({args.duration:g} s at '
          f'{rate:g} Hz, ms)')
    print(f'   {"variant":<14}{"received":>9}{"lost":>6}{"p50":>8}{"p99":>8}{"max":>8}'
          f'{"cpu %":>8}')
    for kind, r in runs.items():
        print(f'   {kind:<14}{r["received"]:>9}{r["lost"]:>6}{r["p50"]:>8.3f}{r["p99"]:>8.3f}'
              f'{r["max"]:>8.2f}{r["cpu"]:>8.1f}')
    d = {k: runs['estimator'][k] - runs['passthrough'][k] for k in ('p50', 'p99', 'cpu')}
    print(f'   {"difference":<14}{"":>9}{"":>6}{d["p50"]:>8.3f}{d["p99"]:>8.3f}{"":>8}'
          f'{d["cpu"]:>8.1f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
