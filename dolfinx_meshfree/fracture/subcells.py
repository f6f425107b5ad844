"""Cracked sub-cells: the owned cells split along the crack into triangles on one side of it.

The sub-triangles (:func:`crack_subcells`) carry the discontinuous X-FEM field in
:mod:`.output`; splitting reuses the polygon helpers of :mod:`~dolfinx_meshfree.quadrature.cut`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

import dolfinx

from ..arrays import unique
from ..geometry import pull_back
from ..quadrature.cut import (
    AREA_TOL,
    _active_lines,
    _fan,
    _tri_area,
    cell_polygons,
    polygon_diameters,
)

__all__ = ["CrackedSubcells", "crack_subcells"]


@dataclass(frozen=True)
class CrackedSubcells:
    """Triangles covering the owned cells, none of whose interiors meets the crack.

    Attributes:
        triangles: Physical vertices ``(nt, 3, 2)``, counter-clockwise.
        parents: Owned local parent cell of each triangle ``(nt,)``.
        X: Reference coordinates in the parent of the vertices pulled towards the triangle's
            centroid ``(nt, 3, tdim)`` (evaluation points of the vertex values).
        X_centroid: Reference coordinates of the centroids ``(nt, 1, tdim)``.
        split: Whether the parent is touched by the crack (cut or tip cell) ``(nt,)``.
    """

    triangles: npt.NDArray[np.float64]
    parents: npt.NDArray[np.int32]
    X: npt.NDArray[np.float64]
    X_centroid: npt.NDArray[np.float64]
    split: npt.NDArray[np.bool_]

    @property
    def areas(self) -> npt.NDArray[np.float64]:
        """Triangle areas ``(nt,)``."""
        return _tri_area(self.triangles)


# --------------------------------------------------------------------------------------------
# polygon splitting
# --------------------------------------------------------------------------------------------
def _compress(cand: npt.NDArray, keep: npt.NDArray) -> tuple[npt.NDArray, npt.NDArray]:
    """Move the kept candidate vertices of every row to the front (order kept), trim padding."""
    order = np.argsort(~keep, axis=1, kind="stable")
    out = np.take_along_axis(cand, order[..., None], axis=1)
    n = keep.sum(axis=1)
    width = max(int(n.max()) if len(n) else 0, 1)
    return out[:, :width], n


def _halve(
    P: npt.NDArray, nv: npt.NDArray, a: npt.NDArray, n: npt.NDArray, tol: npt.NDArray
) -> tuple[tuple[npt.NDArray, npt.NDArray], tuple[npt.NDArray, npt.NDArray]]:
    r"""Split convex polygons ``P (m, V, 2)`` (``nv`` real vertices) by the line through ``a``.

    With :math:`d(x) = (x - a)\cdot n` (``|d| < tol`` counts as 0), walking the boundary the
    ``+`` part keeps vertices with :math:`d \ge 0` and the ``-`` part those with :math:`d \le 0`;
    both get the crossing point of every edge whose end values have strictly opposite signs.

    Returns:
        ``((P+, nv+), (P-, nv-))`` padded polygons; ``nv < 3`` means an empty part.
    """
    m, V, _ = P.shape
    d = np.einsum("mvi,i->mv", P - a, n)
    d[np.abs(d) < tol[:, None]] = 0.0
    real = np.arange(V)[None, :] < nv[:, None]
    nxt = (np.arange(V)[None, :] + 1) % np.maximum(nv, 1)[:, None]
    Pn = np.take_along_axis(P, nxt[..., None], axis=1)
    dn = np.take_along_axis(d, nxt, axis=1)
    cross = real & (d * dn < 0.0)
    t = np.where(cross, d / np.where(cross, d - dn, 1.0), 0.0)
    Q = P + t[..., None] * (Pn - P)
    cand = np.stack([P, Q], axis=2).reshape(m, 2 * V, 2)  # vertex i, then crossing on edge i
    parts = []
    for keep_v in (real & (d >= 0.0), real & (d <= 0.0)):
        keep = np.stack([keep_v, cross], axis=2).reshape(m, 2 * V)
        parts.append(_compress(cand, keep))
    return parts[0], parts[1]


def _split_polygons(
    P: npt.NDArray, crack, tips: list[npt.NDArray | None]
) -> tuple[npt.NDArray, npt.NDArray]:
    """Sub-triangles ``(nt, 3, 2)`` and owner rows of polygons ``P (nc, nv, 2)`` along the crack.

    ``tips[c]`` is a tip position inside polygon ``c`` (fanned from it first) or None.
    """
    nv0 = P.shape[1]
    tol = crack.snap * polygon_diameters(P)
    act = _active_lines(P, crack, tol, rays=True)
    # 1. fan tip cells from the tip; other polygons stay whole
    has_tip = np.array([t is not None for t in tips], dtype=bool)
    it = np.flatnonzero(has_tip)
    pos = np.array([tips[i] for i in it]).reshape(-1, 2)
    F = np.stack([np.repeat(pos[:, None], nv0, axis=1), P[it], np.roll(P[it], -1, axis=1)],
                 axis=2).reshape(-1, 3, 2)
    fown = np.repeat(it, nv0)
    whole = np.flatnonzero(~has_tip)
    Q = np.zeros((len(whole) + len(F), max(nv0, 3), 2))
    Q[: len(whole), :nv0] = P[whole]
    Q[len(whole):, :3] = F
    nv = np.concatenate([np.full(len(whole), nv0), np.full(len(F), 3)]).astype(np.int64)
    owner = np.concatenate([whole, fown]).astype(np.int64)
    # 2. clip by the active segment lines
    for j in range(crack.num_segments):
        on = act[owner, j] & (nv >= 3)
        if not on.any():
            continue
        (Pp, np_), (Pm, nm) = _halve(Q[on], nv[on], crack.points[j], crack.normals[j],
                                     tol[owner[on]])
        width = max(Q.shape[1], Pp.shape[1], Pm.shape[1])
        parts = [(Q[~on], nv[~on], owner[~on]), (Pp, np_, owner[on]), (Pm, nm, owner[on])]
        Q = np.concatenate([np.pad(p, ((0, 0), (0, width - p.shape[1]), (0, 0)))
                            for p, _, _ in parts])
        nv = np.concatenate([c for _, c, _ in parts])
        owner = np.concatenate([o for _, _, o in parts])
    # 3. fan the convex pieces, drop slivers
    T, town = _fan(Q, nv, owner)
    Pn = np.roll(P, -1, axis=1)
    parea = 0.5 * np.abs(np.sum(P[..., 0] * Pn[..., 1] - P[..., 1] * Pn[..., 0], axis=1))
    keep = _tri_area(T) > AREA_TOL * parea[town]
    return T[keep], town[keep]


def _tips_inside(T: npt.NDArray, tips: npt.NDArray, snap: float) -> list[npt.NDArray | None]:
    """Per triangle ``T (nt, 3, 2)`` (counter-clockwise or not) a tip inside it, or None."""
    out: list[npt.NDArray | None] = [None] * len(T)
    if len(tips) == 0 or len(T) == 0:
        return out
    tol = snap * polygon_diameters(T)
    sign = np.sign(_tri_area(T))
    for p in tips:
        e = np.roll(T, -1, axis=1) - T
        w = p[None, None, :] - T
        cross = (e[..., 0] * w[..., 1] - e[..., 1] * w[..., 0]) * sign[:, None]
        L = np.linalg.norm(e, axis=-1)
        inside = np.all(cross >= -tol[:, None] * L, axis=1)
        for i in np.flatnonzero(inside):
            if out[i] is None:
                out[i] = p
    return out


def _subdivide(T: npt.NDArray, own: npt.NDArray, levels: int) -> tuple[npt.NDArray, npt.NDArray]:
    """Uniform refinement: every triangle into four by its edge midpoints, ``levels`` times."""
    for _ in range(int(levels)):
        a, b, c = T[:, 0], T[:, 1], T[:, 2]
        ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        T = np.concatenate([np.stack(s, axis=1) for s in
                            ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        own = np.tile(own, 4)
    return T, own


def crack_subcells(
    msh: dolfinx.mesh.Mesh, crack, refine: int = 0, refine_cells: npt.ArrayLike | None = None,
    pull: float = 1e-9,
) -> CrackedSubcells:
    r"""Split the owned cells along the crack (collective).

    Every owned cell the crack touches is split into sub-triangles whose interiors do not meet the
    crack:

    * the cell polygon (:func:`~dolfinx_meshfree.quadrature.cut.cell_polygons`) of a cell
      containing a tip is first fanned from the tip, so the tip is a vertex of its sub-cells and
      the opening closes exactly there;
    * the polygons are clipped successively by the *line* of every crack segment that touches the
      cell, and by the line of an end segment when the ray extending the crack beyond that end
      crosses the cell (the sign of the signed distance flips across it). Clipping a convex
      polygon by a line gives two convex polygons, so every piece lies on one side of the crack and
      is fanned into triangles; vertices within ``crack.snap * diam`` of a line are put onto it;
    * optionally (``refine``) the sub-triangles of the split cells and of the other enriched cells
      are subdivided uniformly (each into four per level), which resolves the non-polynomial
      enriched field (e.g. :math:`\sqrt r` near a tip).

    Untouched cells are kept (quadrilaterals are fanned into two triangles). All cells get their own
    copies of their vertices (a discontinuous mesh). The value at a sub-cell vertex :math:`v` is the
    enriched field evaluated *inside* that sub-cell, at :math:`v + \epsilon\,(c - v)` with :math:`c`
    the sub-cell centroid and :math:`\epsilon = 10^{-9}` (``pull``), so a vertex on the crack takes
    the value of its own side: the two copies of a crack-face vertex carry the two lips'
    displacements, and ParaView's *Warp By Vector* shows the open crack.

    Args:
        msh: 2D mesh of triangles or quadrilaterals (straight sided).
        crack: The :class:`~dolfinx_meshfree.Crack`, or a list of cracks: the pieces split
            along the first are split along the next, and so on (a piece is fanned from a tip
            of a further crack that lies in it).
        refine: Uniform refinement levels of the sub-triangles of the cells the crack touches
            and of ``refine_cells``.
        refine_cells: Further owned cells to refine (e.g. all enriched cells ``W.cells``).
        pull: Relative distance by which vertices are moved towards their triangle's centroid
            before evaluation (selects the side of the crack).

    Returns:
        The :class:`CrackedSubcells` (unrefined untouched cells first, in cell order).
    """
    tdim = msh.topology.dim
    ncells = msh.topology.index_map(tdim).size_local
    cracks = list(crack) if isinstance(crack, list | tuple) else [crack]
    ccs = [c.classify(msh) for c in cracks]  # collective
    tip_of = {}
    for t, cells in zip(ccs[0].tips, ccs[0].tip_cells, strict=True):
        for c in cells:
            tip_of.setdefault(int(c), t.position)
    touched = unique(np.concatenate(
        [np.concatenate([cc.cut, cc.all_tip_cells()]) for cc in ccs])).astype(np.int32)
    mask = np.zeros(ncells, dtype=bool)
    mask[touched] = True
    fine = np.zeros(ncells, dtype=bool)
    if refine_cells is not None:
        fine[np.asarray(refine_cells, dtype=np.int32)] = True
    plain = np.flatnonzero(~mask).astype(np.int32)
    P = cell_polygons(msh, plain)
    T0, o0 = _fan(P, np.full(len(P), P.shape[1]), np.arange(len(P)))
    f0 = fine[plain[o0]]
    Tf, of = _subdivide(T0[f0], o0[f0], refine)
    Pt = cell_polygons(msh, touched)
    T1, o1 = _split_polygons(Pt, cracks[0], [tip_of.get(int(c)) for c in touched])
    for c, cc in zip(cracks[1:], ccs[1:]):  # the pieces are split by every further crack
        tips = np.array([t.position[:2] for t in cc.tips]).reshape(-1, 2)
        T1, o = _split_polygons(T1, c, _tips_inside(T1, tips, c.snap))
        o1 = o1[o]
    T1, o1 = _subdivide(T1, o1, refine)
    T = np.concatenate([T0[~f0], Tf, T1])
    parents = np.concatenate([plain[o0[~f0]], plain[of], touched[o1]]).astype(np.int32)
    split = np.concatenate([np.zeros(len(T) - len(T1), bool), np.ones(len(T1), bool)])
    neg = _tri_area(T) < 0.0
    T[neg] = T[neg][:, ::-1]
    cen = T.mean(axis=1)
    xv = T + pull * (cen[:, None, :] - T)
    X = pull_back(msh, xv.reshape(-1, 2), np.repeat(parents, 3)).reshape(len(T), 3, tdim)
    Xc = pull_back(msh, cen, parents).reshape(len(T), 1, tdim)
    return CrackedSubcells(T, parents, X, Xc, split)
