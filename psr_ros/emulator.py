"""The rig emulator process: the physics twin behind a pseudo-terminal or a TCP port.

    psr rig emulate config/rigs/hawk_1dof.yaml --port /tmp/psr_rig [--time-scale 10]
    ros2 run psr_ros rig_emulator config/rigs/hawk_1dof.yaml --tcp 127.0.0.1:5760

It behaves like the rig's microcontroller (see docs/protocol.md): samples at the configured
rate in rig time, answers host frames, drives the servo. `--time-scale` runs rig time faster
than the wall clock; every frame carries rig time, so nothing downstream notices. `--faults`
corrupts the outgoing byte stream and stalls or drops the link, reproducibly for `--seed`.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import os
import select
import signal
import socket
import sys
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from psr_ros.core.emulation.firmware import RigFirmware
from psr_ros.core.emulation.rig_physics import build_firmware
from psr_ros.core.rig import protocol as p
from psr_ros.core.rig.config import load_rig_config
from psr_ros.errors import InputError

STATUS_PERIOD = 1.0     # s of rig time between STATUS frames
MAX_BURST = 50          # samples sent at once when the emulator runs behind the wall clock


class Transport(Protocol):
    """A byte link to one host. `write` never blocks: with no reader, bytes are dropped."""

    def fileno(self) -> int | None: ...

    def read(self) -> bytes: ...

    def take_hangup(self) -> bool:
        """Whether the host closed its end since the last call (a USB or TCP link can tell)."""
        ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class PtyTransport:
    """A pseudo-terminal in raw mode; the host opens its slave side (or `link`) as a port."""

    def __init__(self, link: Path | None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self._slave)
        self._host_open = False
        self._hangup = False
        self.link = link
        if link is not None:
            if link.exists() and not link.is_symlink():
                os.close(self.master)
                os.close(self._slave)
                raise InputError(f'--port {link} exists and is not a symlink; choose another path')
            if link.is_symlink():
                link.unlink()
            link.symlink_to(self.device)

    def fileno(self) -> int:
        return self.master

    def read(self) -> bytes:
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return b''
        except OSError as error:
            if error.errno == errno.EIO:  # no host has the port open
                self._hangup |= self._host_open
                self._host_open = False
                return b''
            raise
        self._host_open = True
        return data

    def take_hangup(self) -> bool:
        hangup, self._hangup = self._hangup, False
        return hangup

    def write(self, data: bytes) -> None:
        try:
            os.write(self.master, data)
        except (BlockingIOError, OSError):
            pass  # a UART with no listener (or a full buffer) loses the bytes

    def close(self) -> None:
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpTransport:
    """A TCP server for one host at a time (pyserial URL `socket://HOST:PORT`)."""

    def __init__(self, host: str, port: int) -> None:
        self.server = socket.create_server((host, port), reuse_port=False)
        self.server.setblocking(False)
        self.address = self.server.getsockname()
        self.client: socket.socket | None = None
        self._hangup = False

    def fileno(self) -> int:
        return self.client.fileno() if self.client is not None else self.server.fileno()

    def _accept(self) -> None:
        if self.client is None:
            try:
                self.client, _ = self.server.accept()
                self.client.setblocking(False)
                self.client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except BlockingIOError:
                pass

    def read(self) -> bytes:
        self._accept()
        if self.client is None:
            return b''
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b''
        except OSError:
            data = b''
        if not data:
            self.client.close()
            self.client = None
            self._hangup = True
        return data

    def take_hangup(self) -> bool:
        hangup, self._hangup = self._hangup, False
        return hangup

    def write(self, data: bytes) -> None:
        self._accept()
        if self.client is None:
            return
        try:
            self.client.send(data)
        except (BlockingIOError, OSError):
            pass

    def drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    def close(self) -> None:
        self.drop_client()
        self.server.close()


@dataclass
class EmulatorOptions:
    """Command-line options of the emulator."""

    config: Path
    port: Path | None
    tcp: tuple[str, int] | None
    time_scale: float
    faults: p.FaultSpec
    seed: int
    duration: float | None


class Emulator:
    """Runs a RigFirmware in rig time against a transport, with fault injection."""

    def __init__(self, options: EmulatorOptions, firmware: RigFirmware) -> None:
        self.options = options
        self.firmware = firmware
        self.injector = p.FaultInjector(options.faults, options.seed + 1)
        self.decoder = p.FrameDecoder()
        self.stop_requested = False
        self.transport = self._open_transport()

    def _open_transport(self) -> Transport:
        if self.options.tcp is not None:
            return TcpTransport(*self.options.tcp)
        return PtyTransport(self.options.port)

    def describe(self) -> str:
        if isinstance(self.transport, TcpTransport):
            host, port = self.transport.address[:2]
            where = f'socket://{host}:{port}'
        else:
            assert isinstance(self.transport, PtyTransport)
            where = self.transport.device
            if self.transport.link is not None:
                where += f' (linked from {self.transport.link})'
        settings = self.firmware.settings
        return (f'rig emulator: {settings.rig_name} ({self.firmware.plant.dof}-DOF, '
                f'{settings.sample_rate:g} Hz, time scale {self.options.time_scale:g}) on {where}')

    def _disconnect(self, duration: float) -> None:
        """Drop the link like an unplugged cable: the device disappears, then comes back."""
        self.firmware.host_lost()
        if isinstance(self.transport, TcpTransport):
            self.transport.drop_client()
            self._sleep_rig(duration)
            return
        self.transport.close()
        self._sleep_rig(duration)
        self.transport = self._open_transport()
        self.decoder = p.FrameDecoder()

    def _sleep_rig(self, duration: float) -> None:
        """Let rig time pass without a link: the rig keeps sampling, the samples are lost."""
        steps = int(duration / self.firmware.dt)
        for _ in range(steps):
            self.firmware.sample()
        time.sleep(duration / self.options.time_scale)

    def run(self) -> int:
        firmware, transport = self.firmware, self.transport
        dt_wall = firmware.dt / self.options.time_scale
        start = time.monotonic()
        sent = 0
        next_status = STATUS_PERIOD
        stalled_until = -1.0
        while not self.stop_requested:
            if self.options.duration is not None and firmware.rig_time >= self.options.duration:
                break
            transport = self.transport
            due = int((time.monotonic() - start) / dt_wall) + 1
            if due - sent > MAX_BURST:
                # Far behind (machine busy): skip ahead rather than flood the host.
                sent = due - MAX_BURST
            out = bytearray()
            produced = due - sent
            while sent < due:
                frame = firmware.sample()
                sent += 1
                if firmware.rig_time >= next_status:
                    next_status += STATUS_PERIOD
                    frame += firmware.status_report()
                if firmware.rig_time < stalled_until:
                    continue
                out += self.injector.apply(frame) if self.options.faults.any else frame
            if out:
                transport.write(bytes(out))
            event = self.injector.next_event(firmware.dt * produced)
            if event is not None and event.kind == 'stall':
                stalled_until = firmware.rig_time + event.duration
            elif event is not None and event.kind == 'disconnect':
                self._disconnect(event.duration)
                start = time.monotonic() - firmware.rig_time / self.options.time_scale
                sent = int(firmware.rig_time / firmware.dt)
                continue
            deadline = start + sent * dt_wall
            timeout = max(0.0, deadline - time.monotonic())
            fileno = transport.fileno()
            readable = select.select([fileno], [], [], timeout)[0] if fileno is not None else []
            if readable:
                self._receive(transport.read())
            if transport.take_hangup():
                firmware.host_lost()
        return 0

    def _receive(self, data: bytes) -> None:
        if not data:
            return
        before = self.decoder.stats.crc_errors
        replies = bytearray()
        for frame in self.decoder.feed(data):
            replies += b''.join(self.firmware.handle(frame))
        for _ in range(self.decoder.stats.crc_errors - before):
            self.firmware.crc_error()
        if replies:
            self.transport.write(bytes(replies))

    def close(self) -> None:
        self.transport.close()


def is_loopback(host: str) -> bool:
    """Whether a bind address is reachable from this machine only."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:   # a host name: it may resolve to anything
        return False


