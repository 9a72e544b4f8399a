"""Crash-safe ROS 2 bag recorder: raw CDR payloads in, a Jazzy-readable rosbag2 bag out.

:class:`BagRecorder` wraps rosbags' :class:`~rosbags.rosbag2.Writer` (MCAP or sqlite3 storage,
metadata version 9, or 8 for Humble) and adds what a long wind-tunnel run needs:

* **Bounded loss on a crash.** rosbags keeps a whole sqlite3 recording in one transaction and
  an MCAP chunk (~1 MiB, ~9 s at 1 kHz) in memory until ``close()``; a ``kill -9`` loses all of
  it. The recorder checkpoints every ``checkpoint_messages`` messages or ``checkpoint_seconds``
  of wall time, whichever comes first: sqlite3 commits its transaction, MCAP closes the open
  chunk, flushes it and (with ``fsync=True``) syncs it to disk. After a crash at most one
  checkpoint interval is lost and :func:`psr_ros.core.bag_tools.recover_bag` rebuilds the
  metadata (a crash always leaves ``metadata.yaml`` missing: rosbags writes it at close only).
* **Definitions and QoS embedded.** Every topic's full message definition and RIHS01 hash come
  from the typestore (psr_interfaces + ROS 2 Jazzy by default), so readers decode the bag without
  ``.msg`` files; the offered QoS given to :meth:`BagRecorder.add_topic` is recorded.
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

import os
import sqlite3
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version as _dist_version
from pathlib import Path
from typing import TYPE_CHECKING, Literal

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

from psr_ros.core.bag_types import psr_typestore
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from types import TracebackType

    from rosbags.interfaces import Connection
    from rosbags.typesys.store import Typestore

Storage = Literal['mcap', 'sqlite3']

_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}

# rosbag2's encoding of an infinite QoS duration (RMW_DURATION_INFINITE): Jazzy writes INT64_MAX
# ns split into sec/nsec; Humble's reader expects its own (int32 max, uint32 max) form.
_INFINITE = {9: QosTime(9223372036, 854775807), 8: QosTime(2147483647, 4294967295)}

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


class BagBackendError(RuntimeError):
    """The installed rosbags lacks the storage internals the checkpoints rely on."""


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
        return cls(**spec)  # type: ignore[arg-type]

    def to_rosbags(self, version: int = 9) -> Qos:
        """The rosbags ``Qos`` of this profile (deadline, lifespan, lease infinite).

        Args:
            version: Metadata version (8 or 9): picks the encoding of "infinite".

        Raises:
            BagRecorderError: If a value is not one of the allowed names.
        """

        def pick(table: Mapping[str, object], name: str, value: str) -> object:
            key = str(value).lower()
            if key not in table:
                raise BagRecorderError(f'QoS {name} {value!r} is not one of {", ".join(table)}')
            return table[key]

        if not isinstance(self.depth, int) or self.depth < 0:
            raise BagRecorderError(f'QoS depth must be an integer >= 0, got {self.depth!r}')
        inf = _INFINITE[version]
        return Qos(
            history=pick(_HISTORY, 'history', self.history),  # type: ignore[arg-type]
            depth=self.depth,
            reliability=pick(_RELIABILITY, 'reliability', self.reliability),  # type: ignore[arg-type]
            durability=pick(_DURABILITY, 'durability', self.durability),  # type: ignore[arg-type]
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
            self._mcap = backend

    @staticmethod
    def _unsupported(what: str) -> None:
        try:
            have = _dist_version('rosbags')
        except Exception:  # metadata missing in odd installs: still give the advice
            have = 'unknown'
        raise BagBackendError(
            f'rosbags {have} does not provide {what}, which BagRecorder uses to checkpoint '
            f'(not public rosbags API; written for rosbags 0.11.9): install rosbags==0.11.9 or '
            f'update psr_ros/core/bag_writer.py (_CheckpointAdapter)'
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
        self.version = 8 if humble_compatible else 9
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
        writer = Writer(path, version=self.version, storage_plugin=_PLUGINS[self.storage])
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
        """Finish the bag (index, metadata.yaml) and return the statistics. Idempotent."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
            self._stats.unsaved_messages = 0
        self._closed = True
        return self.stats

    def abort(self) -> None:
        """Close without finishing: the bag is left as a crash would (see recover_bag)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()
        self._closed = True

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
        """
        if self._writer is None:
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
        self._conns.append(self._connect(entry))
        self._topics.append(entry)
        self._stats.messages[topic] = 0
        self._stats.bytes[topic] = 0
        assert self._adapter is not None
        self._adapter.checkpoint()  # sqlite3: commit the new topic row right away
        return len(self._topics) - 1

    def write(self, handle: int, timestamp_ns: int, cdr_bytes: bytes | memoryview) -> None:
        """Write one serialized message.

        Args:
            handle: What :meth:`add_topic` returned.
            timestamp_ns: Receive time (log time), ns since the epoch.
            cdr_bytes: The CDR payload as received (encapsulation header included).

        Raises:
            BagRecorderError: If the recorder is not open or the handle is unknown.
        """
        writer = self._writer
        if writer is None:
            raise BagRecorderError(f'write(): the recorder for {self.path} is not open')
        if not 0 <= handle < len(self._conns):
            raise BagRecorderError(
                f'write(): no topic with handle {handle!r} in {self.path}; pass a handle that '
                f'add_topic() returned'
            )
        size = len(cdr_bytes)
        if self.splitting and self._split_due(timestamp_ns):
            self._rollover()
            writer = self._writer
            assert writer is not None
        writer.write(self._conns[handle], timestamp_ns, cdr_bytes)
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
        """
        if self._writer is None or self._adapter is None:
            raise BagRecorderError(f'checkpoint(): the recorder for {self.path} is not open')
        self._adapter.checkpoint()
        self._stats.checkpoints += 1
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
        writer, self._writer = self._writer, None
        assert writer is not None
        writer.close()  # a complete bag: index and metadata.yaml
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
        )
