"""Recorder bags read by code that shares none of ours, checked against what rosbag2 writes.

rosbag2 (Jazzy) writes ``ros_distro: jazzy`` and, per topic, ``name``, ``type``,
``serialization_format``, ``offered_qos_profiles`` and ``type_description_hash`` (RIHS01) in
metadata.yaml; in MCAP each channel carries ``offered_qos_profiles`` and ``topic_type_hash`` and
each schema is the ``ros2msg`` definition. The messages are decoded by mcap-ros2-support (from the
MCAP schemas alone) and by rosbags' AnyReader; the hashes are compared with rosidl's own type
hash generator: the JSON files the ROS 2 wheels were built with, and the generator run on
``msg_defs`` for psr_interfaces.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from psr_ros.core.bag.columns import read_columns
from psr_ros.core.bag.recover import recover_bag
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore
from psr_ros.core.bag.writer import BagRecorder, TopicQos
from psr_ros.core.derivatives.records import RigRecord
from psr_ros.core.emulation.excitation import write_record_bag
from psr_ros.core.emulation.sweep_simulation import write_bag

REPO = Path(__file__).resolve().parents[2]
SHARE = Path(sys.prefix) / 'share'  # where the ROS 2 wheels install each package's share/
T0 = 1_700_000_000_000_000_000
RIG = '/psr/rig/sample'
DIAG = '/diagnostics'
NOTE = '/psr/note'
DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
STRING = 'std_msgs/msg/String'
RIG_QOS = TopicQos(depth=100, reliability='best_effort')
# What rosbag2's YAML encoder writes for a topic (rosbag2_storage yaml.hpp, TopicMetadata).
TOPIC_METADATA_KEYS = {
    'name', 'type', 'serialization_format', 'offered_qos_profiles', 'type_description_hash'
}


# --- the oracle: rosidl's type hashes ------------------------------------------------------------


def _hash_in(description: Path, msgtype: str) -> str:
    """The RIHS01 hash of ``msgtype`` in a rosidl_generator_type_description JSON file."""
    hashes = json.loads(description.read_text(encoding='utf-8'))['type_hashes']
    return next(h['hash_string'] for h in hashes if h['type_name'] == msgtype)


def _wheel_hash(msgtype: str) -> str:
    """The hash the ROS 2 wheel of ``msgtype``'s package was built with."""
    pkg, _, name = msgtype.split('/')
    description = SHARE / pkg / 'msg' / f'{name}.json'
    assert description.is_file(), f'{description} missing: the {pkg} wheel is not installed'
    return _hash_in(description, msgtype)


@pytest.fixture(scope='module')
def type_hashes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """RIHS01 per type, from rosidl alone (RigSample: generated here as colcon would)."""
    from rosidl_adapter import convert_to_idl
    from rosidl_generator_type_description import generate_type_hash

    out = tmp_path_factory.mktemp('rosidl')
    package = REPO / 'msg_defs' / 'psr_interfaces'
    convert_to_idl(package, 'psr_interfaces', Path('msg/RigSample.msg'), out / 'idl')
    arguments = out / 'arguments.json'
    arguments.write_text(json.dumps({
        'package_name': 'psr_interfaces',
        'output_dir': str(out / 'type_description'),
        'idl_tuples': [f'{out / "idl"}:msg/RigSample.idl'],
        'include_paths': [f'{pkg}:{SHARE / pkg}' for pkg in ('std_msgs', 'builtin_interfaces')],
    }))
    (rig,) = generate_type_hash(str(arguments))
    return {
        RIG_SAMPLE: _hash_in(rig, RIG_SAMPLE),
        DIAGNOSTICS: _wheel_hash(DIAGNOSTICS),
        STRING: _wheel_hash(STRING),
    }


# --- a recording -----------------------------------------------------------------------------


def _payloads() -> list[tuple[str, int, bytes]]:
    """(topic, log time, CDR) of five RigSamples, two DiagnosticArrays and one String."""
    ts = psr_typestore()
    t = ts.types

    def header(ns: int, frame: str) -> Any:
        stamp = t['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
        return t['std_msgs/msg/Header'](stamp=stamp, frame_id=frame)

    out = []
    for i in range(5):
        ns = T0 + i * 1_000_000
        msg = t[RIG_SAMPLE](
            header=header(ns, 'psr_rig'),
            rig_stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=i * 1_000_000),
            seq=i, theta=0.01 * i, q=-0.5 * i, gamma=0.25,
            gamma_dot=0.125 * i, delta_e=0.02, delta_e_cmd=0.03, airspeed=12.5, status=1,
        )
        out.append((RIG, ns, bytes(ts.serialize_cdr(msg, RIG_SAMPLE))))
    for i in range(2):
        ns = T0 + i * 2_000_000 + 500_000
        status = t['diagnostic_msgs/msg/DiagnosticStatus'](
            level=i, name='psr_daq: link', message=f'ok {i}', hardware_id='rig0',
            values=[t['diagnostic_msgs/msg/KeyValue'](key='frames', value=str(100 * i))],
        )
        msg = t[DIAGNOSTICS](header=header(ns, ''), status=[status])
        out.append((DIAG, ns, bytes(ts.serialize_cdr(msg, DIAGNOSTICS))))
    msg = t[STRING](data='sweep 3 started')
    out.append((NOTE, T0 + 4_200_000, bytes(ts.serialize_cdr(msg, STRING))))
    return out


