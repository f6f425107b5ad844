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

What to look at: the table and ``reentrant_corner_cost.png``: H1 error against dofs and against
wall time for P1 + graded RK (the cloud refined with the mesh: spacings scaled by 16/n), uniform
P1 and P2, P1 refined toward the corner with ``dolfinx.mesh.refine``, and that refined mesh with
one RK particle per cell near the corner, in one run, with the
winner per second at each method's finest error; ``reentrant_corner.png`` (the particles over the
mesh of h = 1/16, the enriched solution, the pointwise error of P1 and P1 + RK near the corner);
``reentrant_corner.bp`` (VTX, the enriched solution interpolated into P3). The problem, meshes
and dolfinx baselines are in ``lshape.py`` (shared with ``demo_pu_corner.py``, where one PU
function does the same job). Set ``DMF_DEMO_QUICK=1`` for a small run.
"""

import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from cost_chart import report, run_ladders
from lshape import (
    DIRECT,
    comm,
    fe_baselines,
    grad_exact,
    l_shape,
    laplace,
    refined_l_shape,
    u_exact,
)
from matplotlib.tri import Triangulation

import dolfinx_meshfree as dmf
from dolfinx import io

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)

R_CLOUD = 0.4  # particles where r < R_CLOUD
H_MIN, H_MAX = 0.003, 0.0625  # particle spacing at the corner and at r = R_CLOUD, for n = 16


def solve_graded_rk(n):
    """P1 on the uniform mesh h = 1/n + order-2 RK particles graded toward the corner."""
    t0 = time.perf_counter()
    msh = l_shape(n)
    V, a, L, bc = laplace(msh, 1)
    scale = 16 / n

    def spacing(x):
        """H_MIN at the corner, growing linearly to H_MAX at r = R_CLOUD (times 16/n)."""
        r = np.hypot(x[0], x[1])
        return scale * (H_MIN + (H_MAX - H_MIN) * np.minimum(r / R_CLOUD, 1.0))

    particles = dmf.sprinkle(msh, spacing, where=lambda x: np.hypot(x[0], x[1]) < R_CLOUD,
                             pattern="cells", jitter=0.2, seed=4)
    rk = dmf.RKEnrichment(particles, order=2, kernel="cubic_spline", support=3.0)
    W = dmf.EnrichedSpace(V, [rk])
    # The Nitsche penalty on Gamma_D scales with the finest particle spacing on each boundary
    # cell, so the graded cloud (particles ~20x finer than the cells at the corner) needs no
    # tuning.
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="enr_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    elapsed = time.perf_counter() - t0
    err = dmf.error_norms(uh, u_exact, grad_exact)
    return dict(label="P1 + graded RK", dofs=V.dofmap.index_map.size_global
                + W.num_enrichment_dofs, H1=err["H1_semi"], time=elapsed, uh=uh, W=W,
                particles=particles, rk=rk, msh=msh)


def solve_rk_on_refined(n):
    """The other way round: P1 on the mesh refined toward the corner (the dolfinx baseline's)
    plus one order-2 RK particle per cell where r < R_CLOUD (polynomial reproduction only:
    no help with r^(2/3))."""
    t0 = time.perf_counter()
    msh = refined_l_shape(n, int(np.log2(n)) - 1)
    V, a, L, bc = laplace(msh, 1)
    near = lambda x: np.hypot(x[0], x[1]) < R_CLOUD  # noqa: E731
    particles = dmf.sprinkle(msh, 1.0, where=near, pattern="cells", jitter=0.2, seed=4)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(particles, order=2, support=3.0)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="enr_refined_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    elapsed = time.perf_counter() - t0
    err = dmf.error_norms(uh, u_exact, grad_exact)
    return dict(label="P1 refined + RK", dofs=V.dofmap.index_map.size_global
                + W.num_enrichment_dofs, H1=err["H1_semi"], time=elapsed)


sizes = [8, 16] if QUICK else [8, 16, 32]
results = run_ladders({"P1 + graded RK": (sizes, solve_graded_rk),
                       "P1 refined + RK": (sizes[:2], solve_rk_on_refined),
                       **fe_baselines(sizes)})
report(results, "L-shape, u = r^(2/3) sin(2 theta/3)", OUT / "reentrant_corner_cost.png")
show = results["P1 + graded RK"][1]  # h = 1/16: the pictures
uh, W, particles, rk, msh = show["uh"], show["W"], show["particles"], show["rk"], show["msh"]
p1_16 = results["P1 uniform"][0]  # the P1 ladder starts at 2 * 8 = 16
if comm.rank == 0:
    print(f"at h = 1/16: {particles.x.shape[0]} graded particles (rank 0), "
          f"{rk.num_active_cells} enriched cells ({rk.num_blend_cells} blended)")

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
p1.fe.x.array[:] = p1_16["uh"].x.array
err_fields = []
for w in (p1, uh):
    e = np.full(X.shape, np.nan)
    e[inside] = np.abs(w.eval(pts)[:, 0] - u_exact(pts.T))
    err_fields.append(e)

xy = msh.geometry.x[:, :2]
vals = uh.eval(xy)[:, 0]  # (collective: every rank evaluates at its own vertices)
if comm.rank == 0:
    cells = msh.geometry.dofmaps[0][: msh.topology.index_map(2).size_local]
    tri = Triangulation(xy[:, 0], xy[:, 1], cells)
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.4), constrained_layout=True)
    ax = axes[0]
    ax.triplot(tri, lw=0.3, color="0.5")
    ax.plot(particles.x[:, 0], particles.x[:, 1], ".", ms=1.5, color="C3")
    ax.set(aspect="equal", title="graded particles", xlim=(-0.7, 0.7), ylim=(-0.7, 0.7))
    ax = axes[1]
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
