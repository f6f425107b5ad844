"""The enriched space: a dolfinx FE space plus enrichment functions, with one dof layout."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from dolfinx import fem, mesh

from ..enrichments.base import Enrichment, EnrichmentTable, fe_polynomial_exponents
from ..enrichments.level_set import multi_cut_rules, tip_cut_rules
from ..enrichments.void import void_enrichment_dofs
from ..enrichments.xfem import multi_crack_rules
from ..quadrature.projection import projection_available
from ..quadrature.rules import QuadratureRule, resolved_batches
from .layout import SystemLayout, combine_index_maps
from .nullspace import NullSpace, select_pivots

__all__ = ["EnrichedSpace"]


class EnrichedSpace:
    r"""FE space ``V`` enriched by local functions, :math:`u^h = \sum N_J a_J + \sum\psi_I d_I`.

    Args:
        V: The user's dolfinx Lagrange space (scalar or blocked vector; P1/P2, Q1/Q2).
        enrichments: Enrichments (e.g. :class:`RKEnrichment`); vector fields are enriched per
            component.
        quadrature: Rule on enriched cells; by default the finest default rule among the
            enrichments, with more sub-cells on cells much larger than the spacing of their
            particles (:func:`~dolfinx_meshfree.quadrature.rules.resolved_subdivisions`: a
            cloud graded toward a singularity). A rule given here is used as it is.
        remove_null_space: Fix one enrichment dof per closed-form null vector (see
            :mod:`dolfinx_meshfree.space.nullspace`).
        vci: Variationally consistent integration (Chen, Hillman & Rüter 2013) of the RK
            order n (at most 2): the gradients of the enrichment *test* functions are
            corrected, :math:`\hat\nabla\psi_I = \nabla\psi_I + \psi_I\sum_k \xi_{Ik} q_k`
            (q: 1, and the shifted linears for n = 2), with :math:`\xi_I` such that the
            quadrature meets the integration constraints of n-th order exactness
            (:meth:`EnrichedAssembler._vci_xi`, the boundary part with the weak form's own
            facet rule): the patch test of order n then passes with any Gauss rule. The
            matrix becomes non-symmetric (Petrov–Galerkin). Gauss rules only.

    Attributes:
        layout: Monolithic numbering ``[FE owned, E owned | ghosts]`` per rank.
        cells: Owned cells where any enrichment is active.
        null_space: The removed null space (None if none).
    """

    def __init__(
        self,
        V: fem.FunctionSpace,
        enrichments: Sequence[Enrichment],
        quadrature: QuadratureRule | None = None,
        remove_null_space: bool = True,
        vci: bool = False,
    ):
        if len(enrichments) == 0:
            raise ValueError("EnrichedSpace needs at least one enrichment.")
        if V.element.basix_element.discontinuous:
            raise NotImplementedError("Only continuous Lagrange spaces can be enriched.")
        self.V = V
        self.mesh = V.mesh
        _make_facets(V.mesh)
        self.enrichments = []
        for e in enrichments:  # e.g. one crack-tip enrichment per tip
            self.enrichments += _expanded(e, V)
        self.bs = V.dofmap.index_map_bs
        for e in self.enrichments:  # "auto" integration: projected gradients where they apply
            if getattr(e, "integration", None) == "auto":
                e.integration = "projected" if (
                    quadrature is None and not vci and e.cracks is None
                    and projection_available(V.mesh)) else "gauss"
            e.setup(V)
        comm = self.mesh.comm
        self.im_enr, self._enr_maps = combine_index_maps(
            comm, [e.index_map for e in self.enrichments]
        )
        self.layout = SystemLayout.create(V.dofmap.index_map, self.im_enr, self.bs)
        tdim = self.mesh.topology.dim
        ncells = self.mesh.topology.index_map(tdim).size_local
        mask = np.zeros(ncells, dtype=bool)
        for e in self.enrichments:
            mask[e.cells] = True
        self.cells = np.flatnonzero(mask).astype(np.int32)
        self._resolve = quadrature is None
        # cells whose FE-FE block the plugin integrates (cut by an interface or a void), and
        # cells outside the material (dropped from every integral)
        self.replaced_cells = _union(self.enrichments, ncells, "replaced_cells")
        self.void_cells = _union(self.enrichments, ncells, "void_cells")
        # exterior facets a void may clip (the user's ds integrals then skip the void part)
        self.cuts_facets = any(e.cuts_facets for e in self.enrichments)
        if quadrature is None:
            rules = [e.quadrature_rule() for e in self.enrichments]
            quadrature = max(rules, key=lambda r: len(r.weights))
        self.quadrature = quadrature
        self.null_space = self._null_space() if remove_null_space else None
        self.void_dofs = void_enrichment_dofs(self)  # fixed to zero, as the pivots
        self.vci = bool(vci)
        if self.vci and not all(e.fe_nodes is not None for e in self.enrichments):
            raise ValueError(
                "vci=True is for meshfree regions (MeshfreeSpace: the RK functions carry the "
                "field). Hierarchical enrichments Φ - I_hΦ of a full FE space have nearly zero "
                "integrals, and the correction ξ_I = (B_I - G_I) / ∫ψ_I blows up (measured: "
                "H1 rate -0.46); use the default quadrature there."
            )
        if self.vci and any(e.integration != "gauss" for e in self.enrichments):
            raise ValueError(
                "vci=True corrects Gauss quadrature; SCNI already meets the integration "
                "constraint and direct nodal integration is unstable with or without it: use "
                "integration='gauss' with vci=True."
            )

    def fe_constraints(self) -> list[fem.DirichletBC]:
        """FE dofs the space fixes: the nodes only void cells carry (collective).

        A node all of whose cells lie in a :class:`~dolfinx_meshfree.Void` has an empty row;
        it is fixed to zero by an identity row (a homogeneous ``fem.dirichletbc``). None
        without a void (see :class:`MeshfreeSpace` for the meshfree interior).
        """
        voids = [e for e in self.enrichments if hasattr(e, "material_nodes")]
        if not voids:
            return []
        if getattr(self, "_void_bc", None) is None:
            im = self.V.dofmap.index_map
            free = np.ones(im.size_local + im.num_ghosts, dtype=bool)
            for e in voids:
                mat = np.zeros_like(free)
                mat[e.material_nodes()] = True
                free &= mat
            dofs = np.flatnonzero(~free).astype(np.int32)
            zero = np.zeros(self.bs) if self.bs > 1 else np.float64(0.0)
            self._void_bc = fem.dirichletbc(zero, dofs, self.V)
        return [self._void_bc]

    @property
    def num_enrichment_dofs(self) -> int:
        """Global number of (unrolled) enrichment dofs."""
        return self.im_enr.size_global * self.bs

    def tabulate(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating], fe: tuple | None = None,
        derivatives: int = 1,
    ) -> EnrichmentTable:
        """Tabulate all enrichment functions on ``cells`` at reference points ``X``.

        ``fe``: ``(V, N, dN)``, the FE basis already tabulated there (passed on to the
        enrichments with ``uses_fe_basis``). ``derivatives=0``: values only (a table with
        ``dpsi`` None and ``stack`` (nc, nq, 1, k)); enrichments without ``values_only``
        tabulate gradients, which are dropped.

        Returns:
            Table with ``dofs`` in the combined enrichment local numbering (scalar functions).
        """
        if isinstance(derivatives, bool) or derivatives not in (0, 1):
            raise ValueError(f"derivatives must be 0 (values) or 1 (and gradients), got "
                             f"{derivatives!r}")
        cells = np.asarray(cells, dtype=np.int32)
        nc = len(cells)
        nq, gdim = X.shape[-2], self.mesh.geometry.dim
        nrow = 1 + gdim if derivatives else 1
        tables = []
        for e, lmap in zip(self.enrichments, self._enr_maps):
            act = np.isin(cells, e.cells)
            if not act.any():
                continue
            Xa = X if X.ndim == 2 else X[act]
            kw = {"derivatives": 0} if derivatives == 0 and e.values_only else {}
            if fe is not None and e.uses_fe_basis and (kw or fe[2] is not None):
                # the caller's FE basis at the points
                t = e.tabulate(cells[act], Xa, fe=fe if act.all() else (fe[0], *(
                    None if b is None else b[act] for b in fe[1:])), **kw)
            else:
                t = e.tabulate(cells[act], Xa, **kw)
            dofs = np.where(t.dofs >= 0, lmap[np.maximum(t.dofs, 0)], -1).astype(np.int32)
            if act.all():  # no padding: the enrichment's own arrays
                tables.append(EnrichmentTable(dofs, t.psi, t.dpsi, t.stack) if derivatives
                              else EnrichmentTable.from_stack(dofs, t.stacked()[:, :, :1]))
                continue
            full = -np.ones((nc, dofs.shape[1]), dtype=np.int32)
            stack = np.zeros((nc, nq, nrow, dofs.shape[1]))
            full[act] = dofs
            stack[act] = t.stacked()[:, :, :nrow]
            tables.append(EnrichmentTable.from_stack(full, stack))
        if len(tables) == 1:
            return tables[0]
        if not tables:
            return EnrichmentTable.from_stack(
                -np.ones((nc, 0), np.int32), np.zeros((nc, nq, nrow, 0)))
        return EnrichmentTable.from_stack(
            np.concatenate([t.dofs for t in tables], axis=1),
            np.concatenate([t.stacked() for t in tables], axis=3),
        )

    def quadrature_batches(
        self, cells: npt.NDArray[np.int32], smoothing: bool = False
    ) -> list[tuple]:
        """Quadrature on enriched ``cells``, as batches ``(cells, X, w)``.

        ``X`` is (nq, tdim) with ``w`` (nq,) for the shared enriched rule, or (nc, nq, tdim) with
        ``w`` (nc, nq) for per-cell rules supplied by enrichments (e.g. cells cut by a crack);
        weights are on the reference cell (multiply by |det J|).

        With ``smoothing=True`` (the assembler) the SCNI rules of enrichments come as 4-tuples
        ``(cells, X, w, (Xe, Wn))`` (:mod:`dolfinx_meshfree.quadrature.smoothing`); otherwise (error
        norms, J-integrals) those cells take the default Gauss rule, since smoothed gradients
        are an assembly device, not a quadrature of the true integrand.
        """
        cells = np.asarray(cells, dtype=np.int32)
        batches, taken = _ranked_rules(self.enrichments, cells, smoothing)
        rest = cells[~taken]
        if len(rest):
            batches[0:0] = self._default_batches(rest)
        return batches

    def _default_batches(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """The shared rule on ``cells``, finer where the particles are much finer than a cell.

        Only with the default rule (see ``quadrature`` in the class docstring).
        """
        h = np.full(len(cells), np.inf)
        for e in self.enrichments if self._resolve else ():
            s = e.length_scale(cells)
            if s is not None:
                h = np.minimum(h, s)
        return resolved_batches(self.mesh, cells, self.quadrature, h)

    def owned_dof_groups(self) -> npt.NDArray[np.int64]:
        """Group id (rank-local) of every owned unrolled enrichment row (for block scaling).

        Enrichments with the same ``group_namespace`` (e.g. ``"fe_node"``) share group ids;
        the others get their own range.
        """
        n_own = self.im_enr.size_local
        gid = np.zeros(n_own, dtype=np.int64)
        start: dict[str, int] = {}
        nxt = 0
        for e, lmap in zip(self.enrichments, self._enr_maps):
            g = e.dof_groups()
            ns = e.group_namespace
            if ns is None:
                off, nxt = nxt, nxt + int(g.max(initial=-1)) + 1
            elif ns in start:
                off = start[ns]
            else:
                off = start[ns] = nxt
                nxt += self._namespace_size(ns)
            own = lmap < n_own
            gid[lmap[own]] = off + g[own]
        return np.repeat(gid, self.bs)

    def _namespace_size(self, ns: str) -> int:
        """Number of group ids a namespace can use on this rank."""
        if ns == "fe_node":
            im = self.V.dofmap.index_map
            return im.size_local + im.num_ghosts
        raise ValueError(f"unknown group namespace {ns!r}")

    def cell_dofs(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int32]:
        """Enrichment functions (combined local numbering) non-zero on ``cells``, -1 padded."""
        cells = np.asarray(cells, dtype=np.int32)
        blocks = []
        for e, lmap in zip(self.enrichments, self._enr_maps):
            act = np.isin(cells, e.cells)
            if not act.any():
                continue
            d = e.cell_dofs(cells[act])
            out = -np.ones((len(cells), d.shape[1]), dtype=np.int32)
            out[act] = np.where(d >= 0, lmap[np.maximum(d, 0)], -1)
            blocks.append(out)
        if not blocks:
            return -np.ones((len(cells), 0), dtype=np.int32)
        return np.concatenate(blocks, axis=1)

    def _null_space(self) -> NullSpace | None:
        """Closed-form null vectors and pivot dofs (see :mod:`dolfinx_meshfree.space.nullspace`)."""
        comm = self.mesh.comm
        bs = self.bs
        n_local = self.im_enr.size_local + self.im_enr.num_ghosts
        cols = []
        for e, lmap in zip(self.enrichments, self._enr_maps):
            order = e.order
            if order is None:
                continue
            alpha = fe_polynomial_exponents(self.V, order)
            Z = e.polynomial_coefficients(alpha)
            if Z is None:
                continue
            for j in range(Z.shape[1]):
                z = np.zeros(n_local)
                z[lmap] = Z[:, j]
                cols.append(z)
        if not cols:
            return None
        Zs = np.stack(cols, axis=1)
        # unroll with the block size: one null vector per monomial and component
        m = Zs.shape[1]
        Zu = np.zeros((n_local * bs, m * bs))
        for c in range(bs):
            Zu[c::bs, c * m : (c + 1) * m] = Zs
        n_own = self.im_enr.size_local * bs
        off = self.im_enr.local_range[0] * bs
        # tie-breaking keys: coordinates of the function, enrichment index, component
        gdim = self.mesh.geometry.dim
        kx = np.full((n_local, gdim + 1), np.inf)
        for j, (e, lmap) in enumerate(zip(self.enrichments, self._enr_maps)):
            xe = e.dof_coordinates()
            if xe is not None:
                kx[lmap, :gdim] = xe
                kx[lmap, gdim] = j
        keys = np.concatenate([np.repeat(kx, bs, axis=0), np.tile(np.arange(bs), n_local)[:, None]],
                              axis=1)
        rows, keep = select_pivots(comm, Zu[:n_own], off, keys=keys[:n_own])
        Zu = Zu[:, np.sort(keep)]
        ghosts = np.asarray(self.im_enr.ghosts, dtype=np.int64)
        glob = np.concatenate(
            [off + np.arange(n_own), (ghosts[:, None] * bs + np.arange(bs)).ravel()]
        )
        local = np.flatnonzero(np.isin(glob, rows)).astype(np.int32)
        return NullSpace(Zu, rows, local)


def _union(enrichments: list, ncells: int, attr: str) -> npt.NDArray[np.int32]:
    """The owned cells any enrichment lists in its attribute ``attr`` (None: none)."""
    mask = np.zeros(ncells, dtype=bool)
    for e in enrichments:
        c = getattr(e, attr, None)
        if c is not None:
            mask[c] = True
    return np.flatnonzero(mask).astype(np.int32)


def _rows(rule: tuple, keep: npt.NDArray[np.bool_]) -> tuple:
    """The rows ``keep`` of a per-cell rule ``(cells, X (nc, nq, tdim), w (nc, nq))``."""
    cells, X, w = rule[:3]
    return (np.asarray(cells, dtype=np.int32)[keep], X[keep], w[keep])


def _expanded(e: Enrichment, V: fem.FunctionSpace) -> list[Enrichment]:
    """``e.expand(V)``; a clear error for an object that is not an enrichment."""
    if not callable(getattr(e, "expand", None)):
        name = type(e).__name__
        hint = {
            "Crack": "a Crack is the geometry; enrich with dmf.Heaviside(crack) and "
                     "dmf.CrackTip(crack)",
            "Particles": "particles are the cloud; enrich with dmf.RKEnrichment(particles)",
        }.get(name, "wrap it in one")
        raise TypeError(
            f"EnrichedSpace takes enrichments (dmf.RKEnrichment, dmf.Heaviside, dmf.CrackTip, "
            f"dmf.PUEnrichment, dmf.Void), got a {name}: {hint}.")
    return e.expand(V)


def _make_facets(msh: mesh.Mesh) -> None:
    """Make the facets and both cell-facet connectivities, on every rank (collective).

    Later steps need them on the ranks holding cells of their kind only (the projected rules
    of a rank's enriched cells, cached per cell set); made there, collectively, they hung the
    others (a cloud on one rank's cells with a bc that never made the facets:
    ``tests/mpi_local_cloud.py``). Once the facets exist, every later ``create_connectivity``
    between cells, facets and vertices is local.
    """
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    msh.topology.create_connectivity(tdim, tdim - 1)


def _ranked_rules(enrichments: list, cells: npt.NDArray[np.int32],
                  smoothing: bool) -> tuple[list[tuple], npt.NDArray[np.bool_]]:
    """The per-cell rules of the enrichments on ``cells``, and which cells they take.

    The most demanding rule wins (crack tip > cut cell > default). Where several
    discontinuities cut a cell, their joint rule goes before the rules of priority <= 2
    (cracks: :func:`~.enrichments.xfem.multi_crack_rules`) or <= 1 (level sets:
    :func:`~.enrichments.level_set.multi_cut_rules`).
    """
    taken = np.zeros(len(cells), dtype=bool)
    batches: list[tuple] = []
    ranked = sorted(enrichments, key=lambda e: -e.rule_priority)
    joint = [(2, multi_crack_rules(enrichments, cells) + tip_cut_rules(enrichments, cells)),
             (1, multi_cut_rules(enrichments, cells))]
    for e in ranked:
        for level, rules in [j for j in joint if j[1] and e.rule_priority <= j[0]]:
            for rule in rules:
                free = ~np.isin(rule[0], cells[taken])
                taken |= np.isin(cells, rule[0][free])
                batches.append(_rows(rule, free))
            joint = [j for j in joint if j[0] != level]
        for rule in e.cell_rules(cells[~taken]):
            if len(rule) > 3 and not smoothing:
                continue
            taken |= np.isin(cells, rule[0])
            batches.append((np.asarray(rule[0], dtype=np.int32), *rule[1:]))
    return batches, taken
