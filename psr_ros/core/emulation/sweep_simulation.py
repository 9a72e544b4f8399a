"""Offline emulated rig records: tailplane sweeps, dwells, doublets and steps on the 1-DOF Hawk
plant.

Generates what the rig would record (RigSample columns, or a bag) for a commanded tailplane
schedule, from the emulator's own physics: ``Plant1Dof`` (pitch dynamics), tunnel turbulence
(the two Gauss-Markov processes of ``TunnelTurbulence``), the tailplane ``Servo`` and the
``SensorModel``. It is the fast, in-process stand-in for running the emulator firmware sample by
sample, for tests and benchmarks of the sweep analysis and of the sweep node.

Speed. A one-hour 100 Hz record is 360 000 RK4 steps; ``Plant1Dof.step`` costs ~150 µs per
call in numpy scalar arithmetic, so the integration here evaluates the same right-hand side in
plain floats (~10x faster). That is exact, not an approximation: the servo does not depend on
the plant state, so the effective tailplane angle of every step is known before integrating,
and ``Plant1Dof.coefficients`` is evaluated once, vectorised, for all of them. The turbulence
is generated vectorised too (the exact discrete AR(1) update, like ``TunnelTurbulence``), and
the sensors read the whole trajectory at once. ``engine='plant'`` runs ``Plant1Dof.step``
instead (reference; the tests check that both agree).

The rig's ``plant_1dof.structure`` selects the plant (``plant_family``); the Stuart-Landau and
tanh-envelope test plants bring their own fast path (``OscillatorPlant.integrate``) and a white
acceleration disturbance, drawn here after the turbulence from the same seeded generator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.signal import lfilter

from psr_ros.core.bag.columns import DEFAULT_TOPIC, RigSampleColumns
from psr_ros.core.bag.types import (
    RIG_SAMPLE,
    RIG_SAMPLE_VALUES,
    encode_rig_samples,
    psr_typestore,
)
from psr_ros.core.emulation.plant_energy_radius import (
    Gust,
    Plant1Dof,
    SensorModel,
    rk4_step,
)
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.emulation.plant_oscillator import OscillatorPlant
from psr_ros.core.emulation.servo import Servo, ServoDynamics
from psr_ros.core.rig.config import RigConfig, load_rig_config
from psr_ros.core.sweep.plan import SweepPlan, SweepRequest, SweepState
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    from psr_ros.core.rig.config import DampingDwellsConfig

__all__ = [
    'STATUS_ARMED',
    'SweepProfile',
    'SweepRecord',
    'default_rig',
    'simulate_record',
    'write_bag',
]

STATUS_ARMED = 1
"""RigSample.STATUS_ARMED: the servo follows the commands."""

_DEG = math.pi / 180.0
_T0_NS = 1_700_000_000_000_000_000  # stamp of t = 0 in generated records, ns


def default_rig() -> RigConfig:
    """The shipped Hawk 1-DOF rig configuration (config/rigs/hawk_1dof.yaml)."""
    from psr_ros.paths import config_directory

    return load_rig_config(config_directory() / 'rigs' / 'hawk_1dof.yaml')


@dataclass(frozen=True)
class SweepProfile:
    """A commanded tailplane schedule: piecewise linear through knots, or steps.

    Attributes:
        t: Knot times, s, non-decreasing, starting at 0. Two knots at the same time make a step.
        delta_e: Commanded deflection at the knots, rad.
        label: Free text (what the schedule is).
    """

    t: tuple[float, ...]
    delta_e: tuple[float, ...]
    label: str = ''

    def __post_init__(self) -> None:
        """Check the knots.

        Raises:
            InputError: Fewer than two knots, lengths differ, or times decrease.
        """
        if len(self.t) < 2 or len(self.t) != len(self.delta_e):
            raise InputError('SweepProfile: need >= 2 knots with one delta_e per time')
        if any(b < a for a, b in zip(self.t, self.t[1:])) or self.t[0] != 0.0:
            raise InputError('SweepProfile: knot times must start at 0 s and not decrease')

    @property
    def duration(self) -> float:
        """Length of the schedule, s."""
        return self.t[-1]

    def command(self, t: ArrayLike) -> NDArray[np.float64]:
        """Commanded deflection at times t (s), rad; a step takes effect at its knot time."""
        ta = np.asarray(t, float)
        kt = np.asarray(self.t)
        kd = np.asarray(self.delta_e)
        # np.interp takes the left value at a repeated knot; a step must take the right one.
        i = np.clip(np.searchsorted(kt, ta, side='right') - 1, 0, kt.size - 2)
        t0, t1 = kt[i], kt[i + 1]
        span = np.where(t1 > t0, t1 - t0, 1.0)
        u = np.clip((ta - t0) / span, 0.0, 1.0)
        command: NDArray[np.float64] = kd[i] + (kd[i + 1] - kd[i]) * np.where(t1 > t0, u, 1.0)
        return command

    @classmethod
    def round_trip(cls, start: float, end: float, rate: float, settle: float = 60.0,
                   turn_dwell: float = 30.0, final_dwell: float = 10.0) -> SweepProfile:
        """Quasi-static round trip start -> end -> start at a constant rate.

        Args:
            start: First deflection, rad (the settle is held there).
            end: Turning deflection, rad.
            rate: Sweep rate magnitude, rad/s.
            settle: Hold at start before the first leg, s.
            turn_dwell: Hold at end between the legs, s.
            final_dwell: Hold at start after the second leg, s.

        Returns:
            The profile.
        """
        if not rate > 0.0 or start == end:
            raise InputError('SweepProfile.round_trip: need rate > 0 and start != end')
        leg = abs(end - start) / rate
        t = [0.0, settle, settle + leg, settle + leg + turn_dwell,
             settle + 2 * leg + turn_dwell, settle + 2 * leg + turn_dwell + final_dwell]
        d = [start, start, end, end, start, start]
        return cls(tuple(t), tuple(d), f'round trip {start / _DEG:g} -> {end / _DEG:g} deg '
                   f'at {rate / _DEG:g} deg/s')

    @classmethod
    def one_way(cls, start: float, end: float, rate: float, settle: float = 60.0,
                final_dwell: float = 10.0) -> SweepProfile:
        """Single leg start -> end at a constant rate (settle at start, dwell at end)."""
        if not rate > 0.0 or start == end:
            raise InputError('SweepProfile.one_way: need rate > 0 and start != end')
        leg = abs(end - start) / rate
        return cls((0.0, settle, settle + leg, settle + leg + final_dwell),
                   (start, start, end, end),
                   f'sweep {start / _DEG:g} -> {end / _DEG:g} deg at {rate / _DEG:g} deg/s')

    @classmethod
    def steps(cls, levels: Sequence[float], dwell: float | Sequence[float]) -> SweepProfile:
        """Tailplane steps: hold each level for its dwell (transient / dwell records).

        Args:
            levels: Deflections, rad, in order.
            dwell: Hold time per level, s (one value, or one per level).

        Returns:
            The profile (steps at the level changes).
        """
        dw = ([float(np.asarray(dwell))] * len(levels) if np.ndim(dwell) == 0
              else [float(x) for x in np.asarray(dwell)])
        if not levels or len(dw) != len(levels) or min(dw) <= 0.0:
            raise InputError('SweepProfile.steps: need levels and positive dwells (one each)')
        t: list[float] = [0.0]
        d: list[float] = [float(levels[0])]
        now = 0.0
        for i, (lev, hold) in enumerate(zip(levels, dw)):
            if i:
                t.append(now)
                d.append(float(lev))
            now += hold
            t.append(now)
            d.append(float(lev))
        return cls(tuple(t), tuple(d), 'steps ' + ', '.join(f'{x / _DEG:g}' for x in levels))

    @classmethod
    def from_plan(cls, plan: SweepPlan, label: str = '') -> SweepProfile:
        """The schedule the sweep node commands for a plan, exactly (ramps, holds, doublets)."""
        t: list[float] = [0.0]
        d: list[float] = [plan.segments[0].delta_e_from]
        for seg in plan.segments:
            if seg.state == SweepState.DOUBLET:
                mid = seg.t_start + 0.5 * seg.duration
                lo, hi = seg.delta_e_from - seg.amplitude, seg.delta_e_from + seg.amplitude
                t += [seg.t_start, seg.t_start, mid, mid, seg.t_end, seg.t_end]
                d += [seg.delta_e_from, hi, hi, lo, lo, seg.delta_e_to]
            else:
                t += [seg.t_start, seg.t_end]
                d += [seg.delta_e_from, seg.delta_e_to]
        return cls(tuple(t), tuple(d), label)

    @classmethod
    def damping_dwells(cls, levels: Sequence[float], doublets: DampingDwellsConfig, *,
                       rate: float, start: float | None = None, end: float | None = None,
                       settle: float = 0.0) -> SweepProfile:
        """A damping-dwell plan: each level held while the doublets are superposed on it.

        Built through ``SweepPlan``, so it is the node's schedule for the same request.

        Args:
            levels: Held deflections, in order, rad.
            doublets: Doublet amplitude, half-period, spacing and count (rig config
                ``damping_dwells``).
            rate: Ramp rate between levels, rad/s.
            start: Deflection held for ``settle`` first, rad (default: the first level).
            end: Deflection ramped to at the end, rad (default: the last level).
            settle: Hold at start, s.

        Returns:
            The profile.
        """
        if not levels:
            raise InputError('SweepProfile.damping_dwells: need at least one level')
        first = float(levels[0]) if start is None else float(start)
        last = float(levels[-1]) if end is None else float(end)
        try:
            plan = SweepPlan(SweepRequest(first, last, rate, settle,
                                          dwell_delta_e=tuple(float(x) for x in levels),
                                          doublets=doublets))
        except ValueError as error:
            raise InputError(f'SweepProfile.damping_dwells: {error}') from error
        return cls.from_plan(plan, 'damping dwells ' + ', '.join(f'{x / _DEG:g}' for x in levels)
                             + f' deg, {doublets.doublets_per_dwell} doublets of '
                             f'{doublets.amplitude / _DEG:g} deg each')


@dataclass
class SweepRecord:
    """An emulated record: the RigSample fields plus the true states behind them.

    Attributes:
        t: Sample time since the start, s.
        theta: Measured pitch angle, rad.
        q: Measured pitch rate, rad/s.
        delta_e: Measured tailplane deflection (servo position), rad.
        delta_e_cmd: Commanded deflection in force, rad.
        airspeed: Airspeed, m/s.
        theta_true: True pitch angle, rad.
        q_true: True pitch rate, rad/s.
        delta_e_effective: Deflection the flow saw over the step ending at the sample, rad.
        sample_rate: Hz.
        profile: The schedule that was commanded.
        seed: RNG seed used.
    """

    t: NDArray[np.float64]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    delta_e_cmd: NDArray[np.float64]
    airspeed: NDArray[np.float64]
    theta_true: NDArray[np.float64]
    q_true: NDArray[np.float64]
    delta_e_effective: NDArray[np.float64]
    sample_rate: float
    profile: SweepProfile
    seed: int = 0
    _columns: RigSampleColumns | None = field(default=None, repr=False)

    def __len__(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    def columns(self) -> RigSampleColumns:
        """The record as RigSample columns (what ``read_columns`` returns for its bag)."""
        if self._columns is None:
            n = self.t.size
            stamp_ns = _T0_NS + np.round(self.t * 1e9).astype(np.int64)
            zeros = np.zeros(n)
            self._columns = RigSampleColumns(
                stamp=(stamp_ns // 1_000_000_000).astype(np.float64)
                + (stamp_ns % 1_000_000_000).astype(np.float64) * 1e-9,
                stamp_ns=stamp_ns, header_stamp_ns=stamp_ns.copy(),
                seq=np.arange(n, dtype=np.uint32), theta=self.theta,
                q=self.q, gamma=zeros, gamma_dot=zeros.copy(), delta_e=self.delta_e,
                delta_e_cmd=self.delta_e_cmd, airspeed=self.airspeed,
                status=np.full(n, STATUS_ARMED, dtype=np.uint16), log_time=stamp_ns.copy(),
                topic=DEFAULT_TOPIC, storage='memory', method='simulated', n_fixed=0,
                n_generic=0)
        return self._columns


def _ou(n: int, sigma: float, a: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """n steps of a stationary AR(1) process x_k = a x_{k-1} + sqrt(1-a²) σ e_k (from x_0)."""
    if sigma == 0.0:
        return np.zeros(n)
    x0 = sigma * rng.standard_normal()
    e = math.sqrt(1.0 - a * a) * sigma * rng.standard_normal(n)
    filtered: NDArray[np.float64] = lfilter([1.0], [1.0, -a], e, zi=[a * x0])[0]
    return filtered


def _integrate_fast(plant: Plant1Dof, x0: tuple[float, float], de_eff: NDArray[np.float64],
                    ratio: NDArray[np.float64], alpha: NDArray[np.float64],
                    dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``rk4_step`` once per entry of de_eff; the coefficients of every step are computed
    vectorised beforehand."""
    c = plant.coefficients(de_eff)
    rows = list(zip(*(np.broadcast_to(v, de_eff.shape).tolist() for v in c)))
    d_max = plant.params.damping_limit
    stop = plant.theta_stop
    so = plant.params.stop_omega
    stop_k, stop_c = so * so, 2.0 * plant.params.stop_damping_ratio * so
    r2_l = (ratio * ratio).tolist()
    al_l = alpha.tolist()
    n = de_eff.size
    th_out = [0.0] * n
    q_out = [0.0] * n
    th, q = x0
    for i in range(n):
        th, q = rk4_step(th, q, dt, rows[i], al_l[i], r2_l[i], d_max, stop, stop_k, stop_c)
        th_out[i] = th
        q_out[i] = q
    return np.asarray(th_out), np.asarray(q_out)


