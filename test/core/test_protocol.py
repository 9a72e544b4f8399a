"""Tests of the rig serial protocol: encoding, decoding, resynchronisation, fault injection."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from psr_ros.core.rig import protocol as p

SAMPLE = p.Sample(
    rig_time_us=4_000_000_123,
    sample_seq=77,
    theta=0.125,
    q=-1.5,
    gamma=0.0,
    gamma_dot=0.25,
    delta_e=-0.0625,
    delta_e_cmd=-0.0625,
    airspeed=12.5,
    status=int(p.Status.ARMED | p.Status.CLAMPED),
)

ALL_MESSAGES: list[p.Message] = [
    p.Hello(),
    p.HelloAck(p.PROTOCOL_VERSION, 2, 1000.0, 'psr-1', 'fw 1.2.3 (é)'),
    SAMPLE,
    p.Command(0.1875),
    p.Arm(),
    p.Disarm(),
    p.Estop(),
    p.Heartbeat(123456),
    p.Ack(int(p.FrameType.COMMAND), 65535),
    p.Nack(int(p.FrameType.COMMAND), 12, int(p.NackCode.NOT_ARMED)),
    p.StatusReport(int(p.Status.ESTOP), 10, 2),
]


def make_stream(n: int, seed: int = 0) -> tuple[list[bytes], bytes]:
    """Frames of every type, mostly SAMPLEs with random values, and their concatenation."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        if i % 10 == 9:
            msg = ALL_MESSAGES[i // 10 % len(ALL_MESSAGES)]
        else:
            v = rng.normal(size=7).astype(np.float32)
            msg = p.Sample(int(i * 1000), i, *map(float, v), int(rng.integers(0, 128)))
        frames.append(p.encode_message(msg, i))
    return frames, b''.join(frames)


def test_every_type_round_trips() -> None:
    dec = p.FrameDecoder()
    wire = b''.join(p.encode_message(m, 70000 + i) for i, m in enumerate(ALL_MESSAGES))
    frames = dec.feed(wire)
    assert [f.decode() for f in frames] == ALL_MESSAGES
    assert [f.seq for f in frames] == [(70000 + i) % 65536 for i in range(len(ALL_MESSAGES))]
    assert set(p.MESSAGE_CLASSES) == set(p.FrameType)
    assert dec.stats.frames_ok == len(ALL_MESSAGES)
    assert dec.stats.bytes_discarded == 0
    assert dec.stats.resyncs == 0


def test_sample_frame_layout() -> None:
    wire = p.encode_message(SAMPLE, 5)
    assert len(wire) == 50
    assert wire[:2] == p.SYNC
    assert wire[2:8] == bytes([p.PROTOCOL_VERSION, 0x10]) + struct.pack('<HH', 5, 38)
    assert struct.unpack('<I', wire[-4:])[0] == p.crc32(wire[2:-4])


def test_byte_by_byte_feed() -> None:
    frames, wire = make_stream(30)
    dec = p.FrameDecoder()
    got = [f for b in wire for f in dec.feed(bytes([b]))]
    assert [f.encode() for f in got] == frames


def test_payload_validation_errors() -> None:
    with pytest.raises(p.ProtocolError, match='SAMPLE payload is 3 bytes'):
        p.Sample.unpack(b'abc')
    with pytest.raises(p.ProtocolError, match='rig_name is 65 bytes'):
        p.HelloAck(1, 1, 1000.0, 'x' * 65, '').pack()
    with pytest.raises(p.ProtocolError, match='sample_rate'):
        p.HelloAck(1, 1, 0.0, 'a', 'b').pack()
    with pytest.raises(p.ProtocolError, match='cannot pack'):
        p.Heartbeat(-1).pack()
    with pytest.raises(p.ProtocolError, match='MAX_PAYLOAD'):
        p.encode_frame(p.FrameType.HELLO_ACK, 0, bytes(p.MAX_PAYLOAD + 1))
    with pytest.raises(p.ProtocolError, match='unknown frame type 0x7f'):
        p.encode_frame(0x7F, 0, b'')


def _check(frames: list[bytes], got: list[p.Frame], lost: int) -> None:
    encoded = [f.encode() for f in got]
    assert set(encoded) <= set(frames)
    assert len(encoded) == len(frames) - lost


@pytest.mark.parametrize('kind', ['bit', 'drop', 'insert', 'truncate', 'garbage', 'fake_sync'])
def test_resync_after_each_corruption(kind: str) -> None:
    frames, _ = make_stream(20)
    bad = bytearray(frames[2])
    if kind == 'bit':
        bad[20] ^= 0x10
    elif kind == 'drop':
        del bad[15]
    elif kind == 'insert':
        bad.insert(15, 0x33)
    elif kind == 'truncate':
        bad = bad[:30]
    elif kind == 'garbage':
        bad = bytearray(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8))
    elif kind == 'fake_sync':
        # A header claiming the maximum length: the decoder must give up on it via the CRC.
        bad = bytearray(p.SYNC + bytes([p.PROTOCOL_VERSION, 0x02]) + struct.pack('<HH', 0, 136))
    # A corrupt length field can hold back the frames behind it until enough bytes arrived
    # to rule it out (at most one maximum-length frame), so more frames follow the damage.
    wire = b''.join(frames[:2]) + bytes(bad) + b''.join(frames[3:])
    dec = p.FrameDecoder()
    got = dec.feed(wire)
    _check(frames, got, lost=1)
    assert [f.encode() for f in got][-10:] == frames[-10:]
    st = dec.stats
    assert st.resyncs >= 1
    assert st.bytes_fed == st.bytes_in_frames + st.bytes_discarded + dec.buffered
    assert dec.buffered == 0


