r"""L-shaped domain: the re-entrant corner singularity, with particles graded toward the corner.

On :math:`\Omega = (-1, 1)^2 \setminus [0, 1] \times [-1, 0]` the harmonic function

.. math::  u = r^{2/3} \sin\bigl(\tfrac23 \theta\bigr), \qquad \theta \in [0, 3\pi/2],

solves :math:`-\Delta u = 0` with :math:`u = 0` on the two edges that meet at the re-entrant
corner (the origin). Its gradient behaves like :math:`r^{-1/3}`: :math:`u \in H^{1+2/3-\epsilon}`
only, so uniform P1 converges like :math:`h^{2/3}` in H1 instead of :math:`h`. The classical
cure is a mesh graded toward the corner. Here the mesh stays uniform and the grading goes into
RK particles instead: ``dmf.sprinkle(..., pattern="cells")`` with a callable spacing that shrinks
linearly toward the corner splits each cell near the corner into sub-cells of about the local
spacing and puts one particle in each. Order-2 RK with a support of 2.5 *local* spacings then
adapts its resolution to the particle density; the enrichment is hierarchical (it vanishes at
the FE nodes) and blended to zero at the outer edge of the cloud.

What to look at: the table (P1 on the coarse mesh, P1 + graded RK on the same mesh, P1 on a
uniform mesh with about the same number of dofs, and on a finer one); ``reentrant_corner.png``
(the particles over the mesh, the enriched solution, the pointwise error of P1 and P1 + RK near
the corner); ``reentrant_corner.bp`` (VTX, the enriched solution interpolated into P3).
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
from matplotlib.tri import Triangulation

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, io, mesh
from dolfinx.fem.petsc import LinearProblem

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD

N = 8 if QUICK else 16  # cells per unit length of the coarse mesh
R_CLOUD = 0.4  # particles where r < R_CLOUD
H_MIN, H_MAX = 0.003, 0.0625  # particle spacing at the corner and at r = R_CLOUD
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
ALPHA = 2.0 / 3.0


# --- exact solution ----------------------------------------------------------------------------
def polar(x):
    """r and theta in [0, 3 pi/2]; the cut at theta = -pi/4 lies in the removed quadrant, so a
    vertex at y = -1e-17 on the positive x-axis still gets theta ~ 0, not ~ 2 pi."""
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


# --- the user's problem: L-shaped mesh, P1, Laplace with exact Dirichlet data ------------------
def l_shape(n):
    """Uniform mesh of (-1, 1)^2 with the quadrant x > 0, y < 0 removed (via a submesh)."""
    square = mesh.create_rectangle(comm, [[-1.0, -1.0], [1.0, 1.0]], [2 * n, 2 * n])
    tdim = square.topology.dim
    cells = np.arange(square.topology.index_map(tdim).size_local, dtype=np.int32)
    mid = mesh.compute_midpoints(square, tdim, cells)
    keep = cells[(mid[:, 0] < 0.0) | (mid[:, 1] > 0.0)]  # by midpoint: no cell of x > 0, y < 0
    return mesh.create_submesh(square, tdim, keep)[0]


def laplace(n):
    msh = l_shape(n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1,
                                                        mesh.exterior_facet_indices(msh.topology)))
    x = ufl.SpatialCoordinate(msh)
    th = ufl.atan2(x[1], x[0])
    th = ufl.conditional(ufl.lt(th, -np.pi / 4), th + 2 * np.pi, th)
    ue = (x[0] ** 2 + x[1] ** 2) ** (ALPHA / 2) * ufl.sin(ALPHA * th)
    return msh, V, a, L, bc, ue


def solve_p1(n, label):
    t0 = time.perf_counter()
    _, V, a, L, bc, ue = laplace(n)
    uh = LinearProblem(a, L, bcs=[bc], petsc_options_prefix=f"p1_{n}_",
                       petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    dx = ufl.dx(metadata={"quadrature_degree": 10})
    e = uh - ue
    l2 = comm.allreduce(fem.assemble_scalar(fem.form(e * e * dx)))
    h1 = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(ufl.grad(e), ufl.grad(e)) * dx)))
    return dict(label=label, dofs=V.dofmap.index_map.size_global, L2=np.sqrt(l2),
                H1=np.sqrt(h1), time=elapsed, uh=uh)


rows = [solve_p1(N, f"P1, h = 1/{N}")]

# --- P1 + RK, particles graded toward the corner --------------------------------------------------
t0 = time.perf_counter()
msh, V, a, L, bc, _ = laplace(N)


def spacing(x):
    """Particle spacing: H_MIN at the corner, growing linearly to H_MAX at r = R_CLOUD."""
    return H_MIN + (H_MAX - H_MIN) * np.minimum(np.hypot(x[0], x[1]) / R_CLOUD, 1.0)


particles = dmf.sprinkle(msh, spacing, where=lambda x: np.hypot(x[0], x[1]) < R_CLOUD,
                         pattern="cells", jitter=0.2, seed=4)
rk = dmf.RKEnrichment(particles, order=2, kernel="cubic_spline", support=3.0)
W = dmf.EnrichedSpace(V, [rk])
# The Nitsche penalty on Gamma_D scales with the finest particle spacing on each boundary cell,
# so the graded cloud (particles ~20x finer than the cells at the corner) needs no tuning.
problem = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="enr_",
                            petsc_options=DIRECT, dirichlet_values=[u_exact])
uh = problem.solve()
elapsed = time.perf_counter() - t0
err = dmf.error_norms(uh, u_exact, grad_exact)
ndofs = V.dofmap.index_map.size_global + W.num_enrichment_dofs
rows.append(dict(label=f"P1 + graded RK, h = 1/{N}", dofs=ndofs, L2=err["L2"],
                 H1=err["H1_semi"], time=elapsed))

# --- uniform refinement: about the same dofs, and finer -----------------------------------------
n_same = max(N + 1, round(np.sqrt(ndofs / 3)))  # L-shape with h = 1/n: ~3 n^2 vertices
rows.append(solve_p1(n_same, f"P1, h = 1/{n_same}"))
rows.append(solve_p1(4 * N, f"P1, h = 1/{4 * N}"))

if comm.rank == 0:
    print(f"L-shape, u = r^(2/3) sin(2 theta/3): {particles.x.shape[0]} graded particles "
          f"(rank 0, spacing {H_MIN:.4f}..{H_MAX:.4f}), {rk.num_active_cells} enriched cells "
          f"({rk.num_blend_cells} blended)")
    print(f"{'method':<28} {'dofs':>7} {'L2 error':>10} {'H1 error':>10} {'time [s]':>9}")
    for r in rows:
        print(f"{r['label']:<28} {r['dofs']:>7d} {r['L2']:>10.3e} {r['H1']:>10.3e} "
              f"{r['time']:>9.2f}")

# --- output -------------------------------------------------------------------------------------
u_out = uh.to_dolfinx()
u_out.name = "u"
with io.VTXWriter(comm, str(OUT / "reentrant_corner.bp"), [u_out], engine="BP4") as vtx:
    vtx.write(0.0)

# pointwise errors on a grid around the corner (points of the removed quadrant are dropped)
zoom = 0.4
s = np.linspace(-zoom, zoom, 161)
X, Y = np.meshgrid(s, s)
inside = (X <= 0.0) | (Y >= 0.0)
pts = np.column_stack([X[inside], Y[inside]])
p1 = dmf.EnrichedFunction(W)
p1.fe.x.array[:] = rows[0]["uh"].x.array
err_fields = []
for w in (p1, uh):
    e = np.full(X.shape, np.nan)
    e[inside] = np.abs(w.eval(pts)[:, 0] - u_exact(pts.T))
    err_fields.append(e)

if comm.rank == 0:
    xy = msh.geometry.x[:, :2]
    cells = msh.geometry.dofmaps[0][: msh.topology.index_map(2).size_local]
    tri = Triangulation(xy[:, 0], xy[:, 1], cells)
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.4), constrained_layout=True)
    ax = axes[0]
    ax.triplot(tri, lw=0.3, color="0.5")
    ax.plot(particles.x[:, 0], particles.x[:, 1], ".", ms=1.5, color="C3")
    ax.set(aspect="equal", title="graded particles", xlim=(-0.7, 0.7), ylim=(-0.7, 0.7))
    ax = axes[1]
    vals = uh.eval(xy)[:, 0]
    im = ax.tripcolor(tri, vals, shading="gouraud", cmap="viridis")
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set(aspect="equal", title="P1 + RK solution (at the vertices)")
    emax = np.nanmax(err_fields[0])
    for ax, e, name in zip(axes[2:], err_fields, ("P1", "P1 + RK")):
        im = ax.imshow(e, origin="lower", extent=(-zoom, zoom, -zoom, zoom), cmap="magma",
                       vmin=0, vmax=emax)
        ax.set_title(f"$|u - u_h|$ near the corner, {name}, max {np.nanmax(e):.1e}")
    fig.colorbar(im, ax=axes[2:], shrink=0.8)
    fig.savefig(OUT / "reentrant_corner.png", dpi=130)
    plt.close(fig)
    print(f"wrote {OUT}/reentrant_corner.png and reentrant_corner.bp")
