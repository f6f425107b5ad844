"""Tests of dolfinx_meshfree.geometry and dolfinx_meshfree.quadrature.

Reference values: dolfinx's own ``Function.eval`` and ``fem.Expression`` (same FE function, so
agreement to rounding is expected), exact monomial integrals on the reference cells, and
closed-form boundary integrals on the unit square/cube.
"""

from __future__ import annotations

import itertools
import math

from mpi4py import MPI

import numpy as np
import pytest

import basix
import dolfinx_meshfree  # noqa: F401  (sets up the dolfinx wheel before dolfinx is imported)
import ufl
from dolfinx import fem, mesh
from dolfinx import geometry as dgeom
from dolfinx_meshfree import geometry as G
from dolfinx_meshfree.quadrature import rules as Q

COMM = MPI.COMM_WORLD


def _perturb(msh, amp):
    """Move interior nodes so that quads/hexes become non-affine (boundary stays put)."""
    x = msh.geometry.x
    gdim = msh.geometry.dim
    interior = np.all((x[:, :gdim] > 1e-12) & (x[:, :gdim] < 1 - 1e-12), axis=1)
    # deterministic smooth perturbation (a function of position: same on all ranks)
    s = np.sin(7.0 * x[:, 0] + 3.0 * x[:, 1] + 5.0 * x[:, 2])
    c = np.cos(4.0 * x[:, 0] - 6.0 * x[:, 1] + 2.0 * x[:, 2])
    x[interior, 0] += amp * s[interior]
    x[interior, 1] += amp * c[interior]
    if gdim == 3:
        x[interior, 2] += amp * s[interior] * c[interior]
    return msh


def _mesh(kind):
    if kind == "tri":
        return mesh.create_unit_square(COMM, 5, 4)
    if kind == "quad":
        return _perturb(mesh.create_unit_square(COMM, 5, 4, mesh.CellType.quadrilateral), 0.04)
    if kind == "tet":
        return mesh.create_unit_cube(COMM, 3, 2, 2)
    if kind == "hex":
        return _perturb(mesh.create_unit_cube(COMM, 3, 2, 2, mesh.CellType.hexahedron), 0.04)
    raise ValueError(kind)


def _owned(msh):
    return np.arange(msh.topology.index_map(msh.topology.dim).size_local, dtype=np.int32)


def _fe_function(msh, degree):
    V = fem.functionspace(msh, ("Lagrange", degree))
    u = fem.Function(V)
    u.interpolate(lambda x: np.sin(2 * x[0]) * np.cos(3 * x[1]) + x[2] ** 2 + x[0] * x[1])
    return V, u


@pytest.mark.parametrize("kind", ["tri", "quad", "tet", "hex"])
@pytest.mark.parametrize("degree", [1, 2])
def test_tabulate_basis_matches_dolfinx(kind, degree):
    """N·u_dofs == Function.eval and dN·u_dofs == Expression(grad u), to rounding."""
    msh = _mesh(kind)
    tdim = msh.topology.dim
    V, u = _fe_function(msh, degree)
    cells = _owned(msh)
    rule = Q.gauss(msh.basix_cell(), 3)
    x, _, detJ, K = G.cell_geometry(msh, cells, rule.points)
    N, dN = G.tabulate_basis(V, cells, rule.points, K)
    ud = u.x.array[V.dofmap.list[cells]]
    uq = np.einsum("cqk,ck->cq", N, ud)
    gq = np.einsum("cqkd,ck->cqd", dN, ud)
    # reference 1: Function.eval at the physical points
    x3 = np.zeros((x.shape[0] * x.shape[1], 3))
    x3[:, : msh.geometry.dim] = x.reshape(-1, msh.geometry.dim)
    ue = u.eval(x3, np.repeat(cells, rule.num_points)).reshape(uq.shape)
    assert np.abs(uq - ue).max() < 1e-12
    # reference 2: dolfinx Expression of grad(u) at the same reference points
    ge = fem.Expression(ufl.grad(u), rule.points, comm=msh.comm).eval(msh, cells)
    assert np.abs(gq - ge.reshape(gq.shape)).max() < 1e-11
    # reference 3: the quadrature points agree with Expression(SpatialCoordinate)
    xe = fem.Expression(ufl.SpatialCoordinate(msh), rule.points, comm=msh.comm).eval(msh, cells)
    assert np.abs(x - xe.reshape(x.shape)).max() < 1e-14
    # volume of the unit square/cube: sum_q w_q |det J| summed over all owned cells = 1
    vol = msh.comm.allreduce(float(np.sum(detJ @ rule.weights)))
    assert abs(vol - 1.0) < 1e-12
    # per-cell reference points (nc, nq, tdim) give the same as Function.eval
    rng = np.random.default_rng(1)
    Xc = rng.random((len(cells), 2, tdim))
    if kind in ("tri", "tet"):
        Xc /= Xc.sum(axis=-1, keepdims=True) + rng.random((len(cells), 2, 1))
    xc, _, _, _ = G.cell_geometry(msh, cells, Xc)
    Nc, _ = G.tabulate_basis(V, cells, Xc)
    x3 = np.zeros((xc.shape[0] * 2, 3))
    x3[:, : msh.geometry.dim] = xc.reshape(-1, msh.geometry.dim)
    ue = u.eval(x3, np.repeat(cells, 2)).reshape(len(cells), 2)
    assert np.abs(np.einsum("cqk,ck->cq", Nc, ud) - ue).max() < 1e-12


