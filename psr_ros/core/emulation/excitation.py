"""Tailplane impulse excitation and synthetic impulse records of the 2-DOF rig.

The paper's excitation (Gatto 2009, "Application of a pendulum support test rig for aircraft
stability derivative estimation", Sec. III): from trim, a tailplane impulse of ±5..±10 deg
held for 0.2 s, then 20-30 s of free response sampled at 1000 Hz. ``impulse_record`` simulates
such a record with the 2-DOF model (``Psr2DofModel.simulate``), adds white sensor noise and
returns it as a ``RigRecord``; ``write_record_bag`` stores a record as RigSample messages on
``/psr/rig/sample`` so that it can be identified like a recorded run (tests, demonstrations).
The live ``psr rig impulse`` command drives the real graph instead.

Units: SI, angles in rad (``_deg`` arguments in degrees), times in s.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.derivatives.records import RigRecord

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    from psr_ros.core.derivatives.psr2dof import Psr2DofModel

DEFAULT_TOPIC = '/psr/rig/sample'


def impulse_signal(t: ArrayLike, base: float, amplitude: float, start: float = 1.0,
                   duration: float = 0.2) -> NDArray[np.float64]:
    """Square tailplane impulse on a trim value.

    Args:
        t: Sample times, s.
        base: Trim tailplane angle, rad.
        amplitude: Impulse height above the trim, rad (signed).
        start: Impulse start, s.
        duration: Impulse length, s.

    Returns:
        η(t), rad: ``base + amplitude`` for ``start <= t < start + duration``, else ``base``.
    """
    tt = np.asarray(t, dtype=float)
    return np.where((tt >= start) & (tt < start + duration), base + amplitude, base)


def impulse_record(model: Psr2DofModel, *, amplitude_deg: float = 10.0,
                   impulse_duration: float = 0.2, impulse_start: float = 1.0,
                   duration: float = 20.0, rate_hz: float = 1000.0,
                   delay: float | None = None, delta_e_trim: float | None = None,
                   noise_deg: float = 0.05, rate_noise_deg: float = 0.25,
                   delta_e_noise_deg: float = 0.0, seed: int | None = 0,
                   stride: int = 1, source: str = 'synthetic impulse') -> RigRecord:
    """Simulate an emulator-like impulse record with white sensor noise.

    The rig starts at the trim of ``delta_e_trim``; the measured tailplane angle is the square
    impulse (plus optional noise), and the aerodynamics see it after ``delay``.

    Args:
        model: The rig model (its aero values are the truth).
        amplitude_deg: Impulse amplitude, deg.
        impulse_duration: Impulse length, s.
        impulse_start: Impulse start, s.
        duration: Record length, s.
        rate_hz: Sample rate, Hz.
        delay: Transport delay, s (the model's configured delay if None).
        delta_e_trim: Trim tailplane angle, rad (the model's ``delta_e_ref`` if None).
        noise_deg: σ of the white noise on θ and γ, deg (0 for a noise-free record).
        rate_noise_deg: σ of the white noise on q and γ̇, deg/s.
        delta_e_noise_deg: σ of the white noise on the measured η, deg.
        seed: Random seed (None: fresh entropy).
        stride: Sample periods per RK4 step of the truth simulation.
        source: Description stored in the record.

    Returns:
        The record (times from 0).

    Raises:
        ValueError: If the truth simulation diverges or the rig cannot trim.
    """
    n = int(round(duration * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    base = model.aero['delta_e_ref'] if delta_e_trim is None else float(delta_e_trim)
    trim = model.trim(base)
    if not trim.success:
        raise ValueError(f'the rig cannot trim at delta_e = {math.degrees(base):.2f} deg: '
                         f'{trim.message}')
    de = impulse_signal(t, base, math.radians(amplitude_deg), impulse_start, impulse_duration)
    sim = model.simulate(t, de, x0=trim.state, delay=delay, stride=stride)
    if not sim.success:
        raise ValueError(f'truth simulation failed: {sim.message}')
    rng = np.random.default_rng(seed)
    s = math.radians(noise_deg)
    sr = math.radians(rate_noise_deg)
    sd = math.radians(delta_e_noise_deg)

    def noisy(x: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
        return x + rng.normal(0.0, sigma, x.shape) if sigma > 0.0 else x.copy()

    return RigRecord(t=t, theta=noisy(sim.theta, s), gamma=noisy(sim.gamma, s),
                     delta_e=noisy(de, sd), q=noisy(sim.q, sr),
                     gamma_dot=noisy(sim.gamma_dot, sr), source=source)


def write_record_bag(record: RigRecord, path: str | Path, *, topic: str = DEFAULT_TOPIC,
                     storage: str = 'mcap', airspeed: float = 26.0,
                     start_ns: int = 1_700_000_000_000_000_000) -> Path:
    """Write a record as RigSample messages into a new rosbag2 bag.

    Args:
        record: The record.
        path: Bag directory to create (must not exist).
        topic: Topic name.
        storage: ``'mcap'`` or ``'sqlite3'``.
        airspeed: Value of the airspeed field, m/s.
        start_ns: Stamp of the first sample, ns since the epoch.

    Returns:
        The bag directory.

    Raises:
        FileExistsError: If ``path`` exists (rosbags refuses to overwrite).
    """
    from rosbags.rosbag2.enums import StoragePlugin

    from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore, rig_sample_cdr
    from psr_ros.core.bag.writer import Rosbag2Writer

    out = Path(path)
    ts = psr_typestore()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    q = np.zeros(record.n) if record.q is None else record.q
    gd = np.zeros(record.n) if record.gamma_dot is None else record.gamma_dot
    t_ns = start_ns + np.round((record.t - record.t[0]) * 1e9).astype(np.int64)
    with Rosbag2Writer(out, version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection(topic, RIG_SAMPLE, typestore=ts)
        for i in range(record.n):
            ns = int(t_ns[i])
            writer.write(conn, ns, rig_sample_cdr(
                ns, 'psr_rig', seq=i, theta=record.theta[i], q=q[i], gamma=record.gamma[i],
                gamma_dot=gd[i], delta_e=record.delta_e[i], delta_e_cmd=record.delta_e[i],
                airspeed=airspeed, status=1))
    return out


__all__ = ['DEFAULT_TOPIC', 'impulse_record', 'impulse_signal', 'write_record_bag']
