"""Scanning a bag's storage files for the info and recover tools: topics and counts read from
the files themselves (not metadata.yaml), every MCAP CRC checked, the :class:`Damage` found, and
the checks of metadata.yaml against the storage; also what the tools' results share."""

from __future__ import annotations

import dataclasses
import io
import os
import sqlite3
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from psr_ros.core.bag.storage import (
    MCAP_MAGIC,
    BagFormatError,
    LocatedBag,
    TruncatedRecord,
    decompress,
    locate_bag,
    mcap_records,
)
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from mcap.records import Channel, Chunk, Schema

OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x03, 0x04, 0x05


# --- results shared by the tools ----------------------------------------------------------------


def json_ready(value: Any) -> Any:
    """JSON-ready copy: paths as strings, dataclasses as dicts."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: json_ready(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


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
                f'; it holds {held} message(s) ({counts_text(self.lost)})'
                if self.lost
                else '; its message count is unknown (no message index after it)'
            )
        return text


def counts_text(counts: dict[str, int]) -> str:
    return ', '.join(f'{topic}: {n}' for topic, n in sorted(counts.items()))


# --- locating a bag -----------------------------------------------------------------------------


def locate_uncompressed(path: str | Path) -> LocatedBag:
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
class FileScan:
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


def _scan_sqlite(path: Path) -> FileScan:
    """Topics and per-topic counts of a .db3; opening it rolls back an uncommitted journal."""
    journal = Path(f'{path}-journal')
    hot = journal.exists() and journal.stat().st_size > 0
    scan = FileScan(path)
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


OP_FOOTER, OP_CHUNK, OP_MESSAGE_INDEX, OP_DATA_END = 0x02, 0x06, 0x07, 0x0F
_FOOTER_SIZE = 9 + 20


def walk_mcap(f: io.BufferedReader, path: Path) -> Iterator[tuple[int, int, bytes, bytes]]:
    """Top-level records of an MCAP file: (offset, opcode, 9-byte head, body).

    The reader's own walk (``storage.mcap_records``), with the record head the MCAP CRCs
    cover; stops after the Footer and raises TruncatedRecord where the file ends in a record.
    """
    for offset, op, body in mcap_records(f, os.fstat(f.fileno()).st_size):
        yield offset, op, bytes([op]) + len(body).to_bytes(8, 'little'), body


def open_chunk(body: bytes, path: Path) -> tuple[Chunk | None, bytes | None, str]:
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

    def __init__(self, scan: FileScan) -> None:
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
        if op == OP_MESSAGE:
            offsets.append(o)
        elif op == OP_SCHEMA:
            topics.schema(Schema.read(ReadDataStream(io.BytesIO(raw[o + 9 : end]))))
        elif op == OP_CHANNEL:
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


def scan_mcap(path: Path) -> FileScan:
    """Topics and per-topic counts of an MCAP file, checking every CRC it carries.

    A chunk that fails its CRC (or cannot be decompressed or parsed) is not counted: it is
    listed in ``damage`` with the messages its message index says it held. The data section
    and summary CRCs are checked too. Stops at a crash's truncation.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, DataEnd, Header, Message, MessageIndex, Schema

    scan = FileScan(path, complete=False)
    topics = _McapTopics(scan)
    lost: dict[int, int] | None = None  # per channel, of the damaged chunk just read
    chunk_index = 0
    data_crc = zlib.crc32(MCAP_MAGIC)
    data_end: tuple[int, int] | None = None  # (offset, stored CRC)
    summary = bytearray()
    summary_at = 0

    def read(cls: Any, body: bytes) -> Any:
        return cls.read(ReadDataStream(io.BytesIO(body)))

    with path.open('rb') as f:
        try:
            for offset, op, head, body in walk_mcap(f, path):
                if data_end is None and op != OP_DATA_END:
                    data_crc = zlib.crc32(body, zlib.crc32(head, data_crc))
                elif op != OP_DATA_END:
                    if not summary:
                        summary_at = offset
                    summary += head + body
                if op == OP_CHUNK:
                    chunk, raw, problem = open_chunk(body, path)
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
                elif op == OP_MESSAGE_INDEX and lost is not None:
                    # The message indexes after a chunk say what a damaged chunk held.
                    index = read(MessageIndex, body)
                    lost[index.channel_id] = lost.get(index.channel_id, 0) + len(index.records)
                elif op == OP_SCHEMA:
                    topics.schema(read(Schema, body))
                elif op == OP_CHANNEL:
                    topics.channel(read(Channel, body))
                elif op == OP_MESSAGE:
                    m = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
                    topics.add(m.channel_id, 1, m.log_time, m.log_time)
                elif op == OP_DATA_END:
                    data_end = (offset, read(DataEnd, body).data_section_crc)
                elif op == 0x01:
                    scan.library = read(Header, body).library
                elif op == OP_FOOTER:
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


def _check_summary(scan: FileScan, footer: bytes, summary: bytes, at: int, head: bytes) -> None:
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


def scan_bag(loc: LocatedBag) -> list[FileScan]:
    return [_scan_sqlite(f) if loc.storage == 'sqlite3' else scan_mcap(f) for f in loc.files]


def merge_topics(scans: Iterable[FileScan]) -> dict[str, _TopicScan]:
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


def reader_opens(path: Path) -> str | None:
    """None if rosbags opens the bag directory, else why not."""
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises several reader errors
        return str(err) or type(err).__name__
    reader.close()
    return None


def metadata_mismatch(loc: LocatedBag, topics: dict[str, _TopicScan]) -> list[str]:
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
    except Exception:  # unreadable metadata: reader_opens reports that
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


def orphan_warnings(scans: Iterable[FileScan]) -> list[str]:
    return [
        f'{s.path}: {sum(s.orphans.values())} message(s) of channel(s) '
        f'{", ".join(str(c) for c in sorted(s.orphans))}, whose definition was in a damaged '
        f'chunk: they cannot be decoded and are not counted'
        for s in scans
        if s.orphans
    ]


def _ends_with_magic(path: Path) -> bool:
    size = path.stat().st_size
    if size < 2 * len(MCAP_MAGIC):
        return False
    with path.open('rb') as f:
        f.seek(size - len(MCAP_MAGIC))
        return f.read() == MCAP_MAGIC
