r"""L-shaped domain: the corner singularity as a PU enrichment, against P1, P2 and local refinement.

On :math:`\Omega = (-1, 1)^2 \setminus [0, 1] \times [-1, 0]` the harmonic function

.. math::  u = r^{2/3} \sin\bigl(\tfrac23 \theta\bigr), \qquad \theta \in [0, 3\pi/2],

solves :math:`-\Delta u = 0` with its own Dirichlet data. Its gradient grows like
:math:`r^{-1/3}` at the re-entrant corner, so uniform P1 (and P2) converge like :math:`h^{2/3}` in
H1. Where the character of the solution is known, one function on the FE partition of unity
does what a graded mesh does (seed eqs. 45–47): ``dmf.PUEnrichment([r^(2/3) sin(2θ/3)])`` on the
nodes within 0.5 of the corner, shifted (:math:`N_I (L - L(x_I))`: the FE dofs keep their
meaning and ``fem.dirichletbc`` works unchanged), with the almost-polar rule in the corner cells
(``singular_point``) and the ramp-corrected blending of Fries (2008).

The same run solves uniform P1 and P2 and P1 on meshes refined toward the corner with
``dolfinx.mesh.refine`` (a few levels of the cells near the corner), and charts the H1 error
against dofs and against wall time (mesh, space, assembly and solve; every method is run once
first so that no JIT compilation is timed). Output: ``results/pu_corner.png`` and a table.
Set ``DMF_DEMO_QUICK=1`` for a small run.
"""

import os
import time
from pathlib import Path

from mpi4py import MPI

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx.fem.petsc import LinearProblem

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
ALPHA = 2.0 / 3.0
RADIUS = 0.5  # enriched nodes: r <= RADIUS


# --- the exact solution, in numpy and in UFL -------------------------------------------------
def polar(x):
    """r and theta in [0, 3 pi/2] (the branch cut at theta = -pi/4 lies outside the domain)."""
    th = np.arctan2(x[1], x[0])
    return np.hypot(x[0], x[1]), np.where(th < -np.pi / 4, th + 2 * np.pi, th)


def u_exact(x):
    r, th = polar(x)
    return r**ALPHA * np.sin(ALPHA * th)


def grad_exact(x):
    r, th = polar(x)
    r = np.maximum(r, 1e-300)
    return ALPHA * r ** (ALPHA - 1) * np.array([np.sin((ALPHA - 1) * th),
                                                np.cos((ALPHA - 1) * th)])


def u_ufl(msh):
    x = ufl.SpatialCoordinate(msh)
    th = ufl.atan2(x[1], x[0])
    th = ufl.conditional(ufl.lt(th, -np.pi / 4), th + 2 * np.pi, th)
    return (x[0] ** 2 + x[1] ** 2) ** (ALPHA / 2) * ufl.sin(ALPHA * th)


# --- meshes: uniform, and refined toward the corner -------------------------------------------
def l_shape(n):
    """Uniform mesh (h = 1/n) of (-1, 1)^2 without the quadrant x > 0, y < 0."""
    square = mesh.create_rectangle(comm, [[-1.0, -1.0], [1.0, 1.0]], [2 * n, 2 * n])
    cells = np.arange(square.topology.index_map(2).size_local, dtype=np.int32)
    mid = mesh.compute_midpoints(square, 2, cells)
    return mesh.create_submesh(square, 2, cells[(mid[:, 0] < 0.0) | (mid[:, 1] > 0.0)])[0]


def refined_l_shape(n, levels):
    """l_shape(n), then ``levels`` refinements of the cells within 0.5^l of the corner."""
    msh = l_shape(n)
    for level in range(1, levels + 1):
        cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
        mid = mesh.compute_midpoints(msh, 2, cells)
        near = cells[np.hypot(mid[:, 0], mid[:, 1]) < 0.5**level]
        msh.topology.create_entities(1)
        edges = mesh.compute_incident_entities(msh.topology, near, 2, 1)
        msh = mesh.refine(msh, edges)[0]
    return msh


# --- the user's problem: Laplace with exact Dirichlet data -----------------------------------
def laplace(msh, degree):
    V = fem.functionspace(msh, ("Lagrange", degree))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    return V, a, L, fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))


def solve_fe(make_mesh, degree, label):
    t0 = time.perf_counter()
    msh = make_mesh()
    V, a, L, bc = laplace(msh, degree)
    uh = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="fe_", petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    e = ufl.grad(uh - u_ufl(msh))
    h1 = fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx(degree=8)))
    return dict(label=label, dofs=V.dofmap.index_map.size_global,
                H1=np.sqrt(comm.allreduce(h1)), time=elapsed)


