"""Crash-safe ROS 2 bag recorder: raw CDR payloads in, a Jazzy-readable rosbag2 bag out.

:class:`BagRecorder` wraps rosbags' :class:`~rosbags.rosbag2.Writer` (MCAP or sqlite3 storage,
metadata version 9, or 8 for Humble) and adds what a long wind-tunnel run needs:

* **Bounded loss on a crash.** rosbags keeps a whole sqlite3 recording in one transaction and
  an MCAP chunk (~1 MiB, ~9 s at 1 kHz) in memory until ``close()``; a ``kill -9`` loses all of
  it. The recorder checkpoints every ``checkpoint_messages`` messages or ``checkpoint_seconds``
  of wall time, whichever comes first: sqlite3 commits its transaction, MCAP closes the open
  chunk, flushes it and (with ``fsync=True``) syncs it to disk. After a crash at most one
  checkpoint interval is lost and :func:`psr_ros.core.bag.recover.recover_bag` rebuilds the
  metadata (a crash always leaves ``metadata.yaml`` missing: rosbags writes it at close only).
* **Definitions and QoS embedded.** Every topic's full message definition and RIHS01 hash come
  from the typestore (psr_interfaces + ROS 2 Jazzy by default), so readers decode the bag without
  ``.msg`` files; the offered QoS given to :meth:`BagRecorder.add_topic` is recorded.
* **Metadata as rosbag2 writes it.** Bags go through :class:`Rosbag2Writer`, which names the
  distribution ``jazzy`` (rosbags writes ``rosbags``) and adds each MCAP channel's
  ``topic_type_hash``, as ``ros2 bag record`` on Jazzy does.
* **Checksummed MCAP.** rosbags writes every CRC of an MCAP file as 0 ("not computed"), so a
  flipped bit reads back as a plausible-looking number. The recorder fills in each chunk's
  ``uncompressed_crc``, the data section CRC (DataEnd) and the summary CRC (Footer), so readers
  that check them (the mcap library, :func:`psr_ros.core.bag.info.bag_info`, the columnar
  reader) refuse a damaged chunk instead of returning garbage.
* **Survives a failing disk.** An ``OSError`` (``ENOSPC``, ``EIO``, ...) or a sqlite3 disk error
  while writing or checkpointing stops the recording instead of leaving a half-written bag
  that claims to be complete: the storage is closed as a crash would leave it (no
  ``metadata.yaml``), :class:`BagStorageError` is raised with the errno and path, and every
  later :meth:`BagRecorder.write` raises it again and counts its message in
  ``RecorderStats.dropped_messages``. Everything up to the last checkpoint stays on disk;
  :func:`~psr_ros.core.bag.recover.recover_bag` makes it readable.
* **Optional splitting** by message-time duration or payload bytes: the output path is then a
  folder holding complete bags ``<path>/<name>_000/``, ``<path>/<name>_001/``, ... (``<name>``
  is the folder's own name). Without splitting the output path is the bag itself.

The checkpoint controls are not public rosbags API; they live in :class:`_CheckpointAdapter`,
which checks for them when a bag opens and names the rosbags version if they are gone. This
module was written against rosbags 0.11.9.

The wall-time trigger is checked on every :meth:`BagRecorder.write` and by
:meth:`BagRecorder.poll`. Wall time rather than message time, because what a crash loses is
whatever arrived since the last checkpoint, and message stamps may stall or jump (simulated
time, replays). A caller whose topics can fall silent should call :meth:`~BagRecorder.poll`
from a timer so the last messages before a pause are saved too.

Not thread-safe: call it from one thread (a ROS single-threaded executor, say).
"""

from __future__ import annotations

import contextlib
import errno
import os
import sqlite3
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version as _dist_version
from io import BytesIO, StringIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Literal, NoReturn, TypeVar, cast

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Writer, WriterError
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.rosbag2.storage_mcap import write_channel, write_string
from ruamel.yaml import YAML

from psr_ros.core.bag.types import psr_typestore
from psr_ros.errors import InputError, PsrError

if TYPE_CHECKING:
    from types import TracebackType

    from rosbags.interfaces import Connection
    from rosbags.rosbag2.storage_mcap import McapWriter
    from rosbags.typesys.store import Typestore

Storage = Literal['mcap', 'sqlite3']

_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}

ROS_DISTRO = 'jazzy'
"""The distribution a bag names as its writer's (``ros_distro``). rosbag2 takes it from the
``ROS_DISTRO`` environment variable, which only a sourced ROS install sets; psr_ros runs on the
Jazzy wheels, so it is fixed here."""

# rosbag2's encoding of an infinite QoS duration (RMW_DURATION_INFINITE): Jazzy writes INT64_MAX
# ns split into sec/nsec; Humble's reader expects its own (int32 max, uint32 max) form.
_INFINITE = {9: QosTime(9223372036, 854775807), 8: QosTime(2147483647, 4294967295)}

_QosEnum = TypeVar('_QosEnum', QosHistory, QosReliability, QosDurability)

