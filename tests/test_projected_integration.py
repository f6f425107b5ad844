"""Projected-gradient integration (quadrature/projection.py), the default on straight simplices.

The gradients of all functions on a cell are projected onto P_k (k = max(1, order - 1)) by the
divergence theorem. The discrete equations then hold exactly for every polynomial of degree
k + 1 (integration constraint of that order), so the patch test of degree 2 passes to
round-off on jittered clouds, where the 96-point Gauss rule misses it by its quadrature error.
"""

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import DIRECT

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh


def _patch(cell, integration, jitter=0.3, per_cell=1):
    """P1 + quadratic RK for -Δu = f with u quadratic: Dirichlet (Nitsche on the enrichment)
    on every side but x = 1, where ∇u·n is given (a ds term)."""
    comm = MPI.COMM_WORLD
    tet = cell == mesh.CellType.tetrahedron
    n = 4 if tet else 8
    msh = (mesh.create_unit_cube(comm, n, n, n, cell) if tet
           else mesh.create_unit_square(comm, n, n, cell))
    d = msh.geometry.dim
    V = fem.functionspace(msh, ("Lagrange", 1))

    def uq(x):
        u = 1 + x[0] + 2 * x[1] + x[0] ** 2 - x[0] * x[1] + 0.5 * x[1] ** 2
        return u + 0.3 * x[2] ** 2 - 0.4 * x[0] * x[2] if d == 3 else u

    def gq(x):
        g = [1 + 2 * x[0] - x[1], 2 - x[0] + x[1]]
        if d == 3:
            g = [g[0] - 0.4 * x[2], g[1], 0.6 * x[2] - 0.4 * x[0]]
        return np.stack(g)

    x = ufl.SpatialCoordinate(msh)
    ue = uq(x)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    right = mesh.locate_entities_boundary(msh, d - 1, lambda x: np.isclose(x[0], 1.0))
    tags = mesh.meshtags(msh, d - 1, right, np.full(len(right), 1, dtype=np.int32))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    nrm = ufl.FacetNormal(msh)
    L = -ufl.div(ufl.grad(ue)) * v * ufl.dx + ufl.dot(ufl.grad(ue), nrm) * v * ds(1)
    g = fem.Function(V)
    g.interpolate(uq)
    msh.topology.create_connectivity(d - 1, d)
    bf = mesh.exterior_facet_indices(msh.topology)
    bf = bf[~np.isclose(mesh.compute_midpoints(msh, d - 1, bf)[:, 0], 1.0)]
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, d - 1, bf))
    parts = dmf.sprinkle(msh, spacing=1.0 / (per_cell * n), jitter=jitter, seed=3)
    rk = dmf.RKEnrichment(parts, order=2, support=2.5, integration=integration)
    W = dmf.EnrichedSpace(V, [rk])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="ppt_", petsc_options=DIRECT,
                           dirichlet_values=[uq]).solve()
    return rk, dmf.error_norms(uh, uq, gq)


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.tetrahedron])
def test_quadratic_patch_test_is_exact_on_a_jittered_cloud(cell):
    # Measured (triangles, n = 8, jitter 0.3): default (projected) H1 1.6e-13, L2 3.2e-15
    # (1.6e-13 under mpiexec -n 2); Gauss (96 points) H1 6.6e-5, L2 2.0e-6. Tetrahedra (n = 4,
    # Neumann face x = 1): H1 3.2e-14 relative; 8.7e-3 before the user's ds term was dropped
    # on the two facets at the corners of the Neumann face whose vertices all lie on the
    # Dirichlet faces (there the Nitsche term carries the flux: nitsche.neumann_components).
    rk, e = _patch(cell, "auto")
    assert rk.integration == "projected"
    print(cell, "projected: H1", e["H1_semi"], "L2", e["L2"])
    assert e["H1_semi"] < 1e-11 * e["H1_semi_exact"] and e["L2"] < 1e-11 * e["L2_exact"]
    if cell == mesh.CellType.triangle:  # the Gauss rule misses it by its quadrature error
        _, eg = _patch(cell, "gauss")
        print("gauss: H1", eg["H1_semi"])
        assert eg["H1_semi"] > 1e-7 * eg["H1_semi_exact"]


