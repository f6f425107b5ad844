"""Quadrature of RK enrichments: nodal rules (seed section 3.3.6) and cut cells (section 3.4).

Direct nodal integration takes the particles with their volumes as weights (rank deficient:
spurious zero-energy modes); SCNI (seed eqs. 89–91) is built by
:func:`dolfinx_meshfree.quadrature.smoothing.scni_rules`. RK functions made discontinuous by
cracks (diffraction, :mod:`dolfinx_meshfree.rk.diffraction`) are integrated on the crack's
sub-triangulation of the cut cells; the crack geometry reaches the RK layer as plain arrays.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..geometry import cell_geometry, pull_back
from ..rk.particles import Particles

__all__ = ["crack_geometry", "cut_cell_rules", "cut_cells", "nodal_rules"]


def nodal_rules(
    msh: dolfinx.mesh.Mesh, particles: Particles, cells: npt.NDArray[np.int32]
) -> list[tuple]:
    """Direct nodal integration: the owned particles of each cell are its points.

    Returns:
        One batch ``(cells, X (nc, nq, tdim), w (nc, nq))`` with nq the most particles in a
        cell; the weights are the particle volumes over |det J| (zero where padded, at the
        reference centroid), or ``[]`` without cells.
    """
    if len(cells) == 0:
        return []
    pc = np.asarray(particles.cells, dtype=np.int64)
    order = np.argsort(pc, kind="stable")
    cnt = np.bincount(pc, minlength=int(cells.max()) + 1)[cells]
    nq = max(int(cnt.max(initial=0)), 1)
    tdim = msh.topology.dim
    X = np.tile(basix.geometry(msh.basix_cell()).mean(axis=0), (len(cells), nq, 1))
    w = np.zeros((len(cells), nq))
    has = np.flatnonzero(cnt > 0)
    if len(has):
        start = np.concatenate([[0], np.cumsum(np.bincount(pc, minlength=int(pc.max()) + 1))])
        first = start[cells[has]]
        tot = int(cnt[has].sum())
        slot = np.arange(tot) - np.repeat(np.cumsum(cnt[has]) - cnt[has], cnt[has])
        rows = np.repeat(has, cnt[has])
        pid = order[np.repeat(first, cnt[has]) + slot]
        xp = np.asarray(particles.x, dtype=np.float64)[pid]
        Xp = pull_back(msh, xp, cells[rows].astype(np.int32))
        X[rows, slot] = Xp[:, :tdim]
        detJ = cell_geometry(msh, cells[rows].astype(np.int32), Xp[:, None, :tdim])[2][:, 0]
        w[rows, slot] = np.asarray(particles.volume, dtype=np.float64)[pid] / detJ
    return [(cells, X, w)]


def crack_geometry(msh: dolfinx.mesh.Mesh, cracks: list | None, power: float) -> dict:
    """Keyword arguments of :class:`~dolfinx_meshfree.rk.RKShapeFunctions` for ``cracks``.

    The segments of every polyline and its tips inside the body (collective: ``Crack.tips``),
    with their crack indices; ``{}`` without cracks.
    """
    if not cracks:
        return {}
    segs, sc, tips, tc = [], [], [], []
    for k, c in enumerate(cracks):
        p = np.asarray(c.points, dtype=np.float64)
        segs.append(np.stack([p[:-1], p[1:]], axis=1))
        sc.append(np.full(len(p) - 1, k))
        for t in c.tips(msh):
            tips.append(t.position)
            tc.append(k)
    return {"crack_segments": np.concatenate(segs), "segment_crack": np.concatenate(sc),
            "crack_tips": np.array(tips).reshape(-1, 2), "tip_crack": np.array(tc, np.int64),
            "diffraction_power": power}


def cut_cells(
    msh: dolfinx.mesh.Mesh, cracks: list | None, cells: npt.NDArray[np.int32]
) -> list[npt.NDArray[np.int32]]:
    """Per crack, the ``cells`` it cuts, without its tip cells (collective classification)."""
    if not cracks:
        return []
    out = []
    for c in cracks:
        cc = c.classify(msh)
        out.append(np.intersect1d(cells, cc.cut).astype(np.int32))  # tip cells excluded
    return out


def cut_cell_rules(
    msh: dolfinx.mesh.Mesh,
    cracks: list,
    cut: list[npt.NDArray[np.int32]],
    cells: npt.NDArray[np.int32],
    degree: int,
) -> list[tuple]:
    """Sub-triangle rules ``(cells, X, w)`` of degree ``degree`` on the cut ``cells`` (per crack).

    A cell cut by several cracks takes the rule of the first one (as the X-FEM enrichments do).
    """
    from ..quadrature.cut import split_cells

    out, done = [], np.zeros(0, np.int32)
    for c, cc in zip(cracks, cut, strict=True):
        sel = np.setdiff1d(np.intersect1d(cells, cc), done).astype(np.int32)
        if len(sel):
            r = split_cells(msh, sel, c, degree=degree)
            out.append((r.cells, r.X, r.w))
            done = np.union1d(done, sel)
    return out
