r"""Dirichlet data of the enrichment on :math:`\Gamma_D`: options, facets and boundary terms.

``fem.dirichletbc`` fixes FE dofs only; the enrichment does not vanish between the nodes of
:math:`\Gamma_D`, and with the plain weak form this caps the H1 rate near 1. Hence a symmetric
Nitsche term (default), a penalty (seed eqs. 62–66) or the flux term alone on the
:math:`\Gamma_D` facets of enriched cells (:func:`nitsche_blocks`).
"""

from __future__ import annotations

import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import fem

from ..arrays import unique
from ..geometry import cell_diameters, facet_geometry, tabulate_basis
from .cells import contract
from .petsc import chunks

if typing.TYPE_CHECKING:
    from .assembler import EnrichedAssembler

__all__ = [
    "NitscheData",
    "cell_operator_at",
    "dirichlet_facets",
    "dirichlet_values",
    "facet_reference_points",
    "neumann_components",
    "nitsche_blocks",
    "nitsche_length",
]


@dataclass
class NitscheData:
    r"""Enrichment Dirichlet data for the Nitsche term on :math:`\\Gamma_D`.

    Attributes:
        gamma: Dimensionless Nitsche penalty :math:`\\gamma` (default 50).
        method: ``"nitsche"`` (symmetric, penalty γκ/h), ``"penalty"`` (α ∫ u·v = α ∫ g·v only,
            seed eqs. 62–66; variationally inconsistent) or ``"flux"`` (only the boundary flux
            -∫ v·t(u), the non-symmetric consistent weak form of an FE boundary layer).
        alpha: Penalty α of ``method="penalty"`` (absolute).
        values: Optional exact Dirichlet data, a callable x (3, n) -> (bs, n) or (n,); one per
            bc in ``bcs`` order (None entries: the data of
            :func:`~.assembly.dirichlet.boundary_data`, i.e. those recorded by ``dirichletbc``,
            else g itself or its recovery from P1).
        enabled: Switch the Nitsche term off (plain weak form: rates capped, see module doc).
        recovery: Recover the data of P1 bcs along straight edges (:mod:`~.assembly.recovery`).
    """

    gamma: float = 50.0
    method: str = "nitsche"
    alpha: float = 1e6
    values: Sequence[Callable | None] | None = None
    enabled: bool = True
    recovery: bool = True


# -- Γ_D facets ---------------------------------------------------------------------------------
def _num_facets(msh: dolfinx.mesh.Mesh) -> int:
    return len(basix.topology(msh.basix_cell())[msh.topology.dim - 1])


def facet_reference_points(
    msh: dolfinx.mesh.Mesh, Xf: npt.NDArray[np.float64]
) -> list[npt.NDArray[np.float64]]:
    """Facet rule points mapped into the reference cell, one (nq, tdim) array per local facet.

    Computed from basix's reference geometry only, so bitwise identical on every rank.
    """
    cell = msh.basix_cell()
    geom = basix.geometry(cell)
    out = []
    for verts in basix.topology(cell)[msh.topology.dim - 1]:
        v = geom[verts]
        t = v[1 : Xf.shape[1] + 1] - v[0]  # (also a quadrilateral facet: v1 - v0, v2 - v0)
        out.append(np.ascontiguousarray(v[0] + Xf @ t))
    return out


