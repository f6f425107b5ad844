r"""Partition-of-unity enrichment with the user's own functions (seed eqs. 45–47).

The h-p clouds of seed eqs. (45)–(46) (a partition of unity times an extrinsic basis
:math:`L_j`) and the X-FEM enrichments of eq. (47) are one mechanism: on the FE partition of
unity :math:`\sum_I N_I = 1`,

.. math::
    u^h(x) = \sum_I N_I(x)\, a_I
        + \sum_{I \in S} \sum_j N_I(x)\,\bigl(L_j(x) - L_j(x_I)\bigr)\, b_{Ij},

for a node set S. The shift by :math:`L_j(x_I)` keeps the Kronecker property at the FE nodes
(:math:`a_I = u^h(x_I)`), so ``fem.dirichletbc`` on the FE dofs works unchanged. Where every
node of a cell is enriched, :math:`a_I = u(x_I)` and :math:`b_{Ij} = c_j` reproduce
:math:`\sum_j c_j L_j` exactly (plus the FE space): a corner singularity, a wave, a kink.

:class:`PUEnrichment` is the shifted node enrichment of
:mod:`~dolfinx_meshfree.enrichments.nodal` (the machinery of ``Heaviside`` and ``CrackTip``:
dofs as a sub-map of the FE node map, Béchet's block scaling per node) with the functions,
node set and quadrature hints of the user.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import dolfinx
import ufl
from dolfinx import fem

from ..geometry import cell_geometry, cell_node_coordinates, dof_coordinates, tabulate_basis
from ..quadrature.rules import QuadratureRule, subcell_rule
from .level_set import LevelSet, check_space, cut_cells, nodal_values
from .nodal import _NodeEnrichment, _nodes_of_cells
from .pu_functions import EnrichmentFunctions

__all__ = ["CutBy", "NearPoint", "PUEnrichment", "cut_by", "near_point"]

#: Relative size of :math:`L - I_h L` on the enriched patch below which L counts as reproduced.
DEPENDENCE_RTOL = 1e-9


class NearPoint:
    r"""Node selector :math:`|x - p| \le r` (a ``where=`` of :class:`PUEnrichment`).

    Attributes:
        point: The centre p.
        radius: The radius r.
    """

    def __init__(self, point: npt.ArrayLike, radius: float):
        self.point = np.asarray(point, dtype=np.float64).ravel()
        self.radius = float(radius)

    def __call__(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Whether the points ``x`` (gdim or 3, n) lie within the radius (round-off slack)."""
        d = x[: len(self.point)] - self.point[:, None]
        return np.sqrt(np.einsum("in,in->n", d, d)) <= self.radius * (1.0 + 1e-12)

    def __repr__(self) -> str:
        return f"near_point({self.point.tolist()}, radius={self.radius})"


def near_point(point: npt.ArrayLike, radius: float) -> NearPoint:
    """The FE nodes within ``radius`` of ``point``: a ``where=`` of :class:`PUEnrichment`."""
    return NearPoint(point, radius)


class CutBy:
    r"""Node selector: the nodes of the cells a level set cuts (a ``where=`` of PUEnrichment).

    A cell is cut where the nodal values of :math:`\phi` change sign over its vertices (the
    zero line of the P1 interpolant crosses it), as for :meth:`PUEnrichment.ridge` and
    :class:`~dolfinx_meshfree.Void`; the owner of each node evaluates :math:`\phi`, so every
    rank selects the same nodes.

    Attributes:
        level_set: A numpy callable ``x (3, n) -> (n,)`` or a scalar P1 ``fem.Function``.
    """

    def __init__(self, level_set: LevelSet):
        self.level_set = level_set

    def cells(self, V: fem.FunctionSpace) -> npt.NDArray[np.int32]:
        """The owned cells the level set cuts (collective; none anywhere is an error)."""
        who = "PUEnrichment(where=cut_by(...))"
        check_space(V, who)
        return cut_cells(V, nodal_values(V, self.level_set, who), who)

    def __repr__(self) -> str:
        return f"cut_by({self.level_set!r})"


def cut_by(level_set: LevelSet) -> CutBy:
    """The nodes of the cells ``level_set`` cuts: a ``where=`` of :class:`PUEnrichment`."""
    return CutBy(level_set)


def _owner_decides(V: fem.FunctionSpace, own_mark: npt.NDArray[np.bool_]) -> npt.NDArray:
    """Blocked local dofs (owned and ghost) marked by their owner (scatter_forward)."""
    im = V.dofmap.index_map
    vec = dolfinx.la.vector(im, 1, dtype=np.float64)
    vec.array[:] = 0.0
    vec.array[: im.size_local] = own_mark
    vec.scatter_forward()
    return np.flatnonzero(vec.array > 0.0).astype(np.int32)


