"""Dirichlet conditions written the dolfinx way keep the optimal rates of P1 + quadratic RK.

Theory: the Nitsche data of the enrichment need an O(h^3) boundary error for H1 rate 2 and L2
rate 3; the P1 interpolant of g is O(h^2) away from g and caps the rates at H1 ≈ 1.5, L2 ≈ 2.
Measured (unit square, u = g on the whole boundary, n = 4, 8, 16, Gauss-6 error rule):
P1 interpolant (``dirichlet_recovery=False``) L2 2.01, 2.02 / H1 1.40, 1.50; the default
recovery along straight edges L2 3.19, 3.40 / H1 2.20, 2.36 (jittered: 3.09, 3.33 / 2.18, 2.21;
FE layer, jittered: 3.07, 3.21 / 2.16, 2.15); ``dmf.dirichletbc(f, dofs, V)`` (exact data)
as ``dirichlet_values=[f]`` (n = 6, 12: L2 3.08, H1 2.23).
"""

import warnings

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import DIRECT, dirichlet_square, grad_exact, rates, u_exact

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.assembly.recovery import EdgeRecovery

SIZES = (4, 8, 16)
P1_MESSAGE = "only data is a P1 interpolant"


def _space(msh, V, facets, n, jitter, layer=False, order=2):
    particles = dmf.sprinkle(msh, 1.0 / n, jitter=jitter, seed=3)
    if layer:
        return dmf.MeshfreeSpace(particles, V, fe_layer=dmf.boundary_layer(msh, facets, 1),
                                 order=order, support=2.5)
    return dmf.EnrichedSpace(V, [dmf.RKEnrichment(particles, order=order, support=2.5)])


def _errors(n, jitter=0.0, layer=False, exact_bc=False, **kw):
    msh, V, a, L, facets, bc = dirichlet_square(n)
    if exact_bc:
        bc = dmf.dirichletbc(u_exact, fem.locate_dofs_topological(V, 1, facets), V)
    W = _space(msh, V, facets, n, jitter, layer)
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="dd_",
                           petsc_options=DIRECT, **kw).solve()
    return dmf.error_norms(uh, u_exact, grad_exact, quadrature=dmf.gauss("triangle", 6))


@pytest.mark.parametrize(("jitter", "layer"), [(0.0, False), (0.2, True)])
def test_dolfinx_way_bc_optimal_rates(jitter, layer):
    # g.interpolate(f); fem.dirichletbc(g, dofs): recovered data, no warning, optimal rates
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*" + P1_MESSAGE)
        e = [_errors(n, jitter, layer) for n in SIZES]
    r_l2, r_h1 = rates(e, "L2", SIZES), rates(e, "H1_semi", SIZES)
    print(f"dolfinx-way bc, jitter={jitter} layer={layer}: L2 rates {r_l2}, H1 rates {r_h1}")
    assert r_l2.min() >= 2.9 and r_h1.min() >= 1.9


def test_dmf_dirichletbc_optimal_rates_and_equals_dirichlet_values():
    # the recorded exact data (recovery off, so they alone act); n = 4 is pre-asymptotic for the
    # exact data (L2 rate 2.76 on 4 -> 8), hence n = 6, 12 (measured L2 3.08, H1 2.23)
    sizes = (6, 12)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*" + P1_MESSAGE)
        e = [_errors(n, exact_bc=True, dirichlet_recovery=False) for n in sizes]
    r_l2, r_h1 = rates(e, "L2", sizes), rates(e, "H1_semi", sizes)
    print(f"dmf.dirichletbc: L2 rates {r_l2}, H1 rates {r_h1}")
    assert r_l2.min() >= 2.9 and r_h1.min() >= 1.9
    ref = _errors(sizes[0], dirichlet_values=[u_exact])
    assert np.isclose(e[0]["L2"], ref["L2"], rtol=1e-8)
    assert np.isclose(e[0]["H1_semi"], ref["H1_semi"], rtol=1e-8)


def test_p1_interpolant_caps_rates_and_warns():
    e = []
    for n in SIZES:
        with pytest.warns(UserWarning, match=P1_MESSAGE):
            e.append(_errors(n, dirichlet_recovery=False))
    r_l2, r_h1 = rates(e, "L2", SIZES), rates(e, "H1_semi", SIZES)
    print(f"P1 interpolant: L2 rates {r_l2}, H1 rates {r_h1}")
    assert r_l2.max() < 2.3 and r_h1.max() < 1.7


