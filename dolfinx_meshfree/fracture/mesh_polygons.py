"""The owned cells of a 2D mesh as polygons, kept per mesh: the input of the crack queries.

A growth step asks every crack for its tips and its cells and every tip for its size and its
interaction-integral disc. Each of these was a pass over all owned cells that gathered their
vertex coordinates again (Bouchard plate, h = 0.05, 180k cells: about 0.1 s per step). The
polygons, their bounding boxes and the largest cell diameter over all ranks depend on the mesh
geometry only: :func:`owned_polygons` computes them once per mesh and geometry and shares them
read-only.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import dolfinx

from ..quadrature.cut import cell_polygons, polygon_boxes, polygon_diameters

__all__ = ["OwnedPolygons", "owned_polygons"]


@dataclass(frozen=True)
class OwnedPolygons:
    """The owned cells of a 2D mesh as counter-clockwise vertex polygons (read-only arrays).

    Attributes:
        cells: Owned cell indices ``(nc,)``, ``0 .. nc - 1``.
        P: Vertex polygons ``(nc, nv, 2)`` (:func:`~dolfinx_meshfree.quadrature.cut.cell_polygons`).
        boxes: Bounding boxes ``(lo, hi)``, each ``(nc, 2)``.
        h: Largest vertex-to-vertex cell diameter over all ranks (the crack's snapping length).
    """

    cells: npt.NDArray[np.int32]
    P: npt.NDArray[np.float64]
    boxes: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]
    h: float


_KEPT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def owned_polygons(msh: dolfinx.mesh.Mesh) -> OwnedPolygons:
    """The :class:`OwnedPolygons` of ``msh``, computed once per geometry (collective then).

    The key is the geometry's coordinates, so a mesh moved in place is computed afresh; the
    key changes on every rank at once, so the collective computation stays aligned.
    """
    key = hash(msh.geometry.x.tobytes())
    kept = _KEPT.get(msh)
    if kept is None or kept[0] != key:
        cells = np.arange(msh.topology.index_map(msh.topology.dim).size_local, dtype=np.int32)
        P = cell_polygons(msh, cells)
        lo, hi = polygon_boxes(P)
        h = float(polygon_diameters(P).max()) if len(P) else 0.0
        for a in (cells, P, lo, hi):
            a.flags.writeable = False
        kept = (key, OwnedPolygons(cells, P, (lo, hi), msh.comm.allreduce(h, op=MPI.MAX)))
        _KEPT[msh] = kept
    return kept[1]
