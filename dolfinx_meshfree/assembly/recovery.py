r"""Dirichlet data better than a P1 interpolant, recovered from its nodal values on straight edges.

A bc written the dolfinx way (``g.interpolate(f); fem.dirichletbc(g, dofs)``) on a P1 space
carries only the nodal values :math:`g(x_i)`. Their linear interpolant is :math:`O(h^2)` away
from g on :math:`\Gamma_D`, and the Nitsche term of a quadratic enrichment inherits that error:
H1 rate ≈ 1.5, L2 ≈ 2 instead of 2 and 3. The nodal values are exact, though, so along a
straight boundary side the Lagrange polynomial through the edge's two nodes and their collinear
neighbours (a cubic inside a side, a quadratic on the edges next to a corner; never across a
corner) is :math:`O(h^3)`–:math:`O(h^4)` accurate, and the optimal rates return
(``tests/test_dirichlet_defaults.py``).

2D only (edges of a polygonal boundary). MPI: each rank receives the Γ_D edges of the other
ranks near its own cells (never all of them), so a neighbour on another rank is found like a
local one.
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

import dolfinx
from dolfinx import fem

from ..rk.exchange import allgather_boxes, exchange, in_boxes, local_box, owned_cells

__all__ = ["EdgeRecovery", "dirichlet_edges"]

_COLLINEAR = 1e-8  # |sin| of the angle between an edge and its neighbour


def dirichlet_edges(
    V: fem.FunctionSpace, bc: fem.DirichletBC
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64], list[int]]:
    """The owned exterior edges of a 2D P1 space whose two nodes the bc constrains (collective).

    Returns:
        ``(vertices, points, values, comps)``: global node indices (m, 2), end points (m, 2, 3),
        the bc's values at the end points (m, 2, ncomp) and the constrained components.
    """
    msh = V.mesh
    bs = V.dofmap.index_map_bs
    im = V.dofmap.index_map
    nloc = im.size_local + im.num_ghosts
    dofs = bc.dof_indices()[0]
    here = np.zeros(bs, dtype=np.int8)
    here[np.unique(dofs % bs)] = 1
    msh.comm.Allreduce(MPI.IN_PLACE, here, op=MPI.MAX)  # the same components on every rank
    comps = [int(c) for c in np.flatnonzero(here)]
    g = np.zeros(nloc * bs)
    bc.set(g)
    marked = np.zeros(nloc, dtype=bool)
    marked[dofs // bs] = True
    msh.topology.create_connectivity(1, 2)
    ext = dolfinx.mesh.exterior_facet_indices(msh.topology)
    ext = ext[ext < msh.topology.index_map(1).size_local]
    # the two P1 dofs of each edge, through its cell and the local edge's closure
    f2c = msh.topology.connectivity(1, 2)
    c2f = msh.topology.connectivity(2, 1)
    cells = f2c.array[f2c.offsets[ext]]
    nfc = c2f.offsets[1] - c2f.offsets[0] if len(c2f.offsets) > 1 else 3
    cf = c2f.array.reshape(-1, nfc)[cells]
    lf = np.argmax(cf == ext[:, None], axis=1)
    layout = V.dofmap.dof_layout
    clos = np.array([layout.entity_closure_dofs(1, i) for i in range(cf.shape[1])])
    d = V.dofmap.list[cells][np.arange(len(cells))[:, None], clos[lf]].reshape(len(cells), -1)
    keep = marked[d].all(axis=1)
    d = d[keep]
    x = V.tabulate_dof_coordinates()
    pts = x[d]  # (m, 2, 3)
    vals = np.stack([g[d * bs + c] for c in comps], axis=2) if comps else \
        np.zeros((len(d), 2, 0))
    gid = im.local_to_global(d.ravel().astype(np.int32)).reshape(-1, 2)
    return gid, pts, vals, comps



def _with_neighbour_edges(
    msh: dolfinx.mesh.Mesh, gid: npt.NDArray[np.int64], pts: npt.NDArray[np.float64],
    vals: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The owned Γ_D edges followed by the other ranks' Γ_D edges near this rank (collective).

    A collinear neighbour of an owned edge shares a vertex with it, so its midpoint lies within
    half its length of this rank's box of owned cells: every owned edge goes to the ranks whose
    box, padded by the longest Γ_D edge, contains its midpoint (the boxes are all-gathered,
    2 gdim floats per rank; the edges travel by ``Alltoallv`` to those ranks only).
    """
    comm = msh.comm
    if comm.size == 1:
        return gid, pts, vals
    gdim = msh.geometry.dim
    length = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1)
    pad = comm.allreduce(float(length.max(initial=0.0)), op=MPI.MAX)
    boxes = allgather_boxes(comm, local_box(msh, owned_cells(msh)))
    near = in_boxes(pts.mean(axis=1)[:, :gdim], boxes, pad)
    near[:, comm.rank] = False
    dest, edge = np.nonzero(near.T)  # sorted by rank
    (rg, rp, rv), _ = exchange(comm, dest, [gid[edge], pts[edge], vals[edge]])
    return np.concatenate([gid, rg]), np.concatenate([pts, rp]), np.concatenate([vals, rv])

