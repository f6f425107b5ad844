r"""Element blocks of enriched cells: FE and enrichment tables at the enriched rule, D there.

The blocks :math:`\sum_q w_q \Xi_{test}^T D\,\Xi_{trial}` of ``dx`` and ``ds`` integrals that
involve the (hierarchical, seed eq. 77) enrichment, by batched numpy contraction; SCNI-smoothed
gradients (seed eq. 91) replace the gradient rows of the tables.
"""

from __future__ import annotations

import typing

import numpy as np
import numpy.typing as npt

from ..geometry import cell_geometry, facet_geometry, tabulate_basis
from ..quadrature.smoothing import projected_tables, smoothed_tables
from .forms import eta_basis
from .petsc import chunks

if typing.TYPE_CHECKING:
    from .assembler import EnrichedAssembler

__all__ = [
    "bilinear_blocks",
    "blocked_matrix",
    "blocked_vector",
    "cell_blocks",
    "compile_expressions",
    "contract",
    "drop_test_rows",
    "facet_group",
    "facet_points",
    "operator_at",
    "scalar_tables",
    "xi_tables",
]


# -- tables -------------------------------------------------------------------------------------
def scalar_tables(V, W, cells, X, projection=None):
    """Scalar tables S = [N; ∇N] (nc, nq, 1+gdim, n) of FE and enrichment functions.

    ``projection``: ``(Xe, Wn, Wi)`` of a projected-gradient batch: the gradient rows are the
    projected gradients, from values only (:func:`~.quadrature.smoothing.projected_tables`).
    """
    if projection is not None:
        return projected_tables(V, W, cells, X, *projection)
    N, dN = tabulate_basis(V, cells, X)
    N = np.broadcast_to(N, dN.shape[:3])
    t = W.tabulate(cells, X, fe=(V, N, dN))
    SF = np.concatenate([N[:, :, None, :], np.swapaxes(dN, 2, 3)], axis=2)
    SE = t.stacked()
    return SF, SE, t.dofs


def xi_tables(bs: int, S):
    """ξ-table (nc, nq, nξ, n*bs) of the blocked functions from a scalar table."""
    gdim = S.shape[2] - 1
    return eta_basis(bs, gdim, S[:, :, 0, :], np.swapaxes(S[:, :, 1:, :], 2, 3))


def facet_points(msh, rule, cells, lf):
    """Facet rule on (cell, local facet) pairs: rule, reference and physical points, w ds, n."""
    X, x, ds, n = facet_geometry(msh, cells, lf, rule.points)
    return rule, X, x, ds * rule.weights[None, :], n


# -- contraction --------------------------------------------------------------------------------
def _component_rows(bs: int, gdim: int) -> list[npt.NDArray[np.int64]]:
    """Rows of ξ belonging to component c: its value and its gradient."""
    return [np.array([c] + [bs + c * gdim + d for d in range(gdim)]) for c in range(bs)]


def _xi_index(bs: int, gdim: int) -> npt.NDArray[np.int64]:
    """Row of ξ of (scalar table row i, component c), shape (1+gdim, bs)."""
    return np.stack(_component_rows(bs, gdim), axis=1)


def contract(Xi_test, DXi):
    """K[c,i,j] = Σ_{q,a} Xi_test[c,q,a,i] DXi[c,q,a,j] as one batched matmul."""
    nc, nq, na = Xi_test.shape[:3]  # explicit sizes: a void has no functions (last axis 0)
    A = Xi_test.reshape(nc, nq * na, Xi_test.shape[-1])
    B = DXi.reshape(nc, nq * na, DXi.shape[-1])
    return np.matmul(A.transpose(0, 2, 1), B)


_SEPARABLE_MIN_POINTS = 16


