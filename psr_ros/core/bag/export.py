"""`export_bag`: one CSV and/or NPZ file per topic of a bag (RigSample topics through the
columnar reader, others decoded by rosbags), and its result."""

from __future__ import annotations

import csv
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from psr_ros.core.bag.columns import (
    read_columns,
)
from psr_ros.core.bag.info import bag_info
from psr_ros.core.bag.scan import json_ready
from psr_ros.core.bag.storage import BagError
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys.store import Typestore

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
        plain: dict[str, Any] = json_ready(self)
        return plain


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
