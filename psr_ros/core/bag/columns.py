"""Fast columnar reader of RigSample topics in ROS 2 bags (MCAP and sqlite3).

Payloads of a fixed-layout CDR message are decoded vectorised: a CDR layout is computed from
the message definition for each header string length, checked against every payload, and
read as strided numpy views over the storage bytes (a decompressed MCAP chunk, or the joined
sqlite3 blobs). Any payload that does not fit (another encapsulation, a size that does not
match its string length) goes through rosbags' generic deserializer instead, so the result is
always what rosbags would decode. Crashed recordings are read too: a directory without
metadata.yaml, a truncated MCAP (every complete chunk is used), an uncommitted sqlite3
journal (rolled back by opening the database normally).

``read_sweep_states`` reads the few-Hz SweepStatus topic of the sweep manager, if the bag
has one, through rosbags.
"""

from __future__ import annotations

import io
import sqlite3
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol, cast

import numpy as np

from psr_ros.core.bag.storage import (
    MCAP_MAGIC,
    BagError,
    BagFormatError,
    LocatedBag,
    TopicError,
    TruncatedRecord,
    decompress,
    locate_bag,
    mcap_records,
)
from psr_ros.core.bag.types import RIG_SAMPLE, RIG_SAMPLE_VALUES, SWEEP_STATUS, psr_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

DEFAULT_TOPIC = '/psr/rig/sample'

VALUE_COLUMNS = RIG_SAMPLE_VALUES
"""RigSample fields read into columns, besides the stamps."""

_COLUMN_DTYPES: dict[str, np.dtype] = {
    'sec': np.dtype('<i4'),
    'nanosec': np.dtype('<u4'),
    'rig_sec': np.dtype('<i4'),
    'rig_nanosec': np.dtype('<u4'),
    'seq': np.dtype('<u4'),
    'status': np.dtype('<u2'),
    **{c: np.dtype('<f8') for c in VALUE_COLUMNS if c not in ('seq', 'status')},
}
_FIELD_PATHS = {'sec': 'header.stamp.sec', 'nanosec': 'header.stamp.nanosec',
                'rig_sec': 'rig_stamp.sec', 'rig_nanosec': 'rig_stamp.nanosec'} | {
    c: c for c in VALUE_COLUMNS
}
# Recordings made before RigSample carried rig_stamp had the rig time in header.stamp.
_RIG_STAMP_FALLBACK = {'rig_sec': 'sec', 'rig_nanosec': 'nanosec'}

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_MSG_HEAD = 9 + 22  # record opcode + length, then channel, sequence, log and publish time
_MIN_RUN = 256  # messages: a shorter run of one topic is decoded with the chunk's scattered ones
_CDR_LE = (0x00, 0x01)


@dataclass
class RigSampleColumns:
    """A RigSample topic as numpy columns, one row per message, in receive-time order.

    Attributes:
        stamp: Rig sample time (rig_stamp; header.stamp in recordings without it), s, float64.
        stamp_ns: The same, ns, int64 (exact).
        header_stamp_ns: header.stamp (ROS time of acquisition), ns, int64.
        seq: Rig frame counter, uint32.
        theta: Pitch angle, rad.
        q: Pitch rate, rad/s.
        gamma: Heave angle, rad.
        gamma_dot: Heave rate, rad/s.
        delta_e: Measured tailplane deflection, rad.
        delta_e_cmd: Commanded deflection in force, rad.
        airspeed: Airspeed, m/s.
        status: RigSample.STATUS_* bits, uint16.
        log_time: Time the recorder received the message, ns since the epoch, int64.
        topic: Topic read.
        storage: ``'mcap'`` or ``'sqlite3'``.
        method: How payloads were decoded: ``'fixed-layout'`` (vectorised), ``'generic'``
            (rosbags deserializer per message), ``'fixed-layout+generic'`` (both: the counts
            say how many each), or ``'anyreader'`` (compressed bags, via rosbags AnyReader).
        n_fixed: Messages decoded on the fixed-layout path.
        n_generic: Messages decoded by the generic deserializer.
        files: Storage files read.
        truncated: True if a storage file ended mid-record (crashed recording).
        rig_stamped: False if the recording's RigSample has no rig_stamp (the stamps are then
            its header stamps, which such recordings filled with rig time).
        warnings: Notes on anything recovered from (missing metadata, truncation, ...).
    """

    stamp: np.ndarray
    stamp_ns: np.ndarray
    header_stamp_ns: np.ndarray
    seq: np.ndarray
    theta: np.ndarray
    q: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray
    delta_e: np.ndarray
    delta_e_cmd: np.ndarray
    airspeed: np.ndarray
    status: np.ndarray
    log_time: np.ndarray
    topic: str
    storage: str
    method: str
    n_fixed: int
    n_generic: int
    files: tuple[Path, ...] = ()
    truncated: bool = False
    rig_stamped: bool = True
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        """Number of messages."""
        return len(self.log_time)