def test_tabulate_basis_blocked_space():
    """Blocked spaces tabulate the scalar sub-element (ndofs = scalar dofs per cell)."""
    msh = _mesh("tri")
    V = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    N, dN = G.tabulate_basis(V, _owned(msh), Q.gauss("triangle", 2).points)
    assert N.shape[-1] == 6 and dN.shape[-2:] == (6, 2)
    # partition of unity of the scalar basis; gradients sum to zero
    assert np.abs(N.sum(-1) - 1).max() < 1e-13 and np.abs(dN.sum(-2)).max() < 1e-10


@pytest.mark.parametrize("kind", ["tri", "quad", "tet", "hex"])
def test_pull_back_push_forward_identity(kind):
    """pull_back(F_T(X)) == X (one Newton step on affine cells, converged on non-affine)."""
    msh = _mesh(kind)
    tdim = msh.topology.dim
    cells = _owned(msh)
    rng = np.random.default_rng(3)
    X = rng.random((len(cells), 1, tdim)) * (0.3 if kind in ("tri", "tet") else 1.0)
    x = G.cell_geometry(msh, cells, X)[0][:, 0]
    Xb = G.pull_back(msh, x, cells)
    assert np.abs(Xb - X[:, 0]).max() < 1e-12


@pytest.mark.parametrize("kind", ["tri", "quad", "tet", "hex"])
def test_locate(kind):
    """locate returns a cell that contains the point (dolfinx GJK agrees) and -1 outside."""
    msh = _mesh(kind)
    gdim = msh.geometry.dim
    rng = np.random.default_rng(5)
    pts = rng.random((300, gdim))
    pts = np.vstack([pts, 1.0 + 0.1 + rng.random((5, gdim)), np.full((1, gdim), -0.01)])
    cells = G.locate(msh, pts)
    x3 = np.zeros((len(pts), 3))
    x3[:, :gdim] = pts
    tree = dgeom.bb_tree(msh, msh.topology.dim)
    coll = dgeom.compute_colliding_cells(msh, dgeom.compute_collisions_points(tree, x3), x3)
    for i in range(len(pts)):  # test loop (reference), not library code
        links = coll.links(i)
        if len(links) == 0:
            assert cells[i] == -1
        else:
            assert cells[i] in links
    assert np.all(cells[-6:] == -1)
    # with a (wrong) hint the result is still a containing cell; a right hint is kept
    found = np.flatnonzero(cells >= 0)
    c2 = G.locate(msh, pts[found], cells_hint=np.zeros(len(found), np.int32))
    X = G.pull_back(msh, pts[found], c2)
    assert np.all(G.inside_reference(msh.basix_cell(), X, 1e-9))
    assert np.array_equal(G.locate(msh, pts[found], cells_hint=cells[found]), cells[found])