def test_counters_for_bad_headers() -> None:
    dec = p.FrameDecoder()
    good = p.encode_message(p.Command(0.5), 1)
    wrong_version = p.encode_frame(p.FrameType.COMMAND, 1, p.Command(0.5).pack(), version=9)
    wrong_type = bytearray(good)
    wrong_type[3] = 0x77
    wrong_len = bytearray(good)
    wrong_len[6] = 5
    oversize = bytearray(good)
    oversize[6:8] = struct.pack('<H', 1000)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 1
    for chunk in (wrong_version, wrong_type, wrong_len, oversize, bad_crc):
        assert dec.feed(bytes(chunk)) == []
    assert dec.feed(good)[0].decode() == p.Command(0.5)
    st = dec.stats
    assert (st.bad_version, st.unknown_type, st.bad_length, st.oversize, st.crc_errors) == (
        1,
        1,
        1,
        1,
        1,
    )


def test_trailing_sync_byte_is_kept_across_reads() -> None:
    wire = p.encode_message(p.Heartbeat(1), 0)
    dec = p.FrameDecoder()
    assert dec.feed(b'\x00\x01' + wire[:1]) == []
    assert dec.buffered == 1
    assert len(dec.feed(wire[1:])) == 1


@pytest.mark.parametrize('seed', range(4))
def test_fuzz_never_yields_a_frame_that_was_not_sent(seed: int) -> None:
    frames, _ = make_stream(3000, seed)
    spec = p.FaultSpec.parse('bit_error=2e-4,drop=1e-3,insert=1e-3,truncate=0.01')
    inj = p.FaultInjector(spec, seed)
    dec = p.FrameDecoder()
    rng = np.random.default_rng(seed + 100)
    wire = b''.join(inj.apply(f) for f in frames)
    got: list[p.Frame] = []
    pos = 0
    while pos < len(wire):
        n = int(rng.integers(1, 200))
        got += dec.feed(wire[pos : pos + n])
        pos += n
    sent = set(frames)
    encoded = [f.encode() for f in got]
    assert all(e in sent for e in encoded)
    # Stream order is kept: the frame sequence numbers of the survivors increase.
    seqs = [f.seq for f in got]
    assert seqs == sorted(seqs)
    st = dec.stats
    assert st.frames_ok == len(got)
    assert st.bytes_fed == len(wire) == inj.counters.bytes_out
    assert st.bytes_fed == st.bytes_in_frames + st.bytes_discarded + dec.buffered
    c = inj.counters
    assert c.bits_flipped > 0 and c.bytes_dropped > 0 and c.bytes_inserted > 0
    # Most frames survive these rates; a damaged frame costs at most itself and its neighbour.
    damaged = len(frames) - len(got)
    assert damaged <= 2 * (c.bits_flipped + c.bytes_dropped + c.bytes_inserted + c.truncations)
    assert len(got) > 0.8 * len(frames)


