r"""Block scaling of enrichment dofs (Béchet et al. 2005) and condition estimates.

Enrichment functions attached to one node (the four branch functions x components of a
crack-tip node, the Heaviside function of a node whose support is barely cut) are nearly
linearly dependent on each other and on the FE functions, which makes the system very
ill-conditioned (geometric tip zones: condition numbers above 1e12). The remedy of Béchet,
Minnebo, Moës & Burgardt (IJNME 64, 2005) is a change of variables per node group: with
:math:`A_{gg} = L_g L_g^T` the Cholesky factor of the diagonal block of a group of enrichment
dofs, the scaled unknowns :math:`\tilde d_g = L_g^T d_g` give

.. math::
    \tilde A = T^T A T,\qquad T = \operatorname{diag}(I_{FE}, L_{g_1}^{-T}, L_{g_2}^{-T}, \dots),

whose enrichment diagonal blocks are identities. The FE block (dolfinx's matrix) is unchanged;
the solution is recovered as :math:`x = T \tilde x`.
"""

from __future__ import annotations

import pathlib

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

from ..jit import LazyModule

__all__ = ["block_scaled_system", "block_scaling", "condition_estimate"]

_CDEF = """
int64_t bs_scaled_values(int64_t n_own, int64_t n_fe, int64_t offset, int64_t below,
                         int64_t n_gs, const int64_t *gs, int32_t g, const int32_t *ai,
                         const int32_t *aj, const double *av, const int64_t *mkey,
                         const double *tcol, int64_t *scratch, int64_t *ck, double *at,
                         double *out);
"""
#: The compiled module of ``scaling_kernels.c`` (the values of T^T A T on A's pattern).
kernels = LazyModule("_dmf_scaling_", pathlib.Path(__file__).with_name("scaling_kernels.c"),
                     _CDEF)


def block_scaling(
    A: PETSc.Mat, offset: int, n_fe: int, groups: npt.NDArray[np.int64]
) -> PETSc.Mat:
    """The block-diagonal change of variables T of Béchet's preconditioner.

    Args:
        A: Assembled monolithic matrix (rows owned here: ``[offset, offset + n_fe + n_enr)``).
        offset: First global row owned by this rank.
        n_fe: Owned (unrolled) FE rows on this rank; they get the identity.
        groups: (n_enr_owned,) group id of every owned enrichment row (rows of one group are
            scaled together; group ids are local to the rank).

    Returns:
        T (AIJ, same layout as A). Groups whose diagonal block is not positive definite (a
        non-symmetric form) fall back to the Jacobi scaling of that group.
    """
    ai, aj, av = A.getValuesCSR()
    rows, blocks = _group_blocks(ai, aj, av, offset, n_fe, groups)
    return _t_matrix(A, offset, n_fe, rows, blocks)


def block_scaled_system(
    A: PETSc.Mat,
    offset: int,
    n_fe: int,
    groups: npt.NDArray[np.int64],
) -> tuple[PETSc.Mat, PETSc.Mat]:
    r"""T (:func:`block_scaling`) and the scaled operator :math:`\tilde A = T^T A T`.

    T is the identity but on the enrichment groups, whose rows and columns of A are full
    blocks (the dofs of a group share their support), so :math:`T^T A T` has the pattern of
    A: its values are computed on A's local CSR rows by a compiled kernel
    (``scaling_kernels.c``) that touches only the entries in a group's rows or columns, after
    one scatter that gives each rank the T blocks of its off-rank columns. Where that
    pattern does not hold on some rank, or no C compiler is there, every rank uses
    ``MatPtAP`` instead (the same values). Measured on the P2 edge crack (best of 5): n = 41,
    31.7k dofs and 1.2M entries, 26 ms for T and T^T A T against 53 ms with ``MatPtAP``;
    n = 81, 122k dofs, 98 ms against 229 ms.

    Args:
        A: Assembled monolithic matrix, as in :func:`block_scaling`.
        offset: First global row owned by this rank.
        n_fe: Owned (unrolled) FE rows on this rank.
        groups: (n_enr_owned,) rank-local group id of every owned enrichment row.

    Returns:
        ``(T, T^T A T)``, both AIJ with A's row layout.
    """
    comm = A.getComm()
    ai, aj, av = A.getValuesCSR()
    rows, blocks = _group_blocks(ai, aj, av, offset, n_fe, groups)
    T = _t_matrix(A, offset, n_fe, rows, blocks)
    usable = kernels.get() is not None and np.dtype(PETSc.IntType) == np.int32
    if comm.getSize() > 1:  # (collective: _scaled_values scatters)
        usable = comm.tompi4py().allreduce(usable, op=MPI.LAND)
    vals = _scaled_values(comm, ai, aj, av, offset, n_fe, rows, blocks) if usable else None
    failed = vals is None
    if comm.getSize() > 1:
        failed = comm.tompi4py().allreduce(failed, op=MPI.LOR)
    if failed:
        return T, A.PtAP(T)
    return T, PETSc.Mat().createAIJ(A.getSizes(), csr=(ai, aj, vals), comm=comm)


