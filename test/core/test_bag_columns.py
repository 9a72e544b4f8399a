"""Tests of the columnar RigSample bag reader against bags written by rosbags."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from helpers.sweep_cases import write_bag_with_sweep_status
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from psr_ros.core.bag.columns import (
    DEFAULT_TOPIC,
    VALUE_COLUMNS,
    BagFormatError,
    TopicError,
    read_columns,
    read_sweep_states,
    read_topic,
    reported_ramping,
)
from psr_ros.core.bag.types import (
    RIG_SAMPLE,
    encode_rig_samples,
    find_msg_dir,
    psr_typestore,
    rig_sample,
    rig_sample_cdr,
)

T0 = 1_700_000_000_000_000_000  # ns


def make_msgs(n: int, seed: int = 0, frame_ids: tuple[str, ...] = ('rig',)) -> list[object]:
    """RigSample messages with random values, 1 ms apart."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 7))
    status = rng.integers(0, 256, n)
    out = []
    for i in range(n):
        t = T0 + i * 1_000_000 + int(rng.integers(0, 1000))
        floats = dict(zip(VALUE_COLUMNS[1:-1], v[i]))
        # The rig clock: exact 1 ms spacing from 0; the header: ROS time with arrival jitter.
        out.append(rig_sample(t, frame_ids[i % len(frame_ids)], rig_stamp_ns=i * 1_000_000,
                              seq=i, status=status[i], **floats))
    return out


def write_bag(
    path: Path,
    msgs: list[object],
    storage: str = 'mcap',
    topic: str = DEFAULT_TOPIC,
    other_topic: bool = False,
    payloads: list[bytes] | None = None,
    compression: CompressionMode | None = None,
    typestore: Typestore | None = None,
) -> list[int]:
    """Write ``msgs`` (or raw ``payloads``) to a bag; return their log times."""
    ts = typestore or psr_typestore()
    times = [T0 + 500_000 + i * 1_000_000 for i in range(len(msgs))]
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    w = Writer(path, version=9, storage_plugin=plugin)
    if compression is not None:
        w.set_compression(compression, CompressionFormat.ZSTD)
    with w:
        conn = w.add_connection(topic, RIG_SAMPLE, typestore=ts)
        other = (
            w.add_connection('/chatter', 'std_msgs/msg/String', typestore=ts)
            if other_topic
            else None
        )
        string = ts.types['std_msgs/msg/String']
        for i, (msg, t) in enumerate(zip(msgs, times)):
            data = payloads[i] if payloads is not None else ts.serialize_cdr(msg, RIG_SAMPLE)
            w.write(conn, t, data)
            if other is not None and i % 3 == 0:
                w.write(
                    other,
                    t + 1,
                    ts.serialize_cdr(string(data='x' * (i % 7)), 'std_msgs/msg/String'),
                )
    return times


def assert_same(cols: object, msgs: list[object], times: list[int]) -> None:
    assert len(cols) == len(msgs)
    rig = [getattr(m, 'rig_stamp', m.header.stamp) for m in msgs]
    stamp_ns = np.array([s.sec * 10**9 + s.nanosec for s in rig])
    np.testing.assert_array_equal(cols.stamp_ns, stamp_ns)
    stamp = np.array([s.sec + s.nanosec * 1e-9 for s in rig])
    np.testing.assert_array_equal(cols.stamp, stamp)
    header_ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs])
    np.testing.assert_array_equal(cols.header_stamp_ns, header_ns)
    assert cols.rig_stamped == all(hasattr(m, 'rig_stamp') for m in msgs)
    np.testing.assert_array_equal(cols.log_time, np.array(times, dtype=np.int64))
    for c in VALUE_COLUMNS:
        np.testing.assert_array_equal(getattr(cols, c), np.array([getattr(m, c) for m in msgs]))
    assert cols.seq.dtype == np.uint32 and cols.status.dtype == np.uint16
    assert cols.theta.dtype == np.float64


