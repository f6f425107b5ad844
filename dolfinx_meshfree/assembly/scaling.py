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

from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

__all__ = ["block_scaling", "condition_estimate"]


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
    comm = A.getComm()
    n_own = A.getLocalSize()[0]
    ne = n_own - n_fe
    groups = np.asarray(groups, dtype=np.int64)
    rows_t, cols_t, vals_t = [np.arange(n_fe)], [np.arange(n_fe)], [np.ones(n_fe)]
    if ne:
        ids, inv = np.unique(groups, return_inverse=True)
        size = np.bincount(inv)
        g = int(size.max())
        order = np.argsort(inv, kind="stable")
        start = np.concatenate([[0], np.cumsum(size)])
        pos = np.empty(ne, dtype=np.int64)
        pos[order] = np.arange(ne) - np.repeat(start[:-1], size)
        # diagonal blocks from the local CSR rows of A
        ai, aj, av = A.getValuesCSR()
        ai = np.asarray(ai)
        aj = np.asarray(aj, dtype=np.int64) - offset
        row = np.repeat(np.arange(n_own), np.diff(ai))
        sel = (row >= n_fe) & (aj >= n_fe) & (aj < n_own)
        r, c, v = row[sel] - n_fe, aj[sel] - n_fe, np.asarray(av)[sel]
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
        # scatter the group blocks to (row, col) of the enrichment rows
        local = np.full((len(ids), g), -1, dtype=np.int64)
        local[inv, pos] = np.arange(ne)
        ii = np.repeat(local[:, :, None], g, axis=2)
        jj = np.repeat(local[:, None, :], g, axis=1)
        ok = (ii >= 0) & (jj >= 0)
        rows_t.append(n_fe + ii[ok])
        cols_t.append(n_fe + jj[ok])
        vals_t.append(Tg[ok])
    I = (offset + np.concatenate(rows_t)).astype(PETSc.IntType)
    J = (offset + np.concatenate(cols_t)).astype(PETSc.IntType)
    T = PETSc.Mat().create(comm=comm)
    T.setSizes(A.getSizes())
    T.setType("aij")
    T.setPreallocationCOO(I, J)
    T.setValuesCOO(np.concatenate(vals_t), addv=PETSc.InsertMode.INSERT_VALUES)
    T.assemble()
    return T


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
