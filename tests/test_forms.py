"""Verification of dolfinx_meshfree.forms: D(x) reproduces dolfinx's own assembly.

Every check assembles the global matrix (vector) from element matrices
K_e = Σ_q w_q |J| Ξ_testᵀ D Ξ_trial built from the extracted D (l) with the same quadrature
rule dolfinx uses (forced via metadata on the reference form), and compares with
dolfinx.fem.assemble_matrix/assemble_vector. Agreement is to round-off (≤ 1e-12 relative).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import dolfinx_meshfree  # noqa: F401  (must precede dolfinx)

# isort: split

from mpi4py import MPI

import numpy as np
import pytest
import scipy.sparse as sp

import basix
import dolfinx
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.assembly.forms import (
    UnsupportedFormError,
    eta_basis,
    pointwise_bilinear,
    pointwise_linear,
)

TOL = 1e-12
serial_only = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="serial reference assembly")


# ---------------------------------------------------------------------------------------------
# test-local FE tabulation (independent of the plugin's basis module)
def _coord_element(msh):
    cmap = msh.geometry.cmaps[0]
    return basix.create_element(
        basix.ElementFamily.P, msh.basix_cell(), cmap.degree, basix.LagrangeVariant(cmap.variant)
    )


def _tabulate(V, cells, X):
    """N (nc,nq,nf), dN (nc,nq,nf,gdim), J (nc,nq,gdim,tdim) at reference points X."""
    msh = V.mesh
    gdim, tdim = msh.geometry.dim, msh.topology.dim
    xc = msh.geometry.x[msh.geometry.dofmaps[0][cells], :gdim]
    ct = _coord_element(msh).tabulate(1, X)[..., 0]
    J = np.einsum("jqk,cki->cqij", ct[1 : tdim + 1], xc)
    t = V.element.basix_element.tabulate(1, X)[..., 0]
    K = np.linalg.inv(J) if gdim == tdim else None
    dN = np.einsum("cqjd,jqk->cqkd", K, t[1 : tdim + 1])
    N = np.broadcast_to(t[0], (len(cells), *t[0].shape))
    return N, dN, J


def _dofs(V, cells):
    bs = V.dofmap.bs
    dm = V.dofmap.list[cells]
    return (dm[:, :, None] * bs + np.arange(bs)).reshape(len(cells), -1)


def _cell_rule(msh, q):
    return basix.make_quadrature(msh.basix_cell(), q)


def _facet_rule(msh, q):
    tdim = msh.topology.dim
    fcell = basix.cell.sub_entity_type(msh.basix_cell(), tdim - 1, 0)
    return basix.make_quadrature(fcell, q)


def _facet_points(msh, lf, Xf):
    """Map reference facet points to local facet lf; return X (nq,tdim) and T (tdim,tdim-1)."""
    cell = msh.basix_cell()
    geo = basix.geometry(cell)
    v = geo[basix.topology(cell)[msh.topology.dim - 1][lf]]
    T = (v[1 : msh.topology.dim] - v[0]).T  # affine facet map via v0, v1(, v2)
    return v[0] + Xf @ T.T, T


def _element_blocks(op, q):
    """Yield (dofs, K_e or b_e) for every group of op, vectorised over entities."""
    V = op.V
    msh, bs, gdim = V.mesh, op.bs, V.mesh.geometry.dim
    bilinear = op.__class__.__name__ == "PointwiseBilinear"
    for g in op.groups:
        if g.integral_type == "cell":
            cells = op.cells(g)
            X, w = _cell_rule(msh, q)
            N, dN, J = _tabulate(V, cells, X)
            wJ = w * np.abs(np.linalg.det(J))
            D = op.evaluate(g, cells, X)
            parts = [(cells, wJ, N, dN, D)]
        else:
            fc, lfs = op.facets(g)
            Xf, wf = _facet_rule(msh, q)
            parts = []
            for lf in np.unique(lfs):
                sel = lfs == lf
                cells = fc[sel]
                X, T = _facet_points(msh, lf, Xf)
                N, dN, J = _tabulate(V, cells, X)
                JT = J @ T
                wJ = wf * np.sqrt(np.linalg.det(np.swapaxes(JT, -1, -2) @ JT))
                D = op.evaluate_facets(g, cells, lfs[sel], Xf)
                parts.append((cells, wJ, N, dN, D))
        for cells, wJ, N, dN, D in parts:
            Xi = eta_basis(bs, gdim, N, dN)
            if bilinear:
                Ke = np.einsum("cq,cqai,cqab,cqbj->cij", wJ, Xi, D, Xi, optimize=True)
            else:
                Ke = np.einsum("cq,cqai,cqa->ci", wJ, Xi, D, optimize=True)
            yield _dofs(V, cells), Ke


def _global_matrix(op, q):
    n = op.V.dofmap.index_map.size_local * op.bs
    rows, cols, vals = [], [], []
    for dofs, Ke in _element_blocks(op, q):
        nd = dofs.shape[1]
        rows.append(np.repeat(dofs, nd, axis=1).ravel())
        cols.append(np.tile(dofs, (1, nd)).ravel())
        vals.append(Ke.ravel())
    return sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()


def _global_vector(op, q):
    n = op.V.dofmap.index_map.size_local * op.bs
    b = np.zeros(n)
    for dofs, be in _element_blocks(op, q):
        np.add.at(b, dofs.ravel(), be.ravel())
    return b


def _with_degree(form, q):
    return ufl.Form([i.reconstruct(metadata={"quadrature_degree": q}) for i in form.integrals()])


def _degree(op):
    return max(max(g.degree for g in op.groups), 1)


def check_matrix(a, q=None):
    op = pointwise_bilinear(a)
    q = _degree(op) if q is None else q
    A_ref = fem.assemble_matrix(fem.form(_with_degree(a, q))).to_scipy().tocsr()
    A = _global_matrix(op, q)
    scale = abs(A_ref).max()
    err = abs(A - A_ref).max() / scale
    assert scale > 0
    assert err <= TOL, f"relative error {err:.3e}"
    return op, err


def check_vector(L, q=None):
    op = pointwise_linear(L)
    q = _degree(op) if q is None else q
    b_ref = fem.assemble_vector(fem.form(_with_degree(L, q))).array
    b_ref = b_ref[: op.V.dofmap.index_map.size_local * op.bs]
    b = _global_vector(op, q)
    err = np.abs(b - b_ref).max() / np.abs(b_ref).max()
    assert err <= TOL, f"relative error {err:.3e}"
    return op, err


# ---------------------------------------------------------------------------------------------
# meshes
def _tri(n=4):
    return mesh.create_unit_square(MPI.COMM_WORLD, n, n, mesh.CellType.triangle)


def _distorted_quad(n=4):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n, mesh.CellType.quadrilateral)
    x = msh.geometry.x
    x0, x1 = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0] += 0.06 * np.sin(np.pi * x0) * np.sin(2 * np.pi * x1)
    x[:, 1] += 0.05 * np.sin(2 * np.pi * x0) * np.sin(np.pi * x1) + 0.04 * x0 * x1
    return msh


def _eps(w):
    return ufl.sym(ufl.grad(w))


# ---------------------------------------------------------------------------------------------
@serial_only
def test_poisson_variable_kappa():
    msh = _tri()
    V = fem.functionspace(msh, ("Lagrange", 1))
    kappa = fem.Function(fem.functionspace(msh, ("Lagrange", 2)))
    kappa.interpolate(lambda x: 1 + x[0] ** 2 + 0.5 * np.sin(3 * x[1]))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    op, _ = check_matrix(kappa * ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx)
    assert op.nxi == 3 and [(g.integral_type, g.subdomain_id) for g in op.groups] == [("cell", -1)]


@serial_only
@pytest.mark.parametrize("cell", ["tri", "quad"])
@pytest.mark.parametrize("degree", [1, 2])
def test_elasticity(cell, degree):
    msh = _tri() if cell == "tri" else _distorted_quad()
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
    mu = fem.Function(fem.functionspace(msh, ("Lagrange", 1)))
    mu.interpolate(lambda x: 1 + x[0] + 2 * x[1] ** 2)
    lam = fem.Constant(msh, 2.5)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    sigma = 2 * mu * _eps(u) + lam * ufl.tr(_eps(u)) * ufl.Identity(2)
    op, _ = check_matrix(ufl.inner(sigma, _eps(v)) * ufl.dx)
    # D at one point has the elasticity structure: symmetric, value rows/cols zero
    g = op.groups[0]
    D = op.evaluate(g, op.cells(g)[:3], np.array([[0.2, 0.3]]))
    assert D.shape == (3, 1, 6, 6)
    assert np.allclose(D, np.swapaxes(D, -1, -2), atol=1e-13)
    assert np.all(D[..., :2, :] == 0) and np.all(D[..., :, :2] == 0)


@serial_only
def test_advection_reaction_nonsymmetric():
    msh = _tri()
    V = fem.functionspace(msh, ("Lagrange", 2))
    x = ufl.SpatialCoordinate(msh)
    b = ufl.as_vector([1 + x[1], -x[0] * x[1]])
    c = fem.Constant(msh, 0.7)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (
        ufl.dot(b, ufl.grad(u)) * v
        + c * u * v
        + 0.1 * ufl.dot(ufl.grad(u), ufl.grad(v))
        + u.dx(0) * v.dx(1)
    ) * ufl.dx
    op, _ = check_matrix(a)
    A = _global_matrix(op, _degree(op))
    assert abs(A - A.T).max() > 1e-3  # genuinely non-symmetric


@serial_only
def test_vector_nabla_grad_div_quads():
    """nabla_grad, div, dot(u, n) and inner on blocked P2 quads (cell + ds)."""
    msh = _distorted_quad(3)
    V = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    w = fem.Function(V)
    w.interpolate(lambda x: np.vstack([1 + x[1], x[0] ** 2]))
    n = ufl.FacetNormal(msh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (
        ufl.inner(ufl.dot(w, ufl.nabla_grad(u)), v)
        + ufl.div(u) * ufl.div(v)
        + ufl.inner(u, v)
    ) * ufl.dx
    a += (4.0 * ufl.dot(u, n) * ufl.dot(v, n) - ufl.dot(ufl.dot(ufl.grad(u), n), v)) * ufl.ds
    op, _ = check_matrix(a)
    assert sorted(g.integral_type for g in op.groups) == ["cell", "exterior_facet"]


@serial_only
def test_elasticity_tet_3d():
    msh = mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2, mesh.CellType.tetrahedron)
    msh.geometry.x[:, 2] *= 1.0 + 0.3 * msh.geometry.x[:, 0]
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    E, nu = 10.0, 0.3
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    sigma = 2 * mu * _eps(u) + lam * ufl.div(u) * ufl.Identity(3)
    op, _ = check_matrix(ufl.inner(sigma, _eps(v)) * ufl.dx)  # plain floats: no mesh terminal
    g = op.groups[0]
    D = op.evaluate(g, np.array([0], dtype=np.int32), np.array([[0.25, 0.25, 0.25]]))[0, 0]
    assert D.shape == (12, 12)
    assert np.isclose(D[3, 3], lam + 2 * mu) and np.isclose(D[4, 4], mu)
    assert np.isclose(D[3, 7], lam) and np.isclose(D[4, 6], mu)


def _facet_tags(msh):
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    left = mesh.locate_entities_boundary(msh, tdim - 1, lambda x: np.isclose(x[0], 0.0))
    top = mesh.locate_entities_boundary(msh, tdim - 1, lambda x: np.isclose(x[1], 1.0))
    top = np.setdiff1d(top, left)
    f = np.concatenate([left, top]).astype(np.int32)
    vals = np.concatenate([np.full(len(left), 1), np.full(len(top), 2)]).astype(np.int32)
    order = np.argsort(f)
    return mesh.meshtags(msh, tdim - 1, f[order], vals[order])


@serial_only
def test_ds_robin_nitsche_subdomain():
    msh = _tri()
    V = fem.functionspace(msh, ("Lagrange", 2))
    ft = _facet_tags(msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    n = ufl.FacetNormal(msh)
    h = ufl.CellDiameter(msh)
    x = ufl.SpatialCoordinate(msh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (
        ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
        + (3.0 * u * v - ufl.dot(ufl.grad(u), n) * v - ufl.dot(ufl.grad(v), n) * u) * ds(1)
        + (10.0 / h) * (1 + x[0]) * u * v * ds(2)
    )
    op, _ = check_matrix(a)
    g1 = op.group("exterior_facet", 1)
    cells, lf = op.facets(g1)
    assert len(cells) == 4 and len(lf) == 4  # 4 boundary edges on x = 0
    assert len(op.facets(op.group("exterior_facet", 2))[0]) == 4
    # the [(id, (cell, local_facet) pairs)] form of subdomain_data gives the same entities
    ent = fem.compute_integration_domains(fem.IntegralType.exterior_facet, msh.topology, ft.find(1))
    ds_list = ufl.Measure("ds", domain=msh, subdomain_data=[(1, ent)])
    op_list = pointwise_bilinear(u * v * ds_list(1))
    c2, l2 = op_list.facets(op_list.groups[0])
    assert np.array_equal(c2, cells) and np.array_equal(l2, lf)


@serial_only
def test_nonlinear_jacobian():
    """J = derivative(F, uh) of a quasi-linear residual: D depends on uh, not on du."""
    msh = _tri()
    V = fem.functionspace(msh, ("Lagrange", 1))
    uh = fem.Function(V)
    uh.interpolate(lambda x: np.sin(2 * x[0]) + x[1])
    v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
    F = (1 + uh**2) * ufl.inner(ufl.grad(uh), ufl.grad(v)) * ufl.dx + uh**3 * v * ufl.dx
    check_matrix(ufl.derivative(F, uh, du))
    check_vector(F)


@serial_only
@pytest.mark.parametrize("kind", ["meshtags", "list"])
def test_dx_subdomains(kind):
    msh = _tri()
    tdim = msh.topology.dim
    V = fem.functionspace(msh, ("Lagrange", 1))
    ncell = msh.topology.index_map(tdim).size_local
    c1 = mesh.locate_entities(msh, tdim, lambda x: x[0] <= 0.5 + 1e-12).astype(np.int32)
    c2 = np.setdiff1d(np.arange(ncell, dtype=np.int32), c1)
    if kind == "meshtags":
        ent = np.concatenate([c1, c2])
        val = np.concatenate([np.full(len(c1), 1), np.full(len(c2), 2)]).astype(np.int32)
        order = np.argsort(ent)
        sd = mesh.meshtags(msh, tdim, ent[order], val[order])
    else:
        sd = [(1, c1), (2, c2)]
    dx = ufl.Measure("dx", domain=msh, subdomain_data=sd)
    k1, k2 = fem.Constant(msh, 2.0), fem.Constant(msh, 5.0)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (
        k1 * ufl.inner(ufl.grad(u), ufl.grad(v)) * dx(1)
        + k2 * u * v * dx(2)
        + 0.3 * u * v * dx  # "everywhere": adds on tagged cells too
    )
    op, _ = check_matrix(a)
    ids = sorted(g.subdomain_id for g in op.groups)
    assert ids == [-1, 1, 2]
    assert np.array_equal(op.cells(op.group("cell", 1)), np.sort(c1))
    assert np.array_equal(op.cells(op.group("cell", 2)), c2)


@serial_only
def test_linear_forms():
    msh = _tri()
    V = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    ft = _facet_tags(msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    f = fem.Function(V)
    f.interpolate(lambda x: np.vstack([np.sin(x[0]), x[1] ** 2]))
    n = ufl.FacetNormal(msh)
    x = ufl.SpatialCoordinate(msh)
    p = fem.Constant(msh, 1.5)
    v = ufl.TestFunction(V)
    tau = ufl.as_matrix([[x[0], 1.0], [0.0, x[1] * x[0]]])
    L = (
        ufl.dot(f, v) * ufl.dx
        + ufl.inner(tau, ufl.grad(v)) * ufl.dx
        + ufl.dot(-p * (1 + x[1]) * n, v) * ds(1)
        + ufl.div(v) * ds(2)
    )
    op, _ = check_vector(L)
    g = op.groups[0]
    lq = op.evaluate(g, op.cells(g)[:2], np.array([[0.1, 0.2], [0.3, 0.3]]))
    assert lq.shape == (2, 2, 6)


# ---------------------------------------------------------------------------------------------
def test_eta_basis_layout():
    rng = np.random.default_rng(0)
    N = rng.random((2, 3, 4))
    dN = rng.random((2, 3, 4, 2))
    Xi = eta_basis(2, 2, N, dN)
    assert Xi.shape == (2, 3, 6, 8)
    # unrolled function j = k*bs + c is N_k e_c
    k, c = 3, 1
    j = k * 2 + c
    assert np.array_equal(Xi[..., :2, j], np.stack([0 * N[..., k], N[..., k]], -1))
    assert np.array_equal(Xi[..., 2:4, j], 0 * dN[..., k, :])
    assert np.array_equal(Xi[..., 4:6, j], dN[..., k, :])
    assert np.array_equal(eta_basis(1, 2, N, dN)[..., 1:, :], np.swapaxes(dN, -1, -2))


def test_metadata_merged_and_ignored():
    msh = _tri(2)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = u * v * ufl.dx(metadata={"quadrature_degree": 1}) + u * v * ufl.dx((1, 2))
    a = a + ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx(
        metadata={"quadrature_rule": "custom", "quadrature_points": np.array([[0.3, 0.3]]),
                  "quadrature_weights": np.array([0.5])}
    )
    op = pointwise_bilinear(a)
    assert sorted(g.subdomain_id for g in op.groups) == [-1, 1, 2]
    assert op.group("cell", -1).degree == 2


def _spaces():
    msh = _tri(2)
    return msh, fem.functionspace(msh, ("Lagrange", 1))


@pytest.mark.parametrize(
    "case, match",
    [
        ("dS", "interior_facet"),
        ("nonlinear", "not bilinear"),
        ("hessian", "Second"),
        ("divgrad", "Second"),
        ("three_args", "3 argument"),
        ("linear_as_bilinear", "1 argument"),
        ("mixed_spaces", "different spaces"),
        ("vertex", "vertex"),
        ("missing_trial_term", "not bilinear"),
        ("complex", "Complex"),
    ],
)
def test_unsupported(case, match):
    msh, V = _spaces()
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    if case == "dS":
        a = u * v * ufl.dx + ufl.jump(u) * ufl.jump(v) * ufl.dS
    elif case == "nonlinear":
        a = u**2 * v * ufl.dx
    elif case == "hessian":
        a = ufl.inner(ufl.grad(ufl.grad(u)), ufl.grad(ufl.grad(v))) * ufl.dx
    elif case == "divgrad":
        a = ufl.div(ufl.grad(u)) * v * ufl.dx
    elif case == "three_args":
        a = u * v * ufl.Argument(V, 2) * ufl.dx
    elif case == "linear_as_bilinear":
        a = v * ufl.dx
    elif case == "mixed_spaces":
        W = fem.functionspace(msh, ("Lagrange", 2))
        a = ufl.TrialFunction(W) * v * ufl.dx
    elif case == "vertex":
        a = u * v * ufl.dP
    elif case == "missing_trial_term":
        a = u * v * ufl.dx + v * ufl.dx
    elif case == "complex":
        a = fem.Constant(msh, np.complex128(1.0 + 1.0j)) * u * v * ufl.dx
    with pytest.raises(UnsupportedFormError, match=match) as err:
        pointwise_bilinear(a)
    if case in ("hessian", "divgrad"):
        assert "grad(grad(" in str(err.value)


def test_unsupported_linear():
    _, V = _spaces()
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    with pytest.raises(UnsupportedFormError, match="2 argument"):
        pointwise_linear(u * v * ufl.dx)
    with pytest.raises(UnsupportedFormError, match="not linear"):
        pointwise_linear(v**2 * ufl.dx)
    with pytest.raises(UnsupportedFormError, match=r"interior_facet"):
        pointwise_linear(ufl.avg(v) * ufl.dS)


# ---------------------------------------------------------------------------------------------
_MPI_SCRIPT = r"""
import dolfinx_meshfree
from mpi4py import MPI
import numpy as np, ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.assembly.forms import pointwise_bilinear