def _record(path: Path, storage: str = 'mcap', *, close: bool = True) -> Path:
    rec = BagRecorder(path, storage=storage, checkpoint_messages=3)  # type: ignore[arg-type]
    rec.open()
    handles = {
        RIG: rec.add_topic(RIG, RIG_SAMPLE, RIG_QOS),
        DIAG: rec.add_topic(DIAG, DIAGNOSTICS, TopicQos(depth=10)),
        NOTE: rec.add_topic(NOTE, STRING, TopicQos(depth=1, durability='transient_local')),
    }
    for topic, ns, cdr in sorted(_payloads(), key=lambda p: p[1]):
        rec.write(handles[topic], ns, cdr)
    if close:
        rec.close()
    else:
        rec.checkpoint()
        rec.abort()  # as a crash leaves it: no metadata.yaml
    return path


def _metadata(bag: Path) -> dict[str, Any]:
    return yaml.safe_load((bag / 'metadata.yaml').read_text(encoding='utf-8'))[
        'rosbag2_bagfile_information'
    ]


def _check_metadata(info: dict[str, Any], hashes: dict[str, str]) -> None:
    """metadata.yaml (or its stored copy) as rosbag2 writes it, hashes from the oracle."""
    assert info['ros_distro'] == 'jazzy'
    assert info['version'] == 9
    for entry in info['topics_with_message_count']:
        topic = entry['topic_metadata']
        assert set(topic) == TOPIC_METADATA_KEYS
        assert topic['serialization_format'] == 'cdr'
        assert topic['type_description_hash'] == hashes[topic['type']], topic['name']
        assert isinstance(topic['offered_qos_profiles'], list)


def _mcap_file(bag: Path) -> Path:
    (f,) = bag.glob('*.mcap')
    return f


