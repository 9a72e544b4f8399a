"""Rig frames missing from a stream of serialized RigSamples, counted as they are recorded.

The rig numbers its frames (``seq``), so a recorder can tell, without deserializing anything,
how many frames never reached it. The driver sets ``STATUS_SEQ_GAP`` on the first sample after
frames it did not receive from the rig, which tells the two places a frame can be lost apart:
on the rig link (before the driver), or between the driver and the recorder (a subscriber
that could not keep up, or a publisher whose queue overflowed). A gap that ends at a sample
the driver flagged is counted as lost on the link; this undercounts the link's share when
the flagged sample is itself lost on the way to the recorder.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

from psr_ros.core.bag.columns import fixed_layout_codec
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ['SampleLoss', 'SampleLossCounter']

_UINT32 = struct.Struct('<I')
_UINT16 = struct.Struct('<H')


@dataclass(frozen=True)
class SampleLoss:
    """Frames counted by a :class:`SampleLossCounter`.

    Attributes:
        received: Samples seen.
        lost: Frames missing between consecutive samples (gaps in ``seq``).
        lost_on_link: The part of ``lost`` in gaps the driver flagged (lost before it).
        restarts: Times ``seq`` did not increase (a rig restart, or a reordered sample);
            no frames are counted across one.
        unreadable: Payloads that are no RigSample (not counted in ``received``).
    """

    received: int = 0
    lost: int = 0
    lost_on_link: int = 0
    restarts: int = 0
    unreadable: int = 0

    @property
    def lost_after_link(self) -> int:
        """Frames the driver received that did not reach the counter."""
        return self.lost - self.lost_on_link

    @property
    def lost_fraction(self) -> float:
        """Lost frames over the frames the rig sent (0 when nothing was seen)."""
        sent = self.received + self.lost
        return self.lost / sent if sent else 0.0

    def __add__(self, other: SampleLoss) -> SampleLoss:
        """The counts of two streams together."""
        return SampleLoss(self.received + other.received, self.lost + other.lost,
                          self.lost_on_link + other.lost_on_link, self.restarts + other.restarts,
                          self.unreadable + other.unreadable)

    def since(self, earlier: SampleLoss) -> SampleLoss:
        """The counts between an earlier reading of the same counter and this one."""
        return SampleLoss(self.received - earlier.received, self.lost - earlier.lost,
                          self.lost_on_link - earlier.lost_on_link,
                          self.restarts - earlier.restarts, self.unreadable - earlier.unreadable)


class SampleLossCounter:
    """Counts the frames missing from serialized RigSample payloads fed in arrival order.

    ``add`` reads ``seq`` and ``status`` at their fixed CDR offsets (a few microseconds a
    message); a payload without a fixed layout (another encapsulation) is deserialized, and
    one that is no RigSample at all is counted as unreadable: counting never stops a recording.

    Args:
        store: Type store with the RigSample definition (default: psr_interfaces').
    """

    def __init__(self, store: Typestore | None = None) -> None:
        store = store or psr_typestore()
        self._codec = fixed_layout_codec(store, RIG_SAMPLE)
        constants = {name: value for name, _, value in store.fielddefs[RIG_SAMPLE][0]}
        self._seq_gap_bit = int(constants['STATUS_SEQ_GAP'])
        self._last_seq: int | None = None
        self._received = self._lost = self._lost_on_link = self._restarts = 0
        self._unreadable = 0

    @property
    def counts(self) -> SampleLoss:
        """The counts so far."""
        return SampleLoss(self._received, self._lost, self._lost_on_link, self._restarts,
                          self._unreadable)

    def forget_last(self) -> None:
        """Start afresh at the next sample: frames skipped meanwhile (a pause) are not lost."""
        self._last_seq = None

    def _fields(self, data: bytes) -> tuple[int, int]:
        offsets = self._codec.payload_offsets(data, ('seq', 'status'))
        if offsets is not None:
            seq_at, status_at = offsets
            return _UINT32.unpack_from(data, seq_at)[0], _UINT16.unpack_from(data, status_at)[0]
        columns = self._codec.decode_one(data)
        return int(columns['seq']), int(columns['status'])

    def add(self, data: bytes) -> None:
        """Count one serialized RigSample."""
        try:
            seq, status = self._fields(data)
        except Exception:  # rosbags' deserializer raises many kinds on a foreign payload
            self._unreadable += 1
            return
        last = self._last_seq
        self._last_seq = seq
        self._received += 1
        if last is None:
            return
        if seq <= last:
            self._restarts += 1
            return
        lost = seq - last - 1
        self._lost += lost
        if status & self._seq_gap_bit:
            self._lost_on_link += lost
