r"""Vectorised cell geometry, FE basis tabulation, pull-back and point location.

Notation: a cell :math:`T` is the image of the reference cell :math:`\hat T` under the coordinate
map :math:`x = F_T(X) = \sum_k \phi_k(X)\, x_k` (``x_k`` the geometry nodes, ``phi_k`` the basis
of the coordinate element). :math:`J = \partial x / \partial X` has shape ``(gdim, tdim)``;
:math:`K = J^+ = (J^T J)^{-1} J^T` (:math:`= J^{-1}` when ``gdim == tdim``) and
:math:`|\det J| = \sqrt{\det (J^T J)}` (the pseudo-determinant on manifolds). Physical
gradients of a reference basis function are :math:`\nabla N = K^T \hat\nabla \hat N`.

Every function works on arrays over many cells/points at once (no per-cell Python loop) and is
local to the calling rank (no communication).
"""

from __future__ import annotations

import weakref

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import geometry as _dgeom

__all__ = [
    "PointsOutsideMeshError",
    "cell_diameters",
    "cell_geometry",
    "cell_node_coordinates",
    "cell_volumes",
    "coordinate_element",
    "facet_geometry",
    "inside_reference",
    "locate",
    "pull_back",
    "tabulate_basis",
]

#: Tolerance (in reference coordinates) of the inside test of :func:`locate`.
LOCATE_TOL = 1e-10


class PointsOutsideMeshError(ValueError):
    """Raised when points that must lie in the mesh do not.

    Either ``PointsOutsideMeshError(count, examples, bbox)``, which composes the message
    (count, a few example coordinates, their bounding box and the fix), or
    ``PointsOutsideMeshError(message)`` with a ready message.

    Args:
        count: Number of points outside the mesh (global count when raised collectively),
            or a complete message string.
        examples: A few of the offending coordinates, shape ``(k, gdim)``.
        bbox: ``(min, max)`` corners of the bounding box of the offending points (default:
            that of ``examples``).

    Attributes:
        count: The number of points (``None`` if built from a message without a count).
        examples: The example coordinates ``(k, gdim)`` (possibly empty).
        bbox: The bounding box or ``None``.
    """

    def __init__(
        self,
        count: int | str,
        examples: npt.ArrayLike | None = None,
        bbox: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    ):
        if isinstance(count, str):
            self.count = None
            head = count.split(" ", 1)[0]
            if head.isdigit():
                self.count = int(head)
            self.examples = np.zeros((0, 0))
            self.bbox = bbox
            super().__init__(count)
            return
        ex = np.asarray(examples if examples is not None else np.zeros((0, 0)), np.float64)
        ex = ex.reshape(-1, ex.shape[-1]) if ex.size else np.zeros((0, 0))
        self.count = int(count)
        self.examples = ex
        if bbox is None and ex.size:
            bbox = (ex.min(axis=0), ex.max(axis=0))
        self.bbox = bbox
        exs = "; ".join("(" + ", ".join(f"{v:.6g}" for v in p) + ")" for p in ex[:5])
        exs = f", e.g. {exs}" if exs else ""
        box = ""
        if bbox is not None:
            lo = ", ".join(f"{v:.6g}" for v in np.asarray(bbox[0]))
            hi = ", ".join(f"{v:.6g}" for v in np.asarray(bbox[1]))
            box = f" Their bounding box is [{lo}] x [{hi}]."
        super().__init__(
            f"{self.count} point(s) lie outside the mesh{exs}.{box} "
            "Fix: pass only points inside the mesh (filter them, e.g. with a `where` "
            "predicate or a distance test), or use a mesh that covers them."
        )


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
    return basix.create_element(
        basix.ElementFamily.P, msh.basix_cell(), cmap.degree, basix.LagrangeVariant(cmap.variant)
    )


