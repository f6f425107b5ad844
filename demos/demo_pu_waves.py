r"""Plane waves on the FE partition of unity (seed eq. 46): Helmholtz at k = 20 and 60.

We solve, in real arithmetic,

.. math::  -\Delta u - k^2 u = 0 \ \text{in}\ (0, 1)^2, \qquad u = \cos(k\,d_0 \cdot x)
           \ \text{on}\ \partial\Omega,

whose solution is the plane wave :math:`u = \cos(k\,d_0 \cdot x)`, :math:`d_0` at the angle
:math:`\pi/7` (none of the enrichment directions). Polynomials need several points per
wavelength and, at high k, many more than that: the pollution error of the Galerkin solution
grows like :math:`k^{p+1} h^{2p}` in 2D. The PU method instead multiplies the P1 hats by
:math:`\cos(k\,d_j \cdot x)` and :math:`\sin(k\,d_j \cdot x)` for ``n_dir`` directions
:math:`d_j` evenly spread over a half circle (seed eq. 46; shifted, :math:`N_I (L - L(x_I))`,
so the FE dofs keep their meaning and ``fem.dirichletbc`` holds them to the data), so each
element carries waves of the right wavelength whatever its size. The Gauss degree of the
enriched cells is raised with :math:`k h` (``degree=``), and the enrichment takes the Dirichlet
data weakly (Nitsche, ``dirichlet_values``).

Lines (relative L2 error against dofs and against wall time, in one run): uniform P1, uniform
P2, and P1 + waves with 8 directions. A second table gives the condition number of the
enriched system against the number of directions on one mesh: the plane waves become nearly
linearly dependent as the directions multiply (Babuška & Melenk's PUFEM observation), which is
what limits the directions in practice (on this mesh 10 directions are numerically singular:
MUMPS breaks down and the solve raises). Output: ``results/pu_waves_k<k>.png``,
``results/pu_waves.bp`` (the k = 20 enriched solution, VTX) and the tables. Set
``DMF_DEMO_QUICK=1`` for a small run (k = 20 only).
"""

import os
import time
from pathlib import Path

import numpy as np
from cost_chart import comm, report, run_ladders

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, io, mesh
from dolfinx.fem.petsc import LinearProblem

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
D0 = np.array([np.cos(np.pi / 7), np.sin(np.pi / 7)])


def exact(k):
    """The plane wave cos(k d0.x) and its gradient, numpy callables of x (3, n)."""
    def u(x):
        return np.cos(k * (D0[0] * x[0] + D0[1] * x[1]))

    def grad(x):
        s = -k * np.sin(k * (D0[0] * x[0] + D0[1] * x[1]))
        return np.array([D0[0] * s, D0[1] * s])

    return u, grad


def helmholtz(n, k, degree=1):
    """The user's dolfinx problem: unit square, Lagrange space, forms and Dirichlet bc."""
    msh = mesh.create_unit_square(comm, n, n)
    V = fem.functionspace(msh, ("Lagrange", degree))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (ufl.inner(ufl.grad(u), ufl.grad(v)) - k**2 * u * v) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(exact(k)[0])
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    return msh, V, a, L, fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))


def relative_l2(uh, k):
    """||u - u_h|| / ||u|| with a fine rule (the dolfinx form of the exact wave in UFL)."""
    msh = uh.function_space.mesh
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.cos(k * (D0[0] * x[0] + D0[1] * x[1]))
    dx = ufl.dx(degree=12)
    e2 = fem.assemble_scalar(fem.form((uh - ue) ** 2 * dx))
    u2 = fem.assemble_scalar(fem.form(ue**2 * dx))
    return np.sqrt(comm.allreduce(e2) / comm.allreduce(u2))


def solve_fe(n, k, degree):
    t0 = time.perf_counter()
    _, V, a, L, bc = helmholtz(n, k, degree)
    uh = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="fe_", petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    return dict(dofs=V.dofmap.index_map.size_global, L2=relative_l2(uh, k), time=elapsed)


def wave_space(msh, V, k, n_dir):
    """P1 + cos/sin plane waves in ``n_dir`` directions over the half circle, on every node."""
    x = ufl.SpatialCoordinate(msh)
    angles = np.pi * np.arange(n_dir) / n_dir
    phases = [k * (np.cos(t) * x[0] + np.sin(t) * x[1]) for t in angles]
    h = 1.0 / msh.topology.index_map(2).size_global ** 0.5  # ~ the cell size
    degree = int(min(30, 8 + 4 * k * h))  # the waves oscillate k h radians per cell
    waves = dmf.PUEnrichment([ufl.cos(p) for p in phases] + [ufl.sin(p) for p in phases],
                             degree=degree)
    return dmf.EnrichedSpace(V, [waves])


def solve_waves(n, k, n_dir=8, condition=False):
    t0 = time.perf_counter()
    msh, V, a, L, bc = helmholtz(n, k)
    W = wave_space(msh, V, k, n_dir)
    u_ex, g_ex = exact(k)
    problem = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="pu_",
                                petsc_options=DIRECT, dirichlet_values=[u_ex])
    uh = problem.solve()
    elapsed = time.perf_counter() - t0
    err = dmf.error_norms(uh, u_ex, g_ex)
    row = dict(dofs=V.dofmap.index_map.size_global + W.num_enrichment_dofs,
               L2=err["L2"] / err["L2_exact"], time=elapsed, uh=uh)
    if condition:
        row["cond"] = problem.condition_number()
    return row


for k in [20] if QUICK else [20, 60]:
    # cells per unit length: P1/P2 need several points per wavelength 2 pi / k, and more at
    # high k (pollution); the waves need none
    fe = [int(k * s) for s in ((1, 2, 4) if QUICK else (1, 2, 4, 8))]
    pu = [4, 8] if QUICK else [4, 8, 16]
    results = run_ladders({
        "P1 + 8 plane waves": (pu, lambda n, k=k: solve_waves(n, k)),
        "P1 uniform": (fe, lambda n, k=k: solve_fe(n, k, 1)),
        "P2 uniform": (fe[:-1], lambda n, k=k: solve_fe(n, k, 2)),
    })
    report(results, f"Helmholtz, plane wave, k = {k}", OUT / f"pu_waves_k{k}.png",
           error="L2", per="h")

# --- conditioning against the number of directions (one mesh, k = 20) ---------------------------
rows = {nd: solve_waves(8, 20, nd, condition=True) for nd in (2, 4, 6, 8)}
if comm.rank == 0:
    print("k = 20, 8 x 8 mesh: directions, dofs, relative L2 error, condition number")
    for nd, r in rows.items():
        print(f"  {nd:>2d} {r['dofs']:>6d} {r['L2']:>10.3e} {r['cond']:>10.2e}")

u_out = rows[8]["uh"].to_dolfinx()
u_out.name = "u"
with io.VTXWriter(comm, str(OUT / "pu_waves.bp"), [u_out], engine="BP4") as vtx:
    vtx.write(0.0)
if comm.rank == 0:
    print(f"wrote {OUT}/pu_waves_k*.png and pu_waves.bp")
