"""Offline rosbag2 utilities: inspect, recover after a crash, export to CSV / NPZ.

Each function returns a dataclass result (rendered by ``psr bag``, consumed by tests and
scripts) and raises :class:`~psr_ros.errors.InputError` for a path that is not a usable bag.

* :func:`bag_info` reads the storage files themselves, not ``metadata.yaml``, so it reports a
  crashed recording (no metadata, a truncated MCAP, an uncommitted sqlite3 journal) as it can
  be recovered; ``metadata_present`` and ``needs_recovery`` say whether it must be. It checks
  every MCAP CRC and compares ``metadata.yaml``'s counts with the storage: ``damage`` and
  ``metadata_mismatch`` say what is wrong, naming file, chunk and byte offset.
* :func:`recover_bag` makes a crashed or damaged bag readable again. sqlite3: the database is
  opened normally, which rolls back the uncommitted transaction, and ``metadata.yaml`` is
  generated from its tables. MCAP: every sound chunk of a truncated or damaged file is copied,
  records unchanged, into a new file with an index, summary and CRCs; chunks failing their CRC
  are dropped and their messages counted per topic; the damaged original is kept beside it as
  ``<file>.mcap.damaged``. ``metadata.yaml`` is written from the storage, also when an existing
  one claims other counts. A healthy bag is left alone. Messages since the writer's last
  checkpoint are lost: they never reached the file complete.
* :func:`export_bag` writes one CSV and/or NPZ per topic (see its docstring for the columns).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import operator
import os
import sqlite3
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from psr_ros.core.bag.columns import (
    read_columns,
)
from psr_ros.core.bag.storage import (
    BagError,
    BagFormatError,
    LocatedBag,
    TruncatedRecord,
    decompress,
    locate_bag,
    mcap_records,
)
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore
from psr_ros.core.bag.writer import ROS_DISTRO
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from mcap.records import Channel, Chunk, Schema
    from rosbags.highlevel import AnyReader
    from rosbags.typesys.store import Typestore

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_MAX_GAPS_LISTED = 10

RIG_SAMPLE_UNITS = {
    'log_time': 's',
    'stamp': 's',
    'rig_stamp': 's',
    'seq': '1',
    'theta': 'rad',
    'q': 'rad/s',
    'gamma': 'rad',
    'gamma_dot': 'rad/s',
    'delta_e': 'rad',
    'delta_e_cmd': 'rad',
    'airspeed': 'm/s',
    'status': 'bits',
}
"""Columns of an exported RigSample topic, in file order, with their units."""


# --- results ------------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    """JSON-ready copy: paths as strings, dataclasses as dicts."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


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
class Damage:
    """A part of a storage file that fails its integrity check.

    Attributes:
        file: The storage file.
        what: ``'chunk'`` (an MCAP chunk failed its CRC, decompression or parsing),
            ``'data section'`` / ``'summary'`` (an MCAP CRC over that section failed) or
            ``'record'`` (a record's length runs past the end of a complete file).
        offset: Byte offset in the file of the damaged record (or section).
        problem: What failed, e.g. ``CRC mismatch (stored 0x..., computed 0x...)``.
        chunk: Index of the chunk in its file, from 0 (None if not a chunk).
        lost: Messages per topic in a damaged chunk, from the message index written after it:
            what :func:`recover_bag` drops with it.
    """

    file: Path
    what: str
    offset: int
    problem: str
    chunk: int | None = None
    lost: dict[str, int] = field(default_factory=dict)

    def describe(self) -> str:
        """One line naming the file, the place and what failed."""
        where = f'chunk {self.chunk} at byte {self.offset}' if self.chunk is not None else (
            f'{self.what} at byte {self.offset}'
        )
        text = f'{self.file}: {where}: {self.problem}'
        if self.what == 'chunk':
            held = sum(self.lost.values())
            text += (
                f'; it holds {held} message(s) ({_counts_text(self.lost)})'
                if self.lost
                else '; its message count is unknown (no message index after it)'
            )
        return text


def _counts_text(counts: dict[str, int]) -> str:
    return ', '.join(f'{topic}: {n}' for topic, n in sorted(counts.items()))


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
        plain: dict[str, Any] = _plain(self)
        return plain


@dataclass
class RecoverResult:
    """Outcome of :func:`recover_bag`.

    Attributes:
        path: The bag directory.
        storage: ``'mcap'`` or ``'sqlite3'``.
        recovered: False if the bag was healthy and left untouched.
        message: One line for the user.
        messages: Messages per topic in the (recovered) bag.
        total_messages: Sum of ``messages``.
        last_message_ns: Log time of the last recovered message, ns (None if none).
        rewritten: Storage files rebuilt (truncated MCAP files).
        damaged: Where the damaged originals of ``rewritten`` were kept.
        rolled_back: sqlite3 files whose uncommitted transaction was rolled back.
        metadata_written: The ``metadata.yaml`` written (None if untouched).
        dropped: Damaged chunks left out of the rebuilt files (see :class:`Damage`).
        lost: Messages per topic dropped with them (and messages of channels whose
            definition was lost).
        metadata_corrected: Where the old ``metadata.yaml`` disagreed with the storage; it was
            rewritten from the storage.
        warnings: Anything unusual found.
    """

    path: Path
    storage: str
    recovered: bool
    message: str
    messages: dict[str, int]
    total_messages: int
    last_message_ns: int | None
    rewritten: list[Path] = field(default_factory=list)
    damaged: list[Path] = field(default_factory=list)
    rolled_back: list[Path] = field(default_factory=list)
    metadata_written: Path | None = None
    dropped: list[Damage] = field(default_factory=list)
    lost: dict[str, int] = field(default_factory=dict)
    metadata_corrected: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (paths as strings)."""
        plain: dict[str, Any] = _plain(self)
        return plain


@dataclass
class ExportedTopic:
    """One topic written by :func:`export_bag`.

    Attributes:
        topic: Topic name.
        msgtype: ROS 2 message type.
        rows: Messages exported.
        columns: Column names in file order.
        files: Files written.
        skipped: Fields left out (arrays of messages), as dotted paths.
    """

    topic: str
    msgtype: str
    rows: int
    columns: list[str]
    files: list[Path]
    skipped: list[str] = field(default_factory=list)


@dataclass
class ExportResult:
    """Outcome of :func:`export_bag`.

    Attributes:
        path: The bag read.
        out_dir: Folder written to.
        topics: Per topic exported.
    """

    path: Path
    out_dir: Path
    topics: list[ExportedTopic]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (paths as strings)."""
        plain: dict[str, Any] = _plain(self)
        return plain