def blocked_matrix(bs: int, S_test, D, S_trial, w=None):
    """K[c, k*bs+a, l*bs+b] = Σ_q w_q S_test[:, k]ᵀ D[rows_a, rows_b] S_trial[:, l].

    Exploits the block structure of vector fields: each pair of components uses its
    (1+gdim)² sub-block of D, instead of contracting mostly-zero ξ-tables. Rows i of the
    scalar tables whose ξ-rows are zero in D on the whole batch (the value rows of a
    stiffness operator) are left out of the sums.

    Args:
        bs: Block size.
        S_test: Scalar test table (nc, nq, 1+gdim, nt).
        D: The operator (nc, nq, nξ, nξ), nξ = bs(1+gdim).
        S_trial: Scalar trial table (nc, nq, 1+gdim, ns).
        w: Quadrature weights (nc, nq) by which D is multiplied (None: already in D).

    Returns:
        K (nc, nt*bs, ns*bs), C-contiguous.
    """
    if bs == 1:
        Dw = D if w is None else D * w[:, :, None, None]
        if S_test is S_trial:  # symmetric: K = Bᵀ B with B = sqrt(D) S where D is diagonal
            B = _diagonal_root(Dw, S_trial)
            if B is not None:
                return contract(B, B)
        return contract(S_test, np.matmul(Dw, S_trial))
    xi = _xi_index(bs, S_test.shape[2] - 1)
    nz = np.any(D != 0, axis=(0, 1))
    rows = [i for i in range(len(xi)) if nz[xi[i]].any()]
    cols = [j for j in range(len(xi)) if nz[:, xi[j]].any()]
    # D = w(x) C on each cell: separable, unless the rule is short (the separable form's
    # reordering of K then costs more than the flops it saves; measured, vector P1 + RK2,
    # 600 cells: 6 points 54 -> 19 ms, 12: 55 -> 32 ms, 24: 45 vs 52 ms, 96: 62 vs 212 ms)
    if (w is not None and S_test.shape[1] >= _SEPARABLE_MIN_POINTS
            and bool((D == D[:, :1]).all())):
        return _separable_matrix(S_test, D[:, 0], S_trial, w, xi, rows, cols)
    Dw = D if w is None else D * w[:, :, None, None]
    return _pointwise_matrix(S_test, Dw, S_trial, xi, rows, cols)


def _diagonal_root(Dw, S):
    """``sqrt(Dw) S`` on the rows where the diagonal Dw is not zero (None: not diagonal ≥ 0).

    Then K = Bᵀ B is one batched matmul of a matrix with its own transpose, which numpy
    hands to BLAS's syrk (half the flops of gemm).
    """
    d = np.einsum("cqii->cqi", Dw)
    if np.any(d < 0.0) or np.count_nonzero(Dw) != np.count_nonzero(d):
        return None
    rows = np.flatnonzero(np.any(d != 0.0, axis=(0, 1)))
    if len(rows) and rows[-1] - rows[0] == len(rows) - 1:  # a range: a view, not a copy
        rows = slice(int(rows[0]), int(rows[-1]) + 1)
    return np.multiply(np.sqrt(d[:, :, rows])[..., None], S[:, :, rows])


def _sub_rows(S, rows):
    """The rows ``rows`` of a table (nc, nq, 1+gdim, n), the table itself when all."""
    return S if len(rows) == S.shape[2] else S[:, :, rows]


def _pointwise_matrix(S_test, D, S_trial, xi, rows, cols):
    """Blocked K for a weighted D varying over the points: one T = D S, one matmul.

    T[c,q,i,a,l,b] = Σ_j D[c,q,ξ(i,a),ξ(j,b)] S_trial[c,q,j,l] (einsum over the small j axis,
    no per-point matmuls), then K[c,k,(a,l,b)] = Σ_{q,i} S_test[c,q,i,k] T[c,q,i,(a,l,b)] is
    one batched matmul whose output already has the unrolled layout (k*bs+a, l*bs+b).
    """
    nc, nq = S_test.shape[:2]
    nt, ns, bs = S_test.shape[-1], S_trial.shape[-1], xi.shape[1]
    ri, cj = xi[rows], xi[cols]
    Dp = D[:, :, ri[:, :, None, None], cj[None, None, :, :]]  # (nc, nq, ni, bs, nj, bs)
    T = np.einsum("cqiajb,cqjl->cqialb", Dp, _sub_rows(S_trial, cols), optimize=True)
    A = _sub_rows(S_test, rows).reshape(nc, nq * len(rows), nt)
    # (k, (a, l, b)) is the unrolled layout (k bs + a, l bs + b): no transpose of K
    K = np.matmul(A.transpose(0, 2, 1), T.reshape(nc, nq * len(rows), bs * ns * bs))
    return K.reshape(nc, nt * bs, ns * bs)