def solve_enriched(n):
    t0 = time.perf_counter()
    msh = l_shape(n)
    V, a, L, bc = laplace(msh, 1)
    corner = dmf.PUEnrichment([u_ufl(msh)], where=dmf.near_point([0, 0], RADIUS),
                              singular_point=[0, 0], blending="corrected")
    W = dmf.EnrichedSpace(V, [corner])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="pu_", petsc_options=DIRECT,
                           dirichlet_values=[u_exact]).solve()
    elapsed = time.perf_counter() - t0
    err = dmf.error_norms(uh, u_exact, grad_exact)
    return dict(label="P1 + corner PU", dofs=V.dofmap.index_map.size_global
                + W.num_enrichment_dofs, H1=err["H1_semi"], time=elapsed)


sizes = [8, 16, 32] if QUICK else [8, 16, 32, 64, 128]
methods = {
    "P1 + corner PU": lambda n: solve_enriched(n),
    "P1 uniform": lambda n: solve_fe(lambda: l_shape(n), 1, "P1 uniform"),
    "P2 uniform": lambda n: solve_fe(lambda: l_shape(n), 2, "P2 uniform"),
    # the corner refined log2(n / 2) times (cells down to h / (n / 2) at the corner)
    "P1 refined to the corner": lambda n: solve_fe(
        lambda: refined_l_shape(n, int(np.log2(n)) - 1), 1, "P1 refined to the corner"),
}
ladders = {"P1 uniform": [2 * s for s in sizes]}  # P1 is cheap: one size finer
results = {}
for name, run in methods.items():
    run(4)  # JIT warm-up, not timed
    results[name] = [run(n) for n in ladders.get(name, sizes)]

# --- table, rates and who wins per second ------------------------------------------------------
if comm.rank == 0:
    print(f"L-shape, u = r^(2/3) sin(2 theta/3), {comm.size} rank(s)")
    print(f"{'method':<26} {'dofs':>7} {'H1 error':>10} {'rate/h':>7} {'time [s]':>9}")
    for name, rows in results.items():
        for i, r in enumerate(rows):
            p = rows[i - 1]
            slope = -2 * np.log(r["H1"] / p["H1"]) / np.log(r["dofs"] / p["dofs"]) if i else 0
            rate = f"{slope:.2f}" if i else ""
            print(f"{name:<26} {r['dofs']:>7d} {r['H1']:>10.3e} {rate:>7} {r['time']:>9.2f}")
    # the time each method needs for a given error: log-log interpolation between its runs,
    # or extrapolation from its last two runs (marked *) below its finest error
    def time_at(rows, target):
        e = np.log([r["H1"] for r in rows])
        t = np.log([r["time"] for r in rows])
        if np.log(target) >= e[-1] - 1e-12:
            return float(np.exp(np.interp(np.log(target), e[::-1], t[::-1]))), False
        slope = (t[-1] - t[-2]) / (e[-1] - e[-2])
        return float(np.exp(t[-1] + slope * (np.log(target) - e[-1]))), True

    finest = [rows[-1]["H1"] for rows in results.values()]
    for target in sorted(finest, reverse=True):  # the finest error of each method
        need = {k: time_at(rows, target) for k, rows in results.items()}
        best = min(need, key=lambda k: need[k][0])
        print(f"time to reach the H1 error {target:.2e} (* extrapolated): " + ", ".join(
            f"{k} {v:.2f} s{'*' if ex else ''}" for k, (v, ex) in need.items()))
        print(f"  winner per second: {best}, " + ", ".join(
            f"{need[k][0] / need[best][0]:.1f}x faster than {k}" for k in need if k != best))

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for name, rows in results.items():
        for ax, key in zip(axes, ("dofs", "time")):
            ax.loglog([r[key] for r in rows], [r["H1"] for r in rows], "o-", label=name)
    axes[0].set(xlabel="dofs", ylabel="H1 error", title="error against dofs")
    axes[1].set(xlabel="wall time [s] (mesh, space, assembly, solve)", ylabel="H1 error",
                title="error against wall time")
    axes[0].legend()
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.savefig(OUT / "pu_corner.png", dpi=130)
    plt.close(fig)
    print(f"wrote {OUT}/pu_corner.png")
