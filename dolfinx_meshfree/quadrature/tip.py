"""Singular quadrature on 2D cells containing a crack tip: fans from the tip, Duffy map.

:func:`tip_rule` fans the cell polygon from the tip, splits the fan by the crack lines (as
:func:`~.cut.split_cells`) and puts the collapsed ("almost polar") Duffy rule on every fan
triangle, which integrates the :math:`r^{-1/2}` tip fields accurately.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

import dolfinx

from .cut import (
    AREA_TOL,
    CutRule,
    _active_lines,
    _assemble,
    _cell_tol,
    _clip_some,
    _cross,
    _fan,
    _poly_area,
    _split_by_lines,
    _tri_area,
    cell_polygons,
    segments_touch_polygons,
)

if TYPE_CHECKING:  # pragma: no cover
    from ..fracture.crack import Crack, Tip

__all__ = ["point_rule", "tip_rule"]


def _duffy(n_radial: int, n_angular: int) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray]:
    """Collapsed rule on ``[0,1]^2``: ``s`` (radial), ``t`` (angular) and weights ``4 s^3``."""
    gs, ws = np.polynomial.legendre.leggauss(int(n_radial))
    gt, wt = np.polynomial.legendre.leggauss(int(n_angular))
    s, ws = 0.5 * (gs + 1.0), 0.5 * ws
    t, wt = 0.5 * (gt + 1.0), 0.5 * wt
    S, Tt = np.meshgrid(s, t, indexing="ij")
    W = (4.0 * s**3 * ws)[:, None] * wt[None, :]
    return S.ravel(), Tt.ravel(), W.ravel()


def _refine_fans(
    T: npt.NDArray, own: npt.NDArray, delta_min: float = 0.25, sigma: float = 0.25,
    max_levels: int = 80,
) -> tuple[npt.NDArray, npt.NDArray]:
    r"""Split fan triangles whose opposite edge passes close to the tip (angular grading).

    For :math:`(v_0, v_1, v_2)` with :math:`e = v_2 - v_1`, :math:`L = |e|`, the foot of the
    perpendicular from the tip :math:`v_0` is :math:`v_1 + t_F e` at distance :math:`p`. The
    angular integrand :math:`|v_1 + t e - v_0|^{-1/2}` has complex singularities at
    :math:`t = t_F \pm i p / L`; Gauss converges fast when their relative distance
    :math:`\delta = \sqrt{(p/L)^2 + \operatorname{dist}(t_F, [0,1])^2}` is not small. While
    :math:`\delta < \delta_{min}` the edge is split at the foot (if interior) or at the
    fraction ``sigma`` from the endpoint nearest to it (geometric refinement towards the
    foot). The pieces are again triangles with the tip as vertex 0, so polynomial exactness is
    kept.
    """
    done_T, done_o = [], []
    for _ in range(max_levels):
        v0, v1, v2 = T[:, 0], T[:, 1], T[:, 2]
        e = v2 - v1
        L2 = np.maximum(np.einsum("ti,ti->t", e, e), 1e-300)
        tF = np.einsum("ti,ti->t", v0 - v1, e) / L2
        p2 = np.abs(_cross(e, v0 - v1)) ** 2 / L2
        dt = np.maximum(0.0, np.maximum(-tF, tF - 1.0))
        bad = p2 / L2 + dt**2 < delta_min**2
        done_T.append(T[~bad])
        done_o.append(own[~bad])
        if not bad.any():
            break
        T, own, tF = T[bad], own[bad], tF[bad]
        v1, e = T[:, 1], T[:, 2] - T[:, 1]
        ts = np.where((tF > 0.02) & (tF < 0.98), tF, np.where(tF < 0.5, sigma, 1.0 - sigma))
        Q = v1 + ts[:, None] * e
        T = np.concatenate([np.stack([T[:, 0], T[:, 1], Q], axis=1),
                            np.stack([T[:, 0], Q, T[:, 2]], axis=1)])
        own = np.concatenate([own, own])
    else:
        done_T.append(T)
        done_o.append(own)
    return np.concatenate(done_T), np.concatenate(done_o)


def tip_rule(
    msh: dolfinx.mesh.Mesh,
    cells: npt.ArrayLike,
    tip: Tip,
    n_radial: int = 8,
    n_angular: int = 8,
    crack: Crack | None = None,
    snap: float | None = None,
    others: Sequence[Crack] = (),
    lines: Sequence[tuple[npt.NDArray, npt.NDArray]] = (),
) -> CutRule:
    r"""Singular (collapsed, almost-polar) quadrature on cells containing a crack tip.

    The polygon is first fanned into triangles with the tip as the common vertex, the triangles are
    clipped by the segment lines as in :func:`~.cut.split_cells` (a line through the tip keeps the
    tip a vertex of both pieces), every piece is rotated so that its vertex at the tip comes first
    and is fanned from it. Fan triangles whose opposite edge passes close to the tip (relative to
    its length) are split geometrically towards the foot of the perpendicular (see
    ``_refine_fans``), which keeps the angular integrand smooth. Each triangle
    :math:`(v_0 = x_{tip}, v_1, v_2)` carries the collapsed (Duffy, "almost polar") rule

    .. math::

        x(s, t) = v_0 + s^2\left[(1-t)(v_1 - v_0) + t (v_2 - v_0)\right],\qquad
        dx = 4 A\, s^3\, ds\, dt,\quad (s, t) \in [0,1]^2,

    with Gauss-Legendre in :math:`s` (``n_radial``) and in :math:`t` (``n_angular``); :math:`A` is
    the triangle area. The radial variable :math:`u = s^2` is the collapsed Duffy coordinate
    (:math:`r \propto u`, Jacobian :math:`\propto u`), and the quadratic grading :math:`u = s^2`
    makes :math:`\sqrt r`, :math:`r^{-1/2}` and :math:`r^{-1}` (times smooth angular factors)
    polynomials in :math:`s`: :math:`r^{-1/2}\,dx \propto s^2\,ds`. A polynomial of degree
    :math:`d` in :math:`x` is integrated exactly if ``n_radial >= d + 2`` and
    ``2 n_angular - 1 >= d``.

    Args:
        msh: 2D mesh of triangles or quadrilaterals (straight sided).
        cells: Local cells containing the tip (``classify(msh).tip_cells[i]``); the tip may
            lie inside, on an edge or at a vertex of the cell.
        tip: The :class:`~.fracture.crack.Tip`; its ``crack`` is used unless ``crack``
            is given.
        n_radial: Gauss-Legendre points in the graded radial variable ``s``.
        n_angular: Gauss-Legendre points across each fan triangle.
        crack: The crack (default ``tip.crack``).
        snap: Relative snapping tolerance (default ``crack.snap``).
        others: Other cracks crossing the cells: their segment lines clip the fan too.
        lines: Further lines ``(a, n)`` per cell, ``(nc, 2)`` each (a point and a unit
            normal; ``n = 0``: none in that cell), e.g. the zero line of a void's P1 level
            set: every piece then lies on one side of each.

    Returns:
        The padded :class:`CutRule` (``side`` = sign of the signed distance; ahead of the tip
        it is the side of the extended end segment).

    Raises:
        ValueError: If the tip does not lie in (or on the boundary of) every given cell.
    """
    crack = tip.crack if crack is None else crack
    if crack is None:
        raise ValueError("tip_rule needs the crack (Tip.crack is None): pass crack=...")
    cells = np.asarray(cells, dtype=np.int32).ravel()
    snap = crack.snap if snap is None else float(snap)
    P = cell_polygons(msh, cells)
    nc, V, _ = P.shape
    tol = _cell_tol(P, snap)
    p0 = np.asarray(tip.position, np.float64)
    inside = segments_touch_polygons(P, p0, p0, tol)
    if not inside.all():
        raise ValueError(
            f"tip_rule: the tip {p0} does not lie in cells {cells[~inside][:5].tolist()}; pass "
            "the tip's cells (Crack.classify(msh).tip_cells[i])"
        )
    # 1. fan the cell polygon from the tip (tip = vertex 0 of every fan triangle)
    F = np.stack([np.broadcast_to(p0, (nc, V, 2)), P, np.roll(P, -1, axis=1)], axis=2)
    F = F.reshape(nc * V, 3, 2)
    fown = np.repeat(np.arange(nc), V)
    ok = np.abs(_tri_area(F)) > AREA_TOL * np.abs(_poly_area(P))[fown]
    F, fown = F[ok], fown[ok]
    # 2. clip by the segment lines touching the cell (the tip segment's line passes the tip)
    act = _active_lines(P, crack, tol, rays=True)
    Q, nv, owner = _split_by_lines(F, np.full(len(F), 3, np.int64), fown, act, crack, tol)
    for other in others:  # another crack through the tip's cells
        otol = _cell_tol(P, other.snap)
        Q, nv, owner = _split_by_lines(Q, nv, owner, _active_lines(P, other, otol, rays=True),
                                       other, otol)
    for a, n in lines:  # one line per cell (n = 0: none there)
        on = np.linalg.norm(np.asarray(n)[owner], axis=1) > 0.0
        Q, nv, owner = _clip_some(Q, nv, owner, on, np.asarray(a)[owner[on]],
                                  np.asarray(n)[owner[on]], tol)
    # 3. rotate the vertex at the tip (if any) to position 0
    mask = np.arange(Q.shape[1])[None, :] < nv[:, None]
    dist = np.where(mask, np.linalg.norm(Q - p0, axis=-1), np.inf)
    k0 = np.argmin(dist, axis=1)
    k0 = np.where(dist[np.arange(len(k0)), k0] <= tol[owner], k0, 0)
    idx = (np.arange(Q.shape[1])[None, :] + k0[:, None]) % nv[:, None]
    Q = Q[np.arange(len(Q))[:, None], idx]
    T, town = _fan(Q, nv, owner)
    A = _tri_area(T)
    keep = A > AREA_TOL * np.abs(_poly_area(P))[town]
    T, town = T[keep], town[keep]
    at_tip = np.linalg.norm(T[:, 0] - p0, axis=1) <= tol[town]
    Tr, tr_own = _refine_fans(T[at_tip], town[at_tip])
    T = np.concatenate([Tr, T[~at_tip]])
    town = np.concatenate([tr_own, town[~at_tip]])
    A = _tri_area(T)
    s, t, wq = _duffy(n_radial, n_angular)
    e = (1.0 - t)[None, :, None] * (T[:, None, 1] - T[:, None, 0]) + t[None, :, None] * (
        T[:, None, 2] - T[:, None, 0]
    )
    x = T[:, None, 0] + (s**2)[None, :, None] * e
    wdet = A[:, None] * wq[None, :]
    return _assemble(msh, cells, x, wdet, town, crack)


@dataclass(frozen=True, eq=False)
class _Point:
    """A singular point seen by :func:`tip_rule` as a tip of a "crack" without segments."""

    position: npt.NDArray[np.float64]
    crack: object


class _NoLines:
    """The crack interface of :func:`tip_rule` with no segment: nothing splits the fans."""

    def __init__(self, point: npt.NDArray[np.float64], snap: float):
        self.snap = float(snap)
        self.points = point[None, :]
        self.normals = np.zeros((0, 2))
        self.tangents = np.zeros((0, 2))

    def signed_distance(self, x: npt.ArrayLike) -> npt.NDArray[np.float64]:
        return np.ones(len(np.asarray(x)))


def point_rule(
    msh: dolfinx.mesh.Mesh,
    cells: npt.ArrayLike,
    point: npt.ArrayLike,
    n_radial: int = 8,
    n_angular: int = 8,
    snap: float = 1e-6,
) -> CutRule:
    r"""The almost-polar rule of :func:`tip_rule` around a singular point, no crack.

    The cells are fanned from the point and every fan triangle carries the collapsed Duffy rule
    (:func:`tip_rule`), so integrands like :math:`r^{-1/2}` or :math:`r^{-2/3}` (the gradient
    products of a corner singularity :math:`r^{2/3}`) are integrated accurately.

    Args:
        msh: 2D mesh of triangles or quadrilaterals (straight sided).
        cells: Local cells whose closure contains the point.
        point: The singular point ``(2,)`` (inside, on an edge or at a vertex of the cells).
        n_radial: Gauss-Legendre points in the graded radial variable.
        n_angular: Gauss-Legendre points across each fan triangle.
        snap: Relative tolerance of the containment test.

    Returns:
        The padded :class:`CutRule` (``side`` = +1).
    """
    p = np.asarray(point, dtype=np.float64).ravel()[:2]
    return tip_rule(msh, cells, _Point(p, _NoLines(p, snap)), n_radial, n_angular)
