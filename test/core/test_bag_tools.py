"""Tests of bag_info, recover_bag and export_bag, with recorders killed by SIGKILL."""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from psr_ros.core.bag.columns import read_columns
from psr_ros.core.bag.export import RIG_SAMPLE_UNITS, export_bag
from psr_ros.core.bag.info import bag_info, format_info
from psr_ros.core.bag.recover import recover_bag
from psr_ros.core.bag.storage import BagError, find_bags
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore, rig_sample_cdr
from psr_ros.core.bag.writer import BagRecorder
from psr_ros.errors import InputError

REPO = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000
RIG = '/psr/rig/sample'
CMD = '/psr/tailplane/command'
ARRAY = '/psr/array'
COMMAND = 'psr_interfaces/msg/TailplaneCommand'
FLOATS = 'std_msgs/msg/Float64MultiArray'
MAX_LOSS = 1000  # messages: 1 s at 1 kHz

# The recorder under test, in a child process: 1 kHz-stamped RigSamples (seq = index), paced at
# `rate` messages per wall second, printing how many it has written every 100 messages.
CHILD = textwrap.dedent("""
    import struct, sys, time
    from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore
    from psr_ros.core.bag.writer import BagRecorder

    path, storage, rate, every_n, every_s = sys.argv[1:6]
    ts = psr_typestore()
    typ = ts.types
    msg = typ[RIG_SAMPLE](
        header=typ['std_msgs/msg/Header'](
            stamp=typ['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id='rig'),
        rig_stamp=typ['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
        seq=0x5A5A5A5A, theta=0.1, q=0.2, gamma=0.0, gamma_dot=0.0, delta_e=0.01,
        delta_e_cmd=0.02, airspeed=12.0, status=1)
    tmpl = bytearray(ts.serialize_cdr(msg, RIG_SAMPLE))
    seq_at = tmpl.find(struct.pack('<I', 0x5A5A5A5A))
    t0 = 1_700_000_000_000_000_000
    rec = BagRecorder(path, storage=storage, checkpoint_messages=int(every_n) or None,
                      checkpoint_seconds=float(every_s) or None)
    rec.open()
    h = rec.add_topic('/psr/rig/sample', RIG_SAMPLE, qos={'reliability': 'best_effort'})
    start = time.monotonic()
    i = 0
    while True:
        t = t0 + i * 1_000_000
        struct.pack_into('<iI', tmpl, 4, t // 10**9, t % 10**9)
        struct.pack_into('<I', tmpl, seq_at, i)
        rec.write(h, t, bytes(tmpl))
        i += 1
        if i % 100 == 0:
            print(i, flush=True)
            ahead = i / float(rate) - (time.monotonic() - start)
            if ahead > 0:
                time.sleep(ahead)
""")


@dataclass
class Crash:
    bag: Path
    storage: str
    written: int  # last count the child printed before it was killed (a lower bound)


def _spawn(bag: Path, storage: str, rate: int, every_n: int, every_s: float) -> subprocess.Popen:
    env = {**os.environ, 'PYTHONPATH': f'{REPO}{os.pathsep}{os.environ.get("PYTHONPATH", "")}'}
    return subprocess.Popen(
        [sys.executable, '-c', CHILD, str(bag), storage, str(rate), str(every_n), str(every_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )


# Fast: 20x real time, checkpoints by count only. Real time: 1 kHz, by wall time only (0.5 s).
CASES = {
    'mcap-fast': ('mcap', 20_000, 1000, 0.0),
    'sqlite3-fast': ('sqlite3', 20_000, 1000, 0.0),
    'mcap-realtime': ('mcap', 1000, 0, 0.5),
}


@pytest.fixture(scope='module')
def crashes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Crash]:
    """Run every case's recorder at once; SIGKILL each at a random moment 3-3.6 s after it
    wrote its first 100 messages (so interpreter start-up does not count)."""
    root = tmp_path_factory.mktemp('crash')
    rng = random.Random()
    procs = {name: _spawn(root / name, *case) for name, case in CASES.items()}
    deadlines = {}
    for name, proc in procs.items():
        assert proc.stdout is not None
        first = proc.stdout.readline()  # blocks until this recorder is writing
        assert first.strip(), f'{name} recorder did not start:\n{proc.communicate()[1]}'
        deadlines[name] = time.monotonic() + rng.uniform(3.0, 3.6)
    out = {}
    for name in sorted(deadlines, key=deadlines.get):
        proc = procs[name]
        wait = deadlines[name] - time.monotonic()
        time.sleep(max(0.0, wait))
        alive = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=10)
        assert alive, f'{name} recorder died by itself:\n{stderr}'
        lines = stdout.split()
        written = int(lines[-1]) if lines else 100
        out[name] = Crash(root / name, CASES[name][0], written)
    return out