def dirichlet_facets(V: fem.FunctionSpace, W, user_bcs: Sequence[fem.DirichletBC],
                     bc_index: npt.NDArray[np.int64]):
    """Exterior facets of enriched cells whose closure dofs are Dirichlet, per component.

    Args:
        V: The FE space.
        W: The enriched space.
        user_bcs: The user's bcs (Γ_D; not the space's own zeros).
        bc_index: First user bc of each unrolled local FE dof, -1 for none.

    Returns:
        ``None`` (no such facets), or ``((cells, local_facets, comp), which)``: ``comp``
        (nf, bs) 1.0 for the constrained components, ``which`` (nf, bs) the bc of each facet
        and component (-1 where unconstrained).
    """
    msh = V.mesh
    tdim = msh.topology.dim
    fdim = tdim - 1
    if not user_bcs or len(W.cells) == 0:
        return None
    msh.topology.create_connectivity(fdim, tdim)
    ext = dolfinx.mesh.exterior_facet_indices(msh.topology)
    dom = fem.compute_integration_domains(
        fem.IntegralType.exterior_facet, msh.topology, ext
    ).reshape(-1, 2)
    enriched = np.zeros(msh.topology.index_map(tdim).size_local, dtype=bool)
    enriched[W.cells] = True
    dom = dom[enriched[dom[:, 0]]]
    if len(dom) == 0:
        return None
    layout = V.dofmap.dof_layout
    clos = np.array([layout.entity_closure_dofs(fdim, i) for i in range(_num_facets(msh))])
    cells, lf = dom[:, 0].astype(np.int32), dom[:, 1].astype(np.int32)
    d = V.dofmap.list[cells][np.arange(len(cells))[:, None], clos[lf]]
    bs = W.bs
    user = bc_index >= 0  # Γ_D: facets of the user's bcs (not the space's zeros)
    comp = np.stack([user[d * bs + c].all(axis=1) for c in range(bs)], axis=1)
    which = np.stack([bc_index[d[:, 0] * bs + c] for c in range(bs)], axis=1)
    keep = comp.any(axis=1)
    return (cells[keep], lf[keep], comp[keep].astype(np.float64)), np.where(comp, which, -1)[keep]


def neumann_components(gamma_d, msh: dolfinx.mesh.Mesh, cells: npt.NDArray[np.int32],
                       lf: npt.NDArray[np.int32], bs: int) -> npt.NDArray[np.float64] | None:
    r"""Components of the enrichment test functions that keep the user's ``ds`` terms.

    On a Γ_D facet (the facets of :func:`dirichlet_facets`) the enrichment's boundary flux
    :math:`-\int v\cdot P t(u)` is already in the Nitsche term, so a ``ds`` integral of the
    user's forms over the same facet would count the boundary term twice for the constrained
    components and break consistency (the patch test). dolfinx's FE test functions vanish
    there, so for them "Dirichlet wins" holds by construction; the same rule is applied to
    the enrichment. It matters where a facet has all its dofs on Γ_D without being on it: a
    P1 tetrahedron's facet at the corner of a Neumann face, whose three vertices lie on the
    Dirichlet faces around it (the quadratic patch test missed by 1e-2 before).

    Args:
        gamma_d: ``(cells, local_facets, comp)`` of the Γ_D facets, or None.
        msh: The mesh.
        cells: Cells of the ``ds`` pairs ``(n,)``.
        lf: Their local facets ``(n,)``.
        bs: Block size.

    Returns:
        None when no pair is on Γ_D, else ``(n, bs)``: 0.0 for the constrained components of a
        Γ_D facet, 1.0 elsewhere.
    """
    if gamma_d is None or len(cells) == 0:
        return None
    gc, gl, comp = gamma_d
    nf = _num_facets(msh)
    keys = gc.astype(np.int64) * nf + gl
    order = np.argsort(keys)
    want = cells.astype(np.int64) * nf + lf
    pos = np.minimum(np.searchsorted(keys[order], want), max(len(keys) - 1, 0))
    hit = (keys[order][pos] == want) if len(keys) else np.zeros(len(want), dtype=bool)
    if not hit.any():
        return None
    free = np.ones((len(cells), bs))
    free[hit] = 1.0 - comp[order][pos[hit]]
    return free


# -- the boundary terms ---------------------------------------------------------------------------
def cell_operator_at(P, facet_X, cells, lf, X):
    """The cell-integral D of ``a`` (operator ``P``) at facet points (grouped by local facet).

    ``facet_X``: the facet rule in the reference cell per local facet
    (:func:`facet_reference_points`).
    """
    nc, nq = X.shape[:2]
    D = None
    for grp in P.groups:
        if grp.integral_type != "cell":
            continue
        inside = np.isin(cells, P.cells(grp))
        for f in unique(lf[inside]):
            sel = np.flatnonzero(inside & (lf == f))
            Dg = P.evaluate(grp, cells[sel], facet_X[f])
            if D is None:
                D = np.zeros((nc, nq, *Dg.shape[2:]))
            D[sel] += Dg
    return D


