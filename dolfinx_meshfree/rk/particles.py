r"""RK particles: placement ("sprinkling"), the owned particles and their halos.

A particle :math:`I` has a position :math:`x_I`, a local spacing :math:`h_I` and a volume
:math:`V_I` (its quadrature weight in nodal integration, :math:`\sum_I V_I \approx |\Omega|`).
Each particle is owned by exactly one rank: the rank owning a mesh cell that contains it (ties on
shared facets/vertices go to the lowest such rank). Owned particles are numbered globally,
rank by rank: ``global_index = exscan(num_owned) + local position`` (ownership protocol:
:func:`dolfinx_meshfree.rk.exchange.claim`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..arrays import unique
from ..geometry import cell_geometry, cell_volumes
from ..quadrature.rules import reference_subcells
from .exchange import (
    BOX_PAD,
    allgather_boxes,
    cell_keys,
    claim,
    exchange,
    global_box,
    in_boxes,
    local_box,
    owned_cells,
    raise_outside,
    splitmix64,
    uniform,
)

__all__ = ["Halo", "Particles", "splitmix64", "sprinkle"]

# --------------------------------------------------------------------------------------------
# data classes
# --------------------------------------------------------------------------------------------
@dataclass
class Halo:
    """Owned particles followed by ghost particles received from other ranks.

    Attributes:
        x: Positions ``(n_all, gdim)``.
        spacing: Spacings ``(n_all,)``.
        radii: Support radii ``(n_all,)``.
        global_index: Global particle numbers ``(n_all,) int64``.
        owner: Owning rank ``(n_all,) int32``.
        num_owned: The first ``num_owned`` entries are this rank's owned particles.
    """

    x: npt.NDArray[np.float64]
    spacing: npt.NDArray[np.float64]
    radii: npt.NDArray[np.float64]
    global_index: npt.NDArray[np.int64]
    owner: npt.NDArray[np.int32]
    num_owned: int

    @property
    def num_ghosts(self) -> int:
        """Number of ghost particles."""
        return len(self.global_index) - self.num_owned


@dataclass
class Particles:
    """Particles owned by this rank.

    Construction is collective (the global numbering needs an ``exscan``).

    Attributes:
        mesh: The mesh.
        x: Owned positions ``(n_owned, gdim)``.
        spacing: Local spacing :math:`h_I` ``(n_owned,)``.
        volume: Particle volumes :math:`V_I` ``(n_owned,)``.
        cells: Owned local cell containing each particle ``(n_owned,) int32``.
        global_index: ``(n_owned,) int64``; ``exscan(n_owned) + arange(n_owned)`` if omitted.
        covers_mesh: True when sprinkled over the whole mesh (no ``where``/``cells``): the RK
            enrichment then requires a regular moment matrix in every cell.
    """

    mesh: dolfinx.mesh.Mesh
    x: npt.NDArray[np.float64]
    spacing: npt.NDArray[np.float64]
    volume: npt.NDArray[np.float64]
    cells: npt.NDArray[np.int32]
    global_index: npt.NDArray[np.int64] | None = None
    covers_mesh: bool = False
    _num_global: int = field(default=-1, init=False, repr=False)

    def __post_init__(self):
        gdim = self.mesh.geometry.dim
        self.x = np.ascontiguousarray(np.asarray(self.x, dtype=np.float64).reshape(-1, gdim))
        n = len(self.x)
        self.spacing = np.broadcast_to(np.asarray(self.spacing, np.float64), (n,)).copy()
        self.volume = np.broadcast_to(np.asarray(self.volume, np.float64), (n,)).copy()
        self.cells = np.asarray(self.cells, dtype=np.int32).reshape(n)
        comm = self.mesh.comm
        offset = comm.exscan(n) if comm.size > 1 else 0
        offset = 0 if offset is None else int(offset)
        if self.global_index is None:
            self.global_index = offset + np.arange(n, dtype=np.int64)
        else:
            self.global_index = np.asarray(self.global_index, dtype=np.int64).reshape(n)
        self._num_global = int(comm.allreduce(n))

    @property
    def num_owned(self) -> int:
        """Number of particles owned by this rank."""
        return len(self.x)

    @property
    def num_global(self) -> int:
        """Global number of particles."""
        return self._num_global

    @classmethod
    def from_points(
        cls,
        msh: dolfinx.mesh.Mesh,
        x: npt.ArrayLike,
        spacing: float | npt.ArrayLike | None = None,
        volume: float | npt.ArrayLike | None = None,
    ) -> Particles:
        """Particles at user-given points (collective; each rank passes its own set).

        Ownership: lowest rank with an owned cell containing the point. Unless given, the
        volume of a particle is the volume of its cell divided by the number of particles in
        that cell, and :math:`h_I = V_I^{1/tdim}`. The order of the owned particles follows
        the submitting ranks, then the submitted order.

        Args:
            msh: The mesh.
            x: This rank's points ``(n, gdim)`` or ``(n, 3)`` (may be empty).
            spacing: Optional scalar or ``(n,)`` spacings.
            volume: Optional scalar or ``(n,)`` volumes.

        Raises:
            PointsOutsideMeshError: On every rank if any point (on any rank) is outside the mesh.
        """
        comm = msh.comm
        gdim, tdim = msh.geometry.dim, msh.topology.dim
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(-1, x.shape[-1] if x.ndim == 2 else gdim)[:, :gdim]
        n = len(x)
        sp = np.broadcast_to(np.asarray(np.nan if spacing is None else spacing, float), (n,))
        vo = np.broadcast_to(np.asarray(np.nan if volume is None else volume, float), (n,))
        cl = claim(msh, x, owned_cells(msh), [sp, vo])
        raise_outside(comm, x[cl.owner < 0])
        sp, vo = cl.payload
        if volume is None:
            _, inv, cnt = np.unique(cl.cells, return_inverse=True, return_counts=True)
            vo = cell_volumes(msh, cl.cells) / cnt[inv] if len(cl.cells) else vo
        if spacing is None:
            sp = vo ** (1.0 / tdim)
        return cls(msh, cl.x, sp, vo, cl.cells)

    def halo(self, radii: float | npt.ArrayLike) -> Halo:
        r"""Particles whose support ball can reach this rank's local (owned + ghost) cells.

        Ghost :math:`J` (owned by another rank) is included iff the ball of radius
        ``radii[J]`` around :math:`x_J` intersects the bounding box of this rank's local
        cells, :math:`\operatorname{dist}(x_J, B_r) \le r_J`. Collective.

        Args:
            radii: Support radius of each owned particle (scalar or ``(n_owned,)``).

        Returns:
            The :class:`Halo`, owned particles first, ghosts ordered by owner rank.
        """
        comm = self.mesh.comm
        n = self.num_owned
        radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,)).copy()
        boxes = allgather_boxes(comm, local_box(self.mesh, None))
        mask = in_boxes(self.x, boxes, radii)
        mask[:, comm.rank] = False
        r_idx, p_idx = np.nonzero(mask.T)
        (gx, gs, gr, gg), src = exchange(
            comm, r_idx, [self.x[p_idx], self.spacing[p_idx], radii[p_idx],
                          self.global_index[p_idx]]
        )
        return Halo(
            x=np.concatenate([self.x, gx]),
            spacing=np.concatenate([self.spacing, gs]),
            radii=np.concatenate([radii, gr]),
            global_index=np.concatenate([self.global_index, gg]),
            owner=np.concatenate([np.full(n, comm.rank, np.int32), src]),
            num_owned=n,
        )


# --------------------------------------------------------------------------------------------
# sprinkling
# --------------------------------------------------------------------------------------------
def _selected_cells(
    msh: dolfinx.mesh.Mesh, cells: object, values: int | Sequence[int] | None
) -> npt.NDArray[np.int32]:
    """Owned cells selected by an index array or a MeshTags (optionally by tag values)."""
    own = msh.topology.index_map(msh.topology.dim).size_local
    if cells is None:
        return np.arange(own, dtype=np.int32)
    if hasattr(cells, "indices") and hasattr(cells, "values"):
        if cells.dim != msh.topology.dim:
            raise ValueError("MeshTags must tag cells (dim == tdim)")
        idx = np.asarray(cells.indices)
        if values is not None:
            idx = idx[np.isin(np.asarray(cells.values), np.atleast_1d(values))]
    else:
        if values is not None:
            raise ValueError("`values` needs `cells` to be a MeshTags")
        idx = np.asarray(cells)
    idx = unique(idx.astype(np.int32))
    return idx[idx < own]


def _lattice(
    msh: dolfinx.mesh.Mesh,
    h: float,
    where: Callable | None,
    sel: npt.NDArray[np.int32],
    jitter: float,
    seed: int,
    anchor: npt.ArrayLike | None = None,
) -> Particles:
    comm = msh.comm
    gdim = msh.geometry.dim
    tdim = msh.topology.dim
    gbox = global_box(comm, msh)
    origin = gbox[0]
    if anchor is not None:  # the anchored lattice's last point at or below the box minimum
        a = np.asarray(anchor, dtype=np.float64).reshape(-1)[:gdim]
        origin = a + np.floor((gbox[0] - a) / h + 1e-9) * h
    nk = np.floor((gbox[1] - gbox[0]) / h + 1e-9).astype(np.int64) + 1
    pad = BOX_PAD * max(float(np.linalg.norm(gbox[1] - gbox[0])), 1e-300)
    boxes = allgather_boxes(comm, local_box(msh, sel))
    lo, hi = boxes[comm.rank]
    if np.all(np.isfinite(lo)):
        kl = np.maximum(np.ceil((lo - pad - origin) / h - 1e-9), 0).astype(np.int64)
        ku = np.minimum(np.floor((hi + pad - origin) / h + 1e-9), nk - 1).astype(np.int64)
        axes = [np.arange(a, b + 1, dtype=np.int64) for a, b in zip(kl, ku, strict=True)]
        k = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, gdim)
    else:
        k = np.zeros((0, gdim), dtype=np.int64)
    p = origin + k * h
    # exactly one submitter per lattice point: the lowest rank whose box contains it
    inb = in_boxes(p, boxes, pad)
    mine = inb.any(axis=1) & (np.argmax(inb, axis=1) == comm.rank)
    if where is not None and len(p):
        mine &= np.asarray(where(p.T), dtype=bool).reshape(-1)
    k, p = k[mine], p[mine]
    strides = np.concatenate([np.cumprod(nk[::-1])[::-1][1:], [1]]).astype(np.int64)
    lid = k @ strides
    cl = claim(msh, p, sel, [lid])
    (lid,) = cl.payload
    x, cells = cl.x, cl.cells
    if jitter > 0.0:
        with np.errstate(over="ignore"):
            keys = lid.astype(np.uint64) ^ splitmix64(np.full(len(lid), seed, np.uint64))
        y = x + jitter * h * (2.0 * uniform(keys, gdim) - 1.0)
        cj = claim(msh, y, sel, [lid])
        back = cj.owner < 0  # jittered point left the (selected) mesh: keep the lattice point
        x = np.concatenate([cj.x, x[back]])
        cells = np.concatenate([cj.cells, cells[back]])
        lid = np.concatenate([cj.payload[0], lid[back]])
    order = np.argsort(lid, kind="stable")
    n = len(order)
    return Particles(msh, x[order], np.full(n, h), np.full(n, h**tdim), cells[order])


def _per_cell(
    msh: dolfinx.mesh.Mesh,
    spacing: float | Callable,
    where: Callable | None,
    sel: npt.NDArray[np.int32],
    jitter: float,
    seed: int,
) -> Particles:
    gdim, tdim = msh.geometry.dim, msh.topology.dim
    ct = msh.basix_cell()
    ref_mid = basix.geometry(ct).mean(axis=0)
    vol = cell_volumes(msh, sel)
    if callable(spacing):
        mid = cell_geometry(msh, sel, ref_mid[None, :])[0][:, 0]
        hc = np.asarray(spacing(mid.T), dtype=np.float64).reshape(len(sel))
    else:
        hc = np.full(len(sel), float(spacing))
    if np.any(hc <= 0):
        raise ValueError("spacing must be positive")
    ncell = np.maximum(1, np.ceil(vol ** (1.0 / tdim) / hc - 1e-8)).astype(np.int64)
    simplex = ct in (basix.CellType.triangle, basix.CellType.tetrahedron)
    # jitter scale in sub-cell reference coordinates keeps particles inside their sub-cell
    jscale = jitter * (2.0 / (tdim * (tdim + 1)) if simplex else 1.0)
    keys_c = cell_keys(msh, sel) ^ splitmix64(np.full(len(sel), seed, np.uint64))
    xs, cs, js, vs = [], [], [], []
    for s in unique(ncell):  # loop over the few distinct subdivision levels
        grp = np.flatnonzero(ncell == s)
        b, A = reference_subcells(ct, int(s))  # (m, tdim), (m, tdim, tdim)
        m = len(b)
        Xc = b + A @ ref_mid  # sub-cell centroids (m, tdim)
        keep = np.ones((len(grp), m), dtype=bool)
        if where is not None:  # select on the unjittered positions
            x0 = cell_geometry(msh, sel[grp], Xc)[0]
            keep = np.asarray(where(x0.reshape(-1, gdim).T), dtype=bool).reshape(len(grp), m)
        X = np.broadcast_to(Xc, (len(grp), m, tdim)).copy()
        if jitter > 0.0:
            with np.errstate(over="ignore"):
                keys = (keys_c[grp][:, None]
                        ^ splitmix64(np.arange(1, m + 1, dtype=np.uint64))[None, :])
            u = uniform(keys.reshape(-1), tdim).reshape(len(grp), m, tdim)
            X += np.einsum("kij,ckj->cki", A, jscale * (2.0 * u - 1.0))
        x = cell_geometry(msh, sel[grp], X)[0]
        xs.append(x[keep])
        cs.append(np.repeat(sel[grp], m)[keep.reshape(-1)])
        js.append(np.tile(np.arange(m), len(grp))[keep.reshape(-1)])
        vs.append(np.repeat(vol[grp] / m, m)[keep.reshape(-1)])
    if xs:
        x, c, j, v = (np.concatenate(a) for a in (xs, cs, js, vs))
    else:
        x, c, j, v = np.zeros((0, gdim)), np.zeros(0, np.int32), np.zeros(0, int), np.zeros(0)
    order = np.lexsort((j, c))
    return Particles(msh, x[order], v[order] ** (1.0 / tdim), v[order], c[order])


def sprinkle(
    msh: dolfinx.mesh.Mesh,
    spacing: float | Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
    where: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.bool_]] | None = None,
    cells: npt.ArrayLike | dolfinx.mesh.MeshTags | None = None,
    jitter: float = 0.0,
    seed: int = 0,
    pattern: str = "lattice",
    values: int | Sequence[int] | None = None,
    anchor: npt.ArrayLike | None = None,
) -> Particles:
    r"""Place particles in the mesh (collective); the global set is partition independent.

    ``pattern="lattice"``: the points :math:`x_k = x_{min} + h k`, :math:`k \in \mathbb{Z}^d`,
    of the Cartesian lattice anchored at the global mesh bounding-box minimum (or at
    ``anchor``: then :math:`x_{min}` is the lattice point at or below the box minimum, so the
    points are :math:`\text{anchor} + h k`) that lie in the (selected) mesh; owned by the
    lowest rank with an owned cell containing them (points on shared facets belong to exactly
    one rank). :math:`h_I = h`, :math:`V_I = h^d` (nothing clipped, so :math:`\sum V_I` only
    approximates :math:`|\Omega|`). A callable ``spacing`` raises
    ``ValueError`` (graded spacing needs ``pattern="cells"``).

    ``pattern="cells"``: each selected owned cell of volume :math:`|T|` is split into
    :math:`n^{tdim}` equal reference sub-cells
    (:func:`~dolfinx_meshfree.quadrature.rules.reference_subcells`) with
    :math:`n = \max(1, \lceil |T|^{1/tdim} / h(x_T) \rceil)`, :math:`h(x_T)` the spacing at
    the cell midpoint; a particle sits at the image of each sub-cell centroid, with
    :math:`V_I = |T| / n^{tdim}` and :math:`h_I = V_I^{1/tdim}`. Cell-local, so partition
    independent.

    ``jitter`` (``0 <= jitter < 0.5``) moves particles pseudo-randomly but deterministically
    (splitmix64 of the global lattice index, resp. of the cell's node coordinates and the
    sub-cell number, xor ``seed``): lattice points by up to ``jitter * h`` per coordinate,
    falling back to the lattice point if the moved point leaves the (selected) mesh; cell
    particles by up to ``jitter`` times the sub-cell size in its reference coordinates, which
    never leaves the sub-cell.

    Args:
        msh: The mesh (triangles, quadrilaterals, tetrahedra, hexahedra).
        spacing: Spacing :math:`h`, or a callable ``x (gdim, n) -> (n,)`` (``"cells"`` only).
        where: Optional predicate ``x (gdim, n) -> bool (n,)`` on the (unjittered) positions.
        cells: Optional local cell indices or a cell ``MeshTags`` restricting the particles to
            those cells (only the owned ones on each rank are used).
        jitter: Jitter amplitude as a fraction of the spacing.
        seed: Changes the jitter pattern.
        pattern: ``"lattice"`` or ``"cells"``.
        values: With a ``MeshTags``: tag value(s) to select (default: all tagged cells).
        anchor: ``"lattice"`` only: a point of the lattice (default: the bounding-box
            minimum). A fixed anchor keeps the particles of a moving ``where`` region in place
            (the tip-following clouds of :class:`~dolfinx_meshfree.CrackGrowth`).

    Returns:
        The owned :class:`Particles` (lattice: ordered by lattice index; cells: by cell and
        sub-cell).
    """
    if not 0.0 <= jitter < 0.5:
        raise ValueError("jitter must satisfy 0 <= jitter < 0.5")
    sel = _selected_cells(msh, cells, values)
    if pattern == "lattice":
        if callable(spacing):
            raise ValueError("a graded (callable) spacing requires pattern='cells'")
        if not spacing > 0:
            raise ValueError("spacing must be positive")
        out = _lattice(msh, float(spacing), where, sel, float(jitter), int(seed), anchor)
    elif pattern == "cells":
        out = _per_cell(msh, spacing, where, sel, float(jitter), int(seed))
    else:
        raise ValueError(f"unknown pattern {pattern!r} (use 'lattice' or 'cells')")
    out.covers_mesh = where is None and cells is None
    return out
