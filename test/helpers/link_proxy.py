"""A TCP proxy between daq_node and the rig emulator that breaks the link on demand.

The fault-matrix tests put it between `socket://` URLs: it can mute either direction (a cable
whose one wire broke), cut both while keeping the sockets open (a dead cable the host cannot
see), drop the connection (an unplugged USB link), and drop chosen frame types in either
direction. It also decodes everything the rig sends, muted or not, so a test can tell when
the rig itself disarmed, independently of what the host saw.
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from psr_ros.core.rig import protocol as p

REPO = Path(__file__).resolve().parents[2]


@dataclass
class ProxyFaults:
    """What the proxy does to the traffic now (set these from the test thread)."""

    mute_to_rig: bool = False
    mute_to_host: bool = False
    refuse_connections: bool = False
    drop_to_rig: Callable[[p.Message], bool] | None = None
    drop_to_host: Callable[[p.Message], bool] | None = None


@dataclass
class RigTimeline:
    """Status bits of every sample the rig sent, with the wall time the proxy saw it."""

    wall: list[float] = field(default_factory=list)
    status: list[int] = field(default_factory=list)

    def first(self, predicate: Callable[[int], bool], after: float) -> float | None:
        """Wall time of the first sample after `after` whose status satisfies `predicate`."""
        for t, s in zip(list(self.wall), list(self.status)):
            if t >= after and predicate(s):
                return t
        return None

    def any_after(self, predicate: Callable[[int], bool], after: float) -> bool:
        return self.first(predicate, after) is not None


class LinkProxy:
    """Forwards one host connection at a time to `upstream` (HOST, PORT)."""

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.faults = ProxyFaults()
        self.timeline = RigTimeline()
        self.dropped: dict[str, int] = {}
        self.server = socket.create_server(('127.0.0.1', 0))
        self.url = f'socket://127.0.0.1:{self.server.getsockname()[1]}'
        self._client: socket.socket | None = None
        self._rig: socket.socket | None = None
        self._to_rig, self._to_host = p.FrameDecoder(), p.FrameDecoder()
        self._drop_request: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='link-proxy', daemon=True)
        self._thread.start()

    def disconnect(self, host_only: bool = False) -> None:
        """Drop the connection: both ends see it go, or only the host (the rig side stays
        connected, as behind a serial bridge that cannot tell the rig)."""
        self._drop_request = 'host' if host_only else 'both'

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.close()

    def _count(self, key: str) -> None:
        self.dropped[key] = self.dropped.get(key, 0) + 1

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._drop_request is not None:
                self._drop(rig_too=self._drop_request == 'both')
                self._drop_request = None
            sockets = [s for s in (self.server if self._client is None else None,
                                   self._client, self._rig) if s is not None]
            readable = select.select(sockets, [], [], 0.01)[0]
            try:
                if self.server in readable:
                    self._accept()
                if self._client is not None and self._client in readable:
                    data = self._client.recv(65536)
                    if not data:
                        self._drop(rig_too=True)
                        continue
                    out = self._filter(self._to_rig, data, self.faults.drop_to_rig, 'to_rig')
                    if out and not self.faults.mute_to_rig and self._rig is not None:
                        self._rig.sendall(out)
                if self._rig is not None and self._rig in readable:
                    data = self._rig.recv(65536)
                    if not data:
                        self._drop(rig_too=True)
                        continue
                    out = self._filter(self._to_host, data, self.faults.drop_to_host,
                                       'to_host', observe=True)
                    if out and not self.faults.mute_to_host and self._client is not None:
                        self._client.sendall(out)
            except OSError:
                self._drop(rig_too=True)
        self._drop(rig_too=True)

    def _accept(self) -> None:
        client, _ = self.server.accept()
        if self.faults.refuse_connections:
            client.close()
            return
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self._to_rig = p.FrameDecoder()
        if self._rig is None:
            self._rig = socket.create_connection(self.upstream)
            self._rig.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._to_host = p.FrameDecoder()

    def _filter(self, decoder: p.FrameDecoder, data: bytes,
                drop: Callable[[p.Message], bool] | None, direction: str,
                observe: bool = False) -> bytes:
        out = bytearray()
        now = time.monotonic()
        for k, frame in enumerate(decoder.feed(data)):
            message = frame.decode()
            if observe and isinstance(message, p.Sample):
                # One read often holds several samples; a nanosecond apart, they keep their
                # order in time, so the armed samples before a disarm in the same read do not
                # count as "after" it.
                self.timeline.wall.append(now + k * 1e-9)
                self.timeline.status.append(message.status)
            if drop is not None and drop(message):
                self._count(f'{direction}:{type(message).__name__}')
                continue
            out += frame.encode()
        return bytes(out)

    def _drop(self, rig_too: bool) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if rig_too and self._rig is not None:
            self._rig.close()
            self._rig = None


class TcpEmulator:
    """The rig emulator as a child process serving TCP on an ephemeral loopback port."""

    def __init__(self, config: Path, time_scale: float = 4.0, seed: int = 3) -> None:
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'psr_ros.emulator', str(config), '--tcp', '127.0.0.1:0',
             '--time-scale', str(time_scale), '--seed', str(seed)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        marker = 'socket://127.0.0.1:'
        assert marker in line, f'emulator did not start: {line}'
        self.address = ('127.0.0.1', int(line.split(marker)[1].split()[0].rstrip(')')))
        # Keep reading its output, so a chatty emulator never blocks on a full pipe.
        threading.Thread(target=self.process.stdout.read, daemon=True).start()

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            self.process.wait(timeout=10)


FAULT_TIMINGS: dict[str, tuple[float | None, float | None]] = {}
"""Fault name -> (host-side, rig-side) seconds from the fault to a disarmed rig."""
