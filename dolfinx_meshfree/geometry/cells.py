r"""Cell geometry of the coordinate map: Jacobians, FE basis tabulation, pull-back, facets, sizes.

The notation (:math:`F_T`, :math:`J`, :math:`K = J^+`, :math:`|\det J|`) is set out in
:func:`cell_geometry`. Every function works on arrays over many cells/points at once (no per-cell
Python loop) and is local to the calling rank (no communication).
"""

from __future__ import annotations

import functools
import weakref

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

__all__ = [
    "LOCATE_TOL",
    "cell_diameters",
    "cell_geometry",
    "cell_node_coordinates",
    "cell_volumes",
    "coordinate_element",
    "facet_geometry",
    "geometry_dofmap",
    "inside_reference",
    "pull_back",
    "push_forward",
    "tabulate_basis",
]

#: Tolerance (in reference coordinates) of the inside test of point location (``locate``).
LOCATE_TOL = 1e-10


# --------------------------------------------------------------------------------------------
# coordinate element and cell geometry
# --------------------------------------------------------------------------------------------
def coordinate_element(msh: dolfinx.mesh.Mesh) -> basix.finite_element.FiniteElement:
    """Basix element of the coordinate map (``CoordinateElement`` has no ``tabulate``).

    Args:
        msh: The mesh.

    Returns:
        The Lagrange element of degree/variant ``msh.geometry.cmaps[0]``.
    """
    cmap = msh.geometry.cmaps[0]
    return _lagrange(msh.basix_cell(), cmap.degree, int(cmap.variant))


@functools.lru_cache(maxsize=16)
def _lagrange(cell: basix.CellType, degree: int,
              variant: int) -> basix.finite_element.FiniteElement:
    """The basix Lagrange element (created once: 0.2 ms a call, per batch of cells)."""
    return basix.create_element(basix.ElementFamily.P, cell, degree, basix.LagrangeVariant(variant))


