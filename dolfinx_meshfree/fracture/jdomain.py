"""Domain of the interaction integral: tip size, boundary distance, q radius, quadrature groups.

Also the gradient callables (:func:`fe_gradient`, :func:`analytic_gradient`) that feed the
actual field to :func:`~.sif.interaction_integral`. Reductions are collective (MPI).
"""

from __future__ import annotations

from collections.abc import Callable

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..arrays import unique
from ..geometry import (
    cell_diameters,
    cell_geometry,
    cell_node_coordinates,
    locate,
    pull_back,
    tabulate_basis,
)
from ..quadrature.rules import QuadratureRule, subcell_rule
from . import williams
from .mesh_polygons import owned_polygons

__all__ = [
    "DEFAULT_DEGREE",
    "DEFAULT_SUBDIVISIONS",
    "GradientCallable",
    "analytic_gradient",
    "fe_gradient",
]

#: ``grad_u(cells, X) -> (nc, nq, 2, 2)``: displacement gradients ``du_i/dx_j`` at reference
#: points ``X`` (``(nq, tdim)`` shared or ``(nc, nq, tdim)`` per cell) of owned local cells.
GradientCallable = Callable[[npt.NDArray[np.int32], npt.NDArray[np.float64]], npt.NDArray]

#: Gauss degree of the default rule (per sub-cell / per crack-split piece).
DEFAULT_DEGREE = 8
#: Sub-cells per edge of the default rule on cells not split by the crack.
DEFAULT_SUBDIVISIONS = 2
#: Cells whose vertices are all farther than ``FAR_RATIO`` diameters from the tip get one
#: sub-cell (the auxiliary field is smooth on them).
FAR_RATIO = 4.0
#: Default outer radius in units of the tip cell size, and inner/outer radius ratio.
DEFAULT_RADIUS_FACTOR = 4.0
DEFAULT_INNER_RATIO = 0.5
#: Smallest default disc of :func:`stress_intensity_factors` next to a kink, in tip cell sizes
#: over the degree p: on P1 its plateau ``q = 1`` still covers the tip cells (``R_in = h_tip``).
MIN_RADIUS_FACTOR = 2.0
#: Crack vertices seen from the tip within this angle (rad) of the crack's line behind the tip
#: are not kinks: a straight run of growth steps is straight to ~1e-3 rad.
KINK_ANGLE = 1e-2


# --------------------------------------------------------------------------------------------
# gradient providers
# --------------------------------------------------------------------------------------------
def fe_gradient(u) -> GradientCallable:
    r"""Gradient callable of a dolfinx vector ``Function`` (or of an enriched function).

    For a dolfinx Function in a blocked Lagrange space,
    :math:`\nabla u(X) = \sum_k a_{k} \otimes \nabla N_k(X)` with the basis of
    :func:`~dolfinx_meshfree.geometry.tabulate_basis` and the local coefficients (owned and
    ghost: call ``u.x.scatter_forward()`` after changing owned values). An object with
    ``values_on_cells(cells, X, gradient=True) -> (values, grads)`` (the enriched function) is
    wrapped as is.

    Args:
        u: The displacement.

    Returns:
        ``grad_u(cells, X) -> (nc, nq, bs, gdim)``.
    """
    if hasattr(u, "values_on_cells"):

        def grad_enriched(cells, X):
            return u.values_on_cells(np.asarray(cells, np.int32), np.asarray(X), True)[1]

        return grad_enriched
    V = u.function_space
    bs = V.dofmap.index_map_bs
    dofs = V.dofmap.list
    arr = u.x.array

    def grad_fe(cells, X):
        cells = np.asarray(cells, dtype=np.int32)
        _, dN = tabulate_basis(V, cells, X)
        idx = dofs[cells][:, :, None] * bs + np.arange(bs)
        return np.einsum("cqkd,ckb->cqbd", dN, arr[idx])

    return grad_fe


