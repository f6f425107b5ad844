"""Two ways 2 ranks hung, run under mpiexec (``test_mpi.py``); writes OUT with what happened.

1. Problems freed by the cyclic garbage collector on one rank only. A reference cycle (here a
   list holding itself; in practice an exception's traceback, as when a crack growth stops on
   a failed SIF) keeps a :class:`~dolfinx_meshfree.LinearProblem` alive until the collector
   runs, which it may do on one rank and not on the others. Its PETSc objects must then not be
   destroyed collectively there, but later, by the next problem's set-up on the same
   communicator. OUT's first line: the communicators lost at the end.
2. A local evaluation that fails on rank 0 only (a singular RK moment matrix at its points, in
   practice), inside the collective ``eval``, ``eval_gradient``, ``to_dolfinx`` and
   ``error_norms``, and in the set-up of an RK space. Every rank must raise: rank 0 its own
   error, rank 1 a RuntimeError that says another rank failed. OUT's next lines:
   ``operation: rank 0 error, rank 1 error``.

Usage: mpiexec -n 2 python mpi_no_hang.py OUT.txt
"""

import gc
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
from manufactured import DIRECT, free_context_ids

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.function import EnrichedFunction
from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions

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
    p = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="no_hang_",
                          petsc_options=DIRECT)
    return p, p.solve()


lines = []
# 1. problems collected on rank 0 only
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
gc.enable()
solve()  # its set-up destroys the deferred objects of both ranks
lines.append(f"{comm.allreduce(before - free_context_ids(), op=MPI.MAX)}")
problem, uh = solve()

# 2. a local evaluation that fails on rank 0 only
original = EnrichedFunction.values_on_cells


def fails_on_rank_0(self, *args, **kwargs):
    if comm.rank == 0:
        raise ValueError("the evaluation failed here")
    return original(self, *args, **kwargs)


def first_call_fails_on_rank_0(method):
    calls = []

    def wrapped(self, *args, **kwargs):
        calls.append(1)
        if comm.rank == 0 and len(calls) == 1:
            raise ValueError("the evaluation failed here")
        return method(self, *args, **kwargs)

    return wrapped


EnrichedFunction.values_on_cells = fails_on_rank_0
pts = np.random.default_rng(3).random((40, 2))
operations = {
    "eval": lambda: uh.eval(pts),
    "eval_gradient": lambda: uh.eval_gradient(pts),
    "to_dolfinx": lambda: uh.to_dolfinx(),
    "error_norms": lambda: dmf.error_norms(uh, lambda x: 0 * x[0], lambda x: 0 * x[:2]),
}


def space():  # the set-up's first RK evaluation (the moment matrices at the cells) fails
    RKShapeFunctions.evaluate = first_call_fails_on_rank_0(RKShapeFunctions.evaluate)
    dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, spacing=1 / 8), order=1)])


operations["space"] = space
for name, op in operations.items():
    try:
        op()
        got = "no error"
    except Exception as err:
        got = type(err).__name__ + (" (another rank)" if "another MPI rank" in str(err) else "")
    got = comm.gather(got)
    if comm.rank == 0:
        lines.append(f"{name}: {got[0]}, {got[1]}")
if comm.rank == 0:
    Path(sys.argv[1]).write_text("\n".join(lines) + "\n")
