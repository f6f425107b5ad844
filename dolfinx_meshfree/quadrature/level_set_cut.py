r"""Quadrature on triangles cut by a level set: the P1 zero line splits each cell in two.

The level-set counterpart of the crack rule of :mod:`.cut` (the same clipping, fanning and
padding into a :class:`~.cut.CutRule`), for material interfaces and voids whose geometry is the
zero set of the P1 interpolant of nodal values.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from .cut import (
    AREA_TOL,
    CutRule,
    _assemble,
    _cell_tol,
    _clip,
    _fan,
    _poly_area,
    _tri_area,
    cell_polygons,
)

__all__ = ["split_by_level_set"]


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
        msh: Mesh of affine triangles.
        cells: Local cells ``(nc,)`` (uncut cells are fanned whole).
        phi: Nodal values ``(nc, k)`` of the linear level set at ``nodes``.
        nodes: The points ``(nc, k, >= 2)`` of ``phi`` (the P1 nodes, ``k = 3``).
        degree: Gauss degree on each sub-triangle.
        snap: Vertex distances to the line below ``snap * h_T`` count as on it.

    Returns:
        The padded :class:`CutRule`; ``side`` is the sign of :math:`\phi_h` on each piece
        (``+1`` where :math:`\phi_h \ge 0`).
    """
    tri = msh.topology.cell_type == dolfinx.mesh.CellType.triangle
    if not tri or msh.geometry.cmaps[0].degree != 1:
        raise NotImplementedError("Level-set cuts are implemented for affine triangles.")
    cells = np.asarray(cells, dtype=np.int32).ravel()
    nc = len(cells)
    v = np.asarray(nodes, dtype=np.float64)[:, :3, :2]
    phi = np.asarray(phi, dtype=np.float64)[:, :3]
    # phi_h = g . x + c on each cell: solve [x y 1] [g; c] = phi at three nodes
    M = np.concatenate([v, np.ones((nc, 3, 1))], axis=2)
    coef = np.linalg.solve(M, phi[..., None])[..., 0] if nc else np.zeros((0, 3))
    g = coef[:, :2]
    gn = np.maximum(np.linalg.norm(g, axis=1), 1e-300)
    n = g / gn[:, None]
    a = -(coef[:, 2] / gn)[:, None] * n  # a point of the line: n . a = -c / |g|
    P = cell_polygons(msh, cells)
    tol = _cell_tol(P, snap)
    Pp, nvp, Pm, nvm = _clip(P, np.full(nc, 3, np.int64), a, n, tol)
    rows = np.arange(nc)
    Q = np.concatenate([Pp[nvp >= 3], Pm[nvm >= 3]])
    nv = np.concatenate([nvp[nvp >= 3], nvm[nvm >= 3]])
    owner = np.concatenate([rows[nvp >= 3], rows[nvm >= 3]])
    pside = np.concatenate([np.ones(int((nvp >= 3).sum()), np.int8),
                            -np.ones(int((nvm >= 3).sum()), np.int8)])
    T, town = _fan(Q, nv, np.arange(len(nv)))
    keep = _tri_area(T) > AREA_TOL * np.abs(_poly_area(P))[owner[town]]
    T, town = T[keep], town[keep]
    Xg, wg = basix.make_quadrature(basix.CellType.triangle, max(int(degree), 0))
    A = _tri_area(T)
    x = (T[:, None, 0] + Xg[None, :, 0, None] * (T[:, None, 1] - T[:, None, 0])
         + Xg[None, :, 1, None] * (T[:, None, 2] - T[:, None, 0]))
    wdet = 2.0 * A[:, None] * wg[None, :]
    return _assemble(msh, cells, x, wdet, owner[town], None, tri_side=pside[town])
