r"""Poisson problem with a sharp internal layer: P1 + local RK particles.

We solve

.. math::  -\Delta u = f \ \text{in}\ \Omega = (0, 1)^2, \qquad u = g \ \text{on}\ \partial\Omega,

with the manufactured "circular wave front" solution

.. math::  u(x) = \arctan\bigl(\alpha\,(r(x) - r_0)\bigr), \qquad r(x) = |x - x_c|,

:math:`x_c = (-0.05, -0.05)`, :math:`r_0 = 0.7`, :math:`\alpha = 40`. The solution jumps by
about :math:`\pi` across a layer of width :math:`\sim 1/\alpha` around the circle
:math:`r = r_0`; away from it, it is smooth and nearly flat. A coarse P1 mesh cannot resolve
the layer, and refining it everywhere wastes dofs where the solution is flat.

Instead we keep the coarse P1 space :math:`V_h` and add reproducing-kernel (RK) particles,
sprinkled only in a band :math:`|r - r_0| < w` around the layer. The enriched space is
hierarchical,

.. math::  u^h = \sum_J N_J a_J + \sum_I R\,(\Psi_I - I_h \Psi_I)\, d_I,

where :math:`\Psi_I` are order-2 RK shape functions of the particles, :math:`I_h` the P1
interpolant (so the enrichment vanishes at the FE nodes) and :math:`R` a ramp that blends the
enrichment to zero near the edge of the particle cloud. The user's UFL forms ``a`` and ``L``
are assembled unchanged by :class:`dolfinx_meshfree.LinearProblem`; the FE dofs carry the
ordinary Dirichlet condition and the enrichment gets the exact data weakly (Nitsche).

What to look at: the table compares P1 on the coarse mesh, the same mesh with local RK
enrichment, P1 on a uniformly refined mesh with about the same number of dofs, and a much
finer P1 mesh, which shows how many dofs plain P1 needs to match the enriched H1 error.
``poisson_layer_cost.png`` and the second table chart the H1 error against dofs and wall time
for P1 + RK (particles at a third and at half the mesh size), uniform P1 and P2, and P1
refined toward the layer with ``dolfinx.mesh.refine``,
in one run, with the winner per second at each method's finest error. The other
PNG files show the solution, the particles over the mesh (cells where the enrichment is fully
active or blended) and the pointwise error of P1 and P1 + RK on the coarse mesh.

Set ``DMF_DEMO_QUICK=1`` for a small, fast run and ``DMF_DEMO_OUT=dir`` to write elsewhere than
``results/`` (both used by the test suite).
"""

import os
import time
from pathlib import Path

from mpi4py import MPI

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from cost_chart import report, run_ladders
from matplotlib.tri import Triangulation

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, io, mesh
from dolfinx.fem.petsc import LinearProblem

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD

ALPHA, R0, XC = 40.0, 0.7, (-0.05, -0.05)
N_COARSE = 8 if QUICK else 16  # coarse mesh: N x N squares, 2 triangles each
BAND = 0.2  # particles where |r - r0| < BAND (wider than the layer: the ramp eats ~ 2.5 h_p)
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}


# --- exact solution (numpy, for Dirichlet data and error norms) ---------------------------------
def radius(x):
    return np.hypot(x[0] - XC[0], x[1] - XC[1])


def u_exact(x):
    return np.arctan(ALPHA * (radius(x) - R0))


def grad_exact(x):
    r = radius(x)
    du = ALPHA / (1.0 + (ALPHA * (r - R0)) ** 2)  # du/dr
    return np.array([du * (x[0] - XC[0]) / r, du * (x[1] - XC[1]) / r])


# --- the user's problem: ordinary dolfinx/UFL code ---------------------------------------------
def layer_mesh(n, levels=0):
    """n x n unit square; then ``levels`` refinements of the cells within 0.2 / 2^l of r0."""
    msh = mesh.create_unit_square(comm, n, n)
    for level in range(levels):
        cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
        mid = mesh.compute_midpoints(msh, 2, cells).T
        near = cells[np.abs(radius(mid) - R0) < BAND / 2**level]
        msh.topology.create_entities(1)
        msh = mesh.refine(msh, mesh.compute_incident_entities(msh.topology, near, 2, 1))[0]
    return msh


