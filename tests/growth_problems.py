"""Problems shared by the crack-growth tests and their subprocess scripts.

Run as a script (``python growth_problems.py <out.npz> <steps> [<folder> [resume [n [cloud]]]]``,
``-`` for no folder, anything else than ``resume`` for a fresh run) it
grows the edge crack and saves the path: the serial-vs-parallel and the kill-and-resume tests
use it.
"""

from __future__ import annotations

import sys

from mpi4py import MPI

import numpy as np

import dolfinx_meshfree as dmf
import ufl
from dolfinx import default_scalar_type, fem, mesh

E, NU = 1.0, 0.3


def tada(a: float, width: float = 1.0) -> float:
    """Tada's K_I of a single edge crack of length a in remote tension sigma = 1 (0.5 %)."""
    r = a / width
    return (1.12 - 0.231 * r + 10.55 * r**2 - 21.72 * r**3 + 30.39 * r**4) * np.sqrt(np.pi * a)


def _elasticity(V):
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)

    return eps, sigma


def _gmsh_rectangle(comm, width: float, h: float):
    """An unstructured (gmsh, Delaunay) triangle mesh of [0, W] x [-W, W] of size h."""
    import gmsh

    from dolfinx.io import gmsh as dgmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("edge_crack")
        s = gmsh.model.occ.addRectangle(0.0, -width, 0.0, width, 2 * width)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [s], 1)
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.model.mesh.generate(2)
        return dgmsh.model_to_mesh(gmsh.model, comm, 0, gdim=2).mesh
    finally:
        gmsh.finalize()


def edge_crack(comm=MPI.COMM_WORLD, n: int = 41, a0: float = 0.2, width: float = 1.0,
               degree: int = 1, mesh_size: float | None = None):
    """Plate [0, W] x [-W, W], edge crack along y = 0 to (a0, 0), traction 1 on top/bottom.

    Vector Lagrange of ``degree`` on an n x (2n + 1) triangle mesh, or on an unstructured
    gmsh mesh of size ``mesh_size``.

    The load is self-equilibrated; a pinned corner and a roller remove the rigid motions
    (their reactions vanish). Odd cell counts put y = 0 inside cells.

    Returns:
        ``(V, forms, bcs, crack)``.
    """
    if mesh_size is None:
        msh = mesh.create_rectangle(comm, [[0.0, -width], [width, width]], [n, 2 * n + 1])
    else:
        msh = _gmsh_rectangle(comm, width, mesh_size)
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
    eps, sigma = _elasticity(V)
    top = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], width))
    bot = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], -width))
    facets = np.concatenate([top, bot])
    tags = np.concatenate([np.full(len(top), 1), np.full(len(bot), 2)]).astype(np.int32)
    order = np.argsort(facets)
    ds = ufl.Measure("ds", domain=msh,
                     subdomain_data=mesh.meshtags(msh, 1, facets[order], tags[order]))

    def forms(u, v):
        return ufl.inner(sigma(u), eps(v)) * ufl.dx, v[1] * ds(1) - v[1] * ds(2)

    def corner(y):
        return mesh.locate_entities_boundary(
            msh, 0, lambda x: np.isclose(x[0], width) & np.isclose(x[1], y))

    zero = default_scalar_type(0.0)
    pin, roller = corner(-width), corner(width)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(i), 0, pin), V.sub(i))
           for i in (0, 1)]
    bcs.append(fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(0), 0, roller), V.sub(0)))
    return V, forms, bcs, dmf.Crack([[-0.1 * width, 0.0], [a0, 0.0]])


def inclined_crack(comm=MPI.COMM_WORLD, n: int = 40, beta_deg: float = 30.0, half: float = 0.25):
    """Unit square, inclined centre crack, the exact Westergaard displacement on the boundary.

    Returns:
        ``(V, forms, bcs, crack, (K_I, K_II) exact)``.
    """
    from dolfinx_meshfree.fracture import williams

    beta, centre = np.radians(beta_deg), (0.5, 0.5)
    msh = mesh.create_unit_square(comm, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    eps, sigma = _elasticity(V)

    def u_exact(x):
        return williams.centre_crack_displacement(x[:2].T, half, beta, 1.0, E, NU, "strain",
                                                  centre=centre).T

    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    zero = fem.Constant(msh, default_scalar_type((0.0, 0.0)))

    def forms(u, v):
        return ufl.inner(sigma(u), eps(v)) * ufl.dx, ufl.inner(zero, v) * ufl.dx

    (t0, _), (t1, _) = williams.centre_crack_tips(half, beta, centre)
    K = (np.sqrt(np.pi * half) * np.cos(beta) ** 2,
         np.sqrt(np.pi * half) * np.sin(beta) * np.cos(beta))
    return V, forms, [fem.dirichletbc(g, dofs)], dmf.Crack([t0, t1]), K


def main(argv: list[str]) -> None:
    out, steps = argv[1], int(argv[2])
    folder = argv[3] if len(argv) > 3 and argv[3] != "-" else None
    resume = len(argv) > 4 and argv[4] == "resume"
    V, forms, bcs, crack = edge_crack(n=int(argv[5]) if len(argv) > 5 else 21, a0=0.2)
    crack = dmf.Crack([[-0.1, 0.05], [0.2, 0.0]])  # a slightly inclined edge crack: it kinks
    cloud = dict(radius=0.15, spacing=0.025) if len(argv) > 6 and argv[6] == "cloud" else None
    sim = dmf.CrackGrowth(V, [crack], forms, bcs, E=E, nu=NU, increment=0.05, tip_radius=0.15,
                          tip_particles=cloud)
    for _ in sim.run(max_steps=steps, output=folder, resume=resume, progress=False):
        pass
    if MPI.COMM_WORLD.rank == 0:
        np.savez(out, path=sim.cracks[0].points,
                 K=np.array([[t.K_I, t.K_II, t.theta] for s in sim.steps for t in s.tips]))


if __name__ == "__main__":
    main(sys.argv)
