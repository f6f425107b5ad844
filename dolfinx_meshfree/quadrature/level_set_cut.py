r"""Quadrature on triangles cut by a level set: the P1 zero line splits each cell in two.

The level-set counterpart of the crack rule of :mod:`.cut` (the same clipping, fanning and
padding into a :class:`~.cut.CutRule`), for material interfaces and voids whose geometry is the
zero set of the P1 interpolant of nodal values.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from .cut import (
    AREA_TOL,
    CutRule,
    _active_lines,
    _assemble,
    _cell_tol,
    _clip,
    _fan,
    _poly_area,
    _split_by_lines,
    _tri_area,
    cell_polygons,
)

__all__ = ["p1_zero_lines", "split_by_level_set", "split_by_level_sets"]


def split_by_level_set(
    msh: dolfinx.mesh.Mesh,
    cells: npt.ArrayLike,
    phi: npt.NDArray[np.float64],
    nodes: npt.NDArray[np.float64],
    degree: int = 2,
    snap: float = 1e-9,
) -> CutRule:
    r"""Quadrature on triangles split along the zero line of a P1 level set.

    The P1 interpolant :math:`\phi_h = \sum_I N_I \phi_I` is linear on each triangle, so its
    zero set there is the straight line :math:`g\cdot x + c = 0`; the triangle is clipped by it
    (the Sutherland-Hodgman step :func:`_clip` of the crack rule) into two convex pieces on
    which :math:`\operatorname{sign}\phi_h` is constant, fanned into triangles carrying a Gauss
    rule. Functions smooth on each side (the ridge :math:`\sum N_I|\phi_I| - |\phi_h|`, a
    coefficient that jumps across :math:`\phi_h = 0`) are then integrated to the rule's degree.

    Args:
        msh: Mesh of straight-sided triangles or quadrilaterals (a quadrilateral is split
            along a diagonal: the level set is P1 on each half, :func:`_linear_pieces`).
        cells: Local cells ``(nc,)`` (uncut cells are fanned whole).
        phi: Nodal values ``(nc, k)`` of the linear level set at ``nodes``.
        nodes: The points ``(nc, k, >= 2)`` of ``phi`` (the P1 nodes, ``k = 3``).
        degree: Gauss degree on each sub-triangle.
        snap: Vertex distances to the line below ``snap * h_T`` count as on it.

    Returns:
        The padded :class:`CutRule`; ``side`` is the sign of :math:`\phi_h` on each piece
        (``+1`` where :math:`\phi_h \ge 0`).
    """
    r, _ = split_by_level_sets(msh, cells, [phi], nodes, degree, snap)
    return r


def split_by_level_sets(
    msh: dolfinx.mesh.Mesh,
    cells: npt.ArrayLike,
    phis: list[npt.NDArray[np.float64]],
    nodes: npt.NDArray[np.float64],
    degree: int = 2,
    snap: float = 1e-9,
    cracks: Sequence = (),
) -> tuple[CutRule, npt.NDArray[np.int8]]:
    r"""Quadrature on triangles split along the zero lines of several P1 level sets.

    The cell polygon is clipped by the zero line of each level set in turn (as in
    :func:`split_by_level_set`), into up to :math:`2^m` convex pieces on which every
    :math:`\operatorname{sign}\phi_{h,k}` is constant: the rule of a cell that two voids, or
    a void and an interface, cross (the combination GetFEM's ``mesh_im_level_set`` offers).
    With ``cracks``, the pieces are first clipped by the segment lines of each crack, as
    :func:`~.cut.split_cells` does (a crack running into a void or across an interface).

    Args:
        msh: Mesh of straight-sided triangles or quadrilaterals (a quadrilateral is split
            along a diagonal: the level set is P1 on each half, :func:`_linear_pieces`).
        cells: Local cells ``(nc,)``.
        phis: The nodal values ``(nc, k)`` of each level set at ``nodes``.
        nodes: The points ``(nc, k, >= 2)`` of the values (the P1 nodes, ``k = 3``).
        degree: Gauss degree on each sub-triangle.
        snap: Vertex distances to a line below ``snap * h_T`` count as on it.
        cracks: :class:`~dolfinx_meshfree.Crack` objects whose segment lines clip the cells
            first (with each crack's own ``snap``).

    Returns:
        The padded :class:`CutRule` (its ``side``: the first level set's) and the sides
        ``(m, nc, nq)`` of every level set at its points (``+1`` where :math:`\phi_{h,k} \ge
        0`; padding +1).
    """
    cells = np.asarray(cells, dtype=np.int32).ravel()
    nc = len(cells)
    halves = _linear_pieces(msh)
    nodes = np.asarray(nodes, dtype=np.float64)
    # the triangles on which each level set is linear: the cell, or the two halves of a quad
    v = np.concatenate([nodes[:, h, :2] for h in halves])  # (nh nc, 3, 2)
    cell_of = np.tile(np.arange(nc), len(halves))
    flip = _tri_area(v) < 0.0  # counter-clockwise triangles
    v[flip] = v[flip, ::-1]
    P = cell_polygons(msh, cells)
    cell_area = np.abs(_poly_area(P))
    tol = _cell_tol(P, snap)[cell_of]
    Q, nv = v.copy(), np.full(len(v), 3, np.int64)
    src = np.arange(len(v))  # the triangle each convex piece lies in
    for crack in cracks:  # every piece on one side of each crack (the lines of cut.py)
        ctol = _cell_tol(P, crack.snap)
        act = _active_lines(P, crack, ctol, rays=True)[cell_of]
        Q, nv, src = _split_by_lines(Q, nv, src, act, crack, ctol[cell_of])
    sides = np.ones((len(phis), len(Q)), np.int8)  # per piece, per level set
    for k, phi in enumerate(phis):
        phi = np.asarray(phi, dtype=np.float64)
        ph = np.concatenate([phi[:, h] for h in halves])
        ph[flip] = ph[flip, ::-1]
        _, _, a, n = p1_zero_lines(v, ph)
        Pp, nvp, Pm, nvm = _clip(Q, nv, a[src], n[src], tol[src])
        hp, hm = nvp >= 3, nvm >= 3
        width = max(Pp.shape[1], Pm.shape[1])
        Q = np.concatenate([_pad(Pp[hp], width), _pad(Pm[hm], width)])
        nv = np.concatenate([nvp[hp], nvm[hm]])
        sides = np.concatenate([sides[:, hp], sides[:, hm]], axis=1)
        sides[k] = np.concatenate([np.ones(int(hp.sum()), np.int8),
                                   -np.ones(int(hm.sum()), np.int8)])
        src = np.concatenate([src[hp], src[hm]])
    owner = cell_of[src]
    T, town = _fan(Q, nv, np.arange(len(nv)))
    keep = _tri_area(T) > AREA_TOL * cell_area[owner[town]]
    T, town = T[keep], town[keep]
    Xg, wg = basix.make_quadrature(basix.CellType.triangle, max(int(degree), 0))
    A = _tri_area(T)
    x = (T[:, None, 0] + Xg[None, :, 0, None] * (T[:, None, 1] - T[:, None, 0])
         + Xg[None, :, 1, None] * (T[:, None, 2] - T[:, None, 0]))
    wdet = 2.0 * A[:, None] * wg[None, :]
    rule = _assemble(msh, cells, x, wdet, owner[town], None, tri_side=sides[0, town])
    out = np.ones((len(phis), *rule.w.shape), np.int8)
    out[0] = rule.side
    for k in range(1, len(phis)):
        out[k] = _assemble(msh, cells, x, wdet, owner[town], None, tri_side=sides[k, town]).side
    return rule, out


def p1_zero_lines(v: npt.NDArray[np.float64], phi: npt.NDArray[np.float64]) -> tuple:
    r"""The zero lines of the linear interpolants of ``phi (m, 3)`` on triangles ``v (m, 3, 2)``.

    Returns:
        ``(g, c, a, n)``: :math:`\phi_h = g\cdot x + c` on each triangle, a point ``a`` of its
        zero line and the unit normal ``n`` (``a = n = 0`` where :math:`\phi_h` is constant).
    """
    if len(v) == 0:
        z = np.zeros((0, 2))
        return z, np.zeros(0), z, z
    M = np.concatenate([v, np.ones((len(v), 3, 1))], axis=2)  # [x y 1] [g; c] = phi
    coef = np.linalg.solve(M, np.asarray(phi, dtype=np.float64)[..., None])[..., 0]
    g, c = coef[:, :2], coef[:, 2]
    gn = np.maximum(np.linalg.norm(g, axis=1), 1e-300)
    n = g / gn[:, None]
    return g, c, -(c / gn)[:, None] * n, n  # n . a = -c / |g|


def _pad(P: npt.NDArray, width: int) -> npt.NDArray:
    """Polygons ``(m, nv, 2)`` padded (with zeros) to ``width`` vertices."""
    return np.concatenate([P, np.zeros((len(P), width - P.shape[1], 2))], axis=1)


def _linear_pieces(msh: dolfinx.mesh.Mesh) -> list[list[int]]:
    """The triangles (vertex lists, basix numbering) on which a level set is taken linear.

    A triangle is one piece. A quadrilateral (vertices (0,0), (1,0), (0,1), (1,1)) is split
    along its diagonal 0-3 into two: the P1 interpolant of the vertex values on each half is
    the level set's geometry, linear along every edge, so it matches across facets.
    """
    if msh.geometry.cmaps[0].degree != 1:
        raise NotImplementedError("Level-set cuts are implemented for straight-sided cells.")
    ct = msh.topology.cell_type
    if ct == dolfinx.mesh.CellType.triangle:
        return [[0, 1, 2]]
    if ct == dolfinx.mesh.CellType.quadrilateral:
        return [[0, 1, 3], [0, 3, 2]]
    raise NotImplementedError(f"Level-set cuts are implemented for triangles and "
                              f"quadrilaterals, not {ct.name}.")
