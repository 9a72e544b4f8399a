"""The 1-DOF plant family: which pitch plant a rig configuration describes, and building it.

``plant_1dof.structure`` in the rig YAML selects the plant:

- ``energy_radius`` (the default, so rig files without the key keep their meaning):
  ``Plant1Dof``, the physics twin of the Hawk rig (energy-radius damping law);
- ``stuart_landau``: ``StuartLandauPlant``, the Hopf normal form, super- or subcritical;
- ``tanh_envelope``: ``TanhEnvelopePlant``, the tanh-envelope limit-cycle model of a table.

All of them take the tunnel turbulence as a ``Gust`` and give ``trim``, ``omega``,
``invariant_sets`` and ``ground_truth()`` (``GroundTruth1Dof`` or its subclass), which is what
the emulator, the offline simulator and the sweep-accuracy bench use. The structures other than
``energy_radius`` are ``OscillatorPlant``s: state [θ, q, y] and a white acceleration
disturbance (``plant_oscillator``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
from psr_ros.core.emulation.plant_oscillator import PATH, OscillatorPlant
from psr_ros.core.emulation.plant_stuart_landau import StuartLandauPlant
from psr_ros.core.emulation.plant_tanh_envelope import TanhEnvelopePlant
from psr_ros.core.rig.config import RigConfig, RigConfigError

__all__ = ['STRUCTURES', 'PitchPlant', 'plant_from_config', 'plant_structure']

STRUCTURES = ('energy_radius', 'stuart_landau', 'tanh_envelope')
"""Values of ``plant_1dof.structure``, the default first."""

if TYPE_CHECKING:
    from psr_ros.core.emulation.plant_oscillator import AnyOscillatorPlant

    PitchPlant = Plant1Dof | AnyOscillatorPlant
else:  # a plain union of classes, so that isinstance accepts it
    PitchPlant = Plant1Dof | OscillatorPlant


def plant_structure(cfg: RigConfig) -> str:
    """The plant structure a 1-DOF rig configuration selects.

    Raises:
        RigConfigError: ``rig.plant_1dof.structure`` is not one of ``STRUCTURES``.
    """
    if cfg.plant is None:
        return STRUCTURES[0]
    value = cfg.plant.get('structure', STRUCTURES[0])
    if value not in STRUCTURES:
        raise RigConfigError(f'{PATH}.structure', f'{value!r} is not a plant structure',
                             source=cfg.source, expected=f'one of {", ".join(STRUCTURES)}',
                             fix='leave it out for the energy-radius plant')
    return str(value)


def plant_from_config(cfg: RigConfig) -> PitchPlant:
    """Build the pitch plant of a 1-DOF rig configuration (by ``plant_1dof.structure``).

    Raises:
        RigConfigError: If the rig has no ``plant_1dof:`` section or it is invalid.
    """
    structure = plant_structure(cfg)
    if structure == 'stuart_landau':
        return StuartLandauPlant.from_config(cfg)
    if structure == 'tanh_envelope':
        return TanhEnvelopePlant.from_config(cfg)
    return Plant1Dof.from_config(cfg)
