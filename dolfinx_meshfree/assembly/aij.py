r"""The enriched matrix on the plugin's own CSR arrays, its values written in place.

PETSc's COO set-up (``MatSetPreallocationCOO``) sorts the keys it is given and builds its
maps from them; on two ranks it took 55-70 ms per rank for the 1.5M keys of vector P1 +
quadratic RK at n = 64 (one rank, warm: 9-14 ms), the one phase of a solve that grew with the
number of ranks. The block pattern of :mod:`.coo` is already sorted, so here:

* the rows this rank holds as ghosts go once to their owners (``Alltoallv`` of global block
  rows and columns), and each owner merges them into its rows (``coo_kernels.c``), split into
  the diagonal block (owned columns, local index) and the off-diagonal block (global index),
  sorted per row as PETSc keeps them;
* the matrix is created on these arrays (``MatCreateMPIAIJWithSplitArrays``, one rank
  ``MatCreateSeqAIJWithArrays``: PETSc stores the values in the buffer given, no copy), and
  each block entry of the pattern keeps a code of its place there (diagonal or off-diagonal
  block, position), from which every value's position follows;
* per assembly (:meth:`SplitAIJ.set_values`, collective) the buffer is zeroed, the owned rows'
  values are added at their positions, and the ghost rows' values go to their owners
  (``Alltoallv``) to be added there. dolfinx then adds the FE block through
  ``MatSetValuesLocal``, and ``MatAssemblyEnd`` increases the matrix's state (so a KSP
  factors it again).

Measured (vector P1 + quadratic RK, n = 64, 3M entries): ``create_matrix`` on two ranks 94 ->
20 ms; PETSc's part on one rank 58 ms (first call) -> 1-2 ms. The assembly is unchanged.
"""

from __future__ import annotations

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

from .coo import SPLIT_ATTR, BlockPattern, kernels

__all__ = ["SplitAIJ", "available"]

_module = kernels  # (coo_kernels.c: one build for the sums and the split arrays)
_ATTR = SPLIT_ATTR


def available(comm: MPI.Comm) -> bool:
    """Whether every rank can build the matrix here (collective: all ranks take one path)."""
    ok = _module.get() is not None and np.dtype(PETSc.IntType) == np.int32
    return bool(comm.allreduce(ok, op=MPI.LAND)) if comm.size > 1 else ok


def _segments(starts: npt.NDArray[np.int64], lens: npt.NDArray[np.int64]) -> npt.NDArray:
    """The indices ``starts[t] + arange(lens[t])`` of all t, one after the other."""
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    shift = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
    return shift + np.arange(total, dtype=np.int64)


def _ptr(a: npt.NDArray) -> object:
    ffi = _module.get().ffi
    kind = {np.dtype(np.int64): "int64_t[]", np.dtype(np.int32): "int32_t[]",
            np.dtype(np.float64): "double[]"}[a.dtype]
    return ffi.from_buffer(kind, a)


def _exchange(comm: MPI.Comm, send: npt.NDArray, counts: npt.NDArray[np.int64],
              recv_counts: npt.NDArray[np.int64]) -> npt.NDArray:
    """``Alltoallv`` of ``send`` (grouped by destination rank, ``counts`` each)."""
    recv = np.empty(int(recv_counts.sum()), dtype=send.dtype)
    sd = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rd = np.concatenate([[0], np.cumsum(recv_counts)[:-1]])
    comm.Alltoallv([send, (counts, sd)], [recv, (recv_counts, rd)])
    return recv


