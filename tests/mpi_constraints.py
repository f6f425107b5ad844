"""Solve with Lagrange multipliers and the transformation method; save values at fixed points.

Run serially and under mpiexec by tests/test_constraints.py. Usage: python mpi_constraints.py OUT
"""

import sys

from mpi4py import MPI

import numpy as np
from manufactured import grad_exact, save_results, u_exact
from test_constraints import multiplier_error, solve

import dolfinx_meshfree as dmf

pts = np.random.default_rng(3).random((40, 2))
values, counts, norms = {}, {}, {}
for method, ms in (("lagrange", dmf.MultiplierSpace(0.25, 1)), ("transformation", None),
                   ("singular_kernel", None)):
    P, uh = solve(8, 2, method, ms, singular=method == "singular_kernel")
    values[f"{method}.eval"] = uh.eval(pts)
    e = dmf.error_norms(uh, u_exact, grad_exact)
    norms[f"{method}.L2"], norms[f"{method}.H1_semi"] = e["L2"], e["H1_semi"]
    counts[f"{method}.constraints"] = P.constraints.n_global
    if method == "lagrange":
        norms[f"{method}.multiplier_error"] = multiplier_error(P)
save_results(sys.argv[1], values, counts, MPI.COMM_WORLD, norms)
