r"""Functions on enriched spaces: :math:`u^h = \sum_J N_J a_J + \sum_I \psi_I d_I`."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

import dolfinx
from dolfinx import fem

from .collective import raised_together
from .geometry import (
    PointsOutsideMeshError,
    cell_geometry,
    geometry_dofmap,
    pull_back,
    tabulate_basis,
)
from .quadrature.rules import QuadratureRule, gauss

if TYPE_CHECKING:
    from .space.enriched_space import EnrichedSpace

__all__ = ["EnrichedFunction", "error_norms"]

_CHUNK = 2_000_000


class EnrichedFunction:
    """A function of an :class:`EnrichedSpace`.

    Attributes:
        fe: The dolfinx ``Function`` of the FE coefficients :math:`a_J` (at FE nodes it is the
            value of the enriched field, since the enrichment vanishes there).
        enrichment: Local (owned + ghost) unrolled enrichment coefficients :math:`d_I`.
    """

    def __init__(self, W: EnrichedSpace, name: str = "u"):
        self.W = W
        self.fe = fem.Function(W.V, name=name)
        n = (W.im_enr.size_local + W.im_enr.num_ghosts) * W.bs
        self.enrichment = np.zeros(n)

    @property
    def name(self) -> str:
        """Name of the FE part."""
        return self.fe.name

    def set_from_system(self, x: PETSc.Vec) -> None:
        """Copy coefficients from a ghost-updated monolithic vector."""
        lay = self.W.layout
        with x.localForm() as xl:
            arr = xl.array_r
            self.fe.x.array[:] = arr[lay.fe_to_local]
            self.enrichment[:] = arr[lay.enr_to_local]

    # -- evaluation on cells ----------------------------------------------------------------
    def values_on_cells(
        self, cells: npt.NDArray[np.int32], X: npt.NDArray[np.floating], gradient: bool = True
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
        """Values (nc, nq, bs) and gradients (nc, nq, bs, gdim) at reference points of owned cells.

        Args:
            cells: Owned local cells.
            X: Reference points, (nq, tdim) shared or (nc, nq, tdim) per cell.
            gradient: Also return gradients.
        """
        W = self.W
        V, bs = W.V, W.bs
        cells = np.asarray(cells, dtype=np.int32)
        nq = X.shape[-2]
        gdim = V.mesh.geometry.dim
        val = np.zeros((len(cells), nq, bs))
        grad = np.zeros((len(cells), nq, bs, gdim)) if gradient else None
        if len(cells) == 0:
            return val, grad
        N, dN = tabulate_basis(V, cells, X)
        N = np.broadcast_to(N, (len(cells), nq, N.shape[-1]))
        a = self.fe.x.array[
            (V.dofmap.list[cells][:, :, None] * bs + np.arange(bs)).reshape(len(cells), -1)
        ].reshape(len(cells), -1, bs)
        val += N @ a
        if gradient:
            grad += (dN.swapaxes(2, 3) @ a[:, None]).swapaxes(2, 3)
        enr = np.isin(cells, W.cells)
        if enr.any():
            idx = np.flatnonzero(enr)
            Xe = X if X.ndim == 2 else X[idx]
            t = W.tabulate(cells[idx], Xe)
            d = np.where(
                t.dofs[:, :, None] >= 0, t.dofs[:, :, None] * bs + np.arange(bs), 0
            )
            coef = np.where(t.dofs[:, :, None] >= 0, self.enrichment[d], 0.0)  # (n, k, bs)
            # values and gradients in one batched product of the (n, nq, 1 + gdim, k) table
            # (measured: error_norms of the Poisson layer demo's RK field at n = 64, h/2:
            # 0.47-0.48 s with einsum on the strided views, 0.31-0.38 s)
            out = (t.stacked() if gradient else t.psi[:, :, None]) @ coef[:, None]
            val[idx] += out[:, :, 0]
            if gradient:
                grad[idx] += out[:, :, 1:].swapaxes(2, 3)
        return val, grad

    # -- evaluation at points -----------------------------------------------------------------
    def _eval(self, points: npt.NDArray[np.floating], gradient: bool):
        msh = self.W.mesh
        comm = msh.comm
        gdim = msh.geometry.dim
        pts = np.zeros((len(points), 3))
        pts[:, : np.asarray(points).shape[1]] = points
        pod = dolfinx.geometry.determine_point_ownership(msh, pts, 1e-10)
        owner = np.asarray(pod.src_owner)
        dpts = np.asarray(pod.dest_points).reshape(-1, 3)
        dcells = np.asarray(pod.dest_cells, dtype=np.int32)
        dsrc = np.asarray(pod.dest_owner)
        bs = self.W.bs
        width = bs * (gdim + 1 if gradient else 1)
        res = np.full((len(dpts), width), np.nan)
        with raised_together(comm, "Evaluating the enriched field at points"):
            if len(dpts):
                self._eval_owned(dpts, dcells, gradient, res)
        # send results back to the ranks that asked, in the order they were received
        send = [res[dsrc == r] for r in range(comm.size)]
        recv = comm.alltoall(send) if comm.size > 1 else send
        out = np.full((len(points), width), np.nan)
        for r in range(comm.size):
            sel = np.flatnonzero(owner == r)
            if len(sel):
                out[sel] = recv[r]
        bad = ~np.isfinite(out).all(axis=1)
        nbad = comm.allreduce(int(bad.sum()), op=MPI.SUM)
        if nbad:
            raise PointsOutsideMeshError(
                f"{nbad} evaluation point(s) lie outside the mesh, e.g. "
                f"{np.asarray(points)[bad][:3].tolist() if bad.any() else '(on another rank)'}; "
                "pass points inside the domain."
            )
        return out

    def _eval_owned(self, dpts, dcells, gradient: bool, res: npt.NDArray[np.float64]) -> None:
        """The values (and gradients) at the points this rank owns into ``res`` (local)."""
        # dolfinx #4450: points outside the mesh may be claimed; re-check the distance
        msh = self.W.mesh
        tdim, gdim, bs = msh.topology.dim, msh.geometry.dim, self.W.bs
        h = _cell_size(msh, dcells)
        d2 = dolfinx.geometry.squared_distance(msh, tdim, dcells, dpts)
        inside = d2 <= (1e-10 * np.maximum(h, 1.0)) ** 2 + 1e-20
        if inside.any():
            ii = np.flatnonzero(inside)
            X = pull_back(msh, dpts[ii, :gdim], dcells[ii])
            v, g = self.values_on_cells(dcells[ii], X[:, None, :], gradient)
            res[ii, :bs] = v[:, 0]
            if gradient:
                res[ii, bs:] = g[:, 0].reshape(len(ii), -1)

    def eval(self, points: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
        """Values at physical points (n, gdim or 3); collective, any rank may pass any points.

        Returns:
            (n, bs) values; raises :class:`PointsOutsideMeshError` for points outside the mesh.
        """
        return self._eval(np.atleast_2d(points), gradient=False)

    def eval_gradient(self, points: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
        """Gradients (n, bs, gdim) at physical points; collective like :meth:`eval`."""
        out = self._eval(np.atleast_2d(points), gradient=True)
        bs, gdim = self.W.bs, self.W.mesh.geometry.dim
        return out[:, bs:].reshape(len(out), bs, gdim)

    # -- output -------------------------------------------------------------------------------
    def to_dolfinx(self, V_out: fem.FunctionSpace | None = None) -> fem.Function:
        """Interpolate the enriched field into a dolfinx Lagrange space (for VTX/XDMF output).

        Args:
            V_out: Target space on the same mesh with the same value shape (default: a space of
                degree 2 higher than ``W.V``, which shows the enrichment).
        """
        V = self.W.V
        msh = V.mesh
        if V_out is None:
            deg = V.element.basix_element.degree + 2
            shape = () if self.W.bs == 1 else (self.W.bs,)
            V_out = fem.functionspace(msh, ("Lagrange", deg, shape))
        if V_out.mesh.topology is not msh.topology and V_out.mesh is not msh:
            raise ValueError("V_out must be on the mesh of the enriched space.")
        bs = V_out.dofmap.index_map_bs
        if bs != self.W.bs:
            raise ValueError(f"V_out has block size {bs}, the enriched field has {self.W.bs}.")
        X = V_out.element.basix_element.points
        ncells = msh.topology.index_map(msh.topology.dim).size_local
        f = fem.Function(V_out, name=self.name)
        cells = np.arange(ncells, dtype=np.int32)
        per = X.shape[0] * (V.dofmap.list.shape[1] + 64) * bs
        with raised_together(msh.comm, "Interpolating the enriched field (to_dolfinx)"):
            for s in _slices(ncells, per):
                v, _ = self.values_on_cells(cells[s], X, gradient=False)
                d = V_out.dofmap.list[cells[s]]
                idx = (d[:, :, None] * bs + np.arange(bs)).ravel()
                f.x.array[idx] = v.ravel()
        f.x.scatter_forward()
        return f


def _slices(n: int, per_item: int) -> list[slice]:
    step = max(1, _CHUNK // max(per_item, 1))
    return [slice(i, min(i + step, n)) for i in range(0, n, step)]


def _cell_size(msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.float64]:
    x = msh.geometry.x[geometry_dofmap(msh)[cells]]
    return np.linalg.norm(x.max(axis=1) - x.min(axis=1), axis=1)


def error_norms(
    uh: EnrichedFunction,
    u_exact: Callable[[npt.NDArray], npt.NDArray],
    grad_exact: Callable[[npt.NDArray], npt.NDArray] | None = None,
    degree: int | None = None,
    quadrature: QuadratureRule | None = None,
) -> dict[str, float]:
    r"""L2 and H1-seminorm errors, integrated with the enriched quadrature on enriched cells.

    The cells of a :class:`~dolfinx_meshfree.Void` are not part of the body: cells entirely in
    it are skipped, cut cells are integrated over their material part (their default rule).

    Args:
        uh: The enriched function.
        u_exact: x (gdim, n) -> (n,) scalar values or (bs, n).
        grad_exact: x (gdim, n) -> (gdim, n) for a scalar, (bs, gdim, n) for a vector field.
        degree: Gauss degree on FE-only cells (default 2p + 4).
        quadrature: Rule on enriched cells (default: the space's enriched rule).

    Returns:
        ``{"L2": ||u - u_h||, "H1_semi": |u - u_h|_1, "H1": ..., "L2_exact": ||u||, ...}``
        (all summed over ranks).
    """
    W = uh.W
    msh = W.mesh
    tdim = msh.topology.dim
    ncells = msh.topology.index_map(tdim).size_local
    p = W.V.element.basix_element.degree
    fe_rule = gauss(msh.topology.cell_name(), degree if degree is not None else 2 * p + 4)
    mask = np.zeros(ncells, dtype=bool)
    mask[W.cells] = True
    mask[W.void_cells] = True  # not the body: no error there
    sums = np.zeros(4)
    fe_cells = np.flatnonzero(~mask).astype(np.int32)
    # enriched cells in the body (an enrichment may also be active on void cells)
    body = np.setdiff1d(W.cells, W.void_cells).astype(np.int32)
    batches = [(fe_cells, fe_rule.points, fe_rule.weights)]
    if quadrature is not None:
        batches.append((body, quadrature.points, quadrature.weights))
    else:
        batches += W.quadrature_batches(body)
    with raised_together(msh.comm, "error_norms"):
        _error_sums(uh, u_exact, grad_exact, batches, sums)
    sums = msh.comm.allreduce(sums, op=MPI.SUM)
    out = {"L2": float(np.sqrt(sums[0])), "L2_exact": float(np.sqrt(sums[2]))}
    if grad_exact is not None:
        out["H1_semi"] = float(np.sqrt(sums[1]))
        out["H1_semi_exact"] = float(np.sqrt(sums[3]))
        out["H1"] = float(np.sqrt(sums[0] + sums[1]))
    return out


def _error_sums(uh, u_exact, grad_exact, batches, sums: npt.NDArray[np.float64]) -> None:
    """The local sums of :func:`error_norms` (squared errors and norms) into ``sums``."""
    W = uh.W
    msh = W.mesh
    gdim, bs = msh.geometry.dim, W.bs
    for cells, Xb, wb in batches:
        per = Xb.shape[-2] * (W.V.dofmap.list.shape[1] + 64) * bs * (gdim + 1)
        for s in _slices(len(cells), per):
            c = cells[s]
            X = Xb if Xb.ndim == 2 else Xb[s]
            x, _, detJ, _ = cell_geometry(msh, c, X)
            wq = (wb[None, :] if wb.ndim == 1 else wb[s]) * detJ
            v, g = uh.values_on_cells(c, X, gradient=grad_exact is not None)
            pts = x.reshape(-1, gdim).T
            ue = np.asarray(u_exact(pts), dtype=np.float64).reshape(bs, -1).T.reshape(v.shape)
            sums[0] += np.einsum("cq,cqb->", wq, (v - ue) ** 2)
            sums[2] += np.einsum("cq,cqb->", wq, ue**2)
            if grad_exact is not None:
                ge = np.asarray(grad_exact(pts), dtype=np.float64).reshape(bs, gdim, -1)
                ge = np.moveaxis(ge, -1, 0).reshape(g.shape)
                sums[1] += np.einsum("cq,cqbd->", wq, (g - ge) ** 2)
                sums[3] += np.einsum("cq,cqbd->", wq, ge**2)
