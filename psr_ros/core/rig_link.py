"""Host side of the rig link: frames in, checked samples out, host frames encoded.

Transport-free: the DAQ driver reads bytes from its serial port and feeds them to
`RigLink.receive`, which returns the samples and rig replies they complete, in stream order
(so a reply is seen exactly between the samples sent before and after it). The
link unwraps the rig's 32-bit microsecond clock and sample counter, counts lost samples,
CRC errors and resynchronisations, and remembers the rig's identity from HELLO_ACK.
"""

from __future__ import annotations

from dataclasses import dataclass

from psr_ros.core import protocol as p

_US_WRAP = 1 << 32
_SEQ_WRAP = 1 << 32


@dataclass(frozen=True)
class LinkSample:
    """A decoded rig sample with unwrapped time and counter.

    Attributes:
        rig_time: Rig clock, s since the link first saw the rig (unwrapped).
        seq: Sample counter, unwrapped.
        lost_before: Samples missing between the previous one and this one.
        sample: The wire sample.
    """

    rig_time: float
    seq: int
    lost_before: int
    sample: p.Sample


@dataclass
class LinkStats:
    """Counters of a link since it was created (kept across reconnects).

    Attributes:
        samples: Samples received.
        lost_samples: Samples missing from the counter sequence (never received).
        crc_errors: Frames rejected for a bad CRC or a malformed payload.
        resyncs: Times the decoder lost frame lock.
        discarded_bytes: Bytes skipped while resynchronising.
        nacks: Host frames the rig rejected.
        reconnects: Times the stream was restarted after a link loss.
        rig_restarts: Times the rig's clock or counter went backwards (it rebooted).
        last_nack: Text of the most recent rejection.
    """

    samples: int = 0
    lost_samples: int = 0
    crc_errors: int = 0
    resyncs: int = 0
    discarded_bytes: int = 0
    nacks: int = 0
    reconnects: int = 0
    rig_restarts: int = 0
    last_nack: str = ''


class RigLink:
    """Decoder state and counters of one host-rig link."""

    def __init__(self) -> None:
        self.decoder = p.FrameDecoder()
        self.stats = LinkStats()
        self.identity: p.HelloAck | None = None
        self._tx_seq = 0
        self._folded = p.DecoderStats()
        # Unwrapping state: offsets added to the rig's 32-bit clock and counter.
        self._time_offset_us = 0
        self._seq_offset = 0
        self._last_raw: tuple[int, int] | None = None   # (rig_time_us, sample_seq) as sent
        self._last: tuple[int, int] | None = None       # the same, unwrapped

    def reset_stream(self) -> None:
        """Forget partial frames after a reconnect; counters and the time base stay."""
        self._fold_decoder_counts()
        self.decoder = p.FrameDecoder()
        self._folded = p.DecoderStats()
        self.stats.reconnects += 1

    def _fold_decoder_counts(self) -> None:
        now, before = self.decoder.stats, self._folded
        self.stats.crc_errors += now.crc_errors - before.crc_errors
        self.stats.resyncs += now.resyncs - before.resyncs
        self.stats.discarded_bytes += now.bytes_discarded - before.bytes_discarded
        self._folded = p.DecoderStats(**vars(now))

    def encode(self, message: p.Message) -> bytes:
        """A host frame with the next sequence number."""
        frame = p.encode_message(message, self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) % p.SEQ_MODULO
        return frame

    def receive(self, data: bytes) -> list[LinkSample | p.Message]:
        """Feed raw bytes; returns the samples and other rig messages they complete, in order."""
        events: list[LinkSample | p.Message] = []
        for frame in self.decoder.feed(data):
            try:
                message = p.decode_message(frame)
            except p.ProtocolError:
                self.stats.crc_errors += 1  # CRC-valid but malformed: treat as corrupt
                continue
            if isinstance(message, p.Sample):
                events.append(self._unwrap(message))
                continue
            if isinstance(message, p.HelloAck):
                self.identity = message
            elif isinstance(message, p.Nack):
                self.stats.nacks += 1
                self.stats.last_nack = _nack_text(message)
            events.append(message)
        self._fold_decoder_counts()
        return events

    def _unwrap(self, sample: p.Sample) -> LinkSample:
        raw_time, raw_seq = sample.rig_time_us, sample.sample_seq
        lost = 0
        if self._last_raw is not None and self._last is not None:
            last_raw_time, last_raw_seq = self._last_raw
            seq_step = (raw_seq - last_raw_seq) % _SEQ_WRAP
            time_step = (raw_time - last_raw_time) % _US_WRAP
            if 0 < seq_step < _SEQ_WRAP // 2:
                # Same rig session: both counters moved forward (possibly across a wrap).
                self._seq_offset += _SEQ_WRAP if raw_seq < last_raw_seq else 0
                self._time_offset_us += _US_WRAP if raw_time < last_raw_time else 0
                lost = seq_step - 1
            else:
                # The counter stood still or went back: the rig rebooted. Continue the
                # unwrapped time line just after the last sample; nothing known was lost.
                self.stats.rig_restarts += 1
                last_time, last_seq = self._last
                self._seq_offset = last_seq + 1 - raw_seq
                self._time_offset_us = last_time + max(time_step, 1) - raw_time \
                    if time_step < _US_WRAP // 2 else last_time + 1 - raw_time
        self._last_raw = (raw_time, raw_seq)
        time_us, seq = raw_time + self._time_offset_us, raw_seq + self._seq_offset
        self._last = (time_us, seq)
        self.stats.samples += 1
        self.stats.lost_samples += lost
        return LinkSample(time_us * 1e-6, seq, lost, sample)


def _nack_text(nack: p.Nack) -> str:
    try:
        code = p.NackCode(nack.code).name
    except ValueError:
        code = f'code {nack.code}'
    try:
        kind = p.FrameType(nack.acked_type).name
    except ValueError:
        kind = f'type {nack.acked_type:#x}'
    return f'rig rejected {kind} #{nack.acked_seq}: {code}'
