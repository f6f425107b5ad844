"""Quadrature (floor 1): where the weak forms are sampled, as reference points and weights per cell.

``rules`` holds the reference-cell rules (Gauss; the composite rules of the enriched cells, by
default 16 sub-cells of a triangle or quad; facet rules); ``cut`` and ``tip`` the rules on cells
cut by a crack or holding its tip; ``smoothing`` and ``smoothing_domains`` stabilized conforming
nodal integration (SCNI, seed eqs. 89–91); ``projection`` the projected-gradient rules, the
default on RK-enriched simplices (SCNI's cell smoothing raised to linear gradients).
"""

from .cut import CutRule, cell_polygons, side_areas, split_cells
from .level_set_cut import split_by_level_set
from .rules import (
    QuadratureRule,
    boundary_facet_rule,
    enriched_rule,
    facet_rule,
    gauss,
    reference_subcells,
    subcell_rule,
)
from .smoothing import (
    SMOOTHINGS,
    check_smoothing,
    projected_tables,
    scni_rules,
    smoothed_tables,
)
from .smoothing_domains import cell_smoothing, voronoi_smoothing
from .tip import tip_rule

__all__ = [
    "SMOOTHINGS",
    "CutRule",
    "QuadratureRule",
    "boundary_facet_rule",
    "cell_polygons",
    "cell_smoothing",
    "check_smoothing",
    "enriched_rule",
    "facet_rule",
    "gauss",
    "projected_tables",
    "reference_subcells",
    "scni_rules",
    "side_areas",
    "smoothed_tables",
    "split_by_level_set",
    "split_cells",
    "subcell_rule",
    "tip_rule",
    "voronoi_smoothing",
]
