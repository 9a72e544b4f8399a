"""Tests of BagRecorder: round trips, metadata, QoS, checkpoints, splitting, refusals."""

from __future__ import annotations

import errno
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import full_disk as full_disk_helper
from helpers.full_disk import FullDisk
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from psr_ros.core.bag import writer as bag_writer
from psr_ros.core.bag.columns import read_columns
from psr_ros.core.bag.info import bag_info
from psr_ros.core.bag.recover import recover_bag
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore
from psr_ros.core.bag.writer import (
    BagBackendError,
    BagRecorder,
    BagRecorderError,
    BagStorageError,
    TopicQos,
)
from psr_ros.errors import InputError

T0 = 1_700_000_000_000_000_000
RIG = '/psr/rig/sample'
CMD = '/psr/tailplane/command'
CHAT = '/chatter'
COMMAND = 'psr_interfaces/msg/TailplaneCommand'
STRING = 'std_msgs/msg/String'


def rig_payload(i: int, t: int) -> bytes:
    ts = psr_typestore()
    msg = ts.types[RIG_SAMPLE](
        header=ts.types['std_msgs/msg/Header'](
            stamp=ts.types['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9),
            frame_id='rig',
        ),
        rig_stamp=ts.types['builtin_interfaces/msg/Time'](sec=i // 1000,
                                                          nanosec=i % 1000 * 1_000_000),
        seq=i,
        theta=0.001 * i,
        q=-0.5 * i,
        gamma=0.25,
        gamma_dot=0.0,
        delta_e=0.01,
        delta_e_cmd=0.02,
        airspeed=12.5,
        status=1,
    )
    return bytes(ts.serialize_cdr(msg, RIG_SAMPLE))


def command_payload(i: int, t: int) -> bytes:
    ts = psr_typestore()
    msg = ts.types[COMMAND](
        header=ts.types['std_msgs/msg/Header'](
            stamp=ts.types['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9),
            frame_id='',
        ),
        delta_e=0.1 * i,
        source=f'sweep,{i}',
    )
    return bytes(ts.serialize_cdr(msg, COMMAND))


def string_payload(i: int) -> bytes:
    ts = psr_typestore()
    return bytes(ts.serialize_cdr(ts.types[STRING](data=f'hello "{i}"'), STRING))


def record(path: Path, n: int, storage: str = 'mcap', **options: object) -> BagRecorder:
    """n RigSamples at 1 kHz, a command every 10th, a string every 100th."""
    rec = BagRecorder(path, storage=storage, **options)  # type: ignore[arg-type]
    with rec:
        rig = rec.add_topic(RIG, RIG_SAMPLE, qos={'reliability': 'best_effort', 'depth': 100})
        cmd = rec.add_topic(CMD, COMMAND, qos=TopicQos(durability='transient_local', depth=1))
        chat = rec.add_topic(CHAT, STRING)
        for i in range(n):
            t = T0 + i * 1_000_000
            rec.write(rig, t, rig_payload(i, t))
            if i % 10 == 0:
                rec.write(cmd, t + 1, command_payload(i // 10, t))
            if i % 100 == 0:
                rec.write(chat, t + 2, string_payload(i // 100))
    return rec


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / 'bag'
    # The message-count checkpoints only: a loaded machine takes longer than the wall-time
    # trigger's interval for these 2500 writes and adds one.
    rec = record(bag, 2500, storage, checkpoint_seconds=None)
    st = rec.stats
    assert st.messages == {RIG: 2500, CMD: 250, CHAT: 25}
    assert st.total_messages == 2775 and st.bags == [bag]
    assert st.total_bytes == sum(st.bytes.values()) and st.bytes[RIG] == 2500 * len(
        rig_payload(0, T0)
    )
    assert st.checkpoints == 2  # after messages 1000 and 2000 (then the close)
    assert st.first_ns == T0 and st.last_ns == T0 + 2499 * 1_000_000

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == storage
    by_name = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    rig_qos = by_name[RIG]['topic_metadata']['offered_qos_profiles']
    assert rig_qos[0]['reliability'] == 'best_effort' and rig_qos[0]['depth'] == 100
    assert rig_qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    cmd_qos = by_name[CMD]['topic_metadata']['offered_qos_profiles']
    assert cmd_qos[0]['durability'] == 'transient_local'
    assert by_name[CHAT]['topic_metadata']['offered_qos_profiles'] == []
    assert by_name[RIG]['topic_metadata']['type_description_hash'].startswith('RIHS01_')

    # No typestore given: AnyReader must decode from the definitions embedded in the bag.
    with AnyReader([bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns[RIG].ext.offered_qos_profiles[0].depth == 100
        seen: dict[str, list[object]] = {RIG: [], CMD: [], CHAT: []}
        for conn, _, raw in reader.messages():
            seen[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    assert [m.seq for m in seen[RIG]] == list(range(2500))
    assert seen[CMD][3].source == 'sweep,3' and seen[CMD][3].delta_e == pytest.approx(0.3)
    assert seen[CHAT][7].data == 'hello "7"'

    cols = read_columns(bag)
    np.testing.assert_array_equal(cols.seq, np.arange(2500))
    np.testing.assert_array_equal(cols.log_time, T0 + np.arange(2500) * 1_000_000)
    np.testing.assert_array_equal(cols.theta, 0.001 * np.arange(2500))
    assert cols.method == 'fixed-layout'


def test_humble_compatible_writes_version_8(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    record(bag, 50, 'sqlite3', humble_compatible=True)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 8
    qos = meta['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert isinstance(qos, str) and 'depth: 100' in qos  # version 8 keeps QoS as YAML text
    with Reader(bag) as reader:
        assert reader.message_count == 50 + 5 + 1
        rig = next(c for c in reader.connections if c.topic == RIG)
        assert rig.ext.offered_qos_profiles[0].deadline.sec == 2147483647


def _copy_as_crash(bag: Path, dest: Path) -> Path:
    """What a kill -9 would leave: the files as the OS has them, writer still open."""
    dest.mkdir()
    for f in bag.iterdir():
        shutil.copy2(f, dest / f.name)  # -journal too: it is what rolls sqlite back
    return dest


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_checkpoint_bounds_the_loss(tmp_path: Path, storage: str) -> None:
    rec = BagRecorder(
        tmp_path / 'live', storage=storage, checkpoint_messages=1000, checkpoint_seconds=None
    )
    rec.open()
    h = rec.add_topic(RIG, RIG_SAMPLE)
    payload = rig_payload(0, T0)
    for i in range(2500):
        rec.write(h, T0 + i * 1_000_000, payload)
    assert rec.stats.checkpoints == 2 and rec.stats.unsaved_messages == 500
    crashed = _copy_as_crash(tmp_path / 'live', tmp_path / 'crashed')
    rec.abort()
    assert not (crashed / 'metadata.yaml').exists()
    result = recover_bag(crashed)
    assert result.recovered and result.messages == {RIG: 2000}
    assert result.last_message_ns == T0 + 1999 * 1_000_000
    with Reader(crashed) as reader:
        assert reader.message_count == 2000


def test_without_checkpoints_mcap_loses_the_open_chunk(tmp_path: Path) -> None:
    # The control: what rosbags alone would leave after a crash (why checkpoints exist).
    rec = BagRecorder(tmp_path / 'live', checkpoint_messages=None, checkpoint_seconds=None)
    rec.open()
    h = rec.add_topic(RIG, RIG_SAMPLE)
    for i in range(2500):
        rec.write(h, T0 + i * 1_000_000, rig_payload(0, T0))
    crashed = _copy_as_crash(tmp_path / 'live', tmp_path / 'crashed')
    rec.abort()
    info = bag_info(crashed)
    assert info.needs_recovery and info.message_count == 0
    result = recover_bag(crashed)
    assert result.total_messages == 0 and 'no complete chunk' in result.warnings[0]


def test_wall_time_checkpoint_and_poll(tmp_path: Path) -> None:
    with BagRecorder(tmp_path / 'bag', checkpoint_messages=None, checkpoint_seconds=0.05) as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        rec.write(h, T0, rig_payload(0, T0))
        assert not rec.poll()  # too early
        time.sleep(0.06)
        assert rec.poll() and rec.stats.checkpoints == 1
        assert not rec.poll()  # nothing unsaved
        rec.write(h, T0 + 1, rig_payload(1, T0))
        time.sleep(0.06)
        rec.write(h, T0 + 2, rig_payload(2, T0))  # the write itself notices the interval
        assert rec.stats.checkpoints == 2 and rec.stats.unsaved_messages == 0


def test_split_by_duration(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    rec = record(out, 3500, 'mcap', split_seconds=1.0)
    bags = rec.stats.bags
    assert bags == [out / f'run_{i:03d}' for i in range(4)]
    assert sorted(p.name for p in out.iterdir()) == [b.name for b in bags]
    total = 0
    for b in bags:
        with Reader(b) as reader:
            total += reader.message_count
            assert reader.duration <= 1_000_000_000  # ns, end - start + 1
            assert {c.topic for c in reader.connections} == {RIG, CMD, CHAT}
    assert total == rec.stats.total_messages == 3500 + 350 + 35
    cols = [read_columns(b) for b in bags]
    np.testing.assert_array_equal(np.concatenate([c.seq for c in cols]), np.arange(3500))
    assert [len(c) for c in cols] == [1000, 1000, 1000, 500]


def test_split_by_bytes(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    size = len(rig_payload(0, T0))
    with BagRecorder(out, storage='sqlite3', split_bytes=100 * size) as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        for i in range(250):
            rec.write(h, T0 + i, rig_payload(i, T0))
    assert [len(read_columns(b)) for b in rec.stats.bags] == [100, 100, 50]


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    (tmp_path / 'bag').mkdir()
    rec = BagRecorder(tmp_path / 'bag')
    with pytest.raises(BagRecorderError, match=r'bag exists already.*never overwrites'):
        rec.open()
    with pytest.raises(InputError, match='exists already'):
        BagRecorder(tmp_path / 'bag', split_seconds=1).open()


def test_usage_errors(tmp_path: Path) -> None:
    with pytest.raises(BagRecorderError, match='storage'):
        BagRecorder(tmp_path / 'x', storage='rosbag1')  # type: ignore[arg-type]
    with pytest.raises(BagRecorderError, match='checkpoint_messages must be > 0'):
        BagRecorder(tmp_path / 'x', checkpoint_messages=0)
    rec = BagRecorder(tmp_path / 'bag')
    with pytest.raises(BagRecorderError, match='not open'):
        rec.add_topic(RIG, RIG_SAMPLE)
    with rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        with pytest.raises(BagRecorderError, match='already added'):
            rec.add_topic(RIG, RIG_SAMPLE)
        with pytest.raises(BagRecorderError, match="type 'pkg/msg/Nope' is not in the types"):
            rec.add_topic('/nope', 'pkg/msg/Nope')
        with pytest.raises(BagRecorderError, match="reliability 'sometimes'"):
            rec.add_topic('/q', STRING, qos={'reliability': 'sometimes'})
        with pytest.raises(BagRecorderError, match='unknown QoS key'):
            rec.add_topic('/q', STRING, qos={'lifespan': 3})
        with pytest.raises(BagRecorderError, match='handle 7'):
            rec.write(7, T0, b'')
        rec.write(h, T0, rig_payload(0, T0))
    assert rec.stats.messages == {RIG: 1}
    with pytest.raises(BagRecorderError, match='not open'):
        rec.write(h, T0, b'')


def test_custom_msgdef_and_several_qos_profiles(tmp_path: Path) -> None:
    ts = psr_typestore()
    msgdef, _ = ts.generate_msgdef(STRING, ros_version=2)
    with BagRecorder(tmp_path / 'bag', custom_data={'run': '42'}) as rec:
        h = rec.add_topic(
            '/s',
            'my_pkg/msg/Text',
            [TopicQos(), {'depth': 5}],
            msgdef=msgdef.replace('string data', 'string data'),
            rihs01='RIHS01_' + '0' * 64,
        )
        rec.write(h, T0, string_payload(1))
    with Reader(tmp_path / 'bag') as reader:
        (conn,) = reader.connections
        assert conn.msgtype == 'my_pkg/msg/Text'
        assert [q.depth for q in conn.ext.offered_qos_profiles] == [10, 5]
    meta = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['custom_data'] == {'run': '42'}


def test_adapter_names_the_rosbags_internals_it_needs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rosbags.rosbag2.storage_mcap import McapWriter

    monkeypatch.delattr(McapWriter, 'close_chunk')
    with pytest.raises(BagBackendError, match=r'close_chunk.*rosbags==0\.11\.9'):
        BagRecorder(tmp_path / 'bag').open()

    class FakeWriter:
        storage = object()

    with pytest.raises(BagBackendError, match='Sqlite3Writer.conn'):
        bag_writer._CheckpointAdapter(FakeWriter(), 'sqlite3', True)  # type: ignore[arg-type]


def test_context_manager_finishes_the_bag_on_error(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match='boom'), BagRecorder(tmp_path / 'bag') as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        rec.write(h, T0, rig_payload(0, T0))
        raise RuntimeError('boom')
    with Reader(tmp_path / 'bag') as reader:
        assert reader.message_count == 1


def test_mcap_crcs_are_written_and_correct(tmp_path: Path) -> None:
    """rosbags alone writes every MCAP CRC as 0; the recorder's must all be real."""
    import struct
    import zlib

    from mcap.records import Chunk, DataEnd, Footer
    from mcap.stream_reader import StreamReader

    record(tmp_path / 'bag', 2500, checkpoint_messages=300)
    (path,) = (tmp_path / 'bag').glob('*.mcap')
    chunks, data_end, footer = [], None, None
    # validate_crcs: the mcap library checks each chunk and the data section CRC (it raises).
    for rec in StreamReader(str(path), validate_crcs=True, emit_chunks=True).records:
        if isinstance(rec, Chunk):
            chunks.append(rec)
        elif isinstance(rec, DataEnd):
            data_end = rec
        elif isinstance(rec, Footer):
            footer = rec
    assert len(chunks) >= 9
    assert all(c.uncompressed_crc != 0 for c in chunks)
    assert all(c.uncompressed_crc == zlib.crc32(c.data) for c in chunks)
    data = path.read_bytes()
    assert data_end is not None and footer is not None
    data_end_at = footer.summary_start - 13
    assert data[data_end_at] == 0x0F
    assert data_end.data_section_crc == zlib.crc32(data[:data_end_at]) != 0
    footer_at = len(data) - 8 - 29
    assert struct.unpack_from('<Q', data, footer_at + 9)[0] == footer.summary_start
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start : footer_at + 25]) != 0
    # Every message still decodes with validation on (no record was shifted by the patching).
    assert sum(1 for _ in StreamReader(str(path), validate_crcs=True).records) > 2775


@pytest.fixture
def full_disk(monkeypatch: pytest.MonkeyPatch) -> list[FullDisk]:
    """MCAP files created in the test go through a FullDisk (free space unlimited at first)."""
    return full_disk_helper.install(monkeypatch)


def test_mcap_disk_full_stops_the_recording_keeping_the_checkpoints(
    tmp_path: Path, full_disk: list[FullDisk]
) -> None:
    bag = tmp_path / 'bag'
    rec = BagRecorder(bag, checkpoint_messages=100, checkpoint_seconds=None)
    rec.open()
    h = rec.add_topic(RIG, RIG_SAMPLE)
    for i in range(250):
        rec.write(h, T0 + i * 1_000_000, rig_payload(i, T0))
    full_disk[0].free = 500  # the next checkpoint's chunk does not fit
    with pytest.raises(BagStorageError) as caught:
        for i in range(250, 300):
            rec.write(h, T0 + i * 1_000_000, rig_payload(i, T0))
    err = caught.value
    assert err.errno == errno.ENOSPC and err.errno_name == 'ENOSPC'
    assert err.filename == str(bag / 'bag.mcap') and err.bag == bag
    assert f'psr bag recover {bag}' in str(err) and 'ENOSPC' in str(err)
    # Messages 200..299 were pending; later writes are refused and counted, never crash.
    for i in range(300, 310):
        with pytest.raises(BagStorageError):
            rec.write(h, T0 + i * 1_000_000, rig_payload(i, T0))
    st = rec.close()
    assert st.saved_messages == 200 and st.dropped_messages == 110 and st.error is err
    assert not (bag / 'metadata.yaml').exists()  # it would claim what the disk never got
    result = recover_bag(bag)
    assert result.messages == {RIG: 200}
    np.testing.assert_array_equal(read_columns(bag).seq, np.arange(200))


def test_sqlite3_disk_full_stops_the_recording_keeping_the_checkpoints(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    rec = BagRecorder(bag, storage='sqlite3', checkpoint_messages=100, checkpoint_seconds=None)
    rec.open()
    h = rec.add_topic(RIG, RIG_SAMPLE)
    for i in range(200):
        rec.write(h, T0 + i * 1_000_000, rig_payload(i, T0))
    conn = rec._adapter._conn  # type: ignore[union-attr]
    # A database that cannot grow any more: sqlite fails with SQLITE_FULL as on a full disk.
    pages = conn.execute('PRAGMA page_count').fetchone()[0]
    conn.execute(f'PRAGMA max_page_count={pages}')
    with pytest.raises(BagStorageError) as caught:
        for i in range(200, 2000):
            rec.write(h, T0 + i * 1_000_000, rig_payload(i, T0))
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(bag / 'bag.db3')
    st = rec.close()
    assert st.saved_messages == 200 and st.dropped_messages > 0
    assert not (bag / 'metadata.yaml').exists()
    assert recover_bag(bag).messages == {RIG: 200}
