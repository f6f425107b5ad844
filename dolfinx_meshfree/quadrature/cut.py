"""Quadrature on 2D cells cut by a crack polyline: cell polygons, line splitting, the cut rule.

:func:`split_cells` splits the physical cell polygon into convex pieces on one side of the crack
and maps a Gauss rule onto their fan triangles (:class:`CutRule`, physical weights ``wdet``); the
polygon helpers also serve the tip rule (:mod:`.tip`) and the level-set tests of the crack.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..geometry import cell_geometry, cell_node_coordinates, pull_back

if TYPE_CHECKING:  # pragma: no cover
    from ..fracture.crack import Crack

__all__ = [
    "CutRule",
    "cell_polygons",
    "polygon_boxes",
    "polygon_diameters",
    "polyline_crossings",
    "segments_touch_polygons",
    "side_areas",
    "split_cells",
]

#: Triangles whose area is below this fraction of the cell area are dropped.
AREA_TOL = 1e-14


@dataclass(frozen=True)
class CutRule:
    r"""A padded per-cell quadrature rule on cut or tip cells.

    Both rules (:func:`split_cells`, :func:`~.tip.tip_rule`) split the *physical* (straight-sided)
    cell polygon into convex pieces that lie on one side of the crack, fan every piece into
    triangles and map a rule onto each triangle. The result is this padded per-cell rule
    with reference points (for tabulating the FE basis) and **physical weights**
    ``wdet``:

    .. math::

        \int_T f\,dx \approx \sum_q \mathtt{wdet}_{cq}\, f(x_{cq}), \qquad
        \mathtt{wdet}_{cq} = \mathtt{w}_{cq}\, |\det J(X_{cq})| .

    ``wdet`` is exact for polynomials (in physical coordinates) of the rule's degree on every
    triangle, so :math:`\sum_q \mathtt{wdet}_{cq}` is the cell area (padding weight 0). The
    reference weights ``w = wdet / |det J(X)|`` sum to the reference area exactly for affine cells
    (triangles); for bilinear quads, whose reference image of a straight crack is curved, they sum
    to it only up to the quadrature error of the rational integrand :math:`1/|\det J|`.

    Attributes:
        cells: Local cell indices ``(nc,)``.
        X: Reference points ``(nc, nq_max, 2)`` (padding: the reference midpoint).
        x: Physical points ``(nc, nq_max, 2)``.
        wdet: Physical weights ``(nc, nq_max)`` (``w |det J|``); padding 0.
        w: Reference weights ``(nc, nq_max)`` (``wdet / |det J(X)|``); padding 0.
        side: ``(nc, nq_max)`` int8, ``+1`` where the crack's signed distance is ``>= 0``,
            ``-1`` where it is negative (padding ``+1``).
        num_points: Number of real (non-padding) points per cell ``(nc,)``.
    """

    cells: npt.NDArray[np.int32]
    X: npt.NDArray[np.float64]
    x: npt.NDArray[np.float64]
    wdet: npt.NDArray[np.float64]
    w: npt.NDArray[np.float64]
    side: npt.NDArray[np.int8]
    num_points: npt.NDArray[np.int64]


# --------------------------------------------------------------------------------------------
# polygons and intersection tests
# --------------------------------------------------------------------------------------------
def _cross(a: npt.NDArray, b: npt.NDArray) -> npt.NDArray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def cell_polygons(msh: dolfinx.mesh.Mesh, cells: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Counter-clockwise vertex polygons of triangle or quadrilateral cells.

    Only the cell vertices are used (straight-sided P1/P2 triangles, Q1/Q2 quadrilaterals);
    basix numbers quadrilateral vertices ``(0,0), (1,0), (0,1), (1,1)``, so the boundary cycle
    is ``0, 1, 3, 2``.

    Args:
        msh: A 2D mesh of triangles or quadrilaterals.
        cells: Local cell indices ``(nc,)``.

    Returns:
        ``(nc, nv, 2)`` vertex coordinates (``nv = 3`` or ``4``), counter-clockwise.
    """
    ct = msh.topology.cell_type
    xc = cell_node_coordinates(msh, cells)[..., :2]
    if ct == dolfinx.mesh.CellType.triangle:
        P = xc[:, :3]
    elif ct == dolfinx.mesh.CellType.quadrilateral:
        P = xc[:, [0, 1, 3, 2]]
    else:
        raise NotImplementedError(f"crack geometry supports triangles and quads, not {ct.name}")
    P = np.ascontiguousarray(P, dtype=np.float64)
    area2 = np.sum(_cross(P, np.roll(P, -1, axis=1)), axis=1)
    P[area2 < 0] = P[area2 < 0, ::-1]
    return P


