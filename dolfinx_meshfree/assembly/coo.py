r"""Element matrices summed into a value array in the order of the matrix's block pattern.

The enriched matrix is laid out by a :class:`BlockPattern` (made by
:func:`~.petsc.create_matrix`: one block per FE node / enrichment function, all components
together) in sorted COO order. Instead of one
``MatSetValuesLocal`` per element (an index translation and a binary search per row and
entry inside PETSc, about 10 ns per entry: 0.19 s of 19M entries for vector P1 + quadratic
RK at n = 48), the element matrices are added into an array laid out like the COO values by
a compiled pass that visits the element rows row by row and reads each column's position
from the marked pattern row (``coo_kernels.c``, about 2.5 ns per entry, built and cached like
the RK kernel, :func:`~dolfinx_meshfree.jit.load_module`). The array then goes into
the matrix's own CSR arrays (:mod:`.aij`: entries of ghost rows to their owners), or, for a
matrix made by PETSc's COO set-up, in one collective ``MatSetValuesCOO`` call. Without a C
compiler the per-element PETSc path is used.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

from ..jit import LazyModule

__all__ = ["BlockPattern", "COOValues", "block_pattern", "coo_values"]

_SOURCE = pathlib.Path(__file__).with_name("coo_kernels.c")
_CDEF = """
int64_t coo_add(int64_t ne, int32_t nr, int32_t nk, const int32_t *rows, const int32_t *cols,
                const double *vals, int32_t bs, const int64_t *indptr, const int32_t *indices,
                int64_t nb, double *coo, int64_t *mark);
void coo_keys(int64_t nb, int32_t bs, const int64_t *indptr, const int32_t *indices, int32_t *I,
              int32_t *J);
int64_t coo_pattern(int64_t ncell, int32_t nper, const int32_t *blocks, int64_t nblk,
                    int64_t npair, const int64_t *pr, const int64_t *pc, int64_t cap,
                    int64_t *indptr, int32_t *indices);
int64_t aij_merge(int64_t m, const int64_t *indptr, const int32_t *indices, const int64_t *gblk,
                  int64_t lo, int64_t nr, const int32_t *rrow, const int64_t *rcol,
                  int64_t *dptr, int32_t *dcol, int64_t *optr, int64_t *ocol, int64_t *lcode,
                  int64_t *rcode);
void aij_scalar(int64_t m, int32_t bs, const int64_t *dptr, const int32_t *dcol,
                const int64_t *optr, const int64_t *ocol, int32_t *di, int32_t *dj, int32_t *oi,
                int32_t *oj);
void aij_add_rows(int64_t nrow, const int64_t *row, const int64_t *cnt, const int64_t *code,
                  int32_t bs, const int64_t *dptr, const int64_t *optr, int64_t nd,
                  const double *vals, double *buf);
