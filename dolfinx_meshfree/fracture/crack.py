r"""Crack geometry for X-FEM enrichment in 2D: polyline cracks, level sets, tips, cell classes.

A crack is an open polyline :math:`\Gamma_c` with points :math:`p_0, \dots, p_k`, segments
:math:`[p_j, p_{j+1}]`, unit tangents :math:`t_j` and normals :math:`n_j = R_{+90^\circ} t_j =
(-t_{j,y}, t_{j,x})` (the ``+`` side is on the left when walking from :math:`p_0` to
:math:`p_k`).

Level sets (Li & Liu 2002, eq. (47): :math:`u^h = \sum_I \phi_I [u_I + H(x) b_I +
\sum_L c_{IL} F_L(x)]`, with the tip functions :math:`F_L` of eq. (34)):

* :math:`\phi(x) = \pm \operatorname{dist}(x, \Gamma_c)` (:meth:`Crack.signed_distance`). The
  sign is that of :math:`(x - c)\cdot n`, with :math:`c` the closest point of the nearest
  segment. If :math:`c` is an interior kink :math:`p_j`, the pseudo-normal
  :math:`n_{j-1} + n_j` is used, which gives the correct side on both the convex and the
  concave side of the kink (the two segment normals may disagree in the wedge of a sharp
  kink). Behind a crack end the sign is that of the end segment's normal, so it flips across
  the ray extending the crack beyond its ends (irrelevant in cut cells, which do not contain
  an end; tip cells are split along that ray).
* :math:`\psi(x) = (x - x_{tip})\cdot d_{tip}` (:meth:`Crack.tangential`), ``< 0`` behind the
  tip, with :math:`d_{tip}` the unit tangent pointing out of the crack.

Snapping (hostile geometry: a crack through a vertex, along an edge, a tip on a node or edge).
Nodal values with :math:`|\phi| < \mathtt{snap}\, h` are replaced by :math:`+\mathtt{snap}\, h`
(they are moved to the ``+`` side), with :math:`h` the largest cell diameter of the mesh
(a global constant, so a node shared by cells or ranks is snapped the same way everywhere).
Containment tests (crack touching a cell, tip in a cell, tip on the boundary) use the same
length as a margin.

Cell classes (:meth:`Crack.classify`, owned cells only):

* ``tip_cells[i]``: the closed cell contains tip ``i`` (all cells around a node or an edge when
  the tip lies on it).
* ``cut``: not a tip cell, the crack touches the closed cell, and either the snapped nodal
  :math:`\phi` changes sign over the cell vertices (:math:`\min < 0 < \max`) or the geometric
  split (:func:`~dolfinx_meshfree.quadrature.cut.side_areas`) leaves an area above
  :math:`\mathtt{snap}\, h_T^2` on both sides (a kinked crack entering and leaving through the
  same edge). A crack running along an edge thus cuts the cells on its ``-`` side (whose
  split is entirely on the ``-`` side), and the edge's nodes are Heaviside-enriched.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field, replace

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import dolfinx

from ..arrays import unique
from ..geometry import locate
from ..quadrature.cut import (
    polygon_boxes,
    polygon_diameters,
    polyline_crossings,
    segments_touch_polygons,
    side_areas,
)
from .mesh_polygons import owned_polygons

__all__ = ["Crack", "CrackCells", "Tip", "nodes_within"]


@dataclass(frozen=True, eq=False)
class Tip:
    """A crack tip: a crack end strictly inside the mesh.

    Attributes:
        position: Tip coordinates ``(2,)``.
        direction: Unit tangent ``(2,)`` pointing out of the crack (the growth direction).
        end: ``0`` for the first polyline point, ``1`` for the last.
        crack: The crack it belongs to.
    """

    position: npt.NDArray[np.float64]
    direction: npt.NDArray[np.float64]
    end: int
    crack: Crack | None = field(default=None, repr=False)


def _check_2d(msh: dolfinx.mesh.Mesh) -> None:
    if msh.topology.dim != 2 or msh.geometry.dim < 2:
        raise ValueError("Crack supports 2D meshes (triangles, quadrilaterals) only")


class Crack:
    r"""An open polyline crack in 2D (straight or kinked).

    Args:
        points: ``(k+1, 2)`` polyline points, ``k >= 1``.
        snap: Relative snapping tolerance (times the largest cell diameter :math:`h`): nodal
            level-set values :math:`|\phi| < \mathtt{snap}\, h` become :math:`+\mathtt{snap}\,h`
            and geometric tests use :math:`\mathtt{snap}\, h` as a margin.

    Raises:
        ValueError: Fewer than 2 distinct points, not 2D, a zero-length segment, non-finite
            coordinates, or a segment folding back exactly onto the previous one.
    """

    def __init__(self, points: npt.ArrayLike, snap: float = 1e-6):
        pts = np.array(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(
                f"crack points must have shape (k+1, 2) (2D polyline), got {pts.shape}"
            )
        if not np.all(np.isfinite(pts)):
            raise ValueError("crack points must be finite")
        if len(pts) < 2 or len(np.unique(pts, axis=0)) < 2:
            raise ValueError("a crack needs at least 2 distinct points")
        seg = np.diff(pts, axis=0)
        L = np.linalg.norm(seg, axis=1)
        scale = np.ptp(pts, axis=0).max()
        if np.any(L <= 1e-12 * scale):
            j = int(np.argmin(L))
            raise ValueError(f"crack segment {j} ({pts[j]} -> {pts[j + 1]}) has zero length")
        t = seg / L[:, None]
        if len(t) > 1 and np.any(np.einsum("ki,ki->k", t[:-1], t[1:]) < -1.0 + 1e-12):
            raise ValueError("the crack folds back onto itself (a 180 degree kink)")
        if not snap >= 0.0:
            raise ValueError(f"snap must be >= 0, got {snap}")
        self.points: npt.NDArray[np.float64] = pts
        self.lengths: npt.NDArray[np.float64] = L
        self.tangents: npt.NDArray[np.float64] = t
        self.normals: npt.NDArray[np.float64] = np.stack([-t[:, 1], t[:, 0]], axis=1)
        self.snap = float(snap)
        self._tip_cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    @property
    def num_segments(self) -> int:
        """Number of segments ``k``."""
        return len(self.lengths)

    def __repr__(self) -> str:
        return f"Crack({self.points.tolist()}, snap={self.snap})"

    def __getstate__(self) -> dict:  # copies and pickles leave the per-mesh cache behind
        return {k: v for k, v in self.__dict__.items() if k != "_tip_cache"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._tip_cache = weakref.WeakKeyDictionary()

    # ----------------------------------------------------------------------------------------
    # level sets
    # ----------------------------------------------------------------------------------------
    def closest(self, x: npt.ArrayLike) -> tuple[npt.NDArray, npt.NDArray, npt.NDArray]:
        """Nearest segment, its clamped parameter and the closest point.

        Args:
            x: Points ``(n, 2)`` (or ``(n, 3)``, the third coordinate is ignored).

        Returns:
            ``seg (n,)`` segment index (first one on ties), ``s (n,)`` parameter in
            ``[0, 1]`` along it, ``c (n, 2)`` closest point.
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])[:, :2]
        p0, t = self.points[:-1], self.tangents
        # (n, k) arrays per coordinate (einsum over the axis of length 2 was 3x slower)
        s = np.clip(((x[:, :1] - p0[:, 0]) * t[:, 0] + (x[:, 1:2] - p0[:, 1]) * t[:, 1])
                    / self.lengths, 0.0, 1.0)
        sl = s * self.lengths
        ex = x[:, :1] - (p0[:, 0] + sl * t[:, 0])
        ey = x[:, 1:2] - (p0[:, 1] + sl * t[:, 1])
        j = np.argmin(ex * ex + ey * ey, axis=1)
        r = np.arange(len(x))
        return j, s[r, j], p0[j] + sl[r, j][:, None] * t[j]

    def signed_distance(
        self, x: npt.ArrayLike, h: float | npt.ArrayLike | None = None
    ) -> npt.NDArray[np.float64]:
        r"""Signed distance :math:`\phi` to the polyline (see the module docstring).

        Args:
            x: Points ``(n, 2)``.
            h: Optional length (scalar or ``(n,)``): values with
                :math:`|\phi| < \mathtt{snap}\, h` are replaced by :math:`+\mathtt{snap}\, h`
                (the snapped nodal level set).

        Returns:
            ``phi (n,)``, finite.
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])[:, :2]
        j, s, c = self.closest(x)
        k = self.num_segments
        nrm = self.normals[j].copy()
        at_end = (s >= 1.0) & (j < k - 1)  # closest point: kink p_{j+1}
        at_start = (s <= 0.0) & (j > 0)  # closest point: kink p_j
        nrm[at_end] += self.normals[np.minimum(j[at_end] + 1, k - 1)]
        nrm[at_start] += self.normals[j[at_start] - 1]
        r = x - c
        dist = np.linalg.norm(r, axis=1)
        phi = np.where(np.einsum("ni,ni->n", r, nrm) >= 0.0, dist, -dist)
        if h is not None:
            eps = self.snap * np.broadcast_to(np.asarray(h, np.float64), phi.shape)
            phi = np.where(np.abs(phi) < eps, eps, phi)
        return phi

    def crossing(self, a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
        r"""Where the segments :math:`a \to b` ``(n, 2)`` first cross the crack polyline.

        Returns ``s (n,)``: the smallest :math:`s \in (0, 1)` with :math:`a + s(b - a)` on the
        crack (:func:`~dolfinx_meshfree.quadrature.cut.polyline_crossings`), NaN if none.
        """
        return polyline_crossings(self.points, a, b)

    def tangential(self, x: npt.ArrayLike, tip: Tip) -> npt.NDArray[np.float64]:
        r"""Tip level set :math:`\psi(x) = (x - x_{tip})\cdot d_{tip}` (``< 0`` behind the tip).

        Args:
            x: Points ``(n, 2)``.
            tip: The tip.

        Returns:
            ``psi (n,)``.
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])[:, :2]
        return (x - tip.position) @ tip.direction

    def polar(self, x: npt.ArrayLike, tip: Tip) -> tuple[npt.NDArray, npt.NDArray]:
        r"""Tip polar coordinates :math:`r = |x - x_{tip}|`, :math:`\theta \in (-\pi, \pi]`.

        :math:`\theta` is measured from :math:`d_{tip}` (counter-clockwise), so the crack lips
        behind a straight tip segment are at :math:`\theta = \pm\pi`.

        Args:
            x: Points ``(n, 2)``.
            tip: The tip.

        Returns:
            ``(r, theta)``, each ``(n,)``.
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])[:, :2]
        d = tip.direction
        rel = x - tip.position
        a = rel @ d
        b = rel @ np.array([-d[1], d[0]])
        return np.hypot(a, b), np.arctan2(b, a)

    # ----------------------------------------------------------------------------------------
    # mesh queries (collective)
    # ----------------------------------------------------------------------------------------
    def _touching(self, P: npt.NDArray, tol: float, boxes: tuple | None = None) -> npt.NDArray:
        lo, hi = polygon_boxes(P) if boxes is None else boxes
        # only cells whose box meets the crack's (a cell farther than tol touches no segment)
        c0, c1 = self.points.min(axis=0) - tol, self.points.max(axis=0) + tol
        near = np.flatnonzero((hi[:, 0] >= c0[0]) & (hi[:, 1] >= c0[1])
                              & (lo[:, 0] <= c1[0]) & (lo[:, 1] <= c1[1]))
        Pn, bn = P[near], (lo[near], hi[near])
        sub = np.zeros(len(near), dtype=bool)
        for j in range(self.num_segments):  # few segments; vectorised over cells
            sub |= segments_touch_polygons(Pn, self.points[j], self.points[j + 1], tol, bn)
        hit = np.zeros(P.shape[0], dtype=bool)
        hit[near] = sub
        return hit

    def _check_inside(self, msh: dolfinx.mesh.Mesh, hit: npt.NDArray) -> None:
        if not msh.comm.allreduce(bool(hit.any()), op=MPI.LOR):
            lo, hi = self.points.min(axis=0), self.points.max(axis=0)
            raise ValueError(
                f"crack outside the domain: no segment of the crack (bounding box {lo} x {hi}) "
                "meets any cell of the mesh. Fix: give crack points in mesh coordinates."
            )

    def tips(self, msh: dolfinx.mesh.Mesh) -> list[Tip]:
        """The crack ends strictly inside the mesh (collective; same list on every rank).

        An end is located with dolfinx point location on every rank and the results are
        combined with ``allreduce``; an end outside the mesh or within ``snap * h`` of a boundary
        facet (an edge crack) is not a tip.

        Args:
            msh: 2D mesh of triangles or quadrilaterals.

        Returns:
            Tips in the order end 0, end 1 (0, 1 or 2 tips).

        Raises:
            ValueError: If the crack misses the mesh ("crack outside the domain").
        """
        _check_2d(msh)

        def compute():
            op = owned_polygons(msh)
            self._check_inside(msh, self._touching(op.P, self.snap * op.h, op.boxes))
            return self._tips(msh, op.h)

        return [replace(t, position=t.position.copy(), direction=t.direction.copy())
                for t in self._cached(msh, "tips", compute)]

    def _cached(self, msh: dolfinx.mesh.Mesh, what: str, compute):
        """``compute()``, kept per mesh and keyed by the crack's and the mesh's coordinates.

        A growth step asks a crack for its tips and cells several times (each a pass over all
        cells); the key is the same on every rank, so collective computations stay aligned.
        """
        key = (what, self.points.tobytes(), self.snap, hash(msh.geometry.x.tobytes()))
        kept = self._tip_cache.setdefault(msh, {})
        if key not in kept:
            for k in [k for k in kept if k[0] == what]:  # one entry per kind
                del kept[k]
            kept[key] = compute()
        return kept[key]

    def _tips(self, msh: dolfinx.mesh.Mesh, h: float) -> list[Tip]:
        """:meth:`tips` once the crack is known to meet the mesh (collective)."""
        tdim = msh.topology.dim
        tol = self.snap * h
        ends = self.points[[0, -1]]
        found = locate(msh, ends) >= 0
        msh.topology.create_connectivity(tdim - 1, tdim)
        bf = dolfinx.mesh.exterior_facet_indices(msh.topology)
        on_bnd = np.zeros(2, dtype=bool)
        if len(bf):
            g = dolfinx.mesh.entities_to_geometry(msh, tdim - 1, bf)
            xf = msh.geometry.x[g[:, :2], :2]  # facet vertices (straight facets)
            a, e = xf[:, 0], xf[:, 1] - xf[:, 0]
            le2 = np.maximum(np.einsum("fi,fi->f", e, e), 1e-300)
            for i in range(2):
                s = np.clip(np.einsum("fi,fi->f", ends[i] - a, e) / le2, 0.0, 1.0)
                dist = np.linalg.norm(a + s[:, None] * e - ends[i], axis=1)
                on_bnd[i] = bool(dist.min() <= tol)
        found = np.array([msh.comm.allreduce(bool(f), op=MPI.LOR) for f in found])
        on_bnd = np.array([msh.comm.allreduce(bool(b), op=MPI.LOR) for b in on_bnd])
        out = []
        if found[0] and not on_bnd[0]:
            out.append(Tip(self.points[0].copy(), -self.tangents[0].copy(), 0, self))
        if found[1] and not on_bnd[1]:
            out.append(Tip(self.points[-1].copy(), self.tangents[-1].copy(), 1, self))
        return out

    def classify(self, msh: dolfinx.mesh.Mesh) -> CrackCells:
        """Classify the owned cells: cut cells and tip cells (collective).

        Args:
            msh: 2D mesh of triangles or quadrilaterals (straight sided; P1/P2, Q1/Q2).

        Returns:
            The :class:`CrackCells`.

        Raises:
            ValueError: If the crack misses the mesh ("crack outside the domain").
        """
        _check_2d(msh)
        return self._cached(msh, "cells", lambda: self._classify(msh))

    def _classify(self, msh: dolfinx.mesh.Mesh) -> CrackCells:
        op = owned_polygons(msh)
        cells, P, boxes, h = op.cells, op.P, op.boxes, op.h
        tol = self.snap * h
        hit = self._touching(P, tol, boxes)
        self._check_inside(msh, hit)
        tips = self._tips(msh, h)
        tip_cells = [cells[segments_touch_polygons(P, t.position, t.position, tol, boxes)]
                     for t in tips]
        is_tip = np.zeros(len(cells), dtype=bool)
        for tc in tip_cells:
            is_tip[tc] = True
        cand = np.flatnonzero(hit & ~is_tip)
        Pc = P[cand]
        phi = self.signed_distance(Pc.reshape(-1, 2), h).reshape(Pc.shape[:2])
        change = (phi.min(axis=1) < 0.0) & (phi.max(axis=1) > 0.0)
        if len(cand):
            hc = polygon_diameters(Pc)
            areas = side_areas(Pc, self)
            two = np.all(areas > self.snap * hc[:, None] ** 2, axis=1)
        else:
            two = np.zeros(0, dtype=bool)
        cut = cells[cand[change | two]].astype(np.int32)
        tip_cells = [t.astype(np.int32) for t in tip_cells]
        for a in (cut, *tip_cells):  # shared by every caller (see _cached)
            a.flags.writeable = False
        return CrackCells(self, msh, cut, tip_cells, tips, h)


def _mark_nodes(V: dolfinx.fem.FunctionSpace, cells: npt.NDArray[np.int32]) -> npt.NDArray:
    """Nodes (blocked local dofs incl. ghosts) of owned ``cells``, consistent across ranks.

    Marks on the owned cells, sums into owners (``scatter_reverse(add)``) and copies back to
    ghosts (``scatter_forward``) over ``V.dofmap.index_map``.
    """
    im = V.dofmap.index_map
    vec = dolfinx.la.vector(im, 1, dtype=np.float64)
    vec.array[:] = 0.0
    if len(cells):
        vec.array[unique(V.dofmap.list[cells].ravel())] = 1.0
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    vec.scatter_forward()
    return vec.array > 0.0


def nodes_within(
    msh: dolfinx.mesh.Mesh,
    radius: float,
    tip: Tip,
    V: dolfinx.fem.FunctionSpace | None = None,
) -> npt.NDArray[np.int32]:
    r"""Nodes within ``radius`` of a tip: :math:`|x_I - x_{tip}| \le radius`.

    Coordinates of ghosts are known locally, so the set is consistent across ranks without
    communication.

    Args:
        msh: The mesh.
        radius: Radius of the geometric enrichment zone.
        tip: The tip.
        V: If given, a Lagrange space: return its blocked local dof indices (incl. ghosts);
            otherwise indices into ``msh.geometry.x``.

    Returns:
        Sorted ``int32`` indices.
    """
    if V is None:
        x = msh.geometry.x[:, :2]
    else:
        x = V.tabulate_dof_coordinates()[:, :2]
    d = np.linalg.norm(x - tip.position, axis=1)
    return np.flatnonzero(d <= radius).astype(np.int32)


@dataclass(eq=False)
class CrackCells:
    """Owned cells touched by a crack, and node sets for the enrichment.

    Attributes:
        crack: The crack.
        mesh: The mesh.
        cut: Owned cells fully crossed by the crack (not tip cells), ``int32``.
        tip_cells: Per tip, the owned cells containing it.
        tips: The tips (:meth:`Crack.tips`).
        h: The global mesh size used for snapping.
    """

    crack: Crack
    mesh: dolfinx.mesh.Mesh
    cut: npt.NDArray[np.int32]
    tip_cells: list[npt.NDArray[np.int32]]
    tips: list[Tip]
    h: float

    def all_tip_cells(self) -> npt.NDArray[np.int32]:
        """Union of the tip cells of all tips (sorted)."""
        if not self.tip_cells:
            return np.zeros(0, np.int32)
        return unique(np.concatenate(self.tip_cells)).astype(np.int32)

    def tip_nodes(
        self,
        V: dolfinx.fem.FunctionSpace,
        radius: float | None = None,
        tip: int | None = None,
    ) -> npt.NDArray[np.int32]:
        """Tip-enriched nodes (collective).

        Topological (``radius=None``): the nodes of the tip cells. Geometric: the nodes within
        ``radius`` of the tip (:func:`nodes_within`) **together with** the nodes of the tip
        cells, so the cell containing the tip is always enriched even for a small radius.

        Args:
            V: Lagrange space on ``mesh``.
            radius: Radius of the geometric zone, or ``None``.
            tip: Index into ``tips`` (default: all tips).

        Returns:
            Sorted blocked local dof indices (owned and ghost) of ``V``.
        """
        sel = range(len(self.tips)) if tip is None else [int(tip)]
        cells = [self.tip_cells[i] for i in sel]
        cells = np.concatenate(cells) if cells else np.zeros(0, np.int32)
        mark = _mark_nodes(V, cells)
        if radius is not None:
            for i in sel:
                mark[nodes_within(self.mesh, radius, self.tips[i], V)] = True
        return np.flatnonzero(mark).astype(np.int32)

    def heaviside_nodes(
        self, V: dolfinx.fem.FunctionSpace, tip_radius: float | None = None
    ) -> npt.NDArray[np.int32]:
        """Heaviside-enriched nodes: nodes of cut cells minus the tip nodes (collective).

        Args:
            V: Lagrange space on ``mesh``.
            tip_radius: Radius of the tip zone removed (see :meth:`tip_nodes`).

        Returns:
            Sorted blocked local dof indices (owned and ghost) of ``V``.
        """
        mark = _mark_nodes(V, self.cut)
        mark[self.tip_nodes(V, tip_radius)] = False
        return np.flatnonzero(mark).astype(np.int32)