def polygon_boxes(P: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray]:
    """Bounding boxes ``(lo, hi)``, each ``(nc, 2)``, of polygons ``(nc, nv, 2)``."""
    cols = [P[:, i] for i in range(P.shape[1])]
    return np.minimum.reduce(cols), np.maximum.reduce(cols)


def segments_touch_polygons(
    P: npt.NDArray[np.float64],
    a: npt.ArrayLike,
    b: npt.ArrayLike,
    tol: npt.ArrayLike,
    boxes: tuple[npt.NDArray, npt.NDArray] | None = None,
) -> npt.NDArray[np.bool_]:
    r"""Whether the segment ``[a, b]`` meets each closed convex polygon, up to ``tol``.

    Separating-axis test: two convex sets are disjoint iff their projections on one of the
    edge normals (of the polygon, or the segment's normal) are disjoint. The projections are
    compared with a margin ``tol`` (a length), so touching within ``tol`` counts as meeting.
    ``a == b`` tests a point.

    Args:
        P: Polygons ``(nc, nv, 2)`` (any orientation, convex).
        a: Segment start ``(2,)``.
        b: Segment end ``(2,)``.
        tol: Margin, scalar or ``(nc,)``.
        boxes: Optional precomputed bounding boxes ``(lo, hi)``, each ``(nc, 2)``
            (:func:`polygon_boxes`).

    Returns:
        ``(nc,)`` bool.
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    tol = np.broadcast_to(np.asarray(tol, np.float64), P.shape[:1])
    # bounding-box pre-filter (cheap), then the exact test on the few survivors
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    plo, phi = polygon_boxes(P) if boxes is None else boxes
    # (per coordinate: numpy's all() over an axis of length 2 costs several times more)
    out = ((plo[:, 0] <= hi[0] + tol) & (phi[:, 0] >= lo[0] - tol)
           & (plo[:, 1] <= hi[1] + tol) & (phi[:, 1] >= lo[1] - tol))
    idx = np.flatnonzero(out)
    if len(idx) == 0:
        return out
    Pc, tc = P[idx], tol[idx]
    e = np.roll(Pc, -1, axis=1) - Pc  # (nc, nv, 2)
    nrm = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-300)
    seg = b - a
    L = np.linalg.norm(seg)
    if L > 0:
        ns = np.array([-seg[1], seg[0]]) / L
        nrm = np.concatenate([nrm, np.broadcast_to(ns, (Pc.shape[0], 1, 2))], axis=1)
    pp = np.einsum("cvi,cai->cav", Pc, nrm)  # (nc, naxes, nv)
    pa = np.einsum("cai,i->ca", nrm, a)
    pb = np.einsum("cai,i->ca", nrm, b)
    smin, smax = np.minimum(pa, pb), np.maximum(pa, pb)
    sep = (pp.max(axis=2) < smin - tc[:, None]) | (smax < pp.min(axis=2) - tc[:, None])
    out[idx] = ~np.any(sep, axis=1)
    return out


def polyline_crossings(points: npt.NDArray, a: npt.ArrayLike,
                       b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    r"""Where the segments :math:`a \to b` first cross the polyline ``points`` ``(k+1, 2)``.

    Args:
        points: The polyline.
        a: Start points ``(n, 2)`` (or ``(n, 3)``, the third coordinate is ignored).
        b: End points, same shape.

    Returns:
        ``s (n,)``: the smallest :math:`s \in (0, 1)` with :math:`a + s(b - a)` on the
        polyline (touching at :math:`a` or :math:`b`, or running along it, does not count),
        NaN where the segment does not cross it.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, np.shape(a)[-1])[:, :2]
    b = np.asarray(b, dtype=np.float64).reshape(-1, np.shape(b)[-1])[:, :2]
    d = (b - a)[:, None, :]  # (n, 1, 2)
    e = np.diff(points, axis=0)[None]  # (1, k, 2)
    w = points[:-1][None] - a[:, None, :]  # a + s d = p_j + r e_j
    den = _cross(d, e)
    par = np.abs(den) <= 1e-14 * np.linalg.norm(d, axis=-1) * np.linalg.norm(e, axis=-1)
    den = np.where(par, 1.0, den)
    s, r = _cross(w, e) / den, _cross(w, d) / den
    eps = 1e-12
    hit = ~par & (s > eps) & (s < 1.0 - eps) & (r >= -eps) & (r <= 1.0 + eps)
    s = np.where(hit, s, np.inf).min(axis=1)
    return np.where(np.isfinite(s), s, np.nan)


