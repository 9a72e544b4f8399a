"""The graph launcher: run a GraphSpec's nodes as supervised processes.

Each node runs in its own process group (so a terminal's Ctrl-C reaches the launcher only,
which then stops the nodes in order), with its output prefixed by `[name]` on the launcher's
stdout and kept whole in `<log_dir>/<name>.log`. A node that dies is restarted if its policy
allows; otherwise a required node's death stops the graph and the result names the node and
its last log lines.
"""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import yaml

from psr_ros.graph import GraphSpec, NodeSpec
from psr_ros.paths import executable_path

TAIL_LINES = 20
POLL_INTERVAL = 0.05
KILL_TIMEOUT = 2.0


@dataclass
class NodeOutcome:
    """How one node ended.

    Attributes:
        name: Node name.
        returncode: Last exit code (negative: killed by that signal); None if still running.
        restarts: Times it was restarted.
        tail: Its last output lines.
    """

    name: str
    returncode: int | None
    restarts: int
    tail: list[str]


@dataclass
class LaunchResult:
    """Outcome of a graph run.

    Attributes:
        success: True when the graph ended as asked (signal or an exit_ends_graph node) and
            every node exited cleanly.
        failed_node: The node whose death failed the graph, if any.
        message: One-line summary for the user.
        nodes: Per-node outcomes in start order.
        log_dir: Where the full logs are.
    """

    success: bool
    failed_node: str | None
    message: str
    nodes: list[NodeOutcome] = field(default_factory=list)
    log_dir: Path | None = None

    @property
    def exit_code(self) -> int:
        return 0 if self.success else 1


def node_command(node: NodeSpec, generated_dir: Path) -> list[str]:
    """The argv of a node: executable, arguments, then --ros-args with name and parameters."""
    command = [str(executable_path(node.package, node.executable)), *node.arguments]
    if not node.ros_args:
        return command
    # Always named: '' means the root, and a node left alone would take its own default /psr.
    command += ['--ros-args', '-r', f'__node:={node.name}', '-r', f'__ns:=/{node.namespace}']
    for parameters_file in node.parameters:
        command += ['--params-file', parameters_file]
    if node.overrides:
        # A generated file keeps YAML typing (a string "1" stays a string) unlike `-p k:=v`.
        overrides_file = generated_dir / f'{node.name}.overrides.yaml'
        overrides_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': node.overrides}}))
        command += ['--params-file', str(overrides_file)]
    return command


