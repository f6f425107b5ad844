"""Geometry of the dolfinx mesh (floor 0): coordinate map, FE basis, pull-back, point location.

``cells`` maps reference points of many cells at once to physical points, Jacobians and FE basis
values (every quadrature rule of the package is evaluated through it); ``locate`` finds the cell
that holds a point (bounding-box tree and exact inside test). Everything is local to a rank.
"""

# private helpers used by other folders are re-exported explicitly (``name as name``)
from .cells import LOCATE_TOL as LOCATE_TOL
from .cells import _is_affine as _is_affine
from .cells import (
    cell_diameters,
    cell_geometry,
    cell_node_coordinates,
    cell_volumes,
    coordinate_element,
    dof_coordinates,
    facet_geometry,
    geometry_dofmap,
    inside_reference,
    pull_back,
    push_forward,
    tabulate_basis,
)
from .locate import (
    PointsOutsideMeshError,
    locate,
    simplex_squared_distance,
)
from .locate import _segment_d2 as _segment_d2
from .locate import _triangle_d2 as _triangle_d2

__all__ = [
    "PointsOutsideMeshError",
    "cell_diameters",
    "cell_geometry",
    "cell_node_coordinates",
    "cell_volumes",
    "coordinate_element",
    "dof_coordinates",
    "facet_geometry",
    "geometry_dofmap",
    "inside_reference",
    "locate",
    "pull_back",
    "push_forward",
    "simplex_squared_distance",
    "tabulate_basis",
]