def test_auto_integration_picks_projected_only_where_it_applies():
    comm = MPI.COMM_WORLD
    for cell, expect in ((mesh.CellType.triangle, "projected"),
                         (mesh.CellType.quadrilateral, "gauss")):
        msh = mesh.create_unit_square(comm, 6, 6, cell)
        V = fem.functionspace(msh, ("Lagrange", 1))
        rk = dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), order=2)
        W = dmf.EnrichedSpace(V, [rk])
        assert rk.integration == expect
        batches = W.quadrature_batches(W.cells, smoothing=True)
        proj = [b for b in batches if len(b) == 4 and len(b[3]) == 3]
        assert bool(proj) == (expect == "projected")
        if proj:  # every enriched cell: interior cells 6 points and 3 x 2 facet points
            assert sum(len(b[0]) for b in proj) == len(W.cells)
            assert min(b[3][0].shape[0] for b in proj) == 6 and proj[0][1].shape == (6, 2)
    # a rule of the user's own, or particles finer than the cells: Gauss
    msh = mesh.create_unit_square(comm, 6, 6)
    V = fem.functionspace(msh, ("Lagrange", 1))
    rk = dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6), order=2)
    dmf.EnrichedSpace(V, [rk], quadrature=dmf.subcell_rule("triangle", 4, 4))
    assert rk.integration == "gauss"
    rk = dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 18), order=2)
    W = dmf.EnrichedSpace(V, [rk])
    assert not any(len(b) == 4 for b in W.quadrature_batches(W.cells, smoothing=True))


def test_projected_needs_straight_simplices():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4, mesh.CellType.quadrilateral)
    V = fem.functionspace(msh, ("Lagrange", 1))
    with pytest.raises(NotImplementedError, match="straight simplices"):
        dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 4), integration="projected")])


def test_quadratic_patch_test_is_exact_on_tetrahedra():
    # P1 tets + quadratic RK, lattice of spacing 1/4, u quadratic, Dirichlet on the whole
    # boundary (Nitsche on the enrichment). Measured: default (projected) H1 4.3e-13, L2 1.2e-14;
    # Gauss (8 sub-tets x 14 points) H1 2.8e-4, L2 2.2e-5.
    msh = mesh.create_unit_cube(MPI.COMM_WORLD, 4, 4, 4, mesh.CellType.tetrahedron)
    V = fem.functionspace(msh, ("Lagrange", 1))

    def uq(x):
        return (1 + x[0] + 2 * x[1] + x[0] ** 2 - x[0] * x[1] + 0.5 * x[1] ** 2
                + 0.3 * x[2] ** 2 - 0.4 * x[0] * x[2])

    def gq(x):
        return np.stack([1 + 2 * x[0] - x[1] - 0.4 * x[2], 2 - x[0] + x[1],
                         0.6 * x[2] - 0.4 * x[0]])

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = -ufl.div(ufl.grad(uq(ufl.SpatialCoordinate(msh)))) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(uq)
    msh.topology.create_connectivity(2, 3)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(
        V, 2, mesh.exterior_facet_indices(msh.topology)))
    rk = dmf.RKEnrichment(dmf.sprinkle(msh, 0.25), order=2)
    W = dmf.EnrichedSpace(V, [rk])
    assert rk.integration == "projected"
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="pt3_",
                           petsc_options=DIRECT, dirichlet_values=[uq]).solve()
    e = dmf.error_norms(uh, uq, gq)
    print("tets, projected: H1", e["H1_semi"], "L2", e["L2"])
    assert e["H1_semi"] < 1e-11 * e["H1_semi_exact"] and e["L2"] < 1e-11 * e["L2_exact"]


def test_cubic_rk_rates_with_quadratic_projected_gradients():
    # P1 + cubic RK (support 3.5, jitter 0.3): gradients projected onto P2, 6 cell points,
    # 3 per interior facet. Measured, n = 8, 16, 32: H1 2.90, 2.82 / L2 4.07, 3.71 (optimal 3 /
    # 4); the default Gauss rule (16 sub-triangles) is quadrature-limited there: H1 2.85,
    # 1.83 / L2 4.02, 2.80, its n = 32 H1 error 2.1x the projected one.
    from manufactured import grad_exact, poisson, rates, u_exact

    errs = [dmf.error_norms(poisson(n, order=3, support=3.5, jitter=0.3)[1], u_exact, grad_exact)
            for n in (8, 16, 32)]
    r_h1, r_l2 = rates(errs, "H1_semi"), rates(errs, "L2")
    print("P1 + RK3, projected: H1", r_h1, "L2", r_l2)
    assert r_h1.min() >= 2.7 and r_l2.min() >= 3.6


