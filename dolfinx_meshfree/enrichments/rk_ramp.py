r"""The conforming P1 ramp that blends a partial RK enrichment to zero (seed eq. 75).

The ramp is :math:`R = \sum_v r_v N^{P1}_v`, with :math:`r_v = 1` at the vertices all of whose
cells have a regular RK moment matrix; the enriched space reproduces the polynomials of the RK
order where :math:`R = 1` (seed eq. 44).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import fem

from ..collective import raised_together
from ..geometry import cell_geometry, tabulate_basis
from ..quadrature.projection import reference_points
from ..quadrature.rules import QuadratureRule
from ..rk.shape_functions import RKShapeFunctions, SingularMomentMatrixError

__all__ = ["apply_ramp", "regular_cells", "vertex_all", "zero_on_facets"]


def vertex_all(
    V1: fem.FunctionSpace, d1: npt.NDArray[np.int32], flag: npt.NDArray[np.bool_]
) -> npt.NDArray[np.float64]:
    """1.0 at the vertices all of whose cells (on any rank) have ``flag``, else 0.0."""
    cnt = dolfinx.la.vector(V1.dofmap.index_map, 1)
    cnt.array[:] = 0.0
    np.add.at(cnt.array, d1[~flag].ravel(), 1.0)
    cnt.scatter_reverse(dolfinx.la.InsertMode.add)
    cnt.scatter_forward()
    return (cnt.array == 0.0).astype(np.float64)


def regular_cells(
    rk: RKShapeFunctions,
    msh: dolfinx.mesh.Mesh,
    V: fem.FunctionSpace,
    V1: fem.FunctionSpace,
    d1: npt.NDArray[np.int32],
    cand: npt.NDArray[np.int64],
    centres: npt.NDArray[np.float64],
    dof_x: npt.NDArray[np.float64],
    covers: bool,
    quadrature_rule: Callable[[], QuadratureRule],
    order: int,
    support: float,
    projected: bool = False,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """The ramp r_v and the active cells, from the cells with a regular moment matrix.

    A cell is regular if the moment matrix is regular at its FE nodes and centroid (and, at
    the edge of a partial cloud, at its quadrature points and the points of a degree-4
    lattice and, for ``projected``, on the blended cells at every point of the projected
    rules, tested on the active cells until the ramp is stable). ``r_v = 1`` at vertices all
    of whose cells are regular.

    Args:
        rk: The RK shape functions of the halo particles.
        msh: The mesh.
        V: The FE space.
        V1: The P1 space of the ramp, with ``d1`` its dofmap on the owned cells.
        d1: P1 dofs (ncells, nv) of the owned cells.
        cand: Candidate particles (ncells, k) of every owned cell, -1 padded.
        centres: Cell centroids (ncells, gdim).
        dof_x: Coordinates of the FE dofs of ``V``.
        covers: The particles were sprinkled over the whole mesh: every cell must be regular.
        quadrature_rule: The enrichment's default rule (its points are tested at the edge).
        order: RK order (for the error message).
        support: Support in particle spacings (for the error message).
        projected: The enrichment integrates with projected gradients: the points of its
            rules (:func:`~dolfinx_meshfree.quadrature.projection.reference_points`) are tested
            at the edge too (without them a contour point of an edge cell was singular in the
            assembly: the Poisson layer demo's cloud at n = 96 and 128).

    Returns:
        The ramp values r_v at the P1 dofs (owned and ghost) and the active-cell flags.

    Raises:
        SingularMomentMatrixError: If a cell of a covering cloud, or every cell, is singular.
    """
    comm = msh.comm
    gdim = msh.geometry.dim
    ncells = len(centres)
    owned = np.arange(ncells, dtype=np.int32)
    has = (cand >= 0).any(axis=1)
    capable = np.zeros(ncells, dtype=bool)
    test_cells = owned[has]
    # (local evaluations before collectives: an error on one rank is raised on every rank)
    with raised_together(comm, "testing the RK moment matrices of the cells"):
        if len(test_cells):
            # each FE node once, with the candidates of one of its cells (a particle whose
            # support covers the node meets every cell of the node, so each of them lists it):
            # 2.6x fewer points than per cell on a P1 triangle mesh; then the centroids
            dofs = V.dofmap.list[test_cells]
            nodes, first = np.unique(dofs.ravel(), return_index=True)
            host = test_cells[first // dofs.shape[1]]
            node_ok = np.zeros(len(dof_x), dtype=bool)
            node_ok[nodes] = rk.evaluate(dof_x[nodes][:, None], cand[host], derivatives=0,
                                         on_singular="mask").ok[:, 0]
            ok = rk.evaluate(centres[test_cells, None], cand[test_cells], derivatives=0,
                             on_singular="mask").ok[:, 0]
            capable[test_cells] = ok & node_ok[dofs].all(axis=1)
    # Where the particles were meant to cover the whole mesh, every cell must be regular:
    # a failure there is a wrong support or order, not the edge of a cloud.
    bad = np.flatnonzero(~capable) if covers else np.zeros(0, np.int64)
    nbad = comm.allreduce(len(bad))
    ncap = comm.allreduce(int(capable.sum()))
    if nbad or ncap == 0:
        if len(bad) and has[bad].all():
            pts = np.concatenate([dof_x[V.dofmap.list[bad]], centres[bad, None]], axis=1)
            rk.evaluate(pts, cand[bad], derivatives=0, on_singular="raise")
        raise SingularMomentMatrixError(
            f"The RK moment matrix (order {order}, support {support} spacings) "
            f"is singular in {nbad if nbad else 'all'} cells"
            + (" of a cloud covering the mesh" if covers else "")
            + ". Increase `support`, lower `order`, or add particles.",
            np.zeros((0, gdim)), np.zeros(0, np.int64), np.zeros(0),
        )
    # the rule's points and an equispaced lattice of degree 4 (vertices, edges, interior):
    # other rules (cut cells, J-integral discs, output) evaluate at other points of the cell
    lattice = basix.create_lattice(msh.basix_cell(), 4, basix.LatticeType.equispaced, True)
    Xq = np.concatenate([quadrature_rule().points, lattice])
    # the projected rules' points (105 on a triangle) on the blended cells only, where the
    # cloud thins out (a singular contour point was found there; on every active cell they
    # made the space 1.7x slower to set up)
    Xp = (reference_points(msh.topology.cell_name(), order,
                           V.element.basix_element.embedded_superdegree) if projected else None)
    sure = np.zeros((2, ncells), dtype=bool)  # regular at Xq / at Xp (tested once)
    for _ in range(4):
        r = vertex_all(V1, d1, capable)
        active = r[d1].max(axis=1) > 0.0
        if covers:
            break
        blended = active & (r[d1].min(axis=1) == 0.0)
        failed = []
        with raised_together(comm, "testing the RK moment matrices of the cells"):
            for s_, (X, want) in enumerate(((Xq, active), (Xp, blended))):
                chk = owned[want & ~sure[s_]] if X is not None else owned[:0]
                if len(chk):
                    xq = cell_geometry(msh, chk, X)[0]
                    okq = rk.evaluate(xq, cand[chk], derivatives=0,
                                      on_singular="mask").ok.all(axis=1)
                    sure[s_, chk[okq]] = True  # the functions do not change: tested once
                    failed.append(chk[~okq])
        failed = np.concatenate(failed) if failed else np.zeros(0, np.int64)
        if comm.allreduce(len(failed)) == 0:
            break
        capable[failed] = False
    return r, active


def zero_on_facets(
    msh: dolfinx.mesh.Mesh,
    V1: fem.FunctionSpace,
    r: npt.NDArray[np.float64],
    facets: npt.NDArray[np.int32],
) -> npt.NDArray[np.float64]:
    r"""The ramp with :math:`r_v = 0` at the vertices of ``facets`` (on any rank).

    Ramp coupling with an FE layer (seed eq. 75): :math:`R = 1 - \sum_{v\in\Gamma} N_v` is 0 on
    these facets and 1 from the second cell layer on.
    """
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    on = dolfinx.la.vector(V1.dofmap.index_map, 1)
    on.array[:] = 0.0
    on.array[fem.locate_dofs_topological(V1, tdim - 1, facets)] = 1.0
    on.scatter_reverse(dolfinx.la.InsertMode.add)
    on.scatter_forward()
    return np.where(on.array > 0.0, 0.0, r)


def apply_ramp(
    V1: fem.FunctionSpace,
    r: npt.NDArray[np.float64],
    full: npt.NDArray[np.bool_],
    cells: npt.NDArray[np.int32],
    X: npt.NDArray[np.floating],
    psi: npt.NDArray[np.float64],
    dpsi: npt.NDArray[np.float64] | None,
) -> None:
    r"""Multiply by the ramp in place: :math:`R\psi`, :math:`R\nabla\psi + \psi\nabla R` (eq. 75).

    Only the blend cells (not ``full``) change; ``psi`` (nc, nq, k) and ``dpsi`` (nc, nq, k, gdim)
    are tabulated on ``cells`` at the reference points ``X`` ((nq, tdim) or (nc, nq, tdim));
    ``dpsi`` None: values only.
    """
    ramp = ~full[cells]
    if np.any(ramp):
        rc = cells[ramp]
        N1, dN1 = tabulate_basis(V1, rc, X if X.ndim == 2 else X[ramp])
        rv = r[V1.dofmap.list[rc]]
        R = np.einsum("cqj,cj->cq", N1, rv)
        dR = np.einsum("cqjd,cj->cqd", dN1, rv)
        p = psi[ramp]
        if dpsi is not None:
            dpsi[ramp] = R[..., None, None] * dpsi[ramp] + p[..., None] * dR[:, :, None, :]
        psi[ramp] = R[..., None] * p
