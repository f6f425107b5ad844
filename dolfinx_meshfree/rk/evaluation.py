r"""Batched evaluation of the RK shape functions (Li & Liu 2002, eqs. (30)-(31)).

Groups of points that share a candidate list: which points share the group's basis and which
are evaluated on their own, the chunking that bounds the working set, and the per-chunk kernel
(windows, moments, correction, :math:`\Psi` and its derivatives).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from . import compiled
from .basis import particle_monomials, point_basis
from .diffraction import diffraction_windows
from .kernels import _kernel_components, _kernel_hessian
from .moments import correction_coefficients, factor_moments
from .singular import singular_weights

if TYPE_CHECKING:
    from .shape_functions import RKShapeFunctions

__all__ = ["eval_chunk", "eval_chunk_numpy", "fill_groups", "run_chunks"]

_CHUNK_BYTES = 16e6  # per-chunk working-set budget (measured best ~10-20 MB)

Bad = tuple[
    list[npt.NDArray[np.float64]], list[npt.NDArray[np.int64]], list[npt.NDArray[np.float64]]
]


def fill_groups(
    rk: RKShapeFunctions,
    xa: npt.NDArray[np.float64],
    ca: npt.NDArray[np.int64],
    single: npt.NDArray[np.bool_],
    phi: npt.NDArray[np.float64],
    dphi: npt.NDArray[np.float64] | None,
    ddphi: npt.NDArray[np.float64] | None,
    ok: npt.NDArray[np.bool_],
) -> Bad:
    """Evaluate groups ``xa (g, q, d)`` in place; the points marked ``single`` on their own.

    The other points of a group share one basis (centred at the group's centroid); a single
    point gets the basis centred at itself.

    Returns:
        The failures ``(points, n_neighbours, cond)`` as lists of arrays (empty if none).
    """
    _, q, d = xa.shape
    k = ca.shape[1]
    bad_x: list[npt.NDArray[np.float64]] = []
    bad_nb: list[npt.NDArray[np.int64]] = []
    bad_cond: list[npt.NDArray[np.float64]] = []
    if not single.any():
        ok[:] = run_chunks(rk, xa, ca, phi, dphi, ddphi, bad_x, bad_nb, bad_cond)
        return bad_x, bad_nb, bad_cond
    # groups keeping some points: the single points are replaced by a kept point of the
    # group (their results are overwritten below and not reported)
    idx = np.flatnonzero(~single.all(axis=1))
    if idx.size:
        sm = single[idx]
        xs = xa[idx]
        keep = xs[np.arange(idx.size), np.argmax(~sm, axis=1)]
        xs = np.where(sm[:, :, None], keep[:, None, :], xs)
        p_ = np.zeros((idx.size, q, k))
        d_ = None if dphi is None else np.zeros((*p_.shape, d))
        dd_ = None if ddphi is None else np.zeros((*p_.shape, d, d))
        oks = run_chunks(rk, xs, ca[idx], p_, d_, dd_, bad_x, bad_nb, bad_cond, ignore=sm)
        phi[idx] = p_
        if dphi is not None:
            dphi[idx] = d_
        if ddphi is not None:
            ddphi[idx] = dd_
        ok[idx] = oks
    gi, qi = np.nonzero(single)
    xs = xa[gi, qi][:, None, :]
    p_ = np.zeros((gi.size, 1, k))
    d_ = None if dphi is None else np.zeros((*p_.shape, d))
    dd_ = None if ddphi is None else np.zeros((*p_.shape, d, d))
    oks = run_chunks(rk, xs, ca[gi], p_, d_, dd_, bad_x, bad_nb, bad_cond)
    phi[gi, qi] = p_[:, 0]
    if dphi is not None:
        dphi[gi, qi] = d_[:, 0]
    if ddphi is not None:
        ddphi[gi, qi] = dd_[:, 0]
    ok[gi, qi] = oks[:, 0]
    return bad_x, bad_nb, bad_cond


def run_chunks(
    rk: RKShapeFunctions,
    xa: npt.NDArray[np.float64],
    ca: npt.NDArray[np.int64],
    phi: npt.NDArray[np.float64],
    dphi: npt.NDArray[np.float64] | None,
    ddphi: npt.NDArray[np.float64] | None,
    bad_x: list[npt.NDArray[np.float64]],
    bad_nb: list[npt.NDArray[np.int64]],
    bad_cond: list[npt.NDArray[np.float64]],
    ignore: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.bool_]:
    """Evaluate groups in chunks of bounded memory; collect failures; return ``ok``.

    Failures at points marked in ``ignore`` (g, q) are not collected.
    """
    g, q, d = xa.shape
    k = ca.shape[1]
    if ddphi is None and rk.singular is not None and rk.diffraction is None and g > 1:
        sg = (rk.singular[np.where(ca >= 0, ca, 0)] & (ca >= 0)).any(axis=1)
        if sg.any() and not sg.all() and compiled.kernel(d, rk.order) is not None:
            # the groups without a singular candidate on the compiled kernel, the rest numpy
            ok = np.empty((g, q), dtype=bool)
            for sel in (np.flatnonzero(~sg), np.flatnonzero(sg)):
                p_ = phi[sel]
                d_ = None if dphi is None else dphi[sel]
                ign = None if ignore is None else ignore[sel]
                ok[sel] = run_chunks(rk, xa[sel], ca[sel], p_, d_, None, bad_x, bad_nb,
                                     bad_cond, ign)
                phi[sel] = p_
                if dphi is not None:
                    dphi[sel] = d_
            return ok
    fast = _compiled_kernel(rk, ca, ddphi is not None)
    if fast is not None:
        step = max(g, 1)  # the compiled kernel has no (g, q, k) temporaries
    else:
        nd = 1 + d * (dphi is not None) + len(rk.basis.pairs) * (ddphi is not None)
        n2 = rk.basis.exp2.shape[0]
        per_group = 8 * (q * k * (3 * nd + 8) + k * (n2 + d + 2) + q * nd * (n2 + 3 * rk.m**2))
        step = max(1, int(_CHUNK_BYTES // per_group))
    ok = np.ones((g, q), dtype=bool)
    for g0 in range(0, g, step):
        sl = slice(g0, min(g, g0 + step))
        dsl = None if dphi is None else dphi[sl]
        if fast is not None:
            okc, condc, nbc = fast(rk, xa[sl], ca[sl], phi[sl], dsl)
        else:
            okc, condc, nbc = eval_chunk_numpy(
                rk, xa[sl], ca[sl], phi[sl], dsl, None if ddphi is None else ddphi[sl]
            )
        ok[sl] = okc
        badm = ~okc if ignore is None else ~okc & ~ignore[sl]
        if badm.any():
            bad_x.append(xa[sl][badm])
            bad_nb.append(nbc[badm])
            bad_cond.append(condc[badm])
    return ok


def _compiled_kernel(
    rk: RKShapeFunctions, ca: npt.NDArray[np.int64], second: bool
) -> compiled.Kernel | None:
    """The compiled kernel if it applies, else None.

    It does not apply to Hessians, singular candidates (eq. 73) or diffracted windows (cracks).
    """
    if second or rk.diffraction is not None:
        return None
    if rk.singular is not None and rk.singular[ca[ca >= 0]].any():
        return None
    return compiled.kernel(rk.dim, rk.order)


def eval_chunk(
    rk: RKShapeFunctions,
    x: npt.NDArray[np.float64],
    cand: npt.NDArray[np.int64],
    out_phi: npt.NDArray[np.float64],
    out_dphi: npt.NDArray[np.float64] | None,
    out_ddphi: npt.NDArray[np.float64] | None = None,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Evaluate one chunk of groups in place; return ``(ok, cond, n_neighbours)`` (G, q).

    The compiled kernel (:mod:`.compiled`) where it applies, else :func:`eval_chunk_numpy`
    (Hessians, singular kernels, diffracted windows, or the ``"numpy"`` backend); same results
    to rounding.
    """
    fast = _compiled_kernel(rk, cand, out_ddphi is not None)
    if fast is not None:
        return fast(rk, x, cand, out_phi, out_dphi)
    return eval_chunk_numpy(rk, x, cand, out_phi, out_dphi, out_ddphi)


def eval_chunk_numpy(
    rk: RKShapeFunctions,
    x: npt.NDArray[np.float64],
    cand: npt.NDArray[np.int64],
    out_phi: npt.NDArray[np.float64],
    out_dphi: npt.NDArray[np.float64] | None,
    out_ddphi: npt.NDArray[np.float64] | None = None,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    r"""Evaluate one chunk of groups in place; return ``(ok, cond, n_neighbours)`` (G, q).

    Choice of the centre :math:`c` and scale :math:`s` of the basis :math:`P((\cdot - c)/s)`.
    With :math:`c = x` this is exactly eq. (31) (:math:`P(x) \to P(0)`, :math:`P(x_I) \to
    P((x_I - x)/s)`). For any other fixed centre the two bases differ by an invertible
    (triangular) linear map of the monomials, and for any scale by a diagonal one; both cancel
    in :math:`P^T M^{-1} P`, so :math:`\Psi_I` is independent of :math:`(c, s)`. Each group
    (one cell) therefore uses its centroid as :math:`c` and the mean support radius of its
    candidates as :math:`s`; a single point (``q == 1``) gets :math:`c = x`, i.e. eq. (31)
    literally (or the nearest singular particle, see
    :func:`~dolfinx_meshfree.rk.singular.singular_weights`). (A group whose points lie farther
    than the smallest candidate radius from its centroid is evaluated point by point with
    :math:`c = x`, because a far-off centre conditions like an unshifted basis,
    :math:`\mathrm{cond} \sim (D/a)^{2n}`.) Holding :math:`c, s` fixed per group makes
    :math:`P(x_I)` independent of the evaluation point, so the moment matrices of all points of
    a cell are one matrix product, and the derivatives are simple (with
    :math:`b = M^{-1} P(x)`, :func:`~dolfinx_meshfree.rk.moments.correction_coefficients`):

    .. math::

        \Psi_I = (P_I \cdot b)\, \phi_I, \qquad
        M\, \partial_j b = \partial_j P(x) - (\partial_j M)\, b, \qquad
        \partial_j \Psi_I = (P_I \cdot \partial_j b)\, \phi_I
                          + (P_I \cdot b)\, \partial_j \phi_I.

    The result reproduces every monomial of degree :math:`\le n` (eqs. (37)-(39)) and its
    derivatives (eqs. (40)-(41)) to rounding error.
    """
    g, q, d = x.shape
    k = cand.shape[1]
    tables = rk.basis
    deriv = out_dphi is not None
    second = out_ddphi is not None
    npair = len(tables.pairs)
    nd = 1 + d * deriv + npair * second
    valid = cand >= 0
    all_valid = bool(valid.all())
    ci = cand if all_valid else np.where(valid, cand, 0)
    xp = rk.points[ci]  # (g, k, d)
    ap = rk.radii[ci]  # (g, k)
    inv_a = 1.0 / ap
    centre = x.mean(axis=1)  # (g, d)
    # Padding entries are moved 1e20 away: their window (and all its derivatives) is then
    # exactly 0 without masking passes over the (g, q, k) arrays.
    xk = xp if all_valid else np.where(valid[:, :, None], xp, centre[:, None, :] + 1e20)
    # window phi(x - x_I) on (g, q, k), components of the gradient separately
    dx = [x[:, :, None, i] - xk[:, None, :, i] for i in range(d)]
    if second:
        w, dw, ddw = _kernel_hessian(rk.kernel, rk.shape, dx, inv_a[:, None, :])
    else:
        w, dw = _kernel_components(rk.kernel, rk.shape, dx, inv_a[:, None, :])
        ddw = []
    if rk.diffraction is not None:  # windows cut by cracks, bent around the tips
        hit = diffraction_windows(rk.diffraction, rk.kernel, x, xp, valid, inv_a, w, dw,
                                  rk._amax, deriv)
        if hit and second:
            raise NotImplementedError(
                "second derivatives (derivatives=2) of diffracted RK functions are not "
                "provided (the diffracted distance has a kink at the tip); use derivatives <= 1"
            )
    co = None  # (g, q, k): point coincides with a singular particle (limit t = 0)
    if rk.singular is not None:
        sing = rk.singular[ci] & valid  # (g, k)
        gs = np.flatnonzero(sing.any(axis=1))  # only these groups change
        if gs.size:
            ws, dws, ddws, cos, jns = singular_weights(
                w[gs], [c[gs] for c in dw], [c[gs] for c in ddw], [c[gs] for c in dx],
                inv_a[gs], sing[gs], deriv, rk.singular_power, tables.pairs,
            )
            w[gs] = ws
            if deriv:
                for c, cs in zip(dw, dws, strict=True):
                    c[gs] = cs
            for c, cs in zip(ddw, ddws, strict=True):
                c[gs] = cs
            co = np.zeros(w.shape, dtype=bool)
            co[gs] = cos
            jn = None
            if jns is not None:
                jn = np.full((g, q, 1), -1, dtype=np.int64)
                jn[gs] = jns
            if q == 1 and jn is not None:
                # centre the basis on the nearest singular particle: P(x_n) = e_0 exactly
                sel = np.flatnonzero(jn[:, 0, 0] >= 0)
                centre[sel] = xp[sel, jn[sel, 0, 0]]
    del dx, xk
    # per-group centre and scale (Psi does not depend on them, see the docstring)
    if all_valid:
        scale = ap.mean(axis=1)
    else:
        cnt = valid.sum(axis=1)
        scale = np.where(cnt > 0, (ap * valid).sum(axis=1) / np.maximum(cnt, 1), 1.0)
    inv_s = 1.0 / scale
    # particle monomials up to degree 2n, layout (g, n2, k)
    y = (xp - centre[:, None, :]) * inv_s[:, None, None]
    if not all_valid:
        y[~valid] = 0.0
    n2 = tables.exp2.shape[0]
    hall = particle_monomials(y, tables)
    # moments of phi and of its gradient: (g, q*nd, k) @ (g, k, n2)
    wts = np.empty((g, q, nd, k))
    wts[:, :, 0, :] = w
    if deriv:
        for j in range(d):
            wts[:, :, 1 + j, :] = dw[j]
    for p in range(len(ddw)):
        wts[:, :, 1 + d + p, :] = ddw[p]
    mom = np.matmul(wts.reshape(g, q * nd, k), hall.transpose(0, 2, 1))
    mom = mom.reshape(g * q, nd, n2)
    mmat = mom[:, 0, tables.mom_index]  # (P, m, m)
    # evaluation basis P((x - c)/s) and its x-gradient
    ye = ((x - centre[:, None, :]) * inv_s[:, None, None]).reshape(g * q, d)
    pe = point_basis(ye, tables)
    # Jacobi scaling + Cholesky
    solve, dsc, ok, cond = factor_moments(mmat, rk.cond_max)
    coef = correction_coefficients(mom, pe, inv_s, q, tables, solve, dsc, deriv, second)
    okf = ok & np.isfinite(coef).all(axis=(1, 2))
    if not okf.all():
        coef[~okf] = 0.0
    # Psi_I = phi_I (P_I . b), dPsi_I = phi_I (P_I . db) + dphi_I (P_I . b)
    m = tables.m
    hc = np.matmul(coef.reshape(g, q * nd, m), hall[:, :m, :]).reshape(g, q, nd, k)
    h0 = hc[:, :, 0, :]
    np.multiply(w, h0, out=out_phi)
    if deriv:
        for j in range(d):
            out_dphi[..., j] = w * hc[:, :, 1 + j, :] + dw[j] * h0
    if second:
        # ddPsi_jl = phi ddb_jl.P_I + dphi_j db_l.P_I + dphi_l db_j.P_I + ddphi_jl b.P_I
        for p, (j, l) in enumerate(tables.pairs):
            val = (
                w * hc[:, :, 1 + d + p, :]
                + dw[j] * hc[:, :, 1 + l, :]
                + dw[l] * hc[:, :, 1 + j, :]
                + ddw[p] * h0
            )
            out_ddphi[..., j, l] = val
            if j != l:
                out_ddphi[..., l, j] = val
    okg = okf.reshape(g, q)
    if co is not None and co.any():
        # on a singular particle the values are the limit, Psi_J(x_I) = delta_IJ, exactly
        pc = co.any(axis=2) & okg
        out_phi[pc] = co[pc]
    # neighbour counts are only needed to report failures
    nb = (w > 0.0).sum(axis=2) if not okf.all() else np.zeros((g, q), dtype=np.int64)
    return okg, cond.reshape(g, q), nb