def analytic_gradient(
    msh: dolfinx.mesh.Mesh, func: Callable[[npt.NDArray[np.float64]], npt.NDArray]
) -> GradientCallable:
    """Gradient callable from a function of physical points.

    Args:
        msh: The mesh.
        func: ``func(x (n, 2)) -> (n, 2, 2)``, e.g. a closure over
            :func:`dolfinx_meshfree.fracture.williams.displacement_gradient`.

    Returns:
        ``grad_u(cells, X)`` evaluating ``func`` at the physical images of ``X``.
    """

    def grad(cells, X):
        x = cell_geometry(msh, cells, X)[0]
        nc, nq = x.shape[:2]
        return np.asarray(func(x.reshape(-1, x.shape[-1])[:, :2])).reshape(nc, nq, 2, 2)

    return grad


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _vertex_element(msh: dolfinx.mesh.Mesh) -> basix.finite_element.FiniteElement:
    return basix.create_element(basix.ElementFamily.P, msh.basix_cell(), 1)


def _num_vertices(msh: dolfinx.mesh.Mesh) -> int:
    return len(basix.geometry(msh.basix_cell()))


def _tip_size(msh, t, comm) -> float:
    """Largest diameter of owned cells whose vertices come within one diameter of the tip.

    The owned cells' polygons and boxes are the mesh's (:func:`.mesh_polygons.owned_polygons`):
    a box test against the tip's distance picks the few cells whose diameters are computed.
    """
    op = owned_polygons(msh)
    loc = 0.0
    if len(op.cells):
        # per-vertex columns: numpy's reductions over an axis of length 3 or 2 cost 5x more
        cols = [op.P[:, i] for i in range(op.P.shape[1])]
        d = np.sqrt(np.minimum.reduce([(c[:, 0] - t[0]) ** 2 + (c[:, 1] - t[1]) ** 2
                                       for c in cols]))
        ext = op.boxes[1] - op.boxes[0]
        pre = np.flatnonzero(d <= np.hypot(ext[:, 0], ext[:, 1]) * (1 + 1e-12))  # bbox >= diam
        if len(pre):
            h = cell_diameters(msh, op.cells[pre])
            near = d[pre] <= h * (1 + 1e-12)
            loc = float(h[near].max()) if near.any() else 0.0
    return comm.allreduce(loc, op=MPI.MAX)


def _boundary_distance(msh, t, R, h, comm) -> float:
    """Distance from the tip to exterior facets, ignoring facets on the crack line behind it."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    loc = np.inf
    if len(facets):
        g = dolfinx.mesh.entities_to_geometry(msh, tdim - 1, facets, False)
        xf = msh.geometry.x[g[:, :2], :2]  # the two end vertices of each 2D facet
        a, b = xf[:, 0], xf[:, 1]
        la, lb = (a - t) @ R, (b - t) @ R
        tol = 1e-8 * h
        on_crack = (np.abs(la[:, 1]) <= tol) & (np.abs(lb[:, 1]) <= tol)
        on_crack &= (la[:, 0] <= tol) & (lb[:, 0] <= tol)
        ab = b - a
        s = np.clip(np.einsum("fi,fi->f", t - a, ab) / np.einsum("fi,fi->f", ab, ab), 0, 1)
        dist = np.linalg.norm(a + s[:, None] * ab - t, axis=1)
        dist = dist[~on_crack]
        if len(dist):
            loc = float(dist.min())
    return comm.allreduce(loc, op=MPI.MIN)


def _crack_split_rule(
    yv: npt.NDArray[np.float64], base: QuadratureRule
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""Reference points/weights on triangles split along the zero line of a linear function.

    ``yv (nc, 3)`` are the vertex values of the (affine) distance to the crack line, with a sign
    change in every cell. With the lone-sign vertex :math:`V_i`, the cuts
    :math:`p_j = V_i + t_j (V_j - V_i)`, :math:`t_j = y_i/(y_i - y_j)`, split the cell into
    :math:`(V_i, p_j, p_k)`, :math:`(p_j, V_j, V_k)`, :math:`(p_j, V_k, p_k)`; the base rule is
    mapped onto each piece (weights times :math:`|\det A|`).
    """
    nc = yv.shape[0]
    V = basix.geometry(basix.CellType.triangle)  # (3, 2)
    pos = yv > 0
    npos = pos.sum(axis=1)
    lone = np.where(npos == 1, np.argmax(pos, axis=1), np.argmin(pos, axis=1))
    j, k = (lone + 1) % 3, (lone + 2) % 3
    rows = np.arange(nc)
    yi, yj, yk = yv[rows, lone], yv[rows, j], yv[rows, k]
    Vi, Vj, Vk = V[lone], V[j], V[k]
    pj = Vi + (yi / (yi - yj))[:, None] * (Vj - Vi)
    pk = Vi + (yi / (yi - yk))[:, None] * (Vk - Vi)
    pieces = [(Vi, pj, pk), (pj, Vj, Vk), (pj, Vk, pk)]
    Xs, ws = [], []
    for v0, v1, v2 in pieces:
        A = np.stack([v1 - v0, v2 - v0], axis=-1)  # (nc, 2, 2), columns = edges
        Xs.append(v0[:, None, :] + np.einsum("cij,qj->cqi", A, base.points))
        det = np.abs(A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0])
        ws.append(det[:, None] * base.weights[None, :])
    return np.concatenate(Xs, axis=1), np.concatenate(ws, axis=1)


