r"""Single edge crack in a finite plate under remote tension: X-FEM K_I against Tada's formula.

A plate :math:`[0, W] \times [-W, W]` (:math:`W = 1`) has an edge crack along :math:`y = 0` from
the left edge to the tip :math:`(a, 0)`, :math:`a/W = 0.5`. A uniform traction
:math:`t = (0, \pm\sigma)` pulls the top and bottom edges; the other edges and the crack faces
are traction free; plane strain, :math:`E = 1`, :math:`\nu = 0.3`. The handbook value (Tada,
Paris & Irwin) of the mode-I stress intensity factor is

.. math::
    K_I = C(a/W)\,\sigma\sqrt{\pi a},\qquad
    C = 1.12 - 0.231\,\tfrac aW + 10.55\,\bigl(\tfrac aW\bigr)^2 - 21.72\,\bigl(\tfrac aW\bigr)^3
        + 30.39\,\bigl(\tfrac aW\bigr)^4,

i.e. :math:`K_I = 3.5423` for :math:`\sigma = 1`, :math:`a = 0.5` (the fit is quoted to 0.5 %;
a very fine X-FEM computation gives 3.5412 for this plate).

The discretisation is the user's vector P1 elasticity on a structured triangle mesh that does
not conform to the crack (:math:`y = 0` and :math:`x = a` run through cell interiors), enriched
X-FEM style (Moës, Dolbow & Belytschko 1999):

.. math::
    u^h = \sum_J N_J a_J + \sum_{I \in \mathcal H} N_I\,(H(x) - H(x_I))\, b_I
        + \sum_{K \in \mathcal T} N_K \sum_{l=1}^4 (F_l(x) - F_l(x_K))\, c_{Kl},

with the Heaviside :math:`H = \pm 1` of the signed distance to the crack on the nodes whose
support the crack cuts, and the four branch functions
:math:`F_l \in \{\sqrt r\sin\frac\theta2, \sqrt r\cos\frac\theta2, \sqrt r\sin\frac\theta2
\sin\theta, \sqrt r\cos\frac\theta2\sin\theta\}` on all nodes within a fixed (geometric)
radius :math:`r_e = 0.2` of the tip. The weak form is plain UFL:
:math:`\int\sigma(u):\varepsilon(v)\,dx = \int_{\Gamma_{top}} \sigma v_y\,ds
- \int_{\Gamma_{bot}} \sigma v_y\,ds` (facet tags). The load is self-equilibrated, so the rigid
motions are removed by pinning a corner (:math:`u = 0` at :math:`(W, -W)`) and one component at
another corner (:math:`u_x = 0` at :math:`(W, W)`); the reactions vanish. :math:`K_I` comes
from the interaction integral (:func:`dolfinx_meshfree.stress_intensity_factors`).

Output (``results/`` or ``$DMF_DEMO_OUT``): the table of :math:`K_I` against the mesh size,
``edge_crack.png`` (the deformed cracked sub-cell mesh with :math:`\sigma_{yy}` over the plate
and a zoom on the tip), ``edge_crack.bp`` (VTX, discontinuous P1 displacement on the sub-cells
of :func:`dolfinx_meshfree.fracture.output.cracked_mesh`: warp by ``u`` in ParaView to see the open
crack). ``DMF_DEMO_QUICK=1``: coarse meshes only.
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
from dolfinx import default_scalar_type, fem, mesh
from dolfinx_meshfree.fracture import output

ROOT = Path(__file__).resolve().parents[1]
QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", ROOT / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD

WIDTH, A_CRACK, SIGMA = 1.0, 0.5, 1.0
E, NU, PLANE = 1.0, 0.3, "strain"
R_TIP = 0.2  # geometric tip-enrichment radius
TOP, BOTTOM = 1, 2
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
MESHES = (21, 41) if QUICK else (21, 41, 81, 161)  # cells across the width (odd: tip mid-cell)


def tada(a_w):
    """Tada's geometry factor of the single edge crack in tension."""
    return 1.12 - 0.231 * a_w + 10.55 * a_w**2 - 21.72 * a_w**3 + 30.39 * a_w**4


K_REF = tada(A_CRACK / WIDTH) * SIGMA * np.sqrt(np.pi * A_CRACK)
crack = dmf.Crack([[-0.1 * WIDTH, 0.0], [A_CRACK, 0.0]])  # starts outside: an edge crack


