"""The rig emulator as a child process on a pseudo-terminal, and a daq_node connected to it."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from rclpy.parameter import Parameter

from helpers.ros_harness import RosHarness
from psr_ros.nodes.daq_node import DaqNode

REPO = Path(__file__).resolve().parents[2]
HAWK = REPO / 'config' / 'rigs' / 'hawk_1dof.yaml'
TIME_SCALE = 4.0


class Emulator:
    """The emulator as a child process serving a pty linked at `port`."""

    def __init__(self, port: Path, config: Path = HAWK, faults: str = 'none',
                 time_scale: float = TIME_SCALE) -> None:
        self.port, self.config, self.faults, self.time_scale = port, config, faults, time_scale
        self.process: subprocess.Popen[str] | None = None

    def start(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'psr_ros.emulator', str(self.config), '--port', str(self.port),
             '--time-scale', str(self.time_scale), '--faults', self.faults, '--seed', '3'],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 20
        while not self.port.is_symlink():
            assert self.process.poll() is None, self.process.communicate()[0]
            assert time.monotonic() < deadline, 'emulator did not create its port'
            time.sleep(0.05)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(timeout=10)


def make_node(ros: RosHarness, port: Path, config: Path = HAWK, **parameters: object) -> DaqNode:
    """A daq_node in the harness, on `port` with the rig config `config`."""
    overrides = [Parameter('port', value=str(port)), Parameter('rig_config', value=str(config))]
    overrides += [Parameter(name, value=value) for name, value in parameters.items()]
    node: DaqNode = ros.add(DaqNode(context=ros.context, parameter_overrides=overrides))
    return node