# --- locating a bag -----------------------------------------------------------------------------


def _locate(path: str | Path) -> LocatedBag:
    """The bag's storage files; a compressed bag is refused (the tools work on raw records)."""
    loc = locate_bag(path)
    if loc.compression != 'none':
        raise BagFormatError(
            f'{loc.path} uses {loc.compression} compression, which psr bag does not handle; '
            'decompress it first (rosbags-convert or ros2 bag convert)')
    return loc


# --- scanning storage files ---------------------------------------------------------------------


@dataclass
class _TopicScan:
    name: str
    msgtype: str
    serialization_format: str = 'cdr'
    qos: str = ''  # offered_qos_profiles as stored (YAML text)
    rihs01: str = ''
    msgdef: str = ''
    count: int = 0
    first: int | None = None
    last: int | None = None

    def add(self, count: int, first: int, last: int) -> None:
        self.count += count
        self.first = first if self.first is None else min(first, self.first)
        self.last = last if self.last is None else max(last, self.last)


@dataclass
class _FileScan:
    path: Path
    topics: dict[str, _TopicScan] = field(default_factory=dict)
    complete: bool = True  # MCAP: ends with its footer and magic
    rolled_back: bool = False
    library: str = ''
    compression: str = ''
    damage: list[Damage] = field(default_factory=list)
    # MCAP: messages per channel id of each damaged chunk (by offset), from its message index
    lost_by_channel: dict[int, dict[int, int]] = field(default_factory=dict)
    orphans: dict[int, int] = field(default_factory=dict)  # messages of undefined channels
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)

    @property
    def count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def first(self) -> int | None:
        firsts = [t.first for t in self.topics.values() if t.first is not None]
        return min(firsts) if firsts else None

    @property
    def last(self) -> int | None:
        lasts = [t.last for t in self.topics.values() if t.last is not None]
        return max(lasts) if lasts else None


def _scan_sqlite(path: Path) -> _FileScan:
    """Topics and per-topic counts of a .db3; opening it rolls back an uncommitted journal."""
    journal = Path(f'{path}-journal')
    hot = journal.exists() and journal.stat().st_size > 0
    scan = _FileScan(path)
    try:
        # mode=rw: never create a database, but allow sqlite to roll back a hot journal.
        con = sqlite3.connect(f'file:{path}?mode=rw', uri=True)
    except sqlite3.OperationalError as err:
        raise InputError(f'cannot open {path}: {err}') from err
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not {'topics', 'messages'} <= tables:
            raise InputError(
                f'{path} has no topics/messages tables: not a rosbag2 sqlite3 file, or the '
                f'recording crashed before its first topic was stored'
            )
        cols = [r[1] for r in con.execute('PRAGMA table_info(topics)')]
        rows = con.execute(f'SELECT {", ".join(cols)} FROM topics ORDER BY id').fetchall()
        defs: dict[str, str] = {}
        if 'message_definitions' in tables:
            for typ, text in con.execute(
                'SELECT topic_type, encoded_message_definition FROM message_definitions'
            ):
                defs.setdefault(typ, text or '')
        stats = {
            tid: (n, lo, hi)
            for tid, n, lo, hi in con.execute(
                'SELECT topic_id, count(*), min(timestamp), max(timestamp) FROM messages '
                'GROUP BY topic_id'
            )
        }
    except sqlite3.DatabaseError as err:
        raise InputError(f'{path} is not a readable rosbag2 sqlite3 file: {err}') from err
    finally:
        con.close()
    scan.rolled_back = hot and not journal.exists()
    for row in rows:
        r = dict(zip(cols, row))
        t = scan.topics.setdefault(r['name'], _TopicScan(r['name'], r['type']))
        t.serialization_format = r.get('serialization_format') or 'cdr'
        t.qos = r.get('offered_qos_profiles') or ''
        t.rihs01 = r.get('type_description_hash') or ''
        t.msgdef = defs.get(r['type'], '')
        if r['id'] in stats:
            t.add(*stats[r['id']])
    return scan


_OP_FOOTER, _OP_CHUNK, _OP_MESSAGE_INDEX, _OP_DATA_END = 0x02, 0x06, 0x07, 0x0F
_FOOTER_SIZE = 9 + 20


def _walk_mcap(f: io.BufferedReader, path: Path) -> Iterator[tuple[int, int, bytes, bytes]]:
    """Top-level records of an MCAP file: (offset, opcode, 9-byte head, body).

    The reader's own walk (``bag_columns.mcap_records``), with the record head the MCAP CRCs
    cover; stops after the Footer and raises TruncatedRecord where the file ends in a record.
    """
    for offset, op, body in mcap_records(f, os.fstat(f.fileno()).st_size):
        yield offset, op, bytes([op]) + len(body).to_bytes(8, 'little'), body