_HISTORY = {
    'keep_last': QosHistory.KEEP_LAST,
    'keep_all': QosHistory.KEEP_ALL,
    'system_default': QosHistory.SYSTEM_DEFAULT,
}
_RELIABILITY = {
    'reliable': QosReliability.RELIABLE,
    'best_effort': QosReliability.BEST_EFFORT,
    'system_default': QosReliability.SYSTEM_DEFAULT,
}
_DURABILITY = {
    'volatile': QosDurability.VOLATILE,
    'transient_local': QosDurability.TRANSIENT_LOCAL,
    'system_default': QosDurability.SYSTEM_DEFAULT,
}


class BagRecorderError(InputError):
    """The recorder was asked for something impossible (existing output, unknown handle, ...)."""


class BagBackendError(PsrError, RuntimeError):
    """The installed rosbags lacks the storage internals the checkpoints rely on."""


# sqlite3 result codes (the primary code is the low byte of an extended one).
_SQLITE_ERRNO = {13: errno.ENOSPC, 10: errno.EIO}  # SQLITE_FULL, SQLITE_IOERR


class BagStorageError(PsrError, OSError):
    """The storage under a recording failed (disk full, I/O error): the recorder stopped.

    An ``OSError`` with ``errno`` (``ENOSPC``, ``EIO``, ...), ``strerror`` and ``filename``
    (the storage file) set; ``bag`` is the bag directory. Everything up to the recorder's last
    checkpoint is on disk; ``psr bag recover`` (``recover_bag``) makes it a readable bag.
    """

    def __init__(self, code: int, strerror: str, filename: str | Path, bag: Path) -> None:
        super().__init__(code, strerror, str(filename))
        self.bag = bag

    @property
    def errno_name(self) -> str:
        """The symbolic errno, e.g. ``'ENOSPC'``."""
        return errno.errorcode.get(self.errno or 0, f'errno {self.errno}')

    def __str__(self) -> str:
        return (
            f'{self.errno_name} ({self.strerror}) writing {self.filename}: the recording '
            f'stopped; data up to the last checkpoint is on disk. Free space or fix the disk, '
            f'then run: psr bag recover {self.bag}'
        )

    @classmethod
    def from_error(cls, err: BaseException, filename: str | Path, bag: Path) -> BagStorageError:
        """Wrap an ``OSError`` or a sqlite3 disk error, keeping its errno."""
        if isinstance(err, OSError) and err.errno is not None:
            return cls(err.errno, err.strerror or str(err), err.filename or filename, bag)
        code = getattr(err, 'sqlite_errorcode', None)
        mapped = _SQLITE_ERRNO.get(code & 0xFF, errno.EIO) if isinstance(code, int) else errno.EIO
        return cls(mapped, str(err) or type(err).__name__, filename, bag)


