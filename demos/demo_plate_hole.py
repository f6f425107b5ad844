r"""Kirsch problem: plate with a circular hole under uniaxial tension, P1 + RK near the hole.

An infinite plate in plane stress with a hole of radius :math:`a`, loaded by
:math:`\sigma_{xx} \to \sigma_\infty` at infinity, has Kirsch's closed-form solution (polar
coordinates :math:`r, \theta` about the hole centre)

.. math::
    \sigma_{xx} &= \sigma_\infty\Bigl[1 - \tfrac{a^2}{r^2}\bigl(\tfrac32\cos 2\theta
        + \cos 4\theta\bigr) + \tfrac{3a^4}{2r^4}\cos 4\theta\Bigr], \\
    \sigma_{yy} &= \sigma_\infty\Bigl[-\tfrac{a^2}{r^2}\bigl(\tfrac12\cos 2\theta
        - \cos 4\theta\bigr) - \tfrac{3a^4}{2r^4}\cos 4\theta\Bigr], \\
    \sigma_{xy} &= \sigma_\infty\Bigl[-\tfrac{a^2}{r^2}\bigl(\tfrac12\sin 2\theta
        + \sin 4\theta\bigr) + \tfrac{3a^4}{2r^4}\sin 4\theta\Bigr],

with the stress concentration :math:`\sigma_{xx}(0, a) = 3\sigma_\infty` at the top of the
hole. We model the quarter :math:`[0, L]^2 \setminus \{r < a\}` (mesh from
``meshes/plate_hole.py``, gmsh): symmetry :math:`u_x = 0` on :math:`x = 0` and :math:`u_y = 0`
on :math:`y = 0`, the exact Kirsch traction :math:`t = \sigma n` on :math:`x = L` and
:math:`y = L`, a traction-free hole. The finite model then has exactly the Kirsch field as its
solution, so the errors below are discretisation errors only.

The weak form is ordinary dolfinx/UFL: :math:`\int \sigma(u) : \varepsilon(v) = \int_{\Gamma_N}
t\cdot v`. The coarse vector P1 space is enriched by order-2 RK particles sprinkled only in the
ring :math:`r < 2.4a` around the hole, where the stress gradients are (the enrichment is
blended to zero over about one support radius inside the cloud edge). The symmetry conditions
are component-wise ``fem.dirichletbc`` on FE dofs; the enrichment gets them weakly (Nitsche on
the symmetry facets of enriched cells, data from the exact displacement, which satisfies them).

What to look at: the printed table (dofs, L2 and H1 displacement errors, :math:`\sigma_{xx}` at
the hole top against the exact :math:`3\sigma_\infty`); ``plate_hole_sxx.png`` (cell-wise
:math:`\sigma_{xx}` of P1 and P1 + RK next to the exact field, and :math:`\sigma_{xx}` along
:math:`x = 0`); ``plate_hole_deformed.png`` (the deformed mesh, magnified);
``plate_hole_displacement.bp`` (VTX, the enriched displacement interpolated into P3).
Set ``DMF_DEMO_QUICK=1`` for a fast, coarse run.
"""

import os
import sys
import time
from pathlib import Path

from mpi4py import MPI

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.tri import Triangulation

import dolfinx_meshfree as dmf
import ufl
from dolfinx import default_scalar_type, fem, geometry, io
from dolfinx.fem.petsc import LinearProblem

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "meshes"))
from plate_hole import BOTTOM, LEFT, RIGHT, TOP, plate_with_hole

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", ROOT / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD

A, LENGTH = 1.0, 5.0  # hole radius, quarter-plate side
E, NU, S_INF = 1.0e3, 0.3, 1.0  # Young's modulus, Poisson ratio, remote stress
MU = E / (2 * (1 + NU))
LMBDA = 2 * MU * NU / (1 - NU)  # plane stress: lambda* = 2 mu lambda / (lambda + 2 mu)
KAPPA = (3 - NU) / (1 + NU)  # Kolosov constant, plane stress
H, H_HOLE = (0.8, 0.4) if QUICK else (0.5, 0.25)  # coarse FE mesh sizes (far, at the hole)
RING = 2.4 * A  # particles where r < RING
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}


