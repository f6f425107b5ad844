r"""A hole described by a level set on a mesh that ignores it (Sukumar et al. 2001).

Material only where :math:`\phi > 0`. Sukumar, Chopp, Moës and Belytschko (CMAME 190, 2001)
model a hole in X-FEM without enrichment functions: the weak form is integrated over the
material part only, so a cell in the hole contributes nothing and a cell the boundary cuts
only its material part. The geometry is the zero line of the P1 interpolant of the nodal
level set (vertex values for P2), as for the ridge enrichment.

:class:`Void` adds no function: it tells the space and the assembler which owned cells are in
the hole (``void_cells``: dolfinx's form is restricted to the other cells and the plugin skips
them) and which are cut (``replaced_cells``: their FE-FE block and load are integrated by the
plugin on the material sub-triangles). The FE nodes that only void cells carry would get empty
rows; they are fixed to zero by identity rows (:meth:`EnrichedSpace.fe_constraints`, the
mechanism of the meshfree interior), so the FE dofs are not removed and
``fem.dirichletbc`` on the others works unchanged. Likewise the functions of other enrichments
that are non-zero on void cells only (:func:`void_enrichment_dofs`) are fixed to zero, like the
pivots of the enriched null space.
"""

from __future__ import annotations

import warnings

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from ..quadrature.rules import QuadratureRule, gauss
from . import level_set as _ls
from .base import Enrichment, EnrichmentTable

__all__ = ["Void"]

_COND_WARN = 1e8  # the condition-number growth f^(-p) above which setup warns


