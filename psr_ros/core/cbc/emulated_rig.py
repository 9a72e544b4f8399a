"""An emulated 1-DOF rig behind the rig interface: plant, servo, turbulence and sensors per sample.

The closed loop needs each sample before the next command, so unlike the offline record
simulator (``sweep_simulation``, which integrates a known schedule vectorised) this steps the
plant one sample at a time. It does so in plain floats: the plant's parameter functions of δe
are tabulated once on a 0.002 deg grid over the servo travel and interpolated linearly (their
curvature makes that exact to ~1e-9 rad), the energy-radius plant is stepped by its own scalar
``rk4_step`` (the offline record simulator's), the oscillators' right-hand side is
``OscillatorPlant._derivative`` term by term, and the servo, the tunnel
turbulence and the sensor model are the emulator's (``Servo``, ``TunnelTurbulence``,
``SensorModel`` noise levels and ADC). About 25 µs per sample.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.cbc.rig_interface import RigReading
from psr_ros.core.emulation.plant_energy_radius import Plant1Dof, TunnelTurbulence, rk4_step
from psr_ros.core.emulation.plant_family import plant_from_config
from psr_ros.core.emulation.plant_oscillator import AnyOscillatorPlant, OscillatorPlant
from psr_ros.core.emulation.servo import Servo, ServoDynamics

if TYPE_CHECKING:
    from collections.abc import Callable

    from psr_ros.core.emulation.plant_family import PitchPlant
    from psr_ros.core.rig.config import RigConfig

__all__ = ['SimulatedRig']

_DEG = math.pi / 180.0
_GRID_STEP = 0.002 * _DEG
_NOISE_BLOCK = 4096


class SimulatedRig:
    """The emulator's physics behind ``RigInterface``.

    Args:
        rig: Rig configuration with a ``plant_1dof`` section (any structure).
        seed: Seed of the turbulence, process noise and sensor noise.
        turbulence: Apply the rig's tunnel turbulence.
        sensors: Apply sensor noise and the ADC.
        process_noise: Apply the oscillator plants' acceleration disturbance.
        initial_delta_e: Deflection at rest at t = 0 (default: the servo's safe deflection).

    Attributes:
        plant: The plant.
        samples: Samples read so far (rig time = samples / sample_rate).
    """

    def __init__(self, rig: RigConfig, *, seed: int = 0, turbulence: bool = True,
                 sensors: bool = True, process_noise: bool = True,
                 initial_delta_e: float | None = None) -> None:
        self.rig = rig
        self.plant: PitchPlant = plant_from_config(rig)
        self._dt = rig.sample_period
        de0 = rig.servo.safe if initial_delta_e is None else float(initial_delta_e)
        self._servo = Servo(ServoDynamics.from_config(rig.servo), self._dt, initial=de0)
        self._safe = rig.servo.safe
        self._command = de0
        self._rng = np.random.default_rng(seed)
        tc = rig.turbulence if turbulence else None
        self._turb = TunnelTurbulence.from_config(tc, seed=int(self._rng.integers(1 << 31)))
        sc = rig.sensors
        self._sensors = sensors
        self._theta_noise, self._q_noise = sc.theta_noise, sc.q_noise
        self._theta_fs, self._q_fs = sc.theta_range, sc.q_range
        self._lsb_theta = 2.0 * sc.theta_range / 2**sc.adc_bits
        self._lsb_q = 2.0 * sc.q_range / 2**sc.adc_bits
        self._half_codes: int = 2 ** (sc.adc_bits - 1)
        self._noise: list[float] = []
        self._noise_i = 0
        self.samples = 0
        self._lo = rig.servo.min - 1.0 * _DEG
        n = int(math.ceil((rig.servo.max + 1.0 * _DEG - self._lo) / _GRID_STEP)) + 2
        self._grid = self._lo + _GRID_STEP * np.arange(n)
        self._n = n
        self._oscillator = isinstance(self.plant, OscillatorPlant)
        self._process_noise = process_noise and self._oscillator
        if isinstance(self.plant, OscillatorPlant):
            self._setup_oscillator(self.plant, de0)
        else:
            self._setup_energy_radius(self.plant, de0)

    # ---- RigInterface ----------------------------------------------------------------------

    @property
    def sample_rate(self) -> float:
        return 1.0 / self._dt

    @property
    def rig_time(self) -> float:
        """Rig time elapsed, s."""
        return self.samples * self._dt

    def set_command(self, delta_e: float) -> None:
        self._command = float(delta_e)

    def make_safe(self) -> None:
        self._command = self._safe

    def read(self) -> RigReading:
        self._servo.step(self._command)
        effective = self._servo.effective
        gust = self._turb.advance(self._dt)
        ratio = float(gust.airspeed_ratio)
        alpha = float(gust.alpha)
        theta, q = self._advance(effective, ratio * ratio, alpha)
        self.samples += 1
        if self._sensors:
            theta = self._adc(theta + self._theta_noise * self._draw(), self._lsb_theta)
            q = self._adc(q + self._q_noise * self._draw(), self._lsb_q)
        return RigReading(self.samples * self._dt, theta, q, self._servo.position)

    # ---- internals -------------------------------------------------------------------------

    @property
    def true_state(self) -> tuple[float, float]:
        """True (θ, q) now, rad and rad/s (for tests; the solver never reads it)."""
        return self._theta, self._q

    def _draw(self) -> float:
        if self._noise_i >= len(self._noise):
            self._noise = self._rng.standard_normal(_NOISE_BLOCK).tolist()
            self._noise_i = 0
        v = self._noise[self._noise_i]
        self._noise_i += 1
        return v

    def _adc(self, x: float, lsb: float) -> float:
        code = round(x / lsb)
        return min(max(code, -self._half_codes), self._half_codes - 1) * lsb

    def _locate(self, delta_e: float) -> tuple[int, float]:
        pos = (delta_e - self._lo) / _GRID_STEP
        i = min(max(int(pos), 0), self._n - 2)
        return i, min(max(pos - i, 0.0), 1.0)

    def _setup_energy_radius(self, plant: Plant1Dof, de0: float) -> None:
        c = plant.coefficients(self._grid)
        self._tables = [np.broadcast_to(v, self._grid.shape).tolist() for v in c]
        self._d_max = plant.params.damping_limit
        self._stop = plant.theta_stop
        so = plant.params.stop_omega
        self._stop_k = so * so
        self._stop_c = 2.0 * plant.params.stop_damping_ratio * so
        self._theta = float(plant.trim(de0))
        self._q = 0.0
        self._advance: Callable[[float, float, float], tuple[float, float]] = self._step_energy

    def _step_energy(self, delta_e: float, s2: float, alpha: float) -> tuple[float, float]:
        i, u = self._locate(delta_e)
        coefficients = [t[i] + u * (t[i + 1] - t[i]) for t in self._tables]
        self._theta, self._q = rk4_step(self._theta, self._q, self._dt, coefficients, alpha, s2,
                                        self._d_max, self._stop, self._stop_k, self._stop_c)
        return self._theta, self._q

    def _setup_oscillator(self, plant: AnyOscillatorPlant, de0: float) -> None:
        c = plant.coefficients(self._grid)
        self._trim_t = np.broadcast_to(c.trim, self._grid.shape).tolist()
        self._om_t = np.broadcast_to(c.omega, self._grid.shape).tolist()
        self._growth = plant.fast_growth(c)
        self._sigma_a = plant.acceleration_noise
        x0 = plant.initial_state(de0)
        self._theta, self._q, self._y = float(x0[0]), float(x0[1]), float(x0[2])
        self._advance = self._step_oscillator

    def _step_oscillator(self, delta_e: float, s2: float, alpha: float) -> tuple[float, float]:
        i, u = self._locate(delta_e)
        tr = self._trim_t[i] + u * (self._trim_t[i + 1] - self._trim_t[i]) - alpha
        om = self._om_t[i] + u * (self._om_t[i + 1] - self._om_t[i])
        g = self._growth
        h = self._dt
        f = self._sigma_a / (om * math.sqrt(h)) * self._draw() if self._process_noise else 0.0

        def deriv(x: float, y: float) -> tuple[float, float]:
            r2 = x * x + y * y
            gg = (1.0 - u) * g(r2, i) + u * g(r2, i + 1)
            return s2 * gg * x - om * y, s2 * (om * x + gg * y) + f

        th, y = self._theta, self._y
        x = th - tr
        hh, h6 = 0.5 * h, h / 6.0
        d1, e1 = deriv(x, y)
        d2, e2 = deriv(x + hh * d1, y + hh * e1)
        d3, e3 = deriv(x + hh * d2, y + hh * e2)
        d4, e4 = deriv(x + h * d3, y + h * e3)
        dx = h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        self._theta = th + dx
        self._y = y + h6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
        self._q = deriv(x + dx, self._y)[0]  # f drives only ẏ, so it does not enter q
        return self._theta, self._q