# --- CDR layout ---------------------------------------------------------------------------------

_BASE_DTYPES = {
    'bool': '<u1',
    'byte': '<u1',
    'char': '<u1',
    'int8': '<i1',
    'uint8': '<u1',
    'int16': '<i2',
    'uint16': '<u2',
    'int32': '<i4',
    'uint32': '<u4',
    'int64': '<i8',
    'uint64': '<u8',
    'float32': '<f4',
    'float64': '<f8',
}


@dataclass(frozen=True)
class _Token:
    path: str
    dtype: np.dtype | None  # None: a string


def _flatten(store: Typestore, msgtype: str, prefix: str = '') -> list[_Token] | None:
    """Leaf fields in CDR order, or None if a field has no fixed layout (arrays, sequences)."""
    from rosbags.interfaces import Nodetype

    out: list[_Token] = []
    for name, (nodetype, detail) in store.fielddefs[msgtype][1]:
        path = f'{prefix}{name}'
        if nodetype == Nodetype.BASE:
            typ = detail[0]
            if typ == 'string':
                out.append(_Token(path, None))
            elif typ in _BASE_DTYPES:
                out.append(_Token(path, np.dtype(_BASE_DTYPES[typ])))
            else:
                return None
        elif nodetype == Nodetype.NAME and isinstance(detail, str):
            sub = _flatten(store, detail, f'{path}.')
            if sub is None:
                return None
            out += sub
        else:
            return None
    return out


@dataclass(frozen=True)
class _Layout:
    """Byte offsets (from the start of the CDR payload) of each leaf, for one string length."""

    size: int
    offsets: dict[str, tuple[int, np.dtype]]


class _Codec:
    """Fixed CDR layouts of one message type, keyed by the length of its single string."""

    def __init__(self, store: Typestore, msgtype: str) -> None:
        self.store = store
        self.msgtype = msgtype
        tokens = _flatten(store, msgtype)
        strings = [t for t in tokens or () if t.dtype is None]
        # Only one string keeps the layout a function of one length read at a fixed offset.
        self.tokens = tokens if tokens is not None and len(strings) == 1 else None
        self._cache: dict[int, _Layout] = {}
        leaves = self._leaf_paths()
        self.rig_stamped = all(_FIELD_PATHS[c] in leaves for c in _RIG_STAMP_FALLBACK)
        self.paths = {c: p for c, p in _FIELD_PATHS.items()
                      if self.rig_stamped or c not in _RIG_STAMP_FALLBACK}
        missing = [p for p in self.paths.values() if p not in leaves]
        if missing:
            raise BagError(
                f'{msgtype} as defined in the bag has no field(s) {", ".join(missing)}: it is '
                f'not a RigSample this reader understands'
            )
        self.strlen_offset = self.layout(0).offsets['__strlen'][0] if self.tokens else -1

    def _leaf_paths(self) -> set[str]:
        if self.tokens is not None:
            return {t.path for t in self.tokens}
        # No fixed layout: check the names by walking the definition loosely.
        names: set[str] = set()

        def walk(msgtype: str, prefix: str) -> None:
            for name, (_, detail) in self.store.fielddefs[msgtype][1]:
                names.add(f'{prefix}{name}')
                if isinstance(detail, str) and detail in self.store.fielddefs:
                    walk(detail, f'{prefix}{name}.')

        walk(self.msgtype, '')
        return names

    def layout(self, strlen: int) -> _Layout:
        """Layout when the string's length field (which counts the NUL) is ``strlen``."""
        lay = self._cache.get(strlen)
        if lay is not None:
            return lay
        assert self.tokens is not None
        pos = 0  # CDR aligns relative to the end of the 4-byte encapsulation header
        offsets: dict[str, tuple[int, np.dtype]] = {}
        for tok in self.tokens:
            if tok.dtype is None:
                pos += -pos % 4
                offsets['__strlen'] = (4 + pos, np.dtype('<u4'))
                pos += 4 + strlen
            else:
                size = tok.dtype.itemsize
                pos += -pos % size
                offsets[tok.path] = (4 + pos, tok.dtype)
                pos += size
        lay = _Layout(4 + pos, offsets)
        self._cache[strlen] = lay
        return lay

    def fits(self, lay: _Layout, payload_size: int) -> bool:
        """Whether a payload of this size has the layout."""
        # rclpy's serializer pads a message to a multiple of 4 bytes (a RigSample with frame
        # 'psr_rig': 94 bytes, recorded as 96); the padding holds no field.
        return payload_size in (lay.size, lay.size + -lay.size % 4)

    def payload_offsets(self, data: bytes, fields: tuple[str, ...]) -> tuple[int, ...] | None:
        """Byte offsets of ``fields`` in one payload, or None if it has no fixed layout."""
        if (self.tokens is None or len(data) < self.strlen_offset + 4
                or (data[0], data[1]) != _CDR_LE):
            return None
        lay = self.layout(int.from_bytes(data[self.strlen_offset:self.strlen_offset + 4],
                                         'little'))
        if not self.fits(lay, len(data)):
            return None
        return tuple(lay.offsets[self.paths.get(f, f)][0] for f in fields)

    def decode_one(self, data: bytes) -> dict[str, float | int]:
        """Decode one payload with rosbags' generic deserializer."""
        return _message_columns(self.store.deserialize_cdr(data, self.msgtype))