def _poisson_problem(msh, V, bcs, W, **kw):
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    return dmf.LinearProblem(a, v * ufl.dx, W, bcs=bcs, petsc_options_prefix="dw_", **kw)


def _constructs_without_p1_warning(msh, V, bc, W, **kw):
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*" + P1_MESSAGE)
        _poisson_problem(msh, V, [bc], W, **kw)


def test_warning_only_where_p1_data_cap_the_rates():
    n = 4
    msh, V, _, _, facets, bc = dirichlet_square(n)
    dofs = fem.locate_dofs_topological(V, 1, facets)
    W = _space(msh, V, facets, n, 0.0)
    _constructs_without_p1_warning(msh, V, bc, W)  # recovery
    _constructs_without_p1_warning(msh, V, bc, W, dirichlet_values=[u_exact],
                                   dirichlet_recovery=False)
    _constructs_without_p1_warning(msh, V, dmf.dirichletbc(u_exact, dofs, V), W,
                                   dirichlet_recovery=False)
    _constructs_without_p1_warning(msh, V, fem.dirichletbc(1.5, dofs, V), W,
                                   dirichlet_recovery=False)  # a constant is exact
    W1 = _space(msh, V, facets, n, 0.0, order=1)  # linear RK: P1 data suffice
    _constructs_without_p1_warning(msh, V, bc, W1, dirichlet_recovery=False)
    # particles away from Gamma_D: the enrichment does not meet it
    m8, V8, _, _, _, bc8 = dirichlet_square(8)
    inner = dmf.sprinkle(m8, 1.0 / 16, where=lambda x: np.hypot(x[0] - 0.5, x[1] - 0.5) < 0.15)
    Wi = dmf.EnrichedSpace(V8, [dmf.RKEnrichment(inner, order=2, support=2.5)])
    _constructs_without_p1_warning(m8, V8, bc8, Wi, dirichlet_recovery=False)
    # P2: g itself is used
    V2 = fem.functionspace(msh, ("Lagrange", 2))
    g2 = fem.Function(V2)
    g2.interpolate(u_exact)
    bc2 = fem.dirichletbc(g2, fem.locate_dofs_topological(V2, 1, facets))
    W2 = dmf.EnrichedSpace(V2, [dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / n), order=2,
                                                 support=2.5)])
    _constructs_without_p1_warning(msh, V2, bc2, W2)
    with pytest.warns(UserWarning, match=P1_MESSAGE):
        _poisson_problem(msh, V, [bc], W, dirichlet_recovery=False)
    # 3D: no recovery applies, a warning with the fix
    cube = mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2)
    V3 = fem.functionspace(cube, ("Lagrange", 1))
    cube.topology.create_connectivity(2, 3)
    f3 = mesh.exterior_facet_indices(cube.topology)
    g3 = fem.Function(V3)
    bc3 = fem.dirichletbc(g3, fem.locate_dofs_topological(V3, 2, f3))
    W3 = dmf.EnrichedSpace(V3, [dmf.RKEnrichment(dmf.sprinkle(cube, 0.5), order=2, support=2.5)])
    with pytest.warns(UserWarning, match=r"dmf\.dirichletbc\(f, dofs, V\)"):
        _poisson_problem(cube, V3, [bc3], W3)


def _vector_space(n=3):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    msh.topology.create_connectivity(1, 2)
    return msh, mesh.exterior_facet_indices(msh.topology)


def _same_bc(bc, ref, V):
    assert isinstance(bc, fem.DirichletBC)
    assert np.array_equal(bc.dof_indices()[0], ref.dof_indices()[0])
    im = V.dofmap.index_map
    a = np.zeros((im.size_local + im.num_ghosts) * V.dofmap.index_map_bs)
    b = a.copy()
    bc.set(a)
    ref.set(b)
    assert np.allclose(a, b, rtol=1e-12, atol=1e-14)


