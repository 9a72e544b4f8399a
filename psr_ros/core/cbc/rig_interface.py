"""The rig interface: the only way the continuation touches a rig, real or emulated.

A rig is driven one sample at a time: command a tailplane deflection, read the next sample of
θ, q and the measured deflection at the rig rate. The same solver runs against
``SimulatedRig`` (offline, for tests and benches) and, behind a ROS node, against the real
rig through its guard; nothing else of the plant is visible to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = ['RigInterface', 'RigReading']


@dataclass(frozen=True)
class RigReading:
    """One rig sample.

    Attributes:
        t: Rig time, s.
        theta: Measured pitch angle, rad.
        q: Measured pitch rate, rad/s.
        delta_e: Measured tailplane deflection (servo position), rad.
    """

    t: float
    theta: float
    q: float
    delta_e: float


@runtime_checkable
class RigInterface(Protocol):
    """Set the tailplane command, read samples at the rig rate, return to safe."""

    @property
    def sample_rate(self) -> float:
        """Samples per second, Hz."""
        ...

    def set_command(self, delta_e: float) -> None:
        """Command the tailplane (rad); it stays in force until the next command."""
        ...

    def read(self) -> RigReading:
        """The next sample (blocks for one period on a real rig)."""
        ...

    def make_safe(self) -> None:
        """Return the tailplane to the safe deflection and stop following commands."""
        ...