def nitsche_blocks(asm: EnrichedAssembler, matrix: bool, vector: bool):
    r"""Element blocks of the Dirichlet term of the enrichment on :math:`\Gamma_D` facets.

    The default (``method="nitsche"``) is the symmetric Nitsche term

    .. math::
        -\int_{\Gamma_D} v\cdot P t(u) - \int_{\Gamma_D} t^*(v)\cdot P(u - g)
        + \int_{\Gamma_D} \frac{\gamma\,\kappa}{h}\,Pv\cdot P(u-g),

    with the flux :math:`t(u)_c = n_d\,\partial(\text{integrand})/\partial(\partial_d v_c)` taken
    from the same D (so it is the traction for elasticity and :math:`\kappa\nabla u\cdot n` for
    diffusion), P the projection on the constrained components, :math:`\kappa` the largest
    diagonal entry of D's gradient block and h the cell diameter (:func:`nitsche_length`). FE
    test functions that are not Dirichlet dofs vanish on :math:`\Gamma_D`, so the FE-FE block
    keeps dolfinx's values. ``"penalty"`` keeps only the last term, with α for γκ/h (seed
    eqs. 62–66); ``"flux"`` only the first.
    """
    cells, lf, comp = asm._nitsche_facets
    for c, P, which, X, x, wq, n, D in _nitsche_points(asm, cells, lf, comp):
        if D is None:
            return
        yield _nitsche_block(asm, c, P, which, X, x, wq, n, D, matrix, vector)


def _nitsche_points(asm: EnrichedAssembler, cells, lf, comp):
    """Batches ``(cells, comp, which, X, x, w ds, n, D)`` of the Γ_D facets.

    The facet rule on facets no level set splits, and on each material piece of the others
    (:func:`~.cut_facets.split_facets`): a void's part of a facet gets no Dirichlet term, and
    each side of an interface its own D.
    """
    from .cut_facets import split_facets

    msh = asm.V.mesh
    whole, pieces = split_facets(asm.W, cells, lf)
    sel = np.flatnonzero(whole)
    for s in chunks(len(sel), 4000):
        e = sel[s]
        c, f = cells[e], lf[e]
        _fr, X, x, wq, n = asm._facet_points(c, f)
        yield (c, comp[e], asm._nitsche_bc[e], X, x, wq, n,
               cell_operator_at(asm._pa, asm._facet_X, c, f, X))
    if pieces is None:
        return
    rule, (pair, s0, s1) = asm._facet_rule, pieces
    for s in chunks(len(pair), 4000):
        e = pair[s]
        c, f, length = cells[e], lf[e], s1[s] - s0[s]
        S = s0[s][:, None] + length[:, None] * rule.points[None, :, 0]
        X, x, dsm, n = facet_geometry(msh, c, f, S[..., None])
        D = None
        for grp in asm._pa.groups:
            if grp.integral_type != "cell":
                continue
            inside = np.flatnonzero(np.isin(c, asm._pa.cells(grp)))
            Dg = asm._operator(asm._pa, grp, c[inside], X[inside], True)
            if D is None:
                D = np.zeros((len(c), X.shape[1], *Dg.shape[2:]))
            D[inside] += Dg
        yield (c, comp[e], asm._nitsche_bc[e], X, x,
               dsm * rule.weights[None, :] * length[:, None], n, D)


