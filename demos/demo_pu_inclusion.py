r"""Circular inclusion on a mesh that ignores it: the ridge enrichment against P1, P2, refinement.

A stiff disc r < a (E = 10) in a matrix (E = 1), ν = 0.3, plane strain, under the radial
displacement :math:`u_r(b) = b` of the bimaterial cylinder (Sukumar et al. 2001): the exact
displacement is :math:`u_r = c_1 r` inside and :math:`c_2 r + c_3 / r` outside (continuity of
:math:`u_r` and :math:`\sigma_{rr}` at r = a; derived in ``tests/test_pu_interfaces.py``). Its
gradient jumps across r = a, so on a structured mesh that does not fit the circle P1 (and P2)
converge like :math:`h^{1/2}` in H1. The kink is known: one function on the FE partition of
unity, the ridge of Moës et al. (2003), ``dmf.PUEnrichment.ridge(level_set=phi)`` with
:math:`\phi = r - a`, on the nodes of the cut cells, integrated on the level-set sub-triangles
(the coefficient ``ufl.conditional(r < a, E_in, E_out)`` is sampled on one side per point).

The same run solves uniform P1 and P2 and P1 on meshes refined three times near the interface
with ``dolfinx.mesh.refine``, and charts the H1 error against dofs and against wall time (mesh,
space, assembly and solve; every method is run once first so that no JIT compilation is
timed). The FE errors are integrated by dolfinx with a degree-8 rule (it straddles the
interface in cut cells), the enriched ones by the plugin on the sub-triangles. Output:
``results/pu_inclusion.png``, ``results/pu_inclusion.bp`` (VTX: the enriched displacement on
the finest mesh, interpolated into P3) and a table. Set ``DMF_DEMO_QUICK=1`` for a small run.
"""

import os
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
from cost_chart import report, run_ladders

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, io, mesh
from dolfinx.fem.petsc import LinearProblem

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
A, B = 0.4123, 2.0  # interface radius (no node on it), radius of the loaded cylinder
E_IN, E_OUT, NU = 10.0, 1.0, 0.3


# --- the exact solution of the bimaterial cylinder ---------------------------------------------
def lame(E):
    return E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))


(l1, m1), (l2, m2) = lame(E_IN), lame(E_OUT)
C1, C2, C3 = np.linalg.solve([[A, -A, -1 / A], [2 * (l1 + m1), -2 * (l2 + m2), 2 * m2 / A**2],
                              [0, B, 1 / B]], [0.0, 0.0, B])


def u_exact(x):
    r2 = np.maximum(x[0] ** 2 + x[1] ** 2, 1e-300)
    f = np.where(r2 < A**2, C1, C2 + C3 / r2)
    return np.array([f * x[0], f * x[1]])


def grad_exact(x):
    r2 = np.maximum(x[0] ** 2 + x[1] ** 2, 1e-300)
    g = np.zeros((2, 2, x.shape[1]))
    for i in range(2):
        for j in range(2):
            outside = C2 * (i == j) + C3 * ((i == j) / r2 - 2 * x[i] * x[j] / r2**2)
            g[i, j] = np.where(r2 < A**2, C1 * (i == j), outside)
    return g


# --- meshes: uniform, and refined near the interface -------------------------------------------
def square(n):
    return mesh.create_rectangle(comm, [[-1.0, -1.0], [1.0, 1.0]], [n, n])


def refined_square(n, levels=3):
    """square(n), then ``levels`` refinements of the cells within 1.5 cell sizes of r = a."""
    msh = square(n)
    for level in range(levels):
        cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
        mid = mesh.compute_midpoints(msh, 2, cells)
        near = cells[np.abs(np.hypot(mid[:, 0], mid[:, 1]) - A) < 1.5 * (2.0 / n) / 2**level]
        msh.topology.create_entities(1)
        msh = mesh.refine(msh, mesh.compute_incident_entities(msh.topology, near, 2, 1))[0]
    return msh


# --- the user's problem: elasticity with a coefficient that jumps at r = a ---------------------
def elasticity(msh, degree):
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
    x = ufl.SpatialCoordinate(msh)
    E = ufl.conditional(ufl.lt(ufl.sqrt(x[0] ** 2 + x[1] ** 2), A), E_IN, E_OUT)
    lmbda, mu = E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(2 * mu * eps(u) + lmbda * ufl.tr(eps(u)) * ufl.Identity(2), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, (0.0, 0.0)), v) * ufl.dx
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    return V, a, L, fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))


def fe_error(uh):
    msh = uh.function_space.mesh
    x = ufl.SpatialCoordinate(msh)
    r = ufl.sqrt(x[0] ** 2 + x[1] ** 2)
    e = ufl.grad(uh - ufl.conditional(ufl.lt(r, A), C1, C2 + C3 / r**2) * x)
    h1 = fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx(degree=8)))
    return np.sqrt(comm.allreduce(h1))


def solve_fe(make_mesh, degree, label):
    t0 = time.perf_counter()
    V, a, L, bc = elasticity(make_mesh(), degree)
    uh = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="fe_", petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    return dict(label=label, dofs=V.dofmap.index_map.size_global * 2, H1=fe_error(uh),
                time=elapsed)


def solve_ridge(n, keep=None):
    t0 = time.perf_counter()
    V, a, L, bc = elasticity(square(n), 1)
    ridge = dmf.PUEnrichment.ridge(level_set=lambda x: np.hypot(x[0], x[1]) - A)
    W = dmf.EnrichedSpace(V, [ridge])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="ridge_",
                           petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    if keep is not None:
        keep["uh"] = uh
    return dict(label="P1 + ridge", dofs=V.dofmap.index_map.size_global * 2
                + W.num_enrichment_dofs, H1=dmf.error_norms(uh, u_exact, grad_exact)["H1_semi"],
                time=elapsed)


sizes = [8, 16, 32] if QUICK else [8, 16, 32, 64, 128]
finest = {}
results = run_ladders({
    "P1 + ridge": (sizes, lambda n: solve_ridge(n, finest)),
    "P1 uniform": ([2 * s for s in sizes],  # P1 is cheap: one size finer
                   lambda n: solve_fe(lambda: square(n), 1, "P1 uniform")),
    "P2 uniform": (sizes, lambda n: solve_fe(lambda: square(n), 2, "P2 uniform")),
    "P1 refined at r = a": (sizes, lambda n: solve_fe(lambda: refined_square(n), 1,
                                                      "P1 refined at r = a")),
})
report(results, f"circular inclusion, E_in/E_out = {E_IN / E_OUT:g}", OUT / "pu_inclusion.png")

# --- output: VTX of the enriched displacement on the finest mesh (collective) --------------------
u_out = finest["uh"].to_dolfinx()
u_out.name = "displacement"
with io.VTXWriter(comm, str(OUT / "pu_inclusion.bp"), [u_out], engine="BP4") as vtx:
    vtx.write(0.0)
if comm.rank == 0:
    print(f"wrote {OUT}/pu_inclusion.bp")
