"""Rig pipeline at 1 kHz: emulator -> daq_node -> recorder + subscriber.

Measures the achieved sample rate at a subscriber, sequence gaps in the recorded bag, the
driver's frame-arrival-to-publish latency (p50/p99, from its diagnostics) and CPU per process.
Baseline in the same run: a bare reader process that decodes the same serial stream with no
ROS, so the driver's CPU is reported as a ratio against plain decoding.

    .venv/bin/python bench/bench_rig_pipeline.py [--duration 600] [--rig m2370_2dof]
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
TICKS = os.sysconf('SC_CLK_TCK')

BARE_READER = """
import sys, time, serial
from psr_ros.core.rig.link import RigLink, LinkSample
port = serial.serial_for_url(sys.argv[1], timeout=0.02)
link, n, end = RigLink(), 0, time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    n += sum(isinstance(e, LinkSample) for e in link.receive(port.read(max(1, port.in_waiting))))
print(n, link.stats.lost_samples, flush=True)
"""


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def wait_for_link(path: Path, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.is_symlink():
        if time.monotonic() > deadline:
            raise SystemExit(f'emulator did not create {path}')
        time.sleep(0.05)


def measure_bare(config: Path, duration: float, env: dict[str, str], tmp: Path) -> dict:
    """Rate and CPU share of a no-ROS decoder on the same emulator stream."""
    port = tmp / 'bare_rig'
    emulator = subprocess.Popen([str(BIN / 'rig_emulator'), str(config), '--port', str(port)],
                                env=env, stdout=subprocess.DEVNULL)
    try:
        wait_for_link(port)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.monotonic()
        output = subprocess.run([sys.executable, '-c', BARE_READER, str(port), str(duration)],
                                env=env, capture_output=True, text=True, timeout=duration + 60,
                                check=True).stdout
        elapsed = time.monotonic() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait(timeout=10)
    samples, lost = (int(x) for x in output.split())
    cpu = (after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime) / elapsed
    return {'rate': samples / elapsed, 'lost': lost, 'cpu': cpu}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=600.0, help='wall seconds (10 min)')
    parser.add_argument('--rig', default='m2370_2dof', help='rig config name (1 kHz: m2370_2dof)')
    args = parser.parse_args()
    config = REPO / 'config' / 'rigs' / f'{args.rig}.yaml'
    env = {**os.environ, 'ROS_DOMAIN_ID': str(60 + os.getpid() % 40),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})

    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from psr_interfaces.msg import RigSample

    from psr_ros.core.bag.columns import read_columns
    from psr_ros.nodes.common import SAMPLE_QOS

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        bare = measure_bare(config, min(args.duration, 60.0), env, tmp)
        port, bag = tmp / 'rig', tmp / 'bag'
        processes = {'rig_emulator': subprocess.Popen(
            [str(BIN / 'rig_emulator'), str(config), '--port', str(port)], env=env,
            stdout=subprocess.DEVNULL)}
        wait_for_link(port)
        processes['daq_node'] = subprocess.Popen(
            [str(BIN / 'daq_node'), '--ros-args', '-r', '__ns:=/psr', '-p', f'port:={port}',
             '-p', f'rig_config:={config}'], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        processes['recorder_node'] = subprocess.Popen(
            [str(BIN / 'recorder_node'), '--ros-args', '-r', '__ns:=/psr', '-p',
             f'output:={bag}', '-p', 'topics:=[/psr/rig/sample]'], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        rclpy.init()
        node = rclpy.create_node('bench_probe')
        received: list[int] = []
        latencies: list[tuple[float, float]] = []
        lateness: list[float] = []   # arrival minus header stamp, the clock mapping's median
        node.create_subscription(RigSample, '/psr/rig/sample', lambda m: received.append(m.seq),
                                 SAMPLE_QOS)

        def on_diagnostics(array: DiagnosticArray) -> None:
            values = {kv.key: kv.value for kv in array.status[0].values}
            if values.get('publish_latency_p99_ms', 'n/a') != 'n/a':
                latencies.append((float(values['publish_latency_p50_ms']),
                                  float(values['publish_latency_p99_ms'])))
            if values.get('clock_arrival_minus_stamp_p50_ms', 'n/a') != 'n/a':
                lateness.append(float(values['clock_arrival_minus_stamp_p50_ms']))

        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        warm = time.monotonic() + 30
        while not received and time.monotonic() < warm:
            rclpy.spin_once(node, timeout_sec=0.1)
        cpu_start = {name: cpu_seconds(p.pid) for name, p in processes.items()}
        first = len(received)
        start = time.monotonic()
        while time.monotonic() - start < args.duration:
            rclpy.spin_once(node, timeout_sec=0.05)
        elapsed = time.monotonic() - start
        cpu = {name: (cpu_seconds(p.pid) - cpu_start[name]) / elapsed
               for name, p in processes.items()}
        count = len(received) - first
        for name in ('recorder_node', 'daq_node', 'rig_emulator'):
            processes[name].send_signal(signal.SIGINT)
            processes[name].wait(timeout=20)
        node.destroy_node()
        rclpy.shutdown()
        columns = read_columns(bag)
        seq = columns.seq.astype(np.int64)
        gaps = int(np.sum(np.diff(seq) - 1))
        p50 = float(np.median([a for a, _ in latencies])) if latencies else float('nan')
        p99 = float(np.median([b for _, b in latencies])) if latencies else float('nan')
        p99_worst = float(np.max([b for _, b in latencies])) if latencies else float('nan')
        print(f'rig {args.rig}, {elapsed:.0f} s wall')
        print(f'{"quantity":<44}{"value":>14}')
        print(f'{"subscriber rate (Hz)":<44}{count / elapsed:>14.1f}')
        print(f'{"bare decoder rate, same stream (Hz)":<44}{bare["rate"]:>14.1f}')
        print(f'{"recorded samples":<44}{len(seq):>14d}')
        print(f'{"sequence gaps in the bag (samples)":<44}{gaps:>14d}')
        print(f'{"arrival->publish p50 (ms, median of 1 s)":<44}{p50:>14.3f}')
        print(f'{"arrival->publish p99 (ms, median of 1 s)":<44}{p99:>14.3f}')
        print(f'{"arrival->publish p99 (ms, worst 1 s window)":<44}{p99_worst:>14.3f}')
        late = float(lateness[-1]) if lateness else float('nan')
        print(f'{"arrival-header stamp p50 (ms, clock window)":<44}{late:>14.3f}')
        for name, share in cpu.items():
            print(f'{"CPU " + name + " (% of a core)":<44}{100 * share:>14.1f}')
        print(f'{"CPU bare decoder (% of a core)":<44}{100 * bare["cpu"]:>14.1f}')
        print(f'{"daq_node CPU / bare decoder CPU":<44}{cpu["daq_node"] / bare["cpu"]:>14.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