def fixed_layout_codec(store: Typestore, msgtype: str = RIG_SAMPLE) -> _Codec:
    """The fixed-layout CDR codec of a RigSample type (``payload_offsets`` per message)."""
    return _Codec(store, msgtype)


def _message_columns(msg: object) -> dict[str, float | int]:
    """The columns of one deserialized RigSample (rig stamp from the header if it has none)."""
    out: dict[str, float | int] = {}
    for col, path in _FIELD_PATHS.items():
        obj = msg
        for part in path.split('.'):
            obj = getattr(obj, part, None)
        if obj is not None:
            out[col] = obj  # type: ignore[assignment]  # RigSample's fields are ints and floats
    for col, source in _RIG_STAMP_FALLBACK.items():
        out.setdefault(col, out[source])
    return out


def _strided(buf: np.ndarray, start: int, count: int, stride: int, dtype: np.dtype) -> np.ndarray:
    return np.ndarray((count,), dtype=dtype, buffer=buf, offset=start, strides=(stride,))


# --- accumulation -------------------------------------------------------------------------------


@dataclass
class _Acc:
    """Decoded pieces of one topic, with a storage-order index for a stable final sort."""

    codec: _Codec | None = None
    pieces: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]] = field(default_factory=list)
    generic: list[tuple[int, int, bytes]] = field(default_factory=list)
    n_fixed: int = 0

    def add_block(
        self,
        buf: np.ndarray,
        start: int,
        count: int,
        stride: int,
        payload_off: int,
        payload_size: int,
        log_time: np.ndarray,
        index: np.ndarray,
        force_generic: bool,
    ) -> None:
        """Decode ``count`` records of ``stride`` bytes whose payload starts ``payload_off`` in."""
        codec = self.codec
        assert codec is not None
        p0 = start + payload_off
        fit = np.zeros(count, dtype=bool)
        if not force_generic and codec.tokens is not None and payload_size >= 16:
            enc0 = _strided(buf, p0, count, stride, np.dtype('u1'))
            enc1 = _strided(buf, p0 + 1, count, stride, np.dtype('u1'))
            strlen = _strided(buf, p0 + codec.strlen_offset, count, stride, np.dtype('<u4'))
            le = (enc0 == _CDR_LE[0]) & (enc1 == _CDR_LE[1])
            lengths = np.unique(strlen[le]) if le.any() else ()
            for n in lengths:
                lay = codec.layout(int(n))
                if not codec.fits(lay, payload_size):
                    continue
                rows = le & (strlen == n)
                fit |= rows
                cols = {}
                for col, path in codec.paths.items():
                    off, dt = lay.offsets[path]
                    v = _strided(buf, p0 + off, count, stride, dt)
                    cols[col] = v[rows] if not rows.all() else v.copy()
                for col, source in _RIG_STAMP_FALLBACK.items():
                    cols.setdefault(col, cols[source])
                self.pieces.append((index[rows], log_time[rows], cols))
                self.n_fixed += int(rows.sum())
        for i in np.flatnonzero(~fit):
            a = p0 + int(i) * stride
            data = buf[a : a + payload_size].tobytes()
            self.generic.append((int(index[i]), int(log_time[i]), data))

    def finish(self) -> tuple[dict[str, np.ndarray], np.ndarray, int, int]:
        """Concatenate everything in (log_time, storage order); return columns and counts."""
        codec = self.codec
        assert codec is not None
        pieces = list(self.pieces)
        if self.generic:
            cols: dict[str, list[float | int]] = {c: [] for c in _FIELD_PATHS}
            for _, _, data in self.generic:
                try:
                    one = codec.decode_one(data)
                except Exception as err:  # rosbags raises assorted errors on bad payloads
                    raise BagFormatError(
                        f'a {codec.msgtype} payload of {len(data)} bytes cannot be deserialized '
                        f'({err}): the bag is corrupted'
                    ) from err
                for c, v in one.items():
                    cols[c].append(v)
            pieces.append(
                (
                    np.array([g[0] for g in self.generic], dtype=np.int64),
                    np.array([g[1] for g in self.generic], dtype=np.int64),
                    {c: np.array(v, dtype=_COLUMN_DTYPES[c]) for c, v in cols.items()},
                )
            )
        if len(pieces) == 1:  # the usual case: one piece, nothing to concatenate
            index, log_time, out = pieces[0]
            log_time = log_time.astype(np.int64, copy=False)
        else:
            index = np.concatenate([p[0] for p in pieces]).astype(np.int64, copy=False)
            log_time = np.concatenate([p[1] for p in pieces]).astype(np.int64, copy=False)
            out = {
                c: np.concatenate([p[2][c] for p in pieces]).astype(_COLUMN_DTYPES[c], copy=False)
                for c in _FIELD_PATHS
            }
        # Pieces arrive in storage order, which is nearly always time order: sort only if not.
        in_order = bool(np.all(log_time[1:] >= log_time[:-1])) and (
            len(pieces) == 1 or bool(np.all(index[1:] > index[:-1]))
        )
        if not in_order:
            order = np.lexsort((index, log_time))
            log_time = log_time[order]
            out = {c: v[order] for c, v in out.items()}
        return out, log_time, self.n_fixed, len(self.generic)


