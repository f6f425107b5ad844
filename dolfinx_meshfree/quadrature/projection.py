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
form is integrated at the points :math:`x_q` of a Gauss rule of degree 2k (3 points on a
triangle for k = 1) with :math:`\psi(x_q)` and :math:`\Pi\nabla\psi(x_q)`. No RK gradient is
evaluated.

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
errors of the 96-point default rule with 3 cell points and 2 points per interior facet.

Rules are the 4-tuple batches ``(cells, X (nc, nq, tdim), w (nc, nq), (Xe (nc, ne, tdim),
Wn (nc, nq, ne, gdim), Wi (nc, nq, nq, gdim)))`` read by
:func:`~.smoothing.smoothed_tables` (the contour points ``Xe`` are shared by the points of a
cell, unlike the per-point SCNI domains).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import basix
import dolfinx

from ..geometry import cell_geometry, facet_geometry
from .rules import boundary_facet_rule, facet_rule

__all__ = [
    "PROJECTED_RATIO",
    "check_projection",
    "projected_degree",
    "projected_rules",
    "projection_available",
]

_CELLS = ("triangle", "tetrahedron")

# Cells with diameter / particle spacing above this keep the Gauss rule. The projected
# gradients are polynomials on the cell, so their accuracy is that of the cell size: with
# particles at the mesh spacing (ratio 1.41 on the lattice's triangles) they match or beat the
# 96-point rule; with particles at half of it (2.8) the error at n = 8 was 1.9x the Gauss
# rule's, and a point stress at a hole (demo_plate_hole.py, 3.5) 4.25 against 2.94 (exact 3).
PROJECTED_RATIO = 2.0


def projected_degree(order: int) -> int:
    """Degree k of the projected gradients for RK order ``order``: ``max(1, order - 1)``.

    k = 0 (one constant gradient per cell, SCNI's cell smoothing) is unstable with the
    hierarchical enrichment (measured: P1 + RK order 1, jitter 0.3, H1 error 5.7 at n = 8, 100x
    the Gauss rule's), so linear gradients are the least.
    """
    return max(1, int(order) - 1)


def projection_available(msh: dolfinx.mesh.Mesh) -> bool:
    """Whether ``msh`` has straight simplices (the cells projected gradients support)."""
    return msh.topology.cell_name() in _CELLS and msh.geometry.cmaps[0].degree == 1


def cell_degree(k: int) -> int:
    """Degree of the cell rule: ``2k`` (exact for the projected stiffness), at least 4.

    Degree 2 (3 points on a triangle) integrates the stiffness as well, but the values
    (mass, reaction, Robin, loads) then rest on 3 points per cell: an L2 projection of P1 +
    RK on them is singular (measured: 2 null pivots). Degree 4 (6 points) keeps it exact.
    """
    return max(2 * k, 4)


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


def _facet_rules(msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32], k: int):
    """Per (cell, local facet): reference facet points and weights, padded to one length.

    Exterior facets take :func:`~.rules.boundary_facet_rule` (the rule of the assembler's
    boundary terms, for the consistency above), interior ones the Gauss rule of degree
    2k + 1 (exact for the projection of a P_{k+1} function). Returns ``Xf (nc, nf, nqf,
    tdim - 1)``, ``wf (nc, nf, nqf)`` (0 on padding), the cells with an exterior facet and the
    number of points of the interior rule.
    """
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim, tdim - 1)
    msh.topology.create_connectivity(tdim - 1, tdim)
    nf = len(basix.topology(msh.basix_cell())[tdim - 1])
    facets = msh.topology.connectivity(tdim, tdim - 1).array.reshape(-1, nf)[cells]
    fmap = msh.topology.index_map(tdim - 1)
    ext = np.zeros(fmap.size_local + fmap.num_ghosts, dtype=bool)
    ext[dolfinx.mesh.exterior_facet_indices(msh.topology)] = True
    on_bnd = ext[facets]  # (nc, nf)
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
    msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32], order: int
) -> list[tuple]:
    r"""Projected-gradient rules on ``cells`` (module docstring): 4-tuple batches.

    Cells with an exterior facet and the others form separate batches (the exterior facets
    take the 16-point boundary rule, the interior ones 2 points on triangles for k = 1).

    Args:
        msh: The mesh (straight simplices, :func:`check_projection`).
        cells: Owned cells.
        order: RK order n; the gradients are projected onto degree :func:`projected_degree`.

    Returns:
        ``[(cells, X (nc, nq, tdim), w (nc, nq), (Xe (nc, ne, tdim), Wn (nc, nq, ne, gdim),
        Wi (nc, nq, nq, gdim)))]``, ``w`` on the reference cell.
    """
    check_projection(msh)
    cells = np.asarray(cells, dtype=np.int32)
    if len(cells) == 0:
        return []
    k = projected_degree(order)
    Xf, wf, bnd, ni = _facet_rules(msh, cells, k)
    X, w = basix.make_quadrature(msh.basix_cell(), cell_degree(k))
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
    # a well-scaled basis of P_k(T): monomials of (x - x_T) / h_T
    vol = wq.sum(axis=1)
    xT = (wq[:, :, None] * x).sum(axis=1) / vol[:, None]
    hT = vol ** (1.0 / tdim)
    Lq, dLq = _monomials((x - xT[:, None]) / hT[:, None, None], k)
    Le, _ = _monomials((xe - xT[:, None]) / hT[:, None, None], k)
    dLq = dLq / hT[:, None, None, None]
    Mm = np.einsum("cq,cqa,cqb->cab", wq, Lq, Lq)
    A = np.einsum("cqa,cab->cqb", Lq, np.linalg.inv(Mm))  # L(x_q)^T M^{-1}
    Wn = np.einsum("cqa,cea,ce,cei->cqei", A, Le, we, n)
    Wi = -np.einsum("cqa,cp,cpai->cqpi", A, wq, dLq)
    Xb = np.broadcast_to(X, (nc, *X.shape)).copy()
    wb = np.broadcast_to(w, (nc, len(w))).copy()
    return cells, Xb, wb, (Xe, Wn, Wi)
