"""The pieces of every node's /diagnostics report, in the manner of diagnostic_updater.

`StatusBuilder` merges checks into one DiagnosticStatus (the worst level wins and its
messages are joined, as diagnostic_updater's ``mergeSummary``); `RigRateMonitor` is the
frequency check of a RigSample stream against the rig config's rate, counted in rig time so
an emulator running faster than real time is not a rate error while a lost sample is;
`CounterWatch` turns a rise of an error counter between two reports into a WARN.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

# DiagnosticStatus levels as ints (rclpy's constants are one-byte bytes).
OK, WARN, ERROR, STALE = (int.from_bytes(level, 'little') for level in (
    DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE))
RATE_TOLERANCE = 0.1
"""Relative band around the configured sample rate inside which the rate is OK."""


class StatusBuilder:
    """One DiagnosticStatus assembled from several checks."""

    def __init__(self, name: str, hardware_id: str) -> None:
        self.name, self.hardware_id = name, hardware_id
        self.level = OK
        self._messages: list[str] = []
        self.values: list[tuple[str, object]] = []

    def summary(self, level: int | bytes, message: str) -> None:
        """Merge one check: a worse level replaces the message, an equal one is appended."""
        level = int.from_bytes(level, 'little') if isinstance(level, bytes) else int(level)
        if level > self.level:
            self.level, self._messages = level, [message]
        elif level == self.level and message:
            self._messages.append(message)

    def add(self, key: str, value: object) -> None:
        self.values.append((key, value))

    def extend(self, values: Iterable[tuple[str, object]]) -> None:
        self.values.extend(values)

    @property
    def message(self) -> str:
        return '; '.join(m for m in self._messages if m)

    def array(self, node: Node) -> DiagnosticArray:
        """The report as a DiagnosticArray stamped with the node's clock."""
        status = DiagnosticStatus(level=bytes([self.level]), name=self.name,
                                  hardware_id=self.hardware_id, message=self.message,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in self.values])
        array = DiagnosticArray(status=[status])
        array.header.stamp = node.get_clock().now().to_msg()
        return array


class RigRateMonitor:
    """Samples per rig second over one report period, against the configured rate.

    Args:
        configured_hz: The rig config's sample rate.
        tolerance: Relative band of an OK rate (diagnostic_updater's min/max frequency).
    """

    def __init__(self, configured_hz: float, tolerance: float = RATE_TOLERANCE) -> None:
        self.configured_hz, self.tolerance = configured_hz, tolerance
        self._count = 0
        self._period_start_rig: float | None = None   # last rig time of the previous period
        self._last_rig: float | None = None

    def tick(self, rig_time: float) -> None:
        """Count one sample taken at ``rig_time`` (s)."""
        if self._last_rig is not None and rig_time < self._last_rig:
            self._period_start_rig = None    # the rig restarted: count from here
        if self._period_start_rig is None:
            self._period_start_rig = rig_time
            self._count = 0
        else:
            self._count += 1
        self._last_rig = rig_time

    def check(self, status: StatusBuilder) -> float:
        """Merge the frequency check into ``status``; return the rate (Hz of rig time, or nan).

        Closes the period: the next one counts from the last sample seen.
        """
        count, start, last = self._count, self._period_start_rig, self._last_rig
        self._count, self._period_start_rig = 0, last
        low = self.configured_hz * (1.0 - self.tolerance)
        high = self.configured_hz * (1.0 + self.tolerance)
        rate = count / (last - start) if start is not None and last is not None \
            and last > start else math.nan
        status.add('rig_rate_hz', f'{rate:.1f}')
        status.add('rig_rate_expected_hz', f'{self.configured_hz:g} (OK in {low:.4g} to '
                                           f'{high:.4g})')
        if math.isfinite(rate) and not low <= rate <= high:
            status.summary(WARN, f'sample rate {rate:.1f} Hz of rig time, expected '
                                 f'{self.configured_hz:g} Hz ± {self.tolerance:.0%}')
        return rate


class CounterWatch:
    """Which error counters rose since the previous report."""

    def __init__(self, names: Iterable[str]) -> None:
        self.names = tuple(names)
        self._last: dict[str, int] = {}

    def risen(self, counters: Mapping[str, int]) -> list[str]:
        """The watched counters that are higher than at the previous call."""
        risen = [n for n in self.names if counters[n] > self._last.get(n, counters[n])]
        self._last = {n: counters[n] for n in self.names}
        return risen

    def check(self, status: StatusBuilder, counters: Mapping[str, int]) -> list[str]:
        """Merge a WARN naming the risen counters into ``status``; return them."""
        risen = self.risen(counters)
        if risen:
            status.summary(WARN, 'rising: ' + ', '.join(risen))
        return risen
