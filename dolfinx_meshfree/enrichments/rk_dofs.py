"""Which halo particles meet which cells, which become dofs, and their parallel numbering.

The dofs of an RK enrichment are the particles that the reproduction in a fully enriched cell
needs (seed eq. 44); particles on ``singular_facets`` get the singular window (seed eq. 73).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from ..geometry import _is_affine, cell_node_coordinates, simplex_squared_distance
from ..rk.compiled import get_backend
from ..rk.neighbours import simplex_candidates
from ..rk.particles import Halo
from ..rk.shape_functions import RKShapeFunctions, SingularMomentMatrixError

__all__ = [
    "candidate_tables",
    "cell_candidates",
    "filter_by_distance",
    "number_dofs",
    "singular_flags",
    "support_distances",
    "used_particles",
]

_TAG = 7302


def _particle_map(comm, halo: Halo, n_own: int) -> dolfinx.cpp.common.IndexMap:
    """Index map of the halo particles (owned, then the halo copies of other ranks' ones)."""
    ghosts = np.asarray(halo.global_index[n_own:], dtype=np.int64)
    owners = np.asarray(halo.owner[n_own:], dtype=np.int32)
    return dolfinx.cpp.common.IndexMap(comm, n_own, ghosts, owners, _TAG)


def singular_flags(
    msh: dolfinx.mesh.Mesh,
    halo: Halo,
    n_own: int,
    x: npt.NDArray[np.float64],
    support: float,
    facets: npt.NDArray[np.int32] | None,
) -> tuple[npt.NDArray[np.bool_] | None, int]:
    """Flag the particles (local and halo) on ``facets``, consistently on all ranks (eq. 73).

    A particle is on a facet if its distance to it is below 1e-10 of its spacing. Each rank
    tests its own facets; the flags are OR-ed on the owner (reverse scatter, add) and sent
    back to every rank holding the particle (forward scatter) through the particle map.

    Args:
        msh: The mesh.
        halo: The halo particles, ``n_own`` of them owned; ``x`` their coordinates.
        n_own: Number of owned particles.
        x: Particle coordinates (npart, gdim).
        support: Support radius in particle spacings (the radii of ``halo`` over it).
        facets: The local facets of the Dirichlet boundary, or None.

    Returns:
        Boolean flags over ``x`` (None without ``facets``) and the global number of flagged
        particles.

    Raises:
        ValueError: If no particle (on any rank) lies on the facets.
    """
    if facets is None:
        return None, 0
    comm = msh.comm
    fdim, gdim = msh.topology.dim - 1, msh.geometry.dim
    npart = len(x)
    tol = 1e-10 * np.asarray(halo.radii, dtype=np.float64) / support
    flag = np.zeros(npart)
    msh.topology.create_connectivity(fdim, 0)
    if len(facets) and npart:
        tree = dolfinx.geometry.bb_tree(
            msh, fdim, padding=float(tol.max()), entities=facets
        )
        p3 = np.zeros((npart, 3))
        p3[:, :gdim] = x
        coll = dolfinx.geometry.compute_collisions_points(tree, p3)
        rows = np.repeat(np.arange(npart), np.diff(coll.offsets))
        if len(rows):
            ent = np.asarray(coll.array, dtype=np.int32)
            d2 = dolfinx.geometry.squared_distance(msh, fdim, ent, p3[rows])
            flag[rows[d2 < tol[rows] ** 2]] = 1.0
    vec = dolfinx.la.vector(_particle_map(comm, halo, n_own), 1)
    vec.array[:] = flag
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    vec.array[:n_own] = vec.array[:n_own] > 0.0
    vec.scatter_forward()
    out = vec.array[:npart] > 0.0
    num = int(comm.allreduce(int(out[:n_own].sum())))
    if num == 0:
        raise ValueError(
            f"singular_facets ({comm.allreduce(len(facets))} facets) were given, but no "
            "particle lies on them (distance < 1e-10 spacings): the boundary singular "
            "kernel needs particles on the Dirichlet boundary. Jittered lattices move the "
            "boundary particles off it: sprinkle with jitter=0, or build the cloud with "
            "`Particles.from_points` including points on the boundary."
        )
    return out, num


def support_distances(
    msh: dolfinx.mesh.Mesh,
    x: npt.NDArray[np.float64],
    cells: npt.NDArray[np.int32],
    cand: npt.NDArray[np.int64],
    exact: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.float64]:
    """Squared distances (nc, k) from each candidate particle to the cell (inf if padded).

    ``exact`` (nc, k), optional: only these pairs get the exact distance; the others keep inf.
    """
    d2 = np.full(cand.shape, np.inf)
    rows, cols = np.nonzero((cand >= 0) if exact is None else (cand >= 0) & exact)
    if len(rows) == 0:
        return d2
    p = np.zeros((len(rows), 3))
    p[:, : x.shape[1]] = x[cand[rows, cols]]
    if _is_affine(msh) and msh.topology.dim >= 2:  # exact (dolfinx's GJK overestimates)
        d2[rows, cols] = simplex_squared_distance(msh, cells[rows], p)
    else:
        d2[rows, cols] = dolfinx.geometry.squared_distance(
            msh, msh.topology.dim, cells[rows].astype(np.int32), p
        )
    return d2


def _squared_norm(d: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Squared Euclidean norm over the last (short: 1-3 components) axis."""
    out = d[..., 0] * d[..., 0]
    for i in range(1, d.shape[-1]):
        out += d[..., i] * d[..., i]
    return out


def filter_by_distance(
    msh: dolfinx.mesh.Mesh,
    rk: RKShapeFunctions | None,
    x: npt.NDArray[np.float64],
    shape: str,
    cells: npt.NDArray[np.int32],
    cand: npt.NDArray[np.int64],
) -> npt.NDArray[np.int64]:
    """Drop candidates whose support ball does not meet the cell (exact point-cell distance)."""
    if cand.size == 0 or rk is None:
        return cand
    radii = rk.radii[np.maximum(cand, 0)]
    if shape == "tensor":
        radii = radii * np.sqrt(x.shape[1])
    # a sure answer from the distance d_c to the centroid c and the cell's radius R about it
    # (d_c < r: the ball holds c; d_c - R >= r: it misses the cell) or from the nodes (one
    # inside the ball: it meets the cell); the rest exactly
    v = cell_node_coordinates(msh, cells)[:, :, : x.shape[1]]
    c = v.mean(axis=1)
    R = np.sqrt(_squared_norm(v - c[:, None]).max(axis=1))
    xc = x[np.maximum(cand, 0)]
    dc = np.sqrt(_squared_norm(xc - c[:, None]))
    sure_out = dc - R[:, None] >= radii * (1.0 + 1e-12)
    sure_in = dc < radii
    r2 = radii**2
    for j in range(v.shape[1]):  # the cell's nodes (3 or 4): a short loop over arrays
        sure_in |= _squared_norm(xc - v[:, None, j]) < r2
    d2 = support_distances(msh, x, cells, cand, exact=~(sure_in | sure_out))
    keep = sure_in | (~sure_out & (d2 < radii**2))
    return np.where((cand >= 0) & keep, cand, -1)


def cell_candidates(
    msh: dolfinx.mesh.Mesh,
    rk: RKShapeFunctions | None,
    x: npt.NDArray[np.float64],
    shape: str,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """The owned cells, their centroids and the particles whose support meets each of them.

    Returns:
        ``owned`` (ncells,), ``centres`` (ncells, gdim) and the candidates (ncells, k), -1
        padded.
    """
    tdim, gdim = msh.topology.dim, msh.geometry.dim
    ncells = msh.topology.index_map(tdim).size_local
    owned = np.arange(ncells, dtype=np.int32)
    gx = msh.geometry.x
    cell_nodes = msh.geometry.dofmaps[0][:ncells]
    centres = gx[cell_nodes].mean(axis=1)[:, :gdim]
    reach = np.linalg.norm(gx[cell_nodes][..., :gdim] - centres[:, None], axis=2).max(axis=1)
    if rk is not None and ncells and _is_affine(msh) and get_backend() != "numpy":
        rho = rk.radii * (np.sqrt(x.shape[1]) if shape == "tensor" else 1.0)
        cand = simplex_candidates(gx[cell_nodes][..., :gdim], x, rho)
        if cand is not None:
            return owned, centres, cand
    if rk is not None and ncells:
        cand = rk.candidates(centres, reach)
    else:
        cand = -np.ones((ncells, 1), dtype=np.int64)
    # exact test: the support ball meets the cell
    cand = filter_by_distance(msh, rk, x, shape, owned, cand)
    return owned, centres, cand


def used_particles(
    rk: RKShapeFunctions,
    x: npt.NDArray[np.float64],
    V1: fem.FunctionSpace,
    d1: npt.NDArray[np.int32],
    r: npt.NDArray[np.float64],
    cand: npt.NDArray[np.int64],
    active: npt.NDArray[np.bool_],
    full: npt.NDArray[np.bool_],
) -> npt.NDArray[np.float64]:
    """1.0 at the halo particles this rank sees as dofs, else 0.0 (OR them over ranks).

    The dofs are the particles whose support meets a fully enriched cell (on any rank): these
    are all the functions the reproduction in such a cell needs (eq. 44). A particle touching
    only blend cells is scaled by a small ramp there, nearly zero, and would leave a
    (near-)singular row; it is not a dof, but it stays in the moment matrices, so the RK
    functions of the others do not change.
    """
    gdim = x.shape[1]
    used = np.zeros(len(x), dtype=np.float64)
    used[cand[(cand >= 0) & full[:, None]]] = 1.0
    # ... and, for thin clouds without fully enriched cells, the particles whose support
    # holds a vertex where the ramp is 1 (in the blend cells: a full cell's candidates are
    # all in already)
    ac = np.flatnonzero(active & ~full)
    if len(ac):
        xv = V1.tabulate_dof_coordinates()[d1[ac], :gdim]
        ca = cand[ac]
        xp = x[np.maximum(ca, 0)]
        d2v = _squared_norm(xp[:, :, None, :] - xv[:, None, :, :])
        hit = (d2v < rk.radii[np.maximum(ca, 0)][..., None] ** 2) & (r[d1[ac]] > 0)[
            :, None, :
        ]
        sel = (ca >= 0) & hit.any(axis=2)
        used[ca[sel]] = 1.0
    return used


def number_dofs(
    comm,
    halo: Halo,
    n_own: int,
    used: npt.NDArray[np.float64],
    act_cand: npt.NDArray[np.int64],
    order: int,
    support: float,
    gdim: int,
) -> tuple[dolfinx.cpp.common.IndexMap, npt.NDArray[np.int64], npt.NDArray[np.int64], int]:
    """Number the dofs: the particles ``used`` on any rank, owned by the particle's owner.

    Ghosts are the dofs of other ranks in the candidates ``act_cand`` of the active cells.

    Returns:
        The index map of the dofs, the map from halo particle (and a last padding entry) to
        local dof (-1: not a dof), the halo particle of every local dof (owned then ghost)
        and the number of owned dofs.

    Raises:
        SingularMomentMatrixError: If no particle is a dof on any rank.
    """
    owners = np.asarray(halo.owner[n_own:], dtype=np.int32)
    vec = dolfinx.la.vector(_particle_map(comm, halo, n_own), 1)
    vec.array[:] = used
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    vec.array[:n_own] = vec.array[:n_own] > 0.0
    vec.scatter_forward()
    alive = vec.array > 0.0
    keep_own = alive[:n_own]
    n_new = int(keep_own.sum())
    if comm.allreduce(n_new) == 0:
        raise SingularMomentMatrixError(
            "No RK particle reaches a fully enriched cell: the particle cloud is too small "
            f"for order {order} with support {support} spacings. Sprinkle over a "
            "larger region, increase `support`, or lower `order`.",
            np.zeros((0, gdim)), np.zeros(0, np.int64), np.zeros(0),
        )
    off = comm.exscan(n_new) if comm.size > 1 else 0
    off = 0 if off is None else off
    newg = -np.ones(n_own, dtype=np.float64)
    newg[keep_own] = off + np.arange(n_new)
    vec.array[:n_own] = newg
    vec.scatter_forward()
    new_global = vec.array.copy()
    npart = len(used)
    in_use = np.zeros(npart, dtype=bool)
    in_use[act_cand[act_cand >= 0]] = True
    keep_ghost = in_use[n_own:] & (new_global[n_own:] >= 0)
    index_map = dolfinx.cpp.common.IndexMap(
        comm, n_new,
        new_global[n_own:][keep_ghost].astype(np.int64), owners[keep_ghost], _TAG,
    )
    old_to_new = -np.ones(npart + 1, dtype=np.int64)  # last entry: padding -1
    old_own = np.flatnonzero(keep_own)
    old_to_new[old_own] = np.arange(n_new)
    old_gh = n_own + np.flatnonzero(keep_ghost)
    old_to_new[old_gh] = n_new + np.arange(len(old_gh))
    local_to_halo = np.concatenate([old_own, old_gh]).astype(np.int64)
    return index_map, old_to_new, local_to_halo, n_new


def candidate_tables(
    act_cand: npt.NDArray[np.int64], old_to_new: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int32]]:
    """Candidate tables on the active cells: halo particles (nc, k) and their dofs (nc, k).

    Every candidate enters the moment matrix; the particles that are not dofs have dof -1
    (tabulated, then ignored). Candidates are packed to the left, -1 padded to the widest cell.
    """
    ac = act_cand.copy()
    order = np.argsort(ac < 0, axis=1, kind="stable")
    ac = np.take_along_axis(ac, order, axis=1)
    k = max(int((ac >= 0).sum(axis=1).max(initial=0)), 1)
    ac = ac[:, :k]
    return ac, old_to_new[np.where(ac >= 0, ac, -1)].astype(np.int32)
