r"""Shifted partition-of-unity enrichments attached to FE nodes (seed eqs. 45–47).

The machinery of the X-FEM enrichments (:mod:`~dolfinx_meshfree.enrichments.xfem`): dofs on
FE nodes, with a parallel layout that is a sub-map of the FE node index map (owned where the
node is owned).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from ..arrays import unique
from ..geometry import push_forward, tabulate_basis
from ..quadrature.rules import QuadratureRule, enriched_rule
from .base import Enrichment, EnrichmentTable

__all__: list[str] = []

_TAG = 7303


def _node_enrichment_map(
    V: fem.FunctionSpace, nodes: npt.NDArray[np.int32], nfun: int
) -> tuple[dolfinx.cpp.common.IndexMap, npt.NDArray[np.int32]]:
    """Index map of ``nfun`` dofs per enriched FE node (ownership follows the FE node).

    Args:
        V: FE space.
        nodes: Enriched blocked local dofs (owned and ghost), the same set on every rank that
            holds the node.
        nfun: Functions per node.

    Returns:
        The map (global index = nfun * node index in the node sub-map + l) and the FE node of
        every local node-map entry (owned, then ghost).
    """
    imFE = V.dofmap.index_map
    nodes = unique(np.asarray(nodes, dtype=np.int32))
    im_nodes, sub2parent = dolfinx.cpp.common.create_sub_index_map(imFE, nodes, False)
    sub2parent = np.asarray(sub2parent, dtype=np.int32)
    if nfun == 1:
        return im_nodes, sub2parent
    ghosts = np.asarray(im_nodes.ghosts, dtype=np.int64)
    owners = np.asarray(im_nodes.owners, dtype=np.int32)
    gl = (ghosts[:, None] * nfun + np.arange(nfun)).ravel()
    im = dolfinx.cpp.common.IndexMap(
        imFE.comm, im_nodes.size_local * nfun, gl, np.repeat(owners, nfun), _TAG
    )
    return im, sub2parent


def _nodes_of_cells(V: fem.FunctionSpace, cells: npt.NDArray[np.int32]) -> npt.NDArray:
    """Nodes of local ``cells``, consistent across ranks (reverse add, then forward)."""
    im = V.dofmap.index_map
    vec = dolfinx.la.vector(im, 1, dtype=np.float64)
    vec.array[:] = 0.0
    vec.array[V.dofmap.list[cells].ravel()] = 1.0
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    vec.scatter_forward()
    return np.flatnonzero(vec.array > 0.0).astype(np.int32)


class _NodeEnrichment(Enrichment):
    r"""Shared machinery: ``nfun`` functions :math:`N_J (F_l - F_l(x_J))` per enriched node.

    Shifted partition-of-unity enrichment (seed eqs. 45–47): for an enriched FE node J with
    shape function :math:`N_J` and an enrichment function :math:`F`,

    .. math::
        \psi_{J}(x) = N_J(x)\,\bigl(F(x) - F(x_J)\bigr),

    so :math:`\psi_J(x_K) = 0` at every FE node and the FE coefficients keep the meaning of
    nodal displacements (Dirichlet conditions on FE dofs apply unchanged). Subclasses give
    :meth:`_functions` and bind their nodes with :meth:`_bind_nodes` in :meth:`setup`.
    """

    nfun: int = 1
    rule_priority: int = 1
    default_scaling: str = "block"
    uses_fe_basis: bool = True
    #: FE-node coefficients (owned and ghost) of a ramp :math:`R = \sum_K r_K N_K` that
    #: multiplies every function (corrected blending, Fries 2008); None: no ramp.
    _ramp: npt.NDArray[np.float64] | None = None

    def _bind_nodes(self, V: fem.FunctionSpace, nodes: npt.NDArray[np.int32]) -> None:
        self.V = V
        msh = V.mesh
        tdim = msh.topology.dim
        self.index_map, self._nodes = _node_enrichment_map(V, nodes, self.nfun)
        nloc = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        node_id = -np.ones(nloc, dtype=np.int64)
        node_id[self._nodes] = np.arange(len(self._nodes))
        ncells = msh.topology.index_map(tdim).size_local
        dm = V.dofmap.list[:ncells]
        table = node_id[dm]  # (ncells, ndofs): node-map index of each cell node, or -1
        active = (table >= 0).any(axis=1)
        self.cells = np.flatnonzero(active).astype(np.int32)
        self._cell_row = -np.ones(ncells, dtype=np.int64)
        self._cell_row[self.cells] = np.arange(len(self.cells))
        self._table = table[active]
        # The shifts F(x_J), decided by the owner of each node and sent to the ghosts: ghost
        # coordinates can differ from the owner's at round-off, and a node on the crack would
        # otherwise get different sides (a non-conforming function) on different ranks.
        # Only the enriched nodes' shifts are used (the other columns of a cell are zero), so
        # only they are evaluated (the tip functions at every node were 20 ms of a growth
        # step on 90k nodes).
        im = V.dofmap.index_map
        shift = dolfinx.la.vector(im, self.nfun)
        own = self._nodes[self._nodes < im.size_local]
        xo = V.tabulate_dof_coordinates()[own, : msh.geometry.dim]
        arr = shift.array.reshape(-1, self.nfun)
        arr[:] = 0.0
        arr[own] = self._node_values(own, xo)
        shift.scatter_forward()
        self._shift = shift.array.reshape(-1, self.nfun).copy()

    #: groups are FE nodes, shared by every node-attached enrichment of the space
    group_namespace = "fe_node"

    def dof_groups(self) -> npt.NDArray[np.int64]:
        """The functions of a node form one group (Béchet's block scaling): the FE node index.

        All node-attached enrichments use the FE node as group, so a node carrying Heaviside
        and branch functions is scaled as one block (they are nearly dependent there).
        """
        return np.repeat(self._nodes.astype(np.int64), self.nfun)

    def cell_dofs(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int32]:
        """Enrichment dofs (nc, ndofs*nfun) per cell, column j*nfun+l for cell node j."""
        t = self._table[self._cell_row[cells]]
        d = t[:, :, None] * self.nfun + np.arange(self.nfun)
        return np.where(t[:, :, None] >= 0, d, -1).reshape(len(cells), -1).astype(np.int32)

    def quadrature_rule(self) -> QuadratureRule:
        """Default rule on enriched cells that no special rule claims."""
        return enriched_rule(self.V.mesh.topology.cell_name(), 1)

    def _functions(self, x: npt.NDArray[np.float64]):
        """F (n, nfun) and grad F (n, nfun, gdim) at physical points x (n, gdim)."""
        raise NotImplementedError

    def _node_values(
        self, nodes: npt.NDArray[np.int32], xn: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """F (n, nfun) at the owned enriched FE ``nodes`` (coordinates ``xn``): the shifts."""
        return self._functions(xn)[0]

    def tabulate(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating], fe: tuple | None = None
    ) -> EnrichmentTable:
        r"""Values and gradients of :math:`N_J (F_l - F_l(x_J))` on ``cells`` at ``X``.

        ``fe``: ``(V, N, dN)``, the FE basis at these points if already tabulated.
        """
        V, msh = self.V, self.V.mesh
        gdim = msh.geometry.dim
        nc = len(cells)
        x = push_forward(msh, cells, X)
        nq = x.shape[1]
        N, dN = fe[1:] if fe is not None and fe[0] is V else tabulate_basis(V, cells, X)
        N = np.broadcast_to(N, dN.shape[:3])
        F, dF = self._functions(x.reshape(-1, gdim))
        F = F.reshape(nc, nq, self.nfun)
        dF = dF.reshape(nc, nq, self.nfun, gdim)
        Fn = self._shift[V.dofmap.list[cells]]  # (nc, ndofs, nfun)
        shift = F[:, :, None, :] - Fn[:, None, :, :]  # (nc, nq, ndofs, nfun)
        psi = N[..., None] * shift
        dpsi = dN[:, :, :, None, :] * shift[..., None] + N[..., None, None] * dF[:, :, None]
        if self._ramp is not None:  # psi R: grad = grad(psi) R + psi grad(R)
            r = self._ramp[V.dofmap.list[cells]]
            R = np.einsum("cqk,ck->cq", N, r)[:, :, None, None]
            dR = np.einsum("cqkd,ck->cqd", dN, r)[:, :, None, None, :]
            dpsi = dpsi * R[..., None] + psi[..., None] * dR
            psi = psi * R
        dofs = self.cell_dofs(cells)
        psi = psi.reshape(nc, nq, -1)
        dpsi = dpsi.reshape(nc, nq, -1, gdim)
        on = (dofs >= 0).astype(np.float64)  # columns of non-enriched cell nodes are zero
        psi *= on[:, None, :]
        dpsi *= on[:, None, :, None]
        return EnrichmentTable(dofs, psi, dpsi)