def push_forward(
    msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike, X: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Physical points ``x (nc, nq, gdim)`` of reference points ``X`` (``cell_geometry``'s x)."""
    cells = np.asarray(cells, dtype=np.int32)
    xc = cell_node_coordinates(msh, cells)
    tab, per_cell = _tabulate_points(coordinate_element(msh), np.asarray(X), len(cells), 0)
    return _contract_nodes(tab[0], xc, per_cell)


_GEOMETRY_DOFMAPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def geometry_dofmap(msh: dolfinx.mesh.Mesh) -> npt.NDArray[np.int32]:
    """``msh.geometry.dofmaps[0]``, kept per mesh (read-only).

    dolfinx copies the whole dofmap on every access (0.1 ms at 180k cells; a growth step
    gathered cell coordinates about 100 times); a mesh's geometry dofmap never changes.
    """
    dm = _GEOMETRY_DOFMAPS.get(msh)
    if dm is None:
        dm = np.asarray(msh.geometry.dofmaps[0])
        dm.flags.writeable = False
        _GEOMETRY_DOFMAPS[msh] = dm
    return dm


def cell_node_coordinates(
    msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Geometry node coordinates of cells, shape ``(nc, nnodes, gdim)``."""
    cells = np.asarray(cells, dtype=np.int32)
    gdim = msh.geometry.dim
    return msh.geometry.x[geometry_dofmap(msh)[cells], :gdim]


def dof_coordinates(V: dolfinx.fem.FunctionSpace) -> npt.NDArray[np.float64]:
    """``V.tabulate_dof_coordinates()`` with the dofs at mesh vertices exactly on the vertices.

    dolfinx pushes the reference dof points forward with basix tables whose zeros carry
    round-off (a P1 vertex's coordinate 0 comes out as -2.7e-18 on some CPUs); a function
    singular at an FE node then looks finite there. Dofs at vertices get the geometry's
    coordinates; the other dofs keep dolfinx's values.
    """
    x = V.tabulate_dof_coordinates().copy()
    msh = V.mesh
    nv = dolfinx.cpp.mesh.cell_num_vertices(msh.topology.cell_type)
    layout = V.dofmap.dof_layout
    local = [layout.entity_dofs(0, i) for i in range(nv)]
    if any(len(d) != 1 for d in local):
        return x
    dm = V.dofmap.list
    gdm = geometry_dofmap(msh)
    for i, (d,) in enumerate(local):
        x[dm[:, d]] = msh.geometry.x[gdm[:, i]]
    return x


def _inv_det(A: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray]:
    """Inverse and determinant of stacked square matrices (closed form up to 3x3).

    Batched LAPACK calls cost about 0.5 us per tiny matrix; the adjugate formulas are
    elementwise numpy operations over the whole stack.
    """
    n = A.shape[-1]
    if n == 1:
        d = A[..., 0, 0]
        return 1.0 / A, d
    if n == 2:
        a, b, c, e = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
        d = a * e - b * c
        inv = np.empty_like(A)
        inv[..., 0, 0] = e
        inv[..., 0, 1] = -b
        inv[..., 1, 0] = -c
        inv[..., 1, 1] = a
        return inv / d[..., None, None], d
    if n == 3:
        # adjugate: rows of the inverse are cross products of columns
        c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
        r0, r1, r2 = np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)
        d = np.einsum("...i,...i->...", c0, r0)
        inv = np.stack([r0, r1, r2], axis=-2)
        return inv / d[..., None, None], d
    return np.linalg.inv(A), np.linalg.det(A)


def _pinv(J: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray]:
    """``K = J^+`` and ``|det J|`` (pseudo-determinant if ``gdim > tdim``)."""
    gdim, tdim = J.shape[-2:]
    if gdim == tdim:
        K, d = _inv_det(J)
        return K, np.abs(d)
    Jt = np.swapaxes(J, -1, -2)
    JtJ = Jt @ J
    inv, d = _inv_det(JtJ)
    return inv @ Jt, np.sqrt(np.abs(d))


def _contract_nodes(tab: npt.NDArray, xc: npt.NDArray, per_cell: bool) -> npt.NDArray:
    """``out[c, q, i] = sum_k tab[(c,) q, k] xc[c, k, i]`` as one batched matmul."""
    if per_cell:
        return tab @ xc  # (c, q, k) @ (c, k, i)
    return np.matmul(tab[None], xc)  # (1, q, k) @ (c, k, i)


def _grad_ref_to_phys(K: npt.NDArray, dtab: npt.NDArray, per_cell: bool) -> npt.NDArray:
    """``dN[c,q,k,d] = sum_j K[c,q,j,d] dtab[j,(c,)q,k]``."""
    tab = dtab if per_cell else dtab[:, None]  # (tdim, c or 1, q, k)
    out = tab[0][..., None] * K[:, :, None, 0, :]  # a sum of tdim products: no einsum loops
    for j in range(1, K.shape[2]):
        out += tab[j][..., None] * K[:, :, None, j, :]
    return out


def _tabulate_points(
    el: basix.finite_element.FiniteElement, X: npt.NDArray[np.float64], nc: int, nderiv: int
) -> tuple[npt.NDArray, bool]:
    """Tabulate ``el`` at ``X`` (nq, tdim) or (nc, nq, tdim).

    Returns ``tab`` of shape ``(nderivs, nq, ndofs)`` (shared) or ``(nderivs, nc, nq, ndofs)``
    (per cell), and whether the points are per cell.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 2:
        return el.tabulate(nderiv, X)[..., 0], False
    if X.ndim != 3 or X.shape[0] != nc:
        raise ValueError(f"X must be (nq, tdim) or (nc={nc}, nq, tdim), got {X.shape}")
    ncx, nq, tdim = X.shape
    tab = el.tabulate(nderiv, X.reshape(-1, tdim))[..., 0]
    return tab.reshape(tab.shape[0], ncx, nq, tab.shape[-1]), True


def cell_geometry(
    msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike, X: npt.ArrayLike
) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray, npt.NDArray]:
    r"""Push-forward, Jacobian, |det J| and pseudo-inverse at reference points of many cells.

    Notation: a cell :math:`T` is the image of the reference cell :math:`\hat T` under the
    coordinate map :math:`x = F_T(X) = \sum_k \phi_k(X)\, x_k` (``x_k`` the geometry nodes,
    ``phi_k`` the basis of the coordinate element). :math:`J = \partial x / \partial X` has
    shape ``(gdim, tdim)``; :math:`K = J^+ = (J^T J)^{-1} J^T` (:math:`= J^{-1}` when
    ``gdim == tdim``) and :math:`|\det J| = \sqrt{\det (J^T J)}` (the pseudo-determinant on
    manifolds). Physical gradients of a reference basis function are
    :math:`\nabla N = K^T \hat\nabla \hat N`.

    Args:
        msh: The mesh.
        cells: Local cell indices, shape ``(nc,)``.
        X: Reference points, ``(nq, tdim)`` shared by all cells or ``(nc, nq, tdim)``.

    Returns:
        ``x (nc, nq, gdim)`` physical points :math:`F_T(X)`,
        ``J (nc, nq, gdim, tdim)`` with :math:`J_{ij} = \partial x_i/\partial X_j`,
        ``detJ (nc, nq)`` :math:`|\det J|` (pseudo-determinant on manifolds),
        ``K (nc, nq, tdim, gdim)`` :math:`= J^+`.
    """
    cells = np.asarray(cells, dtype=np.int32)
    tdim = msh.topology.dim
    xc = cell_node_coordinates(msh, cells)
    tab, per_cell = _tabulate_points(coordinate_element(msh), np.asarray(X), len(cells), 1)
    x = _contract_nodes(tab[0], xc, per_cell)
    J = np.stack([_contract_nodes(tab[1 + j], xc, per_cell) for j in range(tdim)], axis=-1)
    K, detJ = _pinv(J)
    return x, J, detJ, K


def tabulate_basis(
    V: dolfinx.fem.FunctionSpace,
    cells: npt.ArrayLike,
    X: npt.ArrayLike,
    K: npt.NDArray[np.float64] | None = None,
    derivatives: int = 1,
) -> tuple[npt.NDArray, npt.NDArray | None]:
    r"""Scalar FE basis values and physical gradients at reference points of many cells.

    For a blocked (vector) space the scalar sub-element is tabulated; the basis of unrolled dof
    ``k*bs + c`` is :math:`N_k e_c`. The dof order is that of ``V.dofmap.list[cells]``.

    Args:
        V: A Lagrange-type space (identity map, no dof transformations).
        cells: Local cell indices ``(nc,)``.
        X: Reference points ``(nq, tdim)`` or ``(nc, nq, tdim)``.
        K: Optional pseudo-inverse Jacobians ``(nc, nq, tdim, gdim)`` from
            :func:`cell_geometry` (computed if not given).
        derivatives: 1 (values and gradients) or 0 (values only: ``dN`` is None).

    Returns:
        ``N (nc, nq, ndofs)`` (a broadcast read-only view for shared ``X``) and
        ``dN (nc, nq, ndofs, gdim)`` with :math:`\nabla N_k = K^T \hat\nabla \hat N_k`.
    """
    if V.element.needs_dof_transformations:
        raise NotImplementedError(
            "tabulate_basis supports elements without dof transformations only "
            "(e.g. Lagrange); this element needs them"
        )
    el = V.element.basix_element
    if el.map_type != basix.MapType.identity:
        raise NotImplementedError("tabulate_basis supports identity-mapped elements only")
    cells = np.asarray(cells, dtype=np.int32)
    msh = V.mesh
    tdim = msh.topology.dim
    tab, per_cell = _tabulate_points(el, np.asarray(X), len(cells), 1 if derivatives else 0)
    N = tab[0] if per_cell else np.broadcast_to(tab[0][None], (len(cells), *tab[0].shape))
    if not derivatives:
        return N, None
    if K is None:
        K = cell_geometry(msh, cells, X)[3]
    return N, _grad_ref_to_phys(K, tab[1 : tdim + 1], per_cell)


# --------------------------------------------------------------------------------------------
# pull-back and the inside test
# --------------------------------------------------------------------------------------------
def _is_affine(msh: dolfinx.mesh.Mesh) -> bool:
    return msh.geometry.cmaps[0].degree == 1 and msh.topology.cell_type in (
        dolfinx.mesh.CellType.interval,
        dolfinx.mesh.CellType.triangle,
        dolfinx.mesh.CellType.tetrahedron,
    )


def pull_back(
    msh: dolfinx.mesh.Mesh,
    x: npt.ArrayLike,
    cells: npt.ArrayLike,
    tol: float = 1e-14,
    maxit: int = 30,
) -> npt.NDArray[np.float64]:
    r"""Reference coordinates :math:`X = F_T^{-1}(x)` of one point per cell, by vectorised Newton.

    Iterates :math:`X \leftarrow X + K(X)\,(x - F_T(X))` from the reference midpoint (a
    Gauss-Newton step on manifolds); exact after one step for affine cells.

    Args:
        msh: The mesh.
        x: Physical points ``(n, gdim)`` or ``(n, 3)``.
        cells: Local cell of each point, ``(n,)``.
        tol: Stop when the largest reference update is below ``tol``.
        maxit: Maximum number of Newton iterations.

    Returns:
        ``X (n, tdim)``.
    """
    gdim, tdim = msh.geometry.dim, msh.topology.dim
    x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1] if np.ndim(x) else 1)
    x = x[:, :gdim]
    cells = np.asarray(cells, dtype=np.int32)
    el = coordinate_element(msh)
    xc = cell_node_coordinates(msh, cells)
    mid = basix.geometry(msh.basix_cell()).mean(axis=0)
    X = np.tile(mid, (len(cells), 1))
    if len(cells) == 0:
        return X
    active = np.arange(len(cells))  # rows still iterating (converged rows are dropped)
    for _ in range(1 if _is_affine(msh) else maxit):
        Xa, xa = X[active], xc[active]
        tab = el.tabulate(1, Xa)[..., 0]
        xq = np.einsum("pk,pki->pi", tab[0], xa)
        J = np.einsum("jpk,pki->pij", tab[1 : tdim + 1], xa)
        dX = np.einsum("pij,pj->pi", _pinv(J)[0], x[active] - xq)
        X[active] = Xa + dX
        active = active[np.abs(dX).max(axis=1) >= tol]
        if len(active) == 0:
            break
    return X


def inside_reference(
    cell_type: basix.CellType, X: npt.NDArray[np.float64], tol: float = LOCATE_TOL
) -> npt.NDArray[np.bool_]:
    r"""Whether reference points lie in the (closed) reference cell, up to ``tol``.

    Simplices: :math:`X_i \ge -tol,\ \sum X_i \le 1 + tol`; quads/hexes:
    :math:`-tol \le X_i \le 1 + tol`.
    """
    X = np.asarray(X)
    if cell_type in (basix.CellType.interval, basix.CellType.quadrilateral,
                     basix.CellType.hexahedron):
        return np.all((X >= -tol) & (X <= 1.0 + tol), axis=-1)
    if cell_type in (basix.CellType.triangle, basix.CellType.tetrahedron):
        return (X.min(axis=-1) >= -tol) & (X.sum(axis=-1) <= 1.0 + tol)
    raise NotImplementedError(f"inside test not implemented for {cell_type.name}")


# --------------------------------------------------------------------------------------------
# facets, sizes
# --------------------------------------------------------------------------------------------
def facet_geometry(
    msh: dolfinx.mesh.Mesh,
    cells: npt.ArrayLike,
    local_facets: npt.ArrayLike,
    Xf: npt.ArrayLike,
) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray, npt.NDArray]:
    r"""Geometry at reference-facet points of (cell, local facet) pairs, for ``ds`` integrals.

    Local facet ``f`` of the reference cell is :math:`X = v_f + J^{ref}_f \hat X` (basix
    sub-entity geometry and reference facet Jacobians), :math:`\hat X` a point of the reference
    facet. The facet tangent map is :math:`J J^{ref}_f` (``gdim x (tdim-1)``) and the measure
    scale is :math:`ds = \sqrt{\det((J J^{ref}_f)^T J J^{ref}_f)}`, so that
    :math:`\sum_q w_q\, ds_q` is the facet area for a rule on the reference facet. The outward
    normal is :math:`n = K^T \hat n_f / |K^T \hat n_f|` with :math:`\hat n_f` the reference
    outward normal (on manifolds: the outward co-normal in the cell's tangent plane).

    Args:
        msh: The mesh.
        cells: Local cells ``(nc,)``.
        local_facets: Local facet index of each cell ``(nc,)``.
        Xf: Reference facet points ``(nqf, tdim - 1)``, or ``(nc, nqf, tdim - 1)`` per pair
            (the material sub-segments of cut facets).

    Returns:
        ``X (nc, nqf, tdim)`` reference-cell points, ``x (nc, nqf, gdim)`` physical points,
        ``ds (nc, nqf)`` measure scale, ``n (nc, nqf, gdim)`` outward unit normals.
    """
    cells = np.asarray(cells, dtype=np.int32)
    lf = np.asarray(local_facets, dtype=np.int64)
    Xf = np.asarray(Xf, dtype=np.float64)
    tdim = msh.topology.dim
    ct = msh.basix_cell()
    if Xf.ndim == 1:
        Xf = Xf.reshape(-1, tdim - 1)
    if Xf.ndim == 2:
        Xf = np.broadcast_to(Xf, (len(cells), *Xf.shape))
    ref_x = basix.geometry(ct)
    fverts = basix.topology(ct)[tdim - 1]
    v0 = np.array([ref_x[v[0]] for v in fverts])  # (nfacets, tdim), tiny per-facet-type loop
    if tdim == 1:
        Jref = np.zeros((len(fverts), 1, 0))
    else:
        Jref = np.asarray(basix.cell.facet_jacobians(ct)).reshape(len(fverts), tdim, tdim - 1)
    nref = np.asarray(basix.cell.facet_outward_normals(ct)).reshape(len(fverts), tdim)
    X = v0[lf][:, None, :] + np.einsum("cij,cqj->cqi", Jref[lf], Xf)
    x, J, _, K = cell_geometry(msh, cells, X)
    Jt = np.einsum("cqij,cjk->cqik", J, Jref[lf])
    if tdim == 1:
        ds = np.ones(x.shape[:2])
    else:
        ds = np.sqrt(np.abs(np.linalg.det(np.swapaxes(Jt, -1, -2) @ Jt)))
    nn = np.einsum("cqjd,cj->cqd", K, nref[lf])
    nn /= np.linalg.norm(nn, axis=-1, keepdims=True)
    return X, x, ds, nn


def cell_diameters(msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike) -> npt.NDArray[np.float64]:
    r"""Cell diameters :math:`h_T = \max_{k,l} |x_k - x_l|` over the geometry nodes.

    For straight-sided cells this is the largest vertex distance (dolfinx's ``h``).
    """
    xc = cell_node_coordinates(msh, cells)
    if xc.shape[0] == 0:
        return np.zeros(0)
    d = xc[:, :, None, :] - xc[:, None, :, :]
    return np.sqrt(np.einsum("cabi,cabi->cab", d, d).max(axis=(1, 2)))


def cell_volumes(msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike) -> npt.NDArray[np.float64]:
    r"""Cell volumes :math:`|T| = \int_{\hat T} |\det J|\, dX`.

    Uses a Gauss rule of degree ``tdim * cmap.degree`` (exact for polynomial ``det J``:
    affine, bilinear and trilinear cells).
    """
    tdim = msh.topology.dim
    cells = np.asarray(cells, dtype=np.int32)
    X, w = basix.make_quadrature(msh.basix_cell(), max(1, tdim * msh.geometry.cmaps[0].degree))
    if len(cells) == 0:
        return np.zeros(0)
    detJ = cell_geometry(msh, cells, X)[2]
    return detJ @ w
