"""Time the columnar RigSample reader against rosbags AnyReader + deserialize on one bag.

Writes a bag of N RigSample messages (default one hour at 1 kHz), reads it both ways, checks
the columns agree and prints the times and their ratio. ``--live`` writes the bag as the
recorder node does: rclpy's payloads padded to a multiple of 4 bytes, and another topic's
message after every third sample. Run: python bench/bench_bag_decode.py [--n 100000]
[--storage mcap|sqlite3|both] [--live] [--dir DIR].
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from anyreader_baseline import read_with_anyreader  # noqa: E402

from psr_ros.core.bag.columns import DEFAULT_TOPIC, VALUE_COLUMNS, read_columns  # noqa: E402
from psr_ros.core.bag.types import RIG_SAMPLE, encode_rig_samples, psr_typestore  # noqa: E402

T0 = 1_700_000_000_000_000_000  # ns
RATE = 1000.0  # Hz


def encode_payloads(n: int, seed: int = 0) -> np.ndarray:
    """N RigSample CDR payloads (frame_id 'rig') with random values: (n, size) uint8."""
    rng = np.random.default_rng(seed)
    values = {c: rng.normal(size=n) for c in VALUE_COLUMNS[1:-1]}
    values.update(seq=np.arange(n), status=rng.integers(0, 256, n))
    return encode_rig_samples(T0 + np.arange(n, dtype=np.int64) * int(1e9 / RATE), values)


def write(path: Path, payloads: np.ndarray, storage: str, live: bool = False) -> float:
    """Write the payloads to a bag (``live``: as the recorder node does); return the time, s."""
    t0 = time.perf_counter()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    store = psr_typestore()
    other_msg = store.serialize_cdr(store.types['std_msgs/msg/String'](data='x'),
                                    'std_msgs/msg/String')
    pad = b'\0' * (-payloads.shape[1] % 4) if live else b''
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(DEFAULT_TOPIC, RIG_SAMPLE, typestore=store)
        other = w.add_connection('/other', 'std_msgs/msg/String', typestore=store)
        step = int(1e9 / RATE)
        for i, row in enumerate(payloads):
            t = T0 + 300_000 + i * step
            w.write(conn, t, row.tobytes() + pad)
            if live and i % 3 == 2:
                w.write(other, t + 1, other_msg)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; return the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--n', type=float, default=3.6e6, help='messages (default 3.6e6 = 1 h)')
    ap.add_argument('--storage', choices=['mcap', 'sqlite3', 'both'], default='both')
    ap.add_argument('--live', action='store_true',
                    help='padded payloads between other messages, as the recorder node writes')
    ap.add_argument('--dir', type=Path, default=None, help='where to write (default: temp)')
    args = ap.parse_args(argv)
    n = int(args.n)
    storages = ['mcap', 'sqlite3'] if args.storage == 'both' else [args.storage]
    t0 = time.perf_counter()
    payloads = encode_payloads(n)
    print(f'{n} messages of {payloads.shape[1]} B encoded in {time.perf_counter() - t0:.1f} s')
    ok = True
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for storage in storages:
            bag = Path(tmp) / f'bench_{storage}'
            tw = write(bag, payloads, storage, args.live)
            size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
            t0 = time.perf_counter()
            fast = read_columns(bag)
            tf = time.perf_counter() - t0
            t0 = time.perf_counter()
            ref = read_with_anyreader(bag, VALUE_COLUMNS)
            tg = time.perf_counter() - t0
            same = all(np.array_equal(getattr(fast, c), ref[c]) for c in ref)
            ok &= same and fast.method == 'fixed-layout'
            print(
                f'{storage:7s} {size:7.1f} MB  write {tw:6.1f} s  fast {tf:6.2f} s '
                f'({fast.method})  AnyReader {tg:6.1f} s  ratio {tg / tf:5.1f}x  '
                f'{"same" if same else "DIFFERENT"}'
            )
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
