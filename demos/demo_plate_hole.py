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
from dolfinx import default_scalar_type, fem, io, mesh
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
SPACING = H_HOLE / 2.5
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}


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


def u_exact(x):
    r = np.hypot(x[0], x[1])
    th = np.arctan2(x[1], x[0])
    c = S_INF * A / (8 * MU)
    ux = c * (r / A * (KAPPA + 1) * np.cos(th) + 2 * A / r * ((1 + KAPPA) * np.cos(th)
              + np.cos(3 * th)) - 2 * A**3 / r**3 * np.cos(3 * th))
    uy = c * (r / A * (KAPPA - 3) * np.sin(th) + 2 * A / r * ((1 - KAPPA) * np.sin(th)
              + np.sin(3 * th)) - 2 * A**3 / r**3 * np.sin(3 * th))
    return np.array([ux, uy])


def grad_exact(x, eps=1e-6):
    """Displacement gradient (2, 2, n) by central differences of u_exact (smooth, r >= a)."""
    g = np.empty((2, 2, x.shape[1]))
    for d in range(2):
        dx = np.zeros_like(x)
        dx[d] = eps
        g[:, d] = (u_exact(x + dx) - u_exact(x - dx)) / (2 * eps)
    return g


# --- mesh, the user's elasticity problem ----------------------------------------------------------
msh, cell_tags, facet_tags = plate_with_hole(comm, H, radius=A, length=LENGTH, h_hole=H_HOLE)
V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
x = ufl.SpatialCoordinate(msh)


def epsilon(u):
    return ufl.sym(ufl.grad(u))


def sigma(u):
    return 2 * MU * epsilon(u) + LMBDA * ufl.tr(epsilon(u)) * ufl.Identity(2)


def kirsch_ufl():
    r2 = x[0] ** 2 + x[1] ** 2
    th = ufl.atan2(x[1], x[0])
    q2, q4 = A**2 / r2, 1.5 * A**4 / r2**2
    c2, c4, s2, s4 = ufl.cos(2 * th), ufl.cos(4 * th), ufl.sin(2 * th), ufl.sin(4 * th)
    sxx = S_INF * (1 - q2 * (1.5 * c2 + c4) + q4 * c4)
    syy = S_INF * (-q2 * (0.5 * c2 - c4) - q4 * c4)
    sxy = S_INF * (-q2 * (0.5 * s2 + s4) + q4 * s4)
    return ufl.as_matrix([[sxx, sxy], [sxy, syy]])


u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
n = ufl.FacetNormal(msh)
ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags, metadata={"quadrature_degree": 6})
a = ufl.inner(sigma(u), epsilon(v)) * ufl.dx
L = ufl.dot(ufl.dot(kirsch_ufl(), n), v) * (ds(RIGHT) + ds(TOP))

fdim = msh.topology.dim - 1
msh.topology.create_connectivity(fdim, fdim + 1)
zero = default_scalar_type(0.0)
bcs = [
    fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(0), fdim, facet_tags.find(LEFT)),
                    V.sub(0)),
    fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(1), fdim, facet_tags.find(BOTTOM)),
                    V.sub(1)),
]

# --- 1. plain vector P1 ------------------------------------------------------------------------
t0 = time.perf_counter()
u_p1 = LinearProblem(a, L, bcs=bcs, petsc_options_prefix="p1_", petsc_options=DIRECT).solve()
t_p1 = time.perf_counter() - t0

# --- 2. P1 + RK particles in a ring around the hole ---------------------------------------------
t0 = time.perf_counter()
particles = dmf.sprinkle(msh, SPACING, where=lambda x: np.hypot(x[0], x[1]) < RING, jitter=0.2,
                         seed=2)
rk = dmf.RKEnrichment(particles, order=2, kernel="cubic_spline", support=2.5)
W = dmf.EnrichedSpace(V, [rk])
problem = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="enr_", petsc_options=DIRECT,
                            dirichlet_values=[u_exact, u_exact])