def _group_blocks(ai, aj, av, offset: int, n_fe: int, groups: npt.NDArray[np.int64]):
    """The local rows of every group (``(ng, g)``, -1 padded) and its block of T (``L^{-T}``)."""
    n_own = len(ai) - 1
    ne = n_own - n_fe
    groups = np.asarray(groups, dtype=np.int64)
    if not ne:
        return np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1, 1))
    ids, inv = np.unique(groups, return_inverse=True)
    size = np.bincount(inv)
    g = int(size.max())
    order = np.argsort(inv, kind="stable")
    start = np.concatenate([[0], np.cumsum(size)])
    pos = np.empty(ne, dtype=np.int64)
    pos[order] = np.arange(ne) - np.repeat(start[:-1], size)
    # diagonal blocks from the local CSR rows of A (the enrichment rows only)
    ai = np.asarray(ai)
    r0 = int(ai[n_fe])
    row = np.repeat(np.arange(ne), np.diff(ai[n_fe:]))
    aj = np.asarray(aj[r0:], dtype=np.int64) - offset - n_fe
    sel = (aj >= 0) & (aj < ne)
    r, c, v = row[sel], aj[sel], np.asarray(av[r0:])[sel]
    same = inv[r] == inv[c]
    B = np.zeros((len(ids), g, g))
    B[inv[r[same]], pos[r[same]], pos[c[same]]] = v[same]
    pad = np.arange(g)[None, :] >= size[:, None]
    B[pad[:, :, None] & np.eye(g, dtype=bool)[None]] = 1.0
    B = 0.5 * (B + np.swapaxes(B, 1, 2))
    Tg = np.zeros_like(B)
    try:
        L = np.linalg.cholesky(B)
        Tg[:] = np.swapaxes(np.linalg.inv(L), 1, 2)  # L^{-T}
    except np.linalg.LinAlgError:
        d = np.abs(np.diagonal(B, axis1=1, axis2=2))
        Tg[:, np.arange(g), np.arange(g)] = 1.0 / np.sqrt(np.where(d > 0, d, 1.0))
    rows = np.full((len(ids), g), -1, dtype=np.int64)
    rows[inv, pos] = n_fe + np.arange(ne)
    return rows, Tg


def _t_matrix(A: PETSc.Mat, offset: int, n_fe: int, rows, blocks) -> PETSc.Mat:
    """T as an AIJ matrix: the identity on the FE rows, the group blocks on the others."""
    g = rows.shape[1]
    ii = np.repeat(rows[:, :, None], g, axis=2)
    jj = np.repeat(rows[:, None, :], g, axis=1)
    ok = (ii >= 0) & (jj >= 0)
    I = (offset + np.concatenate([np.arange(n_fe), ii[ok]])).astype(PETSc.IntType)
    J = (offset + np.concatenate([np.arange(n_fe), jj[ok]])).astype(PETSc.IntType)
    T = PETSc.Mat().create(comm=A.getComm())
    T.setSizes(A.getSizes())
    T.setType("aij")
    T.setPreallocationCOO(I, J)
    T.setValuesCOO(np.concatenate([np.ones(n_fe), blocks[ok]]),
                   addv=PETSc.InsertMode.INSERT_VALUES)
    T.assemble()
    return T


