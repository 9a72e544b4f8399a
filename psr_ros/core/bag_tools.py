"""Offline rosbag2 utilities: inspect, recover after a crash, export to CSV / NPZ.

Each function returns a dataclass result (rendered by ``psr bag``, consumed by tests and
scripts) and raises :class:`~psr_ros.errors.InputError` for a path that is not a usable bag.

* :func:`bag_info` reads the storage files themselves, not ``metadata.yaml``, so it reports a
  crashed recording (no metadata, a truncated MCAP, an uncommitted sqlite3 journal) as it can
  be recovered; ``metadata_present`` and ``needs_recovery`` say whether it must be.
* :func:`recover_bag` makes a crashed bag readable again. sqlite3: the database is opened
  normally, which rolls back the uncommitted transaction, and ``metadata.yaml`` is generated
  from its tables. MCAP: every complete chunk of a truncated file is read with the mcap stream
  (non-seeking) reader and copied, records unchanged, into a new file with an index and
  summary; the damaged original is kept beside it as ``<file>.mcap.damaged``. A healthy bag is
  left alone. Messages since the writer's last checkpoint are lost: they never reached the
  file complete.
* :func:`export_bag` writes one CSV and/or NPZ per topic (see its docstring for the columns).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import operator
import os
import re
import sqlite3
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from psr_ros.core.bag_columns import BagColumnsError, read_columns
from psr_ros.core.bag_types import RIG_SAMPLE, psr_typestore
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from mcap.records import Channel, Schema

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_MAX_GAPS_LISTED = 10

RIG_SAMPLE_UNITS = {
    'log_time': 's',
    'stamp': 's',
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
        needs_recovery: True if rosbags / ``ros2 bag`` cannot open the bag as it is; run
            :func:`recover_bag`.
        message_count: Messages over all topics.
        start_ns: Log time of the first message, ns (None if empty).
        end_ns: Log time of the last message, ns (None if empty).
        duration_s: ``end_ns - start_ns``, s.
        topics: Per topic, sorted by name.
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
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (paths as strings)."""
        return _plain(self)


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
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (paths as strings)."""
        return _plain(self)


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
        return _plain(self)


# --- locating a bag -----------------------------------------------------------------------------


def _natural_key(path: Path) -> list[object]:
    return [int(t) if t.isdigit() else t for t in re.split(r'(\d+)', path.name)]


@dataclass
class _Located:
    path: Path  # the bag directory, or the storage file given
    directory: Path
    storage: str
    files: list[Path]
    metadata: Path | None  # metadata.yaml if it exists


def find_bags(path: str | Path) -> list[Path]:
    """Bags at ``path``: itself if it is a bag, else the bags directly inside it (a split run).

    Args:
        path: A bag directory, a storage file, or a folder of bags.

    Raises:
        InputError: If ``path`` does not exist or holds no bag.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f'bag {p} does not exist; check the path')
    if p.is_file() or _is_bag_dir(p):
        return [p]
    inner = sorted((d for d in p.iterdir() if d.is_dir() and _is_bag_dir(d)), key=_natural_key)
    if not inner:
        raise InputError(f'{p} is not a rosbag2 bag: it holds no .mcap or .db3 file, nor bags')
    return inner


def _is_bag_dir(d: Path) -> bool:
    # A damaged original alone is a bag whose recovery was interrupted: recover_bag resumes it.
    return bool(
        _storage_files(d) or (d / 'metadata.yaml').is_file() or any(d.glob('*.mcap.damaged'))
    )


def _storage_files(d: Path) -> list[Path]:
    return sorted([*d.glob('*.mcap'), *d.glob('*.db3')], key=_natural_key)


