"""`bag_info`: what a bag holds, read from its storage files, so a crashed recording is
reported as it can be recovered, with damage and metadata mismatches; `format_info` renders it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from psr_ros.core.bag.columns import (
    read_columns,
)
from psr_ros.core.bag.scan import (
    Damage,
    json_ready,
    locate_uncompressed,
    merge_topics,
    metadata_mismatch,
    orphan_warnings,
    reader_opens,
    scan_bag,
)
from psr_ros.core.bag.storage import BagError
from psr_ros.core.bag.types import RIG_SAMPLE

_MAX_GAPS_LISTED = 10


@dataclass
class SeqGaps:
    """Lost rig frames on a RigSample topic, from the ``seq`` counter in receive order.

    Attributes:
        gaps: Places where ``seq`` jumps forward by more than one.
        missing: Frames missing in total (sum of each jump minus one).
        largest: Largest number of frames missing at one place.
        backwards: Places where ``seq`` repeats or goes back (a rig reset or reordering).
        first: Up to 10 gaps as ``(seq before, seq after, log time of the later sample, s)``.
    """

    gaps: int
    missing: int
    largest: int
    backwards: int
    first: list[tuple[int, int, float]] = field(default_factory=list)


@dataclass
class TopicInfo:
    """One topic of a bag.

    Attributes:
        name: Topic name.
        msgtype: ROS 2 message type.
        count: Messages in the storage files.
        first_ns: Log (receive) time of the first message, ns since the epoch, or None.
        last_ns: Log time of the last message, ns, or None.
        span_s: ``last_ns - first_ns``, s.
        rate_hz: Mean rate, ``(count - 1) / span_s``, Hz (None with fewer than 2 messages).
        qos: Offered QoS profiles as recorded (rosbag2 version 9 dicts).
        definition_embedded: True if the bag holds this type's message definition.
        seq: Frame-counter gaps, for RigSample topics (None for others or if unreadable).
    """

    name: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None
    span_s: float
    rate_hz: float | None
    qos: list[dict[str, Any]] = field(default_factory=list)
    definition_embedded: bool = False
    seq: SeqGaps | None = None


@dataclass
class BagInfo:
    """What a bag holds, read from its storage files.

    Attributes:
        path: The bag directory (or the storage file given).
        storage: ``'mcap'`` or ``'sqlite3'``.
        files: Storage files read.
        size_bytes: Total size of the storage files, bytes.
        metadata_present: True if ``metadata.yaml`` exists.
        truncated: Files that end mid-record (a crashed MCAP recording).
        rolled_back: sqlite3 files whose uncommitted transaction was rolled back on opening.
        needs_recovery: True if rosbags / ``ros2 bag`` cannot open the bag as it is, a file
            is damaged or the metadata disagrees with the storage; run :func:`recover_bag`.
        message_count: Messages over all topics.
        start_ns: Log time of the first message, ns (None if empty).
        end_ns: Log time of the last message, ns (None if empty).
        duration_s: ``end_ns - start_ns``, s.
        topics: Per topic, sorted by name.
        damage: Damaged parts of the storage files (MCAP CRC failures, ...), whose messages
            are not counted. A bag with damage is not to be trusted until recovered.
        metadata_mismatch: Where ``metadata.yaml`` disagrees with what the storage holds (its
            message counts), one sentence each.
        warnings: Anything unusual found.
    """

    path: Path
    storage: str
    files: list[Path]
    size_bytes: int
    metadata_present: bool
    truncated: list[Path]
    rolled_back: list[Path]
    needs_recovery: bool
    message_count: int
    start_ns: int | None
    end_ns: int | None
    duration_s: float
    topics: list[TopicInfo]
    damage: list[Damage] = field(default_factory=list)
    metadata_mismatch: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def has_damage(self) -> bool:
        """True if a file is damaged or the metadata disagrees with the storage."""
        return bool(self.damage or self.metadata_mismatch)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (paths as strings)."""
        plain: dict[str, Any] = json_ready(self)
        return plain


def _qos_dicts(text: str) -> list[dict[str, Any]]:
    """Stored QoS text (version 8 or 9 style) as version 9 dicts."""
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

    try:
        return [dict(q) for q in dump_qos_v9(parse_qos(text))] if text else []
    except Exception:  # unparseable QoS text: report the topic without it
        return []


def _seq_gaps(seq: np.ndarray, log_time: np.ndarray) -> SeqGaps:
    if len(seq) < 2:
        return SeqGaps(0, 0, 0, 0)
    step = np.mod(np.diff(seq.astype(np.int64)), 1 << 32)  # the uint32 counter wraps
    back = (step == 0) | (step >= 1 << 31)
    jump = (step > 1) & ~back
    where = np.flatnonzero(jump)
    missing = step[where] - 1
    first = [
        (int(seq[i]), int(seq[i + 1]), float(log_time[i + 1]) * 1e-9)
        for i in where[:_MAX_GAPS_LISTED]
    ]
    return SeqGaps(
        gaps=len(where),
        missing=int(missing.sum()),
        largest=int(missing.max()) if len(missing) else 0,
        backwards=int(back.sum()),
        first=first,
    )