# --- Kirsch solution (numpy: Dirichlet data, errors, plots) ---------------------------------------
def kirsch_stress(x):
    r2 = x[0] ** 2 + x[1] ** 2
    th = np.arctan2(x[1], x[0])
    q2, q4 = A**2 / r2, 1.5 * A**4 / r2**2
    c2, c4, s2, s4 = np.cos(2 * th), np.cos(4 * th), np.sin(2 * th), np.sin(4 * th)
    sxx = S_INF * (1 - q2 * (1.5 * c2 + c4) + q4 * c4)
    syy = S_INF * (-q2 * (0.5 * c2 - c4) - q4 * c4)
    sxy = S_INF * (-q2 * (0.5 * s2 + s4) + q4 * s4)
    return sxx, syy, sxy


def kirsch_displacement(x, m=np):
    """Kirsch displacement (plane stress) with math module m: numpy or ufl."""
    r = m.sqrt(x[0] ** 2 + x[1] ** 2)
    th = m.arctan2(x[1], x[0]) if m is np else m.atan2(x[1], x[0])
    c = S_INF * A / (8 * MU)
    ux = c * (r / A * (KAPPA + 1) * m.cos(th) + 2 * A / r * ((1 + KAPPA) * m.cos(th)
              + m.cos(3 * th)) - 2 * A**3 / r**3 * m.cos(3 * th))
    uy = c * (r / A * (KAPPA - 3) * m.sin(th) + 2 * A / r * ((1 - KAPPA) * m.sin(th)
              + m.sin(3 * th)) - 2 * A**3 / r**3 * m.sin(3 * th))
    return ux, uy


def u_exact(x):
    return np.array(kirsch_displacement(x))


def grad_exact(x, eps=1e-6):
    """Displacement gradient (2, 2, n) by central differences of u_exact (smooth, r >= a)."""
    g = np.empty((2, 2, x.shape[1]))
    for d in range(2):
        dx = np.zeros_like(x)
        dx[d] = eps
        g[:, d] = (u_exact(x + dx) - u_exact(x - dx)) / (2 * eps)
    return g


def epsilon(u):
    return ufl.sym(ufl.grad(u))


def sigma(u):
    return 2 * MU * epsilon(u) + LMBDA * ufl.tr(epsilon(u)) * ufl.Identity(2)


# --- the user's elasticity problem: plain dolfinx/UFL ------------------------------------------
def elasticity(h, h_hole):
    """Mesh, vector P1 space, forms and symmetry bcs of the quarter-plate Kirsch problem."""
    msh, _, facet_tags = plate_with_hole(comm, h, radius=A, length=LENGTH, h_hole=h_hole)
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.as_vector(kirsch_displacement(x, ufl))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    n = ufl.FacetNormal(msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags,
                     metadata={"quadrature_degree": 6})
    a = ufl.inner(sigma(u), epsilon(v)) * ufl.dx
    L = ufl.dot(ufl.dot(sigma(ue), n), v) * (ds(RIGHT) + ds(TOP))  # exact Kirsch traction
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, fdim + 1)
    zero = default_scalar_type(0.0)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(i), fdim, facet_tags.find(t)),
                           V.sub(i)) for i, t in ((0, LEFT), (1, BOTTOM))]
    return msh, V, a, L, bcs, ue


def stress_from_gradient(g):
    """(n, 3) [sxx, syy, sxy] from displacement gradients (n, 2, 2)."""
    eps = 0.5 * (g + np.swapaxes(g, 1, 2))
    tr = eps[:, 0, 0] + eps[:, 1, 1]
    return np.column_stack([2 * MU * eps[:, 0, 0] + LMBDA * tr, 2 * MU * eps[:, 1, 1] + LMBDA * tr,
                            2 * MU * eps[:, 0, 1]])


TOP_OF_HOLE = np.array([[1e-4 * A, A * (1 + 1e-4)]])  # just inside a cell at the hole top


