r"""The ridge (kink) enrichment of a material interface (Moës et al. 2003; seed eqs. 45–47).

Across a material interface :math:`\phi = 0` the displacement is continuous and its gradient
jumps. On the FE partition of unity, Moës, Cloirec, Cartraud and Remacle (CMAME 192, 2003)
enrich the nodes of the cut cells with

.. math::
    \psi(x) = \sum_I N_I(x)\,|\phi_I| - \Bigl|\sum_I N_I(x)\,\phi_I\Bigr|,
    \qquad u^h = \sum_I N_I a_I + \sum_{J \in S} N_J\,\psi\, b_J,

built from the nodal level set, not from a fixed function of x: ψ vanishes at every node and
on every uncut cell (all :math:`\phi_I` of one sign), so there are no blending cells, and the
shift of eq. (47) is zero. On each side of :math:`\phi_h = 0` ψ is a P1 polynomial, so the
level-set sub-triangles (:func:`~dolfinx_meshfree.quadrature.cut.split_by_level_set`)
integrate the element blocks exactly for P1 data.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from dolfinx import fem

from ..geometry import tabulate_basis
from ..quadrature.rules import QuadratureRule, gauss
from . import level_set as _ls
from .base import EnrichmentTable
from .nodal import _NodeEnrichment, _nodes_of_cells

__all__ = ["Ridge"]


class Ridge(_NodeEnrichment):
    r"""Moës et al. (2003) ridge enrichment :math:`N_J\,(\sum_I N_I|\phi_I| - |\sum_I N_I\phi_I|)`.

    Build it with :meth:`~dolfinx_meshfree.PUEnrichment.ridge`. One function per node of the
    cells the level set cuts (each enriching every component of a vector field), Béchet's
    block scaling per node (the default of node enrichments). The cut cells are integrated
    with the level-set sub-triangles, and their FE-FE block too (``replaced_cells``): a
    coefficient that jumps across :math:`\phi = 0` (e.g.
    ``ufl.conditional(ufl.lt(r, a), E_in, E_out)``) is then sampled on one side per sub-cell
    point, where dolfinx's Gauss rule would straddle the jump.

    Args:
        level_set: :math:`\phi`: a callable ``x (3, n) -> (n,)`` (as ``Function.interpolate``)
            or a scalar dolfinx ``Function`` on the mesh; only its nodal values are used.
        degree: Gauss degree on each sub-triangle (P1 data: ψ N is quadratic per side, a
            coefficient given by a smooth expression per side needs more; default 4).

    Raises:
        ValueError: At setup (collective): the level set cuts no cell, or is not finite at a
            node.
        NotImplementedError: A space other than P1 on affine triangles.
    """

    nfun = 1
    rule_priority = 1
    cuts_facets = True
    uses_fe_basis = False  # its own tabulate

    def __init__(self, level_set: _ls.LevelSet, degree: int = 4):
        self.level_set = level_set
        self.degree = int(degree)

    def setup(self, V: fem.FunctionSpace) -> None:
        """Nodal level set, cut cells, and a dof per node of the cut cells (collective)."""
        who = "PUEnrichment.ridge"
        _ls.check_space(V, who)
        self._phi = _ls.nodal_values(V, self.level_set, who)
        cut = _ls.cut_cells(V, self._phi, who)
        self._bind_nodes(V, _nodes_of_cells(V, cut))
        # psi = 0 on uncut cells: the active cells are the cut ones
        keep = np.isin(self.cells, cut)
        self.cells = self.cells[keep]
        self._table = self._table[keep]
        self._cell_row[:] = -1
        self._cell_row[self.cells] = np.arange(len(self.cells))
        self.replaced_cells = self.cells
        self.num_nodes = int(V.mesh.comm.allreduce(
            int((self._nodes < V.dofmap.index_map.size_local).sum())))

    def _node_values(
        self, nodes: npt.NDArray[np.int32], xn: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """ψ(x_J) = 0 at every node: no shift."""
        return np.zeros((len(xn), 1))

    def ridge(self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating]):
        r"""ψ (nc, nq) and ∇ψ (nc, nq, gdim) on ``cells`` at reference points ``X``."""
        N, dN = tabulate_basis(self.V, cells, X)
        N = np.broadcast_to(N, dN.shape[:3])
        p = self._phi[self.V.dofmap.list[cells]]  # (nc, ndofs)
        ph = np.einsum("cqk,ck->cq", N, p)
        dph = np.einsum("cqkd,ck->cqd", dN, p)
        s = np.sign(ph)[..., None]
        psi = np.einsum("cqk,ck->cq", N, np.abs(p)) - np.abs(ph)
        dpsi = np.einsum("cqkd,ck->cqd", dN, np.abs(p)) - s * dph
        return psi, dpsi, N, dN

    def tabulate(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating]
    ) -> EnrichmentTable:
        r"""Values and gradients of :math:`N_J\psi` (columns of non-enriched nodes zero)."""
        psi, dpsi, N, dN = self.ridge(cells, X)
        val = N * psi[..., None]
        grad = dN * psi[..., None, None] + N[..., None] * dpsi[:, :, None, :]
        dofs = self.cell_dofs(cells)
        on = (dofs >= 0).astype(np.float64)
        return EnrichmentTable(dofs, val * on[:, None, :], grad * on[:, None, :, None])

    def quadrature_rule(self) -> QuadratureRule:
        """Gauss rule on enriched cells without a cut rule (none: every active cell is cut)."""
        return gauss(self.V.mesh.topology.cell_name(), self.degree)

    def facet_level_set(self, cells: npt.NDArray[np.int32],
                        local_facets: npt.NDArray[np.int32]) -> tuple:
        """The nodal level set at the facets' vertices (the interface where it is 0)."""
        return _ls.facet_vertex_values(self.V, self._phi, cells, local_facets)

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """The level-set sub-triangles on the cut cells among ``cells``."""
        cut = np.intersect1d(cells, self.cells).astype(np.int32)
        if len(cut) == 0:
            return []
        r = _ls.cut_rule(self.V, self._phi, cut, self.degree)
        return [(r.cells, r.X, r.w)]