class _Supervised:
    """A node's process, its output pump and its restart count."""

    def __init__(self, spec: NodeSpec, command: list[str], env: dict[str, str], log_dir: Path,
                 echo: IO[str] | None, echo_lock: threading.Lock) -> None:
        self.spec = spec
        self.command = command
        self.env = env
        self.log_path = log_dir / f'{spec.name}.log'
        self.echo = echo
        self.echo_lock = echo_lock
        self.tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
        self.restarts = 0
        self.process: subprocess.Popen[bytes] | None = None
        self.pump: threading.Thread | None = None
        self.last_returncode: int | None = None

    def start(self) -> None:
        log = self.log_path.open('ab')
        self.process = subprocess.Popen(
            self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self.pump = threading.Thread(target=self._pump, args=(self.process, log), daemon=True,
                                     name=f'log-{self.spec.name}')
        self.pump.start()

    def _pump(self, process: subprocess.Popen[bytes], log: IO[bytes]) -> None:
        assert process.stdout is not None
        prefix = f'[{self.spec.name}] '
        with log:
            for raw in iter(process.stdout.readline, b''):
                log.write(raw)
                log.flush()
                line = raw.decode(errors='replace').rstrip('\n')
                self.tail.append(line)
                if self.echo is not None:
                    with self.echo_lock:
                        self.echo.write(prefix + line + '\n')
                        self.echo.flush()

    def poll(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def signal(self, signum: int) -> None:
        if self.process is not None and self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signum)
            except ProcessLookupError:
                pass

    def finish_output(self) -> None:
        if self.pump is not None:
            self.pump.join(timeout=1.0)

    def outcome(self) -> NodeOutcome:
        returncode = self.poll()
        return NodeOutcome(self.spec.name, returncode if returncode is not None
                           else self.last_returncode, self.restarts, list(self.tail))


class GraphLauncher:
    """Start, supervise and stop the nodes of a graph.

    Args:
        graph: What to run.
        log_dir: Folder for per-node logs and generated parameter files.
        echo: Stream for the prefixed output of every node (None: logs only).
        base_env: Environment every node inherits (default: this process's).
    """

    def __init__(self, graph: GraphSpec, log_dir: Path, echo: IO[str] | None = sys.stdout,
                 base_env: dict[str, str] | None = None) -> None:
        self.graph = graph
        self.log_dir = Path(log_dir)
        self.echo = echo
        self._echo_lock = threading.Lock()
        self._stop_requested = threading.Event()
        self._nodes: list[_Supervised] = []
        self._base_env = dict(os.environ if base_env is None else base_env)

    def request_stop(self) -> None:
        """Ask the graph to shut down (safe from a signal handler or another thread)."""
        self._stop_requested.set()

    def _say(self, text: str) -> None:
        if self.echo is not None:
            with self._echo_lock:
                self.echo.write(f'[psr launch] {text}\n')
                self.echo.flush()

    def run(self) -> LaunchResult:
        """Start every node, supervise until a stop request or a fatal death, then stop all."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = {**self._base_env, **self.graph.env, 'PYTHONUNBUFFERED': '1'}
        for spec in self.graph.nodes:
            command = node_command(spec, self.log_dir)
            self._nodes.append(_Supervised(spec, command, {**env, **spec.env}, self.log_dir,
                                           self.echo, self._echo_lock))
        self._say(f'graph {self.graph.name}: starting {len(self._nodes)} nodes; '
                  f'logs in {self.log_dir}')
        for node in self._nodes:
            node.start()
        failure: tuple[_Supervised, int] | None = None
        finished_by: str | None = None
        while not self._stop_requested.is_set():
            for node in self._nodes:
                returncode = node.poll()
                if returncode is None or node.process is None:
                    continue
                node.last_returncode = returncode
                if self._may_restart(node, returncode):
                    node.finish_output()
                    node.restarts += 1
                    self._say(f'{node.spec.name} exited with code {returncode}; restart '
                              f'{node.restarts}/{node.spec.max_restarts}')
                    node.start()
                elif returncode == 0 and node.spec.exit_ends_graph:
                    finished_by = node.spec.name
                    self._stop_requested.set()
                elif node.spec.required:
                    failure = (node, returncode)
                    self._stop_requested.set()
                else:
                    self._say(f'{node.spec.name} (not required) exited with code {returncode}')
                    node.process = None
                if self._stop_requested.is_set():
                    break
            self._stop_requested.wait(POLL_INTERVAL)
        unclean = self._shutdown()
        outcomes = [node.outcome() for node in self._nodes]
        if failure is not None:
            node, returncode = failure
            tail = '\n'.join(f'    {line}' for line in node.tail) or '    (no output)'
            message = (f'node {node.spec.name} died with exit code {returncode}; last lines:\n'
                       f'{tail}\n  full log: {node.log_path}')
            return LaunchResult(False, node.spec.name, message, outcomes, self.log_dir)
        if unclean:
            return LaunchResult(False, None, f'graph stopped, but {", ".join(unclean)} did not '
                                f'exit cleanly (see {self.log_dir})', outcomes, self.log_dir)
        reason = f'{finished_by} finished' if finished_by else 'stop requested'
        return LaunchResult(True, None, f'graph {self.graph.name} stopped cleanly ({reason})',
                            outcomes, self.log_dir)

    def _may_restart(self, node: _Supervised, returncode: int) -> bool:
        policy = node.spec.restart
        wanted = policy == 'always' or (policy == 'on-failure' and returncode != 0)
        return wanted and node.restarts < node.spec.max_restarts

    def _shutdown(self) -> list[str]:
        """SIGINT every live node in reverse start order, escalate after the timeout.

        Returns:
            Names of nodes that had to be killed or exited with an error on SIGINT.
        """
        alive = [node for node in reversed(self._nodes) if node.poll() is None
                 and node.process is not None]
        for node in alive:
            node.signal(signal.SIGINT)
        unclean: list[str] = []
        for signum, timeout in ((None, self.graph.shutdown_timeout),
                                (signal.SIGTERM, KILL_TIMEOUT), (signal.SIGKILL, KILL_TIMEOUT)):
            if signum is not None:
                for node in alive:
                    if node.poll() is None:
                        unclean.append(node.spec.name)
                        self._say(f'{node.spec.name} ignored the stop; sending '
                                  f'{signal.Signals(signum).name}')
                        node.signal(signum)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and any(node.poll() is None for node in alive):
                time.sleep(POLL_INTERVAL)
            if all(node.poll() is not None for node in alive):
                break
        for node in alive:
            returncode = node.poll()
            # A node stopped by the SIGINT it was sent without handling it is not clean either.
            if returncode not in (0, None) and node.spec.name not in unclean:
                unclean.append(node.spec.name)
        for node in self._nodes:
            node.finish_output()
        return sorted(set(unclean))