def solve_p1(h, h_hole, label):
    """Plain dolfinx: solve, relative L2/H1 errors (UFL), sxx at the hole top."""
    t0 = time.perf_counter()
    msh, V, a, L, bcs, ue = elasticity(h, h_hole)
    uh = LinearProblem(a, L, bcs=bcs, petsc_options_prefix=f"p1_{h}_",
                       petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    dx = ufl.dx(metadata={"quadrature_degree": 8})
    e = uh - ue
    norms = [comm.allreduce(fem.assemble_scalar(fem.form(f * dx))) for f in
             (ufl.inner(e, e), ufl.inner(ue, ue), ufl.inner(ufl.grad(e), ufl.grad(e)),
              ufl.inner(ufl.grad(ue), ufl.grad(ue)))]
    # sxx at the hole top: P1 gradient of the cell containing the point, on the rank that holds
    # it (the Expression is compiled collectively: every rank makes it)
    p = np.zeros((1, 3))
    p[0, :2] = TOP_OF_HOLE
    tree = geometry.bb_tree(msh, 2)
    cell = geometry.compute_colliding_cells(msh, geometry.compute_collisions_points(tree, p), p)
    hits = cell.links(0)  # of the cells found, the one first in the mesh input (any partition)
    first = msh.topology.original_cell_index[hits] if len(hits) else np.zeros(0, np.int64)
    first_all = comm.allreduce(int(first.min(initial=np.iinfo(np.int64).max)), op=MPI.MIN)
    cell = np.asarray(hits, dtype=np.int32)[first == first_all][:1]
    grad_u = fem.Expression(ufl.grad(uh), np.array([[1 / 3, 1 / 3]]))  # constant on a P1 cell
    grad = grad_u.eval(msh, cell).reshape(-1) if len(cell) else np.full(4, -np.inf)
    comm.Allreduce(MPI.IN_PLACE, grad, op=MPI.MAX)
    sxx = stress_from_gradient(grad.reshape(1, 2, 2))[0, 0]
    dofs = V.dofmap.index_map.size_global * 2
    return dict(label=label, dofs=dofs, L2=np.sqrt(norms[0] / norms[1]),
                H1=np.sqrt(norms[2] / norms[3]), sxx=sxx, time=elapsed, uh=uh)


def solve_enriched(h, h_hole):
    """P1 on the coarse mesh + order-2 RK particles in the ring r < RING: row and objects."""
    t0 = time.perf_counter()
    msh, V, a, L, bcs, _ = elasticity(h, h_hole)
    particles = dmf.sprinkle(msh, h_hole / 2.5, where=lambda x: np.hypot(x[0], x[1]) < RING,
                             jitter=0.2, seed=2)
    rk = dmf.RKEnrichment(particles, order=2, kernel="cubic_spline", support=2.5)
    W = dmf.EnrichedSpace(V, [rk])
    problem = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="enr_",
                                petsc_options=DIRECT,
                                dirichlet_values=[u_exact, u_exact])
    uh = problem.solve()
    elapsed = time.perf_counter() - t0
    err = dmf.error_norms(uh, u_exact, grad_exact)
    row = dict(label="P1 + RK, coarse", dofs=2 * V.dofmap.index_map.size_global
               + W.num_enrichment_dofs, L2=err["L2"] / err["L2_exact"],
               H1=err["H1_semi"] / err["H1_semi_exact"],
               sxx=stress_from_gradient(uh.eval_gradient(TOP_OF_HOLE))[0, 0], time=elapsed)
    return row, dict(msh=msh, W=W, rk=rk, particles=particles, uh=uh)


