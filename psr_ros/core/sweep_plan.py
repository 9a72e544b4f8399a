"""Quasi-static tailplane sweep schedules: settle, ramp, dwell, optionally ramp back.

A `SweepPlan` is a pure function of time since the sweep started (rig time, s): the sweep
node evaluates it on every rig sample, so the schedule follows rig time exactly, whatever the
emulator's time scale or the executor's load. Deflections in rad, rates in rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

SETTLING, RAMPING, DWELLING, DONE = 'settling', 'ramping', 'dwelling', 'done'


@dataclass(frozen=True)
class SweepRequest:
    """What a user asks for.

    Attributes:
        delta_e_start: First deflection, rad.
        delta_e_end: Deflection where the (first) ramp ends, rad.
        rate: Ramp rate magnitude, rad/s.
        settle_time: Hold at the start before ramping, s.
        round_trip: Ramp back to the start after reaching the end.
        dwell_deflections: Deflections to hold at on the way (each leg that passes), rad.
        dwell_time: Hold time at each dwell, s.
    """

    delta_e_start: float
    delta_e_end: float
    rate: float
    settle_time: float = 0.0
    round_trip: bool = False
    dwell_deflections: tuple[float, ...] = ()
    dwell_time: float = 0.0


@dataclass(frozen=True)
class Segment:
    """One piece of the schedule: a hold (rate 0) or a linear ramp."""

    state: str
    t_start: float
    duration: float
    delta_e_from: float
    delta_e_to: float
    direction: int

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration


@dataclass(frozen=True)
class PlanPoint:
    """The schedule at one instant.

    Attributes:
        delta_e: Commanded deflection, rad.
        state: settling, ramping, dwelling or done.
        direction: -1 decreasing δe, +1 increasing, 0 holding.
        target: Deflection at the end of the current leg, rad.
        progress: Fraction of the whole schedule elapsed, 0..1.
    """

    delta_e: float
    state: str
    direction: int
    target: float
    progress: float


def _check(request: SweepRequest) -> None:
    values = (request.delta_e_start, request.delta_e_end, request.rate, request.settle_time,
              request.dwell_time, *request.dwell_deflections)
    if not all(math.isfinite(v) for v in values):
        raise ValueError('sweep request: every value must be finite')
    if request.rate <= 0:
        raise ValueError(f'sweep request: rate must be > 0 rad/s, got {request.rate}')
    if request.delta_e_start == request.delta_e_end:
        raise ValueError('sweep request: delta_e_start equals delta_e_end; nothing to sweep')
    if request.settle_time < 0 or request.dwell_time < 0:
        raise ValueError('sweep request: settle_time and dwell_time must be >= 0 s')


class SweepPlan:
    """The schedule of a sweep request.

    Raises:
        ValueError: For a request that cannot be scheduled (the message says why).
    """

    def __init__(self, request: SweepRequest) -> None:
        _check(request)
        self.request = request
        segments: list[Segment] = []
        t = 0.0
        if request.settle_time > 0:
            segments.append(Segment(SETTLING, t, request.settle_time, request.delta_e_start,
                                    request.delta_e_start, 0))
            t += request.settle_time
        legs = [(request.delta_e_start, request.delta_e_end)]
        if request.round_trip:
            legs.append((request.delta_e_end, request.delta_e_start))
        for leg_from, leg_to in legs:
            t = self._leg(segments, t, leg_from, leg_to)
        self.segments: tuple[Segment, ...] = tuple(segments)
        self.duration = t

    def _leg(self, segments: list[Segment], t: float, leg_from: float, leg_to: float) -> float:
        request = self.request
        direction = 1 if leg_to > leg_from else -1
        stops = sorted((d for d in request.dwell_deflections
                        if min(leg_from, leg_to) < d < max(leg_from, leg_to)),
                       key=lambda d: direction * d)
        position = leg_from
        for stop in [*stops, leg_to]:
            duration = abs(stop - position) / request.rate
            segments.append(Segment(RAMPING, t, duration, position, stop, direction))
            t += duration
            position = stop
            if stop != leg_to and request.dwell_time > 0:
                segments.append(Segment(DWELLING, t, request.dwell_time, stop, stop, 0))
                t += request.dwell_time
        return t

    def at(self, t: float) -> PlanPoint:
        """The schedule `t` seconds after the start (clamped to the schedule)."""
        if t >= self.duration:
            end = self.segments[-1].delta_e_to
            return PlanPoint(end, DONE, 0, end, 1.0)
        t = max(t, 0.0)
        for segment in self.segments:
            if t < segment.t_end:
                fraction = (t - segment.t_start) / segment.duration if segment.duration else 1.0
                delta_e = segment.delta_e_from + fraction * (segment.delta_e_to
                                                             - segment.delta_e_from)
                leg_end = self._leg_end(segment)
                return PlanPoint(delta_e, segment.state, segment.direction, leg_end,
                                 t / self.duration)
        raise AssertionError('unreachable: t < duration lies in a segment')

    def _leg_end(self, segment: Segment) -> float:
        request = self.request
        if segment.state == SETTLING:
            return request.delta_e_start
        index = self.segments.index(segment)
        for later in self.segments[index:]:
            if later.state == RAMPING and later.delta_e_to in (request.delta_e_end,
                                                               request.delta_e_start):
                return later.delta_e_to
        return request.delta_e_end

    def extremes(self) -> tuple[float, float]:
        """Lowest and highest deflection the plan commands, rad."""
        values: Sequence[float] = [s.delta_e_from for s in self.segments] + \
            [s.delta_e_to for s in self.segments]
        return min(values), max(values)