def test_particles_finer_than_the_cells_take_projected_sub_triangles():
    """Particles at half the mesh size (diameter / spacing 2.8 > PROJECTED_RATIO): 2 x 2
    sub-triangles per cell, one projection each. Measured (Poisson, jitter 0.3, n = 8, 16, 32):
    H1 4.20e-3, 1.08e-3, 2.66e-4 (rates 1.96, 2.02); the Gauss rule stalls there (4.35e-3,
    1.87e-3, 1.05e-3: 1.22, 0.84). The quadratic patch test stays exact (1e-13)."""
    from manufactured import dirichlet_square, grad_exact, rates, u_exact

    rk, e = _patch(mesh.CellType.triangle, "auto", per_cell=2)
    batches = [b for b in rk.cell_rules(rk.cells) if len(b) == 4]
    assert {len(b[1]) for b in batches} == {4 * 6}  # 4 sub-triangles of 6 points everywhere
    assert e["H1_semi"] < 1e-11 * e["H1_semi_exact"] and e["L2"] < 1e-11 * e["L2_exact"]

    def run(n, integration):
        msh, V, a, L, _, bc = dirichlet_square(n)
        rk = dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / (2 * n), jitter=0.3, seed=3), order=2,
                              integration=integration)
        uh = dmf.LinearProblem(a, L, dmf.EnrichedSpace(V, [rk]), bcs=[bc],
                               petsc_options_prefix="psub_", petsc_options=DIRECT,
                               dirichlet_values=[u_exact]).solve()
        return dmf.error_norms(uh, u_exact, grad_exact)

    proj = [run(n, "auto") for n in (8, 16, 32)]
    gauss = run(32, "gauss")
    r = rates(proj, "H1_semi")
    print("particles h/2, projected sub-triangles: H1 rates", r, "Gauss / projected at n = 32",
          gauss["H1_semi"] / proj[-1]["H1_semi"])
    assert r.min() >= 1.9
    assert gauss["H1_semi"] > 3.0 * proj[-1]["H1_semi"]


def test_values_only_tables_equal_the_values_of_the_full_tables():
    """``W.tabulate(..., derivatives=0)`` (the projected rule's only tabulation: no RK gradient)
    gives the values of the full tabulation, on a partial jittered cloud (blend ramp) combined
    with a PU enrichment that has no values-only path; and the projected tables built from one
    values-only call equal the projection applied to the full tables at the same points."""
    from dolfinx_meshfree.geometry import cell_geometry
    from dolfinx_meshfree.quadrature.smoothing import projected_tables

    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    parts = dmf.sprinkle(msh, 1.0 / 8, where=lambda x: x[0] < 0.6, jitter=0.3, seed=5)
    rk = dmf.RKEnrichment(parts, order=2, support=2.5)
    pu = dmf.PUEnrichment([ufl.sin(3 * x[0]) * x[1]], where=lambda x: x[1] > 0.5)
    W = dmf.EnrichedSpace(V, [rk, pu])
    checked = 0
    for c, X, _, *sm in W.quadrature_batches(W.cells, smoothing=True):
        full = W.tabulate(c, X)
        vals = W.tabulate(c, X, derivatives=0)
        assert vals.dpsi is None and vals.stacked().shape[2] == 1
        np.testing.assert_array_equal(vals.dofs, full.dofs)
        assert np.abs(vals.psi - full.psi).max() <= 1e-14 * max(1.0, np.abs(full.psi).max())
        if sm and len(sm[0]) == 3:  # projected: one values-only call at points and contours
            Xe, Wn, Wi = sm[0]
            _, SE, dofs = projected_tables(V, W, c, X, Xe, Wn, Wi)
            K = cell_geometry(msh, c, X[:1])[3][:, 0]
            G = (np.matmul(Wn, W.tabulate(c, Xe).psi) + np.matmul(Wi, full.psi)).reshape(
                len(c), len(X), 2, -1)
            ref = np.einsum("cji,cqjk->cqik", K, G)
            np.testing.assert_array_equal(dofs, full.dofs)
            assert np.abs(SE[:, :, 1:] - ref).max() <= 1e-11 * np.abs(ref).max()
            checked += len(c)
    assert MPI.COMM_WORLD.allreduce(checked) > 0
    with pytest.raises(ValueError, match="derivatives must be 0"):
        W.tabulate(W.cells[:1], np.array([[0.2, 0.2]]), derivatives=2)