def test_dirichletbc_is_a_dolfinx_bc_with_the_interpolated_values():
    msh, facets = _vector_space()
    V = fem.functionspace(msh, ("Lagrange", 1))
    dofs = fem.locate_dofs_topological(V, 1, facets)
    g = fem.Function(V)
    g.interpolate(u_exact)
    _same_bc(dmf.dirichletbc(u_exact, dofs, V), fem.dirichletbc(g, dofs), V)
    x = ufl.SpatialCoordinate(msh)
    expr = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
    _same_bc(dmf.dirichletbc(expr, dofs, V), fem.dirichletbc(g, dofs), V)
    _same_bc(dmf.dirichletbc(g, dofs), fem.dirichletbc(g, dofs), V)  # a Function: as dolfinx
    _same_bc(dmf.dirichletbc(2.0, dofs, V), fem.dirichletbc(2.0, dofs, V), V)
    g2 = fem.Function(fem.functionspace(msh, ("Lagrange", 2)))
    g2.interpolate(u_exact)
    gi = fem.Function(V)
    gi.interpolate(g2)
    _same_bc(dmf.dirichletbc(g2, dofs, V), fem.dirichletbc(gi, dofs), V)  # a finer Function
    Vv = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    dv = fem.locate_dofs_topological(Vv, 1, facets)

    def vec(x):
        return np.array([x[0] + x[1] ** 2, np.sin(x[0])])

    gv = fem.Function(Vv)
    gv.interpolate(vec)
    _same_bc(dmf.dirichletbc(vec, dv, Vv), fem.dirichletbc(gv, dv), Vv)
    _same_bc(dmf.dirichletbc(np.array([1.0, -2.0]), dv, Vv),
             fem.dirichletbc(np.array([1.0, -2.0]), dv, Vv), Vv)
    # a component: the dolfinx pair of dofs and the collapsed space
    V1, _ = Vv.sub(1).collapse()
    d1 = fem.locate_dofs_topological((Vv.sub(1), V1), 1, facets)
    g1 = fem.Function(V1)
    g1.interpolate(lambda x: np.sin(x[0]))
    _same_bc(dmf.dirichletbc(lambda x: np.sin(x[0]), d1, Vv.sub(1)),
             fem.dirichletbc(g1, d1, Vv.sub(1)), Vv)


def test_recovery_is_exact_for_quadratic_data_on_straight_sides():
    # g quadratic along every side of the square: the recovered data are g between the nodes
    msh, facets = _vector_space(5)
    V = fem.functionspace(msh, ("Lagrange", 1))

    def quad(x):
        return x[0] ** 2 + 3 * x[1] ** 2 - x[0] * x[1]

    g = fem.Function(V)
    g.interpolate(quad)
    rec = EdgeRecovery(V, fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets)))
    assert rec.linear_fraction == 0.0
    # each rank evaluates points on its own Γ_D edges (it holds only the other ranks' edges
    # near it); together they are the whole boundary, 4 sides of 5 edges
    assert msh.comm.allreduce(rec.num_owned_edges) == 20
    own = rec._pts[: rec.num_owned_edges]
    s = np.linspace(0.0, 1.0, 9)[None, :, None]
    x = (own[:, None, 0] + s * (own[:, None, 1] - own[:, None, 0])).reshape(-1, 2)
    assert np.allclose(rec.evaluate(x)[:, 0], quad(x.T), atol=1e-12)


def test_bad_input_gives_clear_errors():
    msh, facets = _vector_space()
    V = fem.functionspace(msh, ("Lagrange", 1))
    Vv = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    dofs = fem.locate_dofs_topological(V, 1, facets)
    with pytest.raises(ValueError, match=r"returned shape \(3,\).*value size 2"):
        dmf.dirichletbc(lambda x: x[0], fem.locate_dofs_topological(Vv, 1, facets), Vv)
    with pytest.raises(ValueError, match=r"returned shape \(2, 3\)"):
        dmf.dirichletbc(lambda x: np.array([x[0], x[1]]), dofs, V)
    with pytest.raises(ValueError, match="callable failed"):
        dmf.dirichletbc(lambda x: x[5], dofs, V)
    with pytest.raises(ValueError, match="needs the space V"):
        dmf.dirichletbc(u_exact, dofs)
    with pytest.raises(ValueError, match="needs the space V"):
        dmf.dirichletbc(1.0, dofs)
    with pytest.raises(ValueError, match="UFL expression has shape"):
        dmf.dirichletbc(ufl.SpatialCoordinate(msh), dofs, V)
    g2v = fem.Function(fem.functionspace(msh, ("Lagrange", 2, (2,))))
    with pytest.raises(ValueError, match="Function has value shape"):
        dmf.dirichletbc(g2v, dofs, V)
    with pytest.raises(TypeError, match="unsupported value"):
        dmf.dirichletbc("1.0", dofs, V)