def _separable_matrix(S_test, C, S_trial, w, xi, rows, cols):
    """Blocked K for D = w(x) C with C constant on each cell (constant coefficients).

    M[c,i,k,j,l] = Σ_q S_test[c,q,i,k] w S_trial[c,q,j,l] is one batched matmul over the
    points only (the component pairs are not in its inner sum), then
    K[c,k,a,l,b] = Σ_{i,j} C[c,ξ(i,a),ξ(j,b)] M[c,i,k,j,l] a small einsum: about 3x fewer
    flops than contracting D S for bs = 2.
    """
    nc, nq = S_test.shape[:2]
    nt, ns, bs = S_test.shape[-1], S_trial.shape[-1], xi.shape[1]
    if S_test is S_trial and rows == cols and not np.any(w < 0.0):  # M = Aᵀ A: syrk
        A = (np.sqrt(w)[:, :, None, None] * _sub_rows(S_test, rows)).reshape(nc, nq, -1)
        B = A
    else:
        A = _sub_rows(S_test, rows).reshape(nc, nq, len(rows) * nt)
        B = (w[:, :, None, None] * _sub_rows(S_trial, cols)).reshape(nc, nq, len(cols) * ns)
    M = np.matmul(A.transpose(0, 2, 1), B).reshape(nc, len(rows), nt, len(cols), ns)
    Cp = C[:, xi[rows][:, None, :, None], xi[cols][None, :, None, :]]  # (nc, ni, nj, bs, bs)
    K = np.einsum("cikjl,cijab->ckalb", M, Cp, optimize=True)
    return K.reshape(nc, nt * bs, ns * bs)


def blocked_vector(bs: int, S_test, lv):
    """b[c, k*bs+a] = Σ_q S_test[:, k]ᵀ l[rows_a] (weights already in ``lv``)."""
    rows = _component_rows(bs, S_test.shape[2] - 1)
    out = np.empty((S_test.shape[0], S_test.shape[-1] * bs))
    for a in range(bs):
        out[:, a::bs] = np.einsum("cqa,cqak->ck", lv[:, :, rows[a]], S_test)
    return out


def bilinear_blocks(blk: dict, XiF, XiE, D, ff: bool = False) -> None:
    """FE-enrichment, enrichment-FE and enrichment-enrichment (and FE-FE) blocks into ``blk``."""
    DXiE = np.matmul(D, XiE)
    DXiF = np.matmul(D, XiF)
    blk["FE"] = contract(XiF, DXiE)
    blk["EF"] = contract(XiE, DXiF)
    blk["EE"] = contract(XiE, DXiE)
    if ff:
        blk["FF"] = contract(XiF, DXiF)


# -- the operator D (or l) ------------------------------------------------------------------------
def _physical(P, grp, normal: bool = False):
    """The exact point evaluator of an operator of x and Constants only (None otherwise).

    ``normal``: the facet normal is allowed too (a ``ds`` operator on facet pieces).
    """
    from ..enrichments.pu_functions import PhysicalExpression, is_physical

    key = "physical_facet" if normal else "physical"
    if key not in grp._expressions:
        op = grp.operator
        grp._expressions[key] = (
            PhysicalExpression(op, P.mesh.ufl_domain(), P.mesh.geometry.dim)
            if op is not None and is_physical(op, normal=normal) else None)
    return grp._expressions[key]


def operator_at(P, grp, cells, X, lattice, exact=False):
    """D (or l) at reference points: shared points directly, per-cell points exactly or by P2.

    ``fem.Expression`` compiles its points into the kernel. For per-cell (runtime) points on
    cells cut by a level set (``exact``: the ``replaced_cells`` of a ridge or a void) an
    operator of x and Constants only (e.g. a coefficient ``ufl.conditional`` on a level set of
    x, which jumps inside those cells) is evaluated exactly at the physical points
    (:class:`~dolfinx_meshfree.enrichments.pu_functions.PhysicalExpression`). Otherwise, and
    for an operator with Functions, D is evaluated at the Lagrange points of degree
    ``operator_degree`` (the ``lattice`` element) and interpolated with that Lagrange basis:
    exact when D is a polynomial of that degree on the reference cell (constant, DG0, P1/P2
    coefficients on affine cells), otherwise accurate to O(h^(degree+1)); a jump of a
    Function-valued coefficient inside a cell is smeared.
    """
    if X.ndim == 2:
        return P.evaluate(grp, cells, X)
    ev = _physical(P, grp) if exact else None
    if ev is not None and len(cells):
        msh = P.mesh
        x = cell_geometry(msh, cells, X)[0][..., : msh.geometry.dim]
        nc, nq = X.shape[:2]
        return ev(x.reshape(nc * nq, -1)).reshape(nc, nq, *ev.shape)
    Dn = P.evaluate(grp, cells, lattice.points)  # (nc, nn, ...)
    nc, nq, tdim = X.shape
    tab = lattice.tabulate(0, X.reshape(-1, tdim))[0, :, :, 0].reshape(nc, nq, -1)
    return np.einsum("cqn,cn...->cq...", tab, Dn)