def bag_info(path: str | Path, *, seq_gaps: bool = True) -> BagInfo:
    """Describe a bag from its storage files; works on crashed recordings too.

    Args:
        path: Bag directory (with or without metadata.yaml) or one .mcap / .db3 file.
        seq_gaps: Read RigSample topics to count ``seq`` gaps (a full read of those topics).

    Every CRC an MCAP file carries is checked (each chunk's, the data section's, the
    summary's); a damaged chunk's messages are not counted but listed in ``damage``. The counts
    in ``metadata.yaml`` are compared with the storage (``metadata_mismatch``).

    Returns:
        Per-topic counts, rates, spans and gaps, damage, and whether the bag needs recovering.

    Raises:
        InputError: If the path is missing, not a bag, or corrupted beyond a crash's damage.
    """
    loc = locate_uncompressed(path)
    scans = scan_bag(loc)
    topics = merge_topics(scans)
    warnings: list[str] = []
    truncated = [s.path for s in scans if not s.complete]
    for p in truncated:
        warnings.append(
            f'{p} is truncated (crashed recording): counts are of its complete '
            f'chunks; recover_bag rebuilds it'
        )
    rolled = [s.path for s in scans if s.rolled_back]
    for p in rolled:
        warnings.append(f'{p}: an uncommitted transaction (crashed recording) was rolled back')
    damage = [d for s in scans for d in s.damage]
    warnings += orphan_warnings(scans)
    mismatch = metadata_mismatch(loc, topics)
    if loc.path.is_dir():
        why = reader_opens(loc.path) if loc.metadata is not None else 'no metadata.yaml'
        if why is not None:
            warnings.append(
                f'rosbags cannot open {loc.path} ({why}): recover it first '
                f'(psr bag recover, or recover_bag)'
            )
    else:
        why = 'a single storage file'
    infos = []
    for name in sorted(topics):
        t = topics[name]
        span = (t.last - t.first) * 1e-9 if t.first is not None and t.last is not None else 0.0
        rate = (t.count - 1) / span if t.count > 1 and span > 0 else None
        gaps = None
        if seq_gaps and t.msgtype == RIG_SAMPLE and t.count:
            try:
                cols = read_columns(loc.path, name)
                gaps = _seq_gaps(cols.seq, cols.log_time)
            except BagError as err:
                warnings.append(f'seq gaps of {name} not counted: {err}')
        infos.append(
            TopicInfo(
                name,
                t.msgtype,
                t.count,
                t.first,
                t.last,
                span,
                rate,
                _qos_dicts(t.qos),
                bool(t.msgdef),
                gaps,
            )
        )
    firsts = [t.first for t in topics.values() if t.first is not None]
    lasts = [t.last for t in topics.values() if t.last is not None]
    start = min(firsts) if firsts else None
    end = max(lasts) if lasts else None
    return BagInfo(
        path=loc.path,
        storage=loc.storage,
        files=list(loc.files),
        size_bytes=sum(f.stat().st_size for f in loc.files),
        metadata_present=loc.metadata is not None,
        truncated=truncated,
        rolled_back=rolled,
        needs_recovery=loc.path.is_dir() and (why is not None or bool(damage or mismatch)),
        message_count=sum(t.count for t in topics.values()),
        start_ns=start,
        end_ns=end,
        duration_s=(end - start) * 1e-9 if start is not None and end is not None else 0.0,
        topics=infos,
        damage=damage,
        metadata_mismatch=mismatch,
        warnings=warnings,
    )


def format_info(info: BagInfo) -> str:
    """``ros2 bag info``-like text of a :class:`BagInfo`."""

    def size(n: int) -> str:
        if n < 1024:
            return f'{n} B'
        power = min(int(math.log(n, 1024)), 3)
        return f'{n / 1024**power:.1f} {("KiB", "MiB", "GiB")[power - 1]}'

    def stamp(ns: int | None) -> str:
        if ns is None:
            return '-'
        import datetime

        t = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.UTC)
        return f'{t:%Y-%m-%d %H:%M:%S}.{(ns // 1_000_000) % 1000:03d} UTC ({ns / 1e9:.3f})'

    state = 'present' if info.metadata_present else 'missing'
    lines = [
        f'Bag:          {info.path}',
        f'Storage:      {info.storage}, {len(info.files)} file(s), {size(info.size_bytes)}',
        f'Metadata:     {state}'
        + ('; needs recovery: psr bag recover' if info.needs_recovery else ''),
        f'Duration:     {info.duration_s:.3f} s',
        f'Start:        {stamp(info.start_ns)}',
        f'End:          {stamp(info.end_ns)}',
        f'Messages:     {info.message_count}',
        'Topics:',
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    for t in info.topics:
        rate = (
            f'{t.rate_hz:9.2f} Hz'
            if t.rate_hz is not None and math.isfinite(t.rate_hz)
            else '        - Hz'
        )
        line = f'  {t.name:<{width}}  {t.count:>9} msgs {rate} {t.span_s:10.3f} s  {t.msgtype}'
        if t.seq is not None:
            line += (
                f'\n  {"":<{width}}  seq: {t.seq.gaps} gap(s), {t.seq.missing} frame(s) '
                f'missing (largest {t.seq.largest}), {t.seq.backwards} backwards'
            )
        lines.append(line)
    lines += [f'Damage:       {d.describe()}' for d in info.damage]
    lines += [f'Mismatch:     {m}' for m in info.metadata_mismatch]
    if info.has_damage:
        lines.append(
            f'Damaged:      do not trust this bag as it is; run psr bag recover {info.path} '
            f'(drops damaged chunks, rewrites metadata.yaml from the storage)'
        )
    lines += [f'Warning:      {w}' for w in info.warnings]
    return '\n'.join(lines)
