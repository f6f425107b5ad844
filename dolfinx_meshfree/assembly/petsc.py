"""Dof maps, sparsity pattern and insertion of element blocks into the monolithic PETSc system.

The FE-FE block is dolfinx's (assembled in place into the leading block, Dirichlet rows and
columns included); the enrichment blocks are added here (sorted block pattern, COO
preallocation, local indices), without the rows of FE Dirichlet dofs and of the null-space
pivots (:mod:`~.space.nullspace`): into the COO value array of :mod:`.coo` (handed to PETSc in
one call before dolfinx adds its block), or element by element with ``MatSetValuesLocal``.
"""

from __future__ import annotations

from collections.abc import Sequence

from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from ..arrays import unique
from . import aij
from .coo import COOValues, block_pattern

__all__ = [
    "accumulate",
    "chunks",
    "create_matrix",
    "destroy",
    "enr_dofs",
    "fe_dofs",
    "fe_matrix_begin",
    "fe_matrix_end",
    "fe_node_pairs",
    "finish_vector",
    "insert",
    "pivot_local",
    "to_local",
]

_CHUNK_ENTRIES = 3_000_000


def chunks(n: int, per_item: int) -> list[slice]:
    """Batches of ``n`` items with about ``_CHUNK_ENTRIES`` entries each (``per_item`` per item)."""
    step = max(1, _CHUNK_ENTRIES // max(per_item, 1))
    return [slice(i, min(i + step, n)) for i in range(0, n, step)]


# -- dof maps -----------------------------------------------------------------------------------
def fe_dofs(V: fem.FunctionSpace, bs: int, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int64]:
    """Unrolled local FE dofs (nc, ndofs*bs) in the order k*bs + c."""
    d = V.dofmap.list[cells].astype(np.int64)
    return (d[:, :, None] * bs + np.arange(bs)).reshape(len(cells), -1)


def enr_dofs(bs: int, edofs: npt.NDArray[np.int32]) -> npt.NDArray[np.int64]:
    """Unrolled local enrichment dofs (nc, k*bs), -1 for padding."""
    e = edofs.astype(np.int64)
    u = (e[:, :, None] * bs + np.arange(bs)).reshape(len(e), -1)
    return np.where(np.repeat(e, bs, axis=1) >= 0, u, -1)


def to_local(layout, fe: npt.NDArray | None, en: npt.NDArray | None) -> npt.NDArray[np.int32]:
    """Combined local indices of unrolled FE and/or enrichment dofs (-1 stays -1)."""
    out = []
    if fe is not None:
        out.append(np.where(fe >= 0, layout.fe_to_local[np.maximum(fe, 0)], -1))
    if en is not None:
        out.append(np.where(en >= 0, layout.enr_to_local[np.maximum(en, 0)], -1))
    return np.concatenate(out, axis=1).astype(np.int32)


def pivot_local(W, layout) -> npt.NDArray[np.int32]:
    """Combined local indices of the rows replaced by identity rows.

    The null-space pivots and the enrichment functions that live on void cells only.
    """
    p = W.void_dofs if W.null_space is None else np.union1d(W.null_space.pivots_local,
                                                           W.void_dofs)
    return layout.enr_to_local[p].astype(np.int32)


# -- matrix -------------------------------------------------------------------------------------
def create_matrix(V: fem.FunctionSpace, W, layout, pivots: npt.NDArray[np.int32],
                  fe_pairs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]] | None = None,
                  ) -> PETSc.Mat:
    """Monolithic AIJ matrix preallocated for FE and enrichment couplings.

    The pattern is built on blocks (one per node / function, all components together; the
    combined local index of component c of a block is bs * block + c). Blocks couple when they
    share an enriched cell (the non-zeros of :math:`C^T C` for the cell-block incidence matrix
    C, by :func:`~.coo.block_pattern`); FE-FE pairs are the mesh's, plus ``fe_pairs`` (local FE
    nodes coupled across facets, e.g. by a ghost penalty). The union is one sorted block CSR
    (:class:`~.coo.BlockPattern`, kept on the matrix), in whose order the value array of
    :mod:`.coo` is summed. The matrix is built on the plugin's own CSR arrays (:mod:`.aij`);
    without the compiled module, from the pattern's COO keys by PETSc's COO set-up.
    """
    lay = layout
    bs = W.bs
    n_blk = len(lay.local_to_global) // bs
    cells = W.cells
    edofs = W.cell_dofs(cells).astype(np.int64)
    blocks = np.concatenate([
        lay.fe_to_local[V.dofmap.list[cells].astype(np.int64) * bs] // bs,
        np.where(edofs >= 0, lay.enr_to_local[np.maximum(edofs, 0) * bs] // bs, -1),
    ], axis=1)
    fr, fc = fe_node_pairs(V)  # the FE-FE pattern (FE node pairs) is the mesh's
    if fe_pairs is not None:
        fr, fc = np.concatenate([fr, fe_pairs[0]]), np.concatenate([fc, fe_pairs[1]])
    piv = (pivots // bs).astype(np.int64)
    pattern = block_pattern(blocks, n_blk,
                            np.concatenate([lay.fe_to_local[fr * bs] // bs, piv]),
                            np.concatenate([lay.fe_to_local[fc * bs] // bs, piv]), bs)
    if aij.available(lay.comm):  # the plugin's own arrays (no PETSc COO set-up)
        A = aij.SplitAIJ(pattern, lay).matrix()
        pattern.attach(A)
        return A
    I, J = pattern.keys()
    A = PETSc.Mat().create(comm=lay.comm)
    A.setSizes(((lay.n_owned, lay.n_global), (lay.n_owned, lay.n_global)))
    A.setType("aij")
    lg = lay.lgmap()
    A.setLGMap(lg, lg)
    lg.destroy()  # A holds its own reference
    A.setPreallocationCOOLocal(I, J)
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
    pattern.attach(A)
    return A


def destroy(*objs: PETSc.Object | None) -> None:
    """Destroy PETSc objects now (None entries are skipped); collective on their communicators.

    petsc4py does not destroy a parallel object that is only garbage-collected: it waits for
    a collective ``PETSc.garbage_cleanup`` on the object's communicator, and until then the
    object keeps its communicators alive. MPI has 2048 context ids per process, so a program
    that builds a few hundred systems without destroying them (a crack-growth run, a test
    suite) aborts with "Too many communicators". Everything the plugin creates and drops
    is therefore destroyed explicitly, as dolfinx's ``LinearProblem`` does, and so are the
    references taken from getters (``pc.getFactorMatrix()``) that could outlive the owner.
    """
    for obj in objs:
        if obj is not None:
            obj.destroy()


def fe_node_pairs(V: fem.FunctionSpace) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The (row, column) pairs of local FE nodes that share an owned cell (cached per space).

    The FE-FE sparsity of every enriched system on ``V`` (a crack-growth study builds one per
    step on the same mesh): computed once, renumbered into each system's layout.
    """
    pairs = getattr(V, "_dmf_fe_node_pairs", None)
    if pairs is None:
        msh = V.mesh
        nown = msh.topology.index_map(msh.topology.dim).size_local
        dm = V.dofmap.list[:nown].astype(np.int64)
        nd = dm.shape[1]
        nn = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        keys = [unique((dm[s, :, None] * nn + dm[s, None, :]).ravel())
                for s in chunks(nown, nd**2)]
        k = unique(np.concatenate(keys)) if keys else np.zeros(0, np.int64)
        pairs = (k // nn, k % nn)
        V._dmf_fe_node_pairs = pairs  # lives (and dies) with the space
    return pairs


def fe_matrix_begin(
    A: PETSc.Mat, layout, a: fem.Form, bcs: Sequence[fem.DirichletBC], zero: bool = True
) -> PETSc.IS:
    """Zero ``A`` and let dolfinx add the FE-FE block into it; returns the FE index set.

    ``zero=False``: the values were just set (:meth:`~.coo.COOValues.set_into`), only add.
    """
    if zero:
        A.zeroEntries()
    isfe = PETSc.IS().createGeneral(layout.fe_to_local.astype(PETSc.IntType), comm=PETSc.COMM_SELF)
    A00 = A.getLocalSubMatrix(isfe, isfe)
    dolfinx.cpp.fem.petsc.assemble_matrix(
        A00, a._cpp_object, fem.pack_constants(a), fem.pack_coefficients(a),
        [bc._cpp_object for bc in bcs], True,
    )
    A.restoreLocalSubMatrix(isfe, isfe, A00)
    return isfe


def fe_matrix_end(
    A: PETSc.Mat, isfe: PETSc.IS, V: fem.FunctionSpace, bcs: Sequence[fem.DirichletBC], layout,
    pivots: npt.NDArray[np.int32],
) -> None:
    """Flush, put the FE Dirichlet and pivot diagonals (1.0) and assemble ``A``."""
    lay = layout
    A.assemble(PETSc.Mat.AssemblyType.FLUSH)
    A00 = A.getLocalSubMatrix(isfe, isfe)
    dolfinx.cpp.fem.petsc.insert_diagonal(A00, V._cpp_object, [bc._cpp_object for bc in bcs], 1.0)
    A.restoreLocalSubMatrix(isfe, isfe, A00)
    piv = pivots
    own = piv[piv < lay.n_owned].astype(PETSc.IntType)
    if len(own):
        A.setValuesLocalRCV(
            own[:, None], own[:, None], np.ones((len(own), 1)),
            addv=PETSc.InsertMode.INSERT_VALUES,
        )
    A.assemble()


def insert(A: PETSc.Mat | COOValues, blk: dict, layout, bc_mask: npt.NDArray[np.bool_],
           pivot_mask: npt.NDArray[np.bool_]) -> None:
    """Add a block's FE-enrichment and enrichment-enrichment parts (bc and pivot rows dropped).

    A block with the whole element matrix ``K`` over [FE | enrichment] (its FE-FE part zero
    where dolfinx integrates it) is added by one call with the joint local indices; negative
    ones (bc rows and columns, pivots, padding) are skipped. ``A`` is the matrix, or the
    value array of :mod:`.coo` that :meth:`COOValues.set_into` hands to it later.
    """
    bcm, pm = bc_mask, pivot_mask
    fe, en = blk["fe"], blk["en"]
    fe_rows = np.where(bcm[fe], -1, fe)
    en_keep = np.where(en >= 0, en, -1)
    en_keep = np.where((en_keep >= 0) & pm[np.maximum(en_keep, 0)], -1, en_keep)
    nc = len(fe)
    if "K" in blk:
        if nc:
            idx = to_local(layout, fe_rows, en_keep)
            _add(A, idx, idx, blk["K"])
        return
    fl = to_local(layout, fe_rows, None)
    el = to_local(layout, None, en_keep)
    if nc and blk.get("replace"):  # FE-FE of cells dolfinx does not integrate (cut cells)
        _add(A, fl, fl, blk["FF"])
    if nc == 0 or "EE" not in blk or el.shape[1] == 0:
        return
    _add(A, fl, el, blk["FE"])
    _add(A, el, fl, blk["EF"])
    _add(A, el, el, blk["EE"])


def _add(A: PETSc.Mat | COOValues, rows, cols, vals) -> None:
    if isinstance(A, COOValues):
        A.add(rows, cols, vals)
    else:
        A.setValuesLocalRCV(rows, cols, np.ascontiguousarray(vals).reshape(len(rows), -1),
                            addv=PETSc.InsertMode.ADD_VALUES)


# -- vector -------------------------------------------------------------------------------------
def accumulate(loc: npt.NDArray[np.float64], blk: dict, layout, g: npt.NDArray[np.float64],
               bc_mask: npt.NDArray[np.bool_], pivot_mask: npt.NDArray[np.bool_]) -> None:
    """Add a block's load and the lifting of FE Dirichlet values to the local vector."""
    fe, en = blk["fe"], blk["en"]
    ge = (g * bc_mask)[fe]
    if "EF" in blk:
        _add_enr(loc, en, -np.einsum("cij,cj->ci", blk["EF"], ge), layout, pivot_mask)
    if "bE" in blk:
        _add_enr(loc, en, blk["bE"], layout, pivot_mask)
    if "FF" in blk:
        _add_fe(loc, fe, -np.einsum("cij,cj->ci", blk["FF"], ge), layout, bc_mask)
    if "bF" in blk:
        _add_fe(loc, fe, blk["bF"], layout, bc_mask)


def finish_vector(
    b: PETSc.Vec, loc: npt.NDArray[np.float64], layout, L: fem.Form, a: fem.Form,
    bcs: Sequence[fem.DirichletBC], bc_mask: npt.NDArray[np.bool_],
    pivots: npt.NDArray[np.int32],
) -> None:
    """Reverse-scatter plugin contributions and add dolfinx's FE vector (with its BCs)."""
    lay = layout
    bF = fem.assemble_vector(L)
    fem.apply_lifting(bF.array, [a], bcs=[bcs])
    bF.scatter_reverse(dolfinx.la.InsertMode.add)
    for bc in bcs:
        bc.set(bF.array)
    with b.localForm() as bl:
        bl.array[:] = loc
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    with b.localForm() as bl:
        arr = bl.array
        nfo = lay.n_fe_owned
        arr[:nfo] += bF.array[:nfo]
        bc_own = np.flatnonzero(bc_mask[:nfo])
        arr[bc_own] = bF.array[bc_own]
        piv = pivots
        arr[piv[piv < lay.n_owned]] = 0.0
    b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


def _add_enr(loc, en, vals, layout, pivot_mask):
    ok = en >= 0
    ok &= ~pivot_mask[np.maximum(en, 0)]
    idx = layout.enr_to_local[en[ok]]
    np.add.at(loc, idx, vals[ok])


def _add_fe(loc, fe, vals, layout, bc_mask):
    ok = ~bc_mask[fe]
    idx = layout.fe_to_local[fe[ok]]
    np.add.at(loc, idx, vals[ok])