def _open_chunk(body: bytes, path: Path) -> tuple[Chunk | None, bytes | None, str]:
    """(Chunk, its records, '') for a sound chunk, else (Chunk or None, None, what failed)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    except Exception as err:  # mcap raises struct / EndOfFile errors on a cut record
        return None, None, f'chunk header unreadable ({type(err).__name__})'
    try:
        raw = decompress(chunk.data, chunk.compression, chunk.uncompressed_size, path)
    except BagFormatError as err:
        return chunk, None, str(err).removeprefix(f'{path}: ')
    if len(raw) != chunk.uncompressed_size:
        return chunk, None, (
            f'decompresses to {len(raw)} bytes, its header says {chunk.uncompressed_size}'
        )
    if chunk.uncompressed_crc:  # 0: written without a CRC (rosbags alone), nothing to check
        crc = zlib.crc32(raw)
        if crc != chunk.uncompressed_crc:
            return chunk, None, (
                f'CRC mismatch (stored 0x{chunk.uncompressed_crc:08x}, computed 0x{crc:08x})'
            )
    return chunk, raw, ''


class _McapTopics:
    """Schemas and channels of an MCAP file, and its messages counted per channel.

    Counts are kept by channel id and given to topics at :meth:`finish`: a complete file repeats
    its schemas and channels in the summary, so a damaged chunk that held the only definition
    of a channel does not make later chunks unreadable.
    """

    def __init__(self, scan: _FileScan) -> None:
        self.scan = scan
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, _TopicScan] = {}  # per channel id; name unused

    def schema(self, s: Schema) -> None:
        self.schemas.setdefault(s.id, s)

    def channel(self, c: Channel) -> None:
        self.channels.setdefault(c.id, c)

    def add(self, channel_id: int, count: int, first: int, last: int) -> None:
        t = self.counts.get(channel_id)
        if t is None:
            t = self.counts[channel_id] = _TopicScan('', '')
        t.add(count, first, last)

    def topic_of(self, channel_id: int) -> str:
        c = self.channels.get(channel_id)
        return c.topic if c is not None else f'(channel {channel_id}, definition lost)'

    def finish(self) -> None:
        """Topics of the scan from the channels, with their message counts."""
        for cid, c in sorted(self.channels.items()):
            t = self.scan.topics.get(c.topic)
            if t is None:
                s = self.schemas.get(c.schema_id)
                t = _TopicScan(
                    c.topic,
                    s.name if s is not None else '',
                    c.message_encoding,
                    c.metadata.get('offered_qos_profiles', ''),
                    c.metadata.get('topic_type_hash', ''),
                    s.data.decode('utf-8', 'replace') if s is not None else '',
                )
                self.scan.topics[c.topic] = t
            n = self.counts.get(cid)
            if n is not None and n.first is not None and n.last is not None:
                t.add(n.count, n.first, n.last)
        orphans = sorted(set(self.counts) - set(self.channels))
        for cid in orphans:
            self.scan.orphans[cid] = self.counts[cid].count
        for d in self.scan.damage:
            by_channel = self.scan.lost_by_channel.get(d.offset, {})
            d.lost = {self.topic_of(cid): n for cid, n in sorted(by_channel.items())}


def _chunk_messages(raw: bytes, topics: _McapTopics, path: Path) -> None:
    """Count the messages of one decompressed chunk per channel (log times vectorised)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Schema

    n = len(raw)
    offsets: list[int] = []
    o = 0
    unpack = int.from_bytes
    while o < n:
        if o + 9 > n:
            raise InputError(f'{path}: a chunk ends inside a record header: the file is corrupted')
        op = raw[o]
        length = unpack(raw[o + 1 : o + 9], 'little')
        end = o + 9 + length
        if end > n:
            raise InputError(f'{path}: a record overruns its chunk: the file is corrupted')
        if op == _OP_MESSAGE:
            offsets.append(o)
        elif op == _OP_SCHEMA:
            topics.schema(Schema.read(ReadDataStream(io.BytesIO(raw[o + 9 : end]))))
        elif op == _OP_CHANNEL:
            topics.channel(Channel.read(ReadDataStream(io.BytesIO(raw[o + 9 : end]))))
        o = end
    if not offsets:
        return
    a = np.frombuffer(raw, dtype=np.uint8)
    idx = np.asarray(offsets, dtype=np.int64)
    cid = a[idx + 9].astype(np.int64) | (a[idx + 10].astype(np.int64) << 8)
    log = a[idx[:, None] + np.arange(15, 23)].copy().view('<i8').ravel()
    for c in np.unique(cid):
        sel = log[cid == c]
        topics.add(int(c), len(sel), int(sel.min()), int(sel.max()))