def _check_mcap_records(path: Path, hashes: dict[str, str]) -> None:
    """Channels, schemas and the ``rosbag2`` metadata record as rosbag2 writes them."""
    with path.open('rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert reader.get_header().profile == 'ros2'
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {RIG, DIAG, NOTE}
        for c in channels.values():
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == 'ros2msg'
            assert c.message_encoding == 'cdr'
            assert set(c.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            assert c.metadata['topic_type_hash'] == hashes[schema.name], c.topic
        rig_qos = yaml.safe_load(channels[RIG].metadata['offered_qos_profiles'])
        assert [(q['depth'], q['reliability']) for q in rig_qos] == [(100, 'best_effort')]
        # rosbag2's MCAP reader takes ros_distro from here when it rebuilds metadata.yaml.
        stored = {m.name: m.metadata for m in reader.iter_metadata()}
    info = yaml.safe_load(stored['rosbag2']['serialized_metadata'])
    _check_metadata(info, hashes)


# --- the tests ---------------------------------------------------------------------------------


def test_mcap_ros2_decoder_reads_every_message(tmp_path: Path) -> None:
    bag = _record(tmp_path / 'run')
    with _mcap_file(bag).open('rb') as f:
        # The decoder builds each type from the schema's text: no typestore, no .msg files.
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = [
            (channel.topic, message.log_time, decoded)
            for _, channel, message, decoded in reader.iter_decoded_messages()
        ]
    want = sorted(_payloads(), key=lambda p: p[1])
    assert [(t, ns) for t, ns, _ in got] == [(t, ns) for t, ns, _ in want]
    rigs = [m for t, _, m in got if t == RIG]
    assert [m.seq for m in rigs] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([m.theta for m in rigs], [0.0, 0.01, 0.02, 0.03, 0.04])
    np.testing.assert_allclose([m.q for m in rigs], [0.0, -0.5, -1.0, -1.5, -2.0])
    np.testing.assert_allclose([m.gamma_dot for m in rigs], [0.0, 0.125, 0.25, 0.375, 0.5])
    assert {(m.gamma, m.delta_e, m.delta_e_cmd, m.airspeed, m.status) for m in rigs} == {
        (0.25, 0.02, 0.03, 12.5, 1)
    }
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in rigs] == [
        divmod(T0 + i * 1_000_000, 10**9) for i in range(5)
    ]
    assert {m.header.frame_id for m in rigs} == {'psr_rig'}
    diags = [m for t, _, m in got if t == DIAG]
    assert [
        (s.level, s.name, s.message, s.hardware_id, [(v.key, v.value) for v in s.values])
        for m in diags
        for s in m.status
    ] == [
        (0, 'psr_daq: link', 'ok 0', 'rig0', [('frames', '0')]),
        (1, 'psr_daq: link', 'ok 1', 'rig0', [('frames', '100')]),
    ]
    assert [m.data for t, _, m in got if t == NOTE] == ['sweep 3 started']


def test_anyreader_reads_the_recording(tmp_path: Path, type_hashes: dict[str, str]) -> None:
    bag = _record(tmp_path / 'run')
    with AnyReader([bag], default_typestore=psr_typestore()) as reader:
        assert {c.topic: c.digest for c in reader.connections} == {
            RIG: type_hashes[RIG_SAMPLE], DIAG: type_hashes[DIAGNOSTICS], NOTE: type_hashes[STRING]
        }
        got = [
            (conn.topic, ns, reader.deserialize(raw, conn.msgtype))
            for conn, ns, raw in reader.messages()
        ]
    assert [(t, ns) for t, ns, _ in got] == [(t, ns) for t, ns, _ in sorted(
        _payloads(), key=lambda p: p[1])]
    assert [m.seq for t, _, m in got if t == RIG] == [0, 1, 2, 3, 4]
    assert [m.status[0].message for t, _, m in got if t == DIAG] == ['ok 0', 'ok 1']
    assert [m.data for t, _, m in got if t == NOTE] == ['sweep 3 started']


def test_oracle_agrees_with_the_built_psr_interfaces(type_hashes: dict[str, str]) -> None:
    # The environment builds psr_interfaces (make): the generator run here gives its hash.
    built = SHARE / 'psr_interfaces' / 'msg' / 'RigSample.json'
    assert built.is_file(), f'{built} missing: build psr_interfaces (make)'
    assert type_hashes[RIG_SAMPLE] == _hash_in(built, RIG_SAMPLE)


def test_mcap_metadata_is_what_rosbag2_writes(tmp_path: Path, type_hashes: dict[str, str]) -> None:
    bag = _record(tmp_path / 'run')
    _check_metadata(_metadata(bag), type_hashes)
    _check_mcap_records(_mcap_file(bag), type_hashes)


def test_sqlite3_metadata_is_what_rosbag2_writes(
    tmp_path: Path, type_hashes: dict[str, str]
) -> None:
    bag = _record(tmp_path / 'run', 'sqlite3')
    _check_metadata(_metadata(bag), type_hashes)
    (db,) = bag.glob('*.db3')
    con = sqlite3.connect(db)
    try:
        # rosbag2's sqlite3 plugin reads ros_distro from the schema table, hashes per topic.
        assert con.execute('SELECT schema_version, ros_distro FROM schema').fetchall() == [
            (4, 'jazzy')
        ]
        (stored,) = con.execute('SELECT metadata FROM metadata').fetchone()
        topics = dict(con.execute('SELECT type, type_description_hash FROM topics'))
    finally:
        con.close()
    _check_metadata(yaml.safe_load(stored), type_hashes)
    assert topics == type_hashes


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_recovered_bag_keeps_the_metadata(
    tmp_path: Path, type_hashes: dict[str, str], storage: str
) -> None:
    bag = _record(tmp_path / 'crashed', storage, close=False)
    assert not (bag / 'metadata.yaml').exists()
    recover_bag(bag)
    _check_metadata(_metadata(bag), type_hashes)
    if storage == 'mcap':
        with _mcap_file(bag).open('rb') as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        assert {
            c.topic: c.metadata.get('topic_type_hash') for c in summary.channels.values()
        } == {RIG: type_hashes[RIG_SAMPLE], DIAG: type_hashes[DIAGNOSTICS],
              NOTE: type_hashes[STRING]}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_simulated_and_impulse_bags_get_the_same_metadata(
    tmp_path: Path, type_hashes: dict[str, str], storage: str
) -> None:
    t = np.arange(6) * 1e-3
    record = RigRecord(t=t, theta=0.1 * t, gamma=0 * t, delta_e=0.02 + 0 * t)
    impulse = write_record_bag(record, tmp_path / 'impulse', storage=storage)
    simulated = write_bag(read_columns(impulse), tmp_path / 'simulated', storage=storage)  # type: ignore[arg-type]
    for bag in (impulse, simulated):
        _check_metadata(_metadata(bag), {RIG_SAMPLE: type_hashes[RIG_SAMPLE]})
        if storage == 'mcap':
            with _mcap_file(bag).open('rb') as f:
                summary = make_reader(f).get_summary()
            assert summary is not None
            (channel,) = summary.channels.values()
            assert channel.metadata['topic_type_hash'] == type_hashes[RIG_SAMPLE]