# --- storage discovery --------------------------------------------------------------------------


# --- topic selection ----------------------------------------------------------------------------


def _pick_topic(topics: dict[str, str], topic: str | None, where: str) -> str:
    """Choose the topic to read from ``{topic: msgtype}``."""
    listing = ', '.join(f'{t} [{m}]' for t, m in sorted(topics.items())) or 'none'
    if topic is not None:
        if topic not in topics:
            raise TopicError(f'topic {topic!r} is not in {where}; topics present: {listing}')
        if topics[topic] != RIG_SAMPLE:
            raise TopicError(f'topic {topic!r} in {where} is {topics[topic]}, not {RIG_SAMPLE}')
        return topic
    if topics.get(DEFAULT_TOPIC) == RIG_SAMPLE:
        return DEFAULT_TOPIC
    rig = sorted(t for t, m in topics.items() if m == RIG_SAMPLE)
    if len(rig) == 1:
        return rig[0]
    if not rig:
        raise TopicError(f'{where} has no {RIG_SAMPLE} topic; topics present: {listing}')
    raise TopicError(
        f'{where} has several {RIG_SAMPLE} topics ({", ".join(rig)}): pass topic= to choose'
    )


def _codec_for(msgdef: str | None, msgtype: str, warnings: list[str]) -> _Codec:
    """A codec from the bag's embedded definition, or from psr_interfaces if it has none."""
    ours = psr_typestore()
    if not msgdef:
        return _Codec(ours, msgtype)
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    try:
        types = get_types_from_msg(msgdef, msgtype)
    except Exception as err:  # rosbags parser errors
        warnings.append(f'embedded {msgtype} definition unreadable ({err}); using psr_interfaces')
        return _Codec(ours, msgtype)
    if all(ours.fielddefs.get(n, (None, None))[1] == v[1] for n, v in types.items()):
        return _Codec(ours, msgtype)
    # The bag was recorded with another RigSample definition: decode with the bag's own.
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    warnings.append(f"{msgtype} in the bag differs from psr_interfaces; decoded with the bag's")
    return _Codec(store, msgtype)


# --- sqlite3 ------------------------------------------------------------------------------------


def _read_sqlite(bag: LocatedBag, topic: str | None, force_generic: bool) -> tuple[str, _Acc]:
    topics: dict[str, str] = {}
    rows_by_file: list[tuple[sqlite3.Connection, dict[str, int]]] = []
    msgdefs: dict[str, str] = {}
    for path in bag.files:
        # Not read-only: opening normally lets sqlite roll back a hot journal left by a crash.
        con = sqlite3.connect(str(path))
        try:
            ids = {}
            for tid, name, typ in con.execute('SELECT id, name, type FROM topics'):
                topics[name] = typ
                ids[name] = tid
            if con.execute(
                "SELECT 1 FROM sqlite_master WHERE type='table' AND name='message_definitions'"
            ).fetchone():
                for typ, enc, text in con.execute(
                    'SELECT topic_type, encoding, encoded_message_definition '
                    'FROM message_definitions'
                ):
                    if enc == 'ros2msg' and text:
                        msgdefs.setdefault(typ, text)
        except sqlite3.DatabaseError as err:
            con.close()
            raise BagFormatError(f'{path} is not a readable rosbag2 sqlite3 file: {err}') from err
        rows_by_file.append((con, ids))
    try:
        chosen = _pick_topic(topics, topic, str(bag.files[0].parent))
        acc = _Acc(codec=_codec_for(msgdefs.get(RIG_SAMPLE), RIG_SAMPLE, bag.warnings))
        first = 0
        for (con, ids), path in zip(rows_by_file, bag.files):
            if chosen not in ids:
                continue
            try:
                first = _sqlite_topic(con, ids[chosen], acc, first, force_generic)
            except sqlite3.DatabaseError as err:
                raise BagFormatError(f'cannot read messages from {path}: {err}') from err
    finally:
        for con, _ in rows_by_file:
            con.close()
    return chosen, acc


# Rows per group_concat: keeps each concatenated blob far below SQLITE_MAX_LENGTH (1e9 B).
_SQLITE_BATCH_ROWS = 1_000_000


