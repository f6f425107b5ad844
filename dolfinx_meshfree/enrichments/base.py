r"""The enrichment protocol: :class:`Enrichment`, its tabulation :class:`EnrichmentTable`.

An *enrichment* is a set of scalar functions :math:`\\psi_I` with local supports. The enriched
approximation of a (possibly vector) field with block size ``bs`` is

.. math::
    u^h(x) = \\sum_J N_J(x)\\, a_J + \\sum_I \\psi_I(x)\\, d_I,
    \\qquad a_J, d_I \\in \\mathbb{R}^{bs}.

Every enrichment tells the assembler on which owned cells it is active, which of its functions
are non-zero on each such cell, and tabulates values and gradients at points of those cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from ..quadrature.rules import QuadratureRule
from ..rk.shape_functions import monomial_exponents

__all__ = ["Enrichment", "EnrichmentTable", "fe_polynomial_exponents"]


@dataclass
class EnrichmentTable:
    """Enrichment functions tabulated on a batch of cells.

    Attributes:
        dofs: (nc, k) local enrichment indices (owned then ghost), -1 where padded.
        psi: (nc, nq, k) values.
        dpsi: (nc, nq, k, gdim) physical gradients; None in a values-only table.
        stack: None, or the array ``[psi; dpsi]`` (nc, nq, 1+gdim, k) of which ``psi`` and
            ``dpsi`` are views (see :meth:`stacked`); ``psi[:, :, None]`` (nc, nq, 1, k) in a
            values-only table.
    """

    dofs: npt.NDArray[np.int32]
    psi: npt.NDArray[np.float64]
    dpsi: npt.NDArray[np.float64] | None
    stack: npt.NDArray[np.float64] | None = None

    @classmethod
    def from_stack(
        cls, dofs: npt.NDArray[np.int32], stack: npt.NDArray[np.float64]
    ) -> EnrichmentTable:
        """The table whose ``psi`` and ``dpsi`` are views of ``stack`` (nc, nq, 1+gdim, k).

        A stack (nc, nq, 1, k) gives a values-only table (``dpsi`` None).
        """
        if stack.shape[2] == 1:
            return cls(dofs, stack[:, :, 0], None, stack)
        return cls(dofs, stack[:, :, 0], stack[:, :, 1:].swapaxes(2, 3), stack)

    def stacked(self) -> npt.NDArray[np.float64]:
        """Values and gradients as one array ``[ψ; ∇ψ]`` (nc, nq, 1+gdim, k).

        No copy when ``psi`` and ``dpsi`` are views of ``stack`` (``stack[:, :, 0]`` and
        ``stack[:, :, 1:].swapaxes(2, 3)``, as the RK enrichment tabulates them).
        """
        if self.stack is not None:
            return self.stack
        if self.dpsi is None:
            return self.psi[:, :, None]
        return np.concatenate([self.psi[:, :, None, :], np.swapaxes(self.dpsi, 2, 3)], axis=2)


class Enrichment:
    """Interface of an enrichment; see :class:`RKEnrichment` for the RK particles.

    After :meth:`setup` the enrichment exposes ``index_map`` (scalar functions, block size 1),
    ``cells`` (owned cells where it is active) and :meth:`tabulate`.

    The optional attributes below have class defaults; subclasses override them as class
    attributes, instance attributes or properties.

    Attributes:
        rule_priority: Rank of the per-cell rules of :meth:`cell_rules` where several
            enrichments supply rules for a cell: the highest wins (crack tip 2 > cut cell 1 >
            default 0; the nodal and SCNI rules of RK particles 3).
        group_namespace: Enrichments with the same namespace (e.g. ``"fe_node"``) share the ids
            of :meth:`dof_groups` for block scaling; None (default): a range of their own.
        fe_nodes: Blocked local FE dofs whose interpolant the enrichment removes (a meshfree
            region with an FE layer, seed eqs. 76–77); None (default): none or all of them.
            ``EnrichedSpace(vci=True)`` needs it set on every enrichment.
        integration: Quadrature of the enriched cells, ``"gauss"`` (default), ``"nodal"`` or
            ``"scni"``; ``EnrichedSpace(vci=True)`` needs ``"gauss"``.
        order: Polynomial order the enrichment reproduces; the enriched null space is sought
            among the FE monomials up to it (:meth:`polynomial_coefficients`). None (default):
            no null space.
        default_scaling: Scaling of the enriched system that suits the enrichment when the
            user gives none: ``"block"`` (Béchet's per-node block scaling, X-FEM node
            enrichments) or ``"none"`` (default).
        direct_scaling: The same for a direct factorisation (``preonly`` + ``lu`` or
            ``cholesky``); None (default): ``default_scaling``. The crack enrichments set
            ``"none"`` (measured: the same K to 1.3e-13 without T^T A T); nearly dependent PU
            functions need the block scaling with MUMPS too (plane waves on 16 x 16 break LU
            down unscaled).
        particles: The :class:`~dolfinx_meshfree.Particles` the functions live on (their
            spacing sizes the default multiplier lattice); None (default): not particle based.
        singular_facets: Dirichlet facets whose particles carry boundary singular kernels
            (seed eqs. 73–74); None (default): no singular kernels.
        replaced_cells: Owned cells whose FE-FE block (and FE load) the plugin integrates
            with this enrichment's per-cell rule instead of dolfinx's Gauss rule: cells cut by
            a material interface or a void boundary, where the coefficient or the material
            ends inside the cell. None (default): none.
        void_cells: Owned cells outside the material, dropped from every integral (dolfinx's
            and the plugin's); the FE nodes they alone carry are fixed to zero. None
            (default): none.
        uses_fe_basis: Whether :meth:`tabulate` takes ``fe=(V, N, dN)``, the FE basis the
            assembler has tabulated at the same points (so it is not tabulated twice);
            False (default): ``tabulate(cells, X)`` only.
        values_only: Whether :meth:`tabulate` takes ``derivatives=0`` and then evaluates
            values only (``dpsi`` None; the projected gradients need no pointwise gradient);
            False (default): the space tabulates gradients and drops them.
        cuts_facets: Whether the enrichment's level set (:meth:`facet_level_set`) splits
            exterior facets: a void or an interface that reaches the boundary, where the
            user's ``ds`` integrands end or jump inside a facet; False (default).
        void_side: With ``cuts_facets``: whether the level set's non-positive side is void
            (no material: a :class:`~dolfinx_meshfree.Void`); False: both sides are material.
    """

    index_map: dolfinx.cpp.common.IndexMap
    cells: npt.NDArray[np.int32]
    rule_priority: int = 0
    group_namespace: str | None = None
    fe_nodes: npt.NDArray[np.int32] | None = None
    integration: str = "gauss"
    order: int | None = None
    default_scaling: str = "none"
    direct_scaling: str | None = None
    particles: object | None = None
    singular_facets: npt.NDArray[np.int32] | None = None
    replaced_cells: npt.NDArray[np.int32] | None = None
    void_cells: npt.NDArray[np.int32] | None = None
    cuts_facets: bool = False
    void_side: bool = False
    uses_fe_basis: bool = False
    values_only: bool = False

    def expand(self, V: fem.FunctionSpace) -> list[Enrichment]:
        """The enrichments this one stands for on ``V`` (default: itself; one per crack tip)."""
        return [self]

    def setup(self, V: fem.FunctionSpace) -> None:
        """Bind to the FE space ``V``: decide dofs, ownership, active cells."""
        raise NotImplementedError

    def tabulate(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating]
    ) -> EnrichmentTable:
        """Tabulate the functions active on ``cells`` at reference points ``X`` (nq, tdim)."""
        raise NotImplementedError

    def quadrature_rule(self) -> QuadratureRule:
        """Default rule for cells where this enrichment is active."""
        raise NotImplementedError

    def cell_dofs(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int32]:
        """Local indices (nc, k) of the functions non-zero on ``cells`` (no tabulation)."""
        raise NotImplementedError

    def dof_coordinates(self) -> npt.NDArray[np.float64] | None:
        """A point per local function (owned then ghost), e.g. its particle; None if none."""
        return None

    def length_scale(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.float64] | None:
        """Resolution of the enrichment on ``cells`` (None: that of the cells)."""
        return None

    def dof_groups(self) -> npt.NDArray[np.int64]:
        """Group id of every local function: functions scaled together (default: alone)."""
        n = self.index_map.size_local + self.index_map.num_ghosts
        return np.arange(n, dtype=np.int64)

    def facet_level_set(self, cells: npt.NDArray[np.int32],
                        local_facets: npt.NDArray[np.int32]) -> tuple | None:
        """The enrichment's level set along exterior facets; None (default): no level set.

        Returns:
            ``(phi_a, phi_b)`` per (cell, local facet) pair: its values at the facet's first
            and second basix vertex (linear in between).
        """
        return None

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """Per-cell rules ``(cells, X (nc,nq,tdim), w (nc,nq))`` this enrichment needs, if any."""
        return []

    def polynomial_coefficients(
        self, exponents: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.float64] | None:
        """Coefficients (n_local, m) reproducing the monomials ``exponents``, if any.

        Used to find the enrichment null space: combinations of the enrichment functions that
        reproduce a polynomial the FE space already contains give the zero function.
        """
        return None


def fe_polynomial_exponents(V: fem.FunctionSpace, order: int) -> npt.NDArray[np.int64]:
    """Monomials of total degree <= ``order`` that the Lagrange space ``V`` contains.

    P_k on simplices contains all monomials of total degree <= k; Q_k on quadrilaterals and
    hexahedra those with every exponent <= k.
    """
    gdim = V.mesh.geometry.dim
    k = V.element.basix_element.degree
    alpha = monomial_exponents(gdim, order)
    if V.mesh.topology.cell_name() in ("quadrilateral", "hexahedron"):
        keep = alpha.max(axis=1) <= k
    else:
        keep = alpha.sum(axis=1) <= k
    return alpha[keep]