def _scan_mcap(path: Path) -> _FileScan:
    """Topics and per-topic counts of an MCAP file, checking every CRC it carries.

    A chunk that fails its CRC (or cannot be decompressed or parsed) is not counted: it is
    listed in ``damage`` with the messages its message index says it held. The data section
    and summary CRCs are checked too. Stops at a crash's truncation.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, DataEnd, Header, Message, MessageIndex, Schema

    scan = _FileScan(path, complete=False)
    topics = _McapTopics(scan)
    lost: dict[int, int] | None = None  # per channel, of the damaged chunk just read
    chunk_index = 0
    data_crc = zlib.crc32(_MCAP_MAGIC)
    data_end: tuple[int, int] | None = None  # (offset, stored CRC)
    summary = bytearray()
    summary_at = 0

    def read(cls: Any, body: bytes) -> Any:
        return cls.read(ReadDataStream(io.BytesIO(body)))

    with path.open('rb') as f:
        try:
            for offset, op, head, body in _walk_mcap(f, path):
                if data_end is None and op != _OP_DATA_END:
                    data_crc = zlib.crc32(body, zlib.crc32(head, data_crc))
                elif op != _OP_DATA_END:
                    if not summary:
                        summary_at = offset
                    summary += head + body
                if op == _OP_CHUNK:
                    chunk, raw, problem = _open_chunk(body, path)
                    if raw is not None:
                        try:
                            _chunk_messages(raw, topics, path)
                        except (InputError, ValueError, UnicodeDecodeError) as err:
                            problem = f'its records do not parse ({err})'
                    if chunk is not None:
                        scan.compression = scan.compression or chunk.compression
                    lost = None
                    if problem:
                        scan.damage.append(Damage(path, 'chunk', offset, problem, chunk_index))
                        lost = scan.lost_by_channel.setdefault(offset, {})
                    chunk_index += 1
                elif op == _OP_MESSAGE_INDEX and lost is not None:
                    # The message indexes after a chunk say what a damaged chunk held.
                    index = read(MessageIndex, body)
                    lost[index.channel_id] = lost.get(index.channel_id, 0) + len(index.records)
                elif op == _OP_SCHEMA:
                    topics.schema(read(Schema, body))
                elif op == _OP_CHANNEL:
                    topics.channel(read(Channel, body))
                elif op == _OP_MESSAGE:
                    m = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
                    topics.add(m.channel_id, 1, m.log_time, m.log_time)
                elif op == _OP_DATA_END:
                    data_end = (offset, read(DataEnd, body).data_section_crc)
                elif op == 0x01:
                    scan.library = read(Header, body).library
                elif op == _OP_FOOTER:
                    scan.complete = True
                    _check_summary(scan, body, bytes(summary[: -len(head) - len(body)]),
                                   summary_at, head)
        except TruncatedRecord as cut:
            if _ends_with_magic(path):
                # A complete file that overruns: a corrupted length field, not a crash.
                scan.damage.append(Damage(
                    path, 'record', cut.args[0],
                    'a record claims more bytes than the file holds (corrupted length); '
                    'everything after it is unreadable',
                ))
        except (ValueError, UnicodeDecodeError, struct.error) as err:
            raise InputError(f'{path} is not a readable MCAP file: {err}') from err
    if data_end is not None and data_end[1] and data_end[1] != data_crc:
        if not any(d.what == 'chunk' for d in scan.damage):  # a chunk's damage implies this
            scan.damage.append(Damage(
                path, 'data section', data_end[0],
                f'data section CRC mismatch (stored 0x{data_end[1]:08x}, computed '
                f'0x{data_crc:08x}): damage outside the chunks\' contents (a record header '
                f'or message index)',
            ))
    topics.finish()
    scan.schemas, scan.channels = topics.schemas, topics.channels
    return scan


def _check_summary(scan: _FileScan, footer: bytes, summary: bytes, at: int, head: bytes) -> None:
    """Check the Footer's summary CRC over the summary records and the Footer's fields."""
    if len(footer) < 20:
        return
    start = int.from_bytes(footer[:8], 'little')
    stored = int.from_bytes(footer[16:20], 'little')
    if not stored or not start:
        return
    if start != at:
        scan.damage.append(Damage(
            scan.path, 'summary', at,
            f'the Footer says the summary starts at byte {start}, it starts at byte {at}',
        ))
        return
    crc = zlib.crc32(head + footer[:16], zlib.crc32(summary))
    if crc != stored:
        scan.damage.append(Damage(
            scan.path, 'summary', at,
            f'summary CRC mismatch (stored 0x{stored:08x}, computed 0x{crc:08x}): the index '
            f'is damaged',
        ))


def _scan(loc: LocatedBag) -> list[_FileScan]:
    return [_scan_sqlite(f) if loc.storage == 'sqlite3' else _scan_mcap(f) for f in loc.files]


def _merge(scans: Iterable[_FileScan]) -> dict[str, _TopicScan]:
    out: dict[str, _TopicScan] = {}
    for s in scans:
        for name, t in s.topics.items():
            m = out.get(name)
            if m is None:
                out[name] = dataclasses.replace(t)
                continue
            if t.first is not None and t.last is not None:
                m.add(t.count, t.first, t.last)
            m.msgdef = m.msgdef or t.msgdef
            m.rihs01 = m.rihs01 or t.rihs01
            m.qos = m.qos or t.qos
    return out


def _qos_dicts(text: str) -> list[dict[str, Any]]:
    """Stored QoS text (version 8 or 9 style) as version 9 dicts."""
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

    try:
        return [dict(q) for q in dump_qos_v9(parse_qos(text))] if text else []
    except Exception:  # unparseable QoS text: report the topic without it
        return []


def _reader_opens(path: Path) -> str | None:
    """None if rosbags opens the bag directory, else why not."""
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises several reader errors
        return str(err) or type(err).__name__
    reader.close()
    return None


def _metadata_mismatch(loc: LocatedBag, topics: dict[str, _TopicScan]) -> list[str]:
    """Where metadata.yaml's message counts disagree with the storage, one sentence each."""
    if loc.metadata is None:
        return []
    try:
        info = yaml.safe_load(loc.metadata.read_text(encoding='utf-8'))
        info = info['rosbag2_bagfile_information']
        total = info.get('message_count')
        claimed = {
            t['topic_metadata']['name']: int(t['message_count'])
            for t in info.get('topics_with_message_count') or []
        }
    except Exception:  # unreadable metadata: _reader_opens reports that
        return []
    meta = loc.metadata
    held = {name: t.count for name, t in topics.items()}
    out = []
    if total is not None and int(total) != sum(held.values()):
        out.append(f'{meta} claims {int(total)} messages; the storage holds {sum(held.values())}')
    for name in sorted(set(claimed) | set(held)):
        n, have = claimed.get(name), held.get(name, 0)
        if n is None:
            if have:
                out.append(f'{meta} does not list {name}; the storage holds {have} of its messages')
        elif n != have:
            out.append(f'{meta} claims {n} messages of {name}; the storage holds {have}')
    return out


def _orphan_warnings(scans: Iterable[_FileScan]) -> list[str]:
    return [
        f'{s.path}: {sum(s.orphans.values())} message(s) of channel(s) '
        f'{", ".join(str(c) for c in sorted(s.orphans))}, whose definition was in a damaged '
        f'chunk: they cannot be decoded and are not counted'
        for s in scans
        if s.orphans
    ]