def build(comm):
    msh = mesh.create_unit_square(comm, 6, 6)
    tdim = msh.topology.dim
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    mu = fem.Function(fem.functionspace(msh, ("Lagrange", 2)))
    mu.interpolate(lambda x: 1 + x[0] + np.sin(3 * x[1]))
    nc = msh.topology.index_map(tdim).size_local + msh.topology.index_map(tdim).num_ghosts
    c1 = mesh.locate_entities(msh, tdim, lambda x: x[0] <= 0.5 + 1e-12)
    ct = mesh.meshtags(msh, tdim, np.arange(nc, dtype=np.int32),
                       np.where(np.isin(np.arange(nc), c1), 1, 2).astype(np.int32))
    msh.topology.create_connectivity(tdim - 1, tdim)
    left = mesh.locate_entities_boundary(msh, tdim - 1, lambda x: np.isclose(x[0], 0.0))
    ft = mesh.meshtags(msh, tdim - 1, np.sort(left).astype(np.int32),
                       np.ones(len(left), dtype=np.int32))
    dx = ufl.Measure("dx", domain=msh, subdomain_data=ct)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    n = ufl.FacetNormal(msh)
    eps = lambda w: ufl.sym(ufl.grad(w))
    a = (2 * mu * ufl.inner(eps(u), eps(v)) * dx + ufl.div(u) * ufl.div(v) * dx(1)
         + mu * ufl.dot(u, n) * ufl.dot(v, n) * ds + ufl.inner(u, v) * ds(1))
    return msh, pointwise_bilinear(a)


