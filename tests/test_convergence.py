"""Convergence of P1 + quadratic RK on smooth problems (4 refinements, uniform sprinkling).

Theory: an enriched space reproducing quadratics (seed eq. 44) approximates like P2, so the
H1-seminorm error converges at rate 2 and the L2 error at rate 3; P1 alone gives 1 and 2. With the
plain weak form (enrichment not constrained on Gamma_D) the rate is capped near 1 (the enrichment
does not vanish between Dirichlet nodes); the Nitsche term restores the optimal rates.
"""

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import (
    DIRECT,
    dirichlet_square,
    elasticity_forms,
    fe_errors,
    grad_el,
    grad_exact,
    poisson,
    rates,
    slopes,
    u_el,
    u_exact,
)

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh

SIZES = (8, 16, 32, 64)


@pytest.fixture(scope="module")
def poisson_runs():
    enr = [dmf.error_norms(poisson(n, jitter=0.0)[1], u_exact, grad_exact) for n in SIZES]
    fe = [fe_errors(poisson(n, enrich=False)[1]) for n in SIZES]
    return enr, fe


def test_poisson_p1_plus_quadratic_rk_rates(poisson_runs):
    enr, fe = poisson_runs
    r_h1, r_l2 = rates(enr, "H1_semi"), rates(enr, "L2")
    print("P1+RK2 H1 rates", r_h1, "L2 rates", r_l2)
    assert r_h1.min() >= 1.9
    assert r_l2.min() >= 2.9
    # P1 alone, measured in the same test: rates 1 and 2
    f_h1, f_l2 = rates(fe, "H1_semi"), rates(fe, "L2")
    print("P1 H1 rates", f_h1, "L2 rates", f_l2)
    assert np.allclose(f_h1, 1.0, atol=0.05) and np.allclose(f_l2, 2.0, atol=0.1)
    # and the enriched error is far smaller at equal mesh
    assert enr[-1]["H1_semi"] < 0.02 * fe[-1]["H1_semi"]


def test_jittered_cloud_keeps_the_optimal_rates():
    """Particles moved by up to 0.3 spacings (deterministic jitter), n = 8, 16, 32.

    Measured: H1 1.97, 1.96; L2 3.03, 2.96 (and 1.98 / 2.98 from n = 32 to 48): the
    quadratic reproduction does not need a lattice on the FE nodes.
    """
    e = [dmf.error_norms(poisson(n, jitter=0.3)[1], u_exact, grad_exact) for n in (8, 16, 32)]
    r_h1, r_l2 = rates(e, "H1_semi"), rates(e, "L2")
    print("jittered H1 rates", r_h1, "L2 rates", r_l2)
    assert r_h1.min() >= 1.9 and r_l2.min() >= 2.9


def test_robin_ds_term_keeps_rates():
    # the bilinear ds(1) term (Robin, β = 3) enters the enrichment blocks through the same D
    e = [dmf.error_norms(poisson(n, jitter=0.0, robin=3.0)[1], u_exact, grad_exact)
         for n in (8, 16, 32)]
    r_h1, r_l2 = rates(e, "H1_semi"), rates(e, "L2")
    print("Robin H1 rates", r_h1, "L2 rates", r_l2)
    assert r_h1.min() >= 1.9 and r_l2.min() >= 2.9


def test_plain_weak_form_caps_rate():
    # without the Nitsche term on the enrichment the H1 rate stays near 1 (measured 0.91, 0.92)
    e = [
        dmf.error_norms(poisson(n, jitter=0.0, dirichlet="none")[1], u_exact, grad_exact)
        for n in (8, 16, 32)
    ]
    r = rates(e, "H1_semi")
    print("plain weak form H1 rates", r)
    assert r[-1] < 1.5


def _elasticity(n):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    V, ue, a, L = elasticity_forms(msh)
    uex, gex = u_el, grad_el

    g = fem.Function(V)
    g.interpolate(uex)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(
        g, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    )
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / n), order=2, support=2.5)])
    uh = dmf.LinearProblem(
        a, L, W, bcs=[bc], petsc_options_prefix="el_", petsc_options=DIRECT, dirichlet_values=[uex]
    ).solve()
    assert W.null_space.dimension == 6  # P1 ∩ P2 = P1 (3 monomials) x 2 components
    enr = dmf.error_norms(uh, uex, gex)
    from dolfinx.fem.petsc import LinearProblem

    uf = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="elfe_", petsc_options=DIRECT).solve()
    dx = ufl.dx(metadata={"quadrature_degree": 6})
    fe = {
        "L2": np.sqrt(
            msh.comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(uf - ue, uf - ue) * dx)))
        ),
        "H1_semi": np.sqrt(
            msh.comm.allreduce(
                fem.assemble_scalar(fem.form(ufl.inner(ufl.grad(uf - ue), ufl.grad(uf - ue)) * dx))
            )
        ),
    }
    return enr, fe


