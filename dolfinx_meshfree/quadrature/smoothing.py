r"""Stabilized conforming nodal integration (SCNI, seed eqs. 89–91): rules and smoothed tables.

SCNI (Chen et al.) replaces the gradient at an integration point :math:`x_L` by its average over
a smoothing domain :math:`\Omega_L` (:mod:`.smoothing_domains`), a contour integral by the
divergence theorem (seed eq. 91; :func:`scni_rules`). A rule here is the 4-tuple batch
``(cells, X, w, (Xe, Wn))`` read by the assembler:

* ``X`` (nc, nq, tdim): reference points :math:`x_L` in each cell; ``w`` (nc, nq): weights on
  the reference cell (:math:`|\Omega_L| / |\det J|`; 0 for padding).
* ``Xe`` (nc, nq, ne, tdim): reference points on :math:`\partial\Omega_L`, in the same cell;
  ``Wn`` (nc, nq, ne, gdim): contour weight times outward normal divided by :math:`|\Omega_L|`,
  so that :math:`\tilde\nabla\psi(x_q) = \sum_e Wn_{cqe}\,\psi(Xe_{cqe})`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx

from .rules import boundary_facet_rule
from .smoothing_domains import cell_smoothing, voronoi_smoothing

__all__ = [
    "SMOOTHINGS",
    "cell_smoothing",
    "check_smoothing",
    "projected_tables",
    "scni_rules",
    "smoothed_tables",
    "voronoi_smoothing",
]

SMOOTHINGS = ("cell", "voronoi")


def check_smoothing(msh: dolfinx.mesh.Mesh, smoothing: str) -> None:
    """Raise a clear error when ``smoothing`` is not supported on ``msh``.

    Args:
        msh: The mesh.
        smoothing: ``"cell"`` or ``"voronoi"``.
    """
    if smoothing not in SMOOTHINGS:
        raise ValueError(f"smoothing must be one of {SMOOTHINGS}, got {smoothing!r}")
    if smoothing == "voronoi":
        ct = msh.topology.cell_name()
        if msh.topology.dim != 2 or msh.geometry.dim != 2 or ct != "triangle":
            raise NotImplementedError(
                f"SCNI with smoothing='voronoi' needs a 2D triangle mesh (got {ct} in "
                f"{msh.geometry.dim}D); use smoothing='cell' (any cell type) instead."
            )
        if msh.geometry.cmaps[0].degree != 1:
            raise NotImplementedError(
                "SCNI with smoothing='voronoi' needs straight (affine) triangles; use "
                "smoothing='cell' on curved meshes."
            )


def smoothed_tables(
    W,
    cells: npt.NDArray[np.int32],
    SF: npt.NDArray[np.float64],
    SE: npt.NDArray[np.float64],
    Xe: npt.NDArray[np.float64],
    Wn: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""Replace the gradient rows of the scalar tables by the smoothed gradients (eq. 91).

    :math:`\tilde\nabla\psi(x_q) = \sum_e Wn_{cqe}\,\psi(Xe_{cqe})` for the FE basis and the
    enrichment functions, both tabulated in the same cell (so the same enrichment
    candidates, i.e. the same columns as at the points).

    Args:
        W: The :class:`~dolfinx_meshfree.EnrichedSpace`.
        cells: Cells ``(nc,)``.
        SF: FE table ``(nc, nq, 1 + gdim, nF)`` = [N; ∇N] at the points.
        SE: Enrichment table ``(nc, nq, 1 + gdim, nE)`` at the points.
        Xe: Contour points ``(nc, nq, ne, tdim)``.
        Wn: Contour weights times normal over area ``(nc, nq, ne, gdim)``.

    Returns:
        ``(SF, SE)`` with rows ``1:`` smoothed.
    """
    from ..geometry import tabulate_basis

    nc, nq, ne, tdim = Xe.shape
    Xf = Xe.reshape(nc, nq * ne, tdim)
    N, _ = tabulate_basis(W.V, cells, Xf, derivatives=0)
    t = W.tabulate(cells, Xf, derivatives=0)
    NF = np.broadcast_to(N, (nc, nq * ne, N.shape[-1])).reshape(nc, nq, ne, -1)
    NE = t.psi.reshape(nc, nq, ne, -1)
    SF = SF.copy()
    SE = SE.copy()
    SF[:, :, 1:, :] = np.einsum("cqed,cqek->cqdk", Wn, NF)
    SE[:, :, 1:, :] = np.einsum("cqed,cqek->cqdk", Wn, NE)
    return SF, SE