def poisson(n, degree=1, levels=0):
    """Unit square mesh, P1 space, forms a, L and the Dirichlet bc for the layer problem."""
    msh = layer_mesh(n, levels)
    V = fem.functionspace(msh, ("Lagrange", degree))
    x = ufl.SpatialCoordinate(msh)
    r = ufl.sqrt((x[0] - XC[0]) ** 2 + (x[1] - XC[1]) ** 2)
    ue = ufl.atan(ALPHA * (r - R0))
    f = -ufl.div(ufl.grad(ue))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = f * v * ufl.dx(metadata={"quadrature_degree": 8})
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    boundary = mesh.exterior_facet_indices(msh.topology)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, boundary))
    return msh, V, a, L, bc, ue


def fe_errors(uh, ue):
    dx = ufl.dx(metadata={"quadrature_degree": 8})
    e = uh - ue
    l2 = fem.assemble_scalar(fem.form(e * e * dx))
    h1 = fem.assemble_scalar(fem.form(ufl.inner(ufl.grad(e), ufl.grad(e)) * dx))
    return np.sqrt(comm.allreduce(l2)), np.sqrt(comm.allreduce(h1))


def solve_p1(n, label, degree=1, levels=0):
    t0 = time.perf_counter()
    _, V, a, L, bc, ue = poisson(n, degree, levels)
    uh = LinearProblem(a, L, bcs=[bc], petsc_options_prefix=f"p1_{n}_",
                       petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    l2, h1 = fe_errors(uh, ue)
    return dict(label=label, dofs=V.dofmap.index_map.size_global, L2=l2, H1=h1, time=elapsed,
                uh=uh)


def in_band(x):
    return np.abs(radius(x) - R0) < BAND


def solve_enriched(n, per_cell=3):
    """P1 on the n x n mesh + order-2 RK particles in the band: the table row and the objects.

    The particle spacing is the mesh size over ``per_cell`` (3: a third of the mesh size).
    """
    t0 = time.perf_counter()
    msh, V, a, L, bc, _ = poisson(n)
    particles = dmf.sprinkle(msh, 1.0 / (per_cell * n), where=in_band, jitter=0.2, seed=1)
    rk = dmf.RKEnrichment(particles, order=2, kernel="cubic_spline", support=2.5)
    W = dmf.EnrichedSpace(V, [rk])
    problem = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="enr_",
                                petsc_options=DIRECT, dirichlet_values=[u_exact])
    uh = problem.solve()
    elapsed = time.perf_counter() - t0
    err = dmf.error_norms(uh, u_exact, grad_exact)
    ndofs = V.dofmap.index_map.size_global + W.num_enrichment_dofs
    row = dict(label=f"P1 + RK (order 2), {n}x{n}", dofs=ndofs, L2=err["L2"],
               H1=err["H1_semi"], time=elapsed)
    return row, dict(msh=msh, V=V, W=W, rk=rk, particles=particles, uh=uh)