@dataclass(frozen=True)
class TopicQos:
    """The offered QoS of a topic's publisher, as recorded in the bag.

    Attributes:
        history: ``'keep_last'``, ``'keep_all'`` or ``'system_default'``.
        depth: History depth (messages) for ``keep_last``.
        reliability: ``'reliable'``, ``'best_effort'`` or ``'system_default'``.
        durability: ``'volatile'``, ``'transient_local'`` or ``'system_default'``.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'

    @classmethod
    def from_mapping(cls, spec: Mapping[str, object]) -> TopicQos:
        """Build from a dict with any of the attribute names as keys.

        Raises:
            BagRecorderError: On an unknown key.
        """
        unknown = set(spec) - {'history', 'depth', 'reliability', 'durability'}
        if unknown:
            raise BagRecorderError(
                f'unknown QoS key(s) {", ".join(sorted(unknown))}; use history, depth, '
                f'reliability, durability'
            )
        # The keys are checked above; to_rosbags checks the values.
        return cls(**spec)  # type: ignore[arg-type]

    def to_rosbags(self, version: int = 9) -> Qos:
        """The rosbags ``Qos`` of this profile (deadline, lifespan, lease infinite).

        Args:
            version: Metadata version (8 or 9): picks the encoding of "infinite".

        Raises:
            BagRecorderError: If a value is not one of the allowed names.
        """

        def pick(table: Mapping[str, _QosEnum], name: str, value: str) -> _QosEnum:
            key = str(value).lower()
            if key not in table:
                raise BagRecorderError(f'QoS {name} {value!r} is not one of {", ".join(table)}')
            return table[key]

        if not isinstance(self.depth, int) or self.depth < 0:
            raise BagRecorderError(f'QoS depth must be an integer >= 0, got {self.depth!r}')
        inf = _INFINITE[version]
        return Qos(
            history=pick(_HISTORY, 'history', self.history),
            depth=self.depth,
            reliability=pick(_RELIABILITY, 'reliability', self.reliability),
            durability=pick(_DURABILITY, 'durability', self.durability),
            deadline=inf,
            lifespan=inf,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=inf,
            avoid_ros_namespace_conventions=False,
        )


QosSpec = TopicQos | Mapping[str, object] | Qos
"""A QoS description: a :class:`TopicQos`, a dict of its fields, or a rosbags ``Qos``."""


def _to_qos_list(qos: QosSpec | Sequence[QosSpec] | None, version: int) -> list[Qos]:
    if qos is None:
        return []
    # A rosbags Qos is a tuple, so test for it before treating qos as a sequence of profiles.
    items = [qos] if isinstance(qos, (TopicQos, Mapping, Qos)) else list(qos)
    out = []
    for item in items:
        if isinstance(item, Qos):
            out.append(item)
        elif isinstance(item, TopicQos):
            out.append(item.to_rosbags(version))
        elif isinstance(item, Mapping):
            out.append(TopicQos.from_mapping(item).to_rosbags(version))
        else:
            raise BagRecorderError(
                f'QoS {item!r} is not a TopicQos, a dict of history/depth/reliability/'
                f'durability, or a rosbags Qos'
            )
    return out


@dataclass
class RecorderStats:
    """What a :class:`BagRecorder` has written so far.

    Attributes:
        messages: Messages written per topic.
        bytes: CDR payload bytes written per topic.
        checkpoints: Checkpoints made (data made crash-safe), over all bags.
        bags: Bag directories opened, in order (one unless splitting).
        total_messages: Sum of ``messages``.
        total_bytes: Sum of ``bytes``.
        first_ns: Smallest message timestamp written, ns (None before the first message).
        last_ns: Largest message timestamp written, ns (None before the first message).
        unsaved_messages: Messages written since the last checkpoint (lost if it crashed now).
        saved_messages: Messages made crash-safe: written before the last checkpoint (all
            of ``total_messages`` once the bag is closed).
        dropped_messages: Messages lost to a storage failure: those written since the last
            checkpoint when it struck, the one being written, and every later one
            :meth:`BagRecorder.write` refused. Only the first are also in ``messages``.
        error: The storage failure that stopped the recording (None while it is healthy).
    """

    messages: dict[str, int] = field(default_factory=dict)
    bytes: dict[str, int] = field(default_factory=dict)
    checkpoints: int = 0
    bags: list[Path] = field(default_factory=list)
    total_messages: int = 0
    total_bytes: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    unsaved_messages: int = 0
    saved_messages: int = 0
    dropped_messages: int = 0
    error: BagStorageError | None = None


class _CrcFile:
    """The MCAP output file as rosbags' McapWriter sees it: it keeps the CRC-32 of every byte
    written (the data section CRC) and can hold writes back in memory, so a record is patched
    with its CRC before any of it reaches the disk (no window in which a crash leaves a chunk
    whose CRC field is 0 or wrong)."""

    def __init__(self, raw: BinaryIO, written: bytes) -> None:
        self.raw = raw
        self.crc = zlib.crc32(written)
        self._held: bytearray | None = None
        self._marks: list[int] = []

    def write(self, data: bytes | bytearray | memoryview) -> int:
        if self._held is not None:
            self._held += data
            return len(data)
        n = self.raw.write(data)
        self.crc = zlib.crc32(data, self.crc)
        return n if n is not None else len(data)

    def tell(self) -> int:
        return self.raw.tell() + (len(self._held) if self._held is not None else 0)

    def hold(self) -> int:
        """Keep later writes in memory; return the file position where they will start.

        Holds nest (McapWriter.close() closes the last chunk): an inner release returns only
        what was written since its own hold, and what it writes next joins the outer hold.
        """
        if self._held is None:
            self._held = bytearray()
        self._marks.append(len(self._held))
        return self.raw.tell() + len(self._held)

    def release(self) -> bytearray:
        """The writes held since the matching :meth:`hold`."""
        assert self._held is not None
        start = self._marks.pop()
        part = self._held[start:]
        del self._held[start:]
        if not self._marks:
            self._held = None
        return part

    def flush(self) -> None:
        self.raw.flush()

    def fileno(self) -> int:
        return self.raw.fileno()

    def close(self) -> None:
        # McapWriter.close() ends with this while its tail is still held: _McapCrcs.close()
        # closes the file once the tail, CRCs filled in, is written.
        if self._held is None:
            self.raw.close()


def _u64(buf: bytes | bytearray, at: int) -> int:
    return int.from_bytes(buf[at : at + 8], 'little')


class _McapCrcs:
    """Makes rosbags' McapWriter write real CRCs, by wrapping two of its methods.

    rosbags 0.11.9 writes ``uncompressed_crc`` 0 in every Chunk, ``data_section_crc`` 0 in
    DataEnd and ``summary_crc`` 0 in the Footer. ``close_chunk()`` and ``close()`` are run with
    the output held in memory; the CRC fields, at the offsets the MCAP specification fixes,
    are filled in, then the bytes are written. Anything unexpected in what rosbags wrote
    raises :class:`BagBackendError` rather than writing a wrong CRC.
    """

    def __init__(self, backend: Any, fsync: bool) -> None:
        bio = backend.bio
        bio.flush()
        written = Path(backend.path).read_bytes()  # magic and header, written on opening
        if len(written) != bio.tell():
            _CheckpointAdapter._unsupported('an McapWriter that writes only the header on opening')
        self.backend = backend
        self.fsync = fsync
        self.out = _CrcFile(bio, written)
        self._close_chunk = backend.close_chunk
        self._close = backend.close
        backend.bio = self.out
        # Instance attributes shadow the methods, also for rosbags' own calls (self.close_chunk).
        backend.close_chunk = self.close_chunk
        backend.close = self.close

    def _unexpected(self, what: str) -> BagBackendError:
        have = _rosbags_version()
        return BagBackendError(
            f'rosbags {have} wrote {what} in {self.backend.path}; BagRecorder fills in MCAP CRCs '
            f'for rosbags 0.11.9: install rosbags==0.11.9 or update psr_ros/core/bag/writer.py '
            f'(_McapCrcs)'
        )

    def close_chunk(self) -> None:
        pending = self.backend.chunk.bio.getbuffer()
        crc, size = zlib.crc32(pending), len(pending)
        pending.release()  # an exported buffer would keep the BytesIO from being replaced
        self.out.hold()
        try:
            self._close_chunk()
        finally:
            held = self.out.release()
        # Chunk record: opcode, length (8), start, end, uncompressed_size (8 each), crc (4).
        if held[:1] != b'\x06' or _u64(held, 25) != size:
            raise self._unexpected('a chunk record of an unknown layout')
        held[33:37] = crc.to_bytes(4, 'little')
        self.out.write(held)

    def close(self, version: int, metadata: str) -> None:
        base = self.out.hold()
        try:
            self._close(version, metadata)
        finally:
            tail = self.out.release()
        try:
            self._fill_tail(tail, base)
            self.out.write(tail)
            self.out.flush()
            if self.fsync:
                os.fsync(self.out.fileno())
        except BaseException:
            with contextlib.suppress(OSError):  # the first error is the one to report
                self.out.close()
            raise
        self.out.close()

    def _fill_tail(self, tail: bytearray, base: int) -> None:
        """Fill in DataEnd's data section CRC and the Footer's summary CRC of the file's tail."""
        o = 0
        while o + 9 <= len(tail) and tail[o] != 0x0F:
            o += 9 + _u64(tail, o + 1)
        if o + 13 > len(tail) or _u64(tail, o + 1) != 4:
            raise self._unexpected('no DataEnd record at its close')
        tail[o + 9 : o + 13] = zlib.crc32(tail[:o], self.out.crc).to_bytes(4, 'little')
        footer = len(tail) - 8 - 29  # Footer: opcode, length, summary start, offset start, crc
        if footer < 0 or tail[footer] != 0x02 or _u64(tail, footer + 1) != 20:
            raise self._unexpected('no Footer record at its close')
        summary_start = _u64(tail, footer + 9)
        if summary_start:
            if not base <= summary_start < base + footer:
                raise self._unexpected('a Footer whose summary start is outside the summary')
            # From the summary's first byte through the Footer's summary_offset_start field.
            crc = zlib.crc32(tail[summary_start - base : footer + 25])
            tail[footer + 25 : footer + 29] = crc.to_bytes(4, 'little')