def _groups(msh, cells, rule, t, R, h):
    """Yield ``(idx, X, w)``: rows ``idx`` of ``cells`` and their reference points/weights.

    ``X``/``w`` are shared ``(nq, tdim)``/``(nq,)`` or per cell ``(nc, nq, tdim)``/``(nc, nq)``.
    """
    every = np.arange(len(cells))
    if isinstance(rule, QuadratureRule):
        yield every, rule.points, rule.weights
        return
    if rule is None:
        yield from _default_groups(msh, cells, t, R, h)
        return
    out = rule(cells)
    if not isinstance(out, list):
        X, w = out
        yield every, np.asarray(X, np.float64), np.asarray(w, np.float64)
        return
    # [(group_cells, X, w), ...]: these cells get the given rules, the others the default
    order = np.argsort(cells, kind="stable")
    covered = np.zeros(len(cells), dtype=bool)
    for gcells, X, w in out:
        gcells = np.asarray(gcells, dtype=np.int32).reshape(-1)
        X, w = np.asarray(X, np.float64), np.asarray(w, np.float64)
        pos = np.minimum(np.searchsorted(cells[order], gcells), max(len(cells) - 1, 0))
        keep = (cells[order][pos] == gcells) if len(cells) else np.zeros(len(gcells), bool)
        rows = order[pos[keep]]
        if covered[rows].any() or len(unique(rows)) != len(rows):
            raise ValueError("rule(cells) groups must not repeat a cell")
        covered[rows] = True
        if X.ndim == 3:
            X = X[keep]
        if w.ndim == 2:
            w = w[keep]
        yield rows, X, w
    rest = every[~covered]
    for idx, X, w in _default_groups(msh, cells[rest], t, R, h):
        yield rest[idx], X, w


def _default_groups(msh, cells, t, R, h):
    """The default rule of the interaction integral as ``(idx, X, w)`` groups.

    On affine triangles crossed by the crack line (the line through the
    tip along the direction), the cell is split along it into three triangles, each with a Gauss
    rule of degree ``DEFAULT_DEGREE``, so fields discontinuous across a straight crack inside a
    cell are integrated accurately; other cells get a sub-cell Gauss rule
    (``DEFAULT_SUBDIVISIONS`` per edge, degree ``DEFAULT_DEGREE``; one sub-cell for cells farther
    than ``FAR_RATIO`` diameters from the tip). Quadrilaterals and curved (P2-geometry) cells are
    not split. Curved cracks, kinks or other cuts inside the annulus: pass ``rule``. Cells are
    processed in vectorised blocks of ``CHUNK``.
    """
    every = np.arange(len(cells))
    ct = msh.basix_cell()
    affine_tri = ct == basix.CellType.triangle and msh.geometry.cmaps[0].degree == 1
    cut = np.zeros(len(cells), dtype=bool)
    if affine_tri and len(cells):
        yv = ((cell_node_coordinates(msh, cells)[:, :3, :2] - t) @ R)[:, :, 1]
        tol = 1e-12 * h
        cut = (yv.max(axis=1) > tol) & (yv.min(axis=1) < -tol)
        if cut.any():
            X, w = _crack_split_rule(yv[cut], subcell_rule(ct, DEFAULT_DEGREE, 1))
            yield every[cut], X, w
    # cells far from the tip relative to their size see a smooth auxiliary field: one sub-cell
    rest = every[~cut]
    xv = cell_node_coordinates(msh, cells[rest])[:, : _num_vertices(msh), :2]
    far = np.linalg.norm(xv - t, axis=-1).min(axis=1) > FAR_RATIO * cell_diameters(
        msh, cells[rest]
    )
    for sel, sub in ((far, 1), (~far, DEFAULT_SUBDIVISIONS)):
        base = subcell_rule(ct, DEFAULT_DEGREE, sub)
        yield rest[sel], base.points, base.weights


