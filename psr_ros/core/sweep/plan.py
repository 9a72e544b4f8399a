"""Tailplane schedules: quasi-static sweeps (settle, ramp, dwell, optionally ramp back) and
damping-dwell plans (levels held while doublets are superposed).

A `SweepPlan` is a pure function of time since the sweep started (rig time, s): the sweep
node evaluates it on every rig sample, so the schedule follows rig time exactly, whatever the
emulator's time scale or the executor's load. Deflections in rad, rates in rad/s.

A damping-dwell plan (``SweepRequest.dwell_delta_e``) settles at ``delta_e_start``, then for
each level in order ramps there at ``rate``, holds ``spacing`` and repeats
``doublets_per_dwell`` times a doublet (level + amplitude for ``half_period``, level -
amplitude for ``half_period``) followed by ``spacing`` of free response at the level
(``psr_ros.core.rig.config.DampingDwellsConfig``); it ends with a ramp to ``delta_e_end``.
Every point carries the index of its level and doublet, so the status tells the analysis which
response is which.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from psr_ros.core.rig.config import DampingDwellsConfig



class SweepState(StrEnum):
    """The states of a sweep run, as SweepStatus.state and the RunSweep feedback carry them."""

    IDLE = 'idle'
    SETTLING = 'settling'
    RAMPING = 'ramping'
    DWELLING = 'dwelling'
    DOUBLET = 'doublet'
    FREE_RESPONSE = 'free_response'
    HOLDING = 'holding'      # rig samples stopped; the run waits for them
    DONE = 'done'
    ABORTED = 'aborted'

    @property
    def running(self) -> bool:
        """A run is under way (its plan commands the tailplane or waits to)."""
        return self not in (SweepState.IDLE, SweepState.DONE, SweepState.ABORTED)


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
        dwell_delta_e: Levels of a damping-dwell plan, in order, rad; empty: a sweep. The
            plan ramps between them at ``rate`` and ends at ``delta_e_end``.
        doublets: Doublets superposed at each level (required with ``dwell_delta_e``).
    """

    delta_e_start: float
    delta_e_end: float
    rate: float
    settle_time: float = 0.0
    round_trip: bool = False
    dwell_deflections: tuple[float, ...] = ()
    dwell_time: float = 0.0
    dwell_delta_e: tuple[float, ...] = ()
    doublets: DampingDwellsConfig | None = None

    @property
    def is_dwell_plan(self) -> bool:
        """Whether this is a damping-dwell plan rather than a sweep."""
        return bool(self.dwell_delta_e)


