"""Crack growth (floor 9, above the problem it drives): solve, SIFs, kink, advance, repeat.

:class:`CrackGrowth` runs a quasi-static LEFM study on a fixed mesh (seed section 3.4): the
X-FEM enrichment (eqs. 34, 45–47) follows the cracks, the mesh never changes. ``criteria`` holds
the kink-angle laws, ``advance`` the geometry of a step, ``records`` the checkpoint and CSVs,
``paths`` the distance of two paths.
"""

from .criteria import (
    CRITERIA,
    equivalent_sif,
    kink_angle,
    kinked_energy,
    kinked_sifs,
    max_energy_release_angle,
    max_hoop_stress_angle,
)
from .driver import CrackGrowth
from .paths import path_distance
from .records import GrowthStep, TipRecord

__all__ = [
    "CRITERIA",
    "CrackGrowth",
    "GrowthStep",
    "TipRecord",
    "equivalent_sif",
    "kink_angle",
    "kinked_energy",
    "kinked_sifs",
    "max_energy_release_angle",
    "max_hoop_stress_angle",
    "path_distance",
]
