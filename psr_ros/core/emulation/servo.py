"""Tailplane servo model of the rig emulator: rate limit, slight overshoot, transport delay.

The actuator follows the command with a lightly damped second-order response (the few per
cent overshoot a real stabilator servo shows on a step) and slews at most at its rate limit.
The deflection sensor reads the actuator; the flow over the tailplane sees that deflection a
pure transport delay later. That delay, between the measured and the aerodynamically
effective deflection, is what Gatto's identification estimates from the records.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from psr_ros.core.rig.config import ServoConfig

# The rig config states overshoot as the peak excess after a step of this size (the 10 deg
# impulse of Gatto's tests); the linear second-order loop scales it with the step.
OVERSHOOT_REFERENCE_STEP = math.radians(10.0)


@dataclass(frozen=True)
class ServoDynamics:
    """Servo parameters.

    Attributes:
        delay: Transport delay from the measured to the aerodynamically effective deflection, s.
        rate_limit: Largest deflection rate, rad/s.
        minimum: Mechanical travel, low end, rad.
        maximum: Mechanical travel, high end, rad.
        natural_frequency: Second-order bandwidth, rad/s (inf: no lag, only the rate limit).
        damping: Second-order damping ratio (1: no overshoot; 0.4: about 25 %).
    """

    delay: float
    rate_limit: float
    minimum: float
    maximum: float
    natural_frequency: float = math.inf
    damping: float = 1.0

    @classmethod
    def from_config(cls, servo: ServoConfig) -> ServoDynamics:
        """Servo dynamics from the rig config's `servo:` section.

        `time_constant` sets the bandwidth (1/time_constant); `overshoot` (rad after a 10 deg
        step) sets the damping ratio through the classical peak-overshoot relation.
        """
        ratio = servo.overshoot / OVERSHOOT_REFERENCE_STEP
        if ratio <= 0:
            damping = 1.0
        else:
            log_ratio = math.log(min(ratio, 0.95))
            damping = -log_ratio / math.sqrt(math.pi ** 2 + log_ratio ** 2)
        bandwidth = 1.0 / servo.time_constant if servo.time_constant > 0 else math.inf
        return cls(servo.delay, servo.rate_limit, servo.min, servo.max, bandwidth, damping)


class Servo:
    """Discrete-time servo: call `step` once per sample period with the command in force.

    After a step, `position` is the measured deflection and `effective` the delayed one the
    aerodynamics respond to.

    Args:
        dynamics: Servo parameters.
        dt: Step, s.
        initial: Initial deflection, rad.
    """

    def __init__(self, dynamics: ServoDynamics, dt: float, initial: float = 0.0) -> None:
        self.dynamics = dynamics
        self.dt = dt
        # The positions of the last delay_steps + 1 sample instants: the flow's deflection over
        # a step runs between the two oldest.
        delay_steps = max(0, round(dynamics.delay / dt))
        self._pipeline: collections.deque[float] = collections.deque(
            [initial] * (delay_steps + 1), maxlen=delay_steps + 1)
        self.position = initial
        self.rate = 0.0
        # Substeps keep the explicit update of the fast second-order loop stable.
        self._substeps = 1 if math.isinf(dynamics.natural_frequency) else \
            max(1, math.ceil(dt * dynamics.natural_frequency / 0.2))

    @property
    def effective(self) -> float:
        """Deflection the flow sees over the last step: the position `delay` earlier, rad.

        The plant holds it over the step: it is the deflection measured at the step's start,
        `delay` earlier, held as the identification holds each measured sample until the next
        (``psr2dof.held_input``). So the delay an identification finds is the configured one;
        the step's mean would lengthen it by half a step, its end value shorten it so.
        """
        return self._pipeline[0]

    def step(self, command: float) -> float:
        """Advance one period with `command` in force; returns the measured deflection, rad."""
        d = self.dynamics
        self._pipeline.append(self.position)
        if math.isinf(d.natural_frequency):
            step = d.rate_limit * self.dt
            target = min(max(command, d.minimum), d.maximum)
            self.position += min(max(target - self.position, -step), step)
            return self.position
        h = self.dt / self._substeps
        wn2 = d.natural_frequency ** 2
        for _ in range(self._substeps):
            acceleration = wn2 * (command - self.position) - 2 * d.damping * d.natural_frequency \
                * self.rate
            self.rate = min(max(self.rate + h * acceleration, -d.rate_limit), d.rate_limit)
            self.position += h * self.rate
            if not d.minimum <= self.position <= d.maximum:
                self.position = min(max(self.position, d.minimum), d.maximum)
                self.rate = 0.0
        return self.position