def _scaled_values(comm, ai, aj, av, offset: int, n_fe: int, rows, blocks):
    """The values of :math:`T^T A T` on A's local CSR pattern (``scaling_kernels.c``), or None.

    None: a group member that is no column of the local rows, or the kernel found the pattern
    not as it assumes. Collective (every rank calls it, with the kernel built and 32-bit PETSc
    indices: :func:`block_scaled_system` checks).
    """
    lib = kernels.get()
    n_own = len(ai) - 1
    g = rows.shape[1]
    if comm.getSize() > 1:  # one group width on every rank (the scatter's block size)
        g = comm.tompi4py().allreduce(g, op=MPI.MAX)
        rows = np.pad(rows, ((0, 0), (0, g - rows.shape[1])), constant_values=-1)
        blocks = np.pad(blocks, ((0, 0), (0, g - blocks.shape[1]), (0, g - blocks.shape[2])))
    # the off-rank columns of the local rows (the ghosts of the matrix, not only of the layout:
    # rows assembled on another rank bring its columns), sorted
    gs = np.zeros(0, dtype=np.int64)
    if comm.getSize() > 1:
        gs = np.unique(aj[(aj < offset) | (aj >= offset + n_own)]).astype(np.int64)
    nloc = n_own + len(gs)
    mem = np.full((nloc, g), -1, dtype=np.int64)  # group members (global); -1: none (FE)
    tcol = np.zeros((nloc, g))  # the dof's column of T over its group's members
    grp, p = np.nonzero(rows >= 0)
    mem[rows[grp, p]] = np.where(rows[grp] >= 0, rows[grp] + offset, -1)
    tcol[rows[grp, p]] = blocks[grp, :, p]
    if comm.getSize() > 1:  # the off-rank columns' members and columns of T, from their owners
        nb = 2 * g
        src = PETSc.Vec().createMPI((n_own * nb, PETSc.DECIDE), bsize=nb, comm=comm)
        src.setArray(np.hstack([mem[:n_own].astype(np.float64), tcol[:n_own]]).ravel())
        dst = PETSc.Vec().createSeq(len(gs) * nb, bsize=nb, comm=PETSc.COMM_SELF)
        isf = PETSc.IS().createBlock(nb, gs.astype(PETSc.IntType), comm=PETSc.COMM_SELF)
        sc = PETSc.Scatter().create(src, isf, dst, None)
        sc.scatter(src, dst, addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        gh = dst.getArray(readonly=True).reshape(-1, nb)
        mem[n_own:], tcol[n_own:] = np.rint(gh[:, :g]).astype(np.int64), gh[:, g:]
        for obj in (sc, isf, dst, src):
            obj.destroy()
    # keys: the local columns in their global order (the off-rank ones below, owned, above)
    below = int(np.searchsorted(gs, offset))

    def key(c):  # key of global columns c (-1 stays -1); None if one is not local
        c = np.asarray(c, dtype=np.int64)
        k = c - offset + below
        off = (c >= 0) & ((c < offset) | (c >= offset + n_own))
        if off.any():
            i = np.minimum(np.searchsorted(gs, c[off]), max(len(gs) - 1, 0))
            if len(gs) == 0 or not np.array_equal(gs[i], c[off]):
                return None
            k[off] = np.where(i < below, i, n_own + i)
        k[c < 0] = -1
        return k

    kl = key(np.concatenate([offset + np.arange(n_own), gs]))
    mk = key(mem.ravel())
    if mk is None:
        return None
    mkey = np.full((nloc, g), -1, dtype=np.int64)
    tkey = np.zeros((nloc, g))
    mkey[kl], tkey[kl] = mk.reshape(nloc, g), tcol
    ai = np.ascontiguousarray(ai, dtype=np.int32)
    aj = np.ascontiguousarray(aj, dtype=np.int32)
    av = np.ascontiguousarray(av, dtype=np.float64)
    at, out = np.empty_like(av), np.empty_like(av)
    ck = np.empty(len(av), dtype=np.int64)
    scratch = np.full(nloc, -1, dtype=np.int64)
    ffi = lib.ffi

    def buf(kind, a):
        return ffi.from_buffer(kind, a)

    rc = lib.lib.bs_scaled_values(
        n_own, n_fe, offset, below, len(gs), buf("int64_t[]", gs), g, buf("int32_t[]", ai),
        buf("int32_t[]", aj), buf("double[]", av), buf("int64_t[]", mkey),
        buf("double[]", tkey), buf("int64_t[]", scratch), buf("int64_t[]", ck),
        buf("double[]", at), buf("double[]", out))
    return None if rc else out


def condition_estimate(A: PETSc.Mat, dense_limit: int = 4000) -> float:
    """2-norm condition number of A (exact for small serial matrices, else estimated).

    Small serial matrices use a dense SVD; otherwise the ratio of the extreme Ritz singular
    values of unpreconditioned GMRES (a lower bound).

    Args:
        A: Assembled matrix.
        dense_limit: Largest size for the dense SVD (serial only).
    """
    n = A.getSize()[0]
    comm = A.getComm()
    if comm.getSize() == 1 and n <= dense_limit:  # convert into a new Mat: A stays as it is
        dense = A.convert("dense", PETSc.Mat())
        s = np.linalg.svd(dense.getDenseArray(), compute_uv=False)
        dense.destroy()
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    ksp = PETSc.KSP().create(comm)
    ksp.setOperators(A)
    ksp.setType("gmres")
    ksp.getPC().setType("none")
    ksp.setGMRESRestart(300)
    ksp.setTolerances(rtol=1e-10, max_it=300)
    ksp.setComputeSingularValues(True)
    b = A.createVecLeft()
    b.setRandom()
    x = A.createVecRight()
    ksp.solve(b, x)
    smax, smin = ksp.computeExtremeSingularValues()
    for obj in (ksp, b, x):
        obj.destroy()
    return float(smax / smin) if smin > 0 else float("inf")