def sample(msh, op):
    tdim = msh.topology.dim
    c2f = msh.topology.connectivity(tdim, tdim - 1).array.reshape(-1, 3)
    out = {}
    for g in op.groups:
        if g.integral_type == "cell":
            cells = op.cells(g)
            D = op.evaluate(g, cells, np.array([[1 / 3, 1 / 3]]))
            mid = mesh.compute_midpoints(msh, tdim, cells)
            assert np.all(cells < msh.topology.index_map(tdim).size_local)
        else:
            cells, lf = op.facets(g)
            D = op.evaluate_facets(g, cells, lf, np.array([[0.5]]))
            mid = mesh.compute_midpoints(msh, tdim - 1, c2f[cells, lf])
            assert np.all(cells < msh.topology.index_map(tdim).size_local)
        out[(g.integral_type, g.subdomain_id)] = (mid, D)
    return out


comm = MPI.COMM_WORLD
msh, op = build(comm)
loc = sample(msh, op)
if comm.rank == 1:  # evaluation is not collective: a compile on one rank only must not hang
    g = op.groups[0]
    op.evaluate(g, op.cells(g)[:1], np.array([[0.11, 0.21]]))
    gf = [g for g in op.groups if g.integral_type == "exterior_facet"][0]
    c, lf = op.facets(gf)
    op.evaluate_facets(gf, c[:1], lf[:1], np.array([[0.123]]))