# --- bag_info -----------------------------------------------------------------------------------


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
    loc = _locate(path)
    scans = _scan(loc)
    topics = _merge(scans)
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
    warnings += _orphan_warnings(scans)
    mismatch = _metadata_mismatch(loc, topics)
    if loc.path.is_dir():
        why = _reader_opens(loc.path) if loc.metadata is not None else 'no metadata.yaml'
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


# --- recover_bag --------------------------------------------------------------------------------


def _rihs01_for(msgtype: str, msgdef: str) -> str:
    """The RIHS01 hash of a type from its embedded definition ('' if it cannot be computed)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ours = psr_typestore()
    try:
        if msgtype in ours.fielddefs and ours.generate_msgdef(msgtype, ros_version=2)[0] == msgdef:
            return ours.hash_rihs01(msgtype)
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(msgdef, msgtype))
        return store.hash_rihs01(msgtype)
    except Exception:  # an IDL or malformed definition: rosbag2 accepts an empty hash
        return ''


def _channel_metadata(channel: Channel, schema: Schema | None) -> dict[str, str]:
    """A channel's metadata for a rebuilt file: as stored, with ``topic_type_hash`` added where
    it is missing (bags of older recorders) and the schema gives it, as rosbag2 writes it."""
    meta = dict(channel.metadata)
    if not meta.get('topic_type_hash') and schema is not None:
        rihs01 = _rihs01_for(schema.name, schema.data.decode('utf-8', 'replace'))
        if rihs01:
            meta['topic_type_hash'] = rihs01
    return meta


def _unique(path: Path) -> Path:
    if not path.exists():
        return path
    for i in range(2, 1000):
        p = path.with_name(f'{path.name}-{i}')
        if not p.exists():
            return p
    raise AnalysisError(f'too many earlier {path.name} files in {path.parent}; remove some')


def _rewrite_mcap(source: Path, target: Path, scan: _FileScan) -> _FileScan:
    """Copy the sound records of ``source`` into a new, indexed MCAP file ``target``.

    ``scan`` is ``source``'s scan: its damaged chunks are left out, and every schema and
    channel it found (the summary's too) is registered first, so the messages of sound chunks
    keep their topics even when the chunk that first defined them is the damaged one.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Message
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    skip = {d.offset for d in scan.damage if d.what == 'chunk'}
    tmp = target.with_name(f'{target.name}.recovering')
    with tmp.open('wb') as out:
        # Same chunk compression as the original; chunk CRCs on (the mcap writer's default).
        compression = CompressionType.ZSTD if scan.compression == 'zstd' else CompressionType.NONE
        writer = McapWriter(out, compression=compression)
        writer.start(
            profile='ros2',
            library=f'{scan.library} (recovered by psr_ros)' if scan.library else 'psr_ros',
        )
        schema_ids = {
            sid: writer.register_schema(sc.name, sc.encoding, sc.data)
            for sid, sc in sorted(scan.schemas.items())
        }
        channel_ids = {
            cid: writer.register_channel(
                c.topic,
                c.message_encoding,
                schema_ids.get(c.schema_id, 0),
                _channel_metadata(c, scan.schemas.get(c.schema_id)),
            )
            for cid, c in sorted(scan.channels.items())
        }

        def copy(m: Message) -> None:
            cid = channel_ids.get(m.channel_id)
            if cid is not None:  # else counted in scan.orphans: its definition is lost
                writer.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)

        with source.open('rb') as f:
            try:
                for offset, op, _, body in _walk_mcap(f, source):
                    if op == _OP_MESSAGE:
                        copy(Message.read(ReadDataStream(io.BytesIO(body)), len(body)))
                    if op != _OP_CHUNK or offset in skip:
                        continue
                    _, raw, problem = _open_chunk(body, source)
                    if raw is None:
                        raise AnalysisError(
                            f'{source}: chunk at byte {offset} read differently from the '
                            f'scan ({problem}): is the file still being written?'
                        )
                    o = 0
                    while o + 9 <= len(raw):
                        length = int.from_bytes(raw[o + 1 : o + 9], 'little')
                        if raw[o] == _OP_MESSAGE:
                            rec = raw[o + 9 : o + 9 + length]
                            copy(Message.read(ReadDataStream(io.BytesIO(rec)), length))
                        o += 9 + length
            except TruncatedRecord:
                pass  # the crash point: everything before it is copied
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, target)
    return _scan_mcap(target)


def _metadata(loc: LocatedBag, scans: list[_FileScan], version: int) -> dict[str, Any]:
    """rosbag2 metadata in the form ros2 bag (and the recorder's Rosbag2Writer) write it."""
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9, parse_qos

    topics = _merge(scans)
    dump = dump_qos_v9 if version >= 9 else dump_qos_v8

    def qos(text: str) -> Any:
        try:
            return dump(parse_qos(text)) if text else ([] if version >= 9 else '')
        except Exception:  # unreadable QoS text: record none rather than fail the recovery
            return [] if version >= 9 else ''

    def span(first: int | None, last: int | None) -> tuple[int, int]:
        if first is None or last is None:
            return 0, 0
        return first, last - first

    start, duration = span(
        min((s.first for s in scans if s.first is not None), default=None),
        max((s.last for s in scans if s.last is not None), default=None),
    )
    files = []
    for s in scans:
        fs, fd = span(s.first, s.last)
        files.append(
            {
                'path': s.path.name,
                'starting_time': {'nanoseconds_since_epoch': fs},
                'duration': {'nanoseconds': fd},
                'message_count': s.count,
            }
        )
    return {
        'rosbag2_bagfile_information': {
            'version': version,
            'storage_identifier': loc.storage,
            'relative_file_paths': [s.path.name for s in scans],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(s.count for s in scans),
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.msgtype,
                        'serialization_format': t.serialization_format or 'cdr',
                        'offered_qos_profiles': qos(t.qos),
                        'type_description_hash': t.rihs01 or _rihs01_for(t.msgtype, t.msgdef),
                    },
                    'message_count': t.count,
                }
                for t in topics.values()
            ],
            'compression_format': '',
            'compression_mode': '',
            'files': files,
            'custom_data': {'psr_ros.recovered': 'true'},
            'ros_distro': ROS_DISTRO,
        }
    }