"""
_ATTR = "dmf_block_pattern"
#: The attribute under which a matrix made by :mod:`.aij` keeps its value layout.
SPLIT_ATTR = "dmf_split_aij"
#: The compiled module of ``coo_kernels.c`` (the value sums here, the split arrays of
#: :mod:`.aij`).
kernels = LazyModule("_dmf_coo_", _SOURCE, _CDEF)
_module = kernels
_state = _module.state  # (tests set "lib" to None to take the paths without a compiler)


@dataclass(frozen=True)
class BlockPattern:
    """The block CSR pattern of a matrix: block row ``i`` couples ``indices[indptr[i]:...]``.

    Attributes:
        indptr: ``(n_blocks + 1,)`` int64.
        indices: Sorted block columns per row, int32.
        bs: Block size.
    """

    indptr: npt.NDArray[np.int64]
    indices: npt.NDArray[np.int32]
    bs: int

    def keys(self) -> tuple[npt.NDArray, npt.NDArray]:
        """The COO keys (rows, columns), local, sorted by scalar row and column.

        Component row a of block row i lists the n_i blocks of the row one after the other,
        so entry (a, b) of block entry j lies at
        ``indptr[i] bs² + a n_i bs + (j - indptr[i]) bs + b``, the layout
        :meth:`COOValues.add` adds into. Sorted keys let PETSc skip its sort in the COO
        set-up (measured, vector P1 + quadratic RK at n = 64, 3M keys, one rank: 115-136 ms
        with the components interleaved, 17-29 ms sorted; on two ranks PETSc sorts the
        global keys anyway).
        """
        nb, bs = len(self.indptr) - 1, self.bs
        counts = np.diff(self.indptr)
        if bs == 1:
            rows = np.repeat(np.arange(nb, dtype=PETSc.IntType), counts)
            return rows, self.indices.astype(PETSc.IntType)
        n = len(self.indices) * bs * bs
        lib = _module.get()
        if lib is not None and np.dtype(PETSc.IntType) == np.int32:
            I, J = np.empty(n, dtype=np.int32), np.empty(n, dtype=np.int32)
            ffi = lib.ffi
            lib.lib.coo_keys(nb, bs, ffi.from_buffer("int64_t[]", self.indptr),
                             ffi.from_buffer("int32_t[]", self.indices),
                             ffi.from_buffer("int32_t[]", I), ffi.from_buffer("int32_t[]", J))
            return I, J
        # the same order without the compiled module (the no-compiler fallback)
        comp = np.arange(bs, dtype=np.int64)
        start = np.repeat(self.indptr[:-1], counts)
        rows = np.repeat(np.arange(nb, dtype=np.int64), counts)
        cols = self.indices.astype(np.int64)
        pos = (start[:, None, None] * bs * bs
               + comp[None, :, None] * (np.repeat(counts, counts) * bs)[:, None, None]
               + ((np.arange(len(cols)) - start) * bs)[:, None, None] + comp[None, None, :])
        I, J = np.empty(n, dtype=PETSc.IntType), np.empty(n, dtype=PETSc.IntType)
        I[pos.ravel()] = np.broadcast_to((rows[:, None] * bs + comp)[:, :, None],
                                         pos.shape).ravel()
        J[pos.ravel()] = np.broadcast_to((cols[:, None] * bs + comp)[:, None, :],
                                         pos.shape).ravel()
        return I, J

    def attach(self, A: PETSc.Mat) -> None:
        """Keep the pattern on the matrix it preallocated."""
        A.setAttr(_ATTR, self)


class COOValues:
    """The value array of one assembly in the COO order of a :class:`BlockPattern`."""

    def __init__(self, pattern: BlockPattern, lib: Any):
        self.pattern = pattern
        self.values = np.zeros(len(pattern.indices) * pattern.bs**2)
        self._lib = lib
        self._mark = np.full(len(pattern.indptr) - 1, -1, dtype=np.int64)  # (coo_kernels.c)

    def add(self, rows: npt.NDArray, cols: npt.NDArray, vals: npt.NDArray) -> None:
        """Add element matrices ``vals (ne, nr, nk)`` at local ``rows (ne, nr)``, ``cols``.

        Raises:
            RuntimeError: An entry outside the pattern (a bug: the pattern is the assembler's).
        """
        ne, nr, nk = vals.shape
        if ne == 0 or nr == 0 or nk == 0:
            return
        r = np.ascontiguousarray(rows, dtype=np.int32)
        c = np.ascontiguousarray(cols, dtype=np.int32)
        v = np.ascontiguousarray(vals, dtype=np.float64)
        p = self.pattern
        ffi = self._lib.ffi
        missing = self._lib.lib.coo_add(
            ne, nr, nk, ffi.from_buffer("int32_t[]", r), ffi.from_buffer("int32_t[]", c),
            ffi.from_buffer("double[]", v), p.bs, ffi.from_buffer("int64_t[]", p.indptr),
            ffi.from_buffer("int32_t[]", p.indices), len(p.indptr) - 1,
            ffi.from_buffer("double[]", self.values), ffi.from_buffer("int64_t[]", self._mark))
        if missing < 0:
            raise MemoryError("coo_add could not allocate its work arrays")
        if missing:
            raise RuntimeError(f"{missing} element entries lie outside the matrix pattern")

    def set_into(self, A: PETSc.Mat) -> None:
        """The summed values replace A's (collective).

        Written into the arrays of a matrix made by :mod:`.aij`, else one ``MatSetValuesCOO``.
        """
        split = A.getAttr(SPLIT_ATTR)  # (a matrix of .aij)
        if split is not None:
            split.set_values(self.values)
        else:
            A.setValuesCOO(self.values, addv=PETSc.InsertMode.INSERT_VALUES)


def block_pattern(blocks: npt.NDArray, n_blk: int, rows: npt.NDArray, cols: npt.NDArray,
                  bs: int) -> BlockPattern:
    """The sorted block pattern of cells and extra pairs.

    Block rows i and j couple when a cell lists both (``blocks (ncell, nper)``, -1 padded) or
    ``(i, j)`` is an extra pair (``rows``, ``cols``: FE node pairs, pivots; not necessarily
    symmetric). Compiled (``coo_kernels.c``): per block row the union over its cells of the
    blocks j >= i with a marker array and a sort, the lower half as its mirror, then the
    extra pairs (measured at n = 48, P1 + quadratic RK: ``create_matrix`` 25.5 -> 10.5 ms
    with the whole union per row, of which scipy's C^T C + extra + sum_duplicates took 19 ms;
    Poisson n = 96: the whole union 46 ms, the upper half and mirror 27 ms). scipy is the
    fallback without a C compiler, with the same pattern.
    """
    lib = _module.get()
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    if lib is not None:
        b = np.ascontiguousarray(blocks, dtype=np.int32)
        ncell, nper = b.shape
        indptr = np.empty(n_blk + 1, dtype=np.int64)
        cap = max(int((b >= 0).sum()) * 4 + len(rows), 1)
        ffi = lib.ffi
        while True:
            indices = np.empty(cap, dtype=np.int32)
            total = lib.lib.coo_pattern(
                ncell, nper, ffi.from_buffer("int32_t[]", b), n_blk, len(rows),
                ffi.from_buffer("int64_t[]", rows), ffi.from_buffer("int64_t[]", cols), cap,
                ffi.from_buffer("int64_t[]", indptr), ffi.from_buffer("int32_t[]", indices))
            if total < 0:
                raise MemoryError("the compiled block pattern ran out of memory")
            if total <= cap:
                return BlockPattern(indptr, indices[:total].copy(), bs)
            cap = int(total)
    from scipy.sparse import csr_array

    valid = blocks >= 0
    C = csr_array((np.ones(int(valid.sum())),
                   (np.broadcast_to(np.arange(len(blocks))[:, None], blocks.shape)[valid],
                    blocks[valid])), shape=(len(blocks), n_blk))
    other = csr_array((np.ones(len(rows)), (rows, cols)), shape=(n_blk, n_blk))
    G = csr_array(C.T @ C + other)  # the union (C.T @ C is CSC: rows, not columns)
    G.sum_duplicates()
    G.sort_indices()
    return BlockPattern(G.indptr.astype(np.int64), G.indices.astype(np.int32), bs)


def coo_values(A: PETSc.Mat) -> COOValues | None:
    """An empty value array for ``A`` (None: A has no block pattern, or no C compiler).

    Collective on A's communicator: ``MatSetValuesCOO`` is, so all ranks take the same path
    (a rank whose build failed sends every rank to the per-element path, not into a hang).
    """
    pattern = A.getAttr(_ATTR)
    usable = pattern is not None and _module.get() is not None
    comm = A.getComm()
    if comm.getSize() > 1:
        usable = bool(comm.tompi4py().allreduce(usable, op=MPI.LAND))
    return COOValues(pattern, _state["lib"]) if usable else None
