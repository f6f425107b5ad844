r"""Collocation constraints at the boundary particles: transformation method and singular kernel.

The rows :math:`u^h(x_I) = g(x_I)` at the particles on :math:`\Gamma_D` (seed eqs. 67–72; with
the boundary singular kernel, eqs. 73–74, they read :math:`d_I = g(x_I)`), for the saddle-point
system of :mod:`.saddle`.
"""

from __future__ import annotations

import warnings

import numpy as np
import numpy.typing as npt

import dolfinx

from ..geometry import _segment_d2, _triangle_d2, cell_diameters, locate, pull_back
from .saddle import _CHUNK, Constraints, _cat, _columns, _dirichlet_facets

__all__ = ["boundary_dofs", "collocation_constraints"]


def _facet_squared_distance(msh, facets, points) -> npt.NDArray[np.float64]:
    """Squared distance from ``points[i]`` to facet ``facets[i]`` (exact for simplex facets)."""
    gdim = msh.geometry.dim
    fx = dolfinx.mesh.entities_to_geometry(msh, msh.topology.dim - 1, facets)
    v = msh.geometry.x[fx][:, :, :gdim]
    p = np.asarray(points, dtype=np.float64)[:, :gdim]
    if v.shape[1] == 2:
        return _segment_d2(p, v[:, 0], v[:, 1])
    if v.shape[1] == 3:
        return _triangle_d2(p, v[:, 0], v[:, 1], v[:, 2])
    p3 = np.zeros((len(p), 3))
    p3[:, :gdim] = p
    return dolfinx.geometry.squared_distance(msh, msh.topology.dim - 1, facets, p3)


