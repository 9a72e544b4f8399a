"""Time BagRecorder (checkpointed, crash-safe) against a plain rosbags Writer (no checkpoints).

Writes the same N pre-encoded RigSample payloads (1 ms apart in message time) with each writer,
in the same run and on the same disk, and prints messages/s, the headroom over a 1 kHz rig and
the overhead ratio (time / plain rosbags Writer time; cases interleaved, best of --repeat runs
each, since the machine is shared). The disk
matters: fsync is nearly free on tmpfs and costs milliseconds on a real disk, so point --dir at
where recordings go. Run: python bench/bench_bag_write.py [--n 200000] [--storage mcap|sqlite3|both]
[--dir DIR] [--repeat 3].
"""

from __future__ import annotations

import argparse
import shutil
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore, rig_sample_cdr  # noqa: E402
from psr_ros.core.bag.writer import BagRecorder  # noqa: E402

T0 = 1_700_000_000_000_000_000  # ns
TOPIC = '/psr/rig/sample'


def payloads(n: int) -> list[bytes]:
    """N RigSample CDR payloads as a DAQ node would receive them (seq and stamp vary)."""
    buf = bytearray(rig_sample_cdr(seq=0x5A5A5A5A, theta=0.1, q=0.2, delta_e=0.01,
                                   delta_e_cmd=0.02, airspeed=12.0, status=1))
    seq_at = buf.find(struct.pack('<I', 0x5A5A5A5A))
    out = []
    for i in range(n):
        t = T0 + i * 1_000_000
        struct.pack_into('<iI', buf, 4, t // 10**9, t % 10**9)
        struct.pack_into('<I', buf, seq_at, i)
        out.append(bytes(buf))
    return out


def plain(path: Path, storage: str, data: list[bytes]) -> None:
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(TOPIC, RIG_SAMPLE, typestore=psr_typestore())
        for i, d in enumerate(data):
            w.write(conn, T0 + i * 1_000_000, d)


def recorder(**options: object) -> Callable[[Path, str, list[bytes]], int]:
    def run(path: Path, storage: str, data: list[bytes]) -> int:
        with BagRecorder(path, storage=storage, **options) as rec:  # type: ignore[arg-type]
            h = rec.add_topic(TOPIC, RIG_SAMPLE)
            for i, d in enumerate(data):
                rec.write(h, T0 + i * 1_000_000, d)
        return rec.stats.checkpoints

    return run


def run_once(
    fn: Callable[..., object], path: Path, storage: str, data: list[bytes]
) -> tuple[float, object]:
    t = time.perf_counter()
    extra = fn(path, storage, data)
    secs = time.perf_counter() - t
    shutil.rmtree(path)
    return secs, extra


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--n', type=int, default=200_000, help='messages per run')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3', 'both'), default='both')
    parser.add_argument('--dir', type=Path, default=None, help='where to write (default: tmp)')
    parser.add_argument('--repeat', type=int, default=3, help='runs per case; best is kept')
    args = parser.parse_args()
    data = payloads(args.n)
    storages = ('mcap', 'sqlite3') if args.storage == 'both' else (args.storage,)
    cases: list[tuple[str, Callable[..., object]]] = [
        ('rosbags Writer, no checkpoints', plain),
        ('BagRecorder, every 1000 msgs + fsync', recorder()),
        ('BagRecorder, every 1000 msgs, no fsync', recorder(fsync=False)),
        (
            'BagRecorder, no checkpoints',
            recorder(checkpoint_messages=None, checkpoint_seconds=None),
        ),
    ]
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        root = Path(tmp)
        print(f'{args.n} RigSample messages of {len(data[0])} B, best of {args.repeat}, in {root}')
        for storage in storages:
            best = [float('inf')] * len(cases)
            extra: list[object] = [None] * len(cases)
            # Interleaved repeats: a slow spell of the shared machine hits every case alike.
            for k in range(args.repeat):
                for j, (_, fn) in enumerate(cases):
                    secs, extra[j] = run_once(fn, root / f'bag_{k}_{j}', storage, data)
                    best[j] = min(best[j], secs)
            print(f'\n{storage}:')
            for (name, _), secs, cp in zip(cases, best, extra):
                rate = args.n / secs
                note = f', {cp} checkpoints' if isinstance(cp, int) else ''
                print(
                    f'  {name:<40} {rate:>10,.0f} msg/s  {rate / 1000:>6.0f}x 1 kHz  '
                    f'overhead x{secs / best[0]:.2f}{note}'
                )


if __name__ == '__main__':
    main()
