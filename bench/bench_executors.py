"""Subscriber CPU per rig sample: rclpy's SingleThreadedExecutor against its EventsExecutor.

A publisher process sends RigSamples at ``--rate`` (the demo's 12x Hawk stream is 1200 Hz)
with the rig sample QoS; a subscriber process spins one executor, raw (as the recorder) or
deserializing (as the estimator and the sweep manager), and reports its CPU time over
``--seconds``. The SingleThreadedExecutor is the baseline of the same run; the result is the
ratio. Run: .venv/bin/python bench/bench_executors.py [--rate 1200] [--seconds 10].
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TOPIC = '/bench/rig/sample'


def _publish(rate: float) -> None:
    import rclpy
    from psr_interfaces.msg import RigSample

    from psr_ros.nodes.common import SAMPLE_QOS

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    publisher = node.create_publisher(RigSample, TOPIC, SAMPLE_QOS)
    message, start, i = RigSample(), time.monotonic(), 0
    while True:
        i += 1
        message.seq = i
        publisher.publish(message)
        delay = start + i / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def _subscribe(executor_name: str, raw: bool, seconds: float) -> None:
    import rclpy
    from psr_interfaces.msg import RigSample
    from rclpy.executors import SingleThreadedExecutor

    from psr_ros.nodes.common import SAMPLE_QOS, events_executor

    rclpy.init()
    node = rclpy.create_node('bench_subscriber')
    count = [0]

    def on_sample(_: object) -> None:
        count[0] += 1

    node.create_subscription(RigSample, TOPIC, on_sample, SAMPLE_QOS, raw=raw)
    executor = SingleThreadedExecutor() if executor_name == 'single' else events_executor()
    executor.add_node(node)

    def spin(duration: float) -> None:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)

    spin(3.0)   # discovery, and any backlog taken
    first, before = count[0], os.times()
    spin(seconds)
    after = os.times()
    cpu = after.user - before.user + after.system - before.system
    print(f'{cpu} {count[0] - first}', flush=True)
    os._exit(0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rate', type=float, default=1200.0, help='samples per second')
    parser.add_argument('--seconds', type=float, default=10.0, help='measured span, s')
    parser.add_argument('--role', choices=('publish', 'subscribe'), help=argparse.SUPPRESS)
    parser.add_argument('--executor', default='single', help=argparse.SUPPRESS)
    parser.add_argument('--raw', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == 'publish':
        _publish(args.rate)
        return 0
    if args.role == 'subscribe':
        _subscribe(args.executor, args.raw, args.seconds)
        return 0
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': os.environ.get('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))}
    me = [sys.executable, __file__, '--rate', str(args.rate), '--seconds', str(args.seconds)]
    publisher = subprocess.Popen([*me, '--role', 'publish'], env=env)
    try:
        print(f'{args.rate:g} RigSamples/s, {args.seconds:g} s measured per case')
        for raw in (True, False):
            costs = {}
            for executor in ('single', 'events'):
                out = subprocess.run([*me, '--role', 'subscribe', '--executor', executor]
                                     + (['--raw'] if raw else []), env=env, check=True,
                                     capture_output=True, text=True).stdout.split()
                cpu, received = float(out[0]), int(out[1])
                costs[executor] = cpu / max(received, 1)
                print(f'  {"raw" if raw else "deserialized":12s} {executor:7s} {received:6d} '
                      f'samples, {100 * cpu / args.seconds:5.1f} % CPU, '
                      f'{1e6 * costs[executor]:6.0f} us a sample')
            print(f'  {"raw" if raw else "deserialized":12s} EventsExecutor / '
                  f'SingleThreadedExecutor CPU per sample: {costs["events"] / costs["single"]:.2f}')
    finally:
        publisher.kill()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