def _q_at_tip(msh, t, qfun, comm) -> float:
    """Value of the vertex interpolant of ``q`` at the tip (1 unless R_in < tip cell size)."""
    c = locate(msh, t[None, :])[0]
    val = -np.inf
    if c >= 0:
        X = pull_back(msh, t[None, :], np.array([c], dtype=np.int32))
        xv = cell_node_coordinates(msh, [c])[0, : _num_vertices(msh), :2]
        val = float(_vertex_element(msh).tabulate(0, X)[0, 0, :, 0] @ qfun(xv))
    return comm.allreduce(val, op=MPI.MAX)


def _straight_length(points: npt.NDArray[np.float64], t) -> float:
    """Length of the crack behind tip ``t`` that is straight to :data:`KINK_ANGLE`.

    The distance to the last polyline vertex before the first one (walking back from the tip)
    that leaves the tip's line by more than the angle; the distance to the far end if none does.
    """
    tp = np.asarray(t.position, dtype=np.float64)
    back = (points[::-1] if t.end == 1 else points)[1:] - tp  # vertices from the tip backwards
    dist = np.linalg.norm(back, axis=1)
    keep = dist > 0.0
    back, dist = back[keep], dist[keep]
    if len(dist) == 0:
        return np.inf
    cos = (back @ -np.asarray(t.direction, dtype=np.float64)) / dist
    off = np.flatnonzero(cos < np.cos(KINK_ANGLE))
    if len(off) == 0:
        return float(dist[-1])
    return float(dist[max(off[0] - 1, 0)])


def _sif_radius(msh, crack, t, degree: int = 1) -> float:
    r"""Default q-disc radius at tip ``t`` (see :func:`stress_intensity_factors`).

    :math:`R = \max(\min(\max(0.9 d, 4 h_{tip}), 0.9 d_k), 2 h_{tip} / p)`: :math:`d` the distance
    to the boundary and to the other crack vertices, :math:`d_k` the distance to the boundary
    and to where the crack behind the tip turns (:func:`_straight_length`; the auxiliary fields
    assume straight faces). So a disc of at least 4 h_tip, but across a kink only where it would
    otherwise be smaller than 2 h_tip / p (``degree`` p of the field).

    Measured on the growing edge crack (``benchmarks/bench_growth.py``, P1, n = 41 / 81 / 121):
    kinked growth (5 kinks of 0.05), path error 1.2e-4 / 3.7e-5 / 1.9e-5 (at least 4 h_tip,
    the kinks in the disc: 8.0e-4 / 1.4e-4 / 1.9e-5; both with the branch functions following
    the kinks, ``CrackTip._wedge``); straight growth unchanged. At least 2 h_tip everywhere:
    straight K_I not converging (max error 0.17 / 0.041 / 0.042 %, against 0.26 / 0.044 /
    0.018 %); not bounded by collinear vertices: O(h^2), but 0.36 / 0.094 / 0.041 %. P2 (n = 21
    / 41): kinked path error 9.2e-5 / 9.8e-6 (at least 4 h_tip: 1.2e-3 at n = 21; the floor
    2 h_tip: 3.0e-4), straight growth unchanged.
    """
    comm = msh.comm
    tp = np.asarray(t.position, dtype=np.float64)
    h_tip = _tip_size(msh, tp, comm)
    _, frame = williams._frame(tp, t.direction)
    d_bnd = _boundary_distance(msh, tp, frame, h_tip, comm)
    pts = np.asarray(crack.points, dtype=np.float64)
    d_pts = np.linalg.norm(pts - tp, axis=1)
    d_pts = d_pts[d_pts > 1e-12 * max(h_tip, 1e-300)]
    d = min(d_bnd, d_pts.min() if len(d_pts) else np.inf)
    d_kink = min(d_bnd, _straight_length(pts, t))
    R = min(max(0.9 * d, DEFAULT_RADIUS_FACTOR * h_tip), 0.9 * d_kink)
    return float(max(R, MIN_RADIUS_FACTOR * h_tip / max(int(degree), 1)))