def main():
    # --- 1. P1 on the coarse mesh, and on refined meshes ------------------------------------------
    # (the first solve also JIT-compiles the forms; run the demo twice to see warm timings)
    rows = [solve_p1(N_COARSE, f"P1, {N_COARSE}x{N_COARSE}")]
    coarse_p1 = rows[0]["uh"]

    # --- 2. P1 + RK particles in a band around the layer ------------------------------------------
    row, enr = solve_enriched(N_COARSE)
    rows.append(row)
    msh, W, rk, particles, uh = enr["msh"], enr["W"], enr["rk"], enr["particles"], enr["uh"]
    ndofs = row["dofs"]

    # --- 3. P1 on a mesh refined to about the same number of dofs, and a fine reference -----------
    n_same = round(np.sqrt(ndofs)) - 1
    rows.append(solve_p1(n_same, f"P1, {n_same}x{n_same} (same dofs)"))
    n_fine = 4 * N_COARSE if QUICK else 16 * N_COARSE
    rows.append(solve_p1(n_fine, f"P1, {n_fine}x{n_fine}"))

    if comm.rank == 0:
        print(f"Layer alpha = {ALPHA}, {particles.x.shape[0]} particles (rank 0), "
              f"{W.num_enrichment_dofs} enrichment dofs, {rk.num_active_cells} enriched cells "
              f"({rk.num_blend_cells} blended), null-space dimension removed: "
              f"{W.null_space.dimension if W.null_space else 0}")
        print(f"{'method':<34} {'dofs':>7} {'L2 error':>10} {'H1 error':>10} {'time [s]':>9}")
        for row in rows:
            print(f"{row['label']:<34} {row['dofs']:>7d} {row['L2']:>10.3e} {row['H1']:>10.3e} "
                  f"{row['time']:>9.2f}")

    # --- output: VTX of the enriched solution (interpolated into P3 to show the enrichment) -------
    u_out = uh.to_dolfinx()
    u_out.name = "u"
    with io.VTXWriter(comm, str(OUT / "poisson_layer_enriched.bp"), [u_out], engine="BP4") as vtx:
        vtx.write(0.0)

    # --- PNGs (serial plotting of the rank-local part) --------------------------------------------
    ng = 101 if QUICK else 241
    s = np.linspace(0.0, 1.0, ng)
    X, Y = np.meshgrid(s, s)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    u_rk = uh.eval(pts)[:, 0].reshape(X.shape)
    u_ex = u_exact(pts.T).reshape(X.shape)
    # the plain P1 solution on the same grid: as an EnrichedFunction with zero enrichment
    p1_on_W = dmf.EnrichedFunction(W)
    p1_on_W.fe.x.array[:] = coarse_p1.x.array
    u_p1 = p1_on_W.eval(pts)[:, 0].reshape(X.shape)

    if comm.rank == 0:
        xy = msh.geometry.x[:, :2]
        cells = msh.geometry.dofmaps[0][: msh.topology.index_map(2).size_local]
        tri = Triangulation(xy[:, 0], xy[:, 1], cells)

        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        im = ax.imshow(u_rk, origin="lower", extent=(0, 1, 0, 1), cmap="viridis")
        ax.triplot(tri, lw=0.3, color="w", alpha=0.5)
        fig.colorbar(im, ax=ax, label="$u_h$")
        ax.set_title(f"P1 + RK solution ({N_COARSE}x{N_COARSE} mesh)")
        fig.savefig(OUT / "poisson_layer_solution.png", dpi=150, bbox_inches="tight")
        plt.close(fig)

        fig, ax = plt.subplots(figsize=(5.5, 5.5))
        state = np.zeros(len(cells))  # 0: FE only, 1: blended, 2: fully enriched
        state[rk.cells] = 1
        state[rk.cells[rk._full[rk.cells]]] = 2  # private attribute: plot only
        ax.tripcolor(tri, facecolors=state, cmap="Blues", vmin=0, vmax=3, edgecolors="k", lw=0.3)
        ax.plot(particles.x[:, 0], particles.x[:, 1], ".", ms=2.5, color="C3", label="RK particles")
        t = np.linspace(0, np.pi / 2, 200)
        ax.plot(XC[0] + R0 * np.cos(t), XC[1] + R0 * np.sin(t), "k--", lw=1, label="$r = r_0$")
        ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal",
               title="particles; dark: enriched cells, light: blended")
        ax.legend(loc="upper right", fontsize=8)
        fig.savefig(OUT / "poisson_layer_particles.png", dpi=150, bbox_inches="tight")
        plt.close(fig)

        fig, axes = plt.subplots(1, 2, figsize=(10, 4.3), constrained_layout=True)
        emax = np.abs(u_p1 - u_ex).max()
        for ax, uu, name in ((axes[0], u_p1, "P1"), (axes[1], u_rk, "P1 + RK")):
            im = ax.imshow(np.abs(uu - u_ex), origin="lower", extent=(0, 1, 0, 1), cmap="magma",
                           vmin=0, vmax=emax)
            emax_k = np.abs(uu - u_ex).max()
            ax.set_title(f"$|u - u_h|$, {name}, max {emax_k:.2e}")
        fig.colorbar(im, ax=axes, shrink=0.9)
        fig.savefig(OUT / "poisson_layer_error.png", dpi=150)
        plt.close(fig)
        print(f"wrote {OUT}/poisson_layer_*.png and poisson_layer_enriched.bp")

    # --- 4. error against wall time: P1 + RK against what a dolfinx user would do -----------------
    sizes = [8, 16] if QUICK else [8, 16, 32]
    fe = [16, 32, 64] if QUICK else [16, 32, 64, 128, 256]
    # particles at half the mesh size on twice the mesh: fewer functions and quadrature
    # sub-cells per cell for the same error (measured 3x faster per error than a third)
    results = run_ladders({
        "P1 + RK": (sizes, lambda n: solve_enriched(n)[0]),
        "P1 + RK, particles h/2": ([2 * n for n in sizes], lambda n: solve_enriched(n, 2)[0]),
        "P1 uniform": (fe, lambda n: solve_p1(n, "P1")),
        "P2 uniform": (fe[:-1], lambda n: solve_p1(n, "P2", degree=2)),
        # three refinements of the cells near the layer (bands 0.2, 0.1, 0.05 around r0)
        "P1 refined to the layer": (fe[:-1], lambda n: solve_p1(n, "P1 refined", levels=3)),
    })
    report(results, f"Layer alpha = {ALPHA}", OUT / "poisson_layer_cost.png")


if __name__ == "__main__":
    main()
