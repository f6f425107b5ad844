"""Enrichments: local functions added to a dolfinx FE space, tabulated cell by cell.

Each enrichment binds to the FE space (its dofs, ownership and active cells) and tabulates
values and gradients for the space and the assembler: RK particles made hierarchical (seed
eq. 77) and blended by a P1 ramp (eq. 75), reproducing the RK order (eq. 44); X-FEM Heaviside
and crack-tip branch functions (eqs. 34, 45–47) and the user's own functions
(:class:`PUEnrichment`, eqs. 45–47) on the FE partition of unity.
"""

from .base import Enrichment, EnrichmentTable, fe_polynomial_exponents
from .pu import PUEnrichment, cut_by, near_point
from .ridge import Ridge
from .rk import RKEnrichment
from .void import Void
from .xfem import CrackTip, Heaviside

__all__ = [
    "CrackTip",
    "Enrichment",
    "EnrichmentTable",
    "Heaviside",
    "PUEnrichment",
    "RKEnrichment",
    "Ridge",
    "Void",
    "cut_by",
    "fe_polynomial_exponents",
    "near_point",
]
