"""The emulator's physics: each rig's equations of motion wrapped as a RigPlant.

1-DOF: the pitch plant the rig's ``plant_1dof.structure`` selects (plant_family: the Hawk
twin ``Plant1Dof``, or a Stuart-Landau or tanh-envelope test plant with its own process noise)
with tunnel turbulence and the rig's sensors.
2-DOF: Gatto's heave + pitch equations (psr2dof), the same implementation the identification
uses, with the rig's sensors. Tunnel turbulence is not applied to the 2-DOF equations (they
take no gust input); its records are therefore cleaner than a real tunnel's.
"""

from __future__ import annotations

import numpy as np

from psr_ros.core.derivatives.psr2dof import Psr2DofModel
from psr_ros.core.emulation.firmware import FirmwareSettings, RigFirmware, RigPlant
from psr_ros.core.emulation.plant_energy_radius import SensorModel, TunnelTurbulence
from psr_ros.core.emulation.plant_family import plant_from_config, plant_structure
from psr_ros.core.emulation.plant_oscillator import AnyOscillatorPlant, OscillatorPlant
from psr_ros.core.emulation.servo import ServoDynamics
from psr_ros.core.rig.config import RigConfig


class HawkPitchPlant:
    """1-DOF pitch rig: state [θ, q]."""

    dof = 1

    def __init__(self, rig: RigConfig, seed: int) -> None:
        self.plant = plant_from_config(rig)
        self.turbulence = TunnelTurbulence.from_config(rig.turbulence, seed=seed)
        self.sensors = SensorModel(rig.sensors, seed=seed + 17)
        self.speed = rig.air.speed
        self._airspeed_ratio = 1.0

    def initial_state(self, delta_e: float) -> np.ndarray:
        return np.array([float(self.plant.trim(delta_e)), 0.0])

    def advance(self, state: np.ndarray, delta_e: float, dt: float) -> np.ndarray:
        gust = self.turbulence.advance(dt)
        self._airspeed_ratio = float(gust.airspeed_ratio)
        return self.plant.step(state, delta_e, dt, gust)

    def measure(self, state: np.ndarray) -> tuple[float, float, float, float, float]:
        reading = self.sensors.measure(state[0], state[1])
        return (float(reading.theta), float(reading.q), 0.0, 0.0,
                self.speed * self._airspeed_ratio)


class OscillatorPitchPlant(HawkPitchPlant):
    """1-DOF pitch rig on an amplitude-phase test plant: state [θ, q, y], seeded process noise."""

    def __init__(self, rig: RigConfig, seed: int) -> None:
        super().__init__(rig, seed)
        assert isinstance(self.plant, OscillatorPlant), 'build_plant checks the structure'
        self.oscillator: AnyOscillatorPlant = self.plant
        self._noise = np.random.default_rng(seed + 29)

    def initial_state(self, delta_e: float) -> np.ndarray:
        return self.oscillator.initial_state(delta_e)

    def advance(self, state: np.ndarray, delta_e: float, dt: float) -> np.ndarray:
        gust = self.turbulence.advance(dt)
        self._airspeed_ratio = float(gust.airspeed_ratio)
        return self.oscillator.step(state, delta_e, dt, gust,
                                    noise=float(self._noise.standard_normal()))


class PendulumSupportPlant:
    """2-DOF pendulum support rig: state [γ, γ̇, θ, q]."""

    dof = 2

    def __init__(self, rig: RigConfig, seed: int) -> None:
        self.model = Psr2DofModel.from_config(rig)
        self.sensors = SensorModel(rig.sensors, seed=seed + 17)
        self.speed = rig.air.speed

    def initial_state(self, delta_e: float) -> np.ndarray:
        trim = self.model.trim(delta_e)
        return np.asarray(trim.state, float)

    def advance(self, state: np.ndarray, delta_e: float, dt: float) -> np.ndarray:
        return np.asarray(self.model.step(state, delta_e, dt), float)

    def measure(self, state: np.ndarray) -> tuple[float, float, float, float, float]:
        reading = self.sensors.measure(state[2], state[3], state[0])
        assert reading.gamma is not None
        gamma_dot = float(state[1])  # no rate sensor on the heave axis: the rig differentiates
        return (float(reading.theta), float(reading.q), float(reading.gamma), gamma_dot,
                self.speed)


def build_plant(rig: RigConfig, seed: int = 0) -> RigPlant:
    """The plant of a rig configuration (by its degrees of freedom and plant structure)."""
    if rig.dof == 2:
        return PendulumSupportPlant(rig, seed)
    if plant_structure(rig) == 'energy_radius':
        return HawkPitchPlant(rig, seed)
    return OscillatorPitchPlant(rig, seed)


def build_firmware(rig: RigConfig, seed: int = 0, time_scale: float = 1.0) -> RigFirmware:
    """An emulated rig microcontroller for a rig configuration.

    Args:
        rig: Rig configuration.
        seed: Seed of noise and turbulence.
        time_scale: Rig seconds per wall second the emulator will run at (scales the
            command watchdog, which must stay half a wall second).
    """
    settings = FirmwareSettings(
        rig_name=rig.name, sample_rate=rig.sample_rate_hz,
        servo=ServoDynamics.from_config(rig.servo), safe_delta_e=rig.servo.safe,
        theta_limit=rig.limits.theta,
        gamma_limit=rig.limits.gamma if rig.dof == 2 else float('inf'),
        command_timeout=0.5 * time_scale)
    return RigFirmware(settings, build_plant(rig, seed))