class Void(Enrichment):
    r"""Material only where the level set is positive: a hole without a fitted mesh.

    Args:
        level_set: :math:`\phi` (> 0 in the material): a callable ``x (3, n) -> (n,)`` or a
            scalar dolfinx ``Function`` on the mesh; only its values at the vertices are used.
        degree: Gauss degree on each material sub-triangle of a cut cell.
        ghost_penalty: γ of the face ghost penalty on the facets of the cut cells
            (:mod:`~dolfinx_meshfree.assembly.ghost_penalty`), e.g. 0.01: keeps the condition
            number bounded however little material a cut cell has (consistent; it changes
            the stresses at the boundary a little: in ``demo_pu_hole.py`` σ_xx(0, a) = 2.979
            instead of 2.962 at n = 25, 2.9983 instead of 2.9994 at n = 97). None (default):
            no penalty, and a warning at setup if a cut cell has so little material that the
            condition number exceeds ~1e8.

    Attributes:
        num_void_cells: Global number of cells entirely in the hole (after setup).
        num_cut_cells: Global number of cells the boundary cuts.
        min_material_fraction: Smallest fraction f of a cut cell's area in the material
            (all ranks); without the penalty the condition number grows like f^(-p) (p the
            FE degree; a cut at distance δh from a vertex gives f ~ δ²).

    Raises:
        ValueError: At setup (collective): the level set cuts no cell.
        NotImplementedError: A mesh of other cells than straight-sided triangles and
            quadrilaterals (a quadrilateral's level set is P1 on the halves of a diagonal).
    """

    rule_priority = 1
    cuts_facets = True
    void_side = True

    def __init__(self, level_set: _ls.LevelSet, degree: int = 4,
                 ghost_penalty: float | None = None):
        if ghost_penalty is not None and not ghost_penalty > 0.0:
            raise ValueError(f"ghost_penalty must be positive or None, got {ghost_penalty!r}")
        self.level_set = level_set
        self.degree = int(degree)
        self.ghost_penalty = ghost_penalty

    def setup(self, V: fem.FunctionSpace) -> None:
        """Nodal level set, void and cut cells (collective); no dofs."""
        who = "Void"
        msh = V.mesh
        quad = msh.topology.cell_type == dolfinx.mesh.CellType.quadrilateral
        if ((msh.topology.cell_type != dolfinx.mesh.CellType.triangle and not quad)
                or msh.geometry.cmaps[0].degree != 1):
            raise NotImplementedError(
                "Void: level sets are implemented on straight-sided triangles and "
                "quadrilaterals.")
        self.V = V
        self._phi = _ls.nodal_values(V, self.level_set, who)
        ncells = msh.topology.index_map(msh.topology.dim).size_local
        nv = 4 if quad else 3
        pv = self._phi[V.dofmap.list[:ncells, :nv]]  # the vertices (Lagrange: first dofs)
        self.cells = _ls.cut_cells(V, self._phi, who, vertices=nv)
        self.replaced_cells = self.cells
        self.void_cells = np.flatnonzero(pv.max(axis=1) <= 0.0).astype(np.int32)
        self.num_void_cells = int(msh.comm.allreduce(len(self.void_cells), op=MPI.SUM))
        self.num_cut_cells = int(msh.comm.allreduce(len(self.cells), op=MPI.SUM))
        self.index_map = dolfinx.cpp.common.IndexMap(msh.comm, 0)
        self.min_material_fraction = self._min_fraction()
        p = V.element.basix_element.degree
        growth = self.min_material_fraction ** (-float(p))  # measured: δ^-2 P1, δ^-4 P2
        if self.ghost_penalty is None and growth > _COND_WARN:
            warnings.warn(
                f"Void: a cut cell has only {self.min_material_fraction:.1e} of its area in "
                f"the material; the condition number grows like that to the power -{p} "
                f"(~{growth:.0e} here): direct solves lose digits and Krylov solvers slow down "
                "(P2, CG + GAMG: 82 -> 536 iterations as a cut approaches a vertex). Pass "
                "Void(..., ghost_penalty=0.01) to bound it (consistent; it changes the "
                "boundary stresses slightly).", RuntimeWarning, stacklevel=3)

    def _min_fraction(self) -> float:
        """The smallest material fraction of a cut cell, on every rank (collective)."""
        frac = 1.0
        if len(self.cells):
            r = _ls.cut_rule(self.V, self._phi, self.cells, self.degree)
            mat = np.where(r.side > 0, r.w, 0.0).sum(axis=1)
            frac = float((mat / r.w.sum(axis=1)).min())
        return float(self.V.mesh.comm.allreduce(frac, op=MPI.MIN))

    def cell_dofs(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int32]:
        """No functions."""
        return -np.ones((len(cells), 0), dtype=np.int32)

    def tabulate(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating]
    ) -> EnrichmentTable:
        """An empty table (the void changes the integration, not the space)."""
        nc, nq, gdim = len(cells), X.shape[-2], self.V.mesh.geometry.dim
        return EnrichmentTable(self.cell_dofs(cells), np.zeros((nc, nq, 0)),
                               np.zeros((nc, nq, 0, gdim)))

    def quadrature_rule(self) -> QuadratureRule:
        """Gauss rule of degree 2p (unused: every active cell has its cut rule)."""
        return gauss(self.V.mesh.topology.cell_name(), 2 * self.V.element.basix_element.degree)

    def cell_rules(self, cells: npt.NDArray[np.int32]) -> list[tuple]:
        """The material sub-triangles of the cut cells (weights of the void side zeroed)."""
        cut = np.intersect1d(cells, self.cells).astype(np.int32)
        if len(cut) == 0:
            return []
        r = _ls.cut_rule(self.V, self._phi, cut, self.degree)
        return [(r.cells, r.X, np.where(r.side > 0, r.w, 0.0))]

    def facet_level_set(self, cells: npt.NDArray[np.int32],
                        local_facets: npt.NDArray[np.int32]) -> tuple:
        """The nodal level set at the facets' vertices (the void is where it is <= 0)."""
        return _ls.facet_vertex_values(self.V, self._phi, cells, local_facets)

    def material_nodes(self) -> npt.NDArray[np.int32]:
        """FE nodes (blocked local dofs, owned and ghost) of the cells with material."""
        from .nodal import _nodes_of_cells

        msh = self.V.mesh
        ncells = msh.topology.index_map(msh.topology.dim).size_local
        mat = np.ones(ncells, dtype=bool)
        mat[self.void_cells] = False
        return _nodes_of_cells(self.V, np.flatnonzero(mat).astype(np.int32))


def void_enrichment_dofs(W) -> npt.NDArray[np.int32]:
    """Local enrichment dofs (unrolled, owned and ghost) non-zero on void cells only.

    Such a function (e.g. a PU function on a node whose cells are all in the hole) has an
    empty row; it is fixed to zero like a null-space pivot. Collective: a function counts as
    used if some rank's body cells carry it.

    Args:
        W: The :class:`~dolfinx_meshfree.EnrichedSpace`.
    """
    im = W.im_enr
    empty = np.zeros(0, dtype=np.int32)
    if W.mesh.comm.allreduce(len(W.void_cells), op=MPI.SUM) == 0 or im.size_global == 0:
        return empty
    used = dolfinx.la.vector(im, 1)
    used.array[:] = 0.0
    d = W.cell_dofs(np.setdiff1d(W.cells, W.void_cells).astype(np.int32))
    used.array[d[d >= 0]] = 1.0
    used.scatter_reverse(dolfinx.la.InsertMode.add)
    used.scatter_forward()
    free = np.flatnonzero(used.array == 0.0)
    return (free[:, None] * W.bs + np.arange(W.bs)).ravel().astype(np.int32)
