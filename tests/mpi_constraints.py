"""Solve with Lagrange multipliers and the transformation method; save values at fixed points.

Run serially and under mpiexec by tests/test_constraints.py. Usage: python mpi_constraints.py OUT
"""

import sys

from mpi4py import MPI

import numpy as np
from manufactured import grad_exact, u_exact
from test_constraints import multiplier_error, solve

import dolfinx_meshfree as dmf

pts = np.random.default_rng(3).random((40, 2))
out = []
for method, ms in (("lagrange", dmf.MultiplierSpace(0.25, 1)), ("transformation", None),
                   ("singular_kernel", None)):
    P, uh = solve(8, 2, method, ms, singular=method == "singular_kernel")
    out.append(uh.eval(pts).ravel())
    e = dmf.error_norms(uh, u_exact, grad_exact)
    out.append(np.array([e["L2"], e["H1_semi"], P.constraints.n_global]))
    if method == "lagrange":
        out.append(np.array([multiplier_error(P)]))
res = np.concatenate(out)
if MPI.COMM_WORLD.rank == 0:
    np.save(sys.argv[1], res)
