"""Boundary singular kernel method (seed section 3.3.4, eqs. 73-74) in the RK shape functions.

Particles flagged singular get the window phi_I (a_I / |x - x_I|)^p (eq. 73); the RK correction
(eqs. 30-31) is built on it. Theory (Sherman-Morrison on the moment matrix, rk.py docstring):

* Psi_J(x_I) = delta_IJ at every singular particle I, with
  |Psi_J(x_I + delta) - delta_IJ| = O(|delta|^min(1, p));
* the reproduction of all monomials of the order (eqs. 37-41) is kept, for values and
  gradients, also arbitrarily close to x_I;
* for order 0 the functions are eq. 74, the Shepard functions of the singular windows.

Equation numbers refer to Li & Liu (2002), /work/shared/seed/000_b63b139f360ec920.txt.
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np
import pytest

import basix
import dolfinx
import dolfinx_meshfree as dmf
from dolfinx import fem, mesh
from dolfinx_meshfree.rk.kernels import kernel_values
from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions, monomial_exponents


def grid(d: int, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(n+1)^d lattice points on [0, 1]^d, the boundary flags, and the spacing 1/n."""
    h = 1.0 / n
    g = np.arange(n + 1) * h
    pts = np.stack(np.meshgrid(*([g] * d), indexing="ij"), axis=-1).reshape(-1, d)
    onb = ((pts < 0.5 * h) | (pts > 1.0 - 0.5 * h)).any(axis=1)
    return pts, onb, h


