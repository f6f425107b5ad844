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
The problem, the meshes and the dolfinx baselines are in ``lshape.py`` (shared with
``demo_reentrant_corner.py``).
Set ``DMF_DEMO_QUICK=1`` for a small run.
"""

import os
import time
from pathlib import Path

from cost_chart import report, run_ladders
from lshape import (
    DIRECT,
    fe_baselines,
    grad_exact,
    l_shape,
    laplace,
    u_exact,
    u_ufl,
)

import dolfinx_meshfree as dmf

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", Path(__file__).resolve().parents[1] / "results"))
OUT.mkdir(parents=True, exist_ok=True)
RADIUS = 0.5  # enriched nodes: r <= RADIUS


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
results = run_ladders({"P1 + corner PU": (sizes, solve_enriched), **fe_baselines(sizes)})
report(results, "L-shape, u = r^(2/3) sin(2 theta/3)", OUT / "pu_corner.png")