def _clip(
    P: npt.NDArray[np.float64],
    nv: npt.NDArray[np.int64],
    a: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    tol: npt.NDArray[np.float64],
) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray, npt.NDArray]:
    r"""Split convex polygons by lines (vectorised Sutherland-Hodgman on padded arrays).

    Polygon ``m`` (first ``nv[m]`` rows of ``P[m]``) is split by the line
    :math:`d(x) = (x - a_m)\cdot n_m = 0`; vertex distances :math:`|d| < tol_m` are set to 0.

    Returns:
        ``(Pp, nvp, Pm, nvm)``: the parts with :math:`d \ge 0` and :math:`d \le 0`, padded to
        ``nv_max + 1`` vertices; counts below 3 mean an empty part.
    """
    m, V, _ = P.shape
    d = np.einsum("mvi,mi->mv", P - a[:, None, :], n)
    d[np.abs(d) < tol[:, None]] = 0.0
    out = [np.zeros((m, V + 1, 2)), np.zeros((m, V + 1, 2))]
    cnt = [np.zeros(m, np.int64), np.zeros(m, np.int64)]
    rows = np.arange(m)
    for i in range(V):
        valid = i < nv
        j = np.where(i + 1 < nv, i + 1, 0)
        pi, pj = P[:, i], P[rows, j]
        di, dj = d[:, i], d[rows, j]
        cross = valid & (di * dj < 0.0)
        t = np.where(cross, di / np.where(cross, di - dj, 1.0), 0.0)
        q = pi + t[:, None] * (pj - pi)
        for k, keep in enumerate((valid & (di >= 0.0), valid & (di <= 0.0))):
            r = rows[keep]
            out[k][r, cnt[k][keep]] = pi[keep]
            cnt[k] += keep
            r = rows[cross]
            out[k][r, cnt[k][cross]] = q[cross]
            cnt[k] += cross
    return out[0], cnt[0], out[1], cnt[1]


def _line_frames(crack: Crack) -> tuple[npt.NDArray, npt.NDArray]:
    """Point and unit normal of every segment line, ``(k, 2)`` each."""
    return crack.points[:-1], crack.normals