def test_recovery_is_the_same_on_every_partition():
    # each rank receives the other ranks' Γ_D edges near it (never all of them): neighbours on
    # another rank count like local ones, so on the points of its own edges (where a rank
    # evaluates the data) a distributed mesh gives the recovered data of the whole mesh
    def recovered(comm):
        msh = mesh.create_unit_square(comm, 7, 5)
        msh.topology.create_connectivity(1, 2)
        V = fem.functionspace(msh, ("Lagrange", 1))
        g = fem.Function(V)
        g.interpolate(u_exact)
        dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
        return EdgeRecovery(V, fem.dirichletbc(g, dofs))

    whole, split = recovered(MPI.COMM_SELF), recovered(MPI.COMM_WORLD)
    t = np.random.default_rng(1).random(5)
    own = split._pts[: split.num_owned_edges]  # (m, 2, 2)
    x = (own[:, None, 0] + t[None, :, None] * (own[:, None, 1] - own[:, None, 0])).reshape(-1, 2)
    assert MPI.COMM_WORLD.allreduce(len(own)) == 2 * (7 + 5)  # every edge on some rank
    assert np.allclose(split.evaluate(x), whole.evaluate(x), rtol=1e-13, atol=1e-14)
    assert split.linear_fraction == whole.linear_fraction == 0.0
    s = np.random.default_rng(1).random(50)
    x = np.concatenate([np.c_[s, 0 * s], np.c_[1 + 0 * s, s], np.c_[s, 1 + 0 * s]])
    err = np.abs(whole.evaluate(x)[:, 0] - u_exact(x.T)).max()
    whole._nbr[:] = -1  # no neighbours: the P1 interpolant
    err1 = np.abs(whole.evaluate(x)[:, 0] - u_exact(x.T)).max()
    print(f"max error on a 7 x 5 mesh: recovered {err:.2e}, P1 {err1:.2e}")
    assert err < 0.5 * err1


def test_pure_rk_data_are_the_bc_values_not_the_space_zeros():
    # MeshfreeSpace without a layer fixes every FE dof to zero, Γ_D's included; the enrichment's
    # data still are the user's bc values (before: zero, L2 error 0.99 at n = 8)
    n = 8
    msh, V, a, L, _, bc = dirichlet_square(n)
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1.0 / n), V, fe_layer=None, order=2, support=2.5)
    err = {}
    for rec in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="pr_",
                                   petsc_options=DIRECT, dirichlet_recovery=rec).solve()
        err[rec] = dmf.error_norms(uh, u_exact, grad_exact)["L2"]
    print("pure RK L2 errors (P1 data, recovered)", err[False], err[True])
    assert err[False] < 1e-2 and err[True] < 1e-3


def test_ufl_expression_and_finer_function_give_the_exact_data_errors():
    # a UFL expression (kept as its P3 interpolant) and a P2 Function for a P1 space
    n = 8
    msh, V, a, L, facets, _ = dirichlet_square(n)
    dofs = fem.locate_dofs_topological(V, 1, facets)
    x = ufl.SpatialCoordinate(msh)
    expr = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
    g2 = fem.Function(fem.functionspace(msh, ("Lagrange", 2)))
    g2.interpolate(u_exact)
    W = _space(msh, V, facets, n, 0.0)
    rule = dmf.gauss("triangle", 6)
    err = {}
    for name, value in (("exact", u_exact), ("ufl", expr), ("p2", g2)):
        bc = dmf.dirichletbc(value, dofs, V)
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message=".*" + P1_MESSAGE)
            uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="ue_",
                                   petsc_options=DIRECT, dirichlet_recovery=False).solve()
        err[name] = dmf.error_norms(uh, u_exact, grad_exact, quadrature=rule)["L2"]
    print("L2 errors", err)  # measured 2.7525e-4, 2.7521e-4, 2.7519e-4
    assert abs(err["ufl"] / err["exact"] - 1) < 0.01
    assert abs(err["p2"] / err["exact"] - 1) < 0.05


def test_recovered_data_cost_almost_nothing_against_exact_data():
    """README: at n = 32 the recovered data's L2 error is 1.05x that with the exact data, the
    P1 interpolant's 110x (measured 1.050 / 108; H1 1.023 / 27.3). At n = 16, run here:
    L2 1.11x against 44.6x, H1 1.06x against 17.3x; the gap grows with n (O(h^3) recovered
    data against O(h^2) interpolated data under an h^3 error)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the P1 cap warning of the second run
        rec, p1 = _errors(16), _errors(16, dirichlet_recovery=False)
    ex = _errors(16, exact_bc=True)
    assert rec["L2"] < 1.2 * ex["L2"] and rec["H1_semi"] < 1.1 * ex["H1_semi"]
    assert p1["L2"] > 30 * ex["L2"] and p1["H1_semi"] > 10 * ex["H1_semi"]