def _rosbags_version() -> str:
    try:
        return _dist_version('rosbags')
    except Exception:  # metadata missing in odd installs: still give the advice
        return 'unknown'


def _yaml() -> YAML:
    # The settings rosbags' Writer dumps its metadata with, so only the changed value differs.
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    return yaml


class Rosbag2Writer(Writer):
    """rosbags' :class:`~rosbags.rosbag2.Writer`, writing what rosbag2 (Jazzy) writes where
    rosbags 0.11.9 differs. Use it exactly like ``Writer``.

    * ``ros_distro``: rosbags names itself (``rosbags``) in metadata.yaml, in the copy of the
      metadata it stores in the storage file (MCAP ``rosbag2`` metadata record, sqlite3
      ``metadata`` table) and in a sqlite3 file's ``schema`` table. rosbag2 writes the
      distribution in all of them and reads it back from them; here it is :data:`ROS_DISTRO`.
    * ``topic_type_hash``: rosbag2 puts each topic's RIHS01 type hash (its
      ``type_description_hash``) in the MCAP channel's metadata next to
      ``offered_qos_profiles``, and reads it from there when it rebuilds a bag's metadata from
      the file (``ros2 bag reindex``); rosbags writes only the QoS.

    The changes go through storage internals of rosbags 0.11.9 (``Sqlite3Writer.conn``,
    ``McapWriter.add_connection``/``.channels``/``.chunk``/``.close``); anything unexpected
    raises :class:`BagBackendError` naming the installed rosbags version.
    """

    def open(self) -> None:
        """Open the bag (see ``Writer.open``) and adapt its storage writer."""
        super().open()
        try:
            self._adapt(self.storage)
        except BaseException:
            self.abort()
            raise

    def close(self) -> None:
        """Finish the bag (see ``Writer.close``); metadata.yaml names :data:`ROS_DISTRO`."""
        super().close()
        # rosbags writes metadata.yaml last, from a dict built inside close(): fix it after.
        text = self.metapath.read_text(encoding='utf-8')
        tmp = self.metapath.with_name(f'{self.metapath.name}.distro')
        tmp.write_text(self._with_distro(text, nested=True), encoding='utf-8')
        tmp.replace(self.metapath)

    def _unexpected(self, what: str) -> BagBackendError:
        return BagBackendError(
            f'rosbags {_rosbags_version()} {what} in {self.path}; Rosbag2Writer adapts rosbags '
            f'0.11.9 to what rosbag2 writes: install rosbags==0.11.9 or update '
            f'psr_ros/core/bag/writer.py (Rosbag2Writer)'
        )

    def _with_distro(self, text: str, *, nested: bool) -> str:
        """The metadata YAML ``text`` with ``ros_distro`` set to :data:`ROS_DISTRO`.

        ``nested``: metadata.yaml (under ``rosbag2_bagfile_information``) rather than the
        bare mapping the storage file holds.
        """
        yaml = _yaml()
        data = yaml.load(text)
        info = data.get('rosbag2_bagfile_information') if nested else data
        if not isinstance(info, dict) or 'ros_distro' not in info:
            raise self._unexpected('wrote metadata without ros_distro')
        info['ros_distro'] = ROS_DISTRO
        out = StringIO()
        yaml.dump(data, out)
        # The storage copy is stored stripped, as rosbags (and rosbag2) store it.
        return out.getvalue() if nested else out.getvalue().strip()

    def _adapt(self, backend: Any) -> None:
        if self.storage_plugin == StoragePlugin.SQLITE3:
            conn = getattr(backend, 'conn', None)
            if not isinstance(conn, sqlite3.Connection):
                raise self._unexpected('has no Sqlite3Writer.conn (a sqlite3.Connection)')
            # The one row rosbags inserted when it created the tables; committed with them.
            if conn.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,)).rowcount != 1:
                raise self._unexpected('wrote no single row in the schema table')
        else:
            if not (
                callable(getattr(backend, 'add_connection', None))
                and isinstance(getattr(backend, 'channels', None), list)
                and isinstance(getattr(getattr(backend, 'chunk', None), 'bio', None), BytesIO)
            ):
                raise self._unexpected(
                    'has no McapWriter.add_connection(), .channels and .chunk.bio'
                )
            add_connection = backend.add_connection

            def add_with_hash(connection: Connection, offered_qos_profiles: str) -> None:
                self._add_channel_with_hash(
                    backend, add_connection, connection, offered_qos_profiles
                )

            # An instance attribute shadows the method for Writer.add_connection's call.
            backend.add_connection = add_with_hash
        close = backend.close

        def close_with_distro(version: int, metadata: str) -> None:
            # Converted before anything is written: a refusal leaves no half-written tail.
            close(version, self._with_distro(metadata, nested=False))

        # Installed before BagRecorder's _McapCrcs wraps close() again: it calls this one.
        backend.close = close_with_distro

    def _add_channel_with_hash(
        self,
        backend: Any,
        add_connection: Any,
        connection: Connection,
        offered_qos_profiles: str,
    ) -> None:
        """Add the channel as rosbags does, then rewrite its record with ``topic_type_hash``.

        rosbags appends the Channel record to the pending chunk and keeps it in ``channels``
        for the summary; both get the extended metadata (``Channel.metadata`` is the
        serialized key/value pairs, so the entry is appended to it).
        """
        bio: BytesIO = backend.chunk.bio
        start = bio.tell()
        add_connection(connection, offered_qos_profiles)
        channel = backend.channels[-1]
        record = bio.getvalue()[start:]
        if (
            getattr(channel, 'id', None) != connection.id
            or record[:1] != b'\x04'  # Channel opcode
            or int.from_bytes(record[1:9], 'little') + 9 != len(record)
        ):
            raise self._unexpected('added a channel in an unknown way')
        extra = BytesIO()
        write_string(extra, 'topic_type_hash')
        write_string(extra, connection.digest)
        channel = channel._replace(metadata=channel.metadata + extra.getvalue())
        backend.channels[-1] = channel
        bio.seek(start)
        bio.truncate()
        write_channel(bio, channel, backend.schemas)


