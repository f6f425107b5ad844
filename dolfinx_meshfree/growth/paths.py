"""Comparing crack paths: the Hausdorff distance of two polylines."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["path_distance"]


def path_distance(a: npt.ArrayLike, b: npt.ArrayLike, samples: int = 400) -> float:
    r"""Hausdorff distance of two polylines ``(n, 2)`` and ``(m, 2)``.

    .. math::
        d(a, b) = \max\big(\max_{x\in a}\min_{y\in b}|x - y|,\;
                           \max_{y\in b}\min_{x\in a}|x - y|\big),

    evaluated on ``samples`` points equally spaced in arc length along each polyline (the
    vertices of two growth runs with different increments do not correspond). Used to compare
    the paths of two criteria or two increments.
    """

    def sample(P):
        P = np.asarray(P, dtype=np.float64)
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        q = np.linspace(0.0, s[-1], samples)
        return np.c_[np.interp(q, s, P[:, 0]), np.interp(q, s, P[:, 1])]

    A, B = sample(a), sample(b)
    D = np.linalg.norm(A[:, None] - B[None], axis=2)
    return float(max(D.min(axis=1).max(), D.min(axis=0).max()))