class PUEnrichment(_NodeEnrichment):
    r"""Shifted PU enrichment :math:`\psi_{Ij} = N_I (L_j - L_j(x_I))` with the user's functions.

    Seed eqs. (45)–(47): any number of functions per node, each enriching every component of
    a vector field (as ``Heaviside``). Combines with the other enrichments in one
    :class:`~dolfinx_meshfree.EnrichedSpace`.

    Args:
        functions: The :math:`L_j`: UFL expressions of ``ufl.SpatialCoordinate(msh)`` (their
            gradients come from ``ufl.grad``) and/or numpy callables
            ``f(x) -> (values (n,), gradients (n, gdim))``, ``x`` of shape ``(gdim, n)``.
        where: The enriched FE nodes: None (all), a callable on node coordinates
            ``x (3, n) -> bool (n,)`` (as ``fem.locate_dofs_geometrically``), e.g.
            :func:`near_point`; or cells (a cell ``MeshTags``: all tagged cells, or an array of
            local cell indices): their nodes; or :func:`cut_by` a level set: the nodes of the
            cells it cuts.
        singular_point: A point where the functions are singular (2D): the cells containing it
            get the almost-polar rule of the crack tip (:func:`~.quadrature.tip.point_rule`),
            the cells within ``near`` cell diameters the Gauss rule split in 4.
        degree: Gauss degree on the enriched cells (default 6); raise it for oscillatory
            functions (waves).
        n_radial: Radial points of the almost-polar rule.
        n_angular: Angular points per fan triangle of the almost-polar rule.
        near: See ``singular_point``.
        blending: ``"standard"`` (default): the nodes of ``where`` carry
            :math:`N_I (L_j - L_j(x_I))`; the cells with some enriched nodes (blending cells)
            cannot reproduce :math:`L_j` and cap the rate of a geometric zone (P1 corner:
            0.94 at h = 1/32 -> 1/64). ``"corrected"`` (Fries 2008): every node of the cells
            touching the zone carries :math:`N_I (L_j - L_j(x_I))\,R` with the ramp
            :math:`R = \sum_{K \in S} N_K` (1 where all nodes are enriched, 0 outside), so
            the blending cells reproduce :math:`R L_j` and the rate is optimal.

    Raises:
        ValueError: At :meth:`setup` (collectively): no node selected; a function that is not
            finite at an enriched node or a quadrature point; a function the FE space
            reproduces on the enriched patch (dependent dofs).
    """

    default_degree: int = 6

    @staticmethod
    def ridge(level_set, degree: int = 4):
        r"""Moës et al. (2003) ridge enrichment of the material interface :math:`\phi = 0`.

        :math:`\psi = \sum_I N_I|\phi_I| - |\sum_I N_I \phi_I|` on the nodes of the cells
        the level set cuts, integrated on the level-set sub-triangles; see
        :class:`~dolfinx_meshfree.enrichments.ridge.Ridge` (P1 on affine triangles).

        Args:
            level_set: A callable ``x (3, n) -> phi (n,)`` or a scalar dolfinx ``Function``.
            degree: Gauss degree on each sub-triangle.
        """
        from .ridge import Ridge

        return Ridge(level_set, degree=degree)

    def __init__(
        self,
        functions: Sequence[ufl.core.expr.Expr | Callable],
        where: Callable | npt.ArrayLike | dolfinx.mesh.MeshTags | None = None,
        singular_point: npt.ArrayLike | None = None,
        degree: int | None = None,
        n_radial: int = 8,
        n_angular: int = 8,
        near: float = 2.0,
        blending: str = "standard",
    ):
        if blending not in ("standard", "corrected"):
            raise ValueError(f"PUEnrichment: blending={blending!r}, not 'standard'/'corrected'.")
        self.blending = blending
        if isinstance(functions, ufl.core.expr.Expr) or callable(functions):
            functions = [functions]
        if len(functions) == 0:
            raise ValueError("PUEnrichment needs at least one function.")
        self.functions = list(functions)
        self.nfun = len(self.functions)
        self.where = where
        self.singular_point = (
            None if singular_point is None else np.asarray(singular_point, np.float64).ravel()
        )
        self.rule_priority = 2 if self.singular_point is not None else 1
        self.degree = self.default_degree if degree is None else int(degree)
        self.n_radial, self.n_angular, self.near = int(n_radial), int(n_angular), float(near)

    # -- setup ------------------------------------------------------------------------------------
    def setup(self, V: fem.FunctionSpace) -> None:
        """Select the nodes, bind their dofs, check the functions (collective)."""
        msh = V.mesh
        gdim = msh.geometry.dim
        if self.singular_point is not None and msh.topology.dim != 2:
            raise NotImplementedError("PUEnrichment(singular_point=...) is for 2D meshes.")
        self._L = EnrichmentFunctions(self.functions, gdim)
        nodes = self._select(V)
        im = V.dofmap.index_map
        n = msh.comm.allreduce(int((nodes < im.size_local).sum()), op=MPI.SUM)
        if n == 0:
            raise ValueError(
                f"PUEnrichment: where={self.where!r} selects no FE node; enlarge the region "
                "(e.g. the radius of near_point) or check its coordinates."
            )
        self.num_nodes = n
        nloc = im.size_local + im.num_ghosts
        zone = np.zeros(nloc, dtype=bool)
        zone[nodes] = True
        if self.blending == "corrected":
            ncells = msh.topology.index_map(msh.topology.dim).size_local
            touch = np.flatnonzero(zone[V.dofmap.list[:ncells]].any(axis=1)).astype(np.int32)
            nodes = _nodes_of_cells(V, touch)
            self._ramp = zone.astype(np.float64)
        self._bind_nodes(V, nodes)
        if self.blending == "corrected":  # R = 0 on cells without a zone node
            self.cells = self.cells[zone[V.dofmap.list[self.cells]].any(axis=1)]
        self._check_functions()

    def _select(self, V: fem.FunctionSpace) -> npt.NDArray[np.int32]:
        """Enriched blocked local dofs (owned and ghost), decided consistently across ranks."""
        msh = V.mesh
        im = V.dofmap.index_map
        nloc = im.size_local + im.num_ghosts
        w = self.where
        if w is None:
            return np.arange(nloc, dtype=np.int32)
        if isinstance(w, CutBy):
            return _nodes_of_cells(V, w.cells(V))
        if callable(w):
            x = V.tabulate_dof_coordinates()[: im.size_local]
            mark = np.asarray(w(x.T.copy()), dtype=bool).reshape(-1)
            return _owner_decides(V, mark)
        tdim = msh.topology.dim
        if isinstance(w, dolfinx.mesh.MeshTags):
            if w.dim != tdim:
                raise ValueError(f"PUEnrichment: where= tags of dimension {w.dim}, not cells.")
            cells = np.asarray(w.indices, dtype=np.int32)
        else:
            cells = np.asarray(w, dtype=np.int32).ravel()
        imc = msh.topology.index_map(tdim)
        if len(cells) and (cells.min() < 0 or cells.max() >= imc.size_local + imc.num_ghosts):
            raise ValueError("PUEnrichment: where= cell indices outside the local mesh.")
        return _nodes_of_cells(V, cells)

    def _node_values(
        self, nodes: npt.NDArray[np.int32], xn: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """L_j at the owned enriched FE ``nodes``: the shifts."""
        # at the nodes themselves: dolfinx's coordinates carry round-off, and a function
        # singular at a node (1/r) would be huge there instead of inf, and pass the check
        xe = dof_coordinates(self.V)[nodes, : xn.shape[1]]
        out = self._L(xe)[0].reshape(len(nodes), self.nfun)
        bad = ~np.isfinite(out).all(axis=0)
        self._node_bad = [self._L.names[j] for j in np.flatnonzero(bad)]
        return out

    def _functions(self, x: npt.NDArray[np.float64]):
        F, dF = self._L(x)
        ok = np.isfinite(F).all(axis=0) & np.isfinite(dF).all(axis=(0, 2))
        if not ok.all():
            raise ValueError(self._nonfinite_message(np.flatnonzero(~ok)))
        return F, dF

    def _nonfinite_message(self, which: Sequence[int]) -> str:
        names = ", ".join(self._L.names[j] for j in which)
        return (
            f"PUEnrichment: the function(s) {names} (or their gradients) are NaN/inf at a "
            "quadrature point of an enriched cell. Give the point where they are singular, "
            "PUEnrichment(..., singular_point=[x0, y0]): its cells then get the almost-polar "
            "rule, whose points avoid the point."
        )

    def _check_functions(self) -> None:
        r"""Finite values on the rules, and :math:`L_j \ne I_h L_j` on the patch (collective)."""
        comm = self.V.mesh.comm
        bad_nodes = comm.allgather(self._node_bad)
        bad_nodes = sorted({n for b in bad_nodes for n in b})
        if bad_nodes:
            raise ValueError(
                f"PUEnrichment: the function(s) {', '.join(bad_nodes)} are NaN/inf at an "
                "enriched FE node; the shifted enrichment N_I (L - L(x_I)) needs finite nodal "
                "values (use a finite branch there, e.g. r**a with a > 0)."
            )
        nonfinite = np.zeros(self.nfun, dtype=bool)
        res = np.zeros(self.nfun)
        scale = np.zeros(self.nfun)
        xdofs = dof_coordinates(self.V)
        for batch in self._rules(self.cells):
            cells, X = batch[0], batch[1]
            F, dF = self._at(cells, X)
            nonfinite |= ~(np.isfinite(F).all(axis=(0, 1)) & np.isfinite(dF).all(axis=(0, 1, 3)))
            Fn, _ = self._L(xdofs[self.V.dofmap.list[cells]].reshape(-1, 3))
            Fn = Fn.reshape(len(cells), -1, self.nfun)
            N = np.broadcast_to(tabulate_basis(self.V, cells, X)[0], F.shape[:2] + Fn.shape[1:2])
            with np.errstate(invalid="ignore"):
                IhF = np.einsum("cqk,ckl->cql", N, Fn)
                res = np.maximum(res, np.nan_to_num(np.abs(F - IhF), nan=np.inf).max(axis=(0, 1)))
                scale = np.maximum(scale, np.nan_to_num(np.abs(F), nan=0.0).max(axis=(0, 1)))
        red = np.concatenate([nonfinite.astype(np.float64), res, scale])
        comm.Allreduce(MPI.IN_PLACE, red, op=MPI.MAX)
        nonfinite, res, scale = red[: self.nfun] > 0, red[self.nfun : -self.nfun], red[-self.nfun :]
        if nonfinite.any():
            raise ValueError(self._nonfinite_message(np.flatnonzero(nonfinite)))
        dep = np.flatnonzero(res <= DEPENDENCE_RTOL * scale)
        if len(dep):
            names = ", ".join(self._L.names[j] for j in dep)
            raise ValueError(
                f"PUEnrichment: the FE space already reproduces the function(s) {names} on the "
                "enriched patch (L - I_h L = 0 there). Where the zone covers the mesh, "
                "sum_I N_I (L - L(x_I)) = L - I_h L = 0: the dofs are linearly dependent (a "
                "singular system); in a partial zone they only add products N_I N_K of FE "
                "functions (a p-enrichment: use a higher-degree space for that). Drop them, or "
                "enrich with a function the FE space does not contain."
            )

    def _at(self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating]):
        """L, grad L (unchecked) at the reference points X of ``cells``."""
        gdim = self.V.mesh.geometry.dim
        x = cell_geometry(self.V.mesh, cells, X)[0]
        nc, nq = x.shape[:2]
        F, dF = self._L(x.reshape(-1, gdim))
        return F.reshape(nc, nq, -1), dF.reshape(nc, nq, -1, gdim)

    # -- quadrature -------------------------------------------------------------------------------
    def quadrature_rule(self) -> QuadratureRule:
        """Gauss rule of degree ``degree`` (default 6) on the enriched cells."""
        return subcell_rule(self.V.mesh.topology.cell_name(), self.degree, 1)

    def _rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """This enrichment's rules on ``cells``: the per-cell rules, then the default one."""
        out = self.cell_rules(cells)
        taken = np.zeros(len(cells), dtype=bool)
        for r in out:
            taken |= np.isin(cells, r[0])
        q = self.quadrature_rule()
        rest = np.asarray(cells[~taken], dtype=np.int32)
        if len(rest):
            out.append((rest, q.points, q.weights))
        return out

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """Almost-polar rule in the cells of the singular point, split Gauss near it."""
        if self.singular_point is None or len(cells) == 0:
            return []
        from ..quadrature.cut import cell_polygons, polygon_diameters, segments_touch_polygons
        from ..quadrature.tip import point_rule

        msh = self.V.mesh
        cells = np.asarray(cells, dtype=np.int32)
        p = self.singular_point[:2]
        P = cell_polygons(msh, cells)
        diam = polygon_diameters(P)
        at = segments_touch_polygons(P, p, p, 1e-6 * diam)
        out = []
        if at.any():
            r = point_rule(msh, cells[at], p, self.n_radial, self.n_angular)
            out.append((r.cells, r.X, r.w))
        xc = cell_node_coordinates(msh, cells)[..., :2].mean(axis=1)
        close = ~at & (np.linalg.norm(xc - p, axis=1) < self.near * diam)
        if close.any():
            q = subcell_rule(msh.topology.cell_name(), self.degree, 2)
            nq, nc = len(q.weights), int(close.sum())
            out.append((cells[close], np.broadcast_to(q.points, (nc, nq, q.points.shape[1])),
                        np.broadcast_to(q.weights, (nc, nq))))
        return out