class _CheckpointAdapter:
    """Makes a rosbags storage writer's pending data durable. Uses rosbags internals.

    rosbags 0.11.9: ``Sqlite3Writer.conn`` is the open ``sqlite3.Connection`` holding one long
    transaction; ``McapWriter.chunk`` is the pending chunk (``.msgs`` its message index),
    ``McapWriter.close_chunk()`` writes it out and ``McapWriter.bio`` is the open file.
    """

    def __init__(self, writer: Writer, storage: Storage, fsync: bool) -> None:
        self.storage_kind = storage
        self.fsync = fsync
        backend = writer.storage
        if backend is None:
            self._unsupported('an open storage writer (Writer.storage)')
        self._backend = backend
        if storage == 'sqlite3':
            conn = getattr(backend, 'conn', None)
            if not isinstance(conn, sqlite3.Connection):
                self._unsupported('Sqlite3Writer.conn (a sqlite3.Connection)')
            self._conn = conn
            if not fsync:
                # A process crash cannot lose committed pages even unsynced; only power loss.
                conn.execute('PRAGMA synchronous=OFF')
        else:
            chunk = getattr(backend, 'chunk', None)
            bio = getattr(backend, 'bio', None)
            if not (
                callable(getattr(backend, 'close_chunk', None))
                and hasattr(chunk, 'msgs')
                and callable(getattr(bio, 'flush', None))
            ):
                self._unsupported('McapWriter.close_chunk(), .chunk.msgs and .bio')
            # The checks above are all of McapWriter that this adapter uses.
            self._mcap = cast('McapWriter', backend)
            self._crcs = _McapCrcs(backend, fsync)

    @property
    def storage_file(self) -> Path:
        """The storage file being written (.mcap or .db3)."""
        return Path(self._backend.path)

    @staticmethod
    def _unsupported(what: str) -> NoReturn:
        have = _rosbags_version()
        raise BagBackendError(
            f'rosbags {have} does not provide {what}, which BagRecorder uses to checkpoint '
            f'(not public rosbags API; written for rosbags 0.11.9): install rosbags==0.11.9 or '
            f'update psr_ros/core/bag/writer.py (_CheckpointAdapter)'
        )

    def checkpoint(self) -> None:
        """Write everything buffered to the storage file so a kill -9 cannot lose it."""
        if self.storage_kind == 'sqlite3':
            self._conn.commit()  # synchronous=FULL (default) syncs the journal and database
            return
        mcap = self._mcap
        if mcap.chunk.msgs:  # a chunk with only schema/channel records would have no time range
            mcap.close_chunk()
        mcap.bio.flush()
        if self.fsync:
            os.fsync(mcap.bio.fileno())


