r"""Projected-gradient integration: a few points per cell with the consistency of order k + 1.

The gradient of every function on a cell :math:`T` (FE basis and enrichment) is replaced by its
projection :math:`\Pi\nabla\psi \in P_k(T)^d`, defined by the divergence theorem (the cell
smoothing of SCNI, seed eq. 91, raised from constants to degree k):

.. math::
    \int_T \Pi\nabla\psi\cdot q\,dx = \oint_{\partial T}\psi\,q\cdot n\,ds
    - \int_T \psi\,\nabla\cdot q\,dx \qquad \forall q \in P_k(T)^d,

the :math:`L^2` projection of :math:`\nabla\psi` when both integrals are exact. Both are taken
by quadrature, with :math:`\psi` sampled on the facets and at the cell's points :math:`x_q`, so
the projected gradient is a fixed linear map of those samples,
:math:`\Pi\nabla\psi(x_q) = \sum_e Wn_{qe}\,\psi(x_e) + \sum_{p} Wi_{qp}\,\psi(x_p)`, and the weak
form is integrated at the points :math:`x_q` of a Gauss rule of degree :func:`cell_degree`
(6 points on a triangle for P1 or P2 with quadratic RK, 12 for cubic RK) with
:math:`\psi(x_q)` and :math:`\Pi\nabla\psi(x_q)`. No RK gradient is evaluated.

**Consistency.** For :math:`q = \nabla u`, u a polynomial of degree k + 1, the definition gives
:math:`\sum_T \int_T \nabla u\cdot\Pi\nabla\psi = \sum_T [E_T(\psi\,\partial_n u) -
Q_T(\psi\,\Delta u)]` with the facet rule :math:`E_T` and the cell rule :math:`Q_T`; interior
facets cancel (the same points from both cells, :math:`\psi` continuous), exterior facets take
:func:`~.rules.boundary_facet_rule`, the rule of the assembler's ``ds`` and Nitsche terms, and
the load uses the same points :math:`x_q`. So the Galerkin equations hold exactly for every
polynomial of degree k + 1 (the integration constraint of Chen, Hillman & Rüter 2013 of that
order) whatever the interior facet rule: the patch test of degree k + 1 passes to round-off.

**Stability.** Unlike variationally consistent corrections of Gauss points (Petrov–Galerkin),
this is a Bubnov–Galerkin scheme: :math:`a_h(v, v) = \sum_T \|\Pi\nabla v\|^2_T \ge 0`, with
:math:`d\dim P_k` gradient constraints per cell against about one function per cell. Measured
(P1 + RK order 2, jittered clouds, ``tests/test_projected_integration.py``): the rates and
errors of the 96-point default rule with 6 cell points and 2 points per interior facet.

Rules are the 4-tuple batches ``(cells, X (ns nq, tdim), w (ns nq), (Xe (nc, ns ne, tdim),
Wn (nc, ns, nq gdim, ne), Wi (nc, ns, nq gdim, nq)))`` read by
:func:`~.smoothing.projected_tables`: ns sub-cells (1, or 4 on triangles up to twice
``PROJECTED_RATIO`` coarser than their particles), each with nq points and ne facet points,
the contour points shared by the points of a sub-cell (unlike the per-point SCNI domains).
The points X and weights w are the same on every cell of a batch, so the user's coefficients
and loads are evaluated there exactly (a ``fem.Expression`` compiled at X), not interpolated
from a lattice as on per-cell rules (which capped cubic RK's L2 rate).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..geometry import cell_diameters, cell_geometry, facet_geometry, push_forward
from .rules import (
    FACET_DEGREE,
    FACET_SUBDIVISIONS,
    boundary_facet_rule,
    facet_rule,
    reference_subcells,
)

__all__ = [
    "PROJECTED_RATIO",
    "check_projection",
    "projected_degree",
    "projected_rules",
    "projection_available",
    "spaced_projected_rules",
    "splits_cells",
]

_CELLS = ("triangle", "tetrahedron")

# Cells with diameter / particle spacing above this are split into 2 x 2 sub-triangles (each
# with its own projection); above twice this they keep the Gauss rule. The projected gradients
# are polynomials on the (sub-)cell, so their accuracy is that of its size: with particles at
# the mesh spacing (ratio 1.41 on the lattice's triangles) one projection per cell matches or
# beats the 96-point rule; with particles at half of it (2.8) it gave 1.9x the Gauss rule's H1
# error at n = 8 and a point stress at a hole (demo_plate_hole.py, ratio 3.5) of 4.25 against
# 2.94 (exact 3); with the sub-triangles, 2.955 and H1 errors 4.2e-3, 1.1e-3, 2.7e-4 at
# n = 8, 16, 32, where the Gauss rule stalls (4.4e-3, 1.9e-3, 1.0e-3).
PROJECTED_RATIO = 2.0


def projected_degree(order: int, fe_degree: int = 1) -> int:
    """Degree k of the projected gradients: ``max(1, order - 1, fe_degree - 1)``.

    k = 0 (one constant gradient per cell, SCNI's cell smoothing) is unstable with the
    hierarchical enrichment (measured: P1 + RK order 1, jitter 0.3, H1 error 5.7 at n = 8, 100x
    the Gauss rule's), so linear gradients are the least. The FE gradients (degree
    ``fe_degree - 1``) must be projected onto themselves, so that the FE-enrichment blocks
    agree with dolfinx's FE-FE block.
    """
    return max(1, int(order) - 1, int(fe_degree) - 1)


def projection_available(msh: dolfinx.mesh.Mesh) -> bool:
    """Whether ``msh`` has straight simplices (the cells projected gradients support)."""
    return msh.topology.cell_name() in _CELLS and msh.geometry.cmaps[0].degree == 1


def cell_degree(k: int, order: int = 0, fe_degree: int = 0) -> int:
    """Degree of the cell rule: ``max(2k, 4, 2 order, order + fe_degree)``.

    * ``2k``: exact for the projected stiffness.
    * At least 4: degree 2 (3 points on a triangle) integrates the stiffness as well, but the
      values (mass, reaction, Robin, loads) then rest on 3 points per cell. An L2 projection
      of P1 + RK on them is singular (measured: 2 null pivots).
    * ``2 order``: the discrete mass of the cell is then exact, so positive, on the
      polynomials of the RK order. P2 + cubic RK at the particle spacing h had one spurious
      zero-mass mode with the 7-point rule of degree 5; the 12 points of degree 6 remove it.
    * ``order + fe_degree``: for a polynomial u of the RK order, u - I_h u is a polynomial of
      that order on each cell. Its product with an FE basis function must be integrated
      exactly, since dolfinx integrates the FE-FE mass block exactly.

    P1 and P2 with quadratic RK keep degree 4 (6 points).
    """
    return max(2 * k, 4, 2 * int(order), int(order) + int(fe_degree))


def check_projection(msh: dolfinx.mesh.Mesh) -> None:
    """Raise a clear error when projected-gradient integration is not available on ``msh``."""
    ct = msh.topology.cell_name()
    if not projection_available(msh):
        raise NotImplementedError(
            f"integration='projected' needs straight simplices (triangles, tetrahedra), got "
            f"{ct} of geometry degree {msh.geometry.cmaps[0].degree}: the FE gradients of "
            "other cells are not polynomials, so their projection would differ from dolfinx's "
            "FE block. Use integration='gauss' there."
        )


def _monomials(y: npt.NDArray[np.float64], k: int):
    """Monomials of degree <= k of ``y (..., d)`` and their gradients (..., nb), (..., nb, d)."""
    d = y.shape[-1]
    exps = [e for e in np.ndindex(*([k + 1] * d)) if sum(e) <= k]
    exps.sort(key=lambda e: (sum(e), tuple(-i for i in e)))
    E = np.array(exps)  # (nb, d)
    pw = np.ones((*y.shape[:-1], len(E), d))
    dpw = np.zeros_like(pw)
    for i in range(d):
        for a, e in enumerate(E[:, i]):
            pw[..., a, i] = y[..., i] ** e
            dpw[..., a, i] = e * y[..., i] ** max(e - 1, 0)
    L = pw.prod(axis=-1)
    dL = np.empty((*y.shape[:-1], len(E), d))
    for i in range(d):
        others = np.prod(np.delete(pw, i, axis=-1), axis=-1)
        dL[..., i] = dpw[..., i] * others
    return L, dL


def exterior_flags(msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32]) -> npt.NDArray:
    """Whether each local facet of ``cells`` lies on the mesh boundary ``(nc, nf)``."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim, tdim - 1)
    msh.topology.create_connectivity(tdim - 1, tdim)
    nf = len(basix.topology(msh.basix_cell())[tdim - 1])
    facets = msh.topology.connectivity(tdim, tdim - 1).array.reshape(-1, nf)[cells]
    fmap = msh.topology.index_map(tdim - 1)
    ext = np.zeros(fmap.size_local + fmap.num_ghosts, dtype=bool)
    ext[dolfinx.mesh.exterior_facet_indices(msh.topology)] = True
    return ext[facets]


def _subdivisions(msh: dolfinx.mesh.Mesh, cells, spacing):
    """Per cell: kept (projected) and its subdivisions (1, or 2 on triangles).

    From the ratio of the cell diameter to ``spacing``, the smallest particle spacing on it.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = cell_diameters(msh, cells) / spacing
    tri = msh.topology.cell_name() == "triangle"
    keep = ~(ratio > (2 if tri else 1) * PROJECTED_RATIO)
    return keep, np.where(ratio > PROJECTED_RATIO, 2, 1)


def splits_cells(msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32],
                 spacing: npt.NDArray[np.float64]) -> bool:
    """Whether any of the (local) ``cells`` is split into sub-triangles (not collective)."""
    keep, sub = _subdivisions(msh, cells, spacing)
    return bool(np.any(keep & (sub == 2)))


def spaced_projected_rules(
    msh: dolfinx.mesh.Mesh,
    cells: npt.NDArray[np.int32],
    spacing: npt.NDArray[np.float64],
    order: int,
    split_anywhere: bool,
    fe_degree: int = 1,
) -> list[tuple]:
    """:func:`projected_rules` on the ``cells`` fine enough for them (``PROJECTED_RATIO``).

    Cells up to ``PROJECTED_RATIO`` times their particle ``spacing`` across get one
    projection, triangles up to twice that 2 x 2 sub-triangles; coarser cells are left out
    (they keep the Gauss rule). ``split_anywhere``: some cell of the enrichment, on any rank,
    is split (:func:`splits_cells`, reduced by the caller), so every edge takes 2 x 2 points.
    """
    keep, sub = _subdivisions(msh, cells, spacing)
    return projected_rules(msh, cells[keep], order, sub[keep], 2 if split_anywhere else 1,
                           fe_degree)


def _facet_rules(msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32], k: int):
    """Per (cell, local facet): reference facet points and weights, padded to one length.

    Exterior facets take :func:`~.rules.boundary_facet_rule` (the rule of the assembler's
    boundary terms, for the consistency above), interior ones the Gauss rule of degree
    2k + 1 (exact for the projection of a P_{k+1} function). Returns ``Xf (nc, nf, nqf,
    tdim - 1)``, ``wf (nc, nf, nqf)`` (0 on padding), the cells with an exterior facet and the
    number of points of the interior rule.
    """
    tdim = msh.topology.dim
    nf = len(basix.topology(msh.basix_cell())[tdim - 1])
    on_bnd = exterior_flags(msh, cells)  # (nc, nf)
    inner, outer = facet_rule(msh.basix_cell(), 2 * k + 1), boundary_facet_rule(msh.basix_cell())
    ni, no = len(inner.weights), len(outer.weights)
    nqf = max(ni, no) if on_bnd.any() else ni
    Xf = np.broadcast_to(inner.points[0], (len(cells), nf, nqf, tdim - 1)).copy()
    wf = np.zeros((len(cells), nf, nqf))
    Xf[:, :, :ni], wf[:, :, :ni] = inner.points, inner.weights
    if on_bnd.any():
        wf[on_bnd] = 0.0
        Xf[on_bnd, :no], wf[on_bnd, :no] = outer.points, outer.weights
    return Xf, wf, on_bnd.any(axis=1), ni


def projected_rules(
    msh: dolfinx.mesh.Mesh,
    cells: npt.NDArray[np.int32],
    order: int,
    subdivisions: npt.NDArray[np.int64] | None = None,
    edge_parts: int = 1,
    fe_degree: int = 1,
) -> list[tuple]:
    r"""Projected-gradient rules on ``cells`` (module docstring): 4-tuple batches.

    Cells with an exterior facet and the others form separate batches (the exterior facets
    take the 16-point boundary rule, the interior ones 2 points on triangles for k = 1).

    Args:
        msh: The mesh (straight simplices, :func:`check_projection`).
        cells: Owned cells.
        order: RK order n; the gradients are projected onto degree :func:`projected_degree`.
        subdivisions: Per cell, 1 or (triangles) 2: the cell split into 2 x 2 sub-triangles,
            each with its own projection (cells up to ``2 * PROJECTED_RATIO`` coarser than
            their particles). None: 1.
        edge_parts: 2 if any cell of the enrichment (on any rank) is subdivided: every cell
            edge then carries 2 x 2 points, so that cells of either kind match (triangles).
        fe_degree: Degree of the FE space (:func:`projected_degree`, :func:`cell_degree`).

    Returns:
        ``[(cells, X, w, (Xe, Wn, Wi))]`` in the layout of the module docstring, ``w`` on
        the reference cell.
    """
    check_projection(msh)
    cells = np.asarray(cells, dtype=np.int32)
    if len(cells) == 0:
        return []
    k = projected_degree(order, fe_degree)
    qdeg = cell_degree(k, order, fe_degree)
    if msh.topology.cell_name() == "triangle":
        sub = np.ones(len(cells), np.int64) if subdivisions is None else np.asarray(subdivisions)
        ext = exterior_flags(msh, cells)
        bnd = ext.any(axis=1)
        out = []
        for sv in np.unique(sub):
            for flag in (False, True):
                rows = np.flatnonzero((sub == sv) & (bnd == flag))
                if len(rows):
                    out.append(_triangle_batch(msh, cells[rows], int(sv), k, ext[rows],
                                               edge_parts, qdeg))
        return out
    Xf, wf, bnd, ni = _facet_rules(msh, cells, k)
    X, w = basix.make_quadrature(msh.basix_cell(), qdeg)
    out = []
    for rows, nqf in ((np.flatnonzero(~bnd), ni), (np.flatnonzero(bnd), Xf.shape[2])):
        if len(rows):
            out.append(_batch(msh, cells[rows], Xf[rows, :, :nqf], wf[rows, :, :nqf], X, w, k))
    return out


def _batch(msh, cells, Xf, wf, X, w, k):
    """One batch: the linear maps Wn, Wi from the samples to Pi grad psi at the points."""
    nc, tdim = len(cells), msh.topology.dim
    nf, nqf = Xf.shape[1], Xf.shape[2]
    x, _J, detJ, _K = cell_geometry(msh, cells, X)
    wq = w[None, :] * detJ  # physical weights (nc, nq)
    cc = np.repeat(cells, nf)
    lf = np.tile(np.arange(nf), nc)
    Xe, xe, ds, n = facet_geometry(msh, cc, lf, Xf.reshape(nc * nf, nqf, tdim - 1))
    we = (wf.reshape(nc * nf, nqf) * ds).reshape(nc, nf * nqf)
    Xe = Xe.reshape(nc, nf * nqf, tdim)
    xe = xe.reshape(nc, nf * nqf, -1)
    n = n.reshape(nc, nf * nqf, -1)
    return cells, X, w, (Xe, *_maps(wq[:, None], x[:, None], xe[:, None], we[:, None],
                                    n[:, None], k))


def _triangle_batch(msh, cells, s, k, ext, edge_parts=1, qdeg=None):
    """Triangles split into ``s x s`` sub-triangles, one projection per sub-triangle.

    The maps Wn, Wi are block diagonal over the sub-triangles. A sub-edge on an exterior facet
    takes the part of the boundary rule on it (degree 6 on ``4 // s`` sub-intervals: the same
    points), every other sub-edge the Gauss rule of degree 2k + 1.

    Args:
        msh: The mesh.
        cells: Cells of the batch ``(nc,)``.
        s: Subdivisions per edge (1, 2 or 4).
        k: Degree of the projected gradients.
        ext: Exterior flags of the cells' local facets ``(nc, 3)``.
        edge_parts: Sub-intervals of the rule on the cells' (interior) edges: 2 when any cell
            of the enrichment is subdivided, so that neighbours of different ``s`` sample a
            shared edge at the same points (else the integration constraint breaks there:
            measured H1 rate -1.9 on a graded cloud).
        qdeg: Degree of the (sub-)cell rule (default :func:`cell_degree` of k).
    """
    nc = len(cells)
    b, A = reference_subcells("triangle", s)
    ns = len(b)
    ref = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    Vs = b[:, None, :] + np.einsum("jab,vb->jva", A, ref)  # (ns, 3, 2) sub-cell vertices
    Xq, wq_ref = basix.make_quadrature(basix.CellType.triangle,
                                       cell_degree(k) if qdeg is None else qdeg)
    nq = len(wq_ref)
    X = (b[:, None, :] + np.einsum("jab,qb->jqa", A, Xq)).reshape(ns * nq, 2)
    w = (wq_ref[None, :] * np.abs(np.linalg.det(A))[:, None]).reshape(ns * nq)
    # sub-edge e of sub-cell j: the vertices other than e; on parent facet f (basix: f0
    # X0 + X1 = 1, f1 X0 = 0, f2 X1 = 0) when both ends lie on it
    P0 = Vs[:, [1, 2, 0]]
    P1 = Vs[:, [2, 0, 1]]
    eqs = [lambda p: p[..., 0] + p[..., 1] - 1.0, lambda p: p[..., 0], lambda p: p[..., 1]]
    on = np.full((ns, 3), -1)
    for f, g in enumerate(eqs):
        on[(np.abs(g(P0)) < 1e-12) & (np.abs(g(P1)) < 1e-12)] = f
    sub_ext = np.zeros((nc, ns, 3), dtype=bool)
    m = on >= 0
    sub_ext[:, m] = ext[:, on[m]]
    # a parent edge carries the same points whatever the subdivision of its two cells: its
    # part of the Gauss rule on ``edge_parts`` sub-intervals (sub-edges inside a cell: 1)
    inner = facet_rule("triangle", 2 * k + 1)
    ti, wi = inner.points[:, 0], inner.weights
    edge = facet_rule("triangle", 2 * k + 1, subdivisions=edge_parts // s)
    tp, wp = edge.points[:, 0], edge.weights
    outer = facet_rule("triangle", FACET_DEGREE, subdivisions=FACET_SUBDIVISIONS // s)
    to, wo = outer.points[:, 0], outer.weights
    nqf = max(len(ti), len(tp), len(to) if sub_ext.any() else 0)
    t = np.full((nc, ns, 3, nqf), 0.5)
    wt = np.zeros((nc, ns, 3, nqf))
    inside = on < 0  # (ns, 3) sub-edges inside the cell
    t[:, inside, : len(ti)], wt[:, inside, : len(ti)] = ti, wi
    t[:, ~inside, : len(tp)], wt[:, ~inside, : len(tp)] = tp, wp
    if sub_ext.any():
        t[sub_ext], wt[sub_ext] = 0.5, 0.0
        t[sub_ext, : len(to)], wt[sub_ext, : len(to)] = to, wo
    Xe = P0[None, :, :, None, :] + t[..., None] * (P1 - P0)[None, :, :, None, :]
    Xe = Xe.reshape(nc, ns * 3 * nqf, 2)
    x = push_forward(msh, cells, X)  # (nc, ns nq, 2)
    xe = push_forward(msh, cells, Xe)
    pv = push_forward(msh, cells, Vs.reshape(ns * 3, 2)).reshape(nc, ns, 3, 2)
    p0, p1, po = pv[:, :, [1, 2, 0]], pv[:, :, [2, 0, 1]], pv
    d = p1 - p0
    length = np.linalg.norm(d, axis=-1)
    nrm = np.stack([d[..., 1], -d[..., 0]], axis=-1) / length[..., None]
    nrm *= np.sign(np.einsum("cjei,cjei->cje", nrm, p0 - po))[..., None]
    we = (wt * length[..., None]).reshape(nc, ns, 3 * nqf)
    n = np.broadcast_to(nrm[:, :, :, None, :], (nc, ns, 3, nqf, 2)).reshape(nc, ns, 3 * nqf, 2)
    detJ = cell_geometry(msh, cells, Xq[:1])[2][:, 0]  # affine cells
    wq = (w[None, :] * detJ[:, None]).reshape(nc, ns, nq)
    x = x.reshape(nc, ns, nq, 2)
    xe = xe.reshape(nc, ns, 3 * nqf, 2)
    return cells, X, w, (Xe, *_maps(wq, x, xe, we, n, k))


def _maps(wq, x, xe, we, n, k):
    r"""The maps ``Wn (nc, ns, nq gdim, ne)`` and ``Wi (nc, ns, nq gdim, nq)`` per sub-cell.

    Inputs per (cell, sub-cell): physical points ``x`` with weights ``wq`` (nc, ns, nq), facet
    points ``xe`` with weights ``we`` and outward normals ``n``. The basis L of P_k(T) are the
    monomials of :math:`(x - x_T)/h_T` (centroid, :math:`h_T = |T|^{1/d}`: well scaled). With
    :math:`A = L(x_q)^T M^{-1}`, :math:`M = \sum_q w_q L L^T`:
    :math:`Wn_{qie} = (A L(x_e))_{qe}\, w_e n_{ei}` and
    :math:`Wi_{qip} = -(A\, w_p \partial_i L(x_p))_{qp}`, as batched matrix products, in the
    layout :func:`~.smoothing.smoothed_tables` multiplies with (one product per sub-cell, no
    zero blocks).
    """
    gdim = n.shape[-1]
    vol = wq.sum(axis=2)
    xT = np.einsum("cjq,cjqi->cji", wq, x) / vol[..., None]
    hT = vol ** (1.0 / gdim)
    Lq, dLq = _monomials((x - xT[:, :, None]) / hT[..., None, None], k)
    Le, _ = _monomials((xe - xT[:, :, None]) / hT[..., None, None], k)
    dLq = dLq / hT[..., None, None, None]
    nc, ns, nq, _ = Lq.shape
    M = np.matmul((Lq * wq[..., None]).swapaxes(2, 3), Lq)
    A = np.matmul(Lq, np.linalg.inv(M))  # (nc, ns, nq, nb)
    G = np.matmul(A, Le.swapaxes(2, 3))  # (nc, ns, nq, ne)
    Wn = G[:, :, :, None, :] * (we[..., None] * n).swapaxes(2, 3)[:, :, None]
    B = (dLq * wq[..., None, None]).transpose(0, 1, 4, 3, 2)  # (nc, ns, gdim, nb, nq)
    Wi = -np.matmul(A[:, :, None], B).swapaxes(2, 3)  # (nc, ns, nq, gdim, nq)
    return (Wn.reshape(nc, ns, nq * gdim, -1),
            np.ascontiguousarray(Wi).reshape(nc, ns, nq * gdim, nq))