def _nitsche_block(asm: EnrichedAssembler, c, P, which, X, x, wq, n, D, matrix, vector):
    """The element blocks of the Dirichlet term on one batch of facet points."""
    msh = asm.V.mesh
    gdim, bs = msh.geometry.dim, asm.W.bs
    gamma = asm.nitsche.gamma
    nc, nq = D.shape[:2]
    Dg = D[:, :, bs:, :].reshape(nc, nq, bs, gdim, -1)
    T = np.einsum("cqd,cqedb->cqeb", n, Dg)  # t(u) = T xi(u)
    Dgt = D[:, :, :, bs:].reshape(nc, nq, -1, bs, gdim)
    Ts = np.einsum("cqd,cqaed->cqea", n, Dgt)  # t*(v) = Ts xi(v)
    kap = np.abs(np.diagonal(D[:, :, bs:, bs:], axis1=2, axis2=3)).max(axis=2)
    beta = gamma * kap / nitsche_length(msh, asm.W, c)[:, None]
    XiF, XiE, edofs = asm._tables(c, X)
    Xi = np.concatenate([XiF, XiE], axis=3)
    Vv = Xi[:, :, :bs, :]
    PV = P[:, None, :, None] * Vv
    Tu = np.matmul(T, Xi)
    Tsv = np.matmul(Ts, Xi)
    w = wq[:, :, None, None]
    blk = {"fe": asm._fe_dofs(c), "en": asm._enr_dofs(edofs), "nitsche": True}
    nF = XiF.shape[3]
    method = asm.nitsche.method
    if method == "penalty":  # seed eqs. 62-66: alpha ∫ u·v, alpha ∫ g·v
        beta = np.full_like(beta, asm.nitsche.alpha)
    if matrix or vector:
        K = np.zeros((nc, Xi.shape[3], Xi.shape[3]))
        if method in ("nitsche", "flux"):
            K -= contract(PV, w * Tu)
        if method == "nitsche":
            K -= contract(Tsv, w * PV)
        if method in ("nitsche", "penalty"):
            K += contract(PV, (w * beta[:, :, None, None]) * PV)
        blk["FF"] = K[:, :nF, :nF]
        blk["FE"] = K[:, :nF, nF:]
        blk["EF"] = K[:, nF:, :nF]
        blk["EE"] = K[:, nF:, nF:]
    if vector:
        g = asm._nitsche_values(c, X, x, which)
        Pg = P[:, None, :] * g
        rhs = np.zeros((nc, Xi.shape[3]))
        if method == "nitsche":
            rhs -= np.einsum("cqai,cqa->ci", Tsv, wq[:, :, None] * Pg)
        if method in ("nitsche", "penalty"):
            rhs += np.einsum("cqai,cqa->ci", PV, (wq * beta)[:, :, None] * Pg)
        blk["bF"] = rhs[:, :nF]
        blk["bE"] = rhs[:, nF:]
    return blk


def nitsche_length(msh: dolfinx.mesh.Mesh, W, cells):
    """Length h of the Nitsche penalty: the cell diameter, or less for finer enrichment.

    The inverse inequality behind the penalty scales with the finest function on the
    cell; with particles finer than the cells (graded clouds) that is √d times the
    smallest particle spacing.
    """
    h = cell_diameters(msh, cells)
    d = msh.geometry.dim
    for e in W.enrichments:
        hs = e.length_scale(cells)
        if hs is not None:
            h = np.minimum(h, np.sqrt(d) * hs)
    return h


def dirichlet_values(V: fem.FunctionSpace, bs: int, g_fe, data, cells, X, x, which):
    """Dirichlet data at facet points, per component from the bc that constrains it.

    Components whose bc has data (:func:`~.assembly.dirichlet.boundary_data`: the exact
    callable, recorded data or the P1 recovery; each returns all ``bs`` components, of which
    the constrained ones are taken) use it; the others use the bc's own values interpolated
    with the FE basis.

    Args:
        V: The FE space.
        bs: Block size.
        g_fe: The bcs' values at the unrolled FE dofs of ``cells`` (nc, ndofs*bs).
        data: Data per user bc (None: the FE interpolant).
        cells: Cells of the facets.
        X: Reference points (nc, nq, tdim).
        x: Physical points (nc, nq, 3).
        which: bc of each facet and component (nc, bs), -1 for none.
    """
    N, _ = tabulate_basis(V, cells, X)
    N = np.broadcast_to(N, (*X.shape[:2], N.shape[-1]))
    gl = g_fe.reshape(len(cells), -1, bs)  # (nc, ndofs, bs)
    g = np.einsum("cqj,cjb->cqb", N, gl)
    for i, d in enumerate(data):
        sel = which == i  # (nc, bs)
        if d is None or not sel.any():
            continue
        rows = np.flatnonzero(sel.any(axis=1))
        Xr = np.broadcast_to(X, (len(cells), *X.shape[1:]))[rows]
        gv = d(cells[rows], Xr, x[rows])
        g[rows] = np.where(sel[rows][:, None, :], gv, g[rows])
    return g