def _locate(path: str | Path) -> _Located:
    p = Path(path)
    if not p.exists():
        raise InputError(f'bag {p} does not exist; check the path')
    if p.is_file():
        kinds = {'.mcap': 'mcap', '.db3': 'sqlite3'}
        if p.suffix not in kinds:
            raise InputError(f'{p} is neither a bag directory nor a .mcap / .db3 storage file')
        return _Located(p, p.parent, kinds[p.suffix], [p], None)
    meta = p / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            mode = str(info.get('compression_mode') or 'none').lower()
        except Exception:  # unreadable metadata: the storage files still tell the truth
            mode = 'none'
        if mode != 'none':
            raise InputError(
                f'{p} uses {mode} compression, which psr bag does not handle; decompress it '
                f'first (rosbags-convert or ros2 bag convert)'
            )
    mcaps = sorted(p.glob('*.mcap'), key=_natural_key)
    db3s = sorted(p.glob('*.db3'), key=_natural_key)
    if mcaps and db3s:
        raise InputError(f'{p} holds both .mcap and .db3 files; pass one file explicitly')
    if not (mcaps or db3s):
        bags = [d.name for d in p.iterdir() if d.is_dir() and _storage_files(d)]
        if bags:
            raise InputError(
                f'{p} is a folder of {len(bags)} bags (a split recording: '
                f'{", ".join(sorted(bags, key=lambda n: _natural_key(Path(n)))[:5])}'
                f'{", ..." if len(bags) > 5 else ""}); pass one of them'
            )
        raise InputError(f'{p} holds no .mcap or .db3 storage file: not a rosbag2 bag')
    return _Located(
        p, p, 'mcap' if mcaps else 'sqlite3', mcaps or db3s, meta if meta.is_file() else None
    )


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


class _Truncated(Exception):
    """The file ended inside a record."""


class _StrictReader:
    """A file wrapper whose short reads raise, so the mcap stream reader never sees a partial
    record (its own stream returns short data silently and would yield a cut-off chunk)."""

    def __init__(self, f: io.BufferedReader) -> None:
        self._f = f

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if n is not None and n > 0 and len(data) < n:
            raise _Truncated()
        return data


def _mcap_records(path: Path, emit_chunks: bool) -> Iterator[Any]:
    """Records of an MCAP file in order; raises _Truncated where a crash cut it off."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with path.open('rb') as f:
        reader = StreamReader(_StrictReader(f), emit_chunks=emit_chunks)  # type: ignore[arg-type]
        try:
            yield from reader.records
        except (McapError, ValueError, UnicodeDecodeError) as err:
            raise InputError(f'{path} is not a readable MCAP file: {err}') from err


def _decompress(chunk: Any, path: Path) -> bytes:
    if chunk.compression == '':
        return chunk.data
    try:
        if chunk.compression == 'zstd':
            import zstandard

            return zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
        if chunk.compression == 'lz4':
            import lz4.frame

            return lz4.frame.decompress(chunk.data)
    except Exception as err:  # decompressor errors on a corrupted chunk
        raise InputError(f'{path}: a chunk cannot be decompressed: {err}') from err
    raise InputError(f'{path}: MCAP chunk compression {chunk.compression!r} is not supported')


class _McapTopics:
    """Schemas and channels seen so far in an MCAP file, as topics of a _FileScan."""

    def __init__(self, scan: _FileScan) -> None:
        self.scan = scan
        self.schemas: dict[int, Schema] = {}
        self.by_channel: dict[int, _TopicScan] = {}

    def schema(self, s: Schema) -> None:
        self.schemas.setdefault(s.id, s)

    def channel(self, c: Channel) -> None:
        if c.id in self.by_channel:
            return
        s = self.schemas.get(c.schema_id)
        msgtype = s.name if s is not None else ''
        t = self.scan.topics.get(c.topic)
        if t is None:
            t = _TopicScan(
                c.topic,
                msgtype,
                c.message_encoding,
                c.metadata.get('offered_qos_profiles', ''),
                c.metadata.get('topic_type_hash', ''),
                s.data.decode('utf-8', 'replace') if s is not None else '',
            )
            self.scan.topics[c.topic] = t
        self.by_channel[c.id] = t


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
        t = topics.by_channel.get(int(c))
        if t is None:
            raise InputError(f'{path}: a message uses channel {int(c)}, never defined')
        sel = log[cid == c]
        t.add(len(sel), int(sel.min()), int(sel.max()))


def _scan_mcap(path: Path) -> _FileScan:
    """Topics and per-topic counts of an MCAP file, stopping at a crash's truncation."""
    from mcap.records import Channel, Chunk, Footer, Header, Message, Schema

    scan = _FileScan(path, complete=False)
    topics = _McapTopics(scan)
    try:
        for rec in _mcap_records(path, emit_chunks=True):
            if isinstance(rec, Chunk):
                scan.compression = scan.compression or rec.compression
                _chunk_messages(_decompress(rec, path), topics, path)
            elif isinstance(rec, Schema):
                topics.schema(rec)
            elif isinstance(rec, Channel):
                topics.channel(rec)
            elif isinstance(rec, Message):
                t = topics.by_channel.get(rec.channel_id)
                if t is not None:
                    t.add(1, rec.log_time, rec.log_time)
            elif isinstance(rec, Header):
                scan.library = rec.library
            elif isinstance(rec, Footer):
                scan.complete = True
    except _Truncated:
        scan.complete = False
    return scan


