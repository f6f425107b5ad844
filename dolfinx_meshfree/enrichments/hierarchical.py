r"""The hierarchical RK enrichment: the FE interpolant of every RK function removed (seed eq. 77).

:math:`\bar\Phi_I = \Phi_I - I_h\Phi_I` vanishes at the FE nodes, so ``fem.dirichletbc`` on FE
dofs holds unchanged; by reproduction (seed eqs. 38, 44) its polynomial combinations give the
closed-form null space of the enriched system.
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

from dolfinx import fem

from ..geometry import push_forward, tabulate_basis
from ..rk.shape_functions import RKShapeFunctions

__all__ = ["fe_node_mask", "hierarchical_values", "reproduction_coefficients"]


def fe_node_mask(
    V: fem.FunctionSpace, fe_nodes: npt.NDArray[np.int32] | None
) -> npt.NDArray[np.float64] | None:
    """1.0 at the blocked local FE dofs ``fe_nodes`` (owned and ghost), else 0.0; None: all."""
    if fe_nodes is None:
        return None
    im = V.dofmap.index_map
    mask = np.zeros(im.size_local + im.num_ghosts)
    mask[fe_nodes] = 1.0
    return mask


def hierarchical_values(
    rk: RKShapeFunctions,
    V: fem.FunctionSpace,
    cells: npt.NDArray[np.int32],
    X: npt.NDArray[np.floating],
    cand: npt.NDArray[np.int64],
    dof_x: npt.NDArray[np.float64],
    node_mask: npt.NDArray[np.float64] | None,
    basis: tuple[npt.NDArray, npt.NDArray | None] | None = None,
    derivatives: int = 1,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None, npt.NDArray[np.float64]]:
    r"""Values (nc, nq, k), gradients (nc, nq, k, gdim) of :math:`\bar\Phi_I` (seed eq. 77).

    .. math::
        \bar\Phi_I(x) = \Phi_I(x) - \sum_{J\in B} N_J(x)\,\Phi_I(x_J),

    with B all FE nodes (``node_mask`` None) or the nodes where ``node_mask`` is 1.

    Args:
        rk: The RK shape functions.
        V: The FE space, with ``dof_x`` the coordinates of its dofs.
        cells: Owned cells.
        X: Reference points, (nq, tdim) shared or (nc, nq, tdim) per cell.
        cand: Candidate particles (nc, k) of each cell, -1 padded.
        dof_x: Coordinates of the FE dofs of ``V``.
        node_mask: The nodes B, from :func:`fe_node_mask`.
        basis: ``(N, dN)`` of :func:`~dolfinx_meshfree.geometry.tabulate_basis` on ``cells``
            at ``X``, if the caller has them (else tabulated here; ``dN`` may be None with
            ``derivatives=0``).
        derivatives: 1 (values and gradients) or 0 (values only: the RK gradients are not
            evaluated, e.g. for the projected gradients of
            :mod:`~dolfinx_meshfree.quadrature.projection`).

    Returns:
        ``psi``, ``dpsi`` and ``stack``: values and gradients are views of one array
        ``stack = [psi; grad psi]`` (nc, nq, 1+gdim, k) (see
        :meth:`~.base.EnrichmentTable.stacked`). With ``derivatives=0``: ``dpsi`` is None and
        ``stack`` the view ``psi[:, :, None]`` (nc, nq, 1, k).
    """
    msh = V.mesh
    x = push_forward(msh, cells, X)
    xn = dof_x[V.dofmap.list[cells]]
    nc, nq = x.shape[:2]
    # one evaluation at the quadrature points and the FE nodes (shared per-cell set-up), in
    # the (nc, nq + ndofs, 1 + gdim, k) layout [Phi; grad Phi] the assembler contracts
    if derivatives not in (0, 1):
        raise ValueError(f"derivatives must be 0 or 1, got {derivatives!r}")
    val = rk.evaluate(np.concatenate([x, xn], axis=1), cand, derivatives=derivatives,
                      stacked=derivatives == 1)
    vals = val.phi if derivatives == 0 else val.stack[:, :, 0]
    phin = vals[:, nq:]  # Phi_I(x_J) at the cell's FE nodes, (nc, ndofs, k)
    if node_mask is not None:  # eq. 77 over the nodes B only
        phin = phin * node_mask[V.dofmap.list[cells]][:, :, None]
    N, dN = tabulate_basis(V, cells, X) if basis is None else basis
    if derivatives == 0:
        psi = val.phi[:, :nq]  # a view, in place
        psi -= np.matmul(N, phin)
        return psi, None, psi[:, :, None]
    gdim, nn = dN.shape[3], dN.shape[2]
    # [N; grad N] (nc, nq (1 + gdim), nn): one product gives the interpolant and its gradient
    B = np.empty((nc, nq, 1 + gdim, nn))
    B[:, :, 0] = N
    B[:, :, 1:] = dN.swapaxes(2, 3)
    stack = val.stack[:, :nq]  # a view: cell blocks of nq rows, in place
    stack -= np.matmul(B.reshape(nc, nq * (1 + gdim), nn), phin).reshape(stack.shape)
    return stack[:, :, 0], stack[:, :, 1:].swapaxes(2, 3), stack


def reproduction_coefficients(
    comm: MPI.Comm, xl: npt.NDArray[np.float64], exponents: npt.NDArray[np.int64]
) -> npt.NDArray[np.float64]:
    r"""Coefficients :math:`d_I = q((x_I - x_0)/L)` of the monomials ``exponents`` (n_local, m).

    ``xl`` are the particles of the local functions; :math:`x_0` and L are the centre and the
    largest side of their bounding box over all ranks. By reproduction (seed eq. 38)
    :math:`\sum_I q(x_I)\bar\Phi_I = q - I_h q`, which is zero when the FE space contains q.
    """
    gdim = xl.shape[1]
    lo = np.full(gdim, np.inf) if len(xl) == 0 else xl.min(axis=0)
    hi = np.full(gdim, -np.inf) if len(xl) == 0 else xl.max(axis=0)
    lo, hi = lo.copy(), hi.copy()
    comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
    comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
    y = (xl - 0.5 * (lo + hi)) / max(float(np.max(hi - lo)), 1e-300)
    return np.prod(y[:, None, :] ** exponents[None, :, :], axis=2)