def test_typestore_from_msg_files() -> None:
    ts = psr_typestore()
    assert ts is psr_typestore()
    assert (find_msg_dir() / 'RigSample.msg').is_file()
    for name in ('RigSample', 'ModelEstimate', 'TailplaneCommand', 'SweepStatus'):
        assert f'psr_interfaces/msg/{name}' in ts.types


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_fast_path(tmp_path: Path, storage: str) -> None:
    msgs = make_msgs(3000)
    times = write_bag(tmp_path / 'bag', msgs, storage, other_topic=True)
    cols = read_columns(tmp_path / 'bag')
    assert_same(cols, msgs, times)
    assert cols.method == 'fixed-layout' and cols.n_fixed == 3000 and cols.n_generic == 0
    assert cols.storage == storage and cols.topic == DEFAULT_TOPIC and not cols.truncated
    generic = read_columns(tmp_path / 'bag', method='generic')
    assert generic.method == 'generic'
    assert_same(generic, msgs, times)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_recording_of_the_live_graph_takes_the_fast_path(tmp_path: Path, storage: str) -> None:
    # What the recorder node writes: rclpy's payloads, padded to a multiple of 4 bytes, with
    # other topics' messages between the samples.
    ts = psr_typestore()
    msgs = make_msgs(3000, frame_ids=('psr_rig',))
    payloads = [bytes(ts.serialize_cdr(m, RIG_SAMPLE)) + b'\0\0' for m in msgs]
    assert {len(p) for p in payloads} == {96}
    times = write_bag(tmp_path / 'bag', msgs, storage, other_topic=True, payloads=payloads)
    cols = read_columns(tmp_path / 'bag')
    assert_same(cols, msgs, times)
    assert cols.method == 'fixed-layout' and cols.n_fixed == 3000


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_mixed_frame_id_lengths(tmp_path: Path, storage: str) -> None:
    # '', 'a', 'ab' pad to the same payload size; 'base_link_long' does not.
    msgs = make_msgs(500, frame_ids=('', 'a', 'ab', 'abc', 'base_link_long'))
    times = write_bag(tmp_path / 'bag', msgs, storage)
    cols = read_columns(tmp_path / 'bag')
    assert_same(cols, msgs, times)
    assert cols.n_fixed == 500


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_payloads_off_the_fixed_layout_fall_back(tmp_path: Path, storage: str) -> None:
    ts = psr_typestore()
    msgs = make_msgs(200)
    payloads = [bytes(ts.serialize_cdr(m, RIG_SAMPLE)) for m in msgs]
    # Big-endian CDR for some messages: same values, another byte layout.
    for i in range(0, 200, 7):
        payloads[i] = bytes(ts.serialize_cdr(msgs[i], RIG_SAMPLE, little_endian=False))
    # rclpy pads each message to a multiple of 4 bytes (94 -> 96): still the fixed layout.
    for i in range(3, 200, 11):
        payloads[i] = payloads[i] + b'\0\0'
    times = write_bag(tmp_path / 'bag', msgs, storage, payloads=payloads)
    cols = read_columns(tmp_path / 'bag')
    assert_same(cols, msgs, times)
    assert cols.method == 'fixed-layout+generic'
    assert cols.n_generic == len(range(0, 200, 7))


def test_truncated_mcap_reads_complete_chunks(tmp_path: Path) -> None:
    msgs = make_msgs(30_000)  # ~3.5 MB: several 1 MiB chunks
    times = write_bag(tmp_path / 'bag', msgs, 'mcap')
    src = tmp_path / 'bag' / 'bag.mcap'
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    data = src.read_bytes()
    (crashed / 'crashed_0.mcap').write_bytes(data[: int(len(data) * 0.6)])
    cols = read_columns(crashed)
    assert cols.truncated
    assert any('metadata.yaml' in w for w in cols.warnings)
    assert any('ends mid-record' in w for w in cols.warnings)
    assert 0 < len(cols) < len(msgs)
    n = len(cols)
    assert_same(cols, msgs[:n], times[:n])


def test_empty_mcap_from_a_crash_before_the_first_chunk(tmp_path: Path) -> None:
    (tmp_path / 'crashed').mkdir()
    (tmp_path / 'crashed' / 'crashed_0.mcap').write_bytes(b'')
    with pytest.raises(TopicError, match='no complete chunk'):
        read_columns(tmp_path / 'crashed')


def test_sqlite_without_metadata_and_single_files(tmp_path: Path) -> None:
    msgs = make_msgs(100)
    times = write_bag(tmp_path / 'bag', msgs, 'sqlite3')
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    cols = read_columns(tmp_path / 'bag')
    assert_same(cols, msgs, times)
    assert cols.warnings
    assert_same(read_columns(tmp_path / 'bag' / 'bag.db3'), msgs, times)