def _scan(loc: _Located) -> list[_FileScan]:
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


# --- bag_info -----------------------------------------------------------------------------------


def _seq_gaps(seq: np.ndarray, log_time: np.ndarray) -> SeqGaps:
    if len(seq) < 2:
        return SeqGaps(0, 0, 0, 0)
    step = np.diff(seq.astype(np.int64)) % (1 << 32)  # the uint32 counter wraps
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

    Returns:
        Per-topic counts, rates, spans and gaps, and whether the bag needs recovering.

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
            except BagColumnsError as err:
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
        needs_recovery=loc.path.is_dir() and why is not None,
        message_count=sum(t.count for t in topics.values()),
        start_ns=start,
        end_ns=end,
        duration_s=(end - start) * 1e-9 if start is not None and end is not None else 0.0,
        topics=infos,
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


def _unique(path: Path) -> Path:
    if not path.exists():
        return path
    for i in range(2, 1000):
        p = path.with_name(f'{path.name}-{i}')
        if not p.exists():
            return p
    raise AnalysisError(f'too many earlier {path.name} files in {path.parent}; remove some')


def _rewrite_mcap(source: Path, target: Path) -> _FileScan:
    """Copy every complete record of ``source`` into a new, indexed MCAP file ``target``."""
    from mcap.records import Channel, Header, Message, Schema
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    tmp = target.with_name(f'{target.name}.recovering')
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    compression = CompressionType.NONE
    try:
        # Same chunk compression as the original, if that can be seen without a full pass.
        if _scan_first_chunk_compression(source) == 'zstd':
            compression = CompressionType.ZSTD
    except _Truncated:
        pass
    with tmp.open('wb') as out:
        writer = McapWriter(out, compression=compression)
        started = False
        try:
            for rec in _mcap_records(source, emit_chunks=False):
                if isinstance(rec, Header):
                    writer.start(
                        profile=rec.profile or 'ros2',
                        library=f'{rec.library} (recovered by psr_ros)',
                    )
                    started = True
                    continue
                if not started:
                    writer.start(profile='ros2', library='psr_ros recover_bag')
                    started = True
                if isinstance(rec, Schema) and rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channel_ids:
                    channel_ids[rec.id] = writer.register_channel(
                        rec.topic,
                        rec.message_encoding,
                        schema_ids.get(rec.schema_id, 0),
                        dict(rec.metadata),
                    )
                elif isinstance(rec, Message):
                    cid = channel_ids.get(rec.channel_id)
                    if cid is None:
                        raise InputError(
                            f'{source}: a message uses channel {rec.channel_id}, never defined'
                        )
                    writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
        except _Truncated:
            pass  # the crash point: everything before it is copied
        if not started:
            writer.start(profile='ros2', library='psr_ros recover_bag')
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, target)
    return _scan_mcap(target)


def _scan_first_chunk_compression(path: Path) -> str:
    from mcap.records import Chunk

    for rec in _mcap_records(path, emit_chunks=True):
        if isinstance(rec, Chunk):
            return rec.compression
    return ''


def _metadata(loc: _Located, scans: list[_FileScan], version: int) -> dict[str, Any]:
    """rosbag2 metadata in the form rosbags' Writer (and ros2 bag) write it."""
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
            'ros_distro': 'rosbags',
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
    """Also put the metadata in the .db3's ``metadata`` table, as rosbags does at close."""
    con = sqlite3.connect(f'file:{path}?mode=rw', uri=True)
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if 'metadata' in tables and not con.execute('SELECT 1 FROM metadata').fetchone():
            text = yaml.safe_dump(
                meta['rosbag2_bagfile_information'], default_flow_style=False, sort_keys=False
            )
            con.execute(
                'INSERT INTO metadata(metadata_version, metadata) VALUES(?, ?)',
                (version, text.strip()),
            )
            con.commit()
    finally:
        con.close()