def _sqlite_concat(
    con: sqlite3.Connection, tid: int, a: int, b: int
) -> tuple[str | None, bytes | None, int, int, int]:
    """Timestamps (text), payloads (one blob), min and max size and count of ids a..b."""
    try:
        row: tuple[str | None, bytes | None, int, int, int] = con.execute(
            "SELECT group_concat(timestamp), CAST(group_concat(data, '') AS BLOB), "
            'min(size), max(size), count(*) FROM (SELECT timestamp, data, length(data) '
            'AS size FROM messages WHERE topic_id=? AND id BETWEEN ? AND ? ORDER BY id)',
            (tid, a, b),
        ).fetchone()
        return row
    except sqlite3.DataError:  # string or blob too big: the caller goes row by row
        return None, None, 0, -1, -1


def _sqlite_topic(
    con: sqlite3.Connection, tid: int, acc: _Acc, first: int, force_generic: bool
) -> int:
    """Feed one topic's messages to ``acc`` in storage order; return the next index."""
    lo, hi = con.execute('SELECT min(id), max(id) FROM messages').fetchone()
    if lo is None:
        return first
    # group_concat passes blob bytes through as text unchanged only in a UTF-8 database.
    concat = con.execute('PRAGMA encoding').fetchone()[0] == 'UTF-8'
    for a in range(lo, hi + 1, _SQLITE_BATCH_ROWS):
        b = a + _SQLITE_BATCH_ROWS - 1
        # Concatenating in sqlite (C) avoids a Python object per row: 3-4x faster than
        # fetchall. The subquery fixes the order: group_concat alone does not promise one.
        stamps, blob, smallest, largest, n = (
            _sqlite_concat(con, tid, a, b) if concat else (None, None, 0, -1, -1)
        )
        if n == 0:
            continue
        if stamps is not None and blob is not None and smallest == largest and smallest:
            # Text-mode fromstring parses int64 exactly and ~5x faster than str.split.
            log_time = np.fromstring(stamps, dtype=np.int64, sep=',')
            if len(log_time) != n or len(blob) != n * smallest:
                raise BagFormatError(
                    f'sqlite returned {len(blob)} bytes and {len(log_time)} timestamps for '
                    f'{n} messages of {smallest} bytes'
                )
            index = np.arange(first, first + n, dtype=np.int64)
            first += n
            buf = np.frombuffer(blob, dtype=np.uint8)
            acc.add_block(buf, 0, n, smallest, 0, smallest, log_time, index, force_generic)
            continue
        del blob
        rows = con.execute(
            'SELECT timestamp, data FROM messages WHERE topic_id=? AND id BETWEEN ? AND ? '
            'ORDER BY id',
            (tid, a, b),
        ).fetchall()
        if not rows:
            continue
        stamps_, blobs = zip(*rows)
        del rows
        index = np.arange(first, first + len(blobs), dtype=np.int64)
        first += len(blobs)
        log_time = np.array(stamps_, dtype=np.int64)
        lengths = np.fromiter(map(len, blobs), dtype=np.int64, count=len(blobs))
        for size in np.unique(lengths):
            sel = np.flatnonzero(lengths == size)
            buf = np.frombuffer(b''.join([blobs[i] for i in sel]), dtype=np.uint8)
            acc.add_block(
                buf,
                0,
                len(sel),
                int(size),
                0,
                int(size),
                log_time[sel],
                index[sel],
                force_generic,
            )
    return first


# --- MCAP ---------------------------------------------------------------------------------------


def _run_length(a: np.ndarray, o: int, stride: int, head: np.ndarray) -> int:
    """How many records of ``stride`` bytes from ``o`` start with the same 11 header bytes."""
    total = (len(a) - o) // stride
    k, w = 0, 64
    while k < total:
        m = min(w, total - k)
        block = a[o + k * stride : o + (k + m) * stride].reshape(m, stride)[:, :11]
        ok = (block == head).all(axis=1)
        if not ok.all():
            return k + int(np.argmin(ok))
        k += m
        w *= 2
    return k


