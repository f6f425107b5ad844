"""X-FEM enrichments on the FE partition of unity: Heaviside and crack-tip branch functions.

Both are shifted node enrichments :math:`N_J (F - F(x_J))` (seed eqs. 45–47,
:mod:`~dolfinx_meshfree.enrichments.nodal`): F is the side of the crack (eq. 47) or runs over
the four branch functions of seed eq. (34).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import fem

from ..geometry import cell_geometry, cell_node_coordinates, cell_volumes, facet_geometry
from ..quadrature.rules import QuadratureRule, gauss, subcell_rule
from .nodal import _NodeEnrichment

__all__ = ["CrackTip", "Heaviside", "multi_crack_rules"]


def _direct_scaling(V: fem.FunctionSpace) -> str | None:
    """The crack enrichments' scaling for direct solves: none on P1, block (None) above.

    Unscaled, the P2 edge crack of ``tests/growth_problems.py`` at n = 41 (34.6k dofs) broke
    MUMPS down (residual NaN: Cholesky with 77 null pivots, LU with every ordering but AMD);
    block-scaled, Cholesky solved it with K_I within 1.5e-5 of the converged value.
    """
    return "none" if V.element.basix_element.degree == 1 else None


class Heaviside(_NodeEnrichment):
    r"""Shifted Heaviside enrichment of the nodes whose support the crack cuts (seed eq. 47).

    The enrichment function is :math:`F = H(\phi)`, with :math:`\phi` the signed distance to the
    crack and H = ±1.

    The nodes of cells containing a tip (and, with ``tip_radius``, the nodes of the geometric
    tip zone) are left to the tip enrichment, as in standard X-FEM.

    Args:
        crack: The crack geometry.
        tip_radius: Radius of a zone around each tip whose nodes are not Heaviside-enriched;
            None (default, recommended): only the nodes of the cells containing a tip, so the
            zone nodes of a geometric :class:`CrackTip` carry both (measured: 2.5x smaller K
            errors on the inclined centre crack than with ``tip_radius`` = the tip radius).
        min_fraction: Nodes whose support is cut with a smaller side than this fraction of the
            support area are not enriched (their function is nearly zero: it only spoils the
            conditioning). Dropping a node leaves an error of about the opening times
            sqrt(fraction), so the default 1e-8 is small; with Béchet's block scaling (the
            default with iterative solvers) or a direct factorisation such nodes are harmless
            down to that level (1e-4 left a mesh-independent floor in K at 256² cells; MUMPS
            gave the same K scaled and unscaled for a crack 1e-2 to 1e-6 h above a node row).
        degree: Gauss degree on each sub-triangle of a cut cell.
    """

    # a direct factorisation of P1 needs no block scaling here (K of the edge and inclined
    # cracks equal the block-scaled solve's to 1.3e-13; T^T A T was 55-90 ms of a 0.26 s
    # solve); P2 does (setup: _direct_scaling)
    direct_scaling = "none"

    nfun = 1
    rule_priority = 1
    #: the crack's mouth splits the exterior facets it crosses (their ``ds`` terms jump there)
    cuts_facets = True

    def __init__(
        self, crack, tip_radius: float | None = None, min_fraction: float = 1e-8,
        degree: int = 4,
    ):
        self.crack = crack
        self.tip_radius = tip_radius
        self.min_fraction = float(min_fraction)
        self.degree = int(degree)

    def setup(self, V: fem.FunctionSpace) -> None:
        """Attach one dof per component to every node with a cut support."""
        self.direct_scaling = _direct_scaling(V)
        msh = V.mesh
        self._cc = self.crack.classify(msh)
        nodes = self._cc.heaviside_nodes(V, tip_radius=self.tip_radius)
        nodes = self._drop_small_cuts(V, nodes)
        self._cut_rule = None
        self._bind_nodes(V, nodes)

    def _drop_small_cuts(self, V, nodes):
        """Remove nodes whose support is cut with a side smaller than ``min_fraction``."""
        from ..quadrature.cut import split_cells

        msh = V.mesh
        cut = self._cc.cut
        nloc = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        area = dolfinx.la.vector(V.dofmap.index_map, 2)  # (+ side, - side) per node
        area.array[:] = 0.0
        arr = area.array.reshape(nloc, 2)
        ncells = msh.topology.index_map(msh.topology.dim).size_local
        dm_all = V.dofmap.list[:ncells]
        marked = np.zeros(nloc, dtype=bool)
        marked[nodes] = True
        patch = np.flatnonzero(marked[dm_all].any(axis=1)).astype(np.int32)
        uncut = np.setdiff1d(patch, cut).astype(np.int32)
        if len(uncut):  # whole cells, on the side of their centroid
            mid = basix.geometry(msh.basix_cell()).mean(axis=0)[None, :]
            xc = cell_geometry(msh, uncut, mid)[0][:, 0]
            plus = self.crack.signed_distance(xc) >= 0.0
            vol = cell_volumes(msh, uncut)
            dm = dm_all[uncut]
            np.add.at(arr[:, 0], dm.ravel(), np.repeat(np.where(plus, vol, 0.0), dm.shape[1]))
            np.add.at(arr[:, 1], dm.ravel(), np.repeat(np.where(plus, 0.0, vol), dm.shape[1]))
        if len(cut):
            r = split_cells(msh, cut, self.crack, degree=1)
            plus = np.where(r.side > 0, r.wdet, 0.0).sum(axis=1)
            minus = np.where(r.side < 0, r.wdet, 0.0).sum(axis=1)
            dm = V.dofmap.list[r.cells]
            np.add.at(arr[:, 0], dm.ravel(), np.repeat(plus, dm.shape[1]))
            np.add.at(arr[:, 1], dm.ravel(), np.repeat(minus, dm.shape[1]))
        area.scatter_reverse(dolfinx.la.InsertMode.add)
        area.scatter_forward()
        arr = area.array.reshape(nloc, 2)
        tot = arr.sum(axis=1)
        frac = np.divide(arr.min(axis=1), tot, out=np.zeros(nloc), where=tot > 0)
        keep = frac[nodes] >= self.min_fraction
        own = nodes < V.dofmap.index_map.size_local
        self.num_dropped = int(msh.comm.allreduce(int((~keep & own).sum())))
        return nodes[keep]

    def _functions(self, x):
        phi = self.crack.signed_distance(x)
        H = np.where(phi >= 0.0, 1.0, -1.0)
        return H[:, None], np.zeros((len(x), 1, x.shape[1]))

    def _node_values(self, nodes, xn):
        # The geometric side of the node, not a snapped one: at a node the FE coefficient is
        # the limit of u^h from the side where H = H(x_J), so this must be the side the
        # Dirichlet data of a node near the crack come from (on the crack: +). Evaluated by
        # the owner of the node only (see _bind_nodes).
        phi = self.crack.signed_distance(xn)
        return np.where(phi >= 0.0, 1.0, -1.0)[:, None]

    def facet_level_set(self, cells: npt.NDArray[np.int32],
                        local_facets: npt.NDArray[np.int32]) -> tuple:
        """A linear level set along each exterior facet, rooted where the crack crosses it.

        The root is :meth:`~dolfinx_meshfree.fracture.Crack.crossing`; 1 at both ends where
        the crack does not cross. Only the root is used: both sides are material.
        """
        x = facet_geometry(self.V.mesh, cells, local_facets, np.array([[0.0], [1.0]]))[1]
        s = self.crack.crossing(x[:, 0], x[:, 1])
        cut = ~np.isnan(s)
        return np.where(cut, -s, 1.0), np.where(cut, 1.0 - s, 1.0)

    def quadrature_rule(self) -> QuadratureRule:
        """Uncut cells of the support: the functions are FE polynomials there."""
        return gauss(self.V.mesh.topology.cell_name(), 2 * self.V.element.basix_element.degree)

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """Cut cells are split along the crack into sub-triangles."""
        from ..quadrature.cut import split_cells

        cut = np.intersect1d(cells, self._cc.cut).astype(np.int32)
        if len(cut) == 0:
            return []
        r = split_cells(self.V.mesh, cut, self.crack, degree=self.degree)
        return [(r.cells, r.X, r.w)]


class CrackTip(_NodeEnrichment):
    r"""The four branch functions of seed eq. (34) on the nodes near a crack tip.

    .. math::
        \{\sqrt r\sin\tfrac\theta2,\ \sqrt r\cos\tfrac\theta2,\ \sqrt r\sin\tfrac\theta2\sin\theta,
          \ \sqrt r\cos\tfrac\theta2\sin\theta\}.

    :math:`\theta` is measured to the crack behind the tip, also behind a kink inside the zone
    (:meth:`_functions`): the functions jump across the crack faces only.

    Args:
        crack: The crack geometry.
        radius: Geometric zone: all nodes within ``radius`` of the tip (optimal rates); None for
            the topological zone (the nodes of the cells containing the tip).
        tip: Index of the tip among ``crack.tips(mesh)``; None enriches every tip (the
            enrichment is split into one per tip by :class:`EnrichedSpace`).
        n_radial: Radial Gauss points of the almost-polar rule in tip cells.
        n_angular: Angular Gauss points per sub-triangle of tip cells.
        degree: Gauss degree of the zone: on the sub-triangles of cut cells, on the cells of
            the zone (one rule per cell) and, split in 4 first, on the cells near the tip.
            None (default): 6 on P1, 4p + 2 on Pp (10 on P2: the products of two quadratic
            shape functions with the branch functions need it; measured, the P2 edge crack of
            ``tests/growth_problems.py`` on unstructured meshes h = 0.05 ... 0.0125: K_I
            errors up to 2.5e-4 with 6, 1.2e-4 with 8, at most 2.1e-5 with 10).
        near_tip: Cells whose centroid lies within this many cell diameters of the tip get
            the split rule (measured on ``tests/test_xfem.py``'s near-tip patch: the energy
            norm rate of the geometric zone is 0.92 with no split cell, 0.98 with 2, as with every
            zone cell split).
    """

    nfun = 4
    rule_priority = 2
    direct_scaling = "none"  # (as Heaviside)

    def __init__(
        self, crack, radius: float | None = None, tip: int | None = None, n_radial: int = 8,
        n_angular: int = 8, degree: int | None = None, near_tip: float = 2.0,
    ):
        self.crack = crack
        self.radius = radius
        self.tip = tip
        self.n_radial = int(n_radial)
        self.n_angular = int(n_angular)
        self._degree = None if degree is None else int(degree)
        self.degree = 6 if degree is None else int(degree)  # (set by setup from V if None)
        self.near_tip = float(near_tip)

    def expand(self, V: fem.FunctionSpace) -> list[CrackTip]:
        """One enrichment per tip of the crack inside the mesh (collective)."""
        if self.tip is not None:
            return [self]
        tips = self.crack.tips(V.mesh)
        return [
            CrackTip(self.crack, self.radius, i, self.n_radial, self.n_angular, self._degree,
                     self.near_tip)
            for i in range(len(tips))
        ]

    def setup(self, V: fem.FunctionSpace) -> None:
        """Attach four dofs per component to the nodes of the tip zone."""
        self.direct_scaling = _direct_scaling(V)
        p = V.element.basix_element.degree
        self.degree = self._degree if self._degree is not None else (6 if p == 1 else 4 * p + 2)
        self._cc = self.crack.classify(V.mesh)
        if self.tip is None:
            if len(self._cc.tips) != 1:
                raise ValueError(
                    f"The crack has {len(self._cc.tips)} tips inside the mesh; pass the "
                    "CrackTip to EnrichedSpace (it makes one per tip) or choose `tip=`."
                )
            self.tip = 0
        self._tip = self._cc.tips[self.tip]
        nodes = self._cc.tip_nodes(V, radius=self.radius, tip=self.tip)
        self._bind_nodes(V, nodes)

    def _functions(self, x):
        r"""The branch functions with :math:`\theta` measured to the crack behind the tip.

        :math:`\theta = \operatorname{sign}(\phi) \arccos(\psi / r)` (Stolarska et al.
        2001), :math:`\phi` the crack's signed distance, :math:`\psi` the coordinate along
        the tip direction: the tip-frame angle, mirrored (:math:`F_1, F_4` change sign) in the
        wedge between the straight line behind the tip and a crack that turns (:meth:`_wedge`).
        So the functions jump across the crack faces, not across that line, where the body is
        whole. A straight crack is unchanged.
        """
        from ..fracture.williams import branch_functions, branch_gradients

        t = self._tip
        F = branch_functions(x, t.position, t.direction)
        dF = branch_gradients(x, t.position, t.direction)
        w = self._wedge(x)
        if w.any():
            F[np.ix_(w, (0, 3))] *= -1.0
            dF[w[:, None] & np.isin(np.arange(4), (0, 3))[None, :]] *= -1.0
        return F, dF

    def _wedge(self, x) -> npt.NDArray[np.bool_]:
        """Points behind the tip on one side of its line and on the other side of the crack.

        Only where the nearest crack point is off the tip's own segment (behind a kink).
        """
        t = self._tip
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])[:, :2]
        e1 = np.asarray(t.direction, dtype=np.float64)[:2]
        d = x - np.asarray(t.position, dtype=np.float64)[:2]
        along, across = d @ e1, d @ np.array([-e1[1], e1[0]])
        upper = (across > 0) | ((across == 0) & (along < 0))  # tip-frame angle in (0, pi]
        seg, _, _ = self.crack.closest(x)
        own = self.crack.num_segments - 1 if t.end == 1 else 0
        side = self.crack.signed_distance(x) >= 0  # the side of the segment normals
        if t.end == 0:  # (the normals point to the right of the direction at end 0)
            side = ~side
        return (seg != own) & (along < 0) & (side != upper)

    def quadrature_rule(self) -> QuadratureRule:
        """Uncut zone cells away from the tip: smooth but non-polynomial functions.

        One Gauss rule of ``degree`` per cell (6 on P1: 12 points on a triangle): away from
        the tip the branch functions are smooth on the cell scale (their k-th derivatives grow like
        :math:`r^{1/2-k}`, so the relative error of a degree-p rule on a cell of size h at
        distance r is about :math:`(h/r)^{p+1}`). The cells within ``near_tip`` cell sizes of
        the tip get the rule split in 4 first (:meth:`cell_rules`).
        """
        return subcell_rule(self.V.mesh.topology.cell_name(), self.degree, 1)

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """Almost-polar rule in the tip cells, sub-triangles in cut cells of the zone."""
        from ..quadrature.cut import split_cells
        from ..quadrature.tip import tip_rule

        msh = self.V.mesh
        out = []
        tipc = np.intersect1d(cells, self._cc.tip_cells[self.tip]).astype(np.int32)
        if len(tipc):
            r = tip_rule(msh, tipc, self._tip, self.n_radial, self.n_angular, crack=self.crack)
            out.append((r.cells, r.X, r.w))
        cut = np.setdiff1d(np.intersect1d(cells, self._cc.cut), tipc).astype(np.int32)
        if len(cut):
            r = split_cells(msh, cut, self.crack, degree=self.degree)
            out.append((r.cells, r.X, r.w))
        near = self._near_cells(np.setdiff1d(cells, np.concatenate([tipc, cut])))
        if len(near):
            q = subcell_rule(msh.topology.cell_name(), self.degree, 2)
            nq = len(q.weights)
            out.append((near, np.broadcast_to(q.points, (len(near), nq, q.points.shape[1])),
                        np.broadcast_to(q.weights, (len(near), nq))))
        return out

    def _near_cells(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int32]:
        """The cells whose centroid lies within ``near_tip`` cell diameters of the tip."""
        if self.near_tip <= 0 or len(cells) == 0:
            return np.zeros(0, np.int32)
        P = cell_node_coordinates(self.V.mesh, cells)
        diam = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=-1).max(axis=(1, 2))
        r = np.linalg.norm(P.mean(axis=1) - self._tip.position[: P.shape[2]], axis=1)
        return np.asarray(cells[r < self.near_tip * diam], dtype=np.int32)


def multi_crack_rules(enrichments: list, cells: npt.NDArray[np.int32]) -> list[tuple]:
    """The rule of the cells among ``cells`` where enrichments of two or more cracks act.

    Each crack's enrichment (:class:`Heaviside`, :class:`CrackTip`) splits the cells it cuts
    along its own crack only; a cell that one crack cuts and the functions of another crack
    also live on (two cracks in one row of cells, a crack through another's tip zone) needs
    pieces on one side of every crack, or the other crack's jump is integrated by a Gauss rule
    across it. Such cells are split by the lines of all those cracks
    (:func:`~dolfinx_meshfree.quadrature.cut.split_cells`), with the highest degree of the
    enrichments. A tip cell another crack cuts gets its tip's almost-polar rule on fans clipped
    by the other crack's segment lines too (:func:`~.quadrature.tip.tip_rule`, ``others``).
    ``[(cells, X, w)]`` or ``[]``.
    """
    from ..quadrature.cut import split_cells

    mine = [e for e in enrichments if isinstance(e, Heaviside | CrackTip)]
    cracks: dict[int, tuple] = {}  # id(crack) -> (crack, enrichments)
    for e in mine:
        cracks.setdefault(id(e.crack), (e.crack, []))[1].append(e)
    if len(cracks) < 2 or len(cells) == 0:
        return []
    cells = np.asarray(cells, dtype=np.int32)
    count = np.zeros(len(cells), dtype=np.int64)
    cut = np.zeros(len(cells), dtype=bool)
    tip = np.zeros(len(cells), dtype=bool)
    for _crack, es in cracks.values():
        count += np.isin(cells, np.concatenate([e.cells for e in es]))
        cut |= np.isin(cells, es[0]._cc.cut)
        tip |= np.isin(cells, es[0]._cc.all_tip_cells())
    joint = cells[(count >= 2) & cut & ~tip]
    out = _tip_cells_other_cracks(mine, cracks, cells)
    if len(joint):
        r = split_cells(mine[0].V.mesh, joint, [c for c, _ in cracks.values()],
                        degree=max(e.degree for e in mine))
        out.append((r.cells, r.X, r.w))
    return out


def _tip_cells_other_cracks(mine: list, cracks: dict, cells) -> list[tuple]:
    """The tip rules of tip cells another crack cuts, its segment lines clipping the fans."""
    from ..quadrature.tip import tip_rule

    out = []
    for e in mine:
        if not isinstance(e, CrackTip):
            continue
        tc = np.intersect1d(cells, e._cc.tip_cells[e.tip]).astype(np.int32)
        hits = {id(c): np.isin(tc, es[0]._cc.cut) for c, es in cracks.values() if c is not e.crack}
        others = [cracks[k][0] for k, h in hits.items() if h.any()]
        if not others:
            continue
        crossed = np.any([hits[id(c)] for c in others], axis=0)
        r = tip_rule(e.V.mesh, tc[crossed], e._tip, e.n_radial, e.n_angular, crack=e.crack,
                     others=others)
        out.append((r.cells, r.X, r.w))
    return out