def cell_node_coordinates(
    msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Geometry node coordinates of cells, shape ``(nc, nnodes, gdim)``."""
    cells = np.asarray(cells, dtype=np.int32)
    gdim = msh.geometry.dim
    return msh.geometry.x[msh.geometry.dofmaps[0][cells], :gdim]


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
    if per_cell:
        return np.einsum("cqjd,jcqk->cqkd", K, dtab)
    return np.einsum("cqjd,jqk->cqkd", K, dtab)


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
) -> tuple[npt.NDArray, npt.NDArray]:
    r"""Scalar FE basis values and physical gradients at reference points of many cells.

    For a blocked (vector) space the scalar sub-element is tabulated; the basis of unrolled dof
    ``k*bs + c`` is :math:`N_k e_c`. The dof order is that of ``V.dofmap.list[cells]``.

    Args:
        V: A Lagrange-type space (identity map, no dof transformations).
        cells: Local cell indices ``(nc,)``.
        X: Reference points ``(nq, tdim)`` or ``(nc, nq, tdim)``.
        K: Optional pseudo-inverse Jacobians ``(nc, nq, tdim, gdim)`` from
            :func:`cell_geometry` (computed if not given).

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
    if K is None:
        K = cell_geometry(msh, cells, X)[3]
    tab, per_cell = _tabulate_points(el, np.asarray(X), len(cells), 1)
    N = tab[0] if per_cell else np.broadcast_to(tab[0][None], (len(cells), *tab[0].shape))
    return N, _grad_ref_to_phys(K, tab[1 : tdim + 1], per_cell)


# --------------------------------------------------------------------------------------------
# pull-back and location
# --------------------------------------------------------------------------------------------
def _is_affine(msh: dolfinx.mesh.Mesh) -> bool:
    return msh.geometry.cmaps[0].degree == 1 and msh.topology.cell_type in (
        dolfinx.mesh.CellType.interval,
        dolfinx.mesh.CellType.triangle,
        dolfinx.mesh.CellType.tetrahedron,
    )


def _segment_d2(p, a, b):
    e = b - a
    t = np.clip(np.einsum("nd,nd->n", p - a, e) / np.einsum("nd,nd->n", e, e), 0.0, 1.0)
    r = p - a - t[:, None] * e
    return np.einsum("nd,nd->n", r, r)


def _triangle_d2(p, a, b, c):
    """Squared distance from points to triangles (any embedding dimension)."""
    e1, e2, w = b - a, c - a, p - a
    g11, g12, g22 = (np.einsum("nd,nd->n", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("nd,nd->n", w, e1), np.einsum("nd,nd->n", w, e2)
    det = g11 * g22 - g12**2
    s = (g22 * r1 - g12 * r2) / det
    t = (g11 * r2 - g12 * r1) / det
    inside = (s >= 0.0) & (t >= 0.0) & (s + t <= 1.0)
    r = w - s[:, None] * e1 - t[:, None] * e2
    d_in = np.einsum("nd,nd->n", r, r)
    d_edge = np.minimum(np.minimum(_segment_d2(p, a, b), _segment_d2(p, b, c)),
                        _segment_d2(p, a, c))
    return np.where(inside, d_in, d_edge)


def simplex_squared_distance(
    msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike, points: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Exact squared distance from ``points[i]`` to the affine simplex ``cells[i]``.

    Zero inside; outside, the minimum over the facets (point-segment and point-triangle
    distances by projection and clamping). Written here because
    ``dolfinx.geometry.squared_distance`` (GJK) overestimates some point-tetrahedron distances
    at lattice points, which dropped RK functions from cells they touch.

    Args:
        msh: Mesh of affine triangles or tetrahedra.
        cells: Local cells ``(n,)``.
        points: Points ``(n, gdim)``.
    """
    gdim = msh.geometry.dim
    v = cell_node_coordinates(msh, cells)  # (n, d+1, gdim)
    p = np.asarray(points, dtype=np.float64)[:, :gdim]
    if v.shape[1] == 3:
        return _triangle_d2(p, v[:, 0], v[:, 1], v[:, 2])
    if v.shape[1] != 4:
        raise ValueError("simplex_squared_distance needs triangles or tetrahedra")
    A = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], v[:, 3] - v[:, 0]], axis=2)
    lam = np.linalg.solve(A, (p - v[:, 0])[:, :, None])[:, :, 0]
    inside = (lam >= 0.0).all(axis=1) & (lam.sum(axis=1) <= 1.0)
    faces = ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))
    d = np.min([_triangle_d2(p, v[:, i], v[:, j], v[:, k]) for i, j, k in faces], axis=0)
    return np.where(inside, 0.0, d)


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


_TREES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _bb_tree(msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32] | None = None):
    """Bounding-box tree of local cells (all local cells are cached per mesh)."""
    tdim = msh.topology.dim
    if cells is not None:
        return _dgeom.bb_tree(msh, tdim, entities=np.asarray(cells, dtype=np.int32))
    try:
        tree = _TREES.get(msh)
    except TypeError:
        tree = None
    if tree is None:
        tree = _dgeom.bb_tree(msh, tdim)
        try:
            _TREES[msh] = tree
        except TypeError:
            pass
    return tree


def _test_pairs(
    msh: dolfinx.mesh.Mesh,
    x: npt.NDArray[np.float64],
    pid: npt.NDArray[np.int64],
    cand: npt.NDArray[np.int32],
    tol: float,
) -> npt.NDArray[np.bool_]:
    """Whether point ``x[pid[k]]`` lies in cell ``cand[k]`` for every candidate pair ``k``."""
    gdim, tdim = msh.geometry.dim, msh.topology.dim
    if len(cand) == 0:
        return np.zeros(0, dtype=bool)
    xp = x[pid]
    if _is_affine(msh):
        xc = cell_node_coordinates(msh, cand)  # (m, tdim+1, gdim)
        J = np.swapaxes(xc[:, 1:] - xc[:, :1], 1, 2)  # (m, gdim, tdim)
        K = _pinv(J)[0]
        r = xp - xc[:, 0]
        X = np.einsum("mij,mj->mi", K, r)
        ok = inside_reference(msh.basix_cell(), X, tol)
        if gdim > tdim:  # off-manifold distance
            res = r - np.einsum("mij,mj->mi", J, X)
            h = np.linalg.norm(J, axis=1).max(axis=1)
            ok &= np.linalg.norm(res, axis=1) <= tol * h
        return ok
    X = pull_back(msh, xp, cand)
    ok = inside_reference(msh.basix_cell(), X, tol)
    # guard against non-converged Newton iterations: the image must reproduce the point
    el = coordinate_element(msh)
    xc = cell_node_coordinates(msh, cand)
    xq = np.einsum("pk,pki->pi", el.tabulate(0, X)[0, :, :, 0], xc)
    h = np.linalg.norm(xc.max(axis=1) - xc.min(axis=1), axis=1)
    ok &= np.linalg.norm(xq - xp, axis=1) <= tol * np.maximum(h, 1e-300)
    return ok


def locate(
    msh: dolfinx.mesh.Mesh,
    x: npt.ArrayLike,
    cells_hint: npt.ArrayLike | None = None,
    tol: float = LOCATE_TOL,
    candidates: npt.ArrayLike | None = None,
) -> npt.NDArray[np.int32]:
    r"""Local cell (owned or ghost) containing each point, on this rank only.

    Candidates come from the dolfinx bounding-box tree; each candidate pair is then tested
    exactly. Affine simplices: :math:`X = K (x - x_0)` and the barycentric test
    :math:`X_i \ge -tol,\ \sum_i X_i \le 1 + tol`. Other cells: vectorised Newton
    :func:`pull_back`, the same inside test on :math:`X` and a residual check
    :math:`|F_T(X) - x| \le tol\, h_T`. ``tol`` is relative to the cell size (reference
    coordinates), so points on a facet (shared by several cells) are found; any containing
    cell is returned.

    Args:
        msh: The mesh.
        x: Points ``(n, gdim)`` or ``(n, 3)``.
        cells_hint: Optional guess ``(n,)`` (``-1`` for none), tested first.
        tol: Inside tolerance in reference coordinates.
        candidates: Optional subset of local cells to search (default: all local cells).

    Returns:
        ``cells (n,) int32``: a containing local cell, or ``-1`` if none on this rank.
    """
    gdim = msh.geometry.dim
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x.reshape(1, -1) if x.size else x.reshape(0, gdim)
    n = x.shape[0]
    xg = np.ascontiguousarray(x[:, :gdim])
    out = np.full(n, -1, dtype=np.int32)
    if n == 0:
        return out
    if candidates is not None and len(np.asarray(candidates)) == 0:
        return out
    todo = np.arange(n)
    if cells_hint is not None:
        hint = np.asarray(cells_hint, dtype=np.int32)
        if candidates is not None:
            hint = np.where(np.isin(hint, np.asarray(candidates)), hint, -1)
        has = np.flatnonzero(hint >= 0)
        ok = _test_pairs(msh, xg, has, hint[has], tol)
        out[has[ok]] = hint[has[ok]]
        todo = np.flatnonzero(out < 0)
    if len(todo) == 0:
        return out
    tree = _bb_tree(msh, None if candidates is None else np.asarray(candidates))
    x3 = np.zeros((len(todo), 3))
    x3[:, :gdim] = xg[todo]
    # pad the boxes test by a relative tolerance: points on a box face must be candidates
    coll = _dgeom.compute_collisions_points(tree, x3)
    offs = np.asarray(coll.offsets)
    cand = np.asarray(coll.array, dtype=np.int32)
    pid = np.repeat(todo, np.diff(offs))
    ok = _test_pairs(msh, xg, pid, cand, tol)
    first_pid, first = np.unique(pid[ok], return_index=True)
    out[first_pid] = cand[ok][first]
    return out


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
        Xf: Reference facet points ``(nqf, tdim - 1)``.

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
    ref_x = basix.geometry(ct)
    fverts = basix.topology(ct)[tdim - 1]
    v0 = np.array([ref_x[v[0]] for v in fverts])  # (nfacets, tdim), tiny per-facet-type loop
    if tdim == 1:
        Jref = np.zeros((len(fverts), 1, 0))
    else:
        Jref = np.asarray(basix.cell.facet_jacobians(ct)).reshape(len(fverts), tdim, tdim - 1)
    nref = np.asarray(basix.cell.facet_outward_normals(ct)).reshape(len(fverts), tdim)
    X = v0[lf][:, None, :] + np.einsum("cij,qj->cqi", Jref[lf], Xf)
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
