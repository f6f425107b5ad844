r"""Gmsh geometry: rectangular plate with two circular holes (Bouchard, Bay & Chastel 2003).

The plate :math:`[-10, 10] \times [-5, 5]` minus the discs of radius ``2`` centred at
:math:`(-7, 2)` and :math:`(7, -2)` is meshed with triangles (gmsh OCC kernel) and converted
with :func:`dolfinx.io.gmsh.model_to_mesh`. The cracks are *not* meshed (X-FEM): the mesh is the
uncracked body. Physical tags:

- cells: ``1`` (the plate);
- facets: ``BOTTOM = 1`` (y = -5), ``TOP = 2`` (y = 5), ``LEFT = 3`` (x = -10), ``RIGHT = 4``
  (x = 10), ``HOLES = 5`` (both hole boundaries, traction free).

The plate corners are exported as ``BOTTOM_LEFT``, ``BOTTOM_RIGHT``, ``TOP_LEFT``,
``TOP_RIGHT`` (mesh vertices) for point boundary conditions.

Run as a script to write ``results/bouchard_plate.xdmf`` for a look at the mesh.

Reference:
    P. O. Bouchard, F. Bay, Y. Chastel, Numerical modelling of crack propagation: automatic
    remeshing and comparison of different criteria, Comput. Methods Appl. Mech. Engrg. 192
    (2003) 3887-3908.
"""

from mpi4py import MPI

import gmsh
import numpy as np
from gmsh_model import BOTTOM, HOLES, LEFT, RIGHT, TOP, mesh_2d

import dolfinx_meshfree  # noqa: F401  (sets up PETSc/MPI before dolfinx)

X_MIN, X_MAX, Y_MIN, Y_MAX = -10.0, 10.0, -5.0, 5.0
HOLE_RADIUS = 2.0
HOLE_CENTRES = ((-7.0, 2.0), (7.0, -2.0))
BOTTOM_LEFT, BOTTOM_RIGHT = (X_MIN, Y_MIN), (X_MAX, Y_MIN)
TOP_LEFT, TOP_RIGHT = (X_MIN, Y_MAX), (X_MAX, Y_MAX)
#: Refinement band for ``h_min``: where the cracks of the demo grow, from the mouths at the
#: edges (``y = -2.15`` and ``2.15``) past the holes to the top edge: ``-3 < y < 5``, all x.
#: (Between the hole centres only, ``-7 < x < 7``, ``|y| < 4``, the first kinks were computed on
#: the coarse mesh: the left path 0.09 off the converged one, against 0.006;
#: ``benchmarks/bench_growth_bouchard.py``.)
BAND = (-10.0, 10.0, -3.0, 5.0)
AREA = (X_MAX - X_MIN) * (Y_MAX - Y_MIN) - len(HOLE_CENTRES) * np.pi * HOLE_RADIUS**2


def bouchard_plate(comm, h=0.25, h_min=None, rank=0, band=BAND):
    """Mesh the plate ``[-10, 10] x [-5, 5]`` minus the two holes of radius 2.

    Args:
        comm: MPI communicator of the mesh.
        h: Target mesh size (uniform when ``h_min`` is None).
        h_min: Mesh size in the band ``BAND`` (``-3 < y < 5``, where the cracks grow); it
            grows linearly to ``h`` over a distance 1 outside the band. None: uniform.
        rank: Rank that builds the gmsh model.
        band: The box ``(x_min, x_max, y_min, y_max)`` meshed with ``h_min``.

    Returns:
        ``(msh, facet_tags)``.
    """
    def geometry():
        occ = gmsh.model.occ
        plate = occ.addRectangle(X_MIN, Y_MIN, 0.0, X_MAX - X_MIN, Y_MAX - Y_MIN)
        holes = [occ.addDisk(x, y, 0.0, HOLE_RADIUS, HOLE_RADIUS) for x, y in HOLE_CENTRES]
        cut, _ = occ.cut([(2, plate)], [(2, d) for d in holes])
        surface = cut[0][1]
        occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [surface], 1, name="plate")
        groups = {BOTTOM: [], TOP: [], LEFT: [], RIGHT: [], HOLES: []}
        for _, curve in gmsh.model.getBoundary([(2, surface)], oriented=False):
            c = np.array(occ.getCenterOfMass(1, curve))
            if np.isclose(c[1], Y_MIN):
                groups[BOTTOM].append(curve)
            elif np.isclose(c[1], Y_MAX):
                groups[TOP].append(curve)
            elif np.isclose(c[0], X_MIN):
                groups[LEFT].append(curve)
            elif np.isclose(c[0], X_MAX):
                groups[RIGHT].append(curve)
            else:
                groups[HOLES].append(curve)
        return groups

    return mesh_2d(comm, "bouchard_plate", geometry, h, h_min=h_min, band=band, rank=rank)


if __name__ == "__main__":
    from pathlib import Path

    from dolfinx import io

    msh, ft = bouchard_plate(MPI.COMM_WORLD, 0.5, h_min=0.2)
    out = Path(__file__).resolve().parents[1] / "results"
    out.mkdir(exist_ok=True)
    with io.XDMFFile(msh.comm, str(out / "bouchard_plate.xdmf"), "w") as f:
        f.write_mesh(msh)
        msh.topology.create_connectivity(1, 2)
        f.write_meshtags(ft, msh.geometry)
    print(f"{msh.topology.index_map(2).size_global} cells, facet tags {np.unique(ft.values)}")
