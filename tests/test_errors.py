"""Bad input raises an error that names the problem and the fix (never NaN, never a hang)."""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh


@pytest.fixture(scope="module")
def setup():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 6, 6)
    V = fem.functionspace(msh, ("Lagrange", 1))
    return msh, V


def test_singular_moment_matrix_names_points_and_fix(setup):
    msh, V = setup
    parts = dmf.sprinkle(msh, 1 / 6, jitter=0.25)
    # quadratic RK needs about 2.2 spacings at jitter 0.25 (meshfree-anchors.md); 1.2 is too small
    with pytest.raises(dmf.SingularMomentMatrixError) as err:
        dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2, support=1.2)])
    msg = str(err.value)
    # the message of rk.moments: where (points, bounding box), why (neighbour counts against the
    # basis size m = 6 of order 2 in 2D) and the fix
    assert "evaluation points" in msg and "e.g. at (" in msg and "bounding box" in msg
    assert "particles in support" in msg and "basis size m = 6 (order 2, d = 2)" in msg
    assert "Fix: increase `support`" in msg and "lower `order` (currently 2)" in msg


def test_singular_moment_matrix_at_given_points():
    rk = dmf.RKShapeFunctions(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), 3.0, order=1)
    with pytest.raises(dmf.SingularMomentMatrixError) as err:
        rk(np.array([[0.5, 0.5]]))  # collinear particles cannot reproduce y
    assert "1 of 1" in str(err.value)
    assert err.value.points.shape == (1, 2)


def test_point_outside_mesh_in_eval(setup):
    msh, V = setup
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), order=1, support=2.0)])
    uh = dmf.EnrichedFunction(W)
    # collective: every rank passes one outside point, the count is global
    n = msh.comm.size
    with pytest.raises(dmf.PointsOutsideMeshError,
                       match=rf"^{n} evaluation point\(s\) lie outside the mesh, "
                             r"e\.g\. \[\[1\.5, 0\.5\]\]"):
        uh.eval(np.array([[0.5, 0.5], [1.5, 0.5]]))


def test_particles_outside_mesh(setup):
    msh, _ = setup
    pts = (
        np.array([[0.5, 0.5], [2.0, 2.0], [-1.0, 0.3]]) if msh.comm.rank == 0 else np.zeros((0, 2))
    )
    # two of rank 0's three points are outside; every rank raises with the global count
    with pytest.raises(dmf.PointsOutsideMeshError,
                       match=r"^2 point\(s\) lie outside the mesh, "
                             r"e\.g\. \(2, 2\); \(-1, 0\.3\)") as err:
        dmf.Particles.from_points(msh, pts)
    assert err.value.count == 2


@pytest.mark.parametrize("term", ["dS", "nonlinear", "hessian"])
def test_unsupported_forms_name_the_term(setup, term):
    msh, V = setup
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), order=1, support=2.0)])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    uf = fem.Function(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    if term == "dS":
        a = a + ufl.jump(u) * ufl.jump(v) * ufl.dS
    elif term == "nonlinear":
        a = a + uf * u * v * ufl.dx + ufl.inner(ufl.grad(u), ufl.grad(v)) * u * ufl.dx
    else:
        a = a + ufl.div(ufl.grad(u)) * ufl.div(ufl.grad(v)) * ufl.dx
    with pytest.raises(dmf.UnsupportedFormError) as err:
        dmf.LinearProblem(a, v * ufl.dx, W, petsc_options_prefix="bad_")
    msg = str(err.value)
    # the offending term as UFL prints it (v_0 = v, v_1 = u); the supported terms of the same
    # integral (grad u . grad v, the coefficient term uf u v) are not part of the name
    named = {
        "dS": "Integral of type 'interior_facet'",
        "nonlinear": "Integral v_1 * (conj(((grad(v_0)) : (grad(v_1))))) * dx",
        "hessian": "'grad(grad(v_1))', in integral (div(grad(v_0))) * (div(grad(v_1))) * dx",
    }[term]
    assert named in msg
    assert {"dS": "jumps/averages", "nonlinear": "is not bilinear in (u, v)",
            "hessian": "Second (or higher) derivative"}[term] in msg
    if term == "nonlinear":
        assert " + " not in msg


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"order": 5}, r"order must be 0 \(Shepard\), 1, 2 or 3, got 5"),
        ({"support": 0.0}, r"support must be positive \(in particle spacings\), got 0\.0"),
        ({"kernel": "wendland"}, "unknown kernel 'wendland'; valid choices are cubic_spline"),
        ({"shape": "hexagon"}, "unknown support shape 'hexagon'; valid choices are circular"),
    ],
)
def test_bad_rk_arguments(setup, kwargs, match):
    msh, V = setup
    with pytest.raises(ValueError, match=match):
        dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), **kwargs)])