def monomials(x: np.ndarray, exps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Monomials x^e (..., m) and their gradients (..., m, d)."""
    val = np.prod(x[..., None, :] ** exps, axis=-1)
    d = x.shape[-1]
    grad = np.zeros((*val.shape, d))
    for j in range(d):
        lower = exps.copy()
        lower[:, j] = np.maximum(lower[:, j] - 1, 0)
        grad[..., j] = exps[:, j] * np.prod(x[..., None, :] ** lower, axis=-1)
    return val, grad


def reproduction_errors(
    rk: RKShapeFunctions, x: np.ndarray, idx: np.ndarray, phi: np.ndarray, dphi: np.ndarray
) -> tuple[float, float]:
    """max |sum_I Psi_I x_I^e - x^e| and the same for the gradients (eqs. 38, 40)."""
    exps = monomial_exponents(rk.dim, rk.order)
    xi = rk.points[np.where(idx >= 0, idx, 0)]
    pj, _ = monomials(xi, exps)  # (..., k, m)
    pj = np.where((idx >= 0)[..., None], pj, 0.0)
    want, dwant = monomials(x, exps)
    got = np.einsum("...k,...km->...m", phi, pj)
    dgot = np.einsum("...kd,...km->...md", dphi, pj)
    return float(np.abs(got - want).max()), float(np.abs(dgot - dwant).max())


def kronecker_error(rk: RKShapeFunctions, x: np.ndarray, particle: int) -> float:
    """max_J |Psi_J(x) - delta_IJ| at one point."""
    idx, v = rk(x[None])
    return float(np.abs(v.phi[0] - (idx[0] == particle)).max())


def setup_cloud(d: int, order: int, p: float) -> tuple[RKShapeFunctions, int, np.ndarray, float]:
    """A lattice cloud with the boundary particles singular, a boundary particle and a direction
    into the domain."""
    n = 10 if d == 1 else 8
    pts, onb, h = grid(d, n)
    # 1D: support 3.5 h, so that the moment matrix without the end particle stays regular (the
    # Sherman-Morrison argument needs it; with exactly m particles in support the functions are
    # Lagrange polynomials, interpolating whatever the weights)
    rk = RKShapeFunctions(pts, (3.5 if d == 1 else 2.5) * h, order, singular=onb, singular_power=p)
    if d == 1:
        return rk, 0, np.array([1.0]), h  # the end x = 0
    i = int(np.flatnonzero(np.isclose(pts[:, 0], 0.0) & np.isclose(pts[:, 1], 3 * h))[0])
    return rk, i, np.array([0.8, 0.6]), h  # an edge particle, not a corner


# ----------------------------------------------------------------------------------------------
# RKShapeFunctions level
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("p", [2.0, 0.5])
def test_kronecker_rate(d, order, p):
    """|Psi_J(x_I + delta) - delta_IJ| = O(delta^min(1, p)) (rk.py docstring, Sherman-Morrison).

    Measured slopes over delta = 1e-9 h .. 1e-12 h: 1.0000 (p = 2) and 0.500-0.501 (p = 0.5)
    for d = 1, 2 and orders 1, 2 (over 1e-3 h .. 1e-6 h, p = 0.5 is still pre-asymptotic: 0.52
    .. 0.79); error at delta = 1e-12 h: 7e-13..1.8e-12 (p = 2), 7e-9..9e-7 (p = 0.5).
    """
    rk, i, e, h = setup_cloud(d, order, p)
    deltas = h * np.array([1e-9, 1e-10, 1e-11, 1e-12])
    errs = np.array([kronecker_error(rk, rk.points[i] + t * e, i) for t in deltas])
    rate = np.polyfit(np.log(deltas), np.log(errs), 1)[0]
    assert rate == pytest.approx(min(1.0, p), abs=0.02)
    assert errs[-1] < (5e-12 if p == 2.0 else 3e-6)
    # without the singular flags the functions are not interpolating (measured: 0.012-0.47)
    plain = RKShapeFunctions(rk.points, rk.radii, order)
    idx, v = plain(rk.points[i][None])
    assert np.abs(v.phi[0] - (idx[0] == i)).max() > 1e-2


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_exact_at_singular_particles(d, order):
    """At x = x_I the limit is evaluated: Psi_J(x_I) = delta_IJ exactly, finite gradients that
    still reproduce the gradients of the monomials (eq. 40), and no NaN anywhere.

    The gradient there is the limit of the gradients nearby (p = 2 gives smooth functions):
    measured |grad Psi(x_I) - grad Psi(x_I + 1e-8 h e)| <= 7e-8 relative to max |grad Psi|;
    gradient reproduction at x_I: <= 1.2e-12 (order 3, 2D), <= 6e-14 (orders <= 2).
    """
    n = 10 if d == 1 else 8
    pts, onb, h = grid(d, n)
    support = 3.5 if order == 3 else 2.5
    rk = RKShapeFunctions(pts, support * h, order, singular=onb)
    sing = np.flatnonzero(onb)
    idx, v = rk(pts[sing])
    assert np.isfinite(v.phi).all() and np.isfinite(v.dphi).all() and v.ok.all()
    assert np.array_equal(v.phi, (idx == sing[:, None]).astype(float))
    rep, drep = reproduction_errors(rk, pts[sing], idx, v.phi, v.dphi)
    assert rep < 1e-12 and drep < 1e-11
    # continuity of the gradient at the particle (limit formula vs the regular path)
    e = np.full(d, 1.0 / np.sqrt(d))
    xn = np.clip(pts[sing] + 1e-8 * h * np.where(pts[sing] < 0.5, e, -e), 0.0, 1.0)
    idx2, v2 = rk(xn)
    assert np.array_equal(idx, idx2)
    scale = max(np.abs(v.dphi).max(), 1.0 / h)  # order 0: grad Psi(x_I) = 0
    assert np.abs(v.dphi - v2.dphi).max() < 1e-6 * scale


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_reproduction_near_singular_particles(d, order):
    """Eqs. 37-41 hold with singular particles, at generic points and at points 1e-1..1e-15
    support radii from a singular particle, for single points (basis centred on the nearest
    singular particle) and for groups sharing a candidate list (groups with a point closer than
    0.05 a_I are evaluated point by point). Measured (single points), values / gradients:
    orders 1-2 <= 7e-14 / 5e-13 (plain RK: 2e-15 / 1e-13), order 3 <= 1.1e-12 / 6.2e-12 (plain:
    4e-14 / 1e-12); no moment matrix is flagged ill-conditioned. These are rounding errors of
    the moment solve and vary with the CPU's BLAS kernels (order 3 measured 6e-13 on an Intel
    and 1.1e-12 on an AMD machine), so the tolerance is 10x the largest seen.
    """
    tol = 1e-12 if order < 3 else 1e-11
    n = 10 if d == 1 else 8
    pts, onb, h = grid(d, n)
    support = 3.5 if order == 3 else 2.5
    a = support * h
    rk = RKShapeFunctions(pts, a, order, singular=onb)
    rng = np.random.default_rng(7)
    generic = rng.uniform(0.0, 1.0, (200, d))
    sing = pts[onb]
    inward = np.where(sing < 0.5, 1.0, -1.0) / np.sqrt(d)
    zs = np.array([1e-1, 3e-2, 1e-2, 1e-4, 1e-6, 1e-9, 1e-12, 1e-15])
    near = (sing[:, None, :] + zs[None, :, None] * a * inward[:, None, :]).reshape(-1, d)
    x = np.concatenate([generic, near])
    idx, v = rk(x)
    assert v.ok.all() and np.isfinite(v.dphi).all()
    rep, drep = reproduction_errors(rk, x, idx, v.phi, v.dphi)
    assert rep < tol and drep < 10 * tol
    # groups: each singular particle with the points near it and a spread of cell-like points
    groups = np.concatenate(
        [near.reshape(len(sing), len(zs), d), sing[:, None, :] + inward[:, None, :] * h * 0.5],
        axis=1,
    )
    cand = rk.candidates(groups.mean(axis=1), np.ptp(groups, axis=1).max(axis=1) + 1e-12)
    vg = rk.evaluate(groups, cand, derivatives=1)
    rep, drep = reproduction_errors(
        rk, groups, np.broadcast_to(cand[:, None, :], vg.phi.shape), vg.phi, vg.dphi
    )
    assert vg.ok.all() and rep < tol and drep < 10 * tol


@pytest.mark.parametrize("d", [1, 2])
def test_order0_is_eq74(d):
    """Order 0 with singular particles is eq. 74 literally: Psi_I = phi~_I / sum_J phi~_J with
    the windows of eq. 73 (distance in support radii). Measured difference: 3.3e-16."""
    n = 10 if d == 1 else 8
    pts, onb, h = grid(d, n)
    a = 2.5 * h
    rk = RKShapeFunctions(pts, a, 0, singular=onb, singular_power=2.0)
    x = np.random.default_rng(3).uniform(0.0, 1.0, (100, d))
    idx, v = rk(x, derivatives=0)
    xi = pts[np.maximum(idx, 0)]
    w, _ = kernel_values("cubic_spline", "circular", x[:, None, :] - xi, a)
    z = np.linalg.norm(x[:, None, :] - xi, axis=2) / a
    wt = np.where(idx >= 0, np.where(onb[np.maximum(idx, 0)], w / z**2, w), 0.0)
    np.testing.assert_allclose(v.phi, wt / wt.sum(axis=1, keepdims=True), rtol=0, atol=1e-14)


@pytest.mark.parametrize("order", [1, 2])
def test_gradient_finite_differences(order):
    """grad Psi (product rule on eq. 73 + the RK derivative formula) against central
    differences with step 1e-6 h, at generic points and 1e-2 a from singular particles.
    Central differences err by O(step^2 |Psi'''|) + O(eps/step): measured max 3.6e-10 (order
    1), 4.9e-9 (order 2) relative to max |grad Psi| (8.6, 14.8)."""
    pts, onb, h = grid(2, 8)
    a = 2.5 * h
    rk = RKShapeFunctions(pts, a, order, singular=onb)
    rng = np.random.default_rng(11)
    sing = pts[onb]
    near = sing + 1e-2 * a * np.where(sing < 0.5, 1.0, -1.0) / np.sqrt(2.0)
    x = np.concatenate([rng.uniform(0.1 * h, 1 - 0.1 * h, (60, 2)), near])
    idx = rk.candidates(x, 2e-6 * h)
    step = 1e-6 * h
    v = rk.evaluate(x[:, None, :], idx, derivatives=1)
    scale = np.abs(v.dphi).max()
    for j in range(2):
        e = np.zeros(2)
        e[j] = step
        vp = rk.evaluate((x + e)[:, None, :], idx, derivatives=0).phi
        vm = rk.evaluate((x - e)[:, None, :], idx, derivatives=0).phi
        fd = (vp - vm) / (2 * step)
        assert np.abs(fd - v.dphi[..., j]).max() < 1e-6 * scale


def test_rk_errors():
    """Bad input names the problem and the fix."""
    pts, onb, h = grid(1, 10)
    with pytest.raises(ValueError, match="boolean array of shape"):
        RKShapeFunctions(pts, 2.5 * h, 1, singular=onb.astype(int))
    with pytest.raises(ValueError, match="singular_power"):
        RKShapeFunctions(pts, 2.5 * h, 1, singular=onb, singular_power=0.0)
    rk = RKShapeFunctions(pts, 2.5 * h, 1, singular=onb)
    with pytest.raises(NotImplementedError, match="derivatives=2"):  # on a singular particle
        rk(pts[:2], derivatives=2)
    rk = RKShapeFunctions(pts, 2.5 * h, 1, singular=onb, singular_power=1.0)
    idx, v = rk(pts[:1], derivatives=0)  # values exist at x_I for any p > 0 ...
    assert v.phi[0, idx[0] == 0] == 1.0
    with pytest.raises(ValueError, match="does not exist"):  # ... the gradient only for p > 1
        rk(pts[:1], derivatives=1)
    dup = np.concatenate([pts, pts[:1]])
    rk = RKShapeFunctions(dup, 2.5 * h, 1, singular=np.concatenate([onb, [True]]))
    with pytest.raises(ValueError, match="duplicate"):
        rk(pts[:1], derivatives=0)


# ----------------------------------------------------------------------------------------------
# space level (pure RK MeshfreeSpace), serial and under mpiexec -n 2
# ----------------------------------------------------------------------------------------------
def unit_square(n: int) -> tuple[mesh.Mesh, fem.FunctionSpace]:
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    msh.topology.create_connectivity(1, 2)
    return msh, fem.functionspace(msh, ("Lagrange", 1))


def gathered(comm: MPI.Comm, x: np.ndarray) -> np.ndarray:
    """All ranks' rows, sorted (test only: the 4n boundary particles)."""
    allx = np.concatenate(comm.allgather(x)).reshape(-1, x.shape[1])
    return allx[np.lexsort(allx.T[::-1])]


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("edges", ["all", "left"])
def test_space_singular_dofs(order, edges):
    """The singular dofs are exactly the lattice particles on the given facets: 4n for the whole
    boundary, n + 1 for the edge x = 0 (n = 8), on any number of ranks; owned and ghost copies
    agree; singular_dofs() and dof_coordinates() match."""
    n = 8
    msh, V = unit_square(n)
    comm = msh.comm
    if edges == "all":
        facets = mesh.exterior_facet_indices(msh.topology)
        on = lambda x: np.isclose(x, 0.0).any(axis=1) | np.isclose(x, 1.0).any(axis=1)  # noqa: E731
        expected = 4 * n
    else:
        facets = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 0.0))
        on = lambda x: np.isclose(x[:, 0], 0.0)  # noqa: E731
        expected = n + 1
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1.0 / n), V, order=order, singular_facets=facets)
    rk = W.enrichments[0]
    sd = rk.singular_dofs()
    x = rk.dof_coordinates()
    nown = rk.index_map.size_local
    assert rk.num_singular == expected
    assert comm.allreduce(int((sd < nown).sum())) == expected
    assert np.array_equal(np.sort(sd), np.flatnonzero(on(x)))  # exactly those, owned and ghost
    # the owners' flags reach the ghosts: scatter the owned flags forward and compare
    vec = dolfinx.la.vector(rk.index_map, 1)
    flag = np.zeros(nown + rk.index_map.num_ghosts)
    flag[sd] = 1.0
    vec.array[:nown] = flag[:nown]
    vec.scatter_forward()
    assert np.array_equal(vec.array, flag)
    # the global set is the analytic one (serial and parallel)
    g = np.arange(n + 1) / n
    lat = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    np.testing.assert_allclose(
        gathered(comm, x[sd[sd < nown]]),
        gathered(comm, lat[on(lat)]) if comm.rank == 0 else gathered(comm, np.zeros((0, 2))),
        atol=1e-14,
    )


@pytest.mark.parametrize("order", [1, 2])
def test_space_kronecker(order):
    """The enrichment functions tabulated by the space are Kronecker at the singular particles:
    at the cell vertices on the boundary (which are particles) Psi_J = delta_IJ exactly, and at
    a point delta h from the vertex inside the cell the error decays like delta (rate 1, theory
    min(1, p) for p = 2; measured slopes 1.000 / 0.999, errors 9.3e-4 / 1.5e-3 at delta =
    1e-3 for orders 1 / 2)."""
    n = 8
    msh, V = unit_square(n)
    comm = msh.comm
    facets = mesh.exterior_facet_indices(msh.topology)
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1.0 / n), V, order=order, singular_facets=facets)
    rk = W.enrichments[0]
    sd = rk.singular_dofs()
    xs = rk.dof_coordinates()[sd]
    cells = rk.cells
    Xv = basix.geometry(msh.basix_cell())
    xv = msh.geometry.x[msh.geometry.dofmaps[0][cells]][:, :, :2]
    # (cell, vertex) pairs on a singular particle
    dist = np.linalg.norm(xv[:, :, None, :] - xs[None, None], axis=3)
    c, vtx = np.nonzero(dist.min(axis=2) < 1e-12)
    target = sd[dist[c, vtx].argmin(axis=1)]
    assert comm.allreduce(len(c)) > 0
    errs = []
    for delta in (0.0, 1e-2, 1e-3, 1e-4):
        Xc = Xv[vtx] + delta * (Xv.mean(axis=0) - Xv[vtx])  # toward the centroid
        tab = rk.tabulate(cells[c], Xc[:, None, :])
        e = np.abs(tab.psi[:, 0, :] - (tab.dofs == target[:, None])).max(initial=0.0)
        assert np.isfinite(tab.dpsi).all()
        errs.append(comm.allreduce(e, op=MPI.MAX))
    assert errs[0] == 0.0
    rate = np.polyfit(np.log([1e-2, 1e-3, 1e-4]), np.log(errs[1:]), 1)[0]
    assert rate == pytest.approx(1.0, abs=0.05)
    assert errs[2] < 3e-3


def test_space_errors():
    """Clear errors: no particle on the facets; an FE layer with singular facets; p <= 1 in the
    space (gradients at the particles are needed)."""
    n = 8
    msh, V = unit_square(n)
    facets = mesh.exterior_facet_indices(msh.topology)
    inside = dmf.sprinkle(msh, 1.0 / n, where=lambda x: ((x > 1e-9) & (x < 1 - 1e-9)).all(axis=0))
    with pytest.raises(ValueError, match="jitter=0"):
        dmf.MeshfreeSpace(inside, V, order=1, singular_facets=facets)
    layer = dmf.boundary_layer(msh, facets, layers=1)
    with pytest.raises(ValueError, match="pure RK"):
        dmf.MeshfreeSpace(
            dmf.sprinkle(msh, 1.0 / n), V, fe_layer=layer, order=1, singular_facets=facets
        )
    with pytest.raises(ValueError, match="singular_power must be > 1"):
        dmf.MeshfreeSpace(
            dmf.sprinkle(msh, 1.0 / n), V, order=1, singular_facets=facets, singular_power=1.0
        )


@pytest.mark.parametrize("cell", ["tetrahedron", "hexahedron"])
def test_space_3d(cell):
    """3D unit cube, lattice 1/n (n = 4): the singular dofs are the (n+1)^3 - (n-1)^3 = 98
    boundary particles, and the tabulated functions are Kronecker at the cell vertices on the
    boundary (exactly: 0 error measured)."""
    n = 4
    msh = mesh.create_unit_cube(MPI.COMM_WORLD, n, n, n, getattr(mesh.CellType, cell))
    msh.topology.create_connectivity(2, 3)
    V = fem.functionspace(msh, ("Lagrange", 1))
    facets = mesh.exterior_facet_indices(msh.topology)
    W = dmf.MeshfreeSpace(
        dmf.sprinkle(msh, 1.0 / n), V, order=1, support=2.0, singular_facets=facets
    )
    rk = W.enrichments[0]
    sd = rk.singular_dofs()
    x = rk.dof_coordinates()
    assert rk.num_singular == (n + 1) ** 3 - (n - 1) ** 3
    onb = (np.isclose(x, 0.0) | np.isclose(x, 1.0)).any(axis=1)
    assert np.array_equal(np.sort(sd), np.flatnonzero(onb))
    cells = rk.cells
    Xv = basix.geometry(msh.basix_cell())
    tab = rk.tabulate(cells, Xv)
    xv = msh.geometry.x[msh.geometry.dofmaps[0][cells]]
    dist = np.linalg.norm(xv[:, :, None, :] - x[sd][None, None], axis=3)
    c, vtx = np.nonzero(dist.min(axis=2) < 1e-12)
    target = sd[dist[c, vtx].argmin(axis=1)]
    err = np.abs(tab.psi[c, vtx] - (tab.dofs[c] == target[:, None])).max(initial=0.0)
    assert msh.comm.allreduce(len(c)) > 0
    assert msh.comm.allreduce(err, op=MPI.MAX) == 0.0


def monomial_hessians(x: np.ndarray, exps: np.ndarray) -> np.ndarray:
    """Second derivatives d_j d_l x^e, shape (..., m, d, d)."""
    d = x.shape[-1]
    out = np.zeros((*x.shape[:-1], len(exps), d, d))
    for j in range(d):
        for l in range(d):
            e2 = exps.copy()
            c = e2[:, j].astype(float)
            e2[:, j] = np.maximum(e2[:, j] - 1, 0)
            c = c * e2[:, l]
            e2[:, l] = np.maximum(e2[:, l] - 1, 0)
            out[..., j, l] = c * np.prod(x[..., None, :] ** e2, axis=-1)
    return out


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_hessians(d, order):
    """Hessians with singular particles (product rule on eq. 73): the second derivatives of the
    monomials are reproduced (eq. 41) at generic points and 1e-1..1e-3 support radii from
    singular particles, they match central differences of the gradients (step 1e-6 h) at
    generic points, and closer than 1e-6 a_I they are refused. Measured: reproduction 2e-11 /
    9e-10 / 9e-9 for orders 1 / 2 / 3 (plain RK: 3e-13 / 7e-12 / 6e-11; the loss comes from the
    points at z = 1e-3), finite differences <= 6e-8 relative (plain: 3e-8)."""
    n = 10 if d == 1 else 8
    pts, onb, h = grid(d, n)
    support = 3.5 if order == 3 else 2.5
    a = support * h
    rk = RKShapeFunctions(pts, a, order, singular=onb)
    rng = np.random.default_rng(5)
    generic = rng.uniform(0.0, 1.0, (100, d))
    sing = pts[onb]
    inward = np.where(sing < 0.5, 1.0, -1.0) / np.sqrt(d)
    zs = np.array([1e-1, 1e-2, 1e-3])
    near = (sing[:, None, :] + zs[None, :, None] * a * inward[:, None, :]).reshape(-1, d)
    x = np.concatenate([generic, near])
    idx, v = rk(x, derivatives=2)
    assert v.ok.all() and np.isfinite(v.ddphi).all()
    exps = monomial_exponents(d, order)
    xi = pts[np.maximum(idx, 0)]
    pj = np.where((idx >= 0)[..., None], np.prod(xi[..., None, :] ** exps, axis=-1), 0.0)
    got = np.einsum("nkab,nkm->nmab", v.ddphi, pj)
    assert np.abs(got - monomial_hessians(x, exps)).max() < 1e-7
    step = 1e-6 * h
    g = generic
    cand = idx[: len(g)]
    scale = np.abs(v.ddphi[: len(g)]).max()
    for j in range(d):
        e = np.zeros(d)
        e[j] = step
        gp = rk.evaluate((g + e)[:, None, :], cand, 1).dphi[:, 0]
        gm = rk.evaluate((g - e)[:, None, :], cand, 1).dphi[:, 0]
        assert np.abs((gp - gm) / (2 * step) - v.ddphi[: len(g), ..., j]).max() < 1e-6 * scale
    with pytest.raises(NotImplementedError, match="1e-6 support radii"):
        rk(sing[:1] + 1e-7 * a * inward[:1], derivatives=2)
