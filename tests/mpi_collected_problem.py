"""Problems freed by the cyclic garbage collector on one rank only (run under mpiexec).

A reference cycle (here a list holding itself; in practice an exception's traceback, as when a
crack growth stops on a failed SIF) keeps a :class:`~dolfinx_meshfree.LinearProblem` alive
until the collector runs, which it may do on one rank and not on the others. Its PETSc objects
must then not be destroyed collectively there (the ranks hung), but later, by the next
problem's set-up on the same communicator. Writes OUT with the communicators lost at the end.

Usage: mpiexec -n 2 python mpi_collected_problem.py OUT.txt
"""

import gc
import sys
from pathlib import Path

from mpi4py import MPI

from manufactured import DIRECT

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh

comm = MPI.COMM_WORLD
msh = mesh.create_unit_square(comm, 8, 8)
V = fem.functionspace(msh, ("Lagrange", 1))
u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
L = v * ufl.dx
msh.topology.create_connectivity(1, 2)
bc = fem.dirichletbc(0.0, fem.locate_dofs_topological(
    V, 1, mesh.exterior_facet_indices(msh.topology)), V)
W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, spacing=1 / 8), order=1)])


def solve():
    p = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="collected_",
                          petsc_options=DIRECT)
    p.solve()
    return p


def free_context_ids() -> int:
    comms = []
    try:
        while len(comms) < 5000:
            comms.append(MPI.COMM_SELF.Dup())
    except MPI.Exception:
        pass
    for c in comms:
        c.Free()
    return len(comms)


gc.disable()  # the collector runs only where this script says
solve()
before = free_context_ids()
for _ in range(3):
    cycle = [solve()]
    cycle.append(cycle)
    del cycle
    if comm.rank == 0:
        gc.collect()  # rank 0 frees the problem here, rank 1 at the end
    comm.barrier()
gc.collect()
solve()  # its set-up destroys the deferred objects of both ranks
lost = comm.allreduce(before - free_context_ids(), op=MPI.MAX)
if comm.rank == 0:
    Path(sys.argv[1]).write_text(f"{lost}\n")
