"""RigLink: unwrapping of rig time and counters, lost samples, reboots, rejected frames."""

from __future__ import annotations

import pytest

from psr_ros.core.rig import protocol as p
from psr_ros.core.rig.link import LinkSample, RigLink


def receive(link: RigLink, data: bytes) -> tuple[list[LinkSample], list[p.Message]]:
    events = link.receive(data)
    return ([e for e in events if isinstance(e, LinkSample)],
            [e for e in events if not isinstance(e, LinkSample)])


def sample_frame(time_us: int, seq: int, frame_seq: int = 0) -> bytes:
    sample = p.Sample(time_us % (1 << 32), seq % (1 << 32), 0.1, 0.2, 0.0, 0.0, -0.1, -0.1,
                      20.0, 0)
    return p.encode_message(sample, frame_seq % p.SEQ_MODULO)


def test_counts_lost_samples_and_keeps_time() -> None:
    link = RigLink()
    stream = b''.join(sample_frame(10_000 * i, i, i) for i in range(10) if i not in (3, 4, 7))
    samples, others = receive(link, stream)
    assert others == []
    assert [s.seq for s in samples] == [0, 1, 2, 5, 6, 8, 9]
    assert [s.lost_before for s in samples] == [0, 0, 0, 2, 0, 1, 0]
    assert link.stats.lost_samples == 3
    assert samples[-1].rig_time == pytest.approx(0.09)


def test_unwraps_32_bit_clock_and_counter() -> None:
    link = RigLink()
    start_time, start_seq = (1 << 32) - 20_000, (1 << 32) - 2
    frames = [sample_frame(start_time + 10_000 * i, start_seq + i, i) for i in range(4)]
    samples, _ = receive(link, b''.join(frames))
    assert [s.seq for s in samples] == [start_seq + i for i in range(4)]
    assert all(s.lost_before == 0 for s in samples)
    times = [s.rig_time for s in samples]
    assert times == pytest.approx([(start_time + 10_000 * i) * 1e-6 for i in range(4)])


def test_rig_reboot_keeps_time_monotonic() -> None:
    link = RigLink()
    receive(link, b''.join(sample_frame(10_000 * i, i, i) for i in range(100, 105)))
    link.reset_stream()
    samples, _ = receive(link, b''.join(sample_frame(10_000 * i, i, i) for i in range(3)))
    assert link.stats.rig_restarts == 1 and link.stats.reconnects == 1
    assert samples[0].seq == 105 and samples[0].lost_before == 0
    assert samples[0].rig_time > 1.04


def test_corruption_is_counted_never_yielded() -> None:
    link = RigLink()
    good = [sample_frame(10_000 * i, i, i) for i in range(5)]
    broken = bytearray(good[2])
    broken[12] ^= 0xFF
    samples, _ = receive(link, b''.join([good[0], good[1], bytes(broken), good[3], good[4]]))
    assert [s.seq for s in samples] == [0, 1, 3, 4]
    assert link.stats.crc_errors == 1 and link.stats.lost_samples == 1


def test_nack_text_and_identity() -> None:
    link = RigLink()
    ack = p.encode_message(p.HelloAck(1, 1, 100.0, 'hawk_1dof', 'fw'), 0)
    nack = p.encode_message(p.Nack(p.FrameType.COMMAND, 7, p.NackCode.NOT_ARMED), 1)
    _, others = receive(link, ack + nack)
    assert link.identity is not None and link.identity.rig_name == 'hawk_1dof'
    assert link.stats.nacks == 1
    assert link.stats.last_nack == 'rig rejected COMMAND #7: NOT_ARMED'
    assert len(others) == 2


def test_events_keep_stream_order() -> None:
    link = RigLink()
    ack = p.encode_message(p.Ack(p.FrameType.ARM, 3), 9)
    events = link.receive(sample_frame(0, 0, 0) + ack + sample_frame(10_000, 1, 1))
    assert [type(e).__name__ for e in events] == ['LinkSample', 'Ack', 'LinkSample']


def test_duplicated_and_reordered_samples_are_dropped_not_renumbered() -> None:
    link = RigLink()
    wire = [0, 1, 2, 2, 3, 1, 4]
    stream = b''.join(sample_frame(10_000 * seq, seq, k) for k, seq in enumerate(wire))
    samples, _ = receive(link, stream)
    assert [s.seq for s in samples] == [0, 1, 2, 3, 4]
    assert [s.lost_before for s in samples] == [0] * 5
    assert link.stats.duplicates == 1 and link.stats.reordered == 1
    assert link.stats.rig_restarts == 0 and link.stats.lost_samples == 0


def test_a_rig_restart_within_a_stream_is_recognised() -> None:
    link = RigLink()
    receive(link, b''.join(sample_frame(10_000 * i, i, i) for i in range(500, 505)))
    samples, _ = receive(link, b''.join(sample_frame(10_000 * i, i, i) for i in range(6)))
    assert link.stats.rig_restarts == 1
    assert [s.seq for s in samples] == [505, 506, 507, 508]   # the run's first two are lost
    assert link.stats.lost_samples == 2 and link.stats.reordered == 0
    assert samples[0].rig_time > 5.04


def test_status_frames_and_every_decoder_counter_are_kept() -> None:
    link = RigLink()
    status = p.encode_message(p.StatusReport(int(p.Status.ARMED), 120, 3), 0)
    other_version = bytearray(sample_frame(0, 0, 1))
    other_version[2] = p.PROTOCOL_VERSION + 1
    receive(link, status + bytes(other_version) + sample_frame(10_000, 1, 2))
    assert link.stats.rig_status == int(p.Status.ARMED)
    assert (link.stats.rig_rx_frames_ok, link.stats.rig_rx_crc_errors) == (120, 3)
    assert link.stats.bad_version == 1


def test_identity_is_forgotten_on_reconnect() -> None:
    link = RigLink()
    receive(link, p.encode_message(p.HelloAck(p.PROTOCOL_VERSION, 1, 100.0, 'hawk_1dof', 'fw'),
                                   0))
    assert link.identity is not None
    link.reset_stream()
    assert link.identity is None