class _McapFile:
    """Walks one MCAP file, feeding RigSample messages of candidate channels to accumulators."""

    def __init__(
        self,
        path: Path,
        topic: str | None,
        force_generic: bool,
        warnings: list[str],
        accs: dict[str, _Acc],
        first_index: int,
    ) -> None:
        self.path = path
        self.topic = topic
        self.force_generic = force_generic
        self.warnings = warnings
        self.accs = accs
        self.index = first_index
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, tuple[str, str]] = {}  # id -> (topic, msgtype)
        self.targets: dict[int, _Acc] = {}
        self.topics: dict[str, str] = {}
        self.truncated = False

    def _schema(self, body: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Schema

        s = Schema.read(ReadDataStream(io.BytesIO(body)))
        self.schemas[s.id] = (s.name, s.data.decode('utf-8', 'replace'))

    def _channel(self, body: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel

        c = Channel.read(ReadDataStream(io.BytesIO(body)))
        if c.id in self.channels:
            return
        msgtype, msgdef = self.schemas.get(c.schema_id, ('', ''))
        self.channels[c.id] = (c.topic, msgtype)
        self.topics[c.topic] = msgtype
        wanted = c.topic == self.topic if self.topic is not None else msgtype == RIG_SAMPLE
        if wanted and msgtype == RIG_SAMPLE and c.message_encoding == 'cdr':
            acc = self.accs.setdefault(c.topic, _Acc())
            if acc.codec is None:
                acc.codec = _codec_for(msgdef, msgtype, self.warnings)
            self.targets[c.id] = acc

    def read(self) -> None:
        size = self.path.stat().st_size
        with self.path.open('rb') as f:
            if size >= 16:
                f.seek(size - 8)
                closed = f.read(8) == MCAP_MAGIC
                f.seek(0)
            else:
                closed = False
            chunk_index = 0
            try:
                for offset, op, body in mcap_records(f, size):
                    if op == _OP_CHUNK:
                        self._chunk(body, chunk_index, offset)
                        chunk_index += 1
                    elif op == _OP_SCHEMA:
                        self._schema(body)
                    elif op == _OP_CHANNEL:
                        self._channel(body)
                    elif op == _OP_MESSAGE:
                        self._messages(np.frombuffer(b'\0' * 9 + body, np.uint8), [(0, len(body))])
            except TruncatedRecord as t:
                if closed:
                    # A complete file that still overruns: a corrupt length, not a crash.
                    raise BagFormatError(
                        f'{self.path}: a record at byte {t.args[0]} claims more bytes than the '
                        f'file holds, yet the file ends properly: the file is corrupted'
                    ) from None
                self.truncated = True
                self.warnings.append(
                    f'{self.path} ends mid-record at byte {t.args[0]} of {size} (crashed '
                    f'recording?): read every complete chunk before it'
                )
            except (struct.error, UnicodeDecodeError, KeyError) as err:
                raise BagFormatError(f'{self.path} is corrupted: {err}') from err

    def _chunk(self, body: bytes, index: int, offset: int) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        except Exception as err:  # mcap raises struct / EndOfFile errors on a cut record
            raise BagFormatError(f'{self.path}: a chunk header is unreadable: {err}') from err
        raw = decompress(chunk.data, chunk.compression, chunk.uncompressed_size, self.path)
        if len(raw) != chunk.uncompressed_size:
            raise BagFormatError(
                f'{self.path}: a chunk decompressed to {len(raw)} bytes instead of '
                f'{chunk.uncompressed_size}: the file is corrupted'
            )
        # One zlib.crc32 pass per chunk (about 1 GB/s) is what stops a flipped bit from
        # being read back as a plausible number; a CRC of 0 means none was written.
        if chunk.uncompressed_crc:
            crc = zlib.crc32(raw)
            if crc != chunk.uncompressed_crc:
                raise BagFormatError(
                    f'{self.path}: chunk {index} at byte {offset} fails its CRC (stored '
                    f'0x{chunk.uncompressed_crc:08x}, computed 0x{crc:08x}): the file is '
                    f'damaged; run psr bag recover on the bag, which drops the damaged chunk'
                )
        a = np.frombuffer(raw, dtype=np.uint8)
        n = len(raw)
        o = 0
        prev = b''
        scattered: list[tuple[int, int]] = []
        while o < n:
            if o + 9 > n:
                raise BagFormatError(f'{self.path}: a chunk ends inside a record header')
            op = raw[o]
            (length,) = struct.unpack_from('<Q', raw, o + 1)
            end = o + 9 + length
            if end > n:
                raise BagFormatError(f'{self.path}: a record overruns its chunk')
            if op == _OP_MESSAGE:
                if length < 22:
                    raise BagFormatError(f'{self.path}: a message record is {length} bytes')
                head = raw[o : o + 11]
                if head == prev:
                    # Two identical headers in a row: likely a run of one topic; take it whole.
                    stride = 9 + length
                    k = _run_length(a, o, stride, a[o : o + 11])
                    if k < _MIN_RUN:
                        # A short run between other topics' messages (a live recording):
                        # gathered with them, so that the chunk is decoded in one go.
                        scattered += [(o + j * stride, length) for j in range(k)]
                    else:
                        if scattered:
                            self._messages(a, scattered)
                            scattered = []
                        self._run(a, o, k, stride)
                    o += k * stride
                    prev = b''
                    continue
                prev = head
                scattered.append((o, length))
                o = end
                continue
            prev = b''
            if op == _OP_SCHEMA:
                self._schema(raw[o + 9 : end])
            elif op == _OP_CHANNEL:
                self._channel(raw[o + 9 : end])
            o = end
            # Keep storage order between scattered records and later runs.
            if scattered:
                self._messages(a, scattered)
                scattered = []
        if scattered:
            self._messages(a, scattered)

    def _run(self, a: np.ndarray, o: int, k: int, stride: int) -> None:
        # An ndarray is a buffer; numpy declares its __buffer__ only for Python >= 3.12.
        (cid,) = struct.unpack_from('<H', a, o + 9)  # type: ignore[arg-type]
        acc = self.targets.get(cid)
        index = np.arange(self.index, self.index + k, dtype=np.int64)
        self.index += k
        if acc is None:
            return
        log_time = _strided(a, o + 15, k, stride, np.dtype('<i8')).copy()
        acc.add_block(
            a, o, k, stride, _MSG_HEAD, stride - _MSG_HEAD, log_time, index, self.force_generic
        )

    def _messages(self, a: np.ndarray, recs: list[tuple[int, int]]) -> None:
        """Records at scattered offsets: gather each (channel, size) group, then decode it."""
        groups: dict[tuple[int, int], list[int]] = {}
        first = self.index
        for i, (o, length) in enumerate(recs):
            (cid,) = struct.unpack_from('<H', a, o + 9)  # type: ignore[arg-type]  # as in _run
            if cid in self.targets:
                groups.setdefault((cid, length), []).append(i)
        self.index += len(recs)
        for (cid, length), sel in groups.items():
            stride = 9 + length
            offs = np.array([recs[i][0] for i in sel], dtype=np.int64)
            rows = a[offs[:, None] + np.arange(stride)].reshape(-1)
            log_time = _strided(rows, 15, len(sel), stride, np.dtype('<i8')).copy()
            self.targets[cid].add_block(
                rows,
                0,
                len(sel),
                stride,
                _MSG_HEAD,
                length - 22,
                log_time,
                first + np.array(sel, dtype=np.int64),
                self.force_generic,
            )


def _read_mcap(bag: LocatedBag, topic: str | None, force_generic: bool) -> tuple[str, _Acc, bool]:
    accs: dict[str, _Acc] = {}
    topics: dict[str, str] = {}
    truncated = False
    index = 0
    for path in bag.files:
        reader = _McapFile(path, topic, force_generic, bag.warnings, accs, index)
        reader.read()
        index = reader.index
        topics.update(reader.topics)
        truncated |= reader.truncated
    where = str(bag.files[0] if len(bag.files) == 1 else bag.files[0].parent)
    if not topics and truncated:
        raise TopicError(
            f'{where} holds no complete chunk (recording crashed before the first chunk was '
            f'written): nothing to read'
        )
    chosen = _pick_topic(topics, topic, where)
    acc = accs.get(chosen)
    if acc is None:
        raise TopicError(f'topic {chosen!r} in {where} is not CDR-encoded {RIG_SAMPLE}')
    return chosen, acc, truncated


# --- compressed bags ----------------------------------------------------------------------------


def _read_anyreader(path: Path, bag: LocatedBag, topic: str | None) -> RigSampleColumns:
    """Compressed bags (file or message compression): rosbags decompresses and deserializes."""
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([path], default_typestore=psr_typestore())
        reader.open()
    except Exception as err:  # rosbags reader errors
        raise BagFormatError(f'rosbags cannot open {path}: {err}') from err
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        chosen = _pick_topic(topics, topic, str(path))
        conns = [c for c in reader.connections if c.topic == chosen]
        log_time: list[int] = []
        cols: dict[str, list[float | int]] = {c: [] for c in _FIELD_PATHS}
        rig_stamped = True
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            rig_stamped = rig_stamped and hasattr(msg, 'rig_stamp')
            log_time.append(t)
            for col, value in _message_columns(msg).items():
                cols[col].append(value)
    finally:
        reader.close()
    arrays = {c: np.array(v, dtype=_COLUMN_DTYPES[c]) for c, v in cols.items()}
    return _result(
        arrays,
        np.array(log_time, dtype=np.int64),
        chosen,
        bag,
        'anyreader',
        0,
        len(log_time),
        False,
        str(path),
        rig_stamped,
    )


# --- entry point --------------------------------------------------------------------------------


def _result(
    cols: dict[str, np.ndarray],
    log_time: np.ndarray,
    topic: str,
    bag: LocatedBag,
    method: str,
    n_fixed: int,
    n_generic: int,
    truncated: bool,
    where: str,
    rig_stamped: bool,
) -> RigSampleColumns:
    if len(log_time) == 0:
        raise TopicError(f'topic {topic!r} in {where} has no messages')
    sec, nanosec = cols['rig_sec'], cols['rig_nanosec']
    return RigSampleColumns(
        # sec + nanosec * 1e-9, the usual ROS conversion; both are exact to float64's ulp.
        stamp=sec.astype(np.float64) + nanosec.astype(np.float64) * 1e-9,
        stamp_ns=sec.astype(np.int64) * 1_000_000_000 + nanosec.astype(np.int64),
        header_stamp_ns=cols['sec'].astype(np.int64) * 1_000_000_000
        + cols['nanosec'].astype(np.int64),
        **{c: cols[c] for c in VALUE_COLUMNS},
        log_time=log_time,
        topic=topic,
        storage=bag.storage,
        method=method,
        n_fixed=n_fixed,
        n_generic=n_generic,
        files=tuple(bag.files),
        truncated=truncated,
        rig_stamped=rig_stamped,
        warnings=tuple(bag.warnings),
    )


def read_columns(
    bag_path: str | Path,
    topic: str | None = None,
    *,
    method: Literal['auto', 'generic'] = 'auto',
) -> RigSampleColumns:
    """Read a RigSample topic of a rosbag2 bag into numpy columns.

    Args:
        bag_path: Bag directory (with or without metadata.yaml), or one .mcap / .db3 file.
        topic: Topic to read. Default: ``/psr/rig/sample`` if present, else the only
            RigSample topic.
        method: ``'auto'`` decodes fixed-layout payloads vectorised and the rest generically;
            ``'generic'`` decodes every payload with rosbags' deserializer (for checking).

    Returns:
        The columns, in receive-time order, and how they were decoded.

    Raises:
        BagFormatError: If the bag is missing, not a bag, or corrupted.
        TopicError: If the topic is absent, empty, ambiguous or not a RigSample; the message
            lists the topics present.
        BagError: If the bag's RigSample lacks a field this reader needs.
    """
    if method not in ('auto', 'generic'):
        raise ValueError(f"method must be 'auto' or 'generic', got {method!r}")
    path = Path(bag_path)
    bag = locate_bag(path)
    if bag.compression != 'none':
        return _read_anyreader(path, bag, topic)
    force_generic = method == 'generic'
    truncated = False
    if bag.storage == 'sqlite3':
        chosen, acc = _read_sqlite(bag, topic, force_generic)
    elif bag.storage == 'mcap':
        chosen, acc, truncated = _read_mcap(bag, topic, force_generic)
    else:
        raise BagFormatError(f'{path}: storage {bag.storage!r} is not mcap or sqlite3')
    where = str(path)
    if not acc.pieces and not acc.generic:
        raise TopicError(f'topic {chosen!r} in {where} has no messages')
    cols, log_time, n_fixed, n_generic = acc.finish()
    kind = 'fixed-layout' if not n_generic else 'generic' if not n_fixed else 'fixed-layout+generic'
    assert acc.codec is not None
    return _result(cols, log_time, chosen, bag, kind, n_fixed, n_generic, truncated, where,
                   acc.codec.rig_stamped)


def read_topic(bag_path: str | Path, topic: str, fix: str) -> list[object]:
    """Every message of one topic of a bag, deserialized, in receive order.

    Args:
        bag_path: Bag directory, or one .mcap / .db3 file.
        topic: Topic to read.
        fix: What to do when the bag has no such topic (ends the error message).

    Raises:
        TopicError: The bag has no such topic (the message lists the topics it has).
        BagFormatError: The bag cannot be read.
    """
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([Path(bag_path)], default_typestore=psr_typestore()) as reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                topics = ', '.join(sorted({c.topic for c in reader.connections})) or 'none'
                raise TopicError(f'{bag_path}: no {topic} topic; topics: {topics}. Fix: {fix}')
            return [reader.deserialize(raw, c.msgtype)
                    for c, _, raw in reader.messages(connections=connections)]
    except BagError:
        raise
    except Exception as error:  # rosbags raises many kinds for an unreadable bag
        raise BagFormatError(f'{bag_path}: not a readable bag ({error})') from error


class _SweepStatus(Protocol):
    """The field of psr_interfaces/msg/SweepStatus that the readers use."""

    state: str


def read_sweep_states(bag_path: str | Path) -> tuple[str, ...] | None:
    """The states the sweep manager reported in a bag (its SweepStatus topic), in order.

    Args:
        bag_path: Bag directory, or one .mcap / .db3 file.

    Returns:
        The ``state`` of every SweepStatus message (``ramping``, ``dwelling``, ...), or None
        if the bag has no single SweepStatus topic or rosbags cannot open it (a crashed
        recording without metadata.yaml): the record then carries no word on what it is.
    """
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([Path(bag_path)], default_typestore=psr_typestore())
        reader.open()
    except Exception:  # rosbags reader errors: no sweep status to be had
        return None
    try:
        conns = [c for c in reader.connections if c.msgtype == SWEEP_STATUS]
        if len({c.topic for c in conns}) != 1:
            return None
        return tuple(str(cast('_SweepStatus', reader.deserialize(raw, conn.msgtype)).state)
                     for conn, _, raw in reader.messages(connections=conns))
    finally:
        reader.close()


def reported_ramping(bag_path: str | Path) -> bool | None:
    """Whether the sweep manager reported ramping in a bag; None if it has no sweep status."""
    states = read_sweep_states(bag_path)
    return None if states is None else 'ramping' in states
