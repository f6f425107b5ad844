"""Array helpers shared by every floor of the package (floor 0: imports numpy only)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["unique"]


def unique(a: npt.ArrayLike) -> npt.NDArray:
    """The sorted distinct values of ``a`` (flattened), as ``np.unique(a)``.

    By sorting: NumPy 2.5's ``np.unique`` without ``return_*`` arguments takes a hash-table
    path that was measured 10-50x slower on the integer keys of this package (sparsity keys,
    cell and dof indices: 0.86 s against 0.02 s for 6e5 keys below 4e8 on this machine).
    """
    s = np.sort(np.asarray(a).ravel())
    if len(s) == 0:
        return s
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]