def compile_expressions(pa, pl, X_cell, X_lattice, X_nitsche, Xf, Xf_lattice=None) -> None:
    """Compile every pointwise Expression on every rank (JIT compilation is collective).

    ``X_nitsche``: the facet points in the reference cell at which the cell D of ``pa`` is
    needed (the Nitsche term; empty without it); ``Xf``: the facet rule of ``ds`` groups;
    ``Xf_lattice``: the facet lattice of split facets (None: no facet is split).
    """
    e = np.zeros(0, dtype=np.int32)
    for P in (pa, pl):
        for grp in P.groups:
            if grp.integral_type == "cell":
                P.evaluate(grp, e, X_cell)
                P.evaluate(grp, e, X_lattice)
                if P is pa:
                    for X in X_nitsche:
                        P.evaluate(grp, e, X)
            else:
                P.evaluate_facets(grp, e, e, Xf)
                if Xf_lattice is not None:
                    P.evaluate_facets(grp, e, e, Xf_lattice)


# -- the element blocks -------------------------------------------------------------------------
def cell_blocks(asm: EnrichedAssembler, matrix: bool, vector: bool, cells):
    """Element blocks of all cell integrals (of ``a`` and ``L``) on enriched ``cells``.

    The tabulation, operator and contraction steps are called through the assembler's
    methods (``benchmarks/bench_assembly.py`` times them on the instance).
    """
    if len(cells) == 0:
        return
    msh = asm.V.mesh
    ncells = msh.topology.index_map(msh.topology.dim).size_local
    groups = []
    for kind, P in (("a", asm._pa), ("L", asm._pl)):
        if (kind == "a" and not matrix) or (kind == "L" and not vector):
            continue
        for grp in P.groups:
            if grp.integral_type == "cell":
                member = np.zeros(ncells, dtype=bool)
                member[P.cells(grp)] = True
                groups.append((kind, P, grp, member))
    if not groups:
        return
    # FE-FE blocks and FE loads of the cells the plugin integrates instead of dolfinx
    replaced = np.zeros(ncells, dtype=bool)
    replaced[asm.W.replaced_cells] = True
    # a 4-tuple batch carries SCNI smoothing domains (smoothing.py, seed eq. 91) or projected
    # gradients (projection.py): the gradient rows of the tables are replaced by them
    for cb, X, w, *sm in asm.W.quadrature_batches(cells, smoothing=True):
        # points tabulated per cell: SCNI contours per point, projected contours per cell
        nq = X.shape[-2] + (0 if not sm else sm[0][0].shape[-2] * (
            X.shape[-2] if len(sm[0]) == 2 else 1))
        nfun = asm._fe_dofs(cb[:1]).shape[1] + 40 * asm.W.bs
        for s in chunks(len(cb), nq * nfun * 8):
            c = cb[s]
            Xc = X if X.ndim == 2 else X[s]
            wc = w[None, :] if w.ndim == 1 else w[s]
            wq = wc * cell_geometry(msh, c, Xc)[2]
            if sm and len(sm[0]) == 3:  # projected gradients, from values only
                SF, SE, edofs = asm._scalar_tables(c, Xc, sm[0])  # shared maps
            else:
                SF, SE, edofs = asm._scalar_tables(c, Xc)
                if sm:  # SCNI
                    SF, SE = smoothed_tables(asm.W, c, SF, SE, *(a[s] for a in sm[0]))
            ST = (asm._vci_test_tables(SE, edofs, cell_geometry(msh, c, Xc)[0]
                                       [..., : msh.geometry.dim])
                  if asm.W.vci else SE)
            fe, en = asm._fe_dofs(c), asm._enr_dofs(edofs)
            for kind, P, grp, member in groups:
                rows = member[c]
                if not rows.any():
                    continue
                if not rows.all():
                    r = np.flatnonzero(rows)
                    cc, Xr, wr = c[r], (Xc if Xc.ndim == 2 else Xc[r]), wq[r]
                    sf, se, st = SF[r], SE[r], ST[r]
                    blk = {"fe": fe[r], "en": en[r]}
                else:
                    cc, Xr, wr, sf, se, st = c, Xc, wq, SF, SE, ST
                    blk = {"fe": fe, "en": en}
                rep = replaced[cc]
                if kind == "a":  # st: the enrichment test functions (VCI-corrected)
                    D = asm._operator(P, grp, cc, Xr, rep.any())
                    _matrix_blocks(asm, blk, sf, se, st, D, wr, rep)
                else:
                    lv = asm._operator(P, grp, cc, Xr, rep.any()) * wr[:, :, None]
                    blk["bE"] = asm._blocked_vector(st, lv)
                    if rep.any():
                        blk["bF"] = asm._blocked_vector(sf, lv) * rep[:, None]
                yield blk


