"""Claims of the README and the docstrings with a predicted number, each asserted on its own.

* ``eval``, ``eval_gradient`` and ``to_dolfinx`` of a field the space reproduces (the quadratic
  patch with quadratic VCI, exact to round-off: test_patch.py) give the exact values,
  gradients and interpolant (round-off, ~1e-12).
* Null space (space/nullspace.py): any set of fixed dofs on which the null vectors are
  independent gives the same function; the dofs chosen with the opposite tie-break give it
  again (round-off).
* "MUMPS and CG + GAMG both solve with default options" (README, Null space): CG + GAMG with no
  option but the KSP and PC types converges to the MUMPS function within its default
  relative tolerance 1e-5.
* ``Heaviside(min_fraction=)``: nodes whose support is cut with a smaller side than the
  fraction are dropped; the fractions are known in closed form for a crack just above a row
  of nodes.
* ``scaling="none"``: solves the unscaled system (ill-conditioned, cond > 1e6 as measured in
  test_xfem.py) and gives the block-scaled function (block scaling is a change of basis).
* The block scaling stays the default with a direct solver for PU functions (the plane-wave PU
  on 16 x 16 breaks MUMPS LU down unscaled and solves to < 1e-6 scaled); the crack
  enrichments are factored unscaled (``direct_scaling``), with CG + GAMG block-scaled.
* ``nitsche_penalty`` γ: the Nitsche matrix is affine in γ (the term γκ/h ∫ v u), and the
  linear patch is exact for every γ (Nitsche is consistent).
* VCI (``vci=True``) corrects the test gradients only: A is non-symmetric (Petrov-Galerkin),
  without VCI it is symmetric to round-off.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from manufactured import DIRECT
from test_patch import patch_problem

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.fracture import williams

COMM = MPI.COMM_WORLD


def test_eval_gradient_and_to_dolfinx_of_a_reproduced_quadratic():
    # quadratic RK + quadratic VCI pass the quadratic patch to 1e-14 (test_patch.py): the
    # solution is the quadratic q, so eval / eval_gradient return q / grad q at any point and
    # to_dolfinx (P3 by default) interpolates q exactly
    P, q, grad_q = patch_problem("nitsche", 0, "gauss3-vci", order=2, exact="quadratic")
    uh = P.solve()
    pts = np.random.default_rng(11).random((50, 2))
    assert np.abs(uh.eval(pts)[:, 0] - q(pts.T)).max() < 1e-12
    assert np.abs(uh.eval_gradient(pts)[:, 0, :] - grad_q(pts.T).T).max() < 1e-11
    f = uh.to_dolfinx()
    assert f.function_space.element.basix_element.degree == 3
    x = ufl.SpatialCoordinate(f.function_space.mesh)
    qx = 1.0 + x[0] + 2.0 * x[1] + 0.5 * x[0] ** 2 - x[0] * x[1] + 0.7 * x[1] ** 2
    e2 = COMM.allreduce(fem.assemble_scalar(fem.form((f - qx) ** 2 * ufl.dx)))
    g2 = COMM.allreduce(fem.assemble_scalar(fem.form(
        ufl.inner(ufl.grad(f - qx), ufl.grad(f - qx)) * ufl.dx)))
    print("to_dolfinx L2 / H1 error", np.sqrt(e2), np.sqrt(g2))
    assert np.sqrt(e2) < 1e-12 and np.sqrt(g2) < 1e-11


def _null_space_problem(n=8):
    msh = mesh.create_unit_square(COMM, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = ufl.sin(3 * x[0]) * ufl.cos(2 * x[1]) * v * ufl.dx
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(
        0.0, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology)), V)
    return msh, V, a, L, bc


def test_function_does_not_depend_on_the_fixed_null_space_dofs(monkeypatch):
    # the pivots are chosen by complete pivoting with ties broken by the coordinates (smaller
    # first); negating the keys breaks them the other way: other dofs, the same function
    import dolfinx_meshfree.space.enriched_space as es

    msh, V, a, L, bc = _null_space_problem()
    parts = dmf.sprinkle(msh, 1 / 8)
    pts = np.random.default_rng(0).random((40, 2))
    vals, pivots = [], []
    for flip in (False, True):
        if flip:
            orig = es.select_pivots
            monkeypatch.setattr(es, "select_pivots",
                                lambda comm, Z, off, keys=None: orig(comm, Z, off, keys=-keys))
        W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2)])
        pivots.append(np.sort(W.null_space.pivots_global))
        uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=f"piv{flip:d}_",
                               petsc_options=DIRECT).solve()
        vals.append(uh.eval(pts))
    print("fixed dofs", pivots)
    assert len(pivots[0]) == len(pivots[1]) == 3  # P1 ∩ P2 = P1: 3 null vectors
    assert not np.array_equal(pivots[0], pivots[1])
    assert np.abs(vals[0] - vals[1]).max() < 1e-12 * np.abs(vals[0]).max()


def test_cg_gamg_with_default_options():
    # README: "MUMPS and CG + GAMG both solve with default options"; PETSc's default rtol 1e-5
    # on the preconditioned residual: the function agrees to ~1e-5 relative (we ask 1e-4;
    # measured 63 iterations)
    msh, V, a, L, bc = _null_space_problem(12)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 12, jitter=0.2), order=2)])
    u1 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="dm_",
                           petsc_options=DIRECT).solve()
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="dg_",
                          petsc_options={"ksp_type": "cg", "pc_type": "gamg"})
    u2 = P.solve()
    its = P.solver.getIterationNumber()
    print("CG + GAMG (defaults) iterations", its, P.solver.getConvergedReason())
    assert P.solver.getConvergedReason() > 0 and its < 100
    pts = np.random.default_rng(1).random((40, 2))
    v1 = u1.eval(pts)
    assert np.abs(u2.eval(pts) - v1).max() < 1e-4 * np.abs(v1).max()


def test_heaviside_min_fraction_drops_the_predicted_nodes():
    # a through crack delta = 1e-3 above the node row y = 1/2 of the 8 x 8 right-diagonal mesh
    # (h = 1/8) cuts a sliver off the supports of the row above. Its share of the support
    # (closed form, sliver / support area): interior nodes (h delta + delta²/2) / (3 h²) =
    # 2.68e-3, the node on x = 1 (3 cells) h delta / (1.5 h²) = 5.33e-3, the node on x = 0
    # (3 cells, the sliver is a corner) delta² / (3 h²) = 2.1e-5. The row y = 1/2 is cut
    # into two large sides. So min_fraction 1e-8 drops none, 1e-4 one, 4e-3 eight, 1e-2 nine.
    msh = mesh.create_unit_square(COMM, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    crack = dmf.Crack([[-0.1, 0.5 + 1e-3], [1.1, 0.5 + 1e-3]])
    dropped, ndofs = [], []
    for f in (1e-8, 1e-4, 4e-3, 1e-2):
        H = dmf.Heaviside(crack, min_fraction=f)
        W = dmf.EnrichedSpace(V, [H])
        dropped.append(H.num_dropped)
        ndofs.append(W.num_enrichment_dofs)
    print("dropped", dropped, "enrichment dofs", ndofs)
    assert dropped == [0, 1, 8, 9]
    assert ndofs == [2 * (18 - d) for d in dropped]  # 2 rows of 9 nodes, 2 components


def _tip_patch_problem(scaling, prefix, opts=DIRECT):
    E, NU, KI, KII = 1.0, 0.3, 1.0, 0.6
    tip = np.array([0.013, 0.007])
    d = np.array([1.0, 0.05]) / np.linalg.norm([1.0, 0.05])
    msh = mesh.create_rectangle(COMM, [[-1, -1], [1, 1]], [16, 16])
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

    def eps(w):
        return ufl.sym(ufl.grad(w))

    a = ufl.inner(2 * mu * eps(u) + lmbda * ufl.tr(eps(u)) * ufl.Identity(2), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx

    def u_exact(x):
        return williams.displacement(x[:2].T, tip, d, KI, KII, E, NU, "strain").T

    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(
        V, 1, mesh.exterior_facet_indices(msh.topology)))
    crack = dmf.Crack([tip - 2.0 * d, tip])
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.3)])
    return dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=prefix,
                             petsc_options=opts, dirichlet_values=[u_exact], scaling=scaling)


def test_scaling_none_solves_the_unscaled_system():
    # block scaling T^T A T is a change of basis of the enrichment dofs: the same function;
    # "none" keeps A, whose condition number is 3.7e7 (test_xfem.py) against 3.0e2 scaled
    # (measured difference of the functions 3.6e-15)
    pb, pn = _tip_patch_problem("block", "sb_"), _tip_patch_problem(None, "sn_")
    ub, un = pb.solve(), pn.solve()
    # the crack enrichments' default: unscaled with a direct solver, block with CG + GAMG
    assert pb.scaling == "block" and pn.scaling == "none"
    iterative = {"ksp_type": "cg", "pc_type": "gamg"}
    assert _tip_patch_problem(None, "si_", iterative).scaling == "block"
    pts = np.random.default_rng(2).uniform(-0.9, 0.9, (40, 2))
    vb = ub.eval(pts)
    diff = np.abs(un.eval(pts) - vb).max() / np.abs(vb).max()
    print("block vs none: relative difference", diff)
    assert diff < 1e-8  # cond 3.7e7 x 1e-16
    if COMM.size == 1:  # dense estimate
        cn, cb = pn.condition_number(), pb.condition_number()
        print("condition numbers none / block", cn, cb)
        assert cn > 1e6 and cb < 1e3


def _assembled(P):
    P.assemble()
    return P.A.copy()


def test_nitsche_penalty_enters_affinely_and_keeps_the_patch_exact():
    # A(γ) = A_0 + γ B with B = ∫ κ/h v u on Γ_D: A(γ3) - A(γ1) = 2 (A(γ2) - A(γ1)) for
    # γ2 = (γ1 + γ3) / 2 (round-off); consistency: the linear patch (SCNI) is exact for any γ
    # that leaves the system regular (measured affine defect 1.8e-16)
    mats = []
    for gamma in (10.0, 505.0, 1000.0):
        P, fn, gfn = patch_problem("nitsche", 0, "scni-cell", nitsche_penalty=gamma)
        mats.append(_assembled(P))
        if gamma != 505.0:
            e = dmf.error_norms(P.solve(), fn, gfn)
            assert e["H1_semi"] < 1e-10 * e["H1_semi_exact"], gamma
    d1 = mats[1].copy()
    d1.axpy(-1.0, mats[0], PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    d2 = mats[2].copy()
    d2.axpy(-1.0, mats[0], PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    n2 = d2.norm(PETSc.NormType.FROBENIUS)
    d2.axpy(-2.0, d1, PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    rel = d2.norm(PETSc.NormType.FROBENIUS) / n2
    print("|A(1000) - A(10)|", n2, "affine defect", rel)
    assert n2 > 1e-3 * mats[0].norm(PETSc.NormType.FROBENIUS) and rel < 1e-13


@pytest.mark.parametrize("vci", [False, True])
def test_vci_matrix_is_non_symmetric(vci):
    # VCI corrects the test gradients, not the trial ones (Petrov-Galerkin): A != A^T
    # (measured |A - A^T| / |A| = 2.1e-3 on the 3-point patch); the plain Gauss rule gives a
    # symmetric A (measured 4e-17)
    P, _, _ = patch_problem("nitsche", 0, "gauss3-vci" if vci else "gauss3")
    A = _assembled(P)
    At = A.transpose(PETSc.Mat())
    nA = A.norm(PETSc.NormType.FROBENIUS)
    At.axpy(-1.0, A, PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    asym = At.norm(PETSc.NormType.FROBENIUS) / nA
    print("vci", vci, "relative asymmetry |A - A^T| / |A|", asym)
    if vci:
        assert asym > 2e-4
    else:
        assert asym < 1e-14


def test_block_scaling_stays_the_default_with_a_direct_solver():
    # Plane-wave PU (Helmholtz k = 20, 8 directions: nearly dependent functions, condition
    # ~1e11 unscaled, test_demos.py) on 16 x 16: with MUMPS LU the default block scaling
    # solves it (measured relative L2 error 2.5e-7) within MUMPS's working-space estimate;
    # unscaled, LU's delayed pivots need more (INFOG(1) = -9 with ICNTL(14) = 20 and 40: it
    # was reported as a NaN residual before solve_checks.solve_direct factored again with 80 %,
    # and then 2.7e-7). So the scaling stays the default for direct solvers too; only the crack
    # enrichments, measured (K to 1.3e-13), are factored unscaled (direct_scaling).
    k, n_dir = 20.0, 8
    d0 = np.array([np.cos(np.pi / 7), np.sin(np.pi / 7)])
    msh = mesh.create_unit_square(COMM, 16, 16)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (ufl.inner(ufl.grad(u), ufl.grad(v)) - k**2 * u * v) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx

    def ue(x):
        return np.cos(k * (d0[0] * x[0] + d0[1] * x[1]))

    def ge(x):
        s = -k * np.sin(k * (d0[0] * x[0] + d0[1] * x[1]))
        return np.stack([d0[0] * s, d0[1] * s])

    g = fem.Function(V)
    g.interpolate(ue)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(
        V, 1, mesh.exterior_facet_indices(msh.topology)))
    x = ufl.SpatialCoordinate(msh)
    phases = [k * (np.cos(t) * x[0] + np.sin(t) * x[1]) for t in np.pi * np.arange(n_dir) / n_dir]
    waves = dmf.PUEnrichment([ufl.cos(p) for p in phases] + [ufl.sin(p) for p in phases],
                             degree=11)
    W = dmf.EnrichedSpace(V, [waves])

    def solve(scaling, prefix):
        lp = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=prefix,
                               petsc_options=DIRECT, dirichlet_values=[ue], scaling=scaling)
        e = dmf.error_norms(lp.solve(), ue, ge)
        relax = lp.solver.getPC().getFactorMatrix().getMumpsIcntl(14)
        return lp.scaling, e["L2"] / e["L2_exact"], relax

    scaling, err, relax = solve(None, "wb_")
    assert scaling == "block" and err < 1e-6
    if COMM.size == 1:
        assert relax == 20  # MUMPS's default relaxation sufficed
        _, err_none, relax_none = solve("none", "wn_")
        assert relax_none >= 80 and err_none < 1e-6