def exposure_warning(host: str, port: int) -> str:
    """The warning printed for a bind that other machines can reach ('' for loopback)."""
    if is_loopback(host):
        return ''
    return (f'WARNING: the emulated rig listens on {host}:{port}, reachable from other '
            'machines: anyone who can connect can arm it and move its tailplane. Serve on '
            '127.0.0.1 unless the network is yours alone.')


def parse_tcp(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(':')
    if not sep or not port.isdigit():
        raise argparse.ArgumentTypeError(f'{text!r} is not HOST:PORT (e.g. 127.0.0.1:5760)')
    return host or '127.0.0.1', int(port)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('config', type=Path, help='rig YAML (config/rigs/*.yaml)')
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--port', type=Path, default=None,
                       help='symlink to create to the pseudo-terminal (the DAQ node opens it)')
    where.add_argument('--tcp', type=parse_tcp, default=None, metavar='HOST:PORT',
                       help='serve on TCP instead (pyserial URL socket://HOST:PORT)')
    parser.add_argument('--time-scale', type=float, default=1.0,
                        help='rig seconds per wall second (default 1: real time)')
    parser.add_argument('--faults', default='none',
                        help='link faults, e.g. bit_error=1e-5,drop=1e-4,stall=0.01:0.2,'
                             'disconnect=0.001:2 (default none)')
    parser.add_argument('--seed', type=int, default=0, help='seed of noise, turbulence, faults')
    parser.add_argument('--duration', type=float, default=None,
                        help='stop after this many rig seconds (default: run until stopped)')


def run_emulator(args: argparse.Namespace) -> int:
    """Start the emulator from parsed arguments; runs until SIGINT/SIGTERM (or --duration)."""
    if not args.time_scale > 0:
        raise InputError(f'--time-scale must be > 0, got {args.time_scale}')
    try:
        faults = p.FaultSpec.parse(args.faults)
    except p.FaultSpecError as error:
        raise InputError(f'--faults: {error}') from None
    options = EmulatorOptions(args.config, args.port, args.tcp, args.time_scale, faults,
                              args.seed, args.duration)
    rig = load_rig_config(args.config)
    emulator = Emulator(options, build_firmware(rig, seed=args.seed,
                                                time_scale=args.time_scale))

    def stop(*_: object) -> None:
        emulator.stop_requested = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    print(emulator.describe(), flush=True)
    if args.tcp is not None and exposure_warning(*args.tcp):
        print(exposure_warning(*args.tcp), file=sys.stderr, flush=True)
    try:
        return emulator.run()
    finally:
        emulator.close()


def main(argv: list[str] | None = None) -> int:
    """`rig_emulator` executable; ROS arguments (`--ros-args ...`) are accepted and ignored."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    parser = argparse.ArgumentParser(prog='rig_emulator', description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_emulator(args)
    except InputError as error:
        print(f'rig_emulator: {error}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