@dataclass(frozen=True)
class Segment:
    """One piece of the schedule: a hold (rate 0), a linear ramp or a doublet.

    A doublet holds ``delta_e_from + amplitude`` for the first half of its duration and
    ``delta_e_from - amplitude`` for the second; ``dwell`` and ``doublet`` index the level and
    the doublet of a damping-dwell plan (-1 outside one).
    """

    state: SweepState
    t_start: float
    duration: float
    delta_e_from: float
    delta_e_to: float
    direction: int
    amplitude: float = 0.0
    dwell: int = -1
    doublet: int = -1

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
        target: Deflection at the end of the current leg, rad (a dwell plan: the level).
        progress: Fraction of the whole schedule elapsed, 0..1.
        dwell: Index of the level of a damping-dwell plan (-1: none, e.g. the first settle).
        doublet: Index of the doublet at that level (-1: none yet, or between levels).
    """

    delta_e: float
    state: SweepState
    direction: int
    target: float
    progress: float
    dwell: int = -1
    doublet: int = -1


def _check(request: SweepRequest) -> None:
    values = (request.delta_e_start, request.delta_e_end, request.rate, request.settle_time,
              request.dwell_time, *request.dwell_deflections)
    if not all(math.isfinite(v) for v in values):
        raise ValueError('sweep request: every value must be finite')
    if request.rate <= 0:
        raise ValueError(f'sweep request: rate must be > 0 rad/s, got {request.rate}')
    if request.settle_time < 0 or request.dwell_time < 0:
        raise ValueError('sweep request: settle_time and dwell_time must be >= 0 s')
    if request.is_dwell_plan:
        if not all(math.isfinite(v) for v in request.dwell_delta_e):
            raise ValueError('dwell plan: every dwell_delta_e level must be finite')
        if request.doublets is None:
            raise ValueError('dwell plan: no doublets given (the rig config needs a '
                             'damping_dwells: section)')
        if request.round_trip or request.dwell_deflections:
            raise ValueError('dwell plan: round_trip and dwell_deflections belong to sweeps; '
                             'list the levels in dwell_delta_e instead')
        return
    if request.delta_e_start == request.delta_e_end:
        raise ValueError('sweep request: delta_e_start equals delta_e_end; nothing to sweep')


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
            segments.append(Segment(SweepState.SETTLING, t, request.settle_time,
                                    request.delta_e_start, request.delta_e_start, 0))
            t += request.settle_time
        if request.is_dwell_plan:
            t = self._dwells(segments, t)
        else:
            legs = [(request.delta_e_start, request.delta_e_end)]
            if request.round_trip:
                legs.append((request.delta_e_end, request.delta_e_start))
            for leg_from, leg_to in legs:
                t = self._leg(segments, t, leg_from, leg_to)
        self.segments: tuple[Segment, ...] = tuple(segments)
        self.duration = t

    def _dwells(self, segments: list[Segment], t: float) -> float:
        request = self.request
        spec = request.doublets
        assert spec is not None
        position = request.delta_e_start

        def ramp(to: float, dwell: int) -> float:
            nonlocal position
            if to == position:
                return t
            duration = abs(to - position) / request.rate
            segments.append(Segment(SweepState.RAMPING, t, duration, position, to,
                                    1 if to > position else -1, dwell=dwell))
            position = to
            return t + duration

        for i, level in enumerate(request.dwell_delta_e):
            t = ramp(level, i)
            segments.append(Segment(SweepState.DWELLING, t, spec.spacing, level, level, 0, dwell=i))
            t += spec.spacing
            for k in range(spec.doublets_per_dwell):
                segments.append(Segment(SweepState.DOUBLET, t, 2.0 * spec.half_period, level,
                                        level, 0, amplitude=spec.amplitude, dwell=i,
                                        doublet=k))
                t += 2.0 * spec.half_period
                segments.append(Segment(SweepState.FREE_RESPONSE, t, spec.spacing, level, level, 0,
                                        dwell=i, doublet=k))
                t += spec.spacing
        return ramp(request.delta_e_end, -1)

    def _leg(self, segments: list[Segment], t: float, leg_from: float, leg_to: float) -> float:
        request = self.request
        direction = 1 if leg_to > leg_from else -1
        stops = sorted((d for d in request.dwell_deflections
                        if min(leg_from, leg_to) < d < max(leg_from, leg_to)),
                       key=lambda d: direction * d)
        position = leg_from
        for stop in [*stops, leg_to]:
            duration = abs(stop - position) / request.rate
            segments.append(Segment(SweepState.RAMPING, t, duration, position, stop, direction))
            t += duration
            position = stop
            if stop != leg_to and request.dwell_time > 0:
                segments.append(Segment(SweepState.DWELLING, t, request.dwell_time, stop, stop, 0))
                t += request.dwell_time
        return t

    def at(self, t: float) -> PlanPoint:
        """The schedule `t` seconds after the start (clamped to the schedule)."""
        if t >= self.duration:
            end = self.segments[-1].delta_e_to
            return PlanPoint(end, SweepState.DONE, 0, end, 1.0)
        t = max(t, 0.0)
        for segment in self.segments:
            if t < segment.t_end:
                fraction = (t - segment.t_start) / segment.duration if segment.duration else 1.0
                if segment.state == SweepState.DOUBLET:
                    sign = 1.0 if fraction < 0.5 else -1.0
                    delta_e = segment.delta_e_from + sign * segment.amplitude
                else:
                    delta_e = segment.delta_e_from + fraction * (segment.delta_e_to
                                                                 - segment.delta_e_from)
                leg_end = self._leg_end(segment)
                return PlanPoint(delta_e, segment.state, segment.direction, leg_end,
                                 t / self.duration, segment.dwell, segment.doublet)
        raise AssertionError('unreachable: t < duration lies in a segment')

    def _leg_end(self, segment: Segment) -> float:
        request = self.request
        if segment.state == SweepState.SETTLING:
            return request.delta_e_start
        if request.is_dwell_plan:
            return segment.delta_e_to
        index = self.segments.index(segment)
        for later in self.segments[index:]:
            if later.state == SweepState.RAMPING and later.delta_e_to in (request.delta_e_end,
                                                               request.delta_e_start):
                return later.delta_e_to
        return request.delta_e_end

    def extremes(self) -> tuple[float, float]:
        """Lowest and highest deflection the plan commands, rad (doublets included)."""
        values: Sequence[float] = [s.delta_e_from for s in self.segments] + \
            [s.delta_e_to for s in self.segments] + \
            [s.delta_e_from + sign * s.amplitude for s in self.segments
             if s.state == SweepState.DOUBLET for sign in (-1.0, 1.0)]
        return min(values), max(values)
