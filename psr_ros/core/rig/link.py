"""Host side of the rig link: frames in, checked samples out, host frames encoded.

Transport-free: the DAQ driver reads bytes from its serial port and feeds them to
`RigLink.receive`, which returns the samples and rig replies they complete, in stream order
(so a reply is seen exactly between the samples sent before and after it). The
link unwraps the rig's 32-bit microsecond clock and sample counter, counts lost samples and
every decoder rejection, keeps the rig's own STATUS counters, and remembers the rig's identity
from HELLO_ACK. A sample whose counter is not ahead of the last one (a duplicated or reordered
frame) is dropped and counted, never renumbered; only a run of RESTART_RUN such samples that
count up among themselves means the rig restarted.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from psr_ros.core.rig import protocol as p

_US_WRAP = 1 << 32
_SEQ_WRAP = 1 << 32
RESTART_RUN = 3
"""Consecutive samples behind the last one, counting up, that mean the rig restarted."""


class LinkState(StrEnum):
    """The host's view of the serial link, as the driver's diagnostics report it."""

    UNCONFIGURED = 'unconfigured'   # no port opened (a managed driver before configure)
    CONNECTING = 'connecting'
    CONNECTED = 'connected'         # port open, no sample yet
    STREAMING = 'streaming'
    DISCONNECTED = 'disconnected'   # port lost or not openable; reopening with backoff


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
        bad_version: Candidate frames of another protocol version.
        unknown_type: Candidate frames of an unknown type.
        bad_length: Candidate frames whose length does not fit their type.
        oversize: Candidate frames longer than the protocol allows.
        resyncs: Times the decoder lost frame lock.
        discarded_bytes: Bytes skipped while resynchronising.
        duplicates: Samples dropped because their counter equalled the last one.
        reordered: Samples dropped because their counter was behind the last one.
        nacks: Host frames the rig rejected.
        reconnects: Times the stream was restarted after a link loss.
        rig_restarts: Times the rig's clock or counter went backwards (it rebooted).
        rig_status: Status bits of the rig's latest STATUS frame, or None before one.
        rig_rx_frames_ok: Valid host frames the rig reports (its STATUS frame).
        rig_rx_crc_errors: Host frames the rig discarded as corrupt (its STATUS frame).
        last_nack: Text of the most recent rejection.
    """

    samples: int = 0
    lost_samples: int = 0
    crc_errors: int = 0
    bad_version: int = 0
    unknown_type: int = 0
    bad_length: int = 0
    oversize: int = 0
    resyncs: int = 0
    discarded_bytes: int = 0
    duplicates: int = 0
    reordered: int = 0
    nacks: int = 0
    reconnects: int = 0
    rig_restarts: int = 0
    rig_status: int | None = None
    rig_rx_frames_ok: int = 0
    rig_rx_crc_errors: int = 0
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
        self._behind: list[tuple[int, int]] = []        # raw samples behind _last_raw, in turn
        self._new_stream = True   # the next sample opens a stream (start or reconnect)

    def reset_stream(self) -> None:
        """Forget partial frames after a reconnect; counters and the time base stay."""
        self._fold_decoder_counts()
        self.decoder = p.FrameDecoder()
        self._folded = p.DecoderStats()
        self.stats.reconnects += 1
        self.identity = None
        self._behind.clear()
        self._new_stream = True

    def _fold_decoder_counts(self) -> None:
        now, before, stats = self.decoder.stats, self._folded, self.stats
        stats.crc_errors += now.crc_errors - before.crc_errors
        stats.bad_version += now.bad_version - before.bad_version
        stats.unknown_type += now.unknown_type - before.unknown_type
        stats.bad_length += now.bad_length - before.bad_length
        stats.oversize += now.oversize - before.oversize
        stats.resyncs += now.resyncs - before.resyncs
        stats.discarded_bytes += now.bytes_discarded - before.bytes_discarded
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
                linked = self._unwrap(message)
                if linked is not None:
                    events.append(linked)
                continue
            if isinstance(message, p.HelloAck):
                self.identity = message
            elif isinstance(message, p.StatusReport):
                self.stats.rig_status = message.status
                self.stats.rig_rx_frames_ok = message.rx_frames_ok
                self.stats.rig_rx_crc_errors = message.rx_crc_errors
            elif isinstance(message, p.Nack):
                self.stats.nacks += 1
                self.stats.last_nack = _nack_text(message)
            events.append(message)
        self._fold_decoder_counts()
        return events

    def _unwrap(self, sample: p.Sample) -> LinkSample | None:
        raw_time, raw_seq = sample.rig_time_us, sample.sample_seq
        lost = 0
        if self._last_raw is not None and self._last is not None:
            last_raw_time, last_raw_seq = self._last_raw
            seq_step = (raw_seq - last_raw_seq) % _SEQ_WRAP
            if 0 < seq_step < _SEQ_WRAP // 2:
                # Same rig session: both counters moved forward (possibly across a wrap).
                self._seq_offset += _SEQ_WRAP if raw_seq < last_raw_seq else 0
                self._time_offset_us += _US_WRAP if raw_time < last_raw_time else 0
                lost = seq_step - 1
                self._behind.clear()
            elif self._new_stream or self._restarted(raw_time, raw_seq):
                # The counter went back at the start of a stream, or stays back: the rig
                # rebooted. Continue the unwrapped time line just after the last sample.
                self.stats.rig_restarts += 1
                self._behind.clear()
                time_step = (raw_time - last_raw_time) % _US_WRAP
                last_time, last_seq = self._last
                self._seq_offset = last_seq + 1 - raw_seq
                self._time_offset_us = last_time + max(time_step, 1) - raw_time \
                    if time_step < _US_WRAP // 2 else last_time + 1 - raw_time
            else:
                # A duplicated or reordered frame: its sample was published already or is
                # out of turn; renumbering it would invent a sample.
                if seq_step == 0:
                    self.stats.duplicates += 1
                else:
                    self.stats.reordered += 1
                return None
        self._new_stream = False
        self._last_raw = (raw_time, raw_seq)
        time_us, seq = raw_time + self._time_offset_us, raw_seq + self._seq_offset
        self._last = (time_us, seq)
        self.stats.samples += 1
        self.stats.lost_samples += lost
        return LinkSample(time_us * 1e-6, seq, lost, sample)

    def _restarted(self, raw_time: int, raw_seq: int) -> bool:
        """Whether this sample, behind the last one, completes a run that counts up anew."""
        if self._behind and not 0 < (raw_seq - self._behind[-1][1]) % _SEQ_WRAP < _SEQ_WRAP // 2:
            self._behind.clear()
        self._behind.append((raw_time, raw_seq))
        if len(self._behind) < RESTART_RUN:
            return False
        # Re-anchor at the run's last sample. The earlier ones were counted as reordered and
        # dropped; they were real samples of the new session, so they count as lost instead.
        self.stats.reordered -= RESTART_RUN - 1
        self.stats.lost_samples += RESTART_RUN - 1
        return True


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