def _write_metadata(directory: Path, meta: dict[str, Any]) -> Path:
    target = directory / 'metadata.yaml'
    tmp = directory / 'metadata.yaml.tmp'
    with tmp.open('w', encoding='utf-8') as f:
        yaml.safe_dump(meta, f, default_flow_style=False, sort_keys=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, target)
    return target


def _store_sqlite_metadata(path: Path, meta: dict[str, Any], version: int) -> None:
    """Also put the metadata in the .db3's ``metadata`` table, and its distribution in the
    ``schema`` table, as rosbag2 stores them."""
    con = sqlite3.connect(f'file:{path}?mode=rw', uri=True)
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if 'schema' in tables:
            # Files of older recorders name rosbags there; rosbag2 reads ros_distro from it.
            con.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))
        if 'metadata' in tables:
            text = yaml.safe_dump(
                meta['rosbag2_bagfile_information'], default_flow_style=False, sort_keys=False
            )
            # Replaces what rosbags stored at close: after a failed write it claims too much.
            con.execute('DELETE FROM metadata')
            con.execute(
                'INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)',
                (version, text.strip()),
            )
            con.commit()
    finally:
        con.close()


def recover_bag(path: str | Path, *, humble_compatible: bool = False) -> RecoverResult:
    """Make a crashed or damaged recording a valid bag again (a healthy bag is left alone).

    sqlite3: opening the database rolls back the transaction open at the crash. MCAP: a
    truncated or damaged file (a chunk failing its CRC, decompression or parsing, or a data
    section / summary CRC failing) is rebuilt from its sound chunks (records copied unchanged,
    but a channel lacking ``topic_type_hash`` gains it; index, summary and CRCs added; damaged
    chunks dropped and their messages counted in ``lost``) and the original kept as
    ``<file>.mcap.damaged``; sound files are kept as they are. ``metadata.yaml`` (version 9, or
    8, naming ``ros_distro: jazzy``) is (re)generated from what the storage holds when it is
    missing, does not open, or its message counts disagree with the storage; the old one
    is kept as ``metadata.yaml.damaged``.

    Args:
        path: The bag directory.
        humble_compatible: Write metadata version 8 (ROS 2 Humble) instead of 9.

    Returns:
        What was done and the messages per topic now in the bag.

    Raises:
        InputError: If the path is missing or not a bag directory.
        AnalysisError: If the rebuilt bag still does not open (the message says why).
    """
    p = Path(path)
    if p.is_file():
        raise InputError(f'{p} is a file; pass the bag directory that holds it')
    _restore_interrupted(p)
    loc = _locate(p)
    version = 8 if humble_compatible else 9
    scans = _scan(loc)
    mismatch = _metadata_mismatch(loc, _merge(scans))
    why_not = _reader_opens(p) if loc.metadata is not None else 'no metadata.yaml'
    rebuild = {s.path for s in scans if loc.storage == 'mcap' and (not s.complete or s.damage)}
    if why_not is None and not rebuild and not mismatch:
        return _healthy_result(loc)
    warnings: list[str] = _orphan_warnings(scans)
    rewritten: list[Path] = []
    damaged: list[Path] = []
    dropped: list[Damage] = []
    lost: dict[str, int] = {}
    for i, scan in enumerate(scans):
        f = scan.path
        if f not in rebuild:
            continue
        source = _unique(f.with_name(f'{f.name}.damaged'))
        os.replace(f, source)
        scans[i] = _rewrite_mcap(source, f, scan)
        rewritten.append(f)
        damaged.append(source)
        for d in scan.damage:
            if d.what == 'chunk':
                dropped.append(d)
                for topic, n in d.lost.items():
                    lost[topic] = lost.get(topic, 0) + n
            else:
                warnings.append(f'{d.describe()}; rebuilt from the chunks, which are sound')
        for cid, n in scan.orphans.items():
            name = f'(channel {cid}, definition lost)'
            lost[name] = lost.get(name, 0) + n
        if not scans[i].topics and not scan.complete:
            warnings.append(
                f'{f} held no complete chunk (crash before the first checkpoint): '
                f'no messages could be recovered from it'
            )
    rolled = [s.path for s in scans if s.rolled_back]
    if loc.metadata is not None:
        kept = _unique(loc.metadata.with_name('metadata.yaml.damaged'))
        os.replace(loc.metadata, kept)
        reason = (
            'disagreed with the storage' if mismatch
            else 'did not open' if why_not is not None
            else 'described the files before they were rebuilt'
        )
        warnings.append(f'the old metadata.yaml {reason}; kept as {kept.name}')
    meta = _metadata(loc, scans, version)
    written = _write_metadata(loc.directory, meta)
    if loc.storage == 'sqlite3':
        for s in scans:
            _store_sqlite_metadata(s.path, meta, version)
    why = _reader_opens(p)
    if why is not None:
        raise AnalysisError(f'{p} still does not open after recovery: {why}')
    topics = _merge(scans)
    counts = {name: t.count for name, t in sorted(topics.items())}
    last = max((t.last for t in topics.values() if t.last is not None), default=None)
    total = sum(counts.values())
    what = ', '.join(
        x
        for x in (
            f'rebuilt {len(rewritten)} truncated or damaged MCAP file(s)' if rewritten else '',
            f'dropped {len(dropped)} damaged chunk(s) holding {sum(lost.values())} message(s) '
            f'({_counts_text(lost)})' if dropped or lost else '',
            f'rolled back the uncommitted transaction of {len(rolled)} file(s)' if rolled else '',
            f'rewrote metadata.yaml from the storage ({"; ".join(mismatch)})' if mismatch
            else 'wrote metadata.yaml',
        )
        if x
    )
    return RecoverResult(
        path=p,
        storage=loc.storage,
        recovered=True,
        message=f'recovered {total} messages in {p}: {what}',
        messages=counts,
        total_messages=total,
        last_message_ns=last,
        rewritten=rewritten,
        damaged=damaged,
        rolled_back=rolled,
        metadata_written=written,
        dropped=dropped,
        lost=dict(sorted(lost.items())),
        metadata_corrected=mismatch,
        warnings=warnings,
    )