def _integrate_plant(plant: Plant1Dof, x0: tuple[float, float], de_eff: NDArray[np.float64],
                     ratio: NDArray[np.float64], alpha: NDArray[np.float64],
                     dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Reference path: ``Plant1Dof.step`` per sample (slow)."""
    x = np.asarray(x0, float)
    out = np.empty((de_eff.size, 2))
    for i in range(de_eff.size):
        x = plant.step(x, float(de_eff[i]), dt, Gust(float(ratio[i]), float(alpha[i])))
        out[i] = x
    return out[:, 0], out[:, 1]


def simulate_record(profile: SweepProfile, rig: RigConfig | None = None, *, seed: int = 0,
                    sample_rate: float | None = None, turbulence: bool = True,
                    sensors: bool = True, servo: bool = True,
                    initial_state: tuple[float, float] | None = None,
                    engine: Literal['fast', 'plant'] = 'fast',
                    process_noise: bool = True) -> SweepRecord:
    """Emulate the rig recording the commanded schedule.

    Per sample (as ``RigFirmware.sample``): the servo steps with the command in force, the
    plant advances one period with the servo's delayed (effective) deflection and the gust,
    and the sensors read the new state.

    Args:
        profile: Commanded tailplane schedule.
        rig: Rig configuration (default: the shipped Hawk rig); must have ``plant_1dof``
            (any structure of ``plant_family``).
        seed: Seed of the turbulence and sensor noise.
        sample_rate: Hz (default: the rig's).
        turbulence: Apply the rig's tunnel turbulence.
        sensors: Apply sensor noise and ADC quantisation.
        servo: Pass the command through the servo model (else the surface follows exactly).
        initial_state: [θ, q] at t = 0 (rad, rad/s); default the trim at the first command
            (a held release when θ is elsewhere).
        engine: ``'fast'`` (plain-float RK4) or ``'plant'`` (the plant's ``step``, slow).
        process_noise: Apply the plant's own acceleration disturbance (test plants only).

    Returns:
        The record, one sample per period from t = 1/sample_rate to the profile's end.
    """
    rig = rig or default_rig()
    plant = plant_from_config(rig)
    fs = float(sample_rate or rig.sample_rate_hz)
    dt = 1.0 / fs
    n = int(math.floor(profile.duration * fs + 1e-9))
    if n < 1:
        raise InputError('simulate_record: the profile is shorter than one sample period')
    t = np.arange(1, n + 1, dtype=np.float64) * dt
    cmd = profile.command(t - dt)  # the command in force during the step ending at t
    rng = np.random.default_rng(seed)
    if servo:
        s = Servo(ServoDynamics.from_config(rig.servo), dt, initial=float(cmd[0]))
        pos = np.empty(n)
        eff = np.empty(n)
        for i, c in enumerate(cmd.tolist()):
            pos[i] = s.step(c)
            eff[i] = s.effective
    else:
        lo, hi = rig.servo.min, rig.servo.max
        pos = np.clip(cmd, lo, hi)
        eff = pos
    tc = rig.turbulence
    if turbulence and tc is not None:
        a = math.exp(-2.0 * math.pi * tc.bandwidth * dt)
        ratio = 1.0 + _ou(n, tc.intensity, a, rng)
        alpha = _ou(n, tc.alpha_gust, a, rng)
    else:
        ratio = np.ones(n)
        alpha = np.zeros(n)
    x0 = initial_state or (float(plant.trim(eff[0])), 0.0)
    if isinstance(plant, OscillatorPlant):
        noise = rng.standard_normal(n)  # drawn either way: the sensor seed stays the same
        th, q = plant.integrate(plant.state_from(x0[0], x0[1], eff[0]), eff, ratio, alpha,
                                noise if process_noise else None, dt, engine)
    else:
        integrate = _integrate_fast if engine == 'fast' else _integrate_plant
        th, q = integrate(plant, (float(x0[0]), float(x0[1])), eff, ratio, alpha, dt)
    if sensors:
        reading = SensorModel(rig.sensors, seed=int(rng.integers(1 << 31))).measure(th, q)
        th_m, q_m = reading.theta, reading.q
    else:
        th_m, q_m = th.copy(), q.copy()
    return SweepRecord(t=t, theta=np.asarray(th_m), q=np.asarray(q_m), delta_e=pos,
                       delta_e_cmd=cmd, airspeed=rig.air.speed * ratio, theta_true=th,
                       q_true=q, delta_e_effective=eff, sample_rate=fs, profile=profile,
                       seed=seed)


def write_bag(record: SweepRecord | RigSampleColumns, path: str | Path,
              storage: Literal['mcap', 'sqlite3'] = 'mcap',
              topic: str = DEFAULT_TOPIC) -> Path:
    """Write a record as a rosbag2 bag (metadata version 9) of RigSample on ``topic``.

    Payloads are encoded vectorised; the receive time of each message is its stamp.

    Args:
        record: The record (or columns).
        path: Bag directory to create (must not exist).
        storage: ``'mcap'`` or ``'sqlite3'``.
        topic: Topic name.

    Returns:
        The bag path.

    Raises:
        InputError: If the path exists.
    """
    from rosbags.rosbag2.enums import StoragePlugin

    from psr_ros.core.bag.writer import Rosbag2Writer

    cols = record.columns() if isinstance(record, SweepRecord) else record
    out = Path(path)
    if out.exists():
        raise InputError(f'write_bag: {out} exists; choose a new bag path')
    payloads = encode_rig_samples(cols.header_stamp_ns, {name: getattr(cols, name)
                                                         for name in RIG_SAMPLE_VALUES},
                                  rig_stamp_ns=cols.stamp_ns)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Rosbag2Writer(out, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, RIG_SAMPLE, typestore=psr_typestore())
        write = w.write
        for ts_ns, row in zip(cols.log_time.tolist(), payloads):
            write(conn, ts_ns, row.tobytes())
    return out
