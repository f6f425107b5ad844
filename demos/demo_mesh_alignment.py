r"""Mesh-alignment bias: P1 on a mesh of aligned thin triangles vs. a meshfree interior.

Li & Liu (2002, section 3.3.5 and Fig. 10) point out that a meshfree interior, with finite
elements kept only in a thin layer along the Dirichlet boundary, removes the bias that a strongly
oriented mesh gives a finite element solution. We solve

.. math::  -\Delta u = f \ \text{in}\ \Omega = (0, 1)^2, \qquad u = g \ \text{on}\ \partial\Omega,

with the rotationally symmetric exact solution

.. math::  u(x) = \exp\bigl(-|x - x_c|^2 / s\bigr), \qquad x_c = (0.5, 0.5),\ s = 0.02,

so every level set :math:`u = c` is the circle of radius :math:`r_c = \sqrt{-s \ln c}`.

**The mesh.** The nodes form a sheared lattice with spacing :math:`h_\perp` across and
:math:`h_\parallel = A\,h_\perp` (aspect :math:`A`) along the direction
:math:`e_\parallel = (\cos 30^\circ, \sin 30^\circ)`, cut to the square, with extra nodes where
the lattice lines cross the boundary; its Delaunay triangulation is a mesh of long thin triangles
all aligned with :math:`e_\parallel`. Its node density is that of an isotropic mesh of spacing
:math:`h = \sqrt{h_\perp h_\parallel}`. The P1 interpolation error of a smooth function behaves
like :math:`h_\parallel^2 \partial_{\parallel\parallel} u + h_\perp^2 \partial_{\perp\perp} u`,
so it depends on the direction of the solution's curvature relative to the cells: the computed
level sets of the round solution are no longer round, and how they are distorted is set by the
orientation of the mesh.

**The meshfree solution** uses the same mesh only as a background for quadrature and for a one
cell thick FE layer on :math:`\partial\Omega` (the "necklace", eqs. 76-77 of the review),

.. math::
    u^h = \sum_{J \in B} N_J a_J
        + \sum_I \bigl(\Phi_I - \textstyle\sum_{J \in B} N_J \Phi_I(x_J)\bigr) d_I,

with order-2 RK shape functions :math:`\Phi_I` (cubic-spline window, support 2.5 spacings) of
particles on an isotropic Cartesian lattice of spacing :math:`h` -- the *same* :math:`h` as the
equivalent FE spacing, so the particles are as dense as the interior FE nodes (the FE layer
nodes come on top). The layer nodes carry the Dirichlet data (``fem.dirichletbc``); the RK part
gets them weakly (Nitsche, the default). The particles know nothing about the orientation of the
cells. A first-order RK solution (support 1.5 spacings) is included as well, to compare with P1
at the same polynomial order.

**Measuring the bias.** Along rays from :math:`x_c` at angles :math:`\theta_k` we locate the
radius :math:`r_h(\theta)` where :math:`u_h = c`; the contour anisotropy is
:math:`r_{max}/r_{min} - 1` (zero for a circle), and :math:`\max_\theta |r_h - r_c| / r_c` its
worst radial deviation. A discretisation with one preferred direction makes the contour
elliptic, so we also report the :math:`\cos 2\theta` part of :math:`r_h`,

.. math::  \hat r_2 = \frac{1}{K}\sum_k r_h(\theta_k)\, e^{-2i\theta_k}, \qquad
           \text{ellipticity} = 2|\hat r_2| / \bar r_h, \qquad
           \text{axis} = -\tfrac12 \arg \hat r_2 \ (\mathrm{mod}\ 180^\circ),

the axis being the direction in which the contour is stretched. The square particle lattice has
no such mode (centred on a particle, its symmetry only allows :math:`\cos 4\theta` and higher),
so any ellipticity of the meshfree contour comes from the background mesh. As references we
also solve on the structured ``create_unit_square`` mesh with about the same number of nodes
(which has a milder preferred direction of its own, the cell diagonals at 45°): the meshfree
result should barely depend on which background mesh is used, the FE result very much.

What to look at: the table (method, dofs, L2 and H1 errors, contour anisotropy and ellipticity,
time), and the PNG: the aligned mesh with the particles, the computed contours against the exact
circles, the contour radius versus angle, the pointwise errors of P1 and order-2 RK on the
aligned mesh, and the error measures of all runs. The VTX file holds the P1 and the order-2
meshfree solution on the aligned mesh (interpolated into P3) and the exact solution.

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
from matplotlib.tri import Triangulation
from scipy.spatial import Delaunay

import basix.ufl
import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, io, mesh
from dolfinx.fem.petsc import LinearProblem

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD

XC, S = np.array([0.5, 0.5]), 0.02  # exact solution exp(-|x - xc|^2 / s)
LEVELS = (0.2, 0.5, 0.8)  # level sets u = c drawn in the figure; anisotropy measured at C
C = 0.5
ANGLE = np.deg2rad(30.0)  # direction of the long cell edges
ASPECT = 6.0  # h_par / h_perp
ORDERS = (1, 2)  # RK orders (order 2 with support 2.5 is the main one; 1 compares with P1)
N_EQ = 16 if QUICK else 32
H = 1.0 / N_EQ  # equivalent isotropic spacing sqrt(h_perp h_par) = particle spacing
H_PERP, H_PAR = H / np.sqrt(ASPECT), H * np.sqrt(ASPECT)
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}


# --- exact solution (numpy, for Dirichlet data and error norms) ---------------------------------
def u_exact(x):
    return np.exp(-((x[0] - XC[0]) ** 2 + (x[1] - XC[1]) ** 2) / S)


def grad_exact(x):
    u = u_exact(x)
    return np.array([-2.0 * (x[0] - XC[0]) / S * u, -2.0 * (x[1] - XC[1]) / S * u])


# --- the aligned mesh: Delaunay triangulation of a sheared, rotated lattice ---------------------
def aligned_mesh():
    """Unit square triangulated by thin triangles whose long edges point along ANGLE."""
    if comm.rank == 0:
        e_par = np.array([np.cos(ANGLE), np.sin(ANGLE)])
        e_perp = np.array([-np.sin(ANGLE), np.cos(ANGLE)])
        v1 = H_PERP * e_perp  # short lattice vector
        v2 = H_PAR * e_par + 0.3 * H_PERP * e_perp  # long one, sheared: one diagonal per cell
        # lattice lines x0 + i v1 + t v2: nodes at integer t inside the square, and where each
        # line enters and leaves it (so the cells stay aligned up to the boundary)
        i = np.arange(-int(np.ceil(1.0 / H_PERP)), int(np.ceil(1.0 / H_PERP)) + 1)
        x0 = XC + (i[:, None] + 0.37) * v1  # (lines, 2)
        with np.errstate(divide="ignore"):
            t0, t1 = (np.array([-x0[:, d], 1.0 - x0[:, d]]) / v2[d] for d in range(2))
        t_in = np.maximum(np.minimum(*t0), np.minimum(*t1))
        t_out = np.minimum(np.maximum(*t0), np.maximum(*t1))
        pts = [np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])]
        for xi, ta, tb in zip(x0, t_in, t_out, strict=True):
            if tb - ta < 0.1:  # line misses the square (or only cuts a corner)
                continue
            t = np.arange(np.ceil(ta + 0.2), np.floor(tb - 0.2) + 1)  # interior nodes
            pts.append(xi + np.outer(np.r_[ta, t, tb], v2))
        x = np.clip(np.vstack(pts), 0.0, 1.0)
        x = x[np.unique(np.round(x / 1e-9), axis=0, return_index=True)[1]]  # corners twice
        cells = Delaunay(x).simplices.astype(np.int64)
    else:
        x, cells = np.zeros((0, 2)), np.zeros((0, 3), np.int64)
    el = basix.ufl.element("Lagrange", "triangle", 1, shape=(2,))
    return mesh.create_mesh(comm, cells, ufl.Mesh(el), x)


# --- the user's problem: ordinary dolfinx/UFL code ---------------------------------------------
def poisson(msh):
    """P1 space, forms a, L, the Dirichlet bc and the boundary facets on a given mesh."""
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.exp(-((x[0] - XC[0]) ** 2 + (x[1] - XC[1]) ** 2) / S)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = -ufl.div(ufl.grad(ue)) * v * ufl.dx(metadata={"quadrature_degree": 8})
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    return V, a, L, bc, facets


def solve_all(msh, name):
    """P1 and the meshfree solutions (RK interior + one-cell FE layer) on the same mesh."""
    V, a, L, bc, facets = poisson(msh)
    tag = name.split()[0]
    t0 = time.perf_counter()
    uh_fe = LinearProblem(a, L, bcs=[bc], petsc_options_prefix=f"p1_{tag}_",
                          petsc_options=DIRECT).solve()
    t_fe = time.perf_counter() - t0

    particles = dmf.sprinkle(msh, H)  # isotropic lattice, spacing = equivalent FE spacing
    layer = dmf.boundary_layer(msh, facets, 1)
    im = V.dofmap.index_map
    rows = []
    for order in ORDERS:
        t0 = time.perf_counter()
        W = dmf.MeshfreeSpace(particles, V, fe_layer=layer, order=order, support=order + 0.5)
        uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=f"mf{order}_{tag}_",
                               petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
        elapsed = time.perf_counter() - t0
        n_layer = comm.allreduce(int(np.count_nonzero(W.layer_nodes < im.size_local)))
        rows.append(dict(label=f"RK{order} + FE layer, {name}", dofs=n_layer +
                         W.num_enrichment_dofs, time=elapsed, uh=uh, order=order,
                         short=f"RK{order}\n{name.split()[0]}"))
    # the P1 solution as an enriched function with zero RK part: the same evaluation and error
    # quadrature for all methods
    fe_on_W = dmf.EnrichedFunction(W)
    fe_on_W.fe.x.array[:] = uh_fe.x.array
    rows.insert(0, dict(label=f"P1, {name}", dofs=im.size_global, time=t_fe, uh=fe_on_W, order=0,
                        short=f"P1\n{name.split()[0]}"))
    return particles, W, uh_fe, uh, rows


# --- level-set radius along rays from the centre -----------------------------------------------
theta = np.linspace(0.0, 2.0 * np.pi, 73 if QUICK else 181)[:-1]
R_C = np.sqrt(-S * np.log(C))
rr = np.linspace(0.6 * R_C, 1.4 * R_C, 61)  # samples along each ray (linear interpolation)


def contour_radius(uh):
    """Radius r_h(theta) of the first crossing of u_h = C going outward along each ray."""
    d = np.c_[np.cos(theta), np.sin(theta)]
    pts = XC + rr[None, :, None] * d[:, None, :]
    vals = uh.eval(pts.reshape(-1, 2))[:, 0].reshape(len(theta), len(rr)) - C
    below = vals < 0.0
    k = np.maximum(np.argmax(below, axis=1), 1)  # first sample below the level
    f0, f1 = vals[np.arange(len(theta)), k - 1], vals[np.arange(len(theta)), k]
    r = rr[k - 1] + (rr[k] - rr[k - 1]) * f0 / (f0 - f1)
    return np.where(below.any(axis=1) & ~below[:, 0], r, np.nan)  # nan: no crossing in range


# --- all methods on the aligned mesh, and on an isotropic mesh with as many nodes --------------
# (the first solves also JIT-compile the forms; run the demo twice to see warm timings)
msh_al = aligned_mesh()
particles, W_al, fe_al, mf_al, rows = solve_all(msh_al, "aligned mesh")
n_iso = round(np.sqrt(fe_al.function_space.dofmap.index_map.size_global)) - 1
msh_iso = mesh.create_unit_square(comm, n_iso, n_iso)
rows += solve_all(msh_iso, f"{n_iso}x{n_iso} mesh")[4]

for row in rows:
    err = dmf.error_norms(row["uh"], u_exact, grad_exact)
    row["L2"], row["H1"] = err["L2"], err["H1_semi"]
    row["r"] = contour_radius(row["uh"])
    row["aniso"] = np.max(row["r"]) / np.min(row["r"]) - 1.0  # nan if a ray missed the level
    row["dev"] = np.max(np.abs(row["r"] - R_C)) / R_C
    # the elliptic (cos 2θ) part of r_h(θ): its relative amplitude, and the direction of its
    # major axis (the direction in which the level set is stretched), mod 180°
    c2 = np.nanmean(row["r"] * np.exp(-2j * theta))
    row["ellip"] = 2.0 * np.abs(c2) / np.nanmean(row["r"])
    row["axis"] = np.rad2deg(-np.angle(c2) / 2.0) % 180.0

if comm.rank == 0:
    ncell = msh_al.topology.index_map(2).size_global
    print(f"aligned mesh: {ncell} triangles, long edges at {np.rad2deg(ANGLE):.0f} deg, "
          f"h_perp = {H_PERP:.4f}, h_par = {H_PAR:.4f} (aspect {ASPECT:.0f}), equivalent "
          f"spacing h = {H:.4f}; particles: lattice spacing h, {particles.num_global} in all")
    print(f"contour u = {C}: exact radius {R_C:.4f}, {len(theta)} rays; ellipt./axis: relative "
          f"amplitude and major-axis direction of the cos 2θ part of r_h(θ) (long edges at "
          f"{np.rad2deg(ANGLE):.0f}°)")
    print(f"{'method':<34} {'dofs':>6} {'L2 error':>10} {'H1 error':>10} "
          f"{'r_max/r_min-1':>14} {'max|r-rc|/rc':>13} {'ellipt.':>9} {'axis':>5} "
          f"{'time [s]':>9}")
    for row in rows:
        print(f"{row['label']:<34} {row['dofs']:>6d} {row['L2']:>10.3e} {row['H1']:>10.3e} "
              f"{row['aniso']:>14.3e} {row['dev']:>13.3e} {row['ellip']:>9.2e} "
              f"{row['axis']:>4.0f}° {row['time']:>9.2f}")

# --- output: VTX of both fields on the aligned mesh (P3, which shows the RK part) --------------
u_mf = mf_al.to_dolfinx()
u_mf.name = "u_meshfree"
u_fe = fem.Function(u_mf.function_space, name="u_p1")
u_fe.interpolate(fe_al)
u_ex = fem.Function(u_mf.function_space, name="u_exact")
u_ex.interpolate(u_exact)
with io.VTXWriter(comm, str(OUT / "mesh_alignment.bp"), [u_fe, u_mf, u_ex], engine="BP4") as vtx:
    vtx.write(0.0)

# --- PNG (serial plotting of the rank-local part) -----------------------------------------------
ng = 81 if QUICK else 161
s = np.linspace(0.0, 1.0, ng)
X, Y = np.meshgrid(s, s)
pts = np.column_stack([X.ravel(), Y.ravel()])
uex_grid = u_exact(pts.T).reshape(X.shape)
shown = (rows[0], rows[len(ORDERS)])  # P1 and the highest-order RK on the aligned mesh
grids = [row["uh"].eval(pts)[:, 0].reshape(X.shape) for row in shown]

if comm.rank == 0:
    xy = msh_al.geometry.x[:, :2]
    cells = msh_al.geometry.dofmaps[0][: msh_al.topology.index_map(2).size_local]
    tri = Triangulation(xy[:, 0], xy[:, 1], cells)
    fig, axes = plt.subplots(2, 3, figsize=(16, 10), constrained_layout=True)
    colour = {0: "C0", 1: "C2", 2: "C3"}  # P1, RK1, RK2

    ax = axes[0, 0]
    state = np.zeros(len(cells))
    state[W_al.layer_cells] = 1
    ax.tripcolor(tri, facecolors=state, cmap="Blues", vmin=0, vmax=3, edgecolors="k", lw=0.2)
    ax.plot(particles.x[:, 0], particles.x[:, 1], ".", ms=3, color="C3", label="RK particles")
    ax.set(xlim=(0, 0.5), ylim=(0, 0.5), aspect="equal",
           title=f"aligned mesh (aspect {ASPECT:.0f}, {np.rad2deg(ANGLE):.0f}°), lower left "
                 "quarter;\nFE layer shaded, RK particles")
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[0, 1]
    ax.triplot(tri, lw=0.2, color="0.75")
    for row, uu in zip(shown, grids, strict=True):
        ax.contour(X, Y, uu, levels=LEVELS, colors=colour[row["order"]], linewidths=1.4)
        ax.plot([], [], color=colour[row["order"]], label=row["label"])
    t = np.linspace(0, 2 * np.pi, 200)
    for c in LEVELS:
        rc = np.sqrt(-S * np.log(c))
        ax.plot(XC[0] + rc * np.cos(t), XC[1] + rc * np.sin(t), "k--", lw=1.0)
    ax.plot([], [], "k--", label="exact circles")
    w = 1.3 * np.sqrt(-S * np.log(min(LEVELS)))
    ax.set(xlim=(0.5 - w, 0.5 + w), ylim=(0.5 - w, 0.5 + w), aspect="equal",
           title=f"level sets u = {', '.join(str(c) for c in LEVELS)}")
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[0, 2]
    for row in rows:
        ls = "-" if "aligned" in row["label"] else ":"
        ax.plot(np.rad2deg(theta), (row["r"] - R_C) / R_C, ls, color=colour[row["order"]],
                label=row["label"])
    for a_deg in (30, 210):
        ax.axvline(a_deg, color="0.5", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set(xlabel="ray angle θ [deg] (grey: direction of the long edges)",
           ylabel="$(r_h - r_c) / r_c$", title=f"radius $r_h(θ)$ of the level set u = {C}",
           xlim=(0, 360))
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2, fontsize=7)

    for ax, row, uu in zip(axes[1, :2], shown, grids, strict=True):
        err = np.abs(uu - uex_grid)
        im = ax.imshow(err, origin="lower", extent=(0, 1, 0, 1), cmap="magma")
        ax.set_title(f"$|u - u_h|$, {row['label']}")
        fig.colorbar(im, ax=ax, shrink=0.85)

    ax = axes[1, 2]
    xpos = np.arange(len(rows))
    for k, (key, name, col) in enumerate((("H1", "H1 error", "C1"),
                                          ("aniso", "$r_{max}/r_{min} - 1$", "C4"),
                                          ("ellip", "ellipticity", "C5"))):
        ax.bar(xpos + 0.27 * (k - 1), [row[key] for row in rows], 0.27, label=name, color=col)
    ax.set_yscale("log")
    ax.set_xticks(xpos, [row["short"] for row in rows], fontsize=7)
    ax.set_title("H1 error, contour anisotropy and ellipticity")
    ax.legend(fontsize=8)
    fig.savefig(OUT / "mesh_alignment.png", dpi=120)
    plt.close(fig)
    print(f"wrote {OUT}/mesh_alignment.png and mesh_alignment.bp")
