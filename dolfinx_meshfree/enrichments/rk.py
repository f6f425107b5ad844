"""The RK particle enrichment of an FE space (seed eqs. 44, 73, 75, 77; nodal rules 89–91)."""

from __future__ import annotations

from collections.abc import Sequence

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

from dolfinx import fem

from ..quadrature.projection import check_projection, spaced_projected_rules, splits_cells
from ..quadrature.rules import QuadratureRule, enriched_rule
from ..quadrature.smoothing import SMOOTHINGS, scni_rules
from ..rk.particles import Particles
from ..rk.shape_functions import RKShapeFunctions
from .base import Enrichment, EnrichmentTable
from .hierarchical import fe_node_mask, hierarchical_values, reproduction_coefficients
from .rk_dofs import candidate_tables, cell_candidates, number_dofs, singular_flags, used_particles
from .rk_ramp import apply_ramp, regular_cells, zero_on_facets
from .rk_rules import crack_geometry, cut_cell_rules, cut_cells, nodal_rules

__all__ = ["RKEnrichment"]


INTEGRATIONS = ("auto", "gauss", "projected", "nodal", "scni")


class RKEnrichment(Enrichment):
    r"""Reproducing-kernel particles as hierarchical enrichment of an FE space.

    The FE interpolant of every RK function is removed (seed eq. 77, Wagner & Liu),

    .. math::
        \bar\Phi_I(x) = \Phi_I(x) - \sum_J N_J(x)\,\Phi_I(x_J),

    so :math:`\bar\Phi_I(x_J) = 0` at every FE node and ``fem.dirichletbc`` on FE dofs holds
    unchanged (:mod:`~dolfinx_meshfree.enrichments.hierarchical`). Where the particles cover
    only part of the mesh, the enrichment is blended to zero with the conforming FE ramp
    :math:`R = \sum_{v} r_v N^{P1}_v` (seed eq. 75, :mod:`~dolfinx_meshfree.enrichments.rk_ramp`),
    where :math:`r_v = 1` at the vertices all of whose cells have a regular RK moment matrix.
    The enriched space then reproduces the polynomials of the RK order where :math:`R = 1`
    (seed eq. 44).

    Args:
        particles: Particles from :func:`dolfinx_meshfree.sprinkle`.
        order: Order n of the RK basis (0 Shepard ... 3); the enriched space reproduces all
            polynomials of degree n where the particles cover the mesh (seed eq. 44).
        kernel: Window function, ``"cubic_spline"``, ``"quintic_spline"`` or ``"gaussian"``.
        support: Support radius in local particle spacings, :math:`a_I = \\text{support}\\,h_I`.
        shape: ``"circular"`` (spherical) or ``"tensor"`` (box) supports.
        cond_max: Largest admitted condition number of the scaled moment matrix.
        fe_nodes: Blocked local FE dofs (owned and ghost) whose interpolant is removed,
            :math:`\bar\Phi_I = \Phi_I - \sum_{J\in B} N_J\Phi_I(x_J)` (seed eq. 77 with B
            these nodes). None: all FE nodes (hierarchical enrichment). A boundary layer B with
            the other FE dofs fixed to zero gives a meshfree interior with an FE necklace
            (eq. 76, :class:`dolfinx_meshfree.MeshfreeSpace`).
        integration: ``"auto"`` (default: ``"projected"`` on straight simplices without
            ``cracks``, when the :class:`~dolfinx_meshfree.EnrichedSpace` has neither its own
            ``quadrature`` nor ``vci``; else ``"gauss"``), ``"gauss"`` (sub-cell Gauss rule on
            the cells),
            ``"projected"`` (projected gradients, :mod:`dolfinx_meshfree.quadrature.projection`:
            the gradients of all functions on a cell projected onto linear ones (quadratic for
            order 3) by the divergence theorem; 3 points per triangle and 2 per interior facet,
            values only, the consistency of order ``max(2, order)``; straight simplices) or
            ``"nodal"``
            (direct nodal integration, seed section 3.3.6: the particles are the quadrature
            points with their volumes as weights; cheap but rank deficient — it has spurious
            zero-energy modes, kept to show that instability) or ``"scni"`` (stabilized
            conforming nodal integration, seed eqs. 89–91: smoothed gradients on smoothing
            domains, :mod:`dolfinx_meshfree.quadrature.smoothing`; passes the linear patch test).
        smoothing: SCNI smoothing domains: ``"cell"`` (each cell, any cell type) or
            ``"voronoi"`` (the particles' Voronoi cells cut by the cells; 2D triangles).
        singular_facets: Local facet indices of the Dirichlet boundary for the boundary
            singular kernel method (seed section 3.3.4, eq. 73): the particles on these facets
            (local and halo, flagged consistently across ranks) get the singular window
            :math:`\phi_I (a_I/|x - x_I|)^p`, so every RK function is interpolating there,
            :math:`\Psi_J(x_I) = \delta_{IJ}` (:meth:`singular_dofs`). None: off.
        singular_power: The exponent :math:`p` of eq. 73; must be > 1 here (the gradients at
            the particles, which the tabulation evaluates, exist only then). Default 2.
        ramp_facets: Local facet indices where the RK functions are ramped to zero (seed
            eq. 75, ramp coupling with an FE layer): the functions become
            :math:`R\,\bar\Phi_I` with the P1 ramp :math:`R = 1 - \sum_{v\in\Gamma} N_v`
            (0 on these facets, 1 from the second cell layer on). None: off.
        cracks: Optional :class:`~dolfinx_meshfree.Crack` list (2D, circular supports): the RK
            functions are made discontinuous across them by the diffraction method (windows
            bent around the tips, :mod:`~dolfinx_meshfree.rk.diffraction`; seed section 3.4),
            for the tip-following clouds of :class:`~dolfinx_meshfree.CrackGrowth`. They keep
            the reproduction of ``order`` on each side. The cut cells of the cloud (except the
            tip cells, left to :class:`~dolfinx_meshfree.CrackTip`'s almost-polar rule) are
            integrated on the crack's sub-triangulation with degree ``cut_degree``.
        diffraction_power: The exponent :math:`\lambda \ge 1` of the diffraction method.
        cut_degree: Gauss degree per sub-triangle of the cut cells (with ``cracks``).
    """

    uses_fe_basis = True
    values_only = True

    def __init__(
        self,
        particles: Particles,
        order: int = 2,
        kernel: str = "cubic_spline",
        support: float = 2.5,
        shape: str = "circular",
        cond_max: float = 1e12,
        fe_nodes: npt.NDArray[np.int32] | None = None,
        integration: str = "auto",
        smoothing: str = "cell",
        singular_facets: npt.NDArray[np.int32] | None = None,
        singular_power: float = 2.0,
        ramp_facets: npt.NDArray[np.int32] | None = None,
        cracks: Sequence | None = None,
        diffraction_power: float = 2.0,
        cut_degree: int = 8,
    ):
        if support <= 0:
            raise ValueError(f"support must be positive (in particle spacings), got {support}")
        self.particles = particles
        self.order = int(order)
        self.kernel = kernel
        self.support = float(support)
        self.shape = shape
        self.cond_max = cond_max
        self.fe_nodes = None if fe_nodes is None else np.asarray(fe_nodes, dtype=np.int32)
        if integration not in INTEGRATIONS:
            raise ValueError(f"integration must be one of {INTEGRATIONS}, got {integration!r}")
        if smoothing not in SMOOTHINGS:
            raise ValueError(f"smoothing must be one of {SMOOTHINGS}, got {smoothing!r}")
        self.integration = integration
        self.smoothing = smoothing
        self.cracks = None if cracks is None else list(cracks)
        if self.cracks is not None and integration not in ("gauss", "auto"):
            raise ValueError("cracks (diffraction) need integration='gauss' (cut-cell rules)")
        self.diffraction_power, self.cut_degree = float(diffraction_power), int(cut_degree)
        # with cracks: the cut-cell rule outranks the Heaviside (1) and tip (2) cut rules
        self.rule_priority = 3 if integration in ("nodal", "scni") else (
            2.5 if self.cracks else 0)
        self.singular_facets = (
            None if singular_facets is None else np.asarray(singular_facets, dtype=np.int32)
        )
        if not (np.isfinite(singular_power) and singular_power > 1.0):
            raise ValueError(
                f"singular_power must be > 1 (eq. 73: the RK gradients at the singular "
                f"particles exist only for p > 1; default 2), got {singular_power!r}"
            )
        self.singular_power = float(singular_power)
        self.ramp_facets = None if ramp_facets is None else np.asarray(ramp_facets, np.int32)
        self._singular: npt.NDArray[np.bool_] | None = None
        self.num_singular = 0  # singular particles (global), set by setup
        self.V: fem.FunctionSpace | None = None

    # -- set-up -----------------------------------------------------------------------------
    def setup(self, V: fem.FunctionSpace) -> None:
        """Bind to ``V``: halo particles, active cells, ramp, dof numbering."""
        msh = V.mesh
        if msh is not self.particles.mesh and msh.topology is not self.particles.mesh.topology:
            raise ValueError("The particles were sprinkled on a different mesh than V's.")
        self.V = V
        comm = msh.comm
        gdim = msh.geometry.dim
        radii = self.support * np.asarray(self.particles.spacing, dtype=np.float64)
        halo = self.particles.halo(radii)
        self._x = np.asarray(halo.x, dtype=np.float64)[:, :gdim]
        n_own = int(halo.num_owned)
        self._singular, self.num_singular = singular_flags(
            msh, halo, n_own, self._x, self.support, self.singular_facets
        )
        diff = crack_geometry(msh, self.cracks, self.diffraction_power)
        self._rk = RKShapeFunctions(
            self._x if len(self._x) else np.zeros((0, gdim)),
            np.asarray(halo.radii, dtype=np.float64),
            self.order, kernel=self.kernel, shape=self.shape, cond_max=self.cond_max,
            singular=self._singular, singular_power=self.singular_power, **diff,
        ) if len(self._x) else None
        if self.integration == "projected":
            check_projection(msh)
        owned, centres, cand = cell_candidates(msh, self._rk, self._x, self.shape)
        ncells = len(owned)

        dof_x = V.tabulate_dof_coordinates()[:, :gdim]
        covers = bool(getattr(self.particles, "covers_mesh", False))
        V1 = fem.functionspace(msh, ("Lagrange", 1))
        d1 = V1.dofmap.list[:ncells]
        # The ramp and the active cells come from the cells whose moment matrix is regular.
        r, active = regular_cells(
            self._rk, msh, V, V1, d1, cand, centres, dof_x, covers, self.quadrature_rule,
            self.order, self.support, self.integration == "projected",
        )
        if self.ramp_facets is not None:  # eq. 75: the ramp vanishes on the given facets
            r = zero_on_facets(msh, V1, r, self.ramp_facets)
        full = np.zeros(ncells, dtype=bool)
        full[active] = r[d1][active].min(axis=1) > 0.0
        used = used_particles(self._rk, self._x, V1, d1, r, cand, active, full)
        self._V1, self._r, self._full = V1, r, full
        self.cells = owned[active]
        act_cand = cand[active]
        self.index_map, old_to_new, self._local_to_halo, n_new = number_dofs(
            comm, halo, n_own, used, act_cand, self.order, self.support, gdim
        )
        self._cut = cut_cells(msh, self.cracks, self.cells)

        self._cell_row = -np.ones(ncells, dtype=np.int64)
        self._cell_row[self.cells] = np.arange(len(self.cells))
        self._cand_halo, self._cand_dofs = candidate_tables(act_cand, old_to_new)
        # collective: is any cell of the enrichment split into sub-triangles (cell_rules)?
        self._projected_sub = self.integration == "projected" and bool(comm.allreduce(
            splits_cells(msh, self.cells, self.length_scale(self.cells)), op=MPI.LOR))
        self._dof_x = dof_x
        self._node_mask = fe_node_mask(V, self.fe_nodes)
        # diagnostics
        self.num_blend_cells = int(comm.allreduce(int(active.sum() - self._full.sum())))
        self.num_active_cells = int(comm.allreduce(int(active.sum())))
        self.num_dropped = int(comm.allreduce(int(n_own - n_new)))

    def singular_dofs(self) -> npt.NDArray[np.int32]:
        """Local enrichment dofs (owned then ghost) of the singular particles (eq. 73).

        At these particles every RK function is interpolating, so ``d_I = g(x_I)`` imposes
        Dirichlet data; their coordinates are ``dof_coordinates()[singular_dofs()]``. Empty
        without ``singular_facets``. Consistent across ranks (owned and ghost copies agree).
        """
        if self._singular is None:
            return np.zeros(0, dtype=np.int32)
        return np.flatnonzero(self._singular[self._local_to_halo]).astype(np.int32)

    # -- evaluation -------------------------------------------------------------------------
    def quadrature_rule(self) -> QuadratureRule:
        """Sub-cell Gauss rule for enriched cells (see :func:`quadrature.enriched_rule`)."""
        assert self.V is not None
        return enriched_rule(self.V.mesh.topology.cell_name(), self.order)

    def tabulate(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating], fe: tuple | None = None,
        derivatives: int = 1,
    ) -> EnrichmentTable:
        r"""Values and gradients of :math:`R\,\bar\Phi_I` (seed eqs. 75, 77) on active cells.

        Args:
            cells: Owned cells, all active (subset of ``self.cells``).
            X: Reference points, (nq, tdim) shared or (nc, nq, tdim) per cell.
            fe: ``(V, N, dN)``: the FE basis at these points, if already tabulated.
            derivatives: 1 (values and gradients) or 0 (values only, ``dpsi`` None).
        """
        assert self.V is not None and self._rk is not None
        rows = self._cell_row[cells]
        if np.any(rows < 0):
            raise ValueError("tabulate() called on cells where the RK enrichment is not active.")
        dofs = self._cand_dofs[rows]
        cand = self._cand_halo[rows].astype(np.int64)
        psi, dpsi, stack = hierarchical_values(
            self._rk, self.V, cells, X, cand, self._dof_x, self._node_mask,
            fe[1:] if fe is not None and fe[0] is self.V else None, derivatives,
        )
        apply_ramp(self._V1, self._r, self._full, cells, X, psi, dpsi)  # in place: views
        return EnrichmentTable(dofs, psi, dpsi, stack)

    def dof_coordinates(self) -> npt.NDArray[np.float64]:
        """Particle coordinates of the local functions (owned then ghost)."""
        return self._x[self._local_to_halo]

    def length_scale(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.float64]:
        """Smallest particle spacing among the functions on each cell (inf if none)."""
        rows = self._cell_row[cells]
        out = np.full(len(cells), np.inf)
        ok = rows >= 0
        c = self._cand_halo[rows[ok]]
        h = np.where(c >= 0, self._rk.radii[np.maximum(c, 0)] / self.support, np.inf)
        out[ok] = h.min(axis=1)
        return out

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """Direct nodal integration: the owned particles of each cell are its points.

        With ``integration="scni"``: 4-tuples ``(cells, X, w, (Xe, Wn))`` of smoothing
        domains (:mod:`dolfinx_meshfree.quadrature.smoothing`, seed eq. 91).
        """
        if self.integration == "projected":  # the cells this enrichment is active on
            cells = np.asarray(cells, dtype=np.int32)
            cells = cells[np.isin(cells, self.cells)]
            key = ("projected", hash(cells.tobytes()))
            cache = self.__dict__.setdefault("_rule_cache", {})
            if key not in cache:
                cache.clear()
                cache[key] = spaced_projected_rules(
                    self.V.mesh, cells, self.length_scale(cells), self.order, self._projected_sub,
                    self.V.element.basix_element.embedded_superdegree)
            return cache[key]
        if self.integration == "scni":  # the geometry of the domains: built once per cell set
            key = hash(np.asarray(cells, dtype=np.int32).tobytes())
            cache = self.__dict__.setdefault("_scni_cache", {})
            if key not in cache:
                cache.clear()
                cache[key] = scni_rules(self.V.mesh, cells, self.smoothing, self._x)
            return cache[key]
        if self.cracks:
            return cut_cell_rules(self.V.mesh, self.cracks, self._cut, cells, self.cut_degree)
        if self.integration != "nodal":
            return []
        return nodal_rules(self.V.mesh, self.particles, cells)

    def cell_dofs(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int32]:
        """Local indices (nc, k) of the functions non-zero on active ``cells``, -1 padded."""
        rows = self._cell_row[cells]
        if np.any(rows < 0):
            raise ValueError("cell_dofs() called on cells where the RK enrichment is not active.")
        return self._cand_dofs[rows]

    def polynomial_coefficients(
        self, exponents: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.float64] | None:
        r"""Coefficients :math:`d_I = q((x_I - x_0)/L)` of the monomials ``exponents``.

        By reproduction (seed eq. 38) :math:`\sum_I q(x_I)\bar\Phi_I = q - I_h q`, which is zero
        when the FE space contains q; these are the null vectors of the enriched system.
        """
        if self.fe_nodes is not None:  # no polynomial null space without the full interpolant
            return None
        exponents = np.asarray(exponents)
        exponents = exponents[exponents.sum(axis=1) <= self.order]
        if len(exponents) == 0:
            return None
        return reproduction_coefficients(
            self.V.mesh.comm, self._x[self._local_to_halo], exponents
        )