@pytest.mark.parametrize('case', list(CASES))
def test_killed_recorder_is_recovered(crashes: dict[str, Crash], case: str) -> None:
    crash = crashes[case]
    assert crash.written >= 2500, f'{case}: only {crash.written} messages before the kill'
    bag = crash.bag
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(FileNotFoundError):
        Reader(bag)

    before = bag_info(bag)
    assert before.needs_recovery and not before.metadata_present
    assert before.storage == crash.storage
    (topic,) = before.topics
    assert topic.seq is not None and topic.seq.gaps == 0 and topic.seq.backwards == 0
    assert topic.count >= crash.written - MAX_LOSS, (case, topic.count, crash.written)

    result = recover_bag(bag)
    assert result.recovered
    n = result.messages[RIG]
    assert n == topic.count
    assert n >= crash.written - MAX_LOSS, f'{case}: recovered {n} of >= {crash.written}'
    assert result.last_message_ns == T0 + (n - 1) * 1_000_000
    print(f'{case}: wrote >= {crash.written}, recovered {n}')  # shown with pytest -s
    if crash.storage == 'mcap':
        (damaged,) = result.damaged
        assert damaged.name.endswith('.mcap.damaged') and damaged.is_file()
        # The rebuilt file is a complete, indexed MCAP: the seeking reader's summary works.
        with result.rewritten[0].open('rb') as f:
            summary = make_reader(f).get_summary()
            assert summary is not None and summary.statistics.message_count == n

    with Reader(bag) as reader:
        assert reader.message_count == n
        (conn,) = reader.connections
        assert conn.ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'
    with AnyReader([bag]) as reader:  # decodes from the embedded definition alone
        last = None
        for conn, _, raw in reader.messages():
            last = reader.deserialize(raw, conn.msgtype)
        assert last is not None and last.seq == n - 1
    cols = read_columns(bag)
    np.testing.assert_array_equal(cols.seq, np.arange(n))
    np.testing.assert_array_equal(cols.header_stamp_ns,
                                  T0 + np.arange(n, dtype=np.int64) * 1_000_000)

    after = bag_info(bag)
    assert not after.needs_recovery and after.metadata_present and not after.truncated
    assert after.topics[0].count == n
    again = recover_bag(bag)
    assert not again.recovered and 'nothing to do' in again.message
    assert again.messages == {RIG: n}


