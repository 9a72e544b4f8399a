"""`recover_bag`: make a crashed or damaged recording a valid bag again, and its result.
Messages since the writer's last checkpoint are lost: they never reached the file complete."""

from __future__ import annotations

import io
import os
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from psr_ros.core.bag.scan import (
    OP_CHUNK,
    OP_MESSAGE,
    Damage,
    FileScan,
    counts_text,
    json_ready,
    locate_uncompressed,
    merge_topics,
    metadata_mismatch,
    open_chunk,
    orphan_warnings,
    reader_opens,
    scan_bag,
    scan_mcap,
    walk_mcap,
)
from psr_ros.core.bag.storage import (
    LocatedBag,
    TruncatedRecord,
)
from psr_ros.core.bag.types import psr_typestore
from psr_ros.core.bag.writer import ROS_DISTRO
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from mcap.records import Channel, Schema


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
        plain: dict[str, Any] = json_ready(self)
        return plain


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


def _rewrite_mcap(source: Path, target: Path, scan: FileScan) -> FileScan:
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
                for offset, op, _, body in walk_mcap(f, source):
                    if op == OP_MESSAGE:
                        copy(Message.read(ReadDataStream(io.BytesIO(body)), len(body)))
                    if op != OP_CHUNK or offset in skip:
                        continue
                    _, raw, problem = open_chunk(body, source)
                    if raw is None:
                        raise AnalysisError(
                            f'{source}: chunk at byte {offset} read differently from the '
                            f'scan ({problem}): is the file still being written?'
                        )
                    o = 0
                    while o + 9 <= len(raw):
                        length = int.from_bytes(raw[o + 1 : o + 9], 'little')
                        if raw[o] == OP_MESSAGE:
                            rec = raw[o + 9 : o + 9 + length]
                            copy(Message.read(ReadDataStream(io.BytesIO(rec)), length))
                        o += 9 + length
            except TruncatedRecord:
                pass  # the crash point: everything before it is copied
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, target)
    return scan_mcap(target)


def _metadata(loc: LocatedBag, scans: list[FileScan], version: int) -> dict[str, Any]:
    """rosbag2 metadata in the form ros2 bag (and the recorder's Rosbag2Writer) write it."""
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9, parse_qos

    topics = merge_topics(scans)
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
    loc = locate_uncompressed(p)
    version = 8 if humble_compatible else 9
    scans = scan_bag(loc)
    mismatch = metadata_mismatch(loc, merge_topics(scans))
    why_not = reader_opens(p) if loc.metadata is not None else 'no metadata.yaml'
    rebuild = {s.path for s in scans if loc.storage == 'mcap' and (not s.complete or s.damage)}
    if why_not is None and not rebuild and not mismatch:
        return _healthy_result(loc)
    warnings: list[str] = orphan_warnings(scans)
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
    why = reader_opens(p)
    if why is not None:
        raise AnalysisError(f'{p} still does not open after recovery: {why}')
    topics = merge_topics(scans)
    counts = {name: t.count for name, t in sorted(topics.items())}
    last = max((t.last for t in topics.values() if t.last is not None), default=None)
    total = sum(counts.values())
    what = ', '.join(
        x
        for x in (
            f'rebuilt {len(rewritten)} truncated or damaged MCAP file(s)' if rewritten else '',
            f'dropped {len(dropped)} damaged chunk(s) holding {sum(lost.values())} message(s) '
            f'({counts_text(lost)})' if dropped or lost else '',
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