def test_fuzz_random_garbage_yields_nothing() -> None:
    rng = np.random.default_rng(5)
    garbage = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    # Salt it with sync pairs and valid-looking headers so the header checks are exercised.
    salted = bytearray(garbage)
    for i in range(0, len(salted) - 8, 97):
        salted[i : i + 8] = (
            p.SYNC + bytes([p.PROTOCOL_VERSION, 0x10]) + struct.pack('<HH', i % 65536, 38)
        )
    dec = p.FrameDecoder()
    assert dec.feed(bytes(salted)) == []
    assert dec.stats.crc_errors > 0


def test_throughput_sanity() -> None:
    frames, wire = make_stream(20_000)
    dec = p.FrameDecoder()
    t0 = time.perf_counter()
    got = []
    for i in range(0, len(wire), 512):
        got += dec.feed(wire[i : i + 512])
    dt = time.perf_counter() - t0
    assert len(got) == len(frames)
    print(f'decoded {len(got) / dt:,.0f} frames/s ({len(wire) / dt / 1e6:.1f} MB/s)')


def test_fault_spec_parse() -> None:
    spec = p.FaultSpec.parse(
        'bit_error=1e-4, drop=1e-3,insert=1e-3,stall=0.01:0.2,disconnect=0.001'
    )
    assert spec == p.FaultSpec(
        bit_error=1e-4,
        drop=1e-3,
        insert=1e-3,
        stall_rate=0.01,
        stall_duration=0.2,
        disconnect_rate=0.001,
        disconnect_duration=1.0,
    )
    assert p.FaultSpec.parse('') == p.FaultSpec()
    assert not p.FaultSpec.parse('none').any
    assert p.FaultSpec.parse('disconnect=0.5:3').disconnect_duration == 3.0


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        ('bitflip=1e-3', "unknown fault 'bitflip'"),
        ('drop', 'has no "="'),
        ('drop=abc', "'abc' is not a number"),
        ('drop=2', 'must be in \\[0, 1\\]'),
        ('drop=-1', 'must be finite and >= 0'),
        ('stall=0.1', 'RATE:DURATION'),
        ('drop=1e-3,drop=1e-3', 'given twice'),
        ('insert=nan', 'must be finite'),
    ],
)
def test_fault_spec_errors(text: str, match: str) -> None:
    with pytest.raises(p.FaultSpecError, match=match):
        p.FaultSpec.parse(text)


def test_injector_is_reproducible_and_identity_without_faults() -> None:
    frames, wire = make_stream(200)
    spec = p.FaultSpec.parse('bit_error=1e-3,drop=1e-2,insert=1e-2')
    a = b''.join(p.FaultInjector(spec, 7).apply(f) for f in frames)
    b = b''.join(p.FaultInjector(spec, 7).apply(f) for f in frames)
    assert a == b != wire
    assert p.FaultInjector(p.FaultSpec(), 7).apply(wire) == wire


def test_next_event_rates() -> None:
    inj = p.FaultInjector(p.FaultSpec.parse('stall=2:0.2,disconnect=0.5:3'), 3)
    events = [inj.next_event(0.001) for _ in range(100_000)]  # 100 s of 1 ms ticks
    stalls = [e for e in events if e and e.kind == 'stall']
    disconnects = [e for e in events if e and e.kind == 'disconnect']
    assert 140 < len(stalls) < 260
    assert 25 < len(disconnects) < 80
    assert stalls[0].duration == 0.2 and disconnects[0].duration == 3.0
    assert p.FaultInjector(p.FaultSpec(), 0).next_event(1.0) is None
