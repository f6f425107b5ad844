r"""Gmsh geometry: quarter of a square plate with a central circular hole.

The quarter :math:`[0, L]^2 \setminus \{r < a\}` is meshed with triangles (gmsh OCC kernel)
and converted with :func:`dolfinx.io.gmsh.model_to_mesh`. Physical tags:

- cells: ``1`` (the plate);
- facets: ``LEFT = 1`` (x = 0, symmetry), ``BOTTOM = 2`` (y = 0, symmetry), ``RIGHT = 3``
  (x = L), ``TOP = 4`` (y = L), ``HOLE = 5`` (r = a, traction free).

Run as a script to write ``results/plate_hole.xdmf`` for a look at the mesh.
"""

from mpi4py import MPI

import gmsh
import numpy as np

import dolfinx_meshfree  # noqa: F401  (sets up PETSc/MPI before dolfinx)
from dolfinx.io import gmsh as gmshio

LEFT, BOTTOM, RIGHT, TOP, HOLE = 1, 2, 3, 4, 5


def plate_with_hole(comm, h, radius=1.0, length=5.0, h_hole=None, rank=0):
    """Mesh the quarter plate ``[0, length]^2`` minus the disc ``r < radius``.

    Args:
        comm: MPI communicator of the mesh.
        h: Target mesh size away from the hole.
        radius: Hole radius a.
        length: Side L of the quarter plate.
        h_hole: Mesh size on the hole (default ``h``: a uniform mesh); grows linearly to ``h``
            over a distance ``radius`` from the hole.
        rank: Rank that builds the gmsh model.

    Returns:
        ``(msh, cell_tags, facet_tags)``.
    """
    h_hole = h if h_hole is None else h_hole
    started = gmsh.isInitialized()
    if not started:
        gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("plate_hole")
    if comm.rank == rank:
        occ = gmsh.model.occ
        plate = occ.addRectangle(0.0, 0.0, 0.0, length, length)
        hole = occ.addDisk(0.0, 0.0, 0.0, radius, radius)
        cut, _ = occ.cut([(2, plate)], [(2, hole)])
        surface = cut[0][1]
        occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [surface], 1, name="plate")
        groups = {LEFT: [], BOTTOM: [], RIGHT: [], TOP: [], HOLE: []}
        for _, curve in gmsh.model.getBoundary([(2, surface)], oriented=False):
            c = np.array(occ.getCenterOfMass(1, curve))
            if np.isclose(c[0], 0.0):
                groups[LEFT].append(curve)
            elif np.isclose(c[1], 0.0):
                groups[BOTTOM].append(curve)
            elif np.isclose(c[0], length):
                groups[RIGHT].append(curve)
            elif np.isclose(c[1], length):
                groups[TOP].append(curve)
            else:
                groups[HOLE].append(curve)
        names = {LEFT: "left", BOTTOM: "bottom", RIGHT: "right", TOP: "top", HOLE: "hole"}
        for tag, curves in groups.items():
            gmsh.model.addPhysicalGroup(1, curves, tag, name=names[tag])
        # mesh size: h_hole on the hole, growing linearly to h at distance `radius`
        field = gmsh.model.mesh.field
        dist = field.add("Distance")
        field.setNumbers(dist, "CurvesList", groups[HOLE])
        thr = field.add("Threshold")
        field.setNumber(thr, "InField", dist)
        field.setNumber(thr, "SizeMin", h_hole)
        field.setNumber(thr, "SizeMax", h)
        field.setNumber(thr, "DistMin", 0.0)
        field.setNumber(thr, "DistMax", radius)
        field.setAsBackgroundMesh(thr)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.model.mesh.generate(2)
    data = gmshio.model_to_mesh(gmsh.model, comm, rank, gdim=2)
    gmsh.model.remove()
    if not started:
        gmsh.finalize()
    return data.mesh, data.cell_tags, data.facet_tags


if __name__ == "__main__":
    from pathlib import Path

    from dolfinx import io

    msh, ct, ft = plate_with_hole(MPI.COMM_WORLD, 0.4, h_hole=0.1)
    out = Path(__file__).resolve().parents[1] / "results"
    out.mkdir(exist_ok=True)
    with io.XDMFFile(msh.comm, str(out / "plate_hole.xdmf"), "w") as f:
        f.write_mesh(msh)
        msh.topology.create_connectivity(1, 2)
        f.write_meshtags(ft, msh.geometry)
    print(f"{msh.topology.index_map(2).size_global} cells, facet tags {np.unique(ft.values)}")