@dataclass
class _Topic:
    name: str
    msgtype: str
    msgdef: str
    rihs01: str
    qos: list[Qos]


class BagRecorder:
    """Writes raw CDR messages to a rosbag2 bag, checkpointing so a crash loses at most ~1 s.

    Use as a context manager, or call :meth:`open` and :meth:`close`::

        with BagRecorder('run_042') as rec:
            h = rec.add_topic('/psr/rig/sample', 'psr_interfaces/msg/RigSample',
                              qos={'reliability': 'best_effort', 'depth': 100})
            rec.write(h, t_ns, cdr_bytes)

    Args:
        path: Output bag directory; with splitting, the folder that will hold the bags. It must
            not exist.
        storage: ``'mcap'`` (default) or ``'sqlite3'``.
        checkpoint_messages: Checkpoint after this many messages (over all topics). At 1 kHz the
            default 1000 bounds a crash's loss to ~1 s.
        checkpoint_seconds: Checkpoint when this much wall time has passed since the last one
            (checked on each write and on :meth:`poll`). ``None`` disables the time trigger.
        fsync: Also sync each checkpoint to the disk (survives power loss, not only a killed
            process). For sqlite3, False sets ``PRAGMA synchronous=OFF``.
        split_seconds: Start a new bag when the message time since the current bag's first
            message reaches this many seconds.
        split_bytes: Start a new bag when the current bag's payload bytes reach this.
        humble_compatible: Write metadata version 8 (readable by ROS 2 Humble) instead of 9.
        typestore: Where message definitions come from (default: psr_interfaces + Jazzy).
        custom_data: String key/values stored in metadata ``custom_data``.

    Raises:
        BagRecorderError: On an invalid option.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: Storage = 'mcap',
        checkpoint_messages: int | None = 1000,
        checkpoint_seconds: float | None = 0.5,
        fsync: bool = True,
        split_seconds: float | None = None,
        split_bytes: int | None = None,
        humble_compatible: bool = False,
        typestore: Typestore | None = None,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if storage not in _PLUGINS:
            raise BagRecorderError(f"storage {storage!r} is not 'mcap' or 'sqlite3'")
        for name, value in (
            ('checkpoint_messages', checkpoint_messages),
            ('checkpoint_seconds', checkpoint_seconds),
            ('split_seconds', split_seconds),
            ('split_bytes', split_bytes),
        ):
            if value is not None and not value > 0:
                raise BagRecorderError(f'{name} must be > 0 or None, got {value!r}')
        self.path = Path(path)
        self.storage: Storage = storage
        self.version: Literal[8, 9] = 8 if humble_compatible else 9
        self.checkpoint_messages = checkpoint_messages or 0
        self.checkpoint_seconds = checkpoint_seconds
        self.fsync = fsync
        self.split_seconds = split_seconds
        self.split_bytes = split_bytes
        self._typestore = typestore
        self._custom = dict(custom_data or {})
        self._topics: list[_Topic] = []
        self._writer: Writer | None = None
        self._adapter: _CheckpointAdapter | None = None
        self._conns: list[Connection] = []
        self._stats = RecorderStats()
        self._bag_first_ns: int | None = None
        self._bag_bytes = 0
        self._last_checkpoint = 0.0
        self._closed = False

    # --- lifecycle ---------------------------------------------------------------------------

    @property
    def splitting(self) -> bool:
        """True if the output path is a folder of bags rather than one bag."""
        return self.split_seconds is not None or self.split_bytes is not None

    def open(self) -> None:
        """Create the output and its first bag.

        Raises:
            BagRecorderError: If the output path exists or was already opened.
        """
        if self._writer is not None or self._closed:
            raise BagRecorderError(f'BagRecorder for {self.path} was already opened')
        if self.path.exists():
            raise BagRecorderError(
                f'{self.path} exists already; a recorder never overwrites: choose a new name '
                f'or move the old recording away'
            )
        if self.splitting:
            self.path.mkdir(parents=True)
        self._open_bag()

    def _bag_path(self) -> Path:
        if not self.splitting:
            return self.path
        return self.path / f'{self.path.name}_{len(self._stats.bags):03d}'

    def _open_bag(self) -> None:
        path = self._bag_path()
        writer = Rosbag2Writer(path, version=self.version, storage_plugin=_PLUGINS[self.storage])
        for key, value in self._custom.items():
            writer.set_custom_data(key, value)
        try:
            writer.open()
        except WriterError as err:
            raise BagRecorderError(f'cannot create bag {path}: {err}') from err
        try:
            self._adapter = _CheckpointAdapter(writer, self.storage, self.fsync)
        except BaseException:
            writer.abort()
            raise
        self._writer = writer
        self._conns = [self._connect(t) for t in self._topics]
        self._stats.bags.append(path)
        self._bag_first_ns = None
        self._bag_bytes = 0
        # Commit the topic table now: a crash before the first checkpoint keeps the topics.
        self._adapter.checkpoint()
        self._last_checkpoint = time.monotonic()

    def _connect(self, topic: _Topic) -> Connection:
        assert self._writer is not None
        return self._writer.add_connection(
            topic.name,
            topic.msgtype,
            msgdef=topic.msgdef,
            rihs01=topic.rihs01,
            offered_qos_profiles=topic.qos,
        )

    def close(self) -> RecorderStats:
        """Finish the bag (index, metadata.yaml) and return the statistics. Idempotent.

        After a storage failure there is nothing left to finish: the bag stays as the failure
        left it (no metadata.yaml, recover it) and the statistics say what was dropped.

        Raises:
            BagStorageError: If finishing the bag fails (the bag is then left unfinished).
        """
        writer = self._writer
        if writer is not None:
            try:
                writer.close()
            except (OSError, sqlite3.OperationalError) as err:
                raise self._fail(err, 0) from err
            self._writer = None
            self._stats.saved_messages += self._stats.unsaved_messages
            self._stats.unsaved_messages = 0
        self._closed = True
        return self.stats

    def abort(self) -> None:
        """Close without finishing: the bag is left as a crash would (see recover_bag)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()
        self._closed = True

    @property
    def error(self) -> BagStorageError | None:
        """The storage failure that stopped the recording, or None."""
        return self._stats.error

    def _fail(self, err: BaseException, lost_now: int) -> BagStorageError:
        """Stop on a storage failure: close the files as a crash would, count what is lost."""
        st = self._stats
        bag = st.bags[-1] if st.bags else self.path
        where = self._adapter.storage_file if self._adapter is not None else bag
        error = BagStorageError.from_error(err, where, bag)
        st.error = error
        st.dropped_messages += st.unsaved_messages + lost_now
        st.unsaved_messages = 0
        writer, self._writer = self._writer, None
        if writer is not None:
            # rosbags' abort closes without writing index or metadata.yaml, which would claim
            # messages the disk never got; closing a file on a failed disk may fail again.
            with contextlib.suppress(Exception):
                writer.abort()
        self._closed = True
        return error

    def _refuse(self) -> BagStorageError:
        """After a storage failure: one more message dropped."""
        error = self._stats.error
        assert error is not None
        self._stats.dropped_messages += 1
        return error

    def __enter__(self) -> BagRecorder:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Finish the bag even on an exception: everything written so far is good data.
        self.close()

    # --- topics and messages -------------------------------------------------------------------

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        qos: QosSpec | Sequence[QosSpec] | None = None,
        *,
        msgdef: str | None = None,
        rihs01: str | None = None,
    ) -> int:
        """Register a topic; return the handle to pass to :meth:`write`.

        Args:
            topic: Topic name, e.g. ``/psr/rig/sample``.
            msgtype: ROS 2 type name, e.g. ``psr_interfaces/msg/RigSample``.
            qos: Offered QoS of the publisher(s): one profile or a list.
            msgdef: Full ROS 2 message definition (with dependencies), for a type not in the
                typestore; give ``rihs01`` with it.
            rihs01: The type's RIHS01 hash, with ``msgdef``.

        Raises:
            BagRecorderError: If the recorder is not open, the topic exists, the type is
                unknown, or the QoS is invalid.
            BagStorageError: If the storage failed, now or earlier.
        """
        if self._writer is None:
            if self._stats.error is not None:
                raise self._stats.error
            raise BagRecorderError(
                f'add_topic({topic!r}): the recorder for {self.path} is not '
                f'open; use it in a with block or call open() first'
            )
        if any(t.name == topic for t in self._topics):
            raise BagRecorderError(f'topic {topic!r} was already added to {self.path}')
        if (msgdef is None) != (rihs01 is None):
            raise BagRecorderError(f'topic {topic!r}: give both msgdef and rihs01, or neither')
        if msgdef is None:
            store = self._typestore if self._typestore is not None else psr_typestore()
            if msgtype not in store.fielddefs:
                raise BagRecorderError(
                    f'topic {topic!r}: type {msgtype!r} is not in the typestore; register it '
                    f'or pass msgdef= and rihs01='
                )
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            rihs01 = store.hash_rihs01(msgtype)
        assert rihs01 is not None
        entry = _Topic(topic, msgtype, msgdef, rihs01, _to_qos_list(qos, self.version))
        assert self._adapter is not None
        try:
            self._conns.append(self._connect(entry))
            self._adapter.checkpoint()  # sqlite3: commit the new topic row right away
        except (OSError, sqlite3.OperationalError) as err:
            raise self._fail(err, 0) from err
        self._topics.append(entry)
        self._stats.messages[topic] = 0
        self._stats.bytes[topic] = 0
        return len(self._topics) - 1

    def write(self, handle: int, timestamp_ns: int, cdr_bytes: bytes | memoryview) -> None:
        """Write one serialized message.

        Args:
            handle: What :meth:`add_topic` returned.
            timestamp_ns: Receive time (log time), ns since the epoch.
            cdr_bytes: The CDR payload as received (encapsulation header included).

        Raises:
            BagRecorderError: If the recorder is not open or the handle is unknown.
            BagStorageError: If the storage failed, now or earlier (see the module doc); the
                message is counted in ``stats.dropped_messages``.
        """
        writer = self._writer
        if writer is None:
            if self._stats.error is not None:
                raise self._refuse()
            raise BagRecorderError(f'write(): the recorder for {self.path} is not open')
        if not 0 <= handle < len(self._conns):
            raise BagRecorderError(
                f'write(): no topic with handle {handle!r} in {self.path}; pass a handle that '
                f'add_topic() returned'
            )
        size = len(cdr_bytes)
        try:
            if self.splitting and self._split_due(timestamp_ns):
                self._rollover()
                writer = self._writer
                assert writer is not None
            writer.write(self._conns[handle], timestamp_ns, cdr_bytes)
        except (OSError, sqlite3.OperationalError) as err:
            raise self._fail(err, 1) from err
        st = self._stats
        name = self._topics[handle].name
        st.messages[name] += 1
        st.bytes[name] += size
        st.total_messages += 1
        st.total_bytes += size
        st.unsaved_messages += 1
        self._bag_bytes += size
        if self._bag_first_ns is None or timestamp_ns < self._bag_first_ns:
            self._bag_first_ns = timestamp_ns
        if st.first_ns is None or timestamp_ns < st.first_ns:
            st.first_ns = timestamp_ns
        if st.last_ns is None or timestamp_ns > st.last_ns:
            st.last_ns = timestamp_ns
        if self.checkpoint_messages and st.unsaved_messages >= self.checkpoint_messages:
            self.checkpoint()
        elif self.checkpoint_seconds is not None and (
            time.monotonic() - self._last_checkpoint >= self.checkpoint_seconds
        ):
            self.checkpoint()

    def poll(self) -> bool:
        """Checkpoint if the wall-time interval has passed; call from a timer when idle.

        Returns:
            True if a checkpoint was made.

        Raises:
            BagStorageError: If the checkpoint fails (the recording stops; see the module doc).
        """
        if (
            self._writer is None
            or self.checkpoint_seconds is None
            or not self._stats.unsaved_messages
        ):
            return False
        if time.monotonic() - self._last_checkpoint < self.checkpoint_seconds:
            return False
        self.checkpoint()
        return True

    def checkpoint(self) -> None:
        """Make everything written so far survive a crash of this process (see module doc).

        Raises:
            BagRecorderError: If the recorder is not open.
            BagStorageError: If the storage fails (the recording stops; see the module doc).
        """
        if self._writer is None or self._adapter is None:
            if self._stats.error is not None:
                raise self._stats.error
            raise BagRecorderError(f'checkpoint(): the recorder for {self.path} is not open')
        try:
            self._adapter.checkpoint()
        except (OSError, sqlite3.OperationalError) as err:
            raise self._fail(err, 0) from err
        self._stats.checkpoints += 1
        self._stats.saved_messages += self._stats.unsaved_messages
        self._stats.unsaved_messages = 0
        self._last_checkpoint = time.monotonic()

    def _split_due(self, timestamp_ns: int) -> bool:
        if self._bag_first_ns is None:
            return False  # never leave a bag empty
        if self.split_bytes is not None and self._bag_bytes >= self.split_bytes:
            return True
        return (
            self.split_seconds is not None
            and timestamp_ns - self._bag_first_ns >= self.split_seconds * 1e9
        )

    def _rollover(self) -> None:
        writer = self._writer
        assert writer is not None
        writer.close()  # a complete bag: index and metadata.yaml
        self._writer = None
        self._stats.saved_messages += self._stats.unsaved_messages
        self._stats.unsaved_messages = 0
        self._open_bag()

    @property
    def stats(self) -> RecorderStats:
        """A snapshot of the statistics."""
        st = self._stats
        return RecorderStats(
            messages=dict(st.messages),
            bytes=dict(st.bytes),
            checkpoints=st.checkpoints,
            bags=list(st.bags),
            total_messages=st.total_messages,
            total_bytes=st.total_bytes,
            first_ns=st.first_ns,
            last_ns=st.last_ns,
            unsaved_messages=st.unsaved_messages,
            saved_messages=st.saved_messages,
            dropped_messages=st.dropped_messages,
            error=st.error,
        )
