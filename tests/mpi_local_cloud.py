"""A cloud on one rank's cells only, on a mesh whose facets were never made (``test_mpi.py``).

A user's script: particles near one corner, a bc from ``locate_dofs_geometrical`` (so
nothing has made the mesh facets yet), the default (projected) rule. Making the facets is
collective; the rules of the enriched cells are made on the ranks holding such cells only,
and they made the facets there: 2 ranks hung. Saves the solution at fixed points.

Usage: python mpi_local_cloud.py OUT.npz (serially or under mpiexec; under mpiexec some rank
must hold no enriched cell, the case this script is for)
"""

import sys

from mpi4py import MPI

import numpy as np
from manufactured import DIRECT, save_results

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh

comm = MPI.COMM_WORLD
msh = mesh.create_unit_square(comm, 12, 12)
V = fem.functionspace(msh, ("Lagrange", 1))
u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
x = ufl.SpatialCoordinate(msh)
a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
L = ufl.exp(x[0] - x[1]) * v * ufl.dx
dofs = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], 1.0))
bc = fem.dirichletbc(0.0, dofs, V)
parts = dmf.sprinkle(msh, 1 / 24, where=lambda x: np.hypot(x[0] - 0.1, x[1] - 0.1) < 0.15)
W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=1)])
without = comm.allreduce(int(len(W.cells) == 0))
if comm.size > 1 and without == 0:
    raise SystemExit("every rank holds enriched cells: not the case this script is for")
uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="local_cloud_",
                       petsc_options=DIRECT).solve()
pts = np.random.default_rng(3).random((40, 2))
save_results(sys.argv[1], {"eval": uh.eval(pts), "eval_gradient": uh.eval_gradient(pts)},
             {"enrichment_dofs": W.num_enrichment_dofs})