class EdgeRecovery:
    r"""Boundary data from the P1 nodal values of a bc: Lagrange polynomials along straight sides.

    Called like the other Dirichlet data of :mod:`~.assembly.dirichlet`: ``data(cells, X, x)``
    returns (nc, nq, bs) values at physical points x (nc, nq, gdim) on :math:`\Gamma_D` (the
    unconstrained components are zero). Collective construction.

    Args:
        V: The P1 (scalar or blocked) space of the bc, on a 2D mesh.
        bc: The Dirichlet condition.
        nodes: 4 (cubic through the edge and both collinear neighbours, quadratic next to a
            corner, the default) or 3 (the mean of the two one-sided quadratics).

    Attributes:
        linear_fraction: Fraction of the Γ_D edges with no collinear neighbour (data stay P1).
        num_owned_edges: The Γ_D edges of this rank (the first of the edges it holds; the
            others are the other ranks' edges near it). Points on the owned edges are the ones
            this rank evaluates.
    """

    def __init__(self, V: fem.FunctionSpace, bc: fem.DirichletBC, nodes: int = 4):
        if nodes not in (3, 4):
            raise ValueError(f"nodes must be 3 or 4, got {nodes}")
        comm = V.mesh.comm
        gid, pts, vals, comps = dirichlet_edges(V, bc)
        n_own = len(gid)
        gid, pts, vals = _with_neighbour_edges(V.mesh, gid, pts, vals)
        self.num_owned_edges = n_own
        pts = pts[:, :, :2]
        self.bs = V.dofmap.index_map_bs
        self.comps = comps
        self.nodes = nodes
        self._pts, self._vals = pts, vals
        self._nbr = self._neighbours(gid, pts)  # (m, 2) neighbour edge at end 0/1, -1 if none
        counts = np.array([(self._nbr[:n_own] < 0).all(axis=1).sum(), n_own], dtype=np.int64)
        comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.SUM)
        self.linear_fraction = float(counts[0] / counts[1]) if counts[1] else 0.0
        mid = pts.mean(axis=1)
        self._tree = cKDTree(mid) if len(gid) else None

    @staticmethod
    def _neighbours(gid: npt.NDArray[np.int64], pts: npt.NDArray[np.float64]):
        """The collinear edge continuing each edge beyond each of its two ends (-1: none)."""
        m = len(gid)
        nbr = -np.ones((m, 2), dtype=np.int64)
        if m == 0:
            return nbr
        flat = gid.ravel()
        order = np.argsort(flat, kind="stable")
        ids = flat[order]
        # vertices shared by exactly two Γ_D edges: pair the two slots
        first = np.r_[True, ids[1:] != ids[:-1]]
        start = np.flatnonzero(first)
        count = np.diff(np.r_[start, len(ids)])
        two = start[count == 2]
        sa, sb = order[two], order[two + 1]  # slots e*2 + k
        ea, ka, eb, kb = sa // 2, sa % 2, sb // 2, sb % 2
        ta = pts[ea, 1 - ka] - pts[ea, ka]  # from the shared vertex along edge a
        tb = pts[eb, 1 - kb] - pts[eb, kb]
        cross = ta[:, 0] * tb[:, 1] - ta[:, 1] * tb[:, 0]
        la, lb = np.linalg.norm(ta, axis=1), np.linalg.norm(tb, axis=1)
        straight = (np.abs(cross) <= _COLLINEAR * la * lb) & (np.einsum("ij,ij->i", ta, tb) < 0)
        nbr[ea[straight], ka[straight]] = eb[straight]
        nbr[eb[straight], kb[straight]] = ea[straight]
        return nbr

    def _edges_of(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
        """The Γ_D edge nearest each point (n, 2)."""
        k = min(8, len(self._pts))
        _, cand = self._tree.query(x, k=k)
        cand = np.asarray(cand).reshape(len(x), k)
        a, b = self._pts[cand, 0], self._pts[cand, 1]  # (n, k, 2)
        t = b - a
        s = np.einsum("nkd,nkd->nk", x[:, None] - a, t) / np.einsum("nkd,nkd->nk", t, t)
        p = a + np.clip(s, 0.0, 1.0)[..., None] * t
        dist = np.linalg.norm(x[:, None] - p, axis=2)
        return cand[np.arange(len(x)), np.argmin(dist, axis=1)]

    def evaluate(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Recovered values (n, ncomp) at points x (n, >= 2) on Γ_D."""
        x = np.ascontiguousarray(x[:, :2])
        n = len(x)
        out = np.zeros((n, len(self.comps)))
        if n == 0 or self._tree is None:
            return out
        e = self._edges_of(x)
        a, b = self._pts[e, 0], self._pts[e, 1]
        L = np.linalg.norm(b - a, axis=1)
        t = (b - a) / L[:, None]
        # nodes: [neighbour beyond a, a, b, neighbour beyond b] with their values and a mask
        npts = np.zeros((n, 4, 2))
        nval = np.zeros((n, 4, len(self.comps)))
        mask = np.zeros((n, 4), dtype=bool)
        npts[:, 1], npts[:, 2] = a, b
        nval[:, 1], nval[:, 2] = self._vals[e, 0], self._vals[e, 1]
        mask[:, 1:3] = True
        for j, k in ((0, 0), (3, 1)):
            o = self._nbr[e, k]
            has = o >= 0
            oo = o[has]
            shared = self._pts[e[has], k]
            # the far end of the neighbour edge: the one that is not the shared vertex
            far0 = np.linalg.norm(self._pts[oo, 0] - shared, axis=1) > \
                np.linalg.norm(self._pts[oo, 1] - shared, axis=1)
            idx = np.where(far0, 0, 1)
            npts[has, j] = self._pts[oo, idx]
            nval[has, j] = self._vals[oo, idx]
            mask[has, j] = True
        s = np.einsum("nd,nd->n", x - a, t)
        sn = np.einsum("njd,nd->nj", npts - a[:, None], t)
        if self.nodes == 4:
            return _lagrange(s, sn, nval, mask)
        left = mask.copy()
        left[:, 3] = False
        right = mask.copy()
        right[:, 0] = False
        ql, qr = _lagrange(s, sn, nval, left), _lagrange(s, sn, nval, right)
        return 0.5 * (ql + qr)

    def __call__(self, cells, X, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Values (nc, nq, bs) at physical points x (nc, nq, gdim) (``cells``, ``X`` unused)."""
        nc, nq = x.shape[:2]
        out = np.zeros((nc, nq, self.bs))
        out[:, :, self.comps] = self.evaluate(x.reshape(nc * nq, -1)).reshape(nc, nq, -1)
        return out


def _lagrange(s, sn, vals, mask):
    """Σ_j L_j(s) v_j over the masked nodes: s (n,), sn (n, 4), vals (n, 4, c), mask (n, 4)."""
    out = np.zeros((len(s), vals.shape[2]))
    for j in range(sn.shape[1]):
        L = np.ones(len(s))
        for k in range(sn.shape[1]):
            if k == j:
                continue
            use = mask[:, k] & mask[:, j]
            den = np.where(use, sn[:, j] - sn[:, k], 1.0)
            L *= np.where(use, (s - sn[:, k]) / den, 1.0)
        out += np.where(mask[:, j], L, 0.0)[:, None] * vals[:, j]
    return out