@pytest.mark.parametrize("case", ["triangles", "sub-triangles", "tetrahedra"])
def test_reference_maps_project_polynomial_gradients_exactly(case):
    """The projection is made once on the reference cell per kind of batch and mapped by K^T
    (module docstring of quadrature/projection.py: affine cells commute with it). For u of
    degree k + 1, grad u lies in P_k^d, so its projection is grad u itself: checked at every
    point of every cell of a jittered mesh, interior and boundary patterns (each batch kind)."""
    from dolfinx_meshfree.geometry import cell_geometry, push_forward
    from dolfinx_meshfree.quadrature.projection import projected_degree, projected_rules

    comm = MPI.COMM_WORLD
    if case == "tetrahedra":
        msh = mesh.create_unit_cube(comm, 3, 3, 3, mesh.CellType.tetrahedron)
    else:
        msh = mesh.create_unit_square(comm, 6, 6, diagonal=mesh.DiagonalType.crossed)
    x = msh.geometry.x
    rng = np.random.default_rng(2)
    inner = np.all((x > 1e-12) & (x < 1 - 1e-12), axis=1)  # keep the boundary straight
    shift = rng.uniform(-0.04, 0.04, x[inner].shape)
    shift[:, msh.geometry.dim:] = 0.0
    x[inner] += shift
    cells = np.arange(msh.topology.index_map(msh.topology.dim).size_local, dtype=np.int32)
    order = 3
    k = projected_degree(order)
    sub = np.full(len(cells), 2 if case == "sub-triangles" else 1)
    batches = projected_rules(msh, cells, order, sub, 2 if case == "sub-triangles" else 1)
    assert sum(len(b[0]) for b in batches) == len(cells)
    assert len(batches) >= 2  # interior cells and the boundary patterns
    d = msh.geometry.dim
    c0 = rng.uniform(-1.0, 1.0, (d, d, d))

    def u(p):  # a polynomial of degree k + 1 = 3 (k = 2 for cubic RK)
        q = p - 0.5
        return np.einsum("...i,...j,...k,ijk->...", q, q, q, c0) + np.sin(1.0) * q[..., 0]

    def grad_u(p):
        q = p - 0.5
        g = (np.einsum("...j,...k,ijk->...i", q, q, c0) + np.einsum("...i,...k,ijk->...j", q, q, c0)
             + np.einsum("...i,...j,ijk->...k", q, q, c0))
        g[..., 0] += np.sin(1.0)
        return g

    err = 0.0
    for bc, X, _, (Xe, Wn, Wi) in batches:
        assert k == 2
        vals = u(push_forward(msh, bc, np.concatenate([X, Xe])))
        G = np.concatenate([Wi, Wn], axis=1) @ vals[..., None]
        K = cell_geometry(msh, bc, X[:1])[3][:, 0]
        proj = np.einsum("cji,cqj->cqi", K, G.reshape(len(bc), len(X), d))
        exact = grad_u(push_forward(msh, bc, X))
        err = max(err, np.abs(proj - exact).max())
    print(case, "max |Pi grad u - grad u| =", err)
    assert err < 1e-11


