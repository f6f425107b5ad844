r"""Meshfree regions with an FE boundary layer for Dirichlet data (seed section 3.3.5).

The field is carried by RK particles; finite elements remain only in a layer of cells along the
Dirichlet boundary (the "necklace", seed eq. 76),

.. math::
    u^h(x) = \sum_{J \in B} N_J(x)\, a_J + \sum_I \bar\Phi_I(x)\, d_I,\qquad
    \bar\Phi_I = \Phi_I - \sum_{J\in B} N_J\,\Phi_I(x_J)\quad\text{(eq. 77)},

with B the FE nodes of the layer. :math:`\bar\Phi_I(x_J) = 0` at the layer nodes, so
``fem.dirichletbc`` on them imposes :math:`u^h(x_J) = g(x_J)`; the FE dofs outside B are fixed
to zero by the space. The combination still reproduces the polynomials of the RK order
everywhere (:math:`\sum_B N_J q(x_J) + q - \sum_B N_J q(x_J) = q`). Between the layer nodes the
RK part does not vanish on :math:`\Gamma_D`; the assembler's Nitsche term on the enrichment
(which contains the boundary flux, the "consistent weak form") keeps the optimal rates. With an
empty layer the space is pure RK with Nitsche conditions.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from ..arrays import unique
from ..enrichments.rk import RKEnrichment
from ..quadrature.rules import QuadratureRule
from ..rk.particles import Particles
from ..space.enriched_space import EnrichedSpace

__all__ = ["MeshfreeSpace", "boundary_layer"]


def _marked_vertices(V1: fem.FunctionSpace, dofs: npt.NDArray[np.int32]) -> npt.NDArray[np.bool_]:
    """Consistent (owned and ghost) vertex marks from local marks on any rank."""
    v = dolfinx.la.vector(V1.dofmap.index_map, 1)
    v.array[:] = 0.0
    v.array[dofs] = 1.0
    v.scatter_reverse(dolfinx.la.InsertMode.add)
    v.scatter_forward()
    return v.array > 0.0


def boundary_layer(
    msh: dolfinx.mesh.Mesh, facets: npt.NDArray[np.int32], layers: int = 1
) -> npt.NDArray[np.int32]:
    """Owned cells within ``layers`` vertex-neighbour layers of the given boundary facets.

    Args:
        msh: The mesh.
        facets: Local facet indices of the Dirichlet boundary (e.g. from
            ``dolfinx.mesh.locate_entities_boundary``).
        layers: Number of cell layers (>= 1); 0 gives no layer (a pure meshfree region).

    Returns:
        Sorted owned cell indices of the layer (collective; consistent across ranks).
    """
    tdim = msh.topology.dim
    ncells = msh.topology.index_map(tdim).size_local
    if layers <= 0:
        return np.zeros(0, dtype=np.int32)
    V1 = fem.functionspace(msh, ("Lagrange", 1))
    msh.topology.create_connectivity(tdim - 1, tdim)
    marked = _marked_vertices(
        V1, fem.locate_dofs_topological(V1, tdim - 1, np.asarray(facets, dtype=np.int32))
    )
    d1 = V1.dofmap.list[:ncells]
    cells = np.zeros(0, dtype=np.int32)
    for i in range(int(layers)):
        cells = np.flatnonzero(marked[d1].any(axis=1)).astype(np.int32)
        if i + 1 < layers:
            marked = _marked_vertices(V1, unique(d1[cells]).astype(np.int32))
    return cells


class MeshfreeSpace(EnrichedSpace):
    r"""RK particles everywhere, FE functions only on a boundary layer (seed eqs. 76–77).

    Args:
        particles: Particles covering the region (e.g. ``sprinkle(msh, h)``).
        V: The dolfinx Lagrange space whose layer functions and dofmap are used.
        fe_layer: Owned cells of the FE layer (:func:`boundary_layer`); None or empty: pure RK.
        order: RK order.
        kernel: RK window.
        support: Support in particle spacings.
        quadrature: Rule on the cells (default: the RK default).
        integration: ``"gauss"`` (default), ``"projected"`` (projected gradients, see
            :class:`RKEnrichment`: optimal and 2.6x faster than Gauss + VCI for jittered
            elasticity, but the gradients become piecewise polynomials on the cells, so the
            meshfree field is no longer independent of the mesh: on the aligned slivers of
            ``demo_mesh_alignment.py`` the contour ellipticity is 2.6e-2 against 3.8e-5 with
            Gauss), ``"auto"``, ``"nodal"`` (direct nodal integration, unstable: shown in the
            tests) or ``"scni"`` (stabilized conforming nodal integration, seed eq. 91).
        smoothing: SCNI smoothing domains, ``"cell"`` or ``"voronoi"`` (see
            :class:`RKEnrichment`).
        singular_facets: Local facet indices of the Dirichlet boundary for the boundary
            singular kernel method (seed section 3.3.4, eq. 73): the particles on them get
            singular windows, which makes the RK functions interpolating there (see
            :meth:`RKEnrichment.singular_dofs`); only for pure RK (no ``fe_layer``). The
            particles must lie on the facets (lattice with ``jitter=0`` or
            ``Particles.from_points``).
        singular_power: Exponent p > 1 of eq. 73 (default 2).
        ramp_facets: Ramp coupling instead of the hierarchical one (seed eq. 75): the RK
            functions are multiplied by a P1 ramp that vanishes on these (Dirichlet) facets, so
            they vanish on Γ_D and the plain weak form (``enrichment_dirichlet="none"``) is
            consistent; the price is the reproduction of quadratics in the ramp cells (linear
            fields stay exact). Needs an FE layer.
        vci: Linear variationally consistent integration of the Gauss rule (see
            :class:`~dolfinx_meshfree.EnrichedSpace`): linear patch test exact with any rule.

    The FE dofs outside the layer are fixed to zero by the space (``fe_constraints``), so Dirichlet
    data are given exactly as in dolfinx, with ``fem.dirichletbc`` on the layer's boundary dofs.
    """

    def __init__(
        self,
        particles: Particles,
        V: fem.FunctionSpace,
        fe_layer: npt.NDArray[np.int32] | None = None,
        order: int = 2,
        kernel: str = "cubic_spline",
        support: float = 2.5,
        quadrature: QuadratureRule | None = None,
        integration: str = "gauss",
        smoothing: str = "cell",
        singular_facets: npt.NDArray[np.int32] | None = None,
        singular_power: float = 2.0,
        ramp_facets: npt.NDArray[np.int32] | None = None,
        vci: bool = False,
    ):
        im = V.dofmap.index_map
        nloc = im.size_local + im.num_ghosts
        mark = dolfinx.la.vector(im, 1)
        mark.array[:] = 0.0
        cells = np.zeros(0, np.int32) if fe_layer is None else np.asarray(fe_layer, np.int32)
        mark.array[unique(V.dofmap.list[cells])] = 1.0
        mark.scatter_reverse(dolfinx.la.InsertMode.add)
        mark.scatter_forward()
        in_layer = mark.array[:nloc] > 0.0
        if singular_facets is not None and V.mesh.comm.allreduce(len(cells)) > 0:
            raise ValueError(
                "singular_facets (boundary singular kernel, eq. 73) needs a pure RK space: the "
                "FE layer already carries the Dirichlet data at its nodes. Pass fe_layer=None "
                "(or empty) with singular_facets, or drop singular_facets."
            )
        if ramp_facets is not None and V.mesh.comm.allreduce(len(cells)) == 0:
            raise ValueError(
                "ramp_facets (ramp coupling, eq. 75) needs an FE layer to carry the boundary "
                "values: give fe_layer=boundary_layer(msh, facets, layers>=1)."
            )
        self.layer_cells = cells
        self.layer_nodes = np.flatnonzero(in_layer).astype(np.int32)
        self._fixed = np.flatnonzero(~in_layer).astype(np.int32)
        rk = RKEnrichment(particles, order=order, kernel=kernel, support=support,
                          fe_nodes=self.layer_nodes, integration=integration,
                          smoothing=smoothing, singular_facets=singular_facets,
                          singular_power=singular_power, ramp_facets=ramp_facets)
        super().__init__(V, [rk], quadrature=quadrature, remove_null_space=False, vci=vci)
        bs = V.dofmap.index_map_bs
        zero = np.zeros(bs) if bs > 1 else 0.0
        self._constraint = fem.dirichletbc(zero, self._fixed, V)

    def fe_constraints(self) -> list[fem.DirichletBC]:
        """The FE dofs outside the layer, fixed to zero."""
        return [self._constraint]
