r"""Inclined centre crack under remote tension (Westergaard field): K_I and K_II at both tips.

A straight crack of half-length :math:`a = 0.25` through the centre :math:`c = (0.5, 0.5)` of the
unit square, at :math:`\beta = 30^\circ` to the :math:`x` axis, in an infinite plate under
remote uniaxial tension :math:`\sigma_{yy} = \sigma` has the closed-form (Westergaard /
Muskhelishvili) solution; its stress intensity factors are the same at both tips,

.. math::
    K_I = \sigma\sqrt{\pi a}\,\cos^2\beta, \qquad K_{II} = \sigma\sqrt{\pi a}\,\sin\beta\cos\beta .

We cut the unit square out of that plate and impose the exact displacement
(:func:`dolfinx_meshfree.fracture.williams.centre_crack_displacement`) on its whole boundary, so the
finite problem has exactly the infinite-plate field as its solution and the computed SIFs
can be compared to the formulas above (plane strain, :math:`E = 1`, :math:`\nu = 0.3`).

Discretisation: the user's vector P1 elasticity on a structured triangle mesh that does not
conform to the crack, with the X-FEM enrichment

.. math::
    u^h = \sum_J N_J a_J + \sum_{I \in \mathcal H} N_I\,(H(x) - H(x_I))\, b_I
        + \sum_{t = 1}^{2}\sum_{K \in \mathcal T_t} N_K \sum_{l=1}^4 (F^t_l(x) - F^t_l(x_K))
          \, c^t_{Kl},

(Heaviside on the nodes whose support the crack cuts, the four branch functions
:math:`\sqrt r\{\sin\frac\theta2, \cos\frac\theta2, \sin\frac\theta2\sin\theta,
\cos\frac\theta2\sin\theta\}` of each tip on all nodes within :math:`r_e = 0.1` of it). The
Dirichlet data of the enrichment are imposed weakly (Nitsche, with the exact field), the FE
nodes get them strongly. :math:`K_I, K_{II}` come from the interaction integral
(:func:`dolfinx_meshfree.stress_intensity_factors`), the energy-norm error from
:func:`dolfinx_meshfree.error_norms` with the exact gradient.

Output (``results/`` or ``$DMF_DEMO_OUT``): the table; ``inclined_crack.png`` (the deformed
cracked sub-cell mesh with :math:`\sigma_{yy}` and a zoom on the upper tip);
``inclined_crack.bp`` (VTX, discontinuous P1 displacement on the crack-split sub-cells).
``DMF_DEMO_QUICK=1``: coarse meshes only.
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
from dolfinx_meshfree.fracture import output, williams

ROOT = Path(__file__).resolve().parents[1]
QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", ROOT / "results"))
OUT.mkdir(parents=True, exist_ok=True)
comm = MPI.COMM_WORLD

A_HALF, BETA, SIGMA = 0.25, np.radians(30.0), 1.0
CENTRE = np.array([0.5, 0.5])
E, NU, PLANE = 1.0, 0.3, "strain"
R_TIP = 0.1
# Heaviside nodes whose support the crack cuts with a side below this area fraction are not
# enriched (library default 1e-8; a dropped node leaves an error of about |jump| sqrt(fraction)).
MIN_FRACTION = 1e-8
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
MESHES = (32, 64) if QUICK else (32, 64, 128, 256)
KI_EX = SIGMA * np.sqrt(np.pi * A_HALF) * np.cos(BETA) ** 2
KII_EX = SIGMA * np.sqrt(np.pi * A_HALF) * np.sin(BETA) * np.cos(BETA)

(TIP0, _), (TIP1, _) = williams.centre_crack_tips(A_HALF, BETA, CENTRE)
crack = dmf.Crack([TIP1, TIP0])


def u_exact(x):
    return williams.centre_crack_displacement(x[:2].T, A_HALF, BETA, SIGMA, E, NU, PLANE,
                                              centre=CENTRE).T


def grad_exact(x):
    g = williams.centre_crack_displacement_gradient(x[:2].T, A_HALF, BETA, SIGMA, E, NU, PLANE,
                                                    centre=CENTRE)
    return np.moveaxis(g, 0, -1)


def solve(n):
    """Enriched solution on the n x n unit-square mesh with the exact boundary displacement."""
    msh = mesh.create_unit_square(comm, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(sigma(u), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack, min_fraction=MIN_FRACTION),
                              dmf.CrackTip(crack, radius=R_TIP)])
    uh = dmf.LinearProblem(a, L, W, bcs=[fem.dirichletbc(g, dofs)], petsc_options=DIRECT,
                           petsc_options_prefix="inclined_", dirichlet_values=[u_exact]).solve()
    ndofs = V.dofmap.index_map.size_global * 2 + W.num_enrichment_dofs
    return uh, ndofs


def main():
    rows, uh = [], None
    for n in MESHES:
        t0 = time.perf_counter()
        uh, ndofs = solve(n)
        Ks = dmf.stress_intensity_factors(uh, crack, E, NU, PLANE)
        err = dmf.error_norms(uh, u_exact, grad_exact)
        rows.append((n, ndofs, Ks, err["H1_semi"] / err["H1_semi_exact"],
                     time.perf_counter() - t0))
    if comm.rank == 0:
        print(f"inclined centre crack a = {A_HALF}, beta = {np.degrees(BETA):.0f} deg: exact "
              f"K_I = {KI_EX:.5f}, K_II = {KII_EX:.5f}")
        print(f"{'n':>4} {'dofs':>6} {'tip':>14} {'K_I':>8} {'err':>9} {'K_II':>8} {'err':>9} "
              f"{'|e|_1/|u|_1':>11} {'time[s]':>7}")
        for n, nd, Ks, e1, t in rows:
            for K in Ks:
                tip = "({:.3f}, {:.3f})".format(*K["tip"])
                print(f"{n:4d} {nd:6d} {tip:>14} {K['K_I']:8.5f} {K['K_I'] / KI_EX - 1:+9.2e} "
                      f"{K['K_II']:8.5f} {K['K_II'] / KII_EX - 1:+9.2e} {e1:11.3e} {t:7.2f}")
    t0 = time.perf_counter()
    output.write_cracked(uh, crack, OUT / "inclined_crack.bp", refine=1)
    fig, axs = plt.subplots(1, 2, figsize=(11, 5.5))
    scale = 0.03 / comm.allreduce(np.abs(uh.fe.x.array).max(), op=MPI.MAX)
    kw = {"field": "syy", "E": E, "nu": NU, "plane": PLANE, "refine": 1}
    output.plot_cracked(uh, crack, None, scale=scale, ax=axs[0] if comm.rank == 0 else None,
                        title=f"σ_yy, deformed (displacement x {scale:.3g})", **kw)
    zoom = 0.06
    tip = max((TIP0, TIP1), key=lambda p: p[1])
    output.plot_cracked(uh, crack, None, scale=0.3 * scale,
                        ax=axs[1] if comm.rank == 0 else None, xlim=(tip[0] - zoom, tip[0] + zoom),
                        ylim=(tip[1] - zoom, tip[1] + zoom), edges=True,
                        title=f"σ_yy at the upper tip (displacement x {0.3 * scale:.3g})",
                        **kw)
    if comm.rank == 0:
        fig.tight_layout()
        fig.savefig(OUT / "inclined_crack.png", dpi=150)
        print(f"wrote {OUT / 'inclined_crack.png'} and {OUT / 'inclined_crack.bp'} "
              f"({time.perf_counter() - t0:.2f} s)")
    plt.close(fig)


if __name__ == "__main__":
    main()
