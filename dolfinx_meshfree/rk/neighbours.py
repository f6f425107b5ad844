r"""Neighbour search on the particle cloud: which supports reach a point or a cell.

The candidate lists of the RK sums over :math:`I` (Li & Liu 2002, eqs. (29)-(31)): a dual-tree
search with the largest support, then the exact test of each particle's support; the
particles whose support ball meets each cell of an affine simplex mesh, by a compiled bucket
search with the exact point-simplex distance (``neighbour_kernels.c``); and the median particle
spacing used in diagnostics.
"""

from __future__ import annotations

import pathlib

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_array
from scipy.spatial import cKDTree

from ..jit import LazyModule

__all__ = ["find_candidates", "median_spacing", "simplex_candidates"]

_SOURCE = pathlib.Path(__file__).with_name("neighbour_kernels.c")
_CDEF = """
int64_t nb_cell_candidates(int64_t nc, int32_t nv, int32_t gd, const double *V, int64_t N,
                           const double *X, const double *rho, int64_t cap, int64_t *count,
                           int64_t *flat);
"""
_module = LazyModule("_dmf_nb_", _SOURCE, _CDEF)


def find_candidates(
    tree: cKDTree,
    radii: npt.NDArray[np.float64],
    reach_factor: float,
    amax: float,
    centres: npt.ArrayLike,
    reach: npt.ArrayLike = 0.0,
) -> npt.NDArray[np.int64]:
    r"""Particles whose support may reach within ``reach`` of each centre.

    Returns every particle :math:`I` with :math:`|c - x_I| < \rho_I + \text{reach}`,
    :math:`\rho_I` = ``reach_factor`` :math:`a_I` (1 for the circular support, :math:`\sqrt{d}`,
    the circumradius of the box, for the tensor one).

    Args:
        tree: Tree of the particle positions.
        radii: Support radii :math:`a_I` ``(N,)``.
        reach_factor: Radius of the ball containing a support, in units of :math:`a_I`.
        amax: ``reach_factor * radii.max()``.
        centres: Centres, shape ``(G, d)``.
        reach: Extra distance per centre, scalar or ``(G,)``.

    Returns:
        ``(G, k)`` int64 particle indices, rows padded with -1, ``k`` the largest row count.
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, tree.m)
    g = c.shape[0]
    reach_arr = np.broadcast_to(np.asarray(reach, dtype=np.float64), (g,))
    if g == 0:
        return np.full((0, 0), -1, dtype=np.int64)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(reach_arr))):
        raise ValueError("centres/reach contain non-finite values")
    # Dual-tree search (centres vs particles) with the largest radius, then an exact filter.
    # Measured faster than query_ball_point + list flattening (2D: 1.5 vs 2.5 µs/point).
    ctree = cKDTree(c, balanced_tree=False, compact_nodes=False)
    pairs = ctree.sparse_distance_matrix(
        tree, float(reach_arr.max()) + amax, output_type="ndarray"
    )
    row = pairs["i"]
    flat = pairs["j"]
    keep = pairs["v"] < reach_factor * radii[flat] + reach_arr[row]
    # group by centre (O(nnz) counting sort inside the CSR conversion)
    grouped = csr_array(
        (np.ones(int(keep.sum()), dtype=np.int8), (row[keep], flat[keep])),
        shape=(g, radii.shape[0]),
    )
    flat = grouped.indices.astype(np.int64, copy=False)
    counts = np.diff(grouped.indptr)
    row = np.repeat(np.arange(g), counts)
    kmax = int(counts.max()) if counts.size else 0
    starts = np.cumsum(counts) - counts
    pos = np.arange(row.size) - np.repeat(starts, counts)
    out = np.full((g, kmax), -1, dtype=np.int64)
    out[row, pos] = flat
    return out


def median_spacing(tree: cKDTree, points: npt.NDArray[np.float64]) -> float:
    """Median nearest-neighbour distance of ``points`` (the data of ``tree``); nan if < 2."""
    if points.shape[0] < 2:
        return float("nan")
    dist, _ = tree.query(points, k=2)
    return float(np.median(dist[:, 1]))


def simplex_candidates(
    vertices: npt.NDArray[np.float64], points: npt.NDArray[np.float64],
    rho: npt.NDArray[np.float64],
) -> npt.NDArray[np.int64] | None:
    r"""Particles whose ball meets each affine simplex: :math:`\mathrm{dist}(x_I, T)^2 < \rho_I^2`.

    The compiled equivalent of :func:`find_candidates` on the cells followed by the exact
    filter of :func:`~dolfinx_meshfree.enrichments.rk_dofs.filter_by_distance` (the same
    point-simplex distance; ``tests/test_geometry.py`` compares them), in one pass over a bucket
    grid of the particles: measured about 5x faster than the two together (P1 mesh n = 48,
    quadratic RK, support 2.5: 26-28 ms -> 5.8 ms).

    Args:
        vertices: The cells' vertices ``(nc, nv, gdim)``: intervals, triangles or tetrahedra.
        points: Particles ``(N, gdim)``.
        rho: Radii of the balls containing the supports ``(N,)``.

    Returns:
        ``(nc, k)`` ascending particle indices per cell, -1 padded; None without the
        compiled module (no C compiler).
    """
    lib = _module.get()
    if lib is None:
        return None
    nc, nv, gd = vertices.shape
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    X = np.ascontiguousarray(points[:, :gd], dtype=np.float64)
    r = np.ascontiguousarray(rho, dtype=np.float64)
    count = np.zeros(nc, dtype=np.int64)
    cap = max(64 * nc, 1)
    ffi = lib.ffi
    while True:
        flat = np.empty(cap, dtype=np.int64)
        total = lib.lib.nb_cell_candidates(
            nc, nv, gd, ffi.from_buffer("double[]", V), len(X), ffi.from_buffer("double[]", X),
            ffi.from_buffer("double[]", r), cap, ffi.from_buffer("int64_t[]", count),
            ffi.from_buffer("int64_t[]", flat))
        if total < 0:
            raise MemoryError("the compiled neighbour search ran out of memory")
        if total <= cap:
            break
        cap = int(total)
    kmax = int(count.max()) if nc else 0
    out = np.full((nc, max(kmax, 1)), -1, dtype=np.int64)
    rows = np.repeat(np.arange(nc), count)
    starts = np.cumsum(count) - count
    out[rows, np.arange(total) - np.repeat(starts, count)] = flat[:total]
    return out