def test_bad_problem_arguments(setup):
    msh, V = setup
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), order=1, support=2.0)])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    with pytest.raises(ValueError, match=r"enrichment_dirichlet must be one of \('nitsche'.*"
                                         r"got 'lagrangian'"):
        dmf.LinearProblem(a, v * ufl.dx, W, enrichment_dirichlet="lagrangian")
    with pytest.raises(ValueError, match="transformation must be 'boundary' or 'full', got"):
        dmf.LinearProblem(a, v * ufl.dx, W, enrichment_dirichlet="transformation",
                          transformation="partial")
    # the space has no singular kernels
    with pytest.raises(ValueError, match=r"MeshfreeSpace\(\.\.\., singular_facets="):
        dmf.LinearProblem(a, v * ufl.dx, W, enrichment_dirichlet="singular_kernel")
    with pytest.raises(ValueError, match=r"MultiplierSpace\.spacing must be > 0, got 0\.0"):
        dmf.MultiplierSpace(spacing=0.0)
    with pytest.raises(TypeError, match=r"W must be a dolfinx_meshfree\.EnrichedSpace"):
        dmf.LinearProblem(a, v * ufl.dx, V)


def test_particles_of_another_mesh(setup):
    _msh, V = setup
    other = mesh.create_unit_square(MPI.COMM_WORLD, 3, 3)
    with pytest.raises(ValueError, match="different mesh"):
        dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(other, 1 / 3), order=1)])


def test_diverged_solver_raises_not_nan(setup):
    msh, V = setup
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), order=2, support=2.5)])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(
        0.0, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology)), V
    )
    prob = dmf.LinearProblem(
        a,
        v * ufl.dx,
        W,
        bcs=[bc],
        petsc_options_prefix="div_",
        petsc_options={
            "ksp_type": "cg",
            "pc_type": "none",
            "ksp_max_it": 2,
            "ksp_error_if_not_converged": 0,
        },
    )
    with pytest.raises(RuntimeError, match="diverged"):
        prob.solve()


def test_singular_system_is_an_error_not_a_silent_solve(setup):
    # pure RK, no Dirichlet data, load with non-zero mean: the constant is a null vector and
    # the system is inconsistent; MUMPS's null-pivot detection (ICNTL 24) turns it into an error
    msh, V = setup
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1 / 6), V, order=1, support=1.5)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 1.0) * v * ufl.dx
    P = dmf.LinearProblem(a, L, W, petsc_options_prefix="sing_", enrichment_dirichlet="none",
                          petsc_options={"ksp_type": "preonly", "pc_type": "lu",
                                         "pc_factor_mat_solver_type": "mumps"})
    with pytest.raises(RuntimeError, match="singular"):
        P.solve()


def _kkt_system(relax):
    """A random saddle-point matrix and a MUMPS LU (AMD) whose working-space relaxation
    ICNTL(14) is ``relax`` %: with the default 20 % MUMPS's estimate is too small for its
    delayed pivots (INFOG(1) = -9, measured); one process (COMM_SELF) on every rank."""
    from petsc4py import PETSc

    import scipy.sparse as sp

    A = sp.random(400, 400, density=0.01, random_state=1)
    B = sp.random(300, 400, density=0.02, random_state=2)
    K = sp.bmat([[A + A.T + 1e-8 * sp.eye(400), B.T], [B, None]]).tocsr()
    M = PETSc.Mat().createAIJ(size=K.shape, csr=(K.indptr.astype(PETSc.IntType),
                                                 K.indices.astype(PETSc.IntType), K.data),
                              comm=PETSc.COMM_SELF)
    M.assemble()
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setOperators(M)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("lu")
    pc.setFactorSolverType("mumps")
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    F.setMumpsIcntl(14, relax)
    F.setMumpsIcntl(7, 0)
    b = M.createVecLeft()
    b.set(1.0)
    return M, ksp, F, b, M.createVecRight()


def test_mumps_working_space_too_small_is_retried_or_named():
    from dolfinx_meshfree.solve_checks import check_direct_solve, checked_solve

    # the premise: plain PETSc returns an infinite solution and no error
    M, ksp, F, b, x = _kkt_system(20)
    ksp.solve(b, x)
    assert F.getMumpsInfog(1) == -9 and not np.isfinite(x.norm())
    # the plugin's check names it, and the fix
    with pytest.raises(RuntimeError, match=r"working space \(INFOG\(1\) = -9.*mat_mumps_icntl_14"):
        check_direct_solve(ksp, F, M, x, b)
    # the plugin's solve factors again with more space (20 -> 40 -> 80 %) and solves
    M, ksp, F, b, x = _kkt_system(20)
    checked_solve(ksp, M, b, x)
    r = b.duplicate()
    M.mult(x, r)
    r.axpy(-1.0, b)
    assert r.norm() <= 1e-10 * b.norm()
    assert ksp.getPC().getFactorMatrix().getMumpsIcntl(14) == 80


