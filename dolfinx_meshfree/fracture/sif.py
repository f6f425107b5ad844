r"""Stress intensity factors by the domain form of the interaction integral (2D, LEFM, isotropic).

:func:`interaction_integral` integrates the actual field against the auxiliary Williams fields
(:mod:`~.williams`) with a weight :math:`q` on a disc around the tip (:mod:`~.jdomain`);
:func:`stress_intensity_factors` runs it at every tip of a crack from an enriched solution.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import dolfinx

from ..geometry import cell_geometry, cell_node_coordinates
from ..quadrature.rules import QuadratureRule
from . import williams
from .jdomain import (
    DEFAULT_DEGREE,
    DEFAULT_INNER_RATIO,
    DEFAULT_RADIUS_FACTOR,
    DEFAULT_SUBDIVISIONS,
    GradientCallable,
    _boundary_distance,
    _groups,
    _num_vertices,
    _q_at_tip,
    _sif_radius,
    _tip_size,
    _vertex_element,
    analytic_gradient,
    fe_gradient,
)
from .mesh_polygons import owned_polygons

__all__ = [
    "DEFAULT_DEGREE",
    "DEFAULT_SUBDIVISIONS",
    "GradientCallable",
    "analytic_gradient",
    "effective_modulus",
    "fe_gradient",
    "interaction_integral",
    "stress_intensity_factors",
]

#: Cells integrated per vectorised block (bounds the memory of the point arrays).
CHUNK = 4096


def effective_modulus(E: float, nu: float, plane: str = "strain") -> float:
    r""":math:`E^* = E/(1-\nu^2)` (plane strain) or :math:`E` (plane stress)."""
    williams._check_plane(plane)
    return E / (1.0 - nu * nu) if plane == "strain" else E


def _accumulate(msh, grad_u, gc, qg, X, w, t, R, E, nu, plane):
    """Sums of the three integrands (I_I, I_II, J_domain) over cells ``gc``."""
    vel = _vertex_element(msh)
    x, _, detJ, Kinv = cell_geometry(msh, gc, X)
    if X.ndim == 2:
        dphi = vel.tabulate(1, X)[1:3, :, :, 0]  # (2, nq, nv)
        dqr = np.einsum("jqk,ck->cqj", dphi, qg)
    else:
        nq = X.shape[1]
        dphi = vel.tabulate(1, X.reshape(-1, 2))[1:3, :, :, 0].reshape(2, len(gc), nq, -1)
        dqr = np.einsum("jcqk,ck->cqj", dphi, qg)
    dqx = Kinv[..., 0, 0] * dqr[..., 0] + Kinv[..., 1, 0] * dqr[..., 1]  # K^T grad_ref q
    dqy = Kinv[..., 0, 1] * dqr[..., 0] + Kinv[..., 1, 1] * dqr[..., 1]
    c, s = R[0, 0], R[1, 0]
    dq1, dq2 = c * dqx + s * dqy, c * dqy - s * dqx  # tip frame
    wd = (w if w.ndim == 2 else w[None, :]) * detJ
    G = williams._rotate_tensor(np.asarray(grad_u(gc, X), dtype=np.float64)[..., :2, :2], R.T)
    S = williams.hooke(G, E, nu, plane)
    dx, dy = x[..., 0] - t[0], x[..., 1] - t[1]
    z = (c * dx + s * dy) + 1j * (c * dy - s * dx)
    mu, kap = williams.shear_modulus(E, nu), williams.kappa(nu, plane)

    def contract(T1, T2, Wd):
        # sum w [T1_j - Wd delta_1j] q_,j with T1_j = sum_i T1[i, j]
        return np.sum(wd * ((T1[0] - Wd) * dq1 + T1[1] * dq2))

    def first_column_times(A, B):  # sum_i A_i1 B_ij, j = 0, 1
        return (A[..., 0, 0] * B[..., 0, 0] + A[..., 1, 0] * B[..., 1, 0],
                A[..., 0, 0] * B[..., 0, 1] + A[..., 1, 0] * B[..., 1, 1])

    def ddot(A, B):  # A : sym(B) for symmetric A
        return (A[..., 0, 0] * B[..., 0, 0] + A[..., 1, 1] * B[..., 1, 1]
                + A[..., 0, 1] * (B[..., 0, 1] + B[..., 1, 0]))

    out = np.zeros(3)
    out[2] = contract(first_column_times(G, S), None, 0.5 * ddot(S, G))
    for m, (k1, k2) in enumerate(((1.0, 0.0), (0.0, 1.0))):
        with np.errstate(divide="ignore", invalid="ignore"):
            Ga = williams._kolosov(z, williams._williams_potentials(k1, k2), mu, kap, "grad")
        Sa = williams.hooke(Ga, E, nu, plane)
        a1 = first_column_times(Ga, S)
        a2 = first_column_times(G, Sa)
        out[m] = contract((a1[0] + a2[0], a1[1] + a2[1]), None, ddot(S, Ga))
    return out


# --------------------------------------------------------------------------------------------
# the interaction integral
# --------------------------------------------------------------------------------------------
def interaction_integral(
    msh: dolfinx.mesh.Mesh,
    grad_u: GradientCallable,
    tip_position: npt.ArrayLike,
    tip_direction: npt.ArrayLike,
    E: float,
    nu: float,
    plane: str = "strain",
    radius: float | None = None,
    rule: QuadratureRule
    | Callable[[npt.NDArray[np.int32]], tuple[npt.NDArray, npt.NDArray]]
    | None = None,
    cells: npt.ArrayLike | None = None,
    inner_radius: float | None = None,
    degree: int = 1,
) -> dict:
    r"""Mixed-mode stress intensity factors at one crack tip (domain interaction integral).

    For an actual field :math:`(u, \sigma)` and an auxiliary Williams field
    :math:`(u^{aux}, \sigma^{aux})` (:mod:`~.williams`, pure mode I or pure mode II with unit
    SIF), both in the tip frame (:math:`x_1` along the crack growth direction, crack behind the
    tip), Yau–Wang–Corten's interaction integral in the equivalent domain form of Moës, Dolbow &
    Belytschko (1999) is

    .. math::

        I = \int_A \big[\sigma_{ij} u^{aux}_{i,1} + \sigma^{aux}_{ij} u_{i,1}
            - W^{(1,2)} \delta_{1j}\big]\, q_{,j} \, dA, \qquad
        W^{(1,2)} = \sigma_{ij} \varepsilon^{aux}_{ij},

    with a weight :math:`q` equal to 1 near the tip and 0 on the outer boundary of :math:`A`.
    Then :math:`K_I = E^* I^{(I)}/2`, :math:`K_{II} = E^* I^{(II)}/2`, :math:`E^* = E` (plane
    stress) or :math:`E/(1-\nu^2)` (plane strain), and
    :math:`J = (K_I^2 + K_{II}^2)/E^*`. The J-integral
    :math:`J_A = \int_A [\sigma_{ij} u_{i,1} - W \delta_{1j}] q_{,j}\, dA`,
    :math:`W = \tfrac12 \sigma_{ij}\varepsilon_{ij}`, is also returned as an independent check.

    **Weight function.** :math:`q` is the P1/Q1 interpolant on the cell *vertices* of the plateau
    :math:`q(r) = \operatorname{clip}((R - r)/(R - R_{in}), 0, 1)` (:math:`r` = distance to the
    tip). It is piecewise linear (bilinear), so the integrand is smooth inside every cell for smooth
    fields, and only cells whose vertex values of :math:`q` differ have :math:`\nabla q \ne 0`: only
    those are integrated. The cells around the tip have :math:`q \equiv 1` when :math:`R_{in}`
    exceeds their size, so the singular tip cell is never integrated. Any such :math:`q` gives the
    same :math:`I` for an exact (equilibrated, traction-free-faced) field: that is the domain
    independence the tests check. For a general Lipschitz :math:`q` the domain integral equals
    :math:`q(x_{tip})` times the contour integral; when :math:`R_{in}` is below the tip cell size
    (e.g. ``inner_radius=0``, a cone) the interpolant is below 1 at the tip and the result is
    divided by :math:`q_h(x_{tip})` (the singular tip cells are then integrated by the plain rule:
    expect ~1e-3 instead of ~1e-10 for exact fields; a warning is issued).

    **Radius.** Default :math:`R = 4 h_{tip}` (:math:`h_{tip}` the largest diameter of the cells
    touching the tip), :math:`R_{in} = R/2`. :math:`R` is clipped to the distance from the tip to
    the outer boundary (exterior facets, except facets lying on the crack line behind the tip,
    i.e. the faces of a conforming crack), so that :math:`q = 0` on the boundary; the result then
    says ``clipped=True`` (and a warning is issued). Other cracks inside the disc are the caller's
    responsibility (choose ``radius`` smaller than the distance to them).

    **Quadrature.** Default: crack-split Gauss rules on the cells crossed by the crack line,
    sub-cell Gauss rules elsewhere (:func:`~.jdomain._default_groups`). Cells are processed in
    vectorised blocks of ``CHUNK``.

    **MPI.** Sums over owned cells, then one ``allreduce``; the tip cell size and the boundary
    distance are reduced as well, so every rank returns the same values, the same on any number
    of ranks (up to summation order).

    The stress is :math:`\sigma = \lambda^* \operatorname{tr}\varepsilon I +
    2\mu\varepsilon` from ``grad_u`` (:func:`dolfinx_meshfree.fracture.williams.hooke`). Sign of
    :math:`K_{II}`: positive when the shear stress :math:`\sigma_{12}` ahead of the tip is
    positive in the tip frame (:math:`e_1` = ``tip_direction``, :math:`e_2` its
    counter-clockwise normal), i.e. the Williams convention of
    :mod:`dolfinx_meshfree.fracture.williams`.

    Args:
        msh: 2D mesh (triangles or quadrilaterals; gdim 2).
        grad_u: ``grad_u(cells, X) -> (nc, nq, 2, 2)`` displacement gradients
            :math:`\partial u_i/\partial x_j` at reference points of owned cells
            (:func:`fe_gradient`, :func:`analytic_gradient`).
        tip_position: Crack tip.
        tip_direction: Crack growth direction (the crack lies behind the tip).
        E: Young's modulus.
        nu: Poisson ratio.
        plane: ``"strain"`` or ``"stress"``.
        radius: Outer radius :math:`R` of the weight (default ``4 h_tip``; clipped to the
            boundary distance).
        rule: Quadrature on the integrated cells: a reference ``QuadratureRule`` for all of
            them, or ``rule(cells) -> (X, w)`` with ``X (nc, nq, 2)`` and ``w (nc, nq)`` (or
            shared ``(nq, 2)``/``(nq,)``) reference points and weights, or
            ``rule(cells) -> [(group_cells, X, w), ...]`` (local cell ids, per-group
            ``nq``, zero-weight padding allowed; e.g. the cut-cell/tip rules of the X-FEM
            enrichments) for some of the cells, the others getting the default;
            default: crack-split Gauss rules (see above).
        cells: Optional subset of owned local cells to consider (default: all owned cells).
            It must contain every cell of the annulus where :math:`\nabla q \ne 0`,
            otherwise the result is not the interaction integral; cells outside the
            annulus are skipped anyway.
        inner_radius: Radius :math:`R_{in}` of the plateau :math:`q = 1` (default ``R/2``).
        degree: Polynomial degree of the field: an inner radius below ``h_tip / degree``
            gets the warning above (on P2 X-FEM, whose tip cells have the almost-polar rule,
            ``h_tip / 2`` was measured as accurate as larger discs; see ``_sif_radius``).

    Returns:
        dict with ``K_I``, ``K_II``, ``J`` (:math:`(K_I^2+K_{II}^2)/E^*`), ``J_domain``
        (direct J-integral, same weight), ``radius``, ``inner_radius``, ``clipped`` (whether
        :math:`R` was shrunk to the boundary distance), ``boundary_distance``, ``h_tip`` and
        ``num_cells`` (global number of integrated cells).
    """
    if msh.geometry.dim != 2 or msh.topology.dim != 2:
        raise NotImplementedError("interaction_integral supports 2D meshes (gdim = tdim = 2)")
    plane = williams._check_plane(plane)
    comm = msh.comm
    t, R = williams._frame(tip_position, tip_direction)
    nown = msh.topology.index_map(2).size_local
    h_tip = _tip_size(msh, t, comm)
    if not h_tip > 0:
        raise ValueError(f"the crack tip {t.tolist()} is not inside the mesh")
    d_bnd = _boundary_distance(msh, t, R, h_tip, comm)
    Rout = DEFAULT_RADIUS_FACTOR * h_tip if radius is None else float(radius)
    clipped = Rout > d_bnd
    if clipped:
        warnings.warn(
            f"interaction_integral: radius {Rout:.4g} exceeds the distance {d_bnd:.4g} from the "
            "tip to the boundary; shrinking it to that distance",
            stacklevel=2,
        )
        Rout = d_bnd
    Rin = DEFAULT_INNER_RATIO * Rout if inner_radius is None else float(inner_radius)
    if not 0 <= Rin < Rout:
        raise ValueError(f"need 0 <= inner_radius < radius, got {Rin:.4g}, {Rout:.4g}")
    if Rin < h_tip / max(int(degree), 1):
        warnings.warn(
            f"interaction_integral: inner radius {Rin:.4g} is below the tip cell size "
            f"{h_tip:.4g}; the singular tip cells are integrated (less accurate)",
            stacklevel=2,
        )
    if cells is None:  # the owned cells whose bounding box meets the disc
        op = owned_polygons(msh)
        gap = np.maximum(np.maximum(op.boxes[0] - t, t - op.boxes[1]), 0.0)
        cand = op.cells[np.hypot(gap[:, 0], gap[:, 1]) <= Rout * (1 + 1e-12)]
    else:
        cand = np.asarray(cells, dtype=np.int32)
        cand = cand[cand < nown]
    # vertex values of q; integrate only cells where they differ

    def qfun(xv):
        return np.clip((Rout - np.linalg.norm(xv - t, axis=-1)) / (Rout - Rin), 0.0, 1.0)

    nv = _num_vertices(msh)
    xv = cell_node_coordinates(msh, cand)[:, :nv, :2] if len(cand) else np.zeros((0, nv, 2))
    qv = qfun(xv)
    active = (qv.max(axis=1) - qv.min(axis=1)) > 0 if len(cand) else np.zeros(0, bool)
    act, qv = cand[active], qv[active]
    sums = np.zeros(5)  # I_I, I_II, J_domain, number of cells, ranks that failed
    sums[3] = len(act)
    failure = None
    try:
        for idx, X, w in _groups(msh, act, rule, t, R, h_tip) if len(act) else ():
            for lo in range(0, len(idx), CHUNK):
                blk = idx[lo : lo + CHUNK]
                Xb = X if X.ndim == 2 else X[lo : lo + CHUNK]
                wb = w if w.ndim == 1 else w[lo : lo + CHUNK]
                sums[:3] += _accumulate(msh, grad_u, act[blk], qv[blk], Xb, wb, t, R, E, nu,
                                        plane)
    except ValueError as err:  # e.g. a singular RK moment matrix at a disc point: every
        failure, sums[4] = err, 1.0  # rank must learn of it before the reduction, or hang
    sums = comm.allreduce(sums, op=MPI.SUM) if comm.size > 1 else sums
    if sums[4] > 0:
        if failure is not None:
            try:
                raise failure
            finally:  # (else this frame holds the traceback that holds it: a reference
                failure = None  # cycle, which only the cyclic collector frees; see
                # LinearProblem.__del__)
        raise ValueError("interaction_integral: the field could not be evaluated in the disc "
                         "on another rank (its error names the points)")
    q_tip = _q_at_tip(msh, t, qfun, comm) if Rin < h_tip else 1.0
    if not q_tip > 0:
        raise ValueError(f"the weight q vanishes at the tip (radius {Rout:.4g} too small)")
    sums[:3] /= q_tip  # the domain integral equals q(tip) times the contour integral
    Es = effective_modulus(E, nu, plane)
    KI, KII = 0.5 * Es * sums[0], 0.5 * Es * sums[1]
    return {
        "K_I": float(KI),
        "K_II": float(KII),
        "J": float((KI * KI + KII * KII) / Es),
        "J_domain": float(sums[2]),
        "radius": float(Rout),
        "inner_radius": float(Rin),
        "clipped": bool(clipped),
        "boundary_distance": float(d_bnd),
        "h_tip": float(h_tip),
        "num_cells": round(float(sums[3])),
    }


def stress_intensity_factors(
    uh,
    crack,
    E: float,
    nu: float,
    plane: str = "strain",
    radius: float | None = None,
) -> list[dict]:
    r"""K_I, K_II and J at every tip of ``crack`` inside the mesh, from an enriched solution.

    Runs :func:`interaction_integral` per tip with the displacement gradient of ``uh`` (FE plus
    Heaviside/tip enrichment) and the enriched space's own rules on cut and tip cells, so the
    discontinuous and singular fields are integrated as in the assembly.

    Args:
        uh: An :class:`~dolfinx_meshfree.EnrichedFunction` (vector, 2D) or a dolfinx
            Function.
        crack: The :class:`~dolfinx_meshfree.Crack`.
        E: Young's modulus.
        nu: Poisson ratio.
        plane: ``"strain"`` or ``"stress"``.
        radius: Radius of the q-function disc. Default: 90 % of the distance from the tip
            to the boundary and to the other vertices of the crack polyline (the auxiliary
            fields assume straight faces), at least ``4 h_tip``, but not across a kink (a
            vertex off the tip's line by more than 1e-2 rad) unless the disc would be smaller
            than ``2 h_tip / p`` on Pp (on P1 its plateau ``R/2`` still covers the tip
            cells); see ``jdomain._sif_radius``. A disc of fixed physical size makes K
            converge with the mesh (measured: inclined centre crack, beta = 60°, n =
            48/64/80, K_I error 0.20/0.13/0.099 %); a disc shrinking with h keeps a constant
            relative error.

    Returns:
        One dict per tip (in the order of ``crack.tips(mesh)``) with ``K_I``, ``K_II``, ``J``,
        ``tip`` (position), ``direction`` and the integral's diagnostics.
    """
    W = getattr(uh, "W", None)
    msh = W.mesh if W is not None else uh.function_space.mesh

    def rule(cells):
        if W is None:
            return []
        return [b for b in W.quadrature_batches(cells) if b[1].ndim == 3]

    degree = (W.V if W is not None else uh.function_space).element.basix_element.degree
    out = []
    for t in crack.tips(msh):
        R = radius
        if R is None:
            R = _sif_radius(msh, crack, t, degree)
        r = interaction_integral(msh, fe_gradient(uh), t.position, t.direction, E, nu, plane,
                                 radius=R, rule=rule, degree=degree)
        r["tip"], r["direction"] = t.position, t.direction
        out.append(r)
    return out