def solve(n):
    """Enriched solution on an n x (2n + 1) mesh (odd counts: the crack runs inside cells)."""
    msh = mesh.create_rectangle(comm, [[0.0, -WIDTH], [WIDTH, WIDTH]], [n, 2 * n + 1])
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)

    fdim = msh.topology.dim - 1
    top = mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[1], WIDTH))
    bot = mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[1], -WIDTH))
    facets = np.concatenate([top, bot])
    tags = np.concatenate([np.full(len(top), TOP), np.full(len(bot), BOTTOM)]).astype(np.int32)
    order = np.argsort(facets)
    ft = mesh.meshtags(msh, fdim, facets[order], tags[order])
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    s = fem.Constant(msh, default_scalar_type(SIGMA))
    a = ufl.inner(sigma(u), eps(v)) * ufl.dx
    L = s * v[1] * ds(TOP) - s * v[1] * ds(BOTTOM)

    def corner(y):
        return mesh.locate_entities_boundary(
            msh, 0, lambda x: np.isclose(x[0], WIDTH) & np.isclose(x[1], y))

    zero = default_scalar_type(0.0)
    pin, roller = corner(-WIDTH), corner(WIDTH)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(i), 0, pin), V.sub(i))
           for i in (0, 1)]
    bcs.append(fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(0), 0, roller), V.sub(0)))
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack),
                              dmf.CrackTip(crack, radius=R_TIP)])
    uh = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options=DIRECT,
                           petsc_options_prefix="edge_").solve()
    ndofs = V.dofmap.index_map.size_global * 2 + W.num_enrichment_dofs
    return uh, ndofs


def main():
    rows, uh = [], None
    for n in MESHES:
        t0 = time.perf_counter()
        uh, ndofs = solve(n)
        K = dmf.stress_intensity_factors(uh, crack, E, NU, PLANE)
        assert len(K) == 1, "the crack has one tip inside the plate"
        rows.append((WIDTH / n, ndofs, K[0]["K_I"], K[0]["K_II"], time.perf_counter() - t0))
    if comm.rank == 0:
        print(f"edge crack a/W = {A_CRACK / WIDTH}, plane strain nu = {NU}; "
              f"Tada K_I = {K_REF:.4f}")
        print(f"{'h':>8} {'dofs':>7} {'K_I':>8} {'K_I/Tada-1':>11} {'K_II':>9} {'time[s]':>8}")
        for h, nd, ki, kii, t in rows:
            print(f"{h:8.4f} {nd:7d} {ki:8.4f} {ki / K_REF - 1:+11.2e} {kii:+9.1e} {t:8.2f}")
        if len(rows) >= 3:  # Richardson extrapolation with the observed order
            k1, k2, k3 = (r[2] for r in rows[-3:])
            p = np.log(abs((k2 - k1) / (k3 - k2))) / np.log(rows[-2][0] / rows[-1][0])
            k_inf = k3 + (k3 - k2) / ((rows[-2][0] / rows[-1][0]) ** p - 1)
            print(f"extrapolated (order {p:.2f}): K_I = {k_inf:.4f} ({k_inf / K_REF - 1:+.2e})")
    t0 = time.perf_counter()
    output.write_cracked(uh, crack, OUT / "edge_crack.bp", refine=1)
    fig, axs = plt.subplots(1, 2, figsize=(11, 5.5))
    umax = comm.allreduce(np.abs(uh.fe.x.array).max(), op=MPI.MAX)
    scale = 0.02 / umax  # the largest nodal displacement drawn as 2 % of W
    kw = {"field": "syy", "E": E, "nu": NU, "plane": PLANE}
    output.plot_cracked(uh, crack, None, scale=scale, ax=axs[0] if comm.rank == 0 else None,
                        title=f"σ_yy, deformed (displacement x {scale:.3g})", **kw)
    zoom = 0.06
    output.plot_cracked(uh, crack, None, scale=0.2 * scale, ax=axs[1] if comm.rank == 0 else None,
                        xlim=(A_CRACK - zoom, A_CRACK + zoom), ylim=(-zoom, zoom),
                        refine=2, title=f"σ_yy at the tip (displacement x {0.2 * scale:.3g})",
                        **kw)
    if comm.rank == 0:
        fig.tight_layout()
        fig.savefig(OUT / "edge_crack.png", dpi=150)
        print(f"wrote {OUT / 'edge_crack.png'} and {OUT / 'edge_crack.bp'} "
              f"({time.perf_counter() - t0:.2f} s)")
    plt.close(fig)


if __name__ == "__main__":
    main()