class SplitAIJ:
    """An AIJ matrix on the plugin's arrays, and where each COO value goes in them.

    Attributes:
        buffer: The matrix's values, [diagonal block | off-diagonal block].
    """

    def __init__(self, pattern: BlockPattern, layout):
        lib = _module.get().lib
        comm = layout.comm
        bs = pattern.bs
        self.comm = comm
        indptr, indices = pattern.indptr, pattern.indices
        m = layout.n_owned // bs
        gblk = np.ascontiguousarray(layout.local_to_global[::bs] // bs)
        lo = layout.offset // bs
        # ghost rows to their owners
        counts = np.diff(indptr)[m:]
        ghost = np.flatnonzero(counts) + m
        offsets = np.array([*comm.allgather(lo), layout.n_global // bs], dtype=np.int64)
        owner = np.searchsorted(offsets, gblk[ghost], side="right") - 1
        order = np.argsort(owner, kind="stable")
        ghost, owner = ghost[order], owner[order]
        gcnt = np.diff(indptr)[ghost]
        nproc = comm.size
        rows_per = np.bincount(owner, minlength=nproc).astype(np.int64)
        ents_per = np.bincount(owner, weights=gcnt, minlength=nproc).astype(np.int64)
        recv_per = np.array(comm.alltoall([(int(a), int(b)) for a, b in zip(rows_per, ents_per)]),
                            dtype=np.int64).reshape(nproc, 2)
        head = np.stack([gblk[ghost], gcnt], axis=1).ravel()
        rhead = _exchange(comm, head, 2 * rows_per, 2 * recv_per[:, 0]).reshape(-1, 2)
        ent = _segments(indptr[ghost], gcnt)
        rcol = _exchange(comm, gblk[indices[ent]], ents_per, recv_per[:, 1])
        rrow_blk = (rhead[:, 0] - lo).astype(np.int64)
        rcnt = rhead[:, 1].astype(np.int64)
        if len(rrow_blk) and (rrow_blk.min() < 0 or rrow_blk.max() >= m):
            raise RuntimeError("a ghost row was sent to a rank that does not own it")
        rrow = np.repeat(rrow_blk, rcnt).astype(np.int32)
        nr, nl = len(rcol), int(indptr[m])
        cap = nl + nr
        dptr, optr = np.empty(m + 1, np.int64), np.empty(m + 1, np.int64)
        dcol, ocol = np.empty(max(cap, 1), np.int32), np.empty(max(cap, 1), np.int64)
        lcode, rcode = np.empty(max(nl, 1), np.int64), np.empty(max(nr, 1), np.int64)
        rc = np.ascontiguousarray(rcol, dtype=np.int64)
        err = lib.aij_merge(m, _ptr(indptr), _ptr(indices), _ptr(gblk),
                            lo, nr, _ptr(rrow), _ptr(rc), _ptr(dptr), _ptr(dcol), _ptr(optr),
                            _ptr(ocol), _ptr(lcode), _ptr(rcode))
        if err:
            raise MemoryError("aij_merge could not allocate its work arrays") if err == -1 \
                else RuntimeError("a matrix row has more than 2^24 - 1 blocks")
        nd, no = int(dptr[m]) * bs * bs, int(optr[m]) * bs * bs
        di, oi = np.empty(m * bs + 1, np.int32), np.empty(m * bs + 1, np.int32)
        dj, oj = np.empty(max(nd, 1), np.int32), np.empty(max(no, 1), np.int32)
        lib.aij_scalar(m, bs, _ptr(dptr), _ptr(dcol), _ptr(optr), _ptr(ocol), _ptr(di),
                       _ptr(dj), _ptr(oi), _ptr(oj))
        self.buffer = np.zeros(nd + no)
        # the rows whose values are added here: the owned ones, then the received ones
        self._own = (np.arange(m, dtype=np.int64), np.diff(indptr[: m + 1]), lcode)
        self._recv = (rrow_blk, rcnt, rcode)
        self._split = (bs, dptr, optr, nd)
        self._send_idx = _segments(indptr[ghost] * bs * bs, gcnt * bs * bs)
        self._send_counts = ents_per * bs * bs
        self._recv_counts = recv_per[:, 1] * bs * bs
        self._csr = (di, dj[:nd], self.buffer[:nd]), (oi, oj[:no], self.buffer[nd:])
        self._layout = layout

    def matrix(self) -> PETSc.Mat:
        """The PETSc matrix on these arrays (it keeps this object: PETSc reads them in place).

        The local-to-global map is the layout's; a new non-zero is an error.
        """
        lay = self._layout
        sizes = ((lay.n_owned, lay.n_global), (lay.n_owned, lay.n_global))
        csr = self._csr if self.comm.size > 1 else self._csr[0]
        A = PETSc.Mat().createAIJWithArrays(sizes, csr, comm=self.comm)
        lg = lay.lgmap()
        A.setLGMap(lg, lg)
        lg.destroy()
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        A.setAttr(_ATTR, self)
        return A

    def set_values(self, values: npt.NDArray[np.float64]) -> None:
        """Replace A's values by the summed COO ``values`` (collective).

        ``MatAssemblyEnd`` must follow (it also increases A's state, so a KSP factors A again).
        """
        buf = self.buffer
        buf.fill(0.0)
        self._add(self._own, values)
        if self.comm.size > 1:
            recv = _exchange(self.comm, values[self._send_idx], self._send_counts,
                             self._recv_counts)
            self._add(self._recv, recv)

    def _add(self, rows: tuple, vals: npt.NDArray[np.float64]) -> None:
        row, cnt, code = rows
        bs, dptr, optr, nd = self._split
        if len(row):
            _module.get().lib.aij_add_rows(
                len(row), _ptr(row), _ptr(cnt), _ptr(code), bs, _ptr(dptr), _ptr(optr), nd,
                _ptr(np.ascontiguousarray(vals)), _ptr(self.buffer))


def split_aij(A: PETSc.Mat) -> SplitAIJ | None:
    """The :class:`SplitAIJ` whose matrix ``A`` is (None: A was made otherwise)."""
    return A.getAttr(_ATTR)