def main():
    # --- 1. plain vector P1 on the coarse mesh ----------------------------------------------------
    rows = [solve_p1(H, H_HOLE, "P1, coarse")]

    # --- 2. P1 + RK particles in a ring around the hole -------------------------------------------
    row, enr = solve_enriched(H, H_HOLE)
    rows.insert(1, row)
    msh, W, rk, particles, uh = enr["msh"], enr["W"], enr["rk"], enr["particles"], enr["uh"]

    # --- 3. P1 on refined meshes (about the same dofs, and finer) ---------------------------------
    rows.append(solve_p1(H / 2, H_HOLE / 2, "P1, h/2"))
    if not QUICK:
        rows.append(solve_p1(H / 4, H_HOLE / 4, "P1, h/4"))

    # the coarse P1 solution as an EnrichedFunction with zero enrichment, for the plots
    p1 = dmf.EnrichedFunction(W)
    p1.fe.x.array[:] = rows[0]["uh"].x.array

    if comm.rank == 0:
        print(f"Kirsch plate, plane stress, a = {A}, L = {LENGTH}: coarse mesh "
              f"{msh.topology.index_map(2).size_global} triangles, "
              f"{particles.x.shape[0]} particles (rank 0), {rk.num_active_cells} enriched cells "
              f"({rk.num_blend_cells} blended)")
        print(f"{'method':<16} {'dofs':>6} {'rel. L2':>9} {'rel. H1':>9} "
              f"{'sxx(0,a)/s_inf':>15} {'time [s]':>9}   (exact sxx(0,a)/s_inf = 3)")
        for r in rows:
            print(f"{r['label']:<16} {r['dofs']:>6d} {r['L2']:>9.2e} {r['H1']:>9.2e} "
                  f"{r['sxx'] / S_INF:>15.3f} {r['time']:>9.2f}")

    # --- output: VTX of the enriched displacement -------------------------------------------------
    u_out = uh.to_dolfinx()
    u_out.name = "displacement"
    with io.VTXWriter(comm, str(OUT / "plate_hole_displacement.bp"), [u_out], engine="BP4") as vtx:
        vtx.write(0.0)

    # --- PNGs -------------------------------------------------------------------------------------
    ncells = msh.topology.index_map(2).size_local
    cells = msh.geometry.dofmaps[0][:ncells]
    xy = msh.geometry.x[:, :2]
    centroids = xy[cells].mean(axis=1)
    s_p1 = stress_from_gradient(p1.eval_gradient(centroids))[:, 0]
    s_rk = stress_from_gradient(uh.eval_gradient(centroids))[:, 0]
    s_ex = kirsch_stress(centroids.T)[0]
    ys = np.linspace(A * (1 + 1e-6), LENGTH * (1 - 1e-6), 200)
    line = np.column_stack([np.full_like(ys, 1e-9), ys])
    line_p1 = stress_from_gradient(p1.eval_gradient(line))[:, 0]
    line_rk = stress_from_gradient(uh.eval_gradient(line))[:, 0]
    disp = uh.eval(xy)

    if comm.rank == 0:
        tri = Triangulation(xy[:, 0], xy[:, 1], cells)
        fig, axes = plt.subplots(1, 4, figsize=(17, 4), constrained_layout=True)
        for ax, vals, name in ((axes[0], s_p1, "P1"), (axes[1], s_rk, "P1 + RK"),
                               (axes[2], s_ex, "Kirsch (exact)")):
            im = ax.tripcolor(tri, facecolors=vals, cmap="turbo", vmin=0.0, vmax=3.0 * S_INF)
            ax.set(aspect="equal", title=rf"$\sigma_{{xx}}$, {name}", xlim=(0, RING + 0.6),
                   ylim=(0, RING + 0.6))
        axes[1].plot(particles.x[:, 0], particles.x[:, 1], "k.", ms=1)
        fig.colorbar(im, ax=axes[:3], shrink=0.9)
        ax = axes[3]
        ax.plot(ys, kirsch_stress(line.T)[0], "k-", label="Kirsch")
        ax.plot(ys, line_p1, label="P1")
        ax.plot(ys, line_rk, label="P1 + RK")
        ax.set(xlabel="y on x = 0", ylabel=r"$\sigma_{xx}/\sigma_\infty$", xlim=(A, RING + 1.0),
               title=r"$\sigma_{xx}$ along the symmetry line")
        ax.legend()
        fig.savefig(OUT / "plate_hole_sxx.png", dpi=130)
        plt.close(fig)

        scale = 0.1 * LENGTH / np.abs(disp).max()
        fig, ax = plt.subplots(figsize=(6, 6))
        ax.triplot(tri, lw=0.3, color="0.7", label="undeformed")
        deformed = Triangulation(xy[:, 0] + scale * disp[:, 0], xy[:, 1] + scale * disp[:, 1],
                                 cells)
        ax.triplot(deformed, lw=0.5, color="C0", label=f"deformed (x{scale:.0f})")
        ax.set(aspect="equal", title="P1 + RK displacement")
        ax.legend(loc="upper right")
        fig.savefig(OUT / "plate_hole_deformed.png", dpi=130, bbox_inches="tight")
        plt.close(fig)
        print(f"wrote {OUT}/plate_hole_sxx.png, plate_hole_deformed.png, "
              "plate_hole_displacement.bp")


if __name__ == "__main__":
    main()