@pytest.mark.parametrize("vector", [False, True])
def test_ds_over_the_whole_boundary_is_dropped_on_dirichlet_facets(vector):
    """A ``ds`` term written over the whole boundary (as dolfinx users may: FE test functions
    vanish on Γ_D) acts on the enrichment only where it is not Dirichlet, per component: the
    Nitsche term already carries the flux there. Quadratic patch test, P1 + quadratic RK,
    jitter 0.3: exact to round-off (measured 2.6e-14 scalar, 1.1e-13 vector, relative H1;
    before, counted twice on Γ_D: 3.3e-2 and 5.5e-2).
    Vector case: u_x given on x = 0 only (a roller: u_y is free there), u given on y = 0 and
    y = 1, the traction σ n on the whole boundary."""
    comm = MPI.COMM_WORLD
    msh = mesh.create_unit_square(comm, 8, 8)
    x = ufl.SpatialCoordinate(msh)
    msh.topology.create_connectivity(1, 2)
    bf = mesh.exterior_facet_indices(msh.topology)
    mid = mesh.compute_midpoints(msh, 1, bf)
    nrm = ufl.FacetNormal(msh)
    parts = dmf.sprinkle(msh, spacing=1.0 / 8, jitter=0.3, seed=4)
    if not vector:
        def uq(x):
            return 1 + x[0] + 2 * x[1] + x[0] ** 2 - x[0] * x[1] + 0.5 * x[1] ** 2

        def gq(x):
            return np.stack([1 + 2 * x[0] - x[1], 2 - x[0] + x[1]])

        V = fem.functionspace(msh, ("Lagrange", 1))
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
        ue = uq(x)
        L = -ufl.div(ufl.grad(ue)) * v * ufl.dx + ufl.dot(ufl.grad(ue), nrm) * v * ufl.ds
        g = fem.Function(V)
        g.interpolate(uq)
        bcs = [fem.dirichletbc(g, fem.locate_dofs_topological(
            V, 1, bf[~np.isclose(mid[:, 0], 1.0)]))]
    else:
        def uq(x):
            return np.stack([0.1 + x[0] ** 2 - 0.5 * x[0] * x[1], 0.2 * x[1] + x[0] * x[1]
                             + 0.3 * x[1] ** 2])

        def gq(x):
            z = np.zeros_like(x[0])
            return np.stack([2 * x[0] - 0.5 * x[1], -0.5 * x[0] + z, x[1] + z,
                             0.2 + x[0] + 0.6 * x[1]]).reshape(2, 2, -1)

        V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

        def sigma(w):
            e = ufl.sym(ufl.grad(w))
            return 2.0 * e + 1.5 * ufl.tr(e) * ufl.Identity(2)

        ue = ufl.as_vector([0.1 + x[0] ** 2 - 0.5 * x[0] * x[1],
                            0.2 * x[1] + x[0] * x[1] + 0.3 * x[1] ** 2])
        a = ufl.inner(sigma(u), ufl.grad(v)) * ufl.dx
        L = (ufl.inner(-ufl.div(sigma(ue)), v) * ufl.dx
             + ufl.inner(sigma(ue) * nrm, v) * ufl.ds)
        g = fem.Function(V)
        g.interpolate(uq)
        tb = bf[np.isclose(mid[:, 1], 0.0) | np.isclose(mid[:, 1], 1.0)]
        left = bf[np.isclose(mid[:, 0], 0.0)]
        Vx, _ = V.sub(0).collapse()
        gx = fem.Function(Vx)
        gx.interpolate(lambda x: uq(x)[0])
        dx_ = fem.locate_dofs_topological((V.sub(0), Vx), 1, left)
        bcs = [fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, tb)),
               fem.dirichletbc(gx, dx_, V.sub(0))]
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2, support=2.5)])
    uh = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="dsw_",
                           petsc_options=DIRECT).solve()
    e = dmf.error_norms(uh, uq, gq)
    print("vector" if vector else "scalar", "H1", e["H1_semi"] / e["H1_semi_exact"])
    assert e["H1_semi"] < 1e-11 * e["H1_semi_exact"] and e["L2"] < 1e-11 * e["L2_exact"]


def _band_space(n):
    """P1 on the n x n unit square enriched by order-2 RK particles (spacing h/2, jitter 0.2,
    seed 2) in the band |r - 0.7| < 0.2 around (-0.05, -0.05): demo_poisson_layer.py's cloud."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))

    def band(x):
        return np.abs(np.hypot(x[0] + 0.05, x[1] + 0.05) - 0.7) < 0.2

    particles = dmf.sprinkle(msh, 1.0 / (2 * n), where=band, jitter=0.2, seed=2)
    rk = dmf.RKEnrichment(particles, order=2, kernel="cubic_spline", support=2.5)
    return V, dmf.EnrichedSpace(V, [rk]), rk


def test_partial_cloud_is_regular_at_every_projected_rule_point(monkeypatch):
    """At the edge of a partial cloud the blended cells are also tested at the points the
    projected rules use (`reference_points`: 1 and 2 x 2 sub-triangles, interior and contour
    points), not only at the nodes, the Gauss points and a degree-4 lattice: here
    (demo_poisson_layer's band at n = 96) a contour point of an edge cell was singular with
    the lattice test alone, and the default assembly raised SingularMomentMatrixError. Every
    active cell now tabulates at all those points."""
    from dolfinx_meshfree.enrichments import rk_ramp
    from dolfinx_meshfree.quadrature.projection import reference_points
    from dolfinx_meshfree.rk.moments import SingularMomentMatrixError

    X = reference_points("triangle", 2)
    _, W, rk = _band_space(96)
    t = W.tabulate(rk.cells, X, derivatives=0)  # raises if any point is singular
    assert np.isfinite(t.psi).all()
    if MPI.COMM_WORLD.size > 1:
        return
    # the check can fail: without the projected rules' points the same cloud keeps a cell
    # that is singular at one of them
    monkeypatch.setattr(rk_ramp, "reference_points", lambda *a: np.zeros((0, 2)))
    _, W, rk = _band_space(96)
    with pytest.raises(SingularMomentMatrixError):
        W.tabulate(rk.cells, X, derivatives=0)
