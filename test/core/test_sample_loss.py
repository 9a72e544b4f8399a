"""Counting the rig frames missing from a stream of serialized RigSamples."""

from __future__ import annotations

import pytest

from psr_ros.core.bag.columns import fixed_layout_codec
from psr_ros.core.bag.sample_loss import SampleLoss, SampleLossCounter
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore, rig_sample, rig_sample_cdr

SEQ_GAP = 128  # RigSample.STATUS_SEQ_GAP
ARMED = 1


def _count(payloads: list[bytes]) -> SampleLoss:
    counter = SampleLossCounter()
    for data in payloads:
        counter.add(data)
    return counter.counts


def test_gaps_in_seq_are_lost_frames_and_a_flagged_gap_was_lost_on_the_link() -> None:
    # 3 -> 6: the driver flagged it (lost on the link); 7 -> 10: lost after the driver.
    stream = [(1, ARMED), (2, ARMED), (3, ARMED), (6, ARMED | SEQ_GAP), (7, ARMED), (10, ARMED)]
    counts = _count([rig_sample_cdr(seq=seq, status=status) for seq, status in stream])
    assert counts == SampleLoss(received=6, lost=4, lost_on_link=2, restarts=0)
    assert counts.lost_after_link == 2
    assert counts.lost_fraction == pytest.approx(4 / 10)


def test_a_seq_that_goes_back_is_a_restart_not_a_loss() -> None:
    counts = _count([rig_sample_cdr(seq=seq) for seq in (500, 501, 0, 1, 3)])
    assert (counts.lost, counts.restarts, counts.received) == (1, 1, 5)


def test_forget_last_counts_nothing_across_a_pause() -> None:
    counter = SampleLossCounter()
    for seq in (1, 2):
        counter.add(rig_sample_cdr(seq=seq))
    counter.forget_last()
    for seq in (40, 41):
        counter.add(rig_sample_cdr(seq=seq))
    assert counter.counts.lost == 0
    earlier = counter.counts
    counter.add(rig_sample_cdr(seq=45))
    assert counter.counts.since(earlier) == SampleLoss(received=1, lost=3)


def test_padded_other_frame_and_big_endian_payloads_read_the_same() -> None:
    """rclpy pads payloads to 4 bytes; another frame_id moves the fields; a big-endian
    payload has no fixed layout here and is deserialized."""
    store = psr_typestore()
    payloads = [
        rig_sample_cdr(seq=10, frame_id='psr_rig') + b'\0\0',
        rig_sample_cdr(seq=11, frame_id='a_much_longer_frame_name'),
        bytes(store.serialize_cdr(rig_sample(seq=14, status=SEQ_GAP), RIG_SAMPLE,
                                  little_endian=False)),
    ]
    assert _count(payloads) == SampleLoss(received=3, lost=2, lost_on_link=2)


def test_the_recorders_payloads_take_the_fixed_layout_path() -> None:
    codec = fixed_layout_codec(psr_typestore())
    padded = rig_sample_cdr(seq=7, frame_id='psr_rig') + b'\0\0'   # 94 bytes, sent as 96
    assert codec.payload_offsets(padded, ('seq', 'status')) is not None
    assert codec.payload_offsets(padded + b'\0\0\0\0', ('seq',)) is None   # not its size


def test_a_payload_that_is_no_rig_sample_is_counted_unreadable_and_counting_goes_on() -> None:
    counts = _count([rig_sample_cdr(seq=1), b'\x00\x01\x00\x00garbage', rig_sample_cdr(seq=3)])
    assert counts == SampleLoss(received=2, lost=1, unreadable=1)
