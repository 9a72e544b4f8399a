"""The names of bifurcations, one vocabulary for analyses, continuation, plants and reports."""

from __future__ import annotations

from enum import StrEnum


class BifurcationKind(StrEnum):
    """A bifurcation's type, as bifurcation.json, continuation.json and cbc.json spell it."""

    HOPF_SUPERCRITICAL = 'hopf_supercritical'
    HOPF_SUBCRITICAL = 'hopf_subcritical'
    HOPF = 'hopf'                    # detected, criticality not yet known
    FOLD = 'fold'                    # of equilibria (a turning point in δe)
    CYCLIC_FOLD = 'cyclic_fold'      # of periodic orbits
    PERIOD_DOUBLING = 'period_doubling'

    @property
    def is_jump(self) -> bool:
        """The state jumps here on a quasi-static sweep (a hard loss of stability)."""
        return self in (BifurcationKind.HOPF_SUBCRITICAL, BifurcationKind.CYCLIC_FOLD,
                        BifurcationKind.FOLD)
