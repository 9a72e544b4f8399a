"""Rig records for the identification: :class:`RigRecord` (θ, γ, η on a uniform time grid),
built from a bag's RigSample columns or loaded from a bag; and :class:`IdentificationError`."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.derivatives.psr2dof import held_input
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.bag.columns import RigSampleColumns

__all__ = ['IdentificationError', 'RigRecord', 'load_record', 'record_from_columns']


class IdentificationError(InputError):
    """A record, option or configuration cannot be identified; the message says the fix."""


@dataclass(frozen=True)
class RigRecord:
    """A measured (or synthetic) rig record on a uniform time grid.

    Attributes:
        t: Sample times, s (uniform).
        theta: Pitch angle θ, rad.
        gamma: Heave angle γ, rad.
        delta_e: Measured tailplane angle η, rad.
        q: Pitch rate, rad/s (optional, used only for the experimental loads).
        gamma_dot: Heave rate, rad/s (optional, likewise).
        source: Where the record came from (bag path or a description).
        t_offset: Time of ``t[0]`` from the start of the source record, s.
        notes: Anything done to the data on loading (resampling, trimming).
    """

    t: NDArray[np.float64]
    theta: NDArray[np.float64]
    gamma: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    q: NDArray[np.float64] | None = None
    gamma_dot: NDArray[np.float64] | None = None
    source: str = ''
    t_offset: float = 0.0
    notes: tuple[str, ...] = ()

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return float(self.t[-1] - self.t[0]) / (self.t.size - 1)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    def window(self, t_start: float = 0.0, t_end: float = 0.0) -> RigRecord:
        """The part between t_start and t_end (s from this record's start; 0, 0 = all).

        Raises:
            IdentificationError: If the window is empty, reversed or outside the record.
        """
        if t_start == 0.0 and t_end == 0.0:
            return self
        span = float(self.t[-1] - self.t[0])
        end = span if t_end == 0.0 else float(t_end)
        if not (math.isfinite(t_start) and math.isfinite(end)) or t_start < 0.0 or end <= t_start:
            raise IdentificationError(
                f'window t_start={t_start} s, t_end={t_end} s is empty or reversed: give '
                f'0 <= t_start < t_end <= {span:.3f} s (0, 0 = the whole record)')
        if t_start >= span or end > span + 0.5 * self.dt:
            raise IdentificationError(
                f'window {t_start}-{end} s lies outside the record, which is {span:.3f} s '
                f'long: give 0 <= t_start < t_end <= {span:.3f} s')
        rel = self.t - self.t[0]
        keep = (rel >= t_start - 1e-9) & (rel <= end + 1e-9)

        def cut(a: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
            return None if a is None else a[keep]

        return replace(self, t=self.t[keep], theta=self.theta[keep], gamma=self.gamma[keep],
                       delta_e=self.delta_e[keep], q=cut(self.q),
                       gamma_dot=cut(self.gamma_dot), t_offset=self.t_offset + t_start)

    def with_bias(self, theta: float = 0.0, gamma: float = 0.0,
                  delta_e: float = 0.0) -> RigRecord:
        """The record with constant biases added to the measured signals, rad."""
        return replace(self, theta=self.theta + theta, gamma=self.gamma + gamma,
                       delta_e=self.delta_e + delta_e)


def record_from_columns(cols: RigSampleColumns, source: str = '') -> RigRecord:
    """Build a record from ``psr_ros.core.bag.columns.RigSampleColumns``.

    Samples with a non-finite θ, γ or η are dropped; a grid that is not uniform within 1 %
    (lost samples) is resampled onto a uniform grid at the median period, and the record's
    ``notes`` say so: the measured motion by linear interpolation, the tailplane angle by
    holding each sample (the rig holds it between samples, and so does the model).

    Args:
        cols: The columns (``stamp_ns`` or ``stamp``, ``theta``, ``gamma``, ``delta_e``,
            ``q``, ``gamma_dot``).
        source: Description of the source (the bag path).

    Returns:
        The record, times from 0 at the first sample.

    Raises:
        IdentificationError: If fewer than 100 usable samples remain.
    """
    stamp_ns = getattr(cols, 'stamp_ns', None)
    if stamp_ns is not None and len(stamp_ns):
        # From the exact integer stamps: float seconds since the epoch keep only ~0.2 µs.
        ns = np.asarray(stamp_ns, dtype=np.int64)
        t = (ns - ns.min()).astype(float) * 1e-9
    else:
        t = np.asarray(cols.stamp, dtype=float)
    arrays = {k: np.asarray(getattr(cols, k), dtype=float)
              for k in ('theta', 'gamma', 'delta_e', 'q', 'gamma_dot')}
    ok = np.isfinite(t) & np.isfinite(arrays['theta']) & np.isfinite(arrays['gamma']) & \
        np.isfinite(arrays['delta_e'])
    notes: list[str] = []
    if not np.all(ok):
        notes.append(f'dropped {int(np.sum(~ok))} samples with non-finite theta/gamma/delta_e')
    t = t[ok]
    arrays = {k: v[ok] for k, v in arrays.items()}
    order = np.argsort(t, kind='stable')
    t = t[order]
    arrays = {k: v[order] for k, v in arrays.items()}
    if t.size < 100:
        raise IdentificationError(
            f'{source or "record"}: only {t.size} usable RigSample messages; a fit needs a '
            f'record of at least 100 samples (seconds of data at the rig rate)')
    t = t - t[0]
    steps = np.diff(t)
    dt = float(np.median(steps))
    if dt <= 0.0:
        raise IdentificationError(f'{source or "record"}: sample stamps do not increase')
    if np.max(np.abs(steps - dt)) > 0.01 * dt:
        n = int(round(t[-1] / dt)) + 1
        grid = np.arange(n) * dt
        arrays = {k: held_input(t, v, grid) if k == 'delta_e' else np.interp(grid, t, v)
                  for k, v in arrays.items()}
        notes.append(f'non-uniform stamps resampled onto a uniform {dt * 1e3:.4g} ms grid')
        t = grid
    return RigRecord(t=t, theta=arrays['theta'], gamma=arrays['gamma'],
                     delta_e=arrays['delta_e'], q=arrays['q'], gamma_dot=arrays['gamma_dot'],
                     source=source, notes=tuple(notes))


def load_record(bag_path: str | Path, t_start: float = 0.0, t_end: float = 0.0,
                topic: str | None = None) -> RigRecord:
    """Read a RigSample topic of a bag into a record, optionally windowed.

    Args:
        bag_path: Bag directory or storage file.
        t_start: Window start, s from the first sample (0, 0 = the whole record).
        t_end: Window end, s from the first sample.
        topic: RigSample topic (default ``/psr/rig/sample`` or the only RigSample topic).

    Returns:
        The record.

    Raises:
        IdentificationError: If the bag is missing or unreadable, has no RigSample topic, or
            the window lies outside the record.
    """
    from psr_ros.core.bag.columns import read_columns
    from psr_ros.core.bag.storage import BagError

    path = Path(bag_path)
    if not path.exists():
        raise IdentificationError(f'bag {path} does not exist: give a recorded bag directory '
                                  f'or .mcap/.db3 file')
    try:
        cols = read_columns(path, topic)
    except BagError as err:
        raise IdentificationError(f'{err}; record /psr/rig/sample (psr_interfaces/msg/'
                                  f'RigSample) to identify from it') from err
    return record_from_columns(cols, str(path)).window(t_start, t_end)