def boundary_dofs(asm) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32],
                                npt.NDArray[np.int64]]:
    """Owned enrichment functions whose particle lies on a Γ_D facet, per component.

    Returns:
        (local enrichment dof, component, bc index) of each owned constrained pair.
    """
    W, msh = asm.W, asm.V.mesh
    tdim, bs = msh.topology.dim, W.bs
    fdim = tdim - 1
    cells, lf, comp, which = _dirichlet_facets(asm)
    n_loc = W.im_enr.size_local + W.im_enr.num_ghosts
    xd = np.zeros((n_loc, 3))
    xd[:, 0] = np.nan
    for e, lmap in zip(W.enrichments, W._enr_maps):
        xe = e.dof_coordinates()
        if xe is not None:
            xd[lmap, : xe.shape[1]] = xe
    mark = dolfinx.la.vector(W.im_enr, bs)
    mark.array[:] = 0.0
    bcid = dolfinx.la.vector(W.im_enr, bs)
    bcid.array[:] = 0.0
    on_gamma = dolfinx.la.vector(W.im_enr, 1)  # particles on some Γ_D facet
    on_gamma.array[:] = 0.0
    if len(cells):
        msh.topology.create_connectivity(tdim, fdim)
        c2f = msh.topology.connectivity(tdim, fdim)
        nf = len(c2f.links(0))
        facets = c2f.array.reshape(-1, nf)[cells, lf]
        cd = W.cell_dofs(cells)
        fi, kj = np.nonzero(cd >= 0)
        dofs = cd[fi, kj]
        has_x = np.isfinite(xd[dofs, 0])
        fi, dofs = fi[has_x], dofs[has_x]
        d2 = _facet_squared_distance(msh, facets[fi].astype(np.int32), xd[dofs])
        h = cell_diameters(msh, cells)[fi]
        on = d2 < (1e-9 * h) ** 2
        on_gamma.array[dofs[on]] = 1.0
    # coverage: a Γ_D facet with no particle on Γ_D (on this facet or another one, on any
    # rank) within one spacing of its midpoint is not held by the nodal conditions (e.g.
    # particles jittered off the boundary)
    on_gamma.scatter_reverse(dolfinx.la.InsertMode.add)
    on_gamma.scatter_forward()
    if len(cells):
        near = on_gamma.array[dofs] > 0.0
        gdim = msh.geometry.dim
        fx = dolfinx.mesh.entities_to_geometry(msh, fdim, facets.astype(np.int32))
        mid = msh.geometry.x[fx].mean(axis=1)[:, :gdim]
        dm = np.full(len(cells), np.inf)
        if near.any():
            dd = np.linalg.norm(xd[dofs[near], :gdim] - mid[fi[near]], axis=1)
            np.minimum.at(dm, fi[near], dd)
        spacing = np.full(len(cells), np.inf)
        for e in W.enrichments:
            ls = e.length_scale(cells)
            if ls is not None:
                spacing = np.minimum(spacing, ls)
        uncovered = int(np.sum(dm > 1.01 * spacing))
    else:
        uncovered = 0
    uncovered = msh.comm.allreduce(uncovered)
    if uncovered:
        warnings.warn(
            f"{uncovered} Dirichlet facets have no particle on Γ_D within one particle spacing: "
            "the nodal conditions (transformation / singular kernel) hold only at the particles "
            "on Γ_D. Put particles on the boundary (jitter=0 or Particles.from_points).",
            RuntimeWarning, stacklevel=3,
        )
    if len(cells):
        for cc in range(bs):
            s = on & (comp[fi, cc] > 0)
            np.add.at(mark.array, dofs[s] * bs + cc, 1.0)
            bcid.array[dofs[s] * bs + cc] = which[fi[s], cc] + 1.0
    mark.scatter_reverse(dolfinx.la.InsertMode.add)
    bcid.scatter_reverse(dolfinx.la.InsertMode.insert)
    n_own = W.im_enr.size_local * bs
    idx = np.flatnonzero(mark.array[:n_own] > 0)
    bcv = bcid.array[idx]
    if np.any(bcv <= 0):  # the owner's own mark survives an insert from a rank without it
        bcv = np.maximum(bcv, 1.0)
    return (idx // bs).astype(np.int32), (idx % bs).astype(np.int32), bcv.astype(np.int64) - 1


def collocation_constraints(asm) -> Constraints:
    r"""Rows :math:`u^h(x_I) = g(x_I)` at the particles on Γ_D (eqs. 67, 69).

    Row I holds :math:`D_{IJ} = \psi_J(x_I)` (FE and RK functions, FE values fixed by the bcs
    lifted into q); the owner of the particle owns the row.

    Transformation method (seed section 3.3.3, eqs. 67–72): the conditions are imposed at the
    particles on :math:`\Gamma_D`, :math:`u^h(x_I) = g(x_I)` (eq. 67), by changing the unknowns of
    those particles to their nodal values (eq. 72) and removing the variations
    :math:`\delta u^h(x_I) = 0` (eq. 71). The transformed Galerkin problem is: find d with
    :math:`D d = g` on the boundary particles, such that :math:`a(u^h, v^h) = l(v^h)` for all
    :math:`v^h` with :math:`D v = 0`, where :math:`D_{IJ} = \psi_J(x_I)` are the rows of
    :math:`[D^b\ D^{nb}]` (eq. 69). This is solved here in its equivalent constrained form, the
    saddle-point system of eq. 55 (:func:`~.saddle.saddle_point_system`) with :math:`G^T = D`
    (collocation multipliers at the boundary particles), so :math:`(D^b)^{-1}` of eq. 70 (a dense
    matrix) is never formed; the full transformation (all particles' nodal values as unknowns,
    eq. 72 for every particle) has the same trial and test spaces and therefore the same
    solution; it only changes which unknowns are reported. The boundary singular kernel (seed
    section 3.3.4, eqs. 73–74) makes the RK functions interpolating at the boundary particles
    (:math:`D^b = I`, :math:`D^{nb} = 0`), so the same rows read :math:`d_I = g(x_I)`.

    Both nodal methods impose the data only at the particles: between them the test functions do
    not vanish on :math:`\Gamma_D` and the boundary flux is missing from the weak form, the O(h)
    energy barrier of strong nodal enforcement (measured in ``tests/test_constraints.py``).
    """
    W, msh = asm.W, asm.V.mesh
    comm = msh.comm
    gdim, bs = msh.geometry.dim, W.bs
    dof, cc, which = boundary_dofs(asm)
    n_own = len(dof)
    if comm.allreduce(n_own) == 0:
        raise ValueError(
            "The transformation / singular-kernel method needs particles on the Dirichlet "
            "boundary, and none lies on the Γ_D facets (jittered lattices move them off it). "
            "Use jitter=0, or add boundary particles with Particles.from_points."
        )
    off = comm.exscan(n_own) or 0
    n_glob = comm.allreduce(n_own)
    xd = np.zeros((W.im_enr.size_local + W.im_enr.num_ghosts, gdim))
    for e, lmap in zip(W.enrichments, W._enr_maps):
        xe = e.dof_coordinates()
        if xe is not None:
            xd[lmap] = xe[:, :gdim]
    xp = xd[dof]
    ncells = msh.topology.index_map(msh.topology.dim).size_local
    owned = np.arange(ncells, dtype=np.int32)
    cell = locate(msh, xp, candidates=np.intersect1d(owned, W.cells)) if n_own else np.zeros(
        0, np.int32)
    if np.any(cell < 0):
        raise RuntimeError("A boundary particle is not inside an enriched owned cell.")
    rows_l, cols_l, vals_l = [], [], []
    q = np.zeros(n_own)
    for s0 in range(0, n_own, _CHUNK):
        s = slice(s0, min(s0 + _CHUNK, n_own))
        c = cell[s].astype(np.int32)
        X = pull_back(msh, xp[s], c)[:, None, : msh.topology.dim]
        XiF, XiE, edofs = asm._tables(c, X)
        fe, en = asm._fe_dofs(c), asm._enr_dofs(edofs)
        cols_fe, fe_fixed, cols_en, en_ok = _columns(asm, fe, en)
        r = np.arange(s.start, s.stop)
        comp = cc[s]
        vE = XiE[np.arange(len(c)), 0, comp, :]
        vF = XiF[np.arange(len(c)), 0, comp, :]
        x3 = np.zeros((len(c), 3))
        x3[:, :gdim] = xp[s]
        g = asm._nitsche_values(c, X, x3[:, None, :],
                                np.repeat(which[s][:, None], bs, axis=1))[:, 0, :]
        q[s] = g[np.arange(len(c)), comp] - np.einsum("cj,cj->c", vF * fe_fixed, asm._g[fe])
        rr = np.broadcast_to((off + r)[:, None], vE.shape)
        rows_l += [rr[en_ok], np.broadcast_to((off + r)[:, None], vF.shape)[~fe_fixed]]
        cols_l += [cols_en[en_ok], cols_fe[~fe_fixed]]
        vals_l += [vE[en_ok], vF[~fe_fixed]]
    return Constraints(_cat(rows_l, np.int64), _cat(cols_l, np.int64), _cat(vals_l, np.float64), q,
                       n_own, off, n_glob, xp, np.ones(n_own), cc, np.zeros_like(xp))