def _record(path: Path, storage: str = 'mcap', n: int = 300, skip: tuple[int, ...] = ()) -> None:
    ts = psr_typestore()
    typ = ts.types
    with BagRecorder(path, storage=storage) as rec:  # type: ignore[arg-type]
        rig = rec.add_topic(RIG, RIG_SAMPLE)
        cmd = rec.add_topic(CMD, COMMAND)
        arr = rec.add_topic(ARRAY, FLOATS)
        rec.add_topic('/empty', 'std_msgs/msg/String')
        for i in range(n):
            t = T0 + i * 1_000_000
            stamp = typ['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9)
            header = typ['std_msgs/msg/Header'](stamp=stamp, frame_id='rig')
            if i not in skip:
                sample = typ[RIG_SAMPLE](
                    header=header,
                    rig_stamp=typ['builtin_interfaces/msg/Time'](sec=i // 1000,
                                                                 nanosec=i % 1000 * 1_000_000),
                    seq=i,
                    theta=0.1 + i / 3,
                    q=-i / 7,
                    gamma=0.0,
                    gamma_dot=1e-300,
                    delta_e=0.05,
                    delta_e_cmd=0.06,
                    airspeed=15.0,
                    status=i % 4,
                )
                rec.write(rig, t, ts.serialize_cdr(sample, RIG_SAMPLE))
            if i % 50 == 0:
                command = typ[COMMAND](header=header, delta_e=i / 1000, source=f'a,"{i}"')
                rec.write(cmd, t + 1, ts.serialize_cdr(command, COMMAND))
                layout = typ['std_msgs/msg/MultiArrayLayout'](
                    dim=[typ['std_msgs/msg/MultiArrayDimension'](label='x', size=2, stride=2)],
                    data_offset=i,
                )
                array = typ[FLOATS](layout=layout, data=np.array([i, 0.5]))
                rec.write(arr, t + 2, ts.serialize_cdr(array, FLOATS))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_info_of_a_healthy_bag(tmp_path: Path, storage: str) -> None:
    _record(tmp_path / 'bag', storage, skip=(10, 11, 12, 200))
    info = bag_info(tmp_path / 'bag')
    assert not info.needs_recovery and info.metadata_present and info.storage == storage
    topics = {t.name: t for t in info.topics}
    assert list(topics) == sorted([RIG, CMD, ARRAY, '/empty'])
    rig = topics[RIG]
    assert rig.count == 296 and rig.msgtype == RIG_SAMPLE and rig.definition_embedded
    assert rig.first_ns == T0 and rig.span_s == pytest.approx(0.299)
    assert rig.rate_hz == pytest.approx(295 / 0.299)
    assert rig.seq is not None
    assert (rig.seq.gaps, rig.seq.missing, rig.seq.largest) == (2, 4, 3)
    assert rig.seq.first[0] == (9, 13, pytest.approx((T0 + 13_000_000) * 1e-9))
    assert topics[CMD].count == 6 and topics[CMD].seq is None
    assert topics['/empty'].count == 0 and topics['/empty'].rate_hz is None
    assert info.message_count == 296 + 12 and info.duration_s == pytest.approx(0.299)
    assert info.size_bytes == sum(f.stat().st_size for f in info.files) > 0
    json.dumps(info.to_dict())
    text = format_info(info)
    assert RIG in text and '2 gap(s), 4 frame(s) missing' in text


def test_export_csv_and_npz(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _record(bag, 'sqlite3')
    out = tmp_path / 'out'
    result = export_bag(bag, out)
    assert {t.topic for t in result.topics} == {RIG, CMD, ARRAY}  # '/empty' has no messages
    assert sorted(p.name for p in out.iterdir()) == sorted(
        f'{n}.{e}'
        for n in ('psr.rig.sample', 'psr.tailplane.command', 'psr.array')
        for e in ('csv', 'npz')
    )

    with (out / 'psr.rig.sample.csv').open(newline='') as f:
        rows = list(csv.reader(f))
    assert rows[0] == [f'{n} [{u}]' for n, u in RIG_SAMPLE_UNITS.items()]
    assert len(rows) == 301
    assert rows[1][:4] == ['1700000000.000000000', '1700000000.000000000', '0.000000000', '0']
    assert rows[8][0] == '1700000000.007000000' and rows[8][2] == '0.007000000'
    theta = np.array([float(r[4]) for r in rows[1:]])
    np.testing.assert_array_equal(theta, 0.1 + np.arange(300) / 3)  # exact round trip
    assert float(rows[1][7]) == 1e-300
    npz = np.load(out / 'psr.rig.sample.npz')
    np.testing.assert_array_equal(npz['theta'], theta)
    np.testing.assert_array_equal(npz['log_time_ns'], T0 + np.arange(300) * 1_000_000)
    np.testing.assert_array_equal(npz['rig_stamp_ns'], np.arange(300) * 1_000_000)
    assert npz['seq'].dtype == np.uint32 and npz['status'].dtype == np.uint16
    assert list(npz['_columns']) == list(RIG_SAMPLE_UNITS)
    assert dict(zip(npz['_columns'], npz['_units']))['q'] == 'rad/s'

    with (out / 'psr.tailplane.command.csv').open(newline='') as f:
        rows = list(csv.reader(f))
    assert rows[0] == [
        'log_time [s]',
        'header.stamp.sec',
        'header.stamp.nanosec',
        'header.frame_id',
        'delta_e',
        'source',
    ]
    assert rows[2] == ['1700000000.050000001', '1700000000', '50000000', 'rig', '0.05', 'a,"50"']
    cmd = np.load(out / 'psr.tailplane.command.npz')
    assert cmd['source'][2] == 'a,"100"' and cmd['delta_e'][2] == 0.1
    assert cmd['header.stamp.nanosec'].dtype.kind == 'i'

    arr = next(t for t in result.topics if t.topic == ARRAY)
    assert arr.skipped == ['layout.dim'] and 'layout.dim' not in arr.columns
    a = np.load(out / 'psr.array.npz')
    assert list(a['data'][:2]) == ['0.0;0.5', '50.0;0.5']
    assert a['layout.data_offset'][1] == 50


def test_export_choices_and_refusals(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    _record(bag, 'mcap', n=20)
    result = export_bag(bag, tmp_path / 'out', topics=[RIG], formats=['npz'])
    assert [p.name for p in result.topics[0].files] == ['psr.rig.sample.npz']
    with pytest.raises(InputError, match='psr.rig.sample.npz exists already'):
        export_bag(bag, tmp_path / 'out', topics=[RIG], formats=['npz'])
    export_bag(bag, tmp_path / 'out', topics=[RIG], formats=['npz'], overwrite=True)
    with pytest.raises(InputError, match=r'topic\(s\) /nope not in'):
        export_bag(bag, tmp_path / 'o2', topics=['/nope'])
    with pytest.raises(InputError, match='format'):
        export_bag(bag, tmp_path / 'o2', formats=['xlsx'])


def _crashed_copy(tmp_path: Path, storage: str) -> Path:
    """A bag as a crash leaves it: files copied while the recorder is still open."""
    live = tmp_path / 'live'
    rec = BagRecorder(live, storage=storage, checkpoint_messages=100, checkpoint_seconds=None)
    rec.open()
    h = rec.add_topic(RIG, RIG_SAMPLE)
    c = rec.add_topic(CMD, COMMAND)
    ts = psr_typestore()
    cmd = ts.serialize_cdr(
        ts.types[COMMAND](
            header=ts.types['std_msgs/msg/Header'](
                stamp=ts.types['builtin_interfaces/msg/Time'](sec=1, nanosec=2), frame_id=''
            ),
            delta_e=0.1,
            source='x',
        ),
        COMMAND,
    )
    payload = read_payload()
    for i in range(245):  # 490 messages: the last checkpoint is after the 400th
        rec.write(h, T0 + i * 1_000_000, payload)
        rec.write(c, T0 + i * 1_000_000 + 1, cmd)
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    for f in live.iterdir():
        (crashed / f.name).write_bytes(f.read_bytes())
    rec.abort()
    return crashed


def read_payload() -> bytes:
    return rig_sample_cdr(5_000_000_006, seq=1, theta=0.1, q=0.2, delta_e=0.01,
                          delta_e_cmd=0.02, airspeed=12.0, status=1)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_crashed_bag_info_export_recover(tmp_path: Path, storage: str) -> None:
    bag = _crashed_copy(tmp_path, storage)
    info = bag_info(bag, seq_gaps=False)
    assert info.needs_recovery and info.message_count == 400
    # sqlite3 only has a hot journal to roll back once its cache spilled into the file.
    assert bool(info.truncated) == (storage == 'mcap')
    # RigSample topics export without metadata; others need the bag recovered first.
    export_bag(bag, tmp_path / 'out', topics=[RIG], formats=['csv'])
    with pytest.raises(InputError, match=r'must be recovered.*psr bag recover'):
        export_bag(bag, tmp_path / 'out2', topics=[CMD])
    result = recover_bag(bag)
    assert result.messages == {CMD: 200, RIG: 200}
    if storage == 'sqlite3':
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
        assert meta['rosbag2_bagfile_information']['relative_file_paths'] == ['live.db3']
    export_bag(bag, tmp_path / 'out2', topics=[CMD])


def test_recover_humble_and_interrupted(tmp_path: Path) -> None:
    bag = _crashed_copy(tmp_path, 'mcap')
    # A recovery interrupted after moving the original away: the next one starts over.
    (bag / 'live.mcap').rename(bag / 'live.mcap.damaged')
    (bag / 'live.mcap.recovering').write_bytes(b'partial')
    assert find_bags(bag) == [bag]
    result = recover_bag(bag, humble_compatible=True)
    assert result.total_messages == 400
    assert sorted(p.name for p in bag.iterdir()) == [
        'live.mcap',
        'live.mcap.damaged',
        'metadata.yaml',
    ]
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 8
    with Reader(bag) as reader:
        assert reader.message_count == 400


def test_missing_and_non_bags(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=f'bag {tmp_path / "nope"} does not exist'):
        bag_info(tmp_path / 'nope')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(InputError, match='holds no .mcap or .db3'):
        bag_info(tmp_path / 'empty')
    (tmp_path / 'junk.db3').write_bytes(b'not a database at all' * 100)
    with pytest.raises(InputError, match='junk.db3 is not a readable rosbag2 sqlite3 file'):
        bag_info(tmp_path / 'junk.db3')
    (tmp_path / 'junk.mcap').write_bytes(b'NOTMCAP!' * 10)
    with pytest.raises(InputError, match='junk.mcap is not a readable MCAP'):
        bag_info(tmp_path / 'junk.mcap')


def test_split_folder(tmp_path: Path) -> None:
    with BagRecorder(tmp_path / 'run', split_seconds=0.1) as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        for i in range(250):
            rec.write(h, T0 + i * 1_000_000, read_payload())
    bags = find_bags(tmp_path / 'run')
    assert [b.name for b in bags] == ['run_000', 'run_001', 'run_002']
    with pytest.raises(InputError, match='folder of 3 bags'):
        bag_info(tmp_path / 'run')
    assert [bag_info(b).message_count for b in bags] == [100, 100, 50]


# --- integrity: CRCs and metadata counts --------------------------------------------------------


def _recorded(bag: Path, n: int = 1000, storage: str = 'mcap') -> Path:
    """n RigSamples (theta = 0.002 * seq rad), a checkpoint (one MCAP chunk) every 100."""
    with BagRecorder(bag, storage=storage, checkpoint_messages=100,  # type: ignore[arg-type]
                     checkpoint_seconds=None) as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        for i in range(n):
            t = T0 + i * 1_000_000
            rec.write(h, t, rig_sample_cdr(t, seq=i, theta=0.002 * i, airspeed=12.0))
    return bag


def _chunk_offsets(path: Path) -> list[int]:
    data = path.read_bytes()
    out, o = [], 8
    while o + 9 <= len(data) and data[o] != 0x02:  # up to the Footer
        if data[o] == 0x06:
            out.append(o)
        o += 9 + int.from_bytes(data[o + 1 : o + 9], 'little')
    return out


def flip_theta_bit(path: Path, seq: int) -> int:
    """Flip the top exponent bit of message ``seq``'s theta (as a bad disk sector might);
    return the byte offset of the chunk that holds it."""
    import struct

    data = bytearray(path.read_bytes())
    value = struct.pack('<d', 0.002 * seq)
    at = data.find(value)
    assert at > 0 and data.find(value, at + 1) < 0
    data[at + 7] ^= 0x40
    assert 1e307 < struct.unpack_from('<d', data, at)[0] < 1e309  # what a reader would see

    path.write_bytes(bytes(data))
    return max(o for o in _chunk_offsets(path) if o < at)


# Chunk 0 also holds the only in-data definition of the topic (the summary repeats it).
@pytest.mark.parametrize('seq', [315, 75])
def test_flipped_bit_in_a_chunk_is_reported_and_recover_drops_that_chunk(
    tmp_path: Path, seq: int
) -> None:
    bag = _recorded(tmp_path / 'bag')
    mcap = bag / 'bag.mcap'
    offsets = _chunk_offsets(mcap)
    assert len(offsets) == 10
    offset = flip_theta_bit(mcap, seq)
    k = seq // 100
    assert offset == offsets[k]

    info = bag_info(bag)
    (damage,) = info.damage
    assert (damage.file, damage.what, damage.chunk, damage.offset) == (mcap, 'chunk', k, offset)
    assert damage.problem.startswith('CRC mismatch (stored 0x')
    assert damage.lost == {RIG: 100}
    assert f'{mcap}: chunk {k} at byte {offset}: CRC mismatch' in damage.describe()
    assert info.has_damage and info.needs_recovery and info.message_count == 900
    assert info.metadata_mismatch == [
        f'{bag / "metadata.yaml"} claims 1000 messages; the storage holds 900',
        f'{bag / "metadata.yaml"} claims 1000 messages of {RIG}; the storage holds 900',
    ]
    assert f'Damage:       {damage.describe()}' in format_info(info)
    with pytest.raises(BagError, match=rf'chunk {k} at byte {offset} fails its CRC.*recov'):
        read_columns(bag)
    with pytest.raises(InputError, match='damaged.*psr bag recover'):
        export_bag(bag, tmp_path / 'out')

    result = recover_bag(bag)
    assert result.recovered and result.messages == {RIG: 900} and result.lost == {RIG: 100}
    assert [d.offset for d in result.dropped] == [offset]
    assert 'dropped 1 damaged chunk(s) holding 100 message(s) (/psr/rig/sample: 100)' in (
        result.message
    )
    assert (bag / 'bag.mcap.damaged').is_file() and (bag / 'metadata.yaml.damaged').is_file()
    cols = read_columns(bag)
    expected = np.r_[0 : k * 100, (k + 1) * 100 : 1000]
    np.testing.assert_array_equal(cols.seq, expected)
    np.testing.assert_allclose(cols.theta, 0.002 * expected)
    assert np.abs(cols.theta).max() < 10.0
    with Reader(bag) as reader:
        assert reader.message_count == 900
    with mcap.open('rb') as f:  # the rebuilt file carries CRCs again, and they hold
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == 900
    again = bag_info(bag)
    assert not again.has_damage and not again.needs_recovery and again.message_count == 900
    assert recover_bag(bag).recovered is False


def test_damage_outside_chunk_contents_is_reported_and_rebuilt(tmp_path: Path) -> None:
    bag = _recorded(tmp_path / 'bag', 300)
    mcap = bag / 'bag.mcap'
    data = bytearray(mcap.read_bytes())
    # The message_start_time of chunk 1: in the data section, outside what its CRC covers.
    data[_chunk_offsets(mcap)[1] + 9] ^= 0x01
    mcap.write_bytes(bytes(data))
    info = bag_info(bag)
    (damage,) = info.damage
    assert damage.what == 'data section' and 'data section CRC mismatch' in damage.problem
    assert info.message_count == 300 and not info.metadata_mismatch
    result = recover_bag(bag)
    assert result.messages == {RIG: 300} and not result.dropped and result.rewritten == [mcap]
    assert not bag_info(bag).damage


def test_sqlite3_metadata_claiming_more_than_stored_is_rewritten(tmp_path: Path) -> None:
    import sqlite3

    bag = _recorded(tmp_path / 'bag', 3000, 'sqlite3')
    # What a full disk left: metadata.yaml written with the writer's counts, rows missing.
    con = sqlite3.connect(bag / 'bag.db3')
    con.execute('DELETE FROM messages WHERE id > 2000')
    con.commit()
    con.close()
    meta = bag / 'metadata.yaml'
    info = bag_info(bag)
    assert info.message_count == 2000 and info.has_damage and info.needs_recovery
    assert f'{meta} claims 3000 messages; the storage holds 2000' in info.metadata_mismatch
    assert f'{meta} claims 3000 messages of {RIG}; the storage holds 2000' in (
        info.metadata_mismatch
    )
    assert 'Mismatch:     ' in format_info(info)

    result = recover_bag(bag)
    assert result.recovered and result.messages == {RIG: 2000}
    assert result.metadata_corrected == info.metadata_mismatch
    assert 'rewrote metadata.yaml from the storage' in result.message
    written = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
    assert written['message_count'] == 2000
    assert written['topics_with_message_count'][0]['message_count'] == 2000
    assert (bag / 'metadata.yaml.damaged').is_file()
    with Reader(bag) as reader:
        assert reader.message_count == 2000
    con = sqlite3.connect(bag / 'bag.db3')
    (stored,) = con.execute('SELECT metadata FROM metadata').fetchall()
    con.close()
    assert 'message_count: 2000' in stored[0] and 'message_count: 3000' not in stored[0]
    assert not bag_info(bag).has_damage and recover_bag(bag).recovered is False