def _ends_with_magic(path: Path) -> bool:
    size = path.stat().st_size
    if size < 2 * len(_MCAP_MAGIC):
        return False
    with path.open('rb') as f:
        f.seek(size - len(_MCAP_MAGIC))
        return f.read() == _MCAP_MAGIC


def _restore_interrupted(directory: Path) -> None:
    """Undo a recovery that was itself interrupted between moving the original and the copy."""
    if not directory.is_dir():
        return
    for damaged in directory.glob('*.mcap.damaged'):
        original = damaged.with_name(damaged.name[: -len('.damaged')])
        if not original.exists():
            os.replace(damaged, original)
    for stale in directory.glob('*.mcap.recovering'):
        stale.unlink()


def _healthy_result(loc: LocatedBag) -> RecoverResult:
    from rosbags.rosbag2 import Reader

    with Reader(loc.path) as reader:
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        last = reader.end_time - 1 if reader.message_count else None
    total = sum(counts.values())
    return RecoverResult(
        path=loc.path,
        storage=loc.storage,
        recovered=False,
        message=f'{loc.path} is a healthy bag ({total} messages): nothing to do',
        messages=dict(sorted(counts.items())),
        total_messages=total,
        last_message_ns=last,
    )


# --- export_bag ---------------------------------------------------------------------------------


def _ns_text(ns: np.ndarray) -> list[str]:
    """Exact decimal seconds of int64 nanoseconds (float64 would round at ~0.2 us)."""
    sec, frac = np.divmod(ns.astype(np.int64), 1_000_000_000)
    return [f'{s}.{f:09d}' for s, f in zip(sec.tolist(), frac.tolist())]


def _topic_file(out_dir: Path, topic: str, fmt: str) -> Path:
    # '.' cannot occur in a ROS topic name, so '/a/b' -> 'a.b' never collides.
    return out_dir / f'{topic.strip("/").replace("/", ".") or "root"}.{fmt}'


def _export_rig(path: Path, topic: str, files: dict[str, Path]) -> ExportedTopic:
    try:
        cols = read_columns(path, topic)
    except BagError as err:
        raise InputError(f'cannot export {topic} from {path}: {err}') from err
    names = list(RIG_SAMPLE_UNITS)
    data: dict[str, np.ndarray] = {
        'log_time': cols.log_time,
        'stamp': cols.header_stamp_ns,
        'rig_stamp': cols.stamp_ns,
        **{n: getattr(cols, n) for n in names[3:]},
    }
    if 'csv' in files:
        with files['csv'].open('w', newline='', encoding='utf-8') as f:
            w = csv.writer(f)
            w.writerow([f'{n} [{u}]' for n, u in RIG_SAMPLE_UNITS.items()])
            # csv writes floats with repr: shortest text that reads back to the same float.
            w.writerows(
                zip(
                    _ns_text(data['log_time']),
                    _ns_text(data['stamp']),
                    _ns_text(data['rig_stamp']),
                    *(data[n].tolist() for n in names[3:]),
                )
            )
    if 'npz' in files:
        arrays = {
            'log_time': cols.log_time * 1e-9,
            'log_time_ns': cols.log_time,
            'stamp': cols.header_stamp_ns * 1e-9,
            'stamp_ns': cols.header_stamp_ns,
            'rig_stamp': cols.stamp,
            'rig_stamp_ns': cols.stamp_ns,
            **{n: data[n] for n in names[3:]},
        }
        # The keys are field names, never savez's allow_pickle, which mypy matches them against.
        np.savez(
            files['npz'],
            **arrays,  # type: ignore[arg-type]
            _columns=np.array(names),
            _units=np.array(list(RIG_SAMPLE_UNITS.values())),
        )
    return ExportedTopic(
        topic,
        RIG_SAMPLE,
        len(cols),
        [f'{n} [{u}]' for n, u in RIG_SAMPLE_UNITS.items()],
        list(files.values()),
    )


def _leaves(store: Typestore, msgtype: str,
            prefix: str = '') -> tuple[list[tuple[str, str]], list[str]]:
    """(dotted path, 'scalar' | 'array') of every exportable field, and the skipped ones."""
    from rosbags.interfaces import Nodetype

    leaves: list[tuple[str, str]] = []
    skipped: list[str] = []
    for name, (nodetype, detail) in store.fielddefs[msgtype][1]:
        path = f'{prefix}{name}'
        if nodetype == Nodetype.BASE:
            leaves.append((path, 'scalar'))
        elif nodetype == Nodetype.NAME and isinstance(detail, str):
            sub, skip = _leaves(store, detail, f'{path}.')
            leaves += sub
            skipped += skip
        elif detail[0][0] == Nodetype.BASE:  # array or sequence of numbers / strings
            leaves.append((path, 'array'))
        else:  # arrays of messages have no flat form
            skipped.append(path)
    return leaves, skipped


def _join(value: Any) -> str:
    return ';'.join(str(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value))


def _joined(get: Callable[[Any], Any]) -> Callable[[Any], str]:
    return lambda message: _join(get(message))