def test_sqlite_uncommitted_journal_is_rolled_back(tmp_path: Path) -> None:
    msgs = make_msgs(50)
    times = write_bag(tmp_path / 'bag', msgs, 'sqlite3')
    db = tmp_path / 'bag' / 'bag.db3'
    # Simulate a writer killed mid-transaction: copy the db and its hot journal.
    con = sqlite3.connect(db)
    con.execute('BEGIN')
    con.execute('DELETE FROM messages WHERE id > 10')
    con.execute('UPDATE messages SET data = zeroblob(3)')
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    shutil.copy(db, crashed / 'crashed_0.db3')
    shutil.copy(db.with_name('bag.db3-journal'), crashed / 'crashed_0.db3-journal')
    con.rollback()
    con.close()
    cols = read_columns(crashed)
    assert_same(cols, msgs, times)


def test_compressed_bag_goes_through_anyreader(tmp_path: Path) -> None:
    msgs = make_msgs(100)
    times = write_bag(tmp_path / 'bag', msgs, 'mcap', compression=CompressionMode.MESSAGE)
    cols = read_columns(tmp_path / 'bag')
    assert cols.method == 'anyreader'
    assert_same(cols, msgs, times)


OLD_RIG_SAMPLE = """std_msgs/Header header
uint32 seq
float64 theta
float64 q
float64 gamma
float64 gamma_dot
float64 delta_e
float64 delta_e_cmd
float64 airspeed
uint16 status
"""


@pytest.mark.parametrize('route', ['fixed', 'generic', 'anyreader'])
def test_a_recording_without_rig_stamp_uses_its_header_stamps(tmp_path: Path, route: str) -> None:
    # RigSample before it carried rig_stamp: the header stamp held the rig time.
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(OLD_RIG_SAMPLE, RIG_SAMPLE))
    types = store.types
    msgs = [types[RIG_SAMPLE](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=i // 1000, nanosec=i % 1000 * 10**6),
            frame_id='rig'),
        seq=i, theta=0.001 * i, q=0.0, gamma=0.0, gamma_dot=0.0, delta_e=0.01, delta_e_cmd=0.01,
        airspeed=12.0, status=1) for i in range(500)]
    compression = CompressionMode.MESSAGE if route == 'anyreader' else None
    times = write_bag(tmp_path / 'bag', msgs, typestore=store, compression=compression)
    cols = read_columns(tmp_path / 'bag', method='generic' if route == 'generic' else 'auto')
    assert cols.method == {'fixed': 'fixed-layout', 'generic': 'generic',
                           'anyreader': 'anyreader'}[route]
    assert not cols.rig_stamped
    assert_same(cols, msgs, times)


def test_zstd_chunks(tmp_path: Path) -> None:
    msgs = make_msgs(2000)
    times = write_bag(tmp_path / 'bag', msgs, 'mcap', compression=CompressionMode.STORAGE)
    cols = read_columns(tmp_path / 'bag')
    assert cols.method == 'fixed-layout'
    assert_same(cols, msgs, times)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_topic_errors_name_the_topics(tmp_path: Path, storage: str) -> None:
    write_bag(tmp_path / 'bag', make_msgs(10), storage, topic='/other/sample', other_topic=True)
    assert len(read_columns(tmp_path / 'bag')) == 10  # the only RigSample topic
    with pytest.raises(TopicError, match=r"'/nope' is not in .*/other/sample \[psr_interfaces"):
        read_columns(tmp_path / 'bag', '/nope')
    with pytest.raises(TopicError, match='is std_msgs/msg/String, not psr_interfaces'):
        read_columns(tmp_path / 'bag', '/chatter')
    write_bag(tmp_path / 'empty', [], storage)
    with pytest.raises(TopicError, match='has no messages'):
        read_columns(tmp_path / 'empty')


def test_several_rig_topics_is_ambiguous(tmp_path: Path) -> None:
    ts = psr_typestore()
    msg = make_msgs(1)[0]
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic in ('/a', '/b'):
            c = w.add_connection(topic, RIG_SAMPLE, typestore=ts)
            w.write(c, T0, ts.serialize_cdr(msg, RIG_SAMPLE))
    with pytest.raises(TopicError, match=r'several .* \(/a, /b\): pass topic='):
        read_columns(tmp_path / 'bag')
    assert read_columns(tmp_path / 'bag', '/b').topic == '/b'