def recover_bag(path: str | Path, *, humble_compatible: bool = False) -> RecoverResult:
    """Make a crashed recording a valid bag again (idempotent: a healthy bag is left alone).

    sqlite3: opening the database rolls back the transaction open at the crash; the
    ``metadata.yaml`` (version 9, or 8) is generated from its tables. MCAP: a truncated file is
    rebuilt from its complete chunks (records copied unchanged, index and summary added) and the
    original kept as ``<file>.mcap.damaged``; complete files are kept as they are. A missing or
    unreadable ``metadata.yaml`` is (re)generated; an unreadable one is kept as
    ``metadata.yaml.damaged``.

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
    if (
        loc.metadata is not None
        and _reader_opens(p) is None
        and all(_ends_with_magic(f) for f in loc.files if loc.storage == 'mcap')
    ):
        return _healthy_result(loc)
    warnings: list[str] = []
    rewritten: list[Path] = []
    damaged: list[Path] = []
    scans: list[_FileScan] = []
    for f in loc.files:
        if loc.storage == 'sqlite3':
            scans.append(_scan_sqlite(f))
            continue
        scan = _scan_mcap(f)
        if not scan.complete:
            source = _unique(f.with_name(f'{f.name}.damaged'))
            os.replace(f, source)
            scan = _rewrite_mcap(source, f)
            rewritten.append(f)
            damaged.append(source)
        scans.append(scan)
        if not scan.topics:
            warnings.append(
                f'{f} held no complete chunk (crash before the first checkpoint): '
                f'no messages could be recovered from it'
            )
    rolled = [s.path for s in scans if s.rolled_back]
    if loc.metadata is not None:
        kept = _unique(loc.metadata.with_name('metadata.yaml.damaged'))
        os.replace(loc.metadata, kept)
        warnings.append(f'the old metadata.yaml did not open; kept as {kept.name}')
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
            f'rebuilt {len(rewritten)} truncated MCAP file(s)' if rewritten else '',
            f'rolled back the uncommitted transaction of {len(rolled)} file(s)' if rolled else '',
            'wrote metadata.yaml',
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


def _healthy_result(loc: _Located) -> RecoverResult:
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
    except BagColumnsError as err:
        raise InputError(f'cannot export {topic} from {path}: {err}') from err
    names = list(RIG_SAMPLE_UNITS)
    data: dict[str, np.ndarray] = {
        'log_time': cols.log_time,
        'stamp': cols.stamp_ns,
        **{n: getattr(cols, n) for n in names[2:]},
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
                    *(data[n].tolist() for n in names[2:]),
                )
            )
    if 'npz' in files:
        arrays = {
            'log_time': cols.log_time * 1e-9,
            'log_time_ns': cols.log_time,
            'stamp': cols.stamp,
            'stamp_ns': cols.stamp_ns,
            **{n: data[n] for n in names[2:]},
        }
        np.savez(
            files['npz'],
            **arrays,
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


def _leaves(store: Any, msgtype: str, prefix: str = '') -> tuple[list[tuple[str, str]], list[str]]:
    """(dotted path, 'scalar' | 'array') of every exportable field, and the skipped ones."""
    from rosbags.typesys.base import Nodetype

    leaves: list[tuple[str, str]] = []
    skipped: list[str] = []
    for name, (nodetype, detail) in store.fielddefs[msgtype][1]:
        path = f'{prefix}{name}'
        if nodetype == Nodetype.BASE:
            leaves.append((path, 'scalar'))
        elif nodetype == Nodetype.NAME:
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


def _export_generic(reader: Any, topic: str, files: dict[str, Path]) -> ExportedTopic:
    conns = [c for c in reader.connections if c.topic == topic]
    msgtype = conns[0].msgtype
    leaves, skipped = _leaves(reader.typestore, msgtype)
    getters: list[Callable[[Any], Any]] = []
    for path, kind in leaves:
        get = operator.attrgetter(path)
        getters.append((lambda m, g=get: _join(g(m))) if kind == 'array' else get)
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
        np.savez(files['npz'], **arrays, _columns=np.array(names))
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
        InputError: If the bag or a topic is missing, a format unknown, a file exists, or a
            non-RigSample topic is asked of a bag rosbags cannot open (recover it first).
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


def _open_anyreader(path: Path) -> Any:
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
    lines += [f'Warning:      {w}' for w in info.warnings]
    return '\n'.join(lines)