def test_elasticity_vector_p1_plus_quadratic_rk_rates():
    runs = [_elasticity(n) for n in (4, 8, 16, 32)]
    enr = [r[0] for r in runs]
    fe = [r[1] for r in runs]
    r_h1, r_l2 = rates(enr, "H1_semi"), rates(enr, "L2")
    print("elasticity P1+RK2 H1 rates", r_h1, "L2 rates", r_l2)
    assert r_h1[1:].min() >= 1.9  # pre-asymptotic first step reported, not asserted
    assert r_l2[1:].min() >= 2.9
    f_h1 = rates(fe, "H1_semi")
    print("elasticity P1 H1 rates", f_h1)
    assert np.allclose(f_h1[1:], 1.0, atol=0.1)


def _jittered_elasticity(n, quadrature=None, integration="auto"):
    msh, V, a, L, _, bc = dirichlet_square(n, elasticity=True)
    rk = dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / n, jitter=0.3, seed=3), order=2, support=2.5,
                          integration=integration)
    W = dmf.EnrichedSpace(V, [rk], quadrature=quadrature)
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="elj_", petsc_options=DIRECT,
                           dirichlet_values=[u_el]).solve()
    return dmf.error_norms(uh, u_el, grad_el)


def test_jittered_cloud_elasticity_default_projected_gradients_are_optimal():
    """Vector P1 + quadratic RK, Nitsche on Γ_D, cloud jittered by 0.3 spacings (seed 3).

    The default integration on triangles is the projected-gradient rule (6 points per cell, 2
    per interior facet; quadrature/projection.py), variationally consistent of order 2, so the
    rates are the optimal 2 / 3. Measured, n = 8, 16, 32, 48, 64: H1 2.08, 1.90, 2.13, 1.97 /
    L2 3.08, 2.93, 3.07, 2.95. The 96-point Gauss rule (``integration="gauss"``) is
    quadrature-limited on this cloud: H1 2.05, 1.87, 1.56, 0.43 / L2 3.03, 2.81, 2.40, 1.54 on
    the same meshes (kinks of the jittered supports inside the sub-triangles, no lattice
    symmetry to cancel them). Asserted on n = 16, 32, 48: least-squares slopes of the default
    >= 1.9 (H1) / 2.9 (L2), and at n = 48 the Gauss rule's errors are larger by more than 15 %.
    """
    ns = (16, 32, 48)
    proj = [_jittered_elasticity(n) for n in ns]
    gauss = _jittered_elasticity(48, integration="gauss")
    ratio = {k: gauss[k] / proj[-1][k] for k in ("H1_semi", "L2")}
    sl = slopes(proj, ns)
    print("jittered elasticity, projected: H1", rates(proj, "H1_semi", ns), "L2",
          rates(proj, "L2", ns),
          "slopes", sl, "; Gauss / projected errors at n = 48", ratio)
    assert sl["H1_semi"] >= 1.9 and sl["L2"] >= 2.9
    assert ratio["H1_semi"] > 1.15 and ratio["L2"] > 1.15


def test_graded_cloud_default_rule_loses_the_rates():
    """Known failure the README states: a graded cloud (``pattern="cells"``, spacing 0.7 h at
    x = 0 to 1.3 h at x = 1, support 3.5) with the default 16-sub-triangle rule.

    Measured (n = 8, 16, 32), the 96-point Gauss rule: H1 2.56, 1.07 / L2 3.70, 2.34; the
    projected-gradient default (one projection on most cells, 2 x 2 sub-triangles where the
    particles are finer than half the cell, matched points on the shared edges): H1 2.66, 0.94
    / L2 3.75, 2.18, errors within 5 % of the Gauss rule's (one projection everywhere: H1 0.067
    at n = 8, 12x larger, rate-inflated); 64 sub-triangles x 6 points
    restore 2.66, 2.37 / 3.75, 3.52 (not run here: the cause, the quadrature, is asserted on
    the jittered elasticity cloud above). Asserted: the last rates stay more than 0.5 below
    the optimal 2 / 3, and the first are optimal (the degradation sets in as h shrinks).
    """
    e = [dmf.error_norms(poisson(n, jitter=0.0, graded=True, support=3.5)[1], u_exact,
                         grad_exact) for n in (8, 16, 32)]
    r_h1, r_l2 = rates(e, "H1_semi"), rates(e, "L2")
    print("graded cloud, default rule: H1", r_h1, "L2", r_l2)
    assert r_h1[0] >= 1.9 and r_l2[0] >= 2.9
    assert r_h1[-1] < 1.5 and r_l2[-1] < 2.5