def test_cell_sizes():
    """Unit square 4x4 triangles: h = sqrt(2)/4, |T| = 1/32; perturbed quads sum to 1."""
    msh = mesh.create_unit_square(COMM, 4, 4)
    c = _owned(msh)
    assert np.allclose(G.cell_diameters(msh, c), np.sqrt(2) / 4, atol=1e-14)
    assert np.allclose(G.cell_volumes(msh, c), 1 / 32, atol=1e-15)
    for kind in ("quad", "hex"):
        m = _mesh(kind)
        assert abs(COMM.allreduce(G.cell_volumes(m, _owned(m)).sum()) - 1) < 1e-13


def _exact_monomial(cell, a):
    """Integral of X^a over the reference cell: prod 1/(a_i+1) (boxes), a!/(|a|+d)! (simplex)."""
    if cell in ("interval", "quadrilateral", "hexahedron"):
        return float(np.prod([1.0 / (ai + 1) for ai in a]))
    d = len(a)
    return math.prod(math.factorial(ai) for ai in a) / math.factorial(sum(a) + d)


@pytest.mark.parametrize("cell,tdim", [("interval", 1), ("triangle", 2), ("quadrilateral", 2),
                                       ("tetrahedron", 3), ("hexahedron", 3)])
@pytest.mark.parametrize("degree,subdivisions", [(1, 3), (3, 2), (4, 4), (5, 3)])
def test_subcell_rule_exact(cell, tdim, degree, subdivisions):
    """Composite rule: exact for all monomials of total degree <= degree; weights sum to |T^|."""
    r = Q.subcell_rule(cell, degree, subdivisions)
    assert r.points.shape == (subdivisions**tdim * Q.gauss(cell, degree).num_points, tdim)
    assert abs(r.weights.sum() - basix.cell.volume(Q.to_basix_cell(cell))) < 1e-14
    assert np.all(G.inside_reference(Q.to_basix_cell(cell), r.points, 1e-14))
    for a in itertools.product(range(degree + 1), repeat=tdim):
        if sum(a) > degree:
            continue
        val = r.weights @ np.prod(r.points ** np.array(a), axis=1)
        assert abs(val - _exact_monomial(cell, a)) < 1e-13, a


def test_rule_helpers():
    import dolfinx

    assert Q.gauss(dolfinx.mesh.CellType.triangle, 2).points.shape[1] == 2
    assert Q.facet_rule("tetrahedron", 2).points.shape[1] == 2
    assert Q.facet_rule("hexahedron", 3, 2).subdivisions == 2
    assert Q.facet_rule("triangle", 2, 3).points.shape[1] == 1
    for c in ("triangle", "quadrilateral", "tetrahedron", "hexahedron"):
        r = Q.enriched_rule(c, 1)
        assert abs(r.weights.sum() - basix.cell.volume(Q.to_basix_cell(c))) < 1e-14


def _boundary_pairs(msh):
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    msh.topology.create_connectivity(tdim, tdim - 1)
    facets = mesh.exterior_facet_indices(msh.topology)
    pairs = fem.compute_integration_domains(fem.IntegralType.exterior_facet, msh.topology,
                                            facets)
    pairs = np.asarray(pairs).reshape(-1, 2)
    return pairs[:, 0], pairs[:, 1]


@pytest.mark.parametrize("kind", ["tri", "quad", "tet", "hex"])
def test_facet_geometry(kind):
    """Boundary of the unit square/cube: area 4 (6); ∫ x·n ds = d |Ω| (divergence theorem);
    normals are the outward axis normals; ∫_∂Ω x² + y³ ds = 19/6 on the unit square."""
    msh = _mesh(kind)
    tdim = msh.topology.dim
    cells, lf = _boundary_pairs(msh)
    r = Q.facet_rule(msh.basix_cell(), 4)
    X, x, ds, n = G.facet_geometry(msh, cells, lf, r.points)
    # reference points lie on the boundary of the reference cell
    assert np.all(G.inside_reference(msh.basix_cell(), X, 1e-14))
    area = COMM.allreduce(float(np.sum(ds @ r.weights)))
    assert abs(area - (4.0 if tdim == 2 else 6.0)) < 1e-12
    xn = COMM.allreduce(float(np.einsum("cq,q,cqd,cqd->", ds, r.weights, x, n)))
    assert abs(xn - tdim * 1.0) < 1e-12
    # outward: on the unit box boundary n = ±e_i with the sign of (x_i - 1/2)
    dev = np.abs(n - np.sign(x - 0.5) * (np.abs(np.abs(x - 0.5) - 0.5) < 1e-12)).max()
    assert dev < 1e-12
    if tdim == 2:
        f = x[..., 0] ** 2 + x[..., 1] ** 3
        val = COMM.allreduce(float(np.einsum("cq,q,cq->", ds, r.weights, f)))
        assert abs(val - 19.0 / 6.0) < 1e-12


