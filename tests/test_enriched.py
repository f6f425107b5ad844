"""Enriched spaces: FE block identity, brute-force enrichment blocks, null space, reproduction.

Numbers asserted and where they come from:
- the FE-FE block is dolfinx's own matrix (same code path: round-off 0);
- the enrichment blocks equal a per-point loop written independently of the package's RK code
  (a plain RK of seed eqs. 27-31 with the cubic B-spline window; round-off);
- the null space has dimension dim(P_RK ∩ V_FE) x bs (nullspace.py; 3 for P1/Q1 + linear RK,
  4 for Q1 + quadratic RK, 3 for P1 + quadratic RK in 2D);
- the L2 projection of a polynomial of the RK order onto V + RK is exact (seed eq. 44).
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from manufactured import DIRECT

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx.fem.petsc import assemble_matrix

serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="dense serial check")


def _dense(A: PETSc.Mat) -> np.ndarray:
    return A.convert("dense", PETSc.Mat()).getDenseArray().copy()


def _poisson_forms(V, mass=0.0):
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    if mass:
        a = a + mass * u * v * ufl.dx
    return a, v * ufl.dx


@serial
def test_fe_block_is_dolfinx_matrix():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 6, 6)
    V = fem.functionspace(msh, ("Lagrange", 1))
    a, L = _poisson_forms(V)
    g = fem.Function(V)
    g.interpolate(lambda x: 1 + x[0] * x[1])
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(
        g, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    )
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 6, jitter=0.2), order=2)])
    prob = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="t1_")
    prob.assemble()
    A = _dense(prob.A)
    Afe = assemble_matrix(fem.form(a), bcs=[bc])
    Afe.assemble()
    nf = V.dofmap.index_map.size_local
    ref = _dense(Afe)
    assert np.abs(A[:nf, :nf] - ref).max() == 0.0
    # coupling rows/columns of Dirichlet dofs are zero (dolfinx's convention for the FE block)
    bcd = bc.dof_indices()[0]
    assert np.abs(A[bcd, nf:]).max() == 0.0 and np.abs(A[nf:, bcd]).max() == 0.0


def _p1_basis(xc, p):
    """P1 basis values and gradients at p in the triangle xc (3, 2), by barycentric algebra."""
    T = np.array([[1, 1, 1], [xc[0, 0], xc[1, 0], xc[2, 0]], [xc[0, 1], xc[1, 1], xc[2, 1]]])
    Ti = np.linalg.inv(T)
    lam = Ti @ np.array([1.0, p[0], p[1]])
    return lam, Ti[:, 1:]


def _cubic_spline(z):
    """The cubic B-spline window on z = r/a and dw/dz (its scale cancels in M^-1)."""
    w = np.where(z <= 0.5, 2 / 3 - 4 * z**2 + 4 * z**3, 4 / 3 * np.maximum(1 - z, 0) ** 3)
    dw = np.where(z <= 0.5, -8 * z + 12 * z**2, -4 * np.maximum(1 - z, 0) ** 2)
    return w, dw


def _plain_rk(xp, a, p):
    """Linear RK functions of seed eqs. 27-31 at one point p, for every particle, with gradients.

    Psi_I(p) = P(0)^T M^-1(p) P(p - x_I) w_I(p), M = sum_I P(p - x_I) P(p - x_I)^T w_I,
    P(y) = (1, y1, y2), w_I = w(|p - x_I| / a_I); equal volumes, so ΔV_I cancels. Gradients by
    the product rule with d(M^-1) = -M^-1 (dM) M^-1.
    """
    y = p - xp  # (N, 2)
    r = np.linalg.norm(y, axis=1)
    w, dwdz = _cubic_spline(r / a)
    dw = (dwdz / (a * np.where(r > 0, r, 1.0)))[:, None] * y  # (N, 2), 0 at r = 0 (w'(0) = 0)
    P = np.column_stack([np.ones(len(xp)), y])  # (N, 3)
    dP = np.zeros((2, len(xp), 3))
    dP[0, :, 1] = dP[1, :, 2] = 1.0
    M = np.einsum("ni,nj,n->ij", P, P, w)
    b = np.linalg.solve(M, np.array([1.0, 0.0, 0.0]))
    phi = P @ b * w
    dphi = np.zeros((len(xp), 2))
    for k in range(2):
        dM = (np.einsum("ni,nj,n->ij", dP[k], P, w) + np.einsum("ni,nj,n->ij", P, dP[k], w)
              + np.einsum("ni,nj,n->ij", P, P, dw[:, k]))
        db = -np.linalg.solve(M, dM @ b)
        dphi[:, k] = P @ db * w + dP[k] @ b * w + P @ b * dw[:, k]
    return phi, dphi


@serial
def test_enrichment_blocks_equal_brute_force_loop():
    # tiny problem: 2x2 P1 mesh, linear RK on a jittered lattice, a = grad.grad + u v, no bcs.
    # The reference uses only data of the package (particle positions and radii, the
    # enrichment-dof -> particle map, the quadrature rule of the space): the RK functions
    # (_plain_rk), the P1 basis, the hierarchical subtraction (eq. 77) and the contraction are
    # written here.
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 2, 2)
    V = fem.functionspace(msh, ("Lagrange", 1))
    a, L = _poisson_forms(V, mass=1.0)
    parts = dmf.sprinkle(msh, 0.25, jitter=0.3, seed=1)
    rk = dmf.RKEnrichment(parts, order=1, support=2.2, integration="gauss")
    W = dmf.EnrichedSpace(V, [rk], remove_null_space=False)
    prob = dmf.LinearProblem(a, L, W, petsc_options_prefix="t2_", enrichment_dirichlet="none")
    prob.assemble()
    A = _dense(prob.A)
    nf = V.dofmap.index_map.size_local
    ne = W.im_enr.size_local
    xp, radii = rk._rk.points, rk._rk.radii  # particle data (one spacing: radii = 2.2 / 4)
    assert np.allclose(radii, 2.2 * 0.25)
    xp_of_dof = rk._local_to_halo
    rule = W.quadrature
    dofx = V.tabulate_dof_coordinates()[:, :2]
    K = np.zeros((nf + ne, nf + ne))
    for c in range(msh.topology.index_map(2).size_local):
        xc = msh.geometry.x[msh.geometry.dofmaps[0][c], :2]
        fe = V.dofmap.list[c]
        J = np.column_stack([xc[1] - xc[0], xc[2] - xc[0]])
        # hierarchical: subtract the FE interpolant (values at the 3 cell nodes)
        phin = np.array([_plain_rk(xp, radii, dofx[j])[0] for j in fe])
        for X, w in zip(rule.points, rule.weights):
            p = xc[0] + J @ X
            N, dN = _p1_basis(xc, p)
            phi, dphi = _plain_rk(xp, radii, p)
            psi = phi - N @ phin
            dpsi = dphi - (dN.T @ phin).T
            vals = np.concatenate([N, psi[xp_of_dof]])
            grads = np.concatenate([dN, dpsi[xp_of_dof]])
            rows = np.concatenate([fe, nf + np.arange(ne)])
            wd = w * abs(np.linalg.det(J))
            K[np.ix_(rows, rows)] += wd * (grads @ grads.T + np.outer(vals, vals))
    scale = np.abs(K).max()
    assert np.abs(A[:nf, nf:] - K[:nf, nf:]).max() < 1e-13 * scale
    assert np.abs(A[nf:, :nf] - K[nf:, :nf]).max() < 1e-13 * scale
    assert np.abs(A[nf:, nf:] - K[nf:, nf:]).max() < 1e-13 * scale


@serial
@pytest.mark.parametrize(
    "cell,order,expected",
    [
        (mesh.CellType.quadrilateral, 1, 3),  # Q1 ∩ P1 = span{1, x, y}
        (mesh.CellType.quadrilateral, 2, 4),  # Q1 ∩ P2 = span{1, x, y, xy}
        (mesh.CellType.triangle, 1, 3),
        (mesh.CellType.triangle, 2, 3),  # P1 ∩ P2 = P1
    ],
)
def test_null_space_dimension_exact(cell, order, expected):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 5, 5, cell)
    V = fem.functionspace(msh, ("Lagrange", 1))
    a, L = _poisson_forms(V, mass=1.0)
    parts = dmf.sprinkle(msh, 0.2, jitter=0.2)
    sv = []
    for remove in (False, True):
        W = dmf.EnrichedSpace(
            V, [dmf.RKEnrichment(parts, order=order, support=order + 1.5)], remove_null_space=remove
        )
        prob = dmf.LinearProblem(a, L, W, petsc_options_prefix="t3_", enrichment_dirichlet="none")
        prob.assemble()
        s = np.linalg.svd(_dense(prob.A), compute_uv=False)
        sv.append(s / s[0])
    assert W.null_space.dimension == expected
    assert np.sum(sv[0] < 1e-12) == expected  # exactly `expected` zero singular values ...
    assert sv[0][-expected - 1] > 1e-7  # ... then a clear gap
    assert sv[1].min() > 1e-7  # removing them leaves a regular matrix


def test_mumps_and_cg_gamg_give_same_function():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 12, 12)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = ufl.sin(3 * x[0]) * ufl.cos(2 * x[1]) * v * ufl.dx
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(
        0.0, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology)), V
    )
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 12), order=2)])
    u1 = dmf.LinearProblem(
        a, L, W, bcs=[bc], petsc_options_prefix="mumps_", petsc_options=DIRECT
    ).solve()
    v1 = u1.eval(np.random.default_rng(0).random((40, 2)))
    iterative = {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-12, "ksp_max_it": 2000}
    p2 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="gamg_", petsc_options=iterative)
    u2 = p2.solve()
    assert p2.solver.getConvergedReason() > 0
    v2 = u2.eval(np.random.default_rng(0).random((40, 2)))
    assert np.abs(v1 - v2).max() < 1e-9 * np.abs(v1).max()


@pytest.mark.parametrize(
    "dim,cell,order,degree",
    [
        (2, mesh.CellType.triangle, 2, 1),
        (2, mesh.CellType.quadrilateral, 2, 1),
        (2, mesh.CellType.triangle, 3, 2),  # P2 + cubic RK reproduces cubics
        (2, mesh.CellType.quadrilateral, 3, 2),  # Q2 + cubic RK
        (3, mesh.CellType.tetrahedron, 2, 1),
        (3, mesh.CellType.hexahedron, 2, 1),
    ],
)
def test_l2_projection_of_polynomial_is_exact(dim, cell, order, degree):
    # seed eq. (44): V + RK reproduces every polynomial of the RK order, so its L2 projection
    # (a Galerkin projection with a polynomial right-hand side) returns it to round-off.
    comm = MPI.COMM_WORLD
    if dim == 2:
        msh = mesh.create_unit_square(comm, 4, 4, cell)
        h = 1 / 4
    else:
        msh = mesh.create_unit_cube(comm, 2, 2, 2, cell)
        h = 1 / 2
    V = fem.functionspace(msh, ("Lagrange", degree))
    x = ufl.SpatialCoordinate(msh)
    coef = [0.3, -0.7, 1.1, 0.5][: order + 1]

    def poly(x):
        s = sum(x[i] * (i + 1) for i in range(dim))
        return sum(c * (s - 0.4) ** k for k, c in enumerate(coef))

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = u * v * ufl.dx
    L = poly(x) * v * ufl.dx
    # dolfinx integrates the FE-FE block exactly, so the enrichment's rule must integrate
    # (u - I_h u) N exactly (degree order + FE degree) and keep the discrete mass positive: the
    # Gauss rule does, and so does the default (projected gradients on triangles/tetrahedra)
    # since its cell rule takes degree max(4, 2 order, order + FE degree) and evaluates the
    # load exactly at its points (P2 + RK3, measured: 1.1e-2 with 6 points and the load
    # interpolated; particles at h, 1.3e-2 with 7 points: one spurious zero-mass mode)
    for integration, spacing in (("gauss", h / 2), ("auto", h / 2), ("auto", h)):
        parts = dmf.sprinkle(msh, spacing, jitter=0.3, seed=5)
        W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=order, support=order + 1.2,
                                                   integration=integration)])
        uh = dmf.LinearProblem(a, L, W, petsc_options_prefix="proj_",
                               petsc_options=DIRECT).solve()
        err = dmf.error_norms(uh, lambda x: poly(x))
        print(integration, W.enrichments[0].integration, "L2", err["L2"] / err["L2_exact"])
        assert err["L2"] < 1e-10 * err["L2_exact"]
    # plain FE cannot do this (the polynomial is not in V): the enrichment does the work
    pts = np.random.default_rng(1).random((20, dim))
    assert np.abs(uh.eval(pts)[:, 0] - poly(pts.T)).max() < 1e-9


def test_blended_enrichment_reproduces_inside_cloud():
    # Partial sprinkling: u^h = I_h p + R (p - I_h p) (eqs. 75, 77) with a_J = p(x_J), d_I = p(x_I)
    # equals p exactly where the ramp R = 1 and stays continuous (H1-conforming) elsewhere.
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 10, 10)
    V = fem.functionspace(msh, ("Lagrange", 1))
    parts = dmf.sprinkle(
        msh, 0.05, where=lambda x: np.hypot(x[0] - 0.5, x[1] - 0.5) < 0.35, jitter=0.3
    )
    rk = dmf.RKEnrichment(parts, order=2, support=2.5)
    W = dmf.EnrichedSpace(V, [rk])
    assert rk.num_blend_cells > 0 and rk.num_active_cells > rk.num_blend_cells

    def p(x):
        return 1 + x[0] - 2 * x[1] + 3 * x[0] ** 2 - x[0] * x[1] + 0.5 * x[1] ** 2

    uh = dmf.EnrichedFunction(W)
    uh.fe.interpolate(p)
    xi = rk._x[rk._local_to_halo]
    uh.enrichment[:] = p(xi.T)
    full = rk.cells[rk._full[rk.cells]]
    blend = rk.cells[~rk._full[rk.cells]]
    X = np.array([[0.2, 0.3], [0.6, 0.1], [0.25, 0.25]])
    from dolfinx_meshfree.geometry import cell_geometry

    for cells, exact in ((full, True), (blend, False)):
        val, _ = uh.values_on_cells(cells, X)
        xq = cell_geometry(msh, cells, X)[0]
        err = np.abs(val[..., 0] - p(np.moveaxis(xq, -1, 0))).max(initial=0.0)
        err = msh.comm.allreduce(err, op=MPI.MAX)  # (a rank may hold no such cell)
        assert (err < 1e-12) if exact else (err > 1e-6)
    # continuity across facets: evaluate on both sides of every interior facet of blend cells
    from dolfinx_meshfree.geometry import pull_back

    msh.topology.create_connectivity(2, 1)
    msh.topology.create_connectivity(1, 2)
    f2c = msh.topology.connectivity(1, 2)
    c2f = msh.topology.connectivity(2, 1)
    facets = np.unique(np.concatenate([c2f.links(c) for c in blend]))
    nown = msh.topology.index_map(2).size_local  # values_on_cells takes owned cells
    pairs = [f2c.links(f) for f in facets
             if len(f2c.links(f)) == 2 and f2c.links(f).max() < nown]
    jumps = []
    for c0, c1 in pairs:
        f = np.intersect1d(c2f.links(c0), c2f.links(c1))[0]
        fv = msh.geometry.x[mesh.entities_to_geometry(msh, 1, np.array([f], np.int32))[0], :2]
        pt = (0.3 * fv[0] + 0.7 * fv[1])[None]
        v0 = uh.values_on_cells(np.array([c0], np.int32), pull_back(msh, pt, np.array([c0]))[None])[
            0
        ]
        v1 = uh.values_on_cells(np.array([c1], np.int32), pull_back(msh, pt, np.array([c1]))[None])[
            0
        ]
        jumps.append(abs(v0 - v1).max())
    assert msh.comm.allreduce(len(jumps)) > 0
    assert msh.comm.allreduce(max(jumps, default=0.0), op=MPI.MAX) < 1e-12


def test_fieldsplit_from_layout_matches_direct():
    # PETSc fieldsplit gets the FE / enrichment index sets of the layout ("fe", "enr")
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 10, 10)
    V = fem.functionspace(msh, ("Lagrange", 1))
    a, L = _poisson_forms(V)
    msh.topology.create_connectivity(1, 2)
    dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    bc = fem.dirichletbc(0.0, dofs, V)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 0.1, jitter=0.2), order=2)])
    u1 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="fsd_",
                           petsc_options=DIRECT).solve()
    opts = {"ksp_type": "gmres", "ksp_rtol": 1e-12, "pc_type": "fieldsplit",
            "pc_fieldsplit_type": "multiplicative", "fieldsplit_fe_pc_type": "gamg",
            "fieldsplit_enr_pc_type": "lu", "fieldsplit_enr_pc_factor_mat_solver_type": "mumps"}
    p2 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="fs_", petsc_options=opts)
    u2 = p2.solve()
    names = [k.getOptionsPrefix() for k in p2.solver.getPC().getFieldSplitSubKSP()]
    assert names == ["fs_fieldsplit_fe_", "fs_fieldsplit_enr_"]
    pts = np.random.default_rng(3).random((30, 2))
    assert np.abs(u1.eval(pts) - u2.eval(pts)).max() < 1e-9


@serial
def test_per_cell_rules_match_shared_rule():
    # Per-cell (runtime) rules, as cut cells will use, interpolate D from degree-2 Lagrange points:
    # exact for kappa = 1 + x^2 + xy on affine cells, so the matrix equals the shared-rule one.
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 6, 6)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    kappa = 1 + x[0] ** 2 + x[0] * x[1]
    a = kappa * ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = x[1] * v * ufl.dx
    parts = dmf.sprinkle(msh, 1 / 6, jitter=0.2)

    class PerCell(dmf.RKEnrichment):
        def cell_rules(self, cells):
            sel = cells[cells % 2 == 0]
            r = self.quadrature_rule()
            X = np.broadcast_to(r.points, (len(sel), *r.points.shape)).copy()
            w = np.broadcast_to(r.weights, (len(sel), len(r.weights))).copy()
            return [(sel, X, w)]

    mats = []
    for cls in (dmf.RKEnrichment, PerCell):
        W = dmf.EnrichedSpace(V, [cls(parts, order=2, integration="gauss")])
        prob = dmf.LinearProblem(a, L, W, petsc_options_prefix="pc_")
        prob.assemble()
        mats.append((_dense(prob.A), prob.b.array.copy()))
    scale = np.abs(mats[0][0]).max()
    assert np.abs(mats[0][0] - mats[1][0]).max() < 1e-12 * scale
    assert np.abs(mats[0][1] - mats[1][1]).max() < 1e-12 * np.abs(mats[0][1]).max()


@serial
@pytest.mark.parametrize("seed", [0, 1])
def test_partial_cloud_has_no_spurious_near_null_space(seed):
    # Particles at the edge of a partial cloud whose functions only touch blend cells would be
    # scaled by a tiny ramp and leave near-zero singular values (seen: 4 below 1e-13 beside the
    # 3 exact ones). They are not dofs; after removing the exact null space the mass matrix is
    # regular (measured smallest/largest singular value ~1e-7, the hierarchical scale).
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 10, 10)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    parts = dmf.sprinkle(msh, 0.04, where=lambda x: np.hypot(x[0] - 0.45, x[1] - 0.55) < 0.3,
                         jitter=0.2, seed=seed)
    rk = dmf.RKEnrichment(parts, order=2, support=2.5)
    W = dmf.EnrichedSpace(V, [rk])
    assert rk.num_dropped > 0
    prob = dmf.LinearProblem(u * v * ufl.dx, v * ufl.dx, W, petsc_options_prefix="pc2_",
                             enrichment_dirichlet="none")
    prob.assemble()
    s = np.linalg.svd(_dense(prob.A), compute_uv=False)
    assert s[-1] / s[0] > 1e-9


@serial
def test_subdomain_integrals_match_piecewise_coefficient():
    # a = 2 grad.grad dx(1) + 5 grad.grad dx(2) with cell tags equals kappa grad.grad dx with a
    # DG0 kappa of the same values: the enriched matrices agree to round-off.
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    tdim = msh.topology.dim
    ncells = msh.topology.index_map(tdim).size_local
    mid = mesh.compute_midpoints(msh, tdim, np.arange(ncells, dtype=np.int32))
    values = np.where(mid[:, 0] < 0.45, 1, 2).astype(np.int32)
    tags = mesh.meshtags(msh, tdim, np.arange(ncells, dtype=np.int32), values)
    dx = ufl.Measure("dx", domain=msh, subdomain_data=tags)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    g = ufl.inner(ufl.grad(u), ufl.grad(v))
    Q = fem.functionspace(msh, ("DG", 0))
    kappa = fem.Function(Q)
    kappa.x.array[:] = np.where(values == 1, 2.0, 5.0)
    parts = dmf.sprinkle(msh, 1 / 8, jitter=0.2)
    mats = []
    for a, L in ((2.0 * g * dx(1) + 5.0 * g * dx(2), v * dx(1) + 4 * v * dx(2)),
                 (kappa * g * ufl.dx, (kappa - 1.0) * v * ufl.dx)):
        W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2)])
        prob = dmf.LinearProblem(a, L, W, petsc_options_prefix="sd_")
        prob.assemble()
        mats.append((_dense(prob.A), prob.b.array.copy()))
    assert np.abs(mats[0][0] - mats[1][0]).max() < 1e-12 * np.abs(mats[0][0]).max()
    assert np.abs(mats[0][1] - mats[1][1]).max() < 1e-12 * np.abs(mats[0][1]).max()


@pytest.mark.parametrize("cell,nullity", [(mesh.CellType.tetrahedron, 4),
                                          (mesh.CellType.hexahedron, 7)])
def test_3d_poisson_with_nitsche(cell, nullity):
    # 3D: P1 on tets / Q1 on hexes + quadratic RK, Dirichlet by dolfinx + Nitsche on the
    # enrichment. Null space P1 ∩ P2 = 4 (tets) and Q1 ∩ P2 = span{1,x,y,z,xy,xz,yz} = 7 (hexes);
    # at n = 3 the enriched error is ~20x below plain P1's (measured H1 1.3e-2 vs ~0.2).
    def uex(x):
        return np.exp(0.5 * x[0]) * np.sin(1.3 * x[1] + 0.2) * np.cos(0.7 * x[2])

    def gex(x):
        e, s, c = np.exp(0.5 * x[0]), np.sin(1.3 * x[1] + 0.2), np.cos(0.7 * x[2])
        return np.array([0.5 * e * s * c, 1.3 * e * np.cos(1.3 * x[1] + 0.2) * c,
                         -0.7 * e * s * np.sin(0.7 * x[2])])

    msh = mesh.create_unit_cube(MPI.COMM_WORLD, 3, 3, 3, cell)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.exp(0.5 * x[0]) * ufl.sin(1.3 * x[1] + 0.2) * ufl.cos(0.7 * x[2])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = -ufl.div(ufl.grad(ue)) * v * ufl.dx
    msh.topology.create_connectivity(2, 3)
    g = fem.Function(V)
    g.interpolate(uex)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(
        V, 2, mesh.exterior_facet_indices(msh.topology)))
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1 / 3), order=2)])
    assert W.null_space.dimension == nullity
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="p3d_",
                           petsc_options=DIRECT, dirichlet_values=[uex]).solve()
    e = dmf.error_norms(uh, uex, gex)
    from dolfinx.fem.petsc import LinearProblem

    uf = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="p3dfe_",
                       petsc_options=DIRECT).solve()
    dx = ufl.dx(metadata={"quadrature_degree": 6})
    h1_fe = np.sqrt(msh.comm.allreduce(fem.assemble_scalar(
        fem.form(ufl.inner(ufl.grad(uf - ue), ufl.grad(uf - ue)) * dx))))
    print("3D", cell, "H1 enriched", e["H1_semi"], "P1", h1_fe)
    assert e["H1_semi"] < 0.1 * h1_fe


def test_default_rule_resolves_particles_finer_than_the_cells():
    """Cells much larger than their particle spacing get more sub-cells (rules.py, measured:
    L-shape corner, particles 20x finer than the cells, h = 1/32: H1 error 1.2e-1 with the
    plain default rule, 1.54e-2 with the resolved one; ratio = diameter / h_p)."""
    from dolfinx_meshfree.quadrature.rules import resolved_subdivisions

    assert list(resolved_subdivisions(np.array([0.0, np.inf, 1.4, 3.9, 4.1, 30.0]), 4)) == [
        4, 4, 4, 4, 8, 8]
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))

    def spacing(x):  # h/6 for x < 0.25 (ratio ~8.5), growing to h at x = 0.5 (ratio 1.4)
        return (1 + 5 * np.clip((0.5 - x[0]) / 0.25, 0, 1)) ** -1 / 8

    particles = dmf.sprinkle(msh, spacing, pattern="cells")
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(particles, order=1, support=3.0)])
    default = dmf.quadrature.enriched_rule("triangle", 1)
    mid = mesh.compute_midpoints(msh, 2, W.cells)
    sizes = np.zeros(len(W.cells), dtype=int)
    for cells, X, w in W.quadrature_batches(W.cells):
        sizes[np.isin(W.cells, cells)] = len(w)
        assert np.isclose(w.sum(), 0.5) and X.shape == (len(w), 2)  # on the reference triangle
    assert np.all(sizes[mid[:, 0] < 0.25] == 4 * len(default.weights))
    assert np.all(sizes[mid[:, 0] > 0.75] == len(default.weights))
    explicit = dmf.EnrichedSpace(V, [dmf.RKEnrichment(particles, order=1, support=3.0)],
                                 quadrature=default)
    assert len(explicit.quadrature_batches(explicit.cells)) == 1  # a given rule is kept


def test_mumps_ordering_default_on_2d_meshes_and_the_users_choice():
    """On a 2D mesh LinearProblem asks MUMPS for the AMD ordering (ICNTL(7) = 0,
    solve_checks.MUMPS_ORDERING_2D: METIS's ordering time dominates there, measured in
    benchmarks/bench_ordering.py) unless the options choose one; the solution is the same to
    round-off (a direct solve of the same system, 1e-9); a 3D mesh keeps MUMPS's own choice
    (ICNTL(7) = 7, automatic); the option is removed with the problem."""
    from manufactured import dirichlet_square, u_exact

    from dolfinx_meshfree.solve_checks import MUMPS_ORDERING_2D

    msh, V, a, L, _, bc = dirichlet_square(6)
    parts = dmf.sprinkle(msh, 1.0 / 6, jitter=0.2, seed=1)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2)])
    sols, used = [], []
    cases = (("ord_default_", DIRECT), ("ord_metis_", dict(DIRECT, mat_mumps_icntl_7=5)))
    for prefix, opts in cases:
        lp = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=prefix,
                               petsc_options=opts, dirichlet_values=[u_exact])
        lp.solve()
        F = lp.solver.getPC().getFactorMatrix()
        used.append((F.getMumpsIcntl(7), F.getMumpsInfog(7)))
        F.destroy()
        sols.append(lp.x.copy())
        del lp
        assert not PETSc.Options().hasName(prefix + "mat_mumps_icntl_7")
    assert used[0][0] == MUMPS_ORDERING_2D == 0 and used[1] == (5, 5)
    sols[0].axpy(-1.0, sols[1])
    assert sols[0].norm() <= 1e-9 * sols[1].norm()
    # 3D: MUMPS's automatic choice is kept
    cube = mesh.create_unit_cube(MPI.COMM_WORLD, 3, 3, 3)
    V3 = fem.functionspace(cube, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V3), ufl.TestFunction(V3)
    cube.topology.create_connectivity(2, 3)
    dofs = fem.locate_dofs_topological(V3, 2, mesh.exterior_facet_indices(cube.topology))
    W3 = dmf.EnrichedSpace(V3, [dmf.RKEnrichment(dmf.sprinkle(cube, 1.0 / 3), order=1)])
    lp = dmf.LinearProblem(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx, v * ufl.dx, W3,
                           bcs=[fem.dirichletbc(0.0, dofs, V3)], petsc_options_prefix="ord_3d_",
                           petsc_options=DIRECT)
    lp.solve()
    F = lp.solver.getPC().getFactorMatrix()
    assert F.getMumpsIcntl(7) == 7
    F.destroy()


def test_block_scaled_direct_solve_takes_the_problem_mumps_options():
    """With block scaling the KSP gets its operator T^T A T at solve time; MUMPS must still
    read the problem's options: the 2D default ordering (AMD) and the user's own. Before, the
    factor of the new operator had no options prefix and MUMPS chose its ordering itself
    (METIS on the P2 Bouchard plate: 1.9x the flops of AMD, 0.085 s against 0.029 s)."""
    from manufactured import dirichlet_square, u_exact

    msh, V, a, L, _, bc = dirichlet_square(6)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / 6), order=2)])
    for options, ordering in ((DIRECT, 0), ({**DIRECT, "mat_mumps_icntl_7": 4}, 4)):
        lp = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=f"bsopt{ordering}_",
                               petsc_options=options, dirichlet_values=[u_exact],
                               scaling="block")
        lp.solve()
        F = lp.solver.getPC().getFactorMatrix()
        assert F.getMumpsInfog(7) == ordering  # the ordering MUMPS used
        F.destroy()


def test_two_problems_with_one_prefix_keep_the_mumps_ordering():
    """Two live problems with one prefix (CrackGrowth's LU retry after a failed Cholesky):
    when the first goes, the second still factors with the AMD ordering (before, the first
    took the option with it; the second factored with MUMPS's METIS and, on the P2 edge
    crack, broke down); the option leaves the database with the last of them."""
    import gc

    from manufactured import dirichlet_square, u_exact

    msh, V, a, L, _, bc = dirichlet_square(6)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / 6), order=2)])
    key = "ord_same_mat_mumps_icntl_7"

    def problem():
        return dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="ord_same_",
                                 petsc_options=DIRECT, dirichlet_values=[u_exact])

    first = problem()
    second = problem()
    del first
    gc.collect()
    assert PETSc.Options().hasName(key)
    second.solve()
    F = second.solver.getPC().getFactorMatrix()
    assert F.getMumpsIcntl(7) == 0
    F.destroy()
    del second
    gc.collect()
    assert not PETSc.Options().hasName(key)