def test_corrupted_files(tmp_path: Path) -> None:
    with pytest.raises(BagFormatError, match='does not exist'):
        read_columns(tmp_path / 'missing')
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk_0.db3').write_bytes(b'not a database' * 100)
    with pytest.raises(BagFormatError, match='not a readable rosbag2 sqlite3 file'):
        read_columns(junk)
    (tmp_path / 'junk.mcap').write_bytes(b'garbage!' * 100)
    with pytest.raises(BagFormatError, match='not an MCAP file'):
        read_columns(tmp_path / 'junk.mcap')
    (tmp_path / 'nothing').mkdir()
    with pytest.raises(BagFormatError, match=r'no \.mcap or \.db3'):
        read_columns(tmp_path / 'nothing')
    # A flipped byte inside a chunk's record structure.
    msgs = make_msgs(200)
    write_bag(tmp_path / 'bag', msgs, 'mcap')
    path = tmp_path / 'bag' / 'bag.mcap'
    src_bytes = path.read_bytes()
    data = bytearray(src_bytes)
    payload = bytes(psr_typestore().serialize_cdr(msgs[5], RIG_SAMPLE))
    record_length = data.find(payload) - 22 - 8  # the message record's u64 length field
    data[record_length : record_length + 8] = b'\xff' * 8
    path.write_bytes(bytes(data))
    with pytest.raises(BagFormatError, match='overruns its chunk'):
        read_columns(tmp_path / 'bag')
    # A top-level record length that runs past the end of a properly closed file.
    data = bytearray(src_bytes)
    data[8 + 1 : 8 + 9] = (10**9).to_bytes(8, 'little')  # the header record after the magic
    path.write_bytes(bytes(data))
    with pytest.raises(BagFormatError, match='ends properly: the file is corrupted'):
        read_columns(tmp_path / 'bag')


def test_rig_sample_encoders_agree() -> None:
    ts = psr_typestore()
    stamps = T0 + np.array([0, 1_000_001, 2_500_000_123], dtype=np.int64)
    values = {name: np.arange(3) + 0.5 for name in VALUE_COLUMNS[1:-1]}
    values.update(seq=np.array([3, 4, 5]), status=np.array([1, 2, 65535]))
    rows = encode_rig_samples(stamps, values)
    for i, stamp in enumerate(stamps.tolist()):
        one = rig_sample_cdr(stamp, **{name: v[i] for name, v in values.items()})
        assert bytes(rows[i]) == one
        msg = ts.deserialize_cdr(one, RIG_SAMPLE)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
        assert msg.header.frame_id == 'rig' and msg.status == values['status'][i]
        assert msg.delta_e_cmd == values['delta_e_cmd'][i]
    with pytest.raises(TypeError, match='alpha'):
        rig_sample(alpha=1.0)


def test_sweep_states_of_the_sweep_manager(tmp_path: Path) -> None:
    write_bag(tmp_path / 'plain', make_msgs(50))
    assert read_sweep_states(tmp_path / 'plain') is None
    assert reported_ramping(tmp_path / 'plain') is None
    assert read_sweep_states(tmp_path / 'missing') is None
    columns = read_columns(tmp_path / 'plain')
    states = ('settling', 'ramping', 'ramping', 'holding', 'done')
    write_bag_with_sweep_status(columns, tmp_path / 'sweep', states)
    assert read_sweep_states(tmp_path / 'sweep') == states
    assert reported_ramping(tmp_path / 'sweep') is True
    write_bag_with_sweep_status(columns, tmp_path / 'dwell', ('settling', 'dwelling', 'done'))
    assert reported_ramping(tmp_path / 'dwell') is False
    # The samples are still read as before.
    assert len(read_columns(tmp_path / 'sweep')) == 50


def test_read_topic_gives_one_topics_messages_and_names_the_others(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    write_bag(bag, make_msgs(20), other_topic=True)
    assert [m.seq for m in read_topic(bag, DEFAULT_TOPIC, 'unused')] == list(range(20))
    with pytest.raises(TopicError, match=r'no /psr/x topic; topics: /chatter, /psr/rig/sample\. '
                                         'Fix: record it'):
        read_topic(bag, '/psr/x', 'record it')
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'a.mcap').write_bytes(b'not a bag')
    with pytest.raises(BagFormatError, match='not a readable bag'):
        read_topic(tmp_path / 'junk', DEFAULT_TOPIC, 'unused')