uh = problem.solve()
t_rk = time.perf_counter() - t0

# the P1 solution as an EnrichedFunction with zero enrichment: same evaluation/error code
p1 = dmf.EnrichedFunction(W)
p1.fe.x.array[:] = u_p1.x.array


def stress_at(w, pts):
    """(n, 3) [sxx, syy, sxy] of the discrete field w at physical points (n, 2)."""
    g = w.eval_gradient(pts)  # (n, 2, 2)
    eps = 0.5 * (g + np.swapaxes(g, 1, 2))
    tr = eps[:, 0, 0] + eps[:, 1, 1]
    s = 2 * MU * eps
    s[:, 0, 0] += LMBDA * tr
    s[:, 1, 1] += LMBDA * tr
    return np.column_stack([s[:, 0, 0], s[:, 1, 1], s[:, 0, 1]])


top = np.array([[1e-9, A + 1e-9]])  # hole top, just inside the mesh
ndof_fe = V.dofmap.index_map.size_global * 2
rows = []
for label, w, t in (("P1", p1, t_p1), ("P1 + RK (order 2)", uh, t_rk)):
    err = dmf.error_norms(w, u_exact, grad_exact)
    dofs = ndof_fe + (W.num_enrichment_dofs if w is uh else 0)
    rows.append((label, dofs, err["L2"] / err["L2_exact"], err["H1_semi"] / err["H1_semi_exact"],
                 stress_at(w, top)[0, 0], t))
if comm.rank == 0:
    print(f"Kirsch plate, plane stress, a = {A}, L = {LENGTH}: {msh.topology.index_map(2).size_global}"
          f" triangles, {particles.x.shape[0]} particles (rank 0), {rk.num_active_cells} enriched"
          f" cells ({rk.num_blend_cells} blended), null-space dim {W.null_space.dimension}")
    print(f"{'method':<20} {'dofs':>6} {'rel. L2':>9} {'rel. H1':>9} "
          f"{'sxx(0,a)/s':>11} {'exact':>6} {'time [s]':>9}")
    for label, dofs, l2, h1, sxx, t in rows:
        print(f"{label:<20} {dofs:>6d} {l2:>9.2e} {h1:>9.2e} {sxx / S_INF:>11.3f} {3.0:>6.2f}"
              f" {t:>9.2f}")

# --- output: VTX of the enriched displacement ------------------------------------------------------
u_out = uh.to_dolfinx()
u_out.name = "displacement"
with io.VTXWriter(comm, str(OUT / "plate_hole_displacement.bp"), [u_out], engine="BP4") as vtx:
    vtx.write(0.0)

# --- PNGs ---------------------------------------------------------------------------------------
ncells = msh.topology.index_map(2).size_local
cells = msh.geometry.dofmaps[0][:ncells]
xy = msh.geometry.x[:, :2]
centroids = xy[cells].mean(axis=1)
s_p1 = stress_at(p1, centroids)[:, 0]
s_rk = stress_at(uh, centroids)[:, 0]
s_ex = kirsch_stress(centroids.T)[0]
ys = np.linspace(A * (1 + 1e-6), LENGTH * (1 - 1e-6), 200)
line = np.column_stack([np.full_like(ys, 1e-9), ys])
line_p1, line_rk = stress_at(p1, line)[:, 0], stress_at(uh, line)[:, 0]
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
    deformed = Triangulation(xy[:, 0] + scale * disp[:, 0], xy[:, 1] + scale * disp[:, 1], cells)
    ax.triplot(deformed, lw=0.5, color="C0", label=f"deformed (x{scale:.0f})")
    ax.set(aspect="equal", title="P1 + RK displacement")
    ax.legend(loc="upper right")
    fig.savefig(OUT / "plate_hole_deformed.png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {OUT}/plate_hole_sxx.png, plate_hole_deformed.png, plate_hole_displacement.bp")