def _manufactured(n):
    """P1 + quadratic RK (particles at h / 2, jittered) for -Δu = f, u = sin(πx) sin(πy) + x³:
    the forms, the bc (interpolated, the dolfinx way) and the space."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.sin(ufl.pi * x[0]) * ufl.sin(ufl.pi * x[1]) + x[0] ** 3
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = -ufl.div(ufl.grad(ue)) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(lambda x: np.sin(np.pi * x[0]) * np.sin(np.pi * x[1]) + x[0] ** 3)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(
        V, 1, mesh.exterior_facet_indices(msh.topology)))
    p = dmf.sprinkle(msh, 1 / (2 * n), jitter=0.2, seed=1)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(p, order=2, support=2.5)])
    return msh, W, a, L, bc, ue


def test_no_solver_options_give_the_direct_solve():
    # PETSc's default (GMRES + ILU(0), what dolfinx's LinearProblem gets without options)
    # "converged" on this system after 1 iteration with a true relative residual of 1.0 and
    # an L2 error of 0.74 (n = 32; measured before the default): without ksp_type/pc_type the
    # plugin factors with MUMPS, and gets the direct solve's error (measured 1.81e-5 at n = 16)
    _, W, a, L, bc, _ = _manufactured(16)
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="nosolver_")
    assert (P.solver.getType(), P.solver.getPC().getType()) == ("preonly", "lu")
    assert P.solver.getPC().getFactorSolverType() == "mumps"
    def exact(x):
        return np.sin(np.pi * x[0]) * np.sin(np.pi * x[1]) + x[0] ** 3

    err = dmf.error_norms(P.solve(), exact)
    assert err["L2"] < 2e-5
    # with spd=True the default is MUMPS's Cholesky: the same solution (to rounding)
    S = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="nosolver_spd_", spd=True)
    assert S.solver.getPC().getType() == "cholesky"
    assert abs(dmf.error_norms(S.solve(), exact)["L2"] / err["L2"] - 1) < 1e-6
    # a solver chosen in the database under the prefix (e.g. on the command line) is kept
    from petsc4py import PETSc

    opts = PETSc.Options()
    opts["cmdline_ksp_type"] = "cg"
    try:
        Q = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="cmdline_")
        assert Q.solver.getType() == "cg"
    finally:
        opts.delValue("cmdline_ksp_type")


@pytest.mark.parametrize("options", [
    # a KSP without a norm stops "converged" (reason CONVERGED_ITS) after ksp_max_it
    {"ksp_type": "richardson", "pc_type": "jacobi", "ksp_norm_type": "none", "ksp_max_it": 2},
    # GMRES with PETSc's default PC, ILU(0): converged on its preconditioned residual after 12
    # iterations with a true relative residual of 1.0 (measured; in parallel the default is
    # block Jacobi + ILU(0), whose result depends on the partition: 1.6e-3 on 2 ranks, 6.2e-5
    # after 838 iterations on 3, which is within 100 x rtol and passes)
    {"ksp_type": "gmres"},
])
def test_iterative_solve_converged_to_a_wrong_solution_raises(options):
    if "pc_type" not in options and MPI.COMM_WORLD.size > 1:
        pytest.skip("ILU(0) is the default PC in serial only")
    _, W, a, L, bc, _ = _manufactured(16)
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="iter_wrong_",
                          petsc_options=options)
    with pytest.raises(RuntimeError, match=r"true relative residual .* the solution is wrong"):
        P.solve()


def test_non_finite_form_is_named():
    msh, W, a, _, bc, _ = _manufactured(8)
    x = ufl.SpatialCoordinate(msh)
    v = ufl.TestFunction(W.V)
    L = ufl.ln(x[0] - 2.0) * v * ufl.dx  # the log of a negative number everywhere
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="nan_rhs_")
    with pytest.raises(FloatingPointError, match="right-hand side holds NaN"):
        P.solve()


def test_a_crack_is_not_an_enrichment(setup):
    _, V = setup
    crack = dmf.Crack(points=[[0.0, 0.5], [0.5, 0.5]])
    with pytest.raises(TypeError, match=r"got a Crack.*dmf.Heaviside\(crack\)"):
        dmf.EnrichedSpace(V, [crack])
