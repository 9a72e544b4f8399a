"""Rig clock → host clock: ROS-time stamps for samples that carry the rig's own time.

The rig stamps each sample with its own clock (rig seconds since the link first saw it); the
host sees the sample some transport latency later. `RigClockMapping` estimates the line
host = offset + slope · rig under the lower envelope of the arrivals (the latency is never
negative and its minimum is the transport floor), as in Moon, Skelly & Towsley, "Estimation
and removal of clock skew from network delay measurements": the line that minimises the sum
of the arrivals' heights above it while staying under all of them. The slope absorbs the rig
oscillator's drift, and the time scale of an emulator running faster than real time.

The stamps it hands out are continuous (a refit is blended in over one refit interval, so the
mapping never jumps) and strictly increasing.
`RigTimeMap` is the client side: from the (rig time, stamp) pairs of received samples, the
ROS time at which a future rig time will come, so a node can schedule a command at a rig edge.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

NS = 1_000_000_000


@dataclass(frozen=True)
class ClockMappingStatus:
    """How well the mapping fits, for diagnostics.

    Attributes:
        fitted: True once a line has been fitted to at least two arrival bins.
        slope: Host seconds per rig second (1 on hardware; 1/time scale on a fast emulator).
        drift_ppm: ``(slope - 1) · 1e6``.
        envelope_residual_ms: RMS height of the window's lower-envelope points above the
            line: how far the arrivals' floor is from a straight line.
        latency_p50_ms: Median arrival minus stamp over the last arrivals, ms.
        latency_max_ms: Largest arrival minus stamp over the last arrivals, ms.
        resets: Times the mapping restarted (rig clock went backwards or jumped).
        points: Lower-envelope points in the window.
    """

    fitted: bool
    slope: float
    drift_ppm: float
    envelope_residual_ms: float
    latency_p50_ms: float
    latency_max_ms: float
    resets: int
    points: int


class RigClockMapping:
    """Continuous, monotonic rig-time → host-time mapping fitted to frame arrivals.

    Feed every sample in order with :meth:`stamp` (rig time and host arrival time). Commands
    stamped in host time are mapped back with a `RigTimeMap` of the published stamps.

    Args:
        window: Rig seconds of arrivals the line is fitted to.
        refit_interval: Rig seconds between refits; a new line is blended in over as long.
        bin_width: Rig seconds per lower-envelope bin (the lowest arrival of each is kept).
        reset_threshold: Host seconds an arrival may lie below the mapping (or the rig clock
            move backwards) before the mapping restarts from that arrival; arrivals as far
            above it for ``reset_persistence`` rig seconds restart it too (the rig clock
            stood still while the host's ran on: a reboot, a link outage), while a shorter
            excursion is a host stall and leaves the mapping alone.
        reset_persistence: Rig seconds, see ``reset_threshold``.
    """

    def __init__(self, window: float = 20.0, refit_interval: float = 0.5,
                 bin_width: float = 0.05, reset_threshold: float = 0.5,
                 reset_persistence: float = 1.0) -> None:
        if not (window > 0 and refit_interval > 0 and bin_width > 0 and reset_threshold > 0):
            raise ValueError('window, refit_interval, bin_width and reset_threshold must be > 0')
        self.window = window
        self.refit_interval = refit_interval
        self.bin_width = bin_width
        self.reset_threshold = reset_threshold
        self.reset_persistence = reset_persistence
        self.resets = 0
        self._base_ns: int | None = None   # host ns of the first arrival: keeps floats small
        self._bins: dict[int, tuple[float, float]] = {}  # bin -> (rig s, host s since base)
        self._latencies: deque[float] = deque(maxlen=2000)
        self._clear()

    def _clear(self) -> None:
        self._bins.clear()
        self._slope = 1.0
        self._fitted = False
        self._residual = math.nan
        # The output segment: y(r) = y0 + slope_out · (r - r0) until r_end, then the line.
        self._line = (0.0, 0.0, 1.0)        # (r, y, slope) of the current fitted line
        self._segment = (0.0, 0.0, 1.0)     # (r0, y0, slope) of the blend in force
        self._segment_end = -math.inf
        self._next_refit = -math.inf
        self._last_rig = -math.inf
        self._last_host = -math.inf         # last stamp handed out, host s since base
        self._late_since = math.inf         # rig time since when arrivals are all far late
        self._started = False

    # -- fitting -------------------------------------------------------------------------------

    def _host_s(self, host_ns: int) -> float:
        if self._base_ns is None:
            self._base_ns = host_ns
        return (host_ns - self._base_ns) / NS

    def _mapped(self, rig: float) -> float:
        r0, y0, slope = self._segment if rig < self._segment_end else self._line
        return y0 + slope * (rig - r0)

    def _observe(self, rig: float, host: float) -> None:
        key = math.floor(rig / self.bin_width)
        best = self._bins.get(key)
        # Within a bin the point lowest under the current slope is the envelope's.
        if best is None or host - self._slope * rig < best[1] - self._slope * best[0]:
            self._bins[key] = (rig, host)

    def _refit(self, rig_now: float) -> None:
        oldest = math.floor((rig_now - self.window) / self.bin_width)
        for key in [k for k in self._bins if k < oldest]:
            del self._bins[key]
        pts = np.array(sorted(self._bins.values()))
        # Samples that came in one read share its arrival, and only the read's last sample
        # was waiting for it: an earlier one that stands for its bin would put a flat step
        # under the envelope, and a line fitted on it stops the stamps.
        if len(pts):
            pts = pts[np.append(pts[1:, 1] != pts[:-1, 1], True)]
        if len(pts) < 2:
            return
        offset, slope = _lower_envelope_line(pts[:, 0], pts[:, 1])
        if not slope > 0.0:
            return   # the host clock stepped back under the window: keep the line in force
        self._residual = float(np.sqrt(np.mean((pts[:, 1] - offset - slope * pts[:, 0]) ** 2)))
        self._slope, self._fitted = slope, True
        # Blend: from the last stamp handed out to the new line one interval ahead.
        if self._last_rig > -math.inf:
            r_now, y_now = self._last_rig, self._last_host
        else:
            r_now, y_now = rig_now, self._mapped(rig_now)
        r_end = rig_now + self.refit_interval
        y_end = offset + slope * r_end
        self._segment = (r_now, y_now, (y_end - y_now) / (r_end - r_now))
        self._segment_end = r_end
        self._line = (r_end, y_end, slope)

    def _restart(self, rig: float, host: float) -> None:
        self._clear()
        self._line = (rig, host, 1.0)
        self._segment_end = -math.inf
        self._started = True

    # -- public --------------------------------------------------------------------------------

    def stamp(self, rig_time: float, arrival_ns: int) -> int:
        """The host-clock stamp (ns) of a sample taken at ``rig_time``, arrived ``arrival_ns``.

        Call once per sample, in stream order. The result is strictly greater than the
        previous one; it lies under the arrivals' envelope, so before the arrival, except
        while a change in the transport floor is being blended in.
        """
        host = self._host_s(arrival_ns)
        late = self._started and host - self._mapped(rig_time) > self.reset_threshold
        self._late_since = min(self._late_since, rig_time) if late else math.inf
        if not self._started:
            self._restart(rig_time, host)
        elif (rig_time <= self._last_rig
              or (self._fitted and self._mapped(rig_time) - host > self.reset_threshold)
              or rig_time - self._late_since >= self.reset_persistence):
            # The rig clock went backwards (a reboot) or the arrivals dropped far under the
            # line (the rig clock jumped ahead): start over from this arrival.
            self.resets += 1
            last_host = self._last_host
            self._restart(rig_time, host)
            self._last_host = last_host
        self._observe(rig_time, host)
        if rig_time >= self._next_refit:
            self._refit(rig_time)
            self._next_refit = rig_time + self.refit_interval
        # On the continuous mapping, only ever forward. Until a line is fitted the guess may
        # run ahead of the arrivals (an emulator's time scale): hold it to them. After that,
        # no clamp: it would freeze the stamps for a while when the transport floor drops,
        # and stamps that bend break the agreement of a sender scheduling ahead.
        value = self._mapped(rig_time)
        if not self._fitted:
            value = min(value, host)
        value = max(value, self._last_host + 1e-9)
        self._last_rig, self._last_host = rig_time, value
        self._latencies.append(host - value)
        assert self._base_ns is not None
        return self._base_ns + round(value * NS)

    def status(self) -> ClockMappingStatus:
        """The fit's slope, residual and recent latencies."""
        lat = np.array(self._latencies) * 1e3
        return ClockMappingStatus(
            fitted=self._fitted, slope=self._slope, drift_ppm=(self._slope - 1.0) * 1e6,
            envelope_residual_ms=self._residual * 1e3,
            latency_p50_ms=float(np.median(lat)) if lat.size else math.nan,
            latency_max_ms=float(lat.max()) if lat.size else math.nan,
            resets=self.resets, points=len(self._bins))


def _lower_envelope_line(rig: np.ndarray, host: np.ndarray) -> tuple[float, float]:
    """Offset and slope of the line under all points that minimises their summed heights.

    The optimum is an edge of the lower convex hull: the one spanning the points' mean rig
    time (the objective's gradient along the hull changes sign there).
    """
    hull: list[int] = []
    for i in range(len(rig)):   # Andrew's monotone chain, lower half; rig is sorted
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = ((rig[b] - rig[a]) * (host[i] - host[a])
                     - (host[b] - host[a]) * (rig[i] - rig[a]))
            if cross > 0:
                break
            hull.pop()
        hull.append(i)
    mean_rig = float(np.mean(rig))
    for a, b in zip(hull[:-1], hull[1:]):
        if rig[b] >= mean_rig:
            slope = (host[b] - host[a]) / (rig[b] - rig[a])
            return float(host[a] - slope * rig[a]), float(slope)
    a, b = hull[-2], hull[-1]
    slope = (host[b] - host[a]) / (rig[b] - rig[a])
    return float(host[a] - slope * rig[a]), float(slope)


class RigTimeMap:
    """ROS time of a future rig time, from the (rig_stamp, header.stamp) pairs of samples.

    The driver's stamps follow a line in rig time between refits; the line through a pair a
    few seconds old and the newest pair predicts the stamp of a rig time a little ahead to
    well under a sample period.

    Args:
        span: Rig seconds between the two pairs the slope is taken from.
    """

    def __init__(self, span: float = 2.0) -> None:
        self.span = span
        self._pairs: deque[tuple[float, int]] = deque()

    def add(self, rig_time: float, stamp_ns: int) -> None:
        """Record one sample's rig time (s) and header stamp (ns)."""
        if self._pairs and rig_time <= self._pairs[-1][0]:
            self._pairs.clear()   # the rig restarted: its old pairs map another clock
        self._pairs.append((rig_time, stamp_ns))
        while len(self._pairs) > 2 and rig_time - self._pairs[1][0] >= self.span:
            self._pairs.popleft()

    @property
    def ready(self) -> bool:
        """True once a sample has been seen."""
        return bool(self._pairs)

    def settled(self, tolerance: float = 5e-4) -> bool:
        """True once the pairs span ``span`` and lie on one line to ``tolerance`` (s).

        The driver's stamps settle on their line within a few refits of the stream's start
        (the first fit, then its blend); a sender that schedules an edge before that maps it
        through a line that is still moving, and the edge lands tens of ms off.
        """
        if len(self._pairs) < 5 or self._pairs[-1][0] - self._pairs[0][0] < self.span:
            return False
        (r0, t0), (r1, t1) = self._pairs[0], self._pairs[-1]
        slope = (t1 - t0) / (r1 - r0)
        n = len(self._pairs)
        return all(abs(t0 + (self._pairs[k][0] - r0) * slope - self._pairs[k][1])
                   <= tolerance * NS for k in (n // 4, n // 2, 3 * n // 4))

    def _line(self) -> tuple[float, int, float]:
        if not self._pairs:
            raise ValueError('no sample seen yet: the rig clock is unknown')
        r1, t1 = self._pairs[-1]
        r0, t0 = self._pairs[0]
        slope = (t1 - t0) / NS / (r1 - r0) if r1 > r0 and t1 > t0 else 1.0
        return r1, t1, slope

    def ros_ns(self, rig_time: float) -> int:
        """The header stamp (ns) the driver gives rig time ``rig_time``."""
        r1, t1, slope = self._line()
        return t1 + round((rig_time - r1) * slope * NS)

    def rig_time(self, ros_ns: int) -> float:
        """The rig time of header stamp ``ros_ns``: the inverse of :meth:`ros_ns`.

        The driver schedules a stamped command with it, fed with the pairs it published, so
        a sender predicting with :meth:`ros_ns` from the same samples lands on the same rig
        sample, however the mapping's refits bend the stamps meanwhile.
        """
        r1, t1, slope = self._line()
        return r1 + (ros_ns - t1) / NS / slope
