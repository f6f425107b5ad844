r"""The null space of a hierarchical enrichment, and its exact removal.

If the enrichment reproduces a polynomial q that the FE space contains, the coefficients
:math:`d_I = q(x_I)` give :math:`\sum_I d_I\bar\Phi_I = q - I_h q = 0` (seed eqs. 38, 77): the
enriched system is singular by construction, with one null vector per such monomial and field
component (3 for P1 or Q1 with linear RK in 2D, 4 for Q1 with quadratic RK).

The null vectors are known in closed form, so they are removed exactly: a set of enrichment dofs
(one per null vector) is chosen by distributed Gaussian elimination with maximal pivots on the
matrix Z of null vectors, and these dofs are fixed to zero. The sub-matrix of Z on the chosen dofs
is invertible, so the constrained space contains no null vector and the computed function is the
same as with any other choice: the constraint only fixes the representation.
"""

from __future__ import annotations

from dataclasses import dataclass

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

__all__ = ["NullSpace", "select_pivots"]


@dataclass
class NullSpace:
    """Closed-form null space of the enrichment block.

    Attributes:
        vectors: (n_enr_local_unrolled, m) null vectors on the local (owned + ghost) enrichment
            dofs, unrolled with the block size.
        pivots_global: (m,) global enrichment dofs (unrolled, enrichment numbering) fixed to 0.
        pivots_local: local enrichment dofs (unrolled) of the pivots present on this rank.
    """

    vectors: npt.NDArray[np.float64]
    pivots_global: npt.NDArray[np.int64]
    pivots_local: npt.NDArray[np.int32]

    @property
    def dimension(self) -> int:
        """Number of null vectors removed."""
        return int(self.vectors.shape[1])


def select_pivots(
    comm: MPI.Comm,
    Z_owned: npt.NDArray[np.float64],
    global_offset: int,
    keys: npt.NDArray[np.float64] | None = None,
    rtol: float = 1e-8,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Choose rows of a row-distributed matrix forming a well-conditioned square sub-matrix.

    Gaussian elimination with complete pivoting, distributed over rows: at every step each rank
    proposes its entry of largest magnitude among the remaining columns, the proposals (one
    small tuple per rank) are all-gathered and the same winner is picked everywhere; its row
    is broadcast and eliminated from the other columns. Only m rows of length m travel.

    Ties (equal magnitudes to 1e-9, e.g. the constant polynomial) are broken by ``keys`` (e.g.
    the coordinates of the function, then its component), so the chosen rows do not depend on
    the partition or the numbering.

    Args:
        comm: Communicator.
        Z_owned: (n_owned, m) owned rows.
        global_offset: Global index of the first owned row.
        keys: (n_owned, nk) tie-breaking keys, smaller first (default: the global row index).
        rtol: Pivots below ``rtol`` times the first pivot end the elimination (the columns are
            linearly dependent on the remaining ones).

    Returns:
        Global row indices of the pivots and the indices of the columns they eliminate
        (independent columns; fewer than m if Z is rank deficient).
    """
    Z = np.array(Z_owned, dtype=np.float64, copy=True)
    n, m = Z.shape
    if keys is None:
        keys = (global_offset + np.arange(n, dtype=np.float64))[:, None]
    keys = np.asarray(keys, dtype=np.float64)
    keys = keys.reshape(n, keys.shape[-1] if keys.ndim > 1 else -1)  # n = 0 on a rank: fine
    scale = comm.allreduce(float(np.abs(Z).max(initial=0.0)), op=MPI.MAX)
    free = np.ones(m, dtype=bool)
    rows, cols = [], []
    first = None
    for _ in range(m):
        prop = None
        if n:
            A = np.abs(Z[:, free])
            q = np.round(A / max(scale, 1e-300), 9)
            best = q.max()
            ii, jj = np.nonzero(q == best)
            fc = np.flatnonzero(free)[jj]
            order = np.lexsort((fc, *keys[ii].T[::-1]))
            i, j = int(ii[order[0]]), int(fc[order[0]])
            prop = (float(best), tuple(keys[i]), j, comm.rank, i)
        props = [p for p in comm.allgather(prop) if p is not None]
        if not props:
            break
        best = max(p[0] for p in props)
        win = min((p for p in props if p[0] == best), key=lambda p: (p[1], p[2]))
        val, _, j, owner, i = win
        if first is None:
            first = val
        if val <= rtol * max(first, 1e-300):
            break
        msg = (int(global_offset + i), Z[i].copy()) if comm.rank == owner else None
        gi, row = comm.bcast(msg, root=owner)
        rows.append(gi)
        cols.append(j)
        # eliminate column j's contribution from the other free columns
        factor = row / row[j]
        factor[j] = 0.0
        Z -= np.outer(Z[:, j], factor)
        free[j] = False
    return np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)
