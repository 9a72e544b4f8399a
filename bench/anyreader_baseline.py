"""The benchmarks' baseline reader: rosbags AnyReader + deserialize per message."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from psr_ros.core.bag.columns import DEFAULT_TOPIC  # noqa: E402
from psr_ros.core.bag.types import psr_typestore  # noqa: E402


def read_with_anyreader(path: Path, fields: Sequence[str]) -> dict[str, np.ndarray]:
    """RigSample columns the straightforward way: 'stamp' (s), the fields, 'log_time' (ns)."""
    cols: dict[str, list[float]] = {c: [] for c in ('stamp', *fields, 'log_time')}
    with AnyReader([path], default_typestore=psr_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == DEFAULT_TOPIC]
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            cols['stamp'].append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            for c in fields:
                cols[c].append(getattr(msg, c))
            cols['log_time'].append(t)
    return {c: np.asarray(v) for c, v in cols.items()}