def _active_lines(P: npt.NDArray, crack: Crack, tol: npt.NDArray, rays: bool) -> npt.NDArray:
    """``(nc, k)``: the line of segment ``j`` must split the polygon of cell ``c``.

    A segment touching the closed polygon activates its line; with ``rays``, so does the ray
    extending an end segment beyond the crack end (the sign of the distance flips across it).
    """
    pts = crack.points
    k = len(pts) - 1
    act = np.zeros((P.shape[0], k), dtype=bool)
    for j in range(k):  # few segments; vectorised over cells
        act[:, j] = segments_touch_polygons(P, pts[j], pts[j + 1], tol)
    if rays and len(P) and k:
        ext = np.ptp(P.reshape(-1, 2), axis=0).max() + np.ptp(pts, axis=0).max()
        far = 4.0 * ext + 1.0
        d0 = -crack.tangents[0]
        d1 = crack.tangents[-1]
        act[:, 0] |= segments_touch_polygons(P, pts[0], pts[0] + far * d0, tol)
        act[:, -1] |= segments_touch_polygons(P, pts[-1], pts[-1] + far * d1, tol)
    return act


def _split_by_lines(
    P: npt.NDArray, nv: npt.NDArray, owner: npt.NDArray, act: npt.NDArray, crack: Crack,
    tol: npt.NDArray,
) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray]:
    """Clip polygons successively by the active segment lines of their cell.

    Args:
        P: Polygons ``(m, V, 2)``.
        nv: Their vertex counts ``(m,)``.
        owner: Their cell row ``(m,)``.
        act: ``(nc, k)`` active lines per cell row.
        crack: The crack.
        tol: ``(nc,)`` snapping distances per cell row.

    Returns:
        ``(P, nv, owner)`` of the non-empty convex pieces.
    """
    A, N = _line_frames(crack)
    for j in range(A.shape[0]):
        on = act[owner, j]
        m = int(on.sum())
        P, nv, owner = _clip_some(P, nv, owner, on, np.broadcast_to(A[j], (m, 2)),
                                  np.broadcast_to(N[j], (m, 2)), tol)
    return P, nv, owner


def _clip_some(P, nv, owner, on, a, n, tol):
    """Clip the polygons where ``on`` by their lines ``(a, n)``, keep the others.

    ``a``, ``n``: one line per clipped polygon; ``tol`` per cell row (``owner``). Returns the
    non-empty pieces ``(P, nv, owner)``.
    """
    if not on.any():
        return P, nv, owner
    oj = owner[on]
    Pp, nvp, Pm, nvm = _clip(P[on], nv[on], a, n, tol[oj])
    keep = np.zeros((int((~on).sum()), Pp.shape[1], 2))
    keep[:, : P.shape[1]] = P[~on]
    return (np.concatenate([keep, Pp[nvp >= 3], Pm[nvm >= 3]]),
            np.concatenate([nv[~on], nvp[nvp >= 3], nvm[nvm >= 3]]),
            np.concatenate([owner[~on], oj[nvp >= 3], oj[nvm >= 3]]))


def _fan(P: npt.NDArray, nv: npt.NDArray, owner: npt.NDArray) -> tuple[npt.NDArray, npt.NDArray]:
    """Fan convex polygons from their first vertex: triangles ``(nt, 3, 2)`` and owners."""
    tris, own = [], []
    for i in range(1, P.shape[1] - 1):  # small fixed vertex count
        ok = i + 1 < nv
        tris.append(np.stack([P[ok, 0], P[ok, i], P[ok, i + 1]], axis=1))
        own.append(owner[ok])
    if not tris:
        return np.zeros((0, 3, 2)), np.zeros(0, np.int64)
    return np.concatenate(tris), np.concatenate(own)


def _tri_area(T: npt.NDArray) -> npt.NDArray:
    return 0.5 * _cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])


def _poly_area(P: npt.NDArray) -> npt.NDArray:
    return 0.5 * np.sum(_cross(P, np.roll(P, -1, axis=1)), axis=1)


