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

**Reference maps.** On an affine cell :math:`x = JX + b` the projection commutes with the
map: with :math:`q = J\hat q` (so :math:`\nabla\cdot q = \hat\nabla\cdot\hat q`), Nanson's
formula :math:`n\,ds = |\det J|\,J^{-T}\hat n\,d\hat s` and :math:`dx = |\det J|\,dX`, both
sides of the definition are :math:`|\det J|` times those of the reference cell, so
:math:`\Pi\nabla\psi = K^T\,\hat\Pi\hat\nabla\hat\psi` (:math:`K = J^{-1}`). The maps are
therefore made once, on the reference cell, per kind of batch (subdivision, pattern of
exterior facets), and a cell only applies its :math:`K^T` to the reference gradients.

Rules are the 4-tuple batches ``(cells, X (ns nq, tdim), w (ns nq), (Xe (ns ne, tdim),
Wn (ns nq tdim, ns ne), Wi (ns nq tdim, ns nq)))`` read by
:func:`~.smoothing.projected_tables`: ns sub-cells (1, or 4 on triangles up to twice
``PROJECTED_RATIO`` coarser than their particles), each with nq points and ne facet points,
the contour points shared by the points of a sub-cell (unlike the per-point SCNI domains);
the reference gradient at point q of sub-cell j is
:math:`\sum_e Wn_{(jqi), e}\,\psi(Xe_e) + \sum_p Wi_{(jqi), p}\,\psi(X_p)` (block diagonal
over the sub-cells). All arrays are the same on every cell of a batch, so the user's
coefficients and loads are evaluated at X exactly (a ``fem.Expression`` compiled at X), not
interpolated from a lattice as on per-cell rules (which capped cubic RK's L2 rate).
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..geometry import cell_diameters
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
    "reference_points",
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


def projected_rules(
    msh: dolfinx.mesh.Mesh,
    cells: npt.NDArray[np.int32],
    order: int,
    subdivisions: npt.NDArray[np.int64] | None = None,
    edge_parts: int = 1,
    fe_degree: int = 1,
) -> list[tuple]:
    r"""Projected-gradient rules on ``cells`` (module docstring): 4-tuple batches.

    One batch per subdivision and pattern of exterior facets (those take the 16-point boundary
    rule, interior ones 2 points on triangles for k = 1), carrying the maps of the reference
    cell: on an affine cell :math:`\Pi\nabla\psi = K^T\,\hat\Pi\hat\nabla\hat\psi` (module
    docstring), so the maps are made once per kind of batch (and cached).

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
        the reference cell (read-only arrays, shared between batches).
    """
    check_projection(msh)
    cells = np.asarray(cells, dtype=np.int32)
    if len(cells) == 0:
        return []
    k = projected_degree(order, fe_degree)
    qdeg = cell_degree(k, order, fe_degree)
    tri = msh.topology.cell_name() == "triangle"
    sub = (np.ones(len(cells), np.int64) if subdivisions is None or not tri
           else np.asarray(subdivisions))
    ext = exterior_flags(msh, cells)
    code = _pattern_codes(ext)
    out = []
    for sv in np.unique(sub):
        for cv in np.unique(code[sub == sv]):
            rows = np.flatnonzero((sub == sv) & (code == cv))
            flags = tuple(bool(f) for f in ext[rows[0]])
            if tri:
                X, w, maps = _triangle_maps(int(sv), k, flags, edge_parts, qdeg)
            else:
                X, w, maps = _simplex_maps(msh.basix_cell(), k, flags, qdeg)
            out.append((cells[rows], X, w, maps))
    return out


def reference_points(cell_name: str, order: int, fe_degree: int = 1) -> npt.NDArray[np.float64]:
    """Every reference point at which a projected rule of this cell type may evaluate.

    The union over the rules :func:`projected_rules` builds: 1 or (triangles) 2 x 2
    sub-triangles, 1 or 2 parts per edge, interior and exterior facets (a cell's pattern of
    exterior facets takes, facet by facet, the points of one of these), interior points and
    contour points. The RK enrichment tests its moment matrix at them on the cells at the edge
    of a partial cloud (:func:`~dolfinx_meshfree.enrichments.rk_ramp.regular_cells`).
    """
    k = projected_degree(order, fe_degree)
    qdeg = cell_degree(k, order, fe_degree)
    tri = cell_name == "triangle"
    nf = 3 if tri else 4
    pts = []
    for ext in ((False,) * nf, (True,) * nf):
        if tri:
            for s_, parts in ((1, 1), (1, 2), (2, 2)):
                X, _, (Xe, _, _) = _triangle_maps(s_, k, ext, parts, qdeg)
                pts += [X, Xe]
        else:
            X, _, (Xe, _, _) = _simplex_maps(basix.CellType[cell_name], k, ext, qdeg)
            pts += [X, Xe]
    return np.unique(np.round(np.concatenate(pts), 14), axis=0)


def _pattern_codes(ext: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """One integer per cell for its pattern of exterior local facets ``ext (nc, nf)``."""
    return ext.astype(np.int64) @ (1 << np.arange(ext.shape[1], dtype=np.int64))


def _reference_facet_rules(cell: basix.CellType, k: int, ext: tuple[bool, ...]):
    r"""Contour samples of the reference cell: the rule of each local facet mapped onto it.

    Exterior facets (``ext``) take :func:`~.rules.boundary_facet_rule` (the rule of the
    assembler's boundary terms, for the consistency above), interior ones the Gauss rule of
    degree 2k + 1 (exact for the projection of a P_{k+1} function); padding has weight 0.
    Facet f is :math:`X = v_f + J^{ref}_f \hat X`, as in
    :func:`~dolfinx_meshfree.geometry.facet_geometry`. Returns the points ``(nf nqf, tdim)``,
    the weights times the facet measure scale ``(nf nqf,)`` and the outward unit normals
    ``(nf nqf, tdim)``.
    """
    geo = basix.geometry(cell)
    tdim = geo.shape[1]
    fverts = basix.topology(cell)[tdim - 1]
    nf = len(fverts)
    inner, outer = facet_rule(cell, 2 * k + 1), boundary_facet_rule(cell)
    nqf = max(len(inner.weights), len(outer.weights) if any(ext) else 0)
    v0 = geo[[v[0] for v in fverts]]
    Jref = np.asarray(basix.cell.facet_jacobians(cell)).reshape(nf, tdim, tdim - 1)
    nref = np.asarray(basix.cell.facet_outward_normals(cell)).reshape(nf, tdim)
    Xe = np.broadcast_to(v0[:, None, :], (nf, nqf, tdim)).copy()  # padding: weight 0
    we = np.zeros((nf, nqf))
    for f in range(nf):
        r = outer if ext[f] else inner
        Xe[f, : len(r.weights)] += r.points @ Jref[f].T
        we[f, : len(r.weights)] = r.weights * np.sqrt(np.linalg.det(Jref[f].T @ Jref[f]))
    n = np.broadcast_to((nref / np.linalg.norm(nref, axis=1, keepdims=True))[:, None],
                        (nf, nqf, tdim))
    return Xe.reshape(-1, tdim), we.reshape(-1), n.reshape(-1, tdim)


@functools.lru_cache(maxsize=64)
def _simplex_maps(cell: basix.CellType, k: int, ext: tuple[bool, ...], qdeg: int):
    """``(X, w, (Xe, Wn, Wi))`` of the reference cell in one projection (tetrahedra)."""
    X, w = basix.make_quadrature(cell, qdeg)
    Xe, we, n = _reference_facet_rules(cell, k, ext)
    Wn, Wi = _maps(w[None, None], X[None, None], Xe[None, None], we[None, None],
                   n[None, None], k)
    return _frozen(X, w, Xe, Wn[0], Wi[0])


@functools.lru_cache(maxsize=64)
def _triangle_maps(s: int, k: int, ext: tuple[bool, bool, bool], edge_parts: int, qdeg: int):
    """``(X, w, (Xe, Wn, Wi))`` of the reference triangle split into ``s x s`` sub-triangles.

    One projection per sub-triangle (the maps are block diagonal over them). A sub-edge on an
    exterior facet (``ext``) takes the part of the boundary rule on it (degree 6 on
    ``4 // s`` sub-intervals: the same points), every other sub-edge the Gauss rule of degree
    2k + 1; a parent edge carries its part of that rule on ``edge_parts`` sub-intervals, so
    that neighbours of different ``s`` sample a shared edge at the same points (else the
    integration constraint breaks there: measured H1 rate -1.9 on a graded cloud).
    """
    b, A = reference_subcells("triangle", s)
    ns = len(b)
    ref = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    Vs = b[:, None, :] + np.einsum("jab,vb->jva", A, ref)  # (ns, 3, 2) sub-cell vertices
    Xq, wq_ref = basix.make_quadrature(basix.CellType.triangle, qdeg)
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
    sub_ext = np.zeros((ns, 3), dtype=bool)
    sub_ext[on >= 0] = np.asarray(ext)[on[on >= 0]]
    inner = facet_rule("triangle", 2 * k + 1)
    edge = facet_rule("triangle", 2 * k + 1, subdivisions=edge_parts // s)
    outer = facet_rule("triangle", FACET_DEGREE, subdivisions=FACET_SUBDIVISIONS // s)
    nqf = max(len(inner.weights), len(edge.weights),
              len(outer.weights) if sub_ext.any() else 0)
    t = np.full((ns, 3, nqf), 0.5)
    wt = np.zeros((ns, 3, nqf))
    for mask, r in ((on < 0, inner), (on >= 0, edge), (sub_ext, outer)):
        if not mask.any():
            continue
        t[mask], wt[mask] = 0.5, 0.0
        t[mask, : len(r.weights)], wt[mask, : len(r.weights)] = r.points[:, 0], r.weights
    Xe = P0[:, :, None, :] + t[..., None] * (P1 - P0)[:, :, None, :]  # (ns, 3, nqf, 2)
    d = P1 - P0
    length = np.linalg.norm(d, axis=-1)
    nrm = np.stack([d[..., 1], -d[..., 0]], axis=-1) / length[..., None]
    nrm *= np.sign(np.einsum("jei,jei->je", nrm, P0 - Vs))[..., None]
    we = (wt * length[..., None]).reshape(1, ns, 3 * nqf)
    n = np.broadcast_to(nrm[:, :, None, :], (ns, 3, nqf, 2)).reshape(1, ns, 3 * nqf, 2)
    Wn, Wi = _maps(w.reshape(1, ns, nq), X.reshape(1, ns, nq, 2),
                   Xe.reshape(1, ns, 3 * nqf, 2), we, n, k)
    return _frozen(X, w, Xe.reshape(ns * 3 * nqf, 2), Wn[0], Wi[0])


def _frozen(X, w, Xe, Wn, Wi):
    """The reference rule in the batch layout, read-only (cached): Wn, Wi block diagonal."""
    ns, nqd, ne = Wn.shape
    nq = Wi.shape[2]
    Wnb = np.zeros((ns, nqd, ns, ne))
    Wib = np.zeros((ns, nqd, ns, nq))
    for j in range(ns):
        Wnb[j, :, j], Wib[j, :, j] = Wn[j], Wi[j]
    arrays = (np.ascontiguousarray(X), np.ascontiguousarray(w), np.ascontiguousarray(Xe),
              Wnb.reshape(ns * nqd, ns * ne), Wib.reshape(ns * nqd, ns * nq))
    for a in arrays:
        a.flags.writeable = False
    return arrays[0], arrays[1], arrays[2:]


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