def projected_tables(
    V: dolfinx.fem.FunctionSpace,
    W,
    cells: npt.NDArray[np.int32],
    X: npt.NDArray[np.float64],
    Xe: npt.NDArray[np.float64],
    Wn: npt.NDArray[np.float64],
    Wi: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.int32]]:
    r"""Scalar tables [ψ; Π∇ψ] of FE and enrichment functions with projected gradients.

    The projection of :mod:`.projection` needs values only:
    :math:`\Pi\nabla\psi(x_q) = K^T\bigl(\sum_e Wn_{qe}\psi(Xe_e) + \sum_p Wi_{qp}\,\psi(X_p)
    \bigr)` with the reference maps of the batch and the cell's inverse Jacobian K. All
    functions are evaluated once, at the points and the contour points together (the RK
    enrichment then evaluates its FE interpolant once, and no RK gradient), and the maps of
    all cells are one product.

    Args:
        V: The FE space.
        W: The :class:`~dolfinx_meshfree.EnrichedSpace`.
        cells: Affine cells ``(nc,)``.
        X: Reference points ``(ns nq, tdim)`` (ns sub-cells of nq points).
        Xe: Reference contour points ``(ns ne, tdim)``.
        Wn: Contour map ``(ns nq tdim, ns ne)`` to the reference gradients.
        Wi: Interior map ``(ns nq tdim, ns nq)``.

    Returns:
        ``(SF, SE, dofs)``: the FE and enrichment tables ``(nc, ns nq, 1 + gdim, n)`` as
        :func:`~dolfinx_meshfree.assembly.cells.scalar_tables` returns them, with the
        projected gradients in rows ``1:``.
    """
    from ..geometry import cell_geometry, tabulate_basis

    nc, (nx, tdim) = len(cells), X.shape
    Xall = np.concatenate([X, Xe])
    Wall = np.concatenate([Wi, Wn], axis=1)  # samples [X; Xe] -> reference gradients
    K = cell_geometry(V.mesh, cells, X[:1])[3][:, 0]  # (nc, tdim, gdim), affine cells
    gdim = K.shape[2]
    N, _ = tabulate_basis(V, cells, Xall, derivatives=0)
    t = W.tabulate(cells, Xall, fe=(V, N, None), derivatives=0)

    def project(vals: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        n = vals.shape[-1]
        S = np.empty((nc, nx, 1 + gdim, n))
        S[:, :, 0] = vals[:, :nx]
        if vals.strides[0] == 0:  # shared values (the FE basis, a broadcast view): mapped once
            G = np.matmul(Wall, vals[0]).reshape(nx, tdim, n)
            np.einsum("cji,qjk->cqik", K, G, out=S[:, :, 1:])
        else:
            G = np.matmul(Wall, vals).reshape(nc, nx, tdim, n)
            np.einsum("cji,cqjk->cqik", K, G, out=S[:, :, 1:])
        return S

    return project(N), project(t.psi), t.dofs


def scni_rules(
    msh: dolfinx.mesh.Mesh,
    cells: npt.NDArray[np.int32],
    smoothing: str,
    xp: npt.NDArray[np.float64],
) -> list[tuple]:
    r"""SCNI rules on ``cells``: a list with one 4-tuple batch (empty if no cells).

    SCNI replaces the gradient at an integration point :math:`x_L` by its average over a smoothing
    domain :math:`\Omega_L` written, by the divergence theorem, as a contour integral (seed eq. 91),

    .. math::
        \tilde\nabla\psi(x_L) = \frac{1}{|\Omega_L|}\int_{\Omega_L}\nabla\psi\,d\Omega
        = \frac{1}{|\Omega_L|}\oint_{\partial\Omega_L}\psi\,n\,d\Gamma,

    and integrates the weak form with the points :math:`x_L` and weights :math:`|\Omega_L|`. When
    the domains tile :math:`\Omega` the scheme satisfies the integration constraint
    :math:`\sum_L |\Omega_L|\,\tilde\nabla\Phi_I(x_L) = \int_\Gamma \Phi_I\,n\,d\Gamma` (interior
    contour pieces cancel), which with linearly consistent shape functions passes the linear
    patch test; derivatives at the points themselves are never used, so the zero-energy modes of
    direct nodal integration disappear.

    The contour rule is :func:`~dolfinx_meshfree.quadrature.rules.boundary_facet_rule`, the
    rule of the assembler's Nitsche and ``ds`` terms: that is what makes the integration
    constraint hold to round-off.

    Args:
        msh: The mesh.
        cells: Owned cells.
        smoothing: ``"cell"`` or ``"voronoi"``.
        xp: Particle positions (local and halo) for ``"voronoi"``.
    """
    check_smoothing(msh, smoothing)
    cells = np.asarray(cells, dtype=np.int32)
    if len(cells) == 0:
        return []
    if smoothing == "cell":
        fr = boundary_facet_rule(msh.topology.cell_name())
        return [cell_smoothing(msh, cells, fr.points, fr.weights)]
    fr = boundary_facet_rule(msh.topology.cell_name())
    return voronoi_smoothing(msh, cells, xp, facet_rule=(fr.points, fr.weights))