def polygon_diameters(P: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Largest vertex-to-vertex distance of each polygon ``(nc, nv, 2) -> (nc,)``."""
    nv = P.shape[1]
    i, j = np.triu_indices(nv, 1)
    d = P[:, i] - P[:, j]
    return np.sqrt(np.einsum("cpi,cpi->cp", d, d).max(axis=1)) if len(P) else np.zeros(0)


def _cell_tol(P: npt.NDArray, snap: float) -> npt.NDArray:
    return snap * polygon_diameters(P)


def side_areas(
    P: npt.NDArray[np.float64], crack: Crack, snap: float | None = None
) -> npt.NDArray[np.float64]:
    """Areas of the parts of each polygon on the ``+`` and ``-`` side of the crack.

    Args:
        P: Counter-clockwise cell polygons ``(nc, nv, 2)`` (:func:`cell_polygons`).
        crack: The crack.
        snap: Relative snapping tolerance (default ``crack.snap``).

    Returns:
        ``(nc, 2)``: areas with ``phi >= 0`` and ``phi < 0`` (phi at piece centroids).
    """
    snap = crack.snap if snap is None else float(snap)
    T, own, side = _split_cells_triangles(P, crack, snap)
    out = np.zeros((P.shape[0], 2))
    np.add.at(out, (own, (side < 0).astype(np.int64)), _tri_area(T))
    return out


def _split_cells_triangles(
    P: npt.NDArray, crack: Crack | Sequence[Crack], snap: float
) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray]:
    """Triangles of the crack-split polygons, their owner rows and sides (by piece centroid).

    With several cracks the pieces of the first are clipped by the lines of the next, and so
    on (every piece then lies on one side of each crack); the side is that of the first.
    """
    cracks = [crack] if not isinstance(crack, Sequence) else list(crack)
    crack = cracks[0]
    nc, V, _ = P.shape
    tol = _cell_tol(P, snap)
    Q, nv, owner = P, np.full(nc, V, np.int64), np.arange(nc)
    for c in cracks:
        act = _active_lines(P, c, tol, rays=True)
        Q, nv, owner = _split_by_lines(Q, nv, owner, act, c, tol)
    # side from the piece centroid (mean of its vertices: interior for a convex piece)
    mask = np.arange(Q.shape[1])[None, :] < nv[:, None]
    cen = (Q * mask[..., None]).sum(axis=1) / nv[:, None]
    pside = np.where(crack.signed_distance(cen) >= 0.0, 1, -1).astype(np.int8)
    T, town = _fan(Q, nv, np.arange(len(nv)))
    keep = _tri_area(T) > AREA_TOL * np.abs(_poly_area(P))[owner[town]]
    T, town = T[keep], town[keep]
    return T, owner[town], pside[town]


# --------------------------------------------------------------------------------------------
# rules
# --------------------------------------------------------------------------------------------
def _assemble(
    msh: dolfinx.mesh.Mesh,
    cells: npt.NDArray[np.int32],
    x: npt.NDArray[np.float64],
    wdet: npt.NDArray[np.float64],
    tri_owner: npt.NDArray[np.int64],
    crack: Crack | None,
    tri_side: npt.NDArray[np.int8] | None = None,
) -> CutRule:
    """Pad per-triangle points ``(nt, nqt, 2)`` into a per-cell :class:`CutRule`.

    The side of a point is the crack's signed distance there, or with ``tri_side`` (a level
    set) the side of its triangle.
    """
    nc = len(cells)
    nt, nqt = wdet.shape
    order = np.argsort(tri_owner, kind="stable")
    x, wdet, tri_owner = x[order], wdet[order], tri_owner[order]
    if tri_side is not None:
        tri_side = tri_side[order]
    ntri = np.bincount(tri_owner, minlength=nc)
    start = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    rank = np.arange(nt) - start[tri_owner]
    nq = ntri * nqt
    nq_max = max(int(nq.max()) if nc else 0, 1)
    mid = basix.geometry(msh.basix_cell()).mean(axis=0)
    X = np.broadcast_to(mid, (nc, nq_max, 2)).copy()
    xs = np.zeros((nc, nq_max, 2))
    W = np.zeros((nc, nq_max))
    col = (rank[:, None] * nqt + np.arange(nqt)[None, :]).ravel()
    row = np.repeat(tri_owner, nqt)
    xs[row, col] = x.reshape(-1, 2)
    W[row, col] = wdet.ravel()
    real = np.arange(nq_max)[None, :] < nq[:, None]
    rr, cc = np.nonzero(real)
    if len(rr):
        if msh.topology.cell_type == dolfinx.mesh.CellType.triangle and (
            msh.geometry.cmaps[0].degree == 1
        ):
            v = cell_node_coordinates(msh, cells[rr])[:, :3, :2]
            J = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]], axis=-1)
            X[rr, cc] = np.linalg.solve(J, (xs[rr, cc] - v[:, 0])[..., None])[..., 0]
        else:
            X[rr, cc] = pull_back(msh, xs[rr, cc], cells[rr])
    if nc:
        xg, _, detJ, _ = cell_geometry(msh, cells, X)
        xs = np.where(real[..., None], xs, xg[..., :2])
    else:
        detJ = np.zeros((0, nq_max))
    w = np.where(real, W / np.where(real, detJ, 1.0), 0.0)
    side = np.ones((nc, nq_max), dtype=np.int8)
    if tri_side is not None:
        side[row, col] = np.repeat(tri_side, nqt)
    elif len(rr):
        side[rr, cc] = np.where(crack.signed_distance(xs[rr, cc]) >= 0.0, 1, -1)
    return CutRule(cells, X, xs, W, w, side, nq.astype(np.int64))


def split_cells(
    msh: dolfinx.mesh.Mesh,
    cells: npt.ArrayLike,
    crack: Crack | Sequence[Crack],
    degree: int = 2,
    snap: float | None = None,
) -> CutRule:
    r"""Quadrature on cells split by the crack.

    The cell polygon (triangle, or the convex quadrilateral; the vertices of P2/Q2 cells are used,
    i.e. the cells are assumed straight sided) is clipped successively by the *lines* of the crack
    segments that touch the cell, and by the line of an end segment if the ray extending the crack
    beyond that end crosses the cell (the sign of the signed distance flips across that ray).
    Clipping a convex polygon by a line gives two convex polygons, so after all lines every piece is
    a convex cell of the line arrangement; its interior does not meet the crack, hence
    :math:`\operatorname{sign}\phi` is constant on it. Pieces are fanned from their first vertex
    into triangles carrying a Gauss rule of the requested degree. A kink inside a cell simply adds
    lines (and pieces). Vertices whose distance to a line is below ``snap * h_T`` are moved onto the
    line (no sliver pieces are created), and triangles of area below ``1e-14 |T|`` are dropped.

    Args:
        msh: 2D mesh of triangles or quadrilaterals (straight sided).
        cells: Local cells to split ``(nc,)`` (typically ``classify(msh).cut``; any cell is
            accepted: an uncut cell is simply fanned into triangles).
        crack: The :class:`~dolfinx_meshfree.Crack`, or several: the cells are split by the
            lines of all of them (cells cut by two cracks), each piece on one side of each.
        degree: Degree of the Gauss rule on each sub-triangle (exact for physical
            polynomials of that degree on each side).
        snap: Relative snapping tolerance (default ``crack.snap`` of the first crack).

    Returns:
        The padded :class:`CutRule`; ``side`` is the sign of the (first) crack's signed
        distance at each point.
    """
    cells = np.asarray(cells, dtype=np.int32).ravel()
    first = crack[0] if isinstance(crack, Sequence) else crack
    snap = first.snap if snap is None else float(snap)
    P = cell_polygons(msh, cells)
    T, own, _ = _split_cells_triangles(P, crack, snap)
    Xg, wg = basix.make_quadrature(basix.CellType.triangle, max(int(degree), 0))
    A = _tri_area(T)
    x = (T[:, None, 0] + Xg[None, :, 0, None] * (T[:, None, 1] - T[:, None, 0])
         + Xg[None, :, 1, None] * (T[:, None, 2] - T[:, None, 0]))
    wdet = 2.0 * A[:, None] * wg[None, :]
    return _assemble(msh, cells, x, wdet, own, first)