def _matrix_blocks(asm: EnrichedAssembler, blk: dict, sf, se, st, D, w, rep) -> None:
    """FE-enrichment, enrichment-FE, enrichment-enrichment (and replaced FE-FE) blocks.

    One contraction of the joint tables [FE | enrichment]: the D-weighted trial table is formed
    once for all blocks and the batched matmuls are larger (measured 1.6x faster for vector
    P1 + quadratic RK than contracting the blocks one by one). The whole block goes to
    :func:`~.petsc.insert` as ``K`` (one PETSc call), its FE-FE part zeroed on the cells
    dolfinx integrates.
    """
    trial = np.concatenate([sf, se], axis=3)
    test = trial if st is se else np.concatenate([sf, st], axis=3)
    K = asm._blocked_matrix(test, D, trial, w)
    nf = sf.shape[-1] * asm.W.bs
    K[:, :nf, :nf] *= rep[:, None, None]  # dolfinx integrates the FE-FE block elsewhere
    if rep.any():
        blk["FF"] = K[:, :nf, :nf]
        blk["replace"] = True
    blk["K"] = K  # the whole block, inserted by one call (FE-FE zero where not replaced)
    blk["FE"], blk["EF"], blk["EE"] = K[:, :nf, nf:], K[:, nf:, :nf], K[:, nf:, nf:]


def facet_group(asm: EnrichedAssembler, kind: str, P, grp, cells, lf, free=None):
    """Element blocks of one ``ds`` group of ``a`` (``kind="a"``) or ``L`` on enriched cells.

    ``free`` (nc, bs): 0.0 for the components whose enrichment test rows drop the term (Γ_D
    facets, :func:`~.nitsche.neumann_components`); None: all kept.
    """
    if len(cells) == 0:
        return
    for s in chunks(len(cells), 4000):
        c, f = cells[s], lf[s]
        fr, X, _x, wq, _n = asm._facet_points(c, f)
        XiF, XiE, edofs = asm._tables(c, X)
        blk = {"fe": asm._fe_dofs(c), "en": asm._enr_dofs(edofs)}
        if kind == "a":
            D = P.evaluate_facets(grp, c, f, fr.points) * wq[:, :, None, None]
            asm._bilinear_blocks(blk, XiF, XiE, D)
        else:
            lv = P.evaluate_facets(grp, c, f, fr.points) * wq[:, :, None]
            blk["bE"] = np.einsum("cqa,cqaj->cj", lv, XiE)
        drop_test_rows(blk, None if free is None else free[s], edofs.shape[1])
        yield blk


def drop_test_rows(blk: dict, free, nfun: int) -> None:
    """Zero the enrichment test rows ``j * bs + comp`` of a block where ``free`` (nc, bs) is 0.

    The Γ_D components of a ``ds`` block (:func:`~.nitsche.neumann_components`), in place;
    ``nfun`` enrichment functions per cell; ``free`` None: nothing dropped.
    """
    if free is None:
        return
    rows = np.tile(free, nfun)
    for key in ("EF", "EE"):
        if key in blk:
            blk[key] *= rows[:, :, None]
    if "bE" in blk:
        blk["bE"] *= rows