def _export_generic(reader: AnyReader, topic: str, files: dict[str, Path]) -> ExportedTopic:
    conns = [c for c in reader.connections if c.topic == topic]
    msgtype = conns[0].msgtype
    leaves, skipped = _leaves(reader.typestore, msgtype)
    getters: list[Callable[[Any], Any]] = []
    for path, kind in leaves:
        get = operator.attrgetter(path)
        getters.append(_joined(get) if kind == 'array' else get)
    names = ['log_time', *(p for p, _ in leaves)]
    log_ns: list[int] = []
    rows: list[list[Any]] = []
    for conn, t, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        log_ns.append(t)
        rows.append([g(msg) for g in getters])
    log = np.array(log_ns, dtype=np.int64)
    if 'csv' in files:
        with files['csv'].open('w', newline='', encoding='utf-8') as f:
            w = csv.writer(f)
            w.writerow(['log_time [s]', *names[1:]])
            w.writerows([t, *r] for t, r in zip(_ns_text(log), rows))
    if 'npz' in files:
        columns = list(zip(*rows)) if rows else [() for _ in leaves]
        arrays: dict[str, np.ndarray] = {'log_time': log * 1e-9, 'log_time_ns': log}
        for (path, _), values in zip(leaves, columns):
            arrays[path] = np.array(values) if values else np.array([], dtype=np.float64)
        np.savez(files['npz'], **arrays, _columns=np.array(names))  # type: ignore[arg-type]  # as above
    return ExportedTopic(
        topic, msgtype, len(rows), ['log_time [s]', *names[1:]], list(files.values()), skipped
    )


def export_bag(
    path: str | Path,
    out_dir: str | Path,
    topics: Sequence[str] | None = None,
    formats: Sequence[str] = ('csv', 'npz'),
    *,
    overwrite: bool = False,
) -> ExportResult:
    """Export topics of a bag to one CSV and/or NPZ file per topic.

    Files are named after the topic with ``/`` as ``.`` (``/psr/rig/sample`` ->
    ``psr.rig.sample.csv``). Times are log (receive) times; CSV times are exact decimal seconds
    since the epoch, floats are written shortest-exact.

    * RigSample topics (read with the columnar reader): CSV columns ``log_time [s]``,
      ``stamp [s]`` (header stamp), ``seq [1]``, ``theta [rad]``, ``q [rad/s]``, ``gamma [rad]``,
      ``gamma_dot [rad/s]``, ``delta_e [rad]``, ``delta_e_cmd [rad]``, ``airspeed [m/s]``,
      ``status [bits]``. The NPZ holds the same names as arrays (times in s as float64, plus
      exact ``log_time_ns`` and ``stamp_ns``) and ``_columns`` / ``_units`` listing them.
    * Other topics (decoded by rosbags from the bag's embedded definitions): ``log_time [s]``
      then every field, nested messages flattened to dotted names (``header.stamp.sec``).
      Arrays and sequences of numbers or strings become one ``;``-joined text column; arrays of
      messages are skipped (listed in ``skipped``). The NPZ holds ``log_time``,
      ``log_time_ns`` and one array per column, and ``_columns``.

    Args:
        path: Bag directory, or one .mcap / .db3 file (RigSample topics only without metadata).
        out_dir: Folder for the files (created if needed).
        topics: Topics to export (default: all topics that have messages).
        formats: Any of ``'csv'``, ``'npz'``.
        overwrite: Replace existing files instead of refusing.

    Raises:
        InputError: If the bag or a topic is missing, a format unknown, a file exists, the bag
            is damaged, or a non-RigSample topic is asked of a bag rosbags cannot open (recover
            it first).
    """
    bad = [f for f in formats if f not in ('csv', 'npz')]
    if bad or not formats:
        raise InputError(f'export format(s) {", ".join(bad) or "(none)"} unknown; use csv, npz')
    info = bag_info(path, seq_gaps=False)
    present = {t.name: t for t in info.topics}
    chosen = list(topics) if topics else [t.name for t in info.topics if t.count]
    missing = [t for t in chosen if t not in present]
    if missing:
        raise InputError(
            f'topic(s) {", ".join(missing)} not in {info.path}; topics present: '
            f'{", ".join(present) or "none"}'
        )
    out = Path(out_dir)
    plan = {t: {fmt: _topic_file(out, t, fmt) for fmt in dict.fromkeys(formats)} for t in chosen}
    existing = [p for files in plan.values() for p in files.values() if p.exists()]
    if existing and not overwrite:
        raise InputError(
            f'{existing[0]} exists already ({len(existing)} file(s) would be '
            f'overwritten); choose another folder or pass overwrite'
        )
    if info.damage:
        raise InputError(
            f'{info.path} is damaged ({info.damage[0].describe()}); run psr bag recover '
            f'{info.path} first: it drops damaged chunks and says what was lost'
        )
    generic = [t for t in chosen if present[t].msgtype != RIG_SAMPLE]
    if generic and info.needs_recovery:
        raise InputError(
            f'{info.path} must be recovered before exporting {", ".join(generic)} '
            f'(run: psr bag recover {info.path})'
        )
    out.mkdir(parents=True, exist_ok=True)
    results: list[ExportedTopic] = []
    reader = None
    try:
        for t in chosen:
            if present[t].msgtype == RIG_SAMPLE:
                results.append(_export_rig(info.path, t, plan[t]))
                continue
            if reader is None:
                reader = _open_anyreader(info.path)
            results.append(_export_generic(reader, t, plan[t]))
    finally:
        if reader is not None:
            reader.close()
    return ExportResult(info.path, out, results)


def _open_anyreader(path: Path) -> AnyReader:
    from rosbags.highlevel import AnyReader

    # Embedded definitions win; the typestore only serves bags recorded without them.
    reader = AnyReader([path], default_typestore=psr_typestore())
    try:
        reader.open()
    except Exception as err:  # rosbags reader errors
        raise InputError(f'rosbags cannot open {path}: {err}') from err
    return reader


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