def test_points_outside_error_message():
    e = G.PointsOutsideMeshError(3, [[2.0, 0.0], [3.0, 1.0]])
    s = str(e)
    assert "3 point(s)" in s and "(2, 0)" in s and "bounding box" in s and "Fix" in s
    assert isinstance(e, ValueError)


@pytest.mark.parametrize("dim", [2, 3])
def test_simplex_squared_distance_exact(dim):
    # exact distance = min over the simplex; checked against a dense barycentric sampling
    # (upper bound, resolution 1/40) and against dolfinx's GJK, which at lattice points in 3D
    # overestimates some distances (measured: 60 of 20 000 pairs, by up to 6.6), which dropped
    # RK functions from tetrahedra they touch
    msh = (mesh.create_unit_cube(MPI.COMM_SELF, 3, 3, 3) if dim == 3
           else mesh.create_unit_square(MPI.COMM_SELF, 4, 4))
    rng = np.random.default_rng(1)
    nc = msh.topology.index_map(dim).size_local
    cells = rng.integers(0, nc, 300).astype(np.int32)
    pts = np.zeros((300, 3))
    pts[:, :dim] = np.round((rng.random((300, dim)) * 1.4 - 0.2) * 6) / 6  # lattice points
    d2 = G.simplex_squared_distance(msh, cells, pts)
    k = 40
    grid = np.array([c for c in np.ndindex(*(k + 1,) * dim) if sum(c) <= k], float) / k
    lam = np.concatenate([1 - grid.sum(axis=1, keepdims=True), grid], axis=1)
    v = G.cell_node_coordinates(msh, cells)  # (n, d+1, gdim)
    samples = np.einsum("sj,njd->nsd", lam, v)
    smin = ((samples - pts[:, None, :dim]) ** 2).sum(axis=2).min(axis=1)
    diam = 1.0 / 3.0 if dim == 3 else 0.25
    assert np.all(d2 <= smin + 1e-14)
    assert np.all(np.sqrt(smin) - np.sqrt(d2) <= 2 * diam / k)
    gjk = dgeom.squared_distance(msh, dim, cells, np.ascontiguousarray(pts))
    assert np.all(d2 <= gjk + 1e-12)


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
def test_dof_coordinates_exact_at_vertices(degree, cell):
    """dof_coordinates: vertex dofs are the mesh vertices bit for bit (dolfinx's push-forward
    leaves round-off of the basix tables, e.g. -2.7e-18 for 0); other dofs as dolfinx."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 5, 4, cell)
    V = fem.functionspace(msh, ("Lagrange", degree))
    x = G.dof_coordinates(V)
    xd = V.tabulate_dof_coordinates()
    assert np.abs(x - xd).max() < 1e-15
    nv = 3 if cell == mesh.CellType.triangle else 4
    for i in range(nv):
        (d,) = V.dofmap.dof_layout.entity_dofs(0, i)
        vx = msh.geometry.x[msh.geometry.dofmaps[0][:, i]]
        assert np.array_equal(x[V.dofmap.list[:, d]], vx)


@pytest.mark.parametrize("dim", [2, 3])
def test_candidate_filter_equals_the_exact_distance_test(dim):
    # rk_dofs.filter_by_distance decides most pairs from the centroid distance (inside the
    # ball, or farther than the ball plus the cell's radius) and the rest exactly: the kept
    # candidates must be those of the exact point-simplex distance (jittered cloud, lattice)
    from dolfinx_meshfree.enrichments.rk_dofs import filter_by_distance, support_distances
    from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions

    msh = (mesh.create_unit_cube(MPI.COMM_SELF, 3, 3, 3) if dim == 3
           else mesh.create_unit_square(MPI.COMM_SELF, 6, 6))
    h = 1 / 3 if dim == 3 else 1 / 6
    for jitter in (0.0, 0.3):
        g = np.arange(-1, round(1 / h) + 2) * h
        x = np.stack(np.meshgrid(*[g] * dim, indexing="ij"), -1).reshape(-1, dim)
        x = x + jitter * h * (2 * np.random.default_rng(2).random(x.shape) - 1)
        rk = RKShapeFunctions(x, np.full(len(x), 2.5 * h), 2)
        nc = msh.topology.index_map(dim).size_local
        cells = np.arange(nc, dtype=np.int32)
        cand = np.broadcast_to(np.arange(len(x)), (nc, len(x))).copy()
        got = filter_by_distance(msh, rk, x, "circular", cells, cand)
        d2 = support_distances(msh, x, cells, cand)
        want = np.where(d2 < rk.radii[cand] ** 2, cand, -1)
        assert np.array_equal(got, want)


@pytest.mark.parametrize("case", ["intervals", "triangles", "tensor", "graded", "tetrahedra"])
def test_compiled_cell_candidates_equal_tree_search_and_exact_filter(case):
    """The compiled bucket search (rk/neighbours.simplex_candidates) gives every cell the
    particles of the tree search + exact filter (rk_dofs.filter_by_distance, numpy), as sets
    (ascending per cell), and both are the definition dist(x_I, T)^2 < rho_I^2 checked by brute
    force (geometry.simplex_squared_distance to every particle): jittered meshes, random
    clouds with varying radii (graded: 10x denser at one side), circular and tensor supports."""
    from dolfinx_meshfree.enrichments.rk_dofs import cell_candidates
    from dolfinx_meshfree.rk import compiled
    from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions

    rng = np.random.default_rng(7)
    comm = MPI.COMM_SELF
    if case == "intervals":
        msh, d, n = mesh.create_unit_interval(comm, 40), 1, 120
    elif case == "tetrahedra":
        msh, d, n = mesh.create_unit_cube(comm, 5, 5, 5), 3, 400
    else:
        msh, d, n = mesh.create_unit_square(comm, 12, 12), 2, 500
    x = msh.geometry.x
    inner = np.all((x[:, :d] > 1e-9) & (x[:, :d] < 1 - 1e-9), axis=1)
    x[inner, :d] += rng.uniform(-0.2, 0.2, (inner.sum(), d)) / (40 if d == 1 else 12 if d == 2
                                                               else 5)
    pts = rng.uniform(-0.05, 1.05, (n, d))
    if case == "graded":
        pts[:, 0] = pts[:, 0] ** 3
    h = n ** (-1.0 / d)
    radii = rng.uniform(1.5, 3.0, n) * h * (0.3 + pts[:, 0] if case == "graded" else 1.0)
    shape = "tensor" if case == "tensor" else "circular"
    rk = RKShapeFunctions(pts, radii, 1, shape=shape)
    sets = []
    for name in ("compiled", "numpy"):
        with compiled.backend(name):
            _, _, cand = cell_candidates(msh, rk, pts, shape)
        sets.append([set(r[r >= 0].tolist()) for r in cand])
        if name == "compiled":
            assert all(np.all(np.diff(r[r >= 0]) > 0) for r in cand)
    assert sets[0] == sets[1]
    rho = radii * (np.sqrt(d) if shape == "tensor" else 1.0)
    ncells = msh.topology.index_map(d).size_local
    for c in rng.choice(ncells, 8, replace=False):
        if d == 1:
            v = G.cell_node_coordinates(msh, [c])[0, :, 0]
            d2 = np.maximum(np.maximum(v.min() - pts[:, 0], pts[:, 0] - v.max()), 0.0) ** 2
        else:
            d2 = G.simplex_squared_distance(msh, np.full(n, c, dtype=np.int32), pts)
        assert sets[0][c] == set(np.flatnonzero(d2 < rho**2).tolist())
        assert len(sets[0][c]) > 0