gathered = {k: (comm.gather(m, 0), comm.gather(d, 0)) for k, (m, d) in loc.items()}
counts = {k: comm.allreduce(len(m), op=MPI.SUM) for k, (m, d) in loc.items()}
if comm.rank == 0:
    smsh, sop = build(MPI.COMM_SELF)
    ser = sample(smsh, sop)
    assert sorted(ser) == sorted(gathered), (sorted(ser), sorted(gathered))
    for k, (ms, Ds) in gathered.items():
        mp, Dp = np.concatenate(ms), np.concatenate(Ds)
        m0, D0 = ser[k]
        assert counts[k] == len(m0), (k, counts[k], len(m0))
        ip = np.lexsort(np.round(mp[:, :2], 10).T)
        i0 = np.lexsort(np.round(m0[:, :2], 10).T)
        assert np.allclose(mp[ip], m0[i0], atol=1e-12)
        err = np.abs(Dp[ip] - D0[i0]).max() / np.abs(D0).max()
        assert err < 1e-13, (k, err)
        print(k, "count", counts[k], "per rank", [len(m) for m in ms], "err", err)
    print("FORMS-MPI-OK")
"""


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own 2-rank run")
def test_two_ranks(tmp_path):
    """cells()/facets() partition the owned entities; D on owned cells equals serial."""
    mpiexec = Path(sys.executable).with_name("mpiexec")
    if not mpiexec.exists():
        pytest.skip("no mpiexec next to the interpreter")
    script = tmp_path / "forms_mpi_check.py"
    script.write_text(_MPI_SCRIPT)
    r = subprocess.run(
        [str(mpiexec), "-n", "2", sys.executable, str(script)],
        capture_output=True, text=True, timeout=240, env=dict(os.environ), cwd=str(tmp_path),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FORMS-MPI-OK" in r.stdout, r.stdout + r.stderr
    print(r.stdout)


def test_dolfinx_version():
    assert dolfinx.__version__.startswith("0.11")


@pytest.mark.parametrize("cell", [mesh.CellType.tetrahedron, mesh.CellType.hexahedron])
def test_facet_points_3d_permutations(cell):
    """evaluate_facets places Xf like basix facet geometry on rotated/reflected facets."""
    msh = mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2, cell)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    v = ufl.TestFunction(V)
    op = pointwise_linear((1 + x[0] + 2 * x[1] * x[2] + x[2] ** 2) * v * ufl.ds)
    g = op.groups[0]
    cells, lfs = op.facets(g)
    Xf = np.array([[0.1, 0.2], [0.6, 0.15]])  # not symmetric under any facet permutation
    l = op.evaluate_facets(g, cells, lfs, Xf)[..., 0]
    cel = _coord_element(msh)
    xc = msh.geometry.x[msh.geometry.dofmaps[0][cells]]
    err = 0.0
    for lf in np.unique(lfs):
        sel = lfs == lf
        X, _ = _facet_points(msh, lf, Xf)
        xq = np.einsum("qk,cki->cqi", cel.tabulate(0, X)[0, :, :, 0], xc[sel])
        exact = 1 + xq[..., 0] + 2 * xq[..., 1] * xq[..., 2] + xq[..., 2] ** 2
        err = max(err, np.abs(l[sel] - exact).max())
    assert err < 1e-13
    msh.topology.create_entity_permutations()
    assert np.unique(msh.topology.get_facet_permutations()).size > 1


@serial_only
def test_tensor_valued_space():
    """Blocked tensor space (value shape (2, 2), bs = 4): ξ uses the row-major flattening."""
    msh = _tri(3)
    V = fem.functionspace(msh, ("Lagrange", 1, (2, 2)))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    a = (
        (1 + x[0]) * ufl.inner(u, v)
        + ufl.inner(ufl.grad(u), ufl.grad(v))
        + ufl.inner(ufl.div(u), ufl.dot(v, x))
    ) * ufl.dx
    op, _ = check_matrix(a)
    assert op.nxi == 12


def test_operator_jit_key_does_not_depend_on_earlier_forms():
    """The operators keep their ``ufl.diff`` nodes (FFCx applies the derivatives when it
    compiles), so no variable may carry UFL's running label count into them: the compiled
    ``fem.Expression`` of the same form built again has the same FFCx signature, i.e. hits the
    JIT cache. Checked for plain forms and for the hyperelastic pattern with the user's own
    ``F = ufl.variable(...)``, ``P = ufl.diff(psi, F)`` (the linearised residual). With
    counted labels every new form was a cache miss (the test suite took 5 min instead of 2.5;
    a Newton or growth loop that rebuilds its forms recompiles at every step)."""
    from ffcx.naming import compute_signature

    msh = mesh.create_unit_square(MPI.COMM_SELF, 2, 2)
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    w = fem.Function(V)
    X = np.array([[0.25, 0.25]])
    sigs = []
    for _ in range(2):
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        c = fem.Constant(msh, 2.0)
        a = (c * ufl.inner(ufl.grad(u), ufl.grad(v)) + ufl.inner(u, v)) * ufl.dx
        L = ufl.inner(ufl.as_vector([1.0, 2.0]), v) * ufl.dx
        F = ufl.variable(ufl.Identity(2) + ufl.grad(w))
        psi = ufl.tr(F.T * F) + ufl.det(F) ** 2
        residual = ufl.inner(ufl.diff(psi, F), ufl.grad(v)) * ufl.dx
        jacobian = ufl.derivative(residual, w, u)
        ops = [pointwise_bilinear(a), pointwise_linear(L), pointwise_bilinear(jacobian),
               pointwise_linear(residual)]
        sigs.append([compute_signature([(op.groups[0].operator, X)], "") for op in ops])
    assert sigs[0] == sigs[1]


@serial_only
def test_argument_free_factors_stay_unlowered_and_give_dolfinx_operators():
    """assembly/opaque.py: the argument-free factors of an integrand (a manufactured load
    -div(grad(u_e)), a flux dot(grad(u_e), n) on ds, a coefficient expression kappa(x)) are
    hidden from UFL's lowering and put back into the operator, which still reproduces
    dolfinx's assembly (TOL); where the lowering must see inside a factor (grad(f * u), a
    Gateaux derivative) nothing is hidden, and the operators are again dolfinx's."""
    from dolfinx_meshfree.assembly.opaque import hide_argument_free

    msh = _distorted_quad()
    V = fem.functionspace(msh, ("Lagrange", 2))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
    kappa = 1.0 + x[0] ** 2 * ufl.cos(x[1])
    n = ufl.FacetNormal(msh)
    L = -ufl.div(kappa * ufl.grad(ue)) * v * ufl.dx + ufl.dot(ufl.grad(ue), n) * v * ufl.ds
    a = ufl.inner(kappa * ufl.grad(u), ufl.grad(v)) * ufl.dx + ue * u * v * ufl.ds
    for itg in (*L.integrals(), *a.integrals()):
        _, back = hide_argument_free(itg.integrand(), msh.ufl_domain())
        assert back, "the argument-free factors are hidden"
        assert all(not ufl.algorithms.extract_type(s, ufl.classes.Argument)
                   for s in back.values())
    check_vector(L)
    check_matrix(a)
    # grad(f * u) needs grad(f): nothing inside a derivative of an argument is hidden
    f = ufl.sin(x[0]) + x[1]
    a2 = ufl.inner(ufl.grad(f * u), ufl.grad(v)) * ufl.dx
    assert hide_argument_free(a2.integrals()[0].integrand(), msh.ufl_domain())[1] == {}
    check_matrix(a2)
    # a Gateaux derivative: the lowering sees everything
    w = fem.Function(V)
    w.interpolate(lambda X: 1.0 + 0.1 * X[0] * X[1])
    J = ufl.derivative((1 + w**2) * ufl.inner(ufl.grad(w), ufl.grad(v)) * ufl.dx, w, u)
    assert hide_argument_free(J.integrals()[0].integrand(), msh.ufl_domain())[1] == {}
    check_matrix(J)
