"""Tests of dolfinx_meshfree.crack and dolfinx_meshfree.cutquad.

Where the reference numbers come from:

* signed distances: hand geometry (distance to a segment or to a kink point, side from the
  left of the walking direction);
* cut-cell moments: the cell polygon is clipped in the test by an independent scalar
  Sutherland-Hodgman routine against the (possibly non-convex) region on the ``+`` side of the
  crack, and the area and moments of the pieces follow from the shoelace-type polygon moment
  formulas (Green's theorem), e.g. ``int x^2 = 1/12 sum (x_i^2 + x_i x_j + x_j^2) c_i`` with
  ``c_i = x_i y_j - x_j y_i``;
* tip integrals of ``r^{-1/2}``: in polar coordinates about the tip,
  ``int_T r^{-1/2} dx = 2/3 int R(theta)^{3/2} d theta`` with ``R`` the distance to the cell
  boundary along the ray; the smooth 1D integral is evaluated by adaptive ``scipy.integrate.quad``
  with break points at the vertex angles (1e-13);
* classification: every cell that the crack divides into two sides of non-zero area (measured
  with the rule itself and, in generic position, with the independent clipping) must be a cut
  or a tip cell; hostile cases (tip on a node / on an edge / within 1e-9 of a node, crack along
  an edge, through a vertex, kink on a vertex) must give finite rules summing to the cell area;
* node sets: counted by hand on a 4 x 4 quadrilateral mesh;
* MPI: this file run as a script under ``mpiexec -n 2`` and ``-n 3`` must give the same marked
  node coordinates and side areas as in serial.
"""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from scipy import integrate

import basix.ufl
import dolfinx
import dolfinx_meshfree  # noqa: F401  (sets up the dolfinx wheel before dolfinx is imported)
from dolfinx import fem, mesh
from dolfinx_meshfree.fracture.crack import Crack, Tip, nodes_within
from dolfinx_meshfree.geometry import cell_geometry, cell_volumes
from dolfinx_meshfree.quadrature.cut import (
    cell_polygons,
    segments_touch_polygons,
    split_cells,
)
from dolfinx_meshfree.quadrature.tip import tip_rule

COMM = MPI.COMM_WORLD
HERE = Path(__file__).parent
TRI, QUAD = mesh.CellType.triangle, mesh.CellType.quadrilateral


def _square(n, ct=TRI, perturb=0.0, comm=COMM):
    msh = mesh.create_unit_square(comm, n, n, ct)
    if perturb:
        x = msh.geometry.x
        inner = np.all((x[:, :2] > 1e-12) & (x[:, :2] < 1 - 1e-12), axis=1)
        # a deterministic function of the node position: the same on every rank
        xi = x[inner]
        h1 = np.mod(np.sin(xi[:, 0] * 12.9898 + xi[:, 1] * 78.233) * 43758.5453, 1.0)
        h2 = np.mod(np.sin(xi[:, 0] * 39.3468 + xi[:, 1] * 11.135) * 24634.6345, 1.0)
        x[inner, :2] += perturb / n * (np.stack([h1, h2], axis=1) - 0.5)
    return msh


def _degree2(msh):
    """Straight-sided P2/Q2 geometry on the vertices of a (serial) degree-1 mesh."""
    V2 = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    el = basix.ufl.element("Lagrange", msh.basix_cell(), 2, shape=(2,))
    x = V2.tabulate_dof_coordinates()[:, :2]
    return mesh.create_mesh(MPI.COMM_SELF, V2.dofmap.list.astype(np.int64), el, x)


# --------------------------------------------------------------------------------------------
# independent polygon tools (scalar, test-only)
# --------------------------------------------------------------------------------------------
def _clip_convex(subject, clip):
    """Sutherland-Hodgman: ``subject`` (any simple polygon) clipped by a convex CCW ``clip``."""
    out = [np.asarray(p, float) for p in subject]
    m = len(clip)
    for i in range(m):
        a, b = np.asarray(clip[i], float), np.asarray(clip[(i + 1) % m], float)
        inp, out = out, []
        if not inp:
            break

        def inside(p, a=a, b=b):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0

        def inter(p, q, a=a, b=b):
            d1 = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
            d2 = (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
            return p + d1 / (d1 - d2) * (q - p)

        for k in range(len(inp)):
            p, q = inp[k], inp[(k + 1) % len(inp)]
            if inside(p):
                out.append(p)
                if not inside(q):
                    out.append(inter(p, q))
            elif inside(q):
                out.append(inter(p, q))
    return out


def _moments(poly):
    """Integrals of 1, x, y, x^2, xy, y^2 over a polygon (shoelace / Green's theorem)."""
    if len(poly) < 3:
        return np.zeros(6)
    P = np.asarray(poly)
    x, y = P[:, 0], P[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    c = x * yn - xn * y
    return np.array([
        c.sum() / 2,
        ((x + xn) * c).sum() / 6,
        ((y + yn) * c).sum() / 6,
        ((x * x + x * xn + xn * xn) * c).sum() / 12,
        ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * c).sum() / 24,
        ((y * y + y * yn + yn * yn) * c).sum() / 12,
    ])


def _monomials(x):
    return np.stack([np.ones(x.shape[:-1]), x[..., 0], x[..., 1], x[..., 0] ** 2,
                     x[..., 0] * x[..., 1], x[..., 1] ** 2], axis=-1)


def _rule_moments(rule, sgn):
    f = _monomials(rule.x)
    wd = np.where(rule.side == sgn, rule.wdet, 0.0)
    return np.einsum("cq,cqk->ck", wd, f)


# --------------------------------------------------------------------------------------------
# construction and level sets
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "pts, msg",
    [
        ([[0.0, 0.0]], "at least 2"),
        ([[0.0, 0.0], [0.0, 0.0]], "at least 2"),
        ([[0, 0, 0], [1, 0, 0]], "2D"),
        ([[0, 0], [1, 0], [1, 0], [2, 1]], "zero length"),
        ([[0, 0], [1, 0], [0.5, 0]], "folds back"),
        ([[0, 0], [np.nan, 1]], "finite"),
    ],
)
def test_invalid_cracks(pts, msg):
    with pytest.raises(ValueError, match=msg):
        Crack(pts)


def test_signed_distance_straight():
    c = Crack([[0.0, 0.0], [1.0, 0.0]])
    x = np.array([[0.5, 0.3], [0.5, -0.2], [1.5, 0.5], [-1.0, -1.0], [0.25, 0.0]])
    ref = [0.3, -0.2, math.sqrt(0.5), -math.sqrt(2.0), 0.0]
    assert np.allclose(c.signed_distance(x), ref, atol=1e-15)
    tip = Tip(np.array([1.0, 0.0]), np.array([1.0, 0.0]), 1, c)
    assert np.allclose(c.tangential(x, tip), x[:, 0] - 1.0)
    _r, th = c.polar(np.array([[0.0, 1e-9], [0.0, -1e-9], [2.0, 0.0]]), tip)
    assert np.allclose(np.abs(th[:2]), math.pi, atol=1e-8) and th[0] > 0 > th[1]
    # snapping: |phi| < snap h moves to +snap h
    assert np.allclose(c.signed_distance([[0.5, -1e-9], [0.5, 0.0]], h=1e-2), 1e-8)


def test_signed_distance_kinked():
    # left turn by 90 degrees at (1, 0): the + side (left) is the inner corner
    c = Crack([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    x = np.array([[0.5, 0.2], [0.8, 0.5], [2.0, -1.0], [1.3, 0.5], [0.5, -0.4], [1.0, 0.5]])
    ref = [0.2, 0.2, -math.sqrt(2.0), -0.3, -0.4, 0.0]
    assert np.allclose(c.signed_distance(x), ref, atol=1e-15)
    # sharp (135 degree) left turn: in the wedge beyond the kink the segment normals disagree
    # ((0,1).x > 0 but n_1.x < 0); the pseudo-normal gives the outside (-) side
    c = Crack([[-1.0, 0.0], [0.0, 0.0], [-1.0, 1.0]])
    x = np.array([[1.0, 0.5], [-0.3, 0.1]])
    assert c.normals[0] @ x[0] > 0 > c.normals[1] @ x[0]
    assert c.signed_distance(x)[0] == pytest.approx(-math.sqrt(1.25))
    assert c.signed_distance(x)[1] > 0  # inside the acute wedge (left of both segments)


def test_crossing():
    """Crack.crossing: the first parameter s in (0, 1) where a -> b meets the polyline
    (worked by hand for the kinked crack (0,0)-(1,0)-(1,1)); touching, parallel and missing
    segments give NaN."""
    c = Crack([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    a = np.array([[0.5, -0.5], [0.0, 0.5], [2.0, 0.5], [0.5, 0.0], [0.2, 0.0], [3.0, 3.0]])
    b = np.array([[1.5, 1.5], [3.0, 0.5], [0.0, -0.5], [0.5, 1.0], [0.8, 0.0], [4.0, 4.0]])
    s = c.crossing(a, b)
    assert np.allclose(s[:3], [0.25, 1.0 / 3.0, 0.5], atol=1e-15)  # first of two hits, one, corner
    assert np.isnan(s[3:]).all()  # from a point on the crack, along it, far away


def test_signed_distance_brute_force():
    """|phi| is the distance to a densely sampled polyline; the sign flips only at the crack."""
    pts = np.array([[0.1, 0.2], [0.5, 0.6], [0.9, 0.4], [0.7, 0.1]])
    c = Crack(pts)
    t = np.linspace(0, 1, 20001)[:, None]
    dense = np.concatenate([a + t * (b - a) for a, b in itertools.pairwise(pts)])
    x = np.random.default_rng(0).random((400, 2))
    dmin = np.sqrt(((x[:, None] - dense[None]) ** 2).sum(-1)).min(1)
    phi = c.signed_distance(x)
    assert np.all(np.isfinite(phi))
    assert np.allclose(np.abs(phi), dmin, atol=1e-4)


# --------------------------------------------------------------------------------------------
# tips and location
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ct", [TRI, QUAD])
def test_tips(ct):
    msh = _square(8, ct)
    edge = Crack([[0.0, 0.43], [0.41, 0.43]]).tips(msh)  # end 0 on the boundary
    assert len(edge) == 1 and edge[0].end == 1
    assert np.allclose(edge[0].position, [0.41, 0.43]) and np.allclose(edge[0].direction, [1, 0])
    out = Crack([[-0.3, 0.43], [0.41, 0.43]]).tips(msh)  # end 0 outside
    assert len(out) == 1 and out[0].end == 1
    centre = Crack([[0.3, 0.3], [0.5, 0.5], [0.7, 0.45]]).tips(msh)
    assert [t.end for t in centre] == [0, 1]
    assert np.allclose(centre[0].direction, -np.array([1, 1]) / math.sqrt(2))
    assert np.allclose(np.linalg.norm(centre[1].direction), 1.0)
    through = Crack([[-0.1, 0.43], [1.1, 0.6]]).tips(msh)
    assert through == []
    corner = Crack([[1.0, 1.0], [0.6, 0.7]]).tips(msh)  # end 0 at a corner vertex
    assert len(corner) == 1 and corner[0].end == 1


def test_crack_outside_raises():
    msh = _square(4)
    c = Crack([[2.0, 2.0], [3.0, 2.5]])
    with pytest.raises(ValueError, match="crack outside the domain"):
        c.tips(msh)
    with pytest.raises(ValueError, match="crack outside the domain"):
        c.classify(msh)


# --------------------------------------------------------------------------------------------
# cut-cell rules
# --------------------------------------------------------------------------------------------
def _plus_region(pts):
    """Region left of a crack that is a graph over x with ends outside [0,1]^2 (simple polygon)."""
    pts = np.asarray(pts, float)
    return [*pts, np.array([pts[-1, 0], 3.0]), np.array([pts[0, 0], 3.0])]


def _minus_region(pts):
    pts = np.asarray(pts, float)
    return [*pts, np.array([pts[-1, 0], -3.0]), np.array([pts[0, 0], -3.0])][::-1]


CRACKS = {
    "straight": [[-0.1, 0.37], [1.1, 0.61]],
    "kinked": [[-0.1, 0.43], [0.52, 0.55], [1.1, 0.31]],
    "zigzag": [[-0.1, 0.40], [0.27, 0.58], [0.31, 0.44], [0.66, 0.6], [1.1, 0.45]],
}


@pytest.mark.parametrize("ct", [TRI, QUAD])
@pytest.mark.parametrize("name", list(CRACKS))
@pytest.mark.parametrize("perturb", [0.0, 0.3])
def test_split_cells_moments(ct, name, perturb):
    msh = _square(6, ct, perturb=perturb)
    pts = CRACKS[name]
    c = Crack(pts)
    cc = c.classify(msh)
    assert len(cc.tips) == 0 and COMM.allreduce(len(cc.cut)) > 0
    rule = split_cells(msh, cc.cut, c, degree=2)
    P = cell_polygons(msh, cc.cut)
    ref_p = np.array([_moments(_clip_convex(_plus_region(pts), p)) for p in P]).reshape(-1, 6)
    ref_m = np.array([_moments(_clip_convex(_minus_region(pts), p)) for p in P]).reshape(-1, 6)
    assert np.allclose(_rule_moments(rule, 1), ref_p, atol=1e-14, rtol=0)
    assert np.allclose(_rule_moments(rule, -1), ref_m, atol=1e-14, rtol=0)
    # both sides are present in every cut cell, weights sum to the cell area
    assert np.all(ref_p[:, 0] > 0) and np.all(ref_m[:, 0] > 0)
    assert np.allclose(rule.wdet.sum(1), cell_volumes(msh, cc.cut), atol=1e-15)
    # reference points map to the physical points, w |det J| = wdet
    x, _, detJ, _ = cell_geometry(msh, cc.cut, rule.X)
    assert np.allclose(x[..., :2], rule.x, atol=1e-13)
    assert np.allclose(rule.w * detJ, rule.wdet, atol=1e-15)
    if perturb == 0.0 or ct == TRI:  # affine cells: w sums to the reference area
        assert np.allclose(rule.w.sum(1), 0.5 if ct == TRI else 1.0)
    # the cut cells are exactly the cells with both sides non-empty (generic position)
    allc = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    Pa = cell_polygons(msh, allc)
    a_p = np.array([_moments(_clip_convex(_plus_region(pts), p))[0] for p in Pa]).reshape(-1)
    a_m = np.array([_moments(_clip_convex(_minus_region(pts), p))[0] for p in Pa]).reshape(-1)
    ref_cut = allc[(a_p > 1e-12) & (a_m > 1e-12)]
    assert np.array_equal(np.sort(cc.cut), ref_cut)
    _check_consistent(msh, c, cc)


@pytest.mark.skipif(COMM.size > 1, reason="serial mesh construction")
@pytest.mark.parametrize("ct", [TRI, QUAD])
def test_split_higher_order_geometry(ct):
    """P2/Q2 straight-sided geometry: same cut cells and moments as the degree-1 mesh."""
    msh1 = _square(5, ct, perturb=0.3)
    msh2 = _degree2(msh1)
    assert msh2.geometry.cmaps[0].degree == 2
    c = Crack(CRACKS["kinked"])
    cc1, cc2 = c.classify(msh1), c.classify(msh2)
    P1 = cell_polygons(msh1, cc1.cut)
    P2 = cell_polygons(msh2, cc2.cut)
    assert len(cc1.cut) == len(cc2.cut)
    o1 = np.lexsort(P1.mean(1).T)
    o2 = np.lexsort(P2.mean(1).T)
    assert np.allclose(P1[o1], P2[o2])
    r1 = split_cells(msh1, cc1.cut, c)
    r2 = split_cells(msh2, cc2.cut, c)
    assert np.allclose(_rule_moments(r1, 1)[o1], _rule_moments(r2, 1)[o2], atol=1e-14)
    x, _, detJ, _ = cell_geometry(msh2, cc2.cut, r2.X)
    assert np.allclose(x[..., :2], r2.x, atol=1e-12)
    assert np.allclose(r2.w * detJ, r2.wdet, atol=1e-15)
    if cc2.tips:
        tr = tip_rule(msh2, cc2.tip_cells[0], cc2.tips[0])
        assert np.allclose(tr.wdet.sum(1), cell_volumes(msh2, cc2.tip_cells[0]))


# --------------------------------------------------------------------------------------------
# tip rule
# --------------------------------------------------------------------------------------------
def _polar_ref(P, p, f=lambda R: 2.0 / 3.0 * R**1.5, g=None, d=(1.0, 0.0)):
    """int over the convex CCW polygon P of r^{-1/2} about p = int f(R(theta)) d theta.

    With ``g``, integrates ``g(theta) f(R(theta))`` for ``theta`` in (-pi, pi) measured from the
    direction ``d`` (break points at the vertex angles and at 0, i.e. the crack behind ``p``).
    """
    P = np.asarray(P)
    e = np.roll(P, -1, axis=0) - P
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)  # outward for CCW
    n /= np.linalg.norm(n, axis=1)[:, None]
    h = np.einsum("ei,ei->e", P - p, n)

    def R(th):
        u = np.array([math.cos(th), math.sin(th)])
        nu = n @ u
        with np.errstate(divide="ignore"):
            r = np.where(nu > 1e-15, h / np.where(nu > 1e-15, nu, 1.0), np.inf)
        return max(0.0, r.min())

    if g is not None:
        a0 = math.atan2(d[1], d[0])
        rel = np.mod(np.arctan2(*(P - p)[:, ::-1].T) - a0 + math.pi, 2 * math.pi) - math.pi
        brk = np.sort(np.concatenate([rel, [0.0]]))
        val, _ = integrate.quad(lambda th: g(th) * f(R(th + a0)), -math.pi, math.pi,
                                points=brk[np.abs(np.abs(brk) - math.pi) > 1e-12], limit=400,
                                epsabs=1e-14, epsrel=1e-14)
        return val
    ang = np.sort(np.mod(np.arctan2(*(P - p)[:, ::-1].T), 2 * math.pi))
    val, _ = integrate.quad(lambda th: f(R(th)), 0.0, 2 * math.pi, points=ang[ang > 0], limit=400,
                              epsabs=1e-14, epsrel=1e-14)
    return val


@pytest.mark.skipif(COMM.size > 1, reason="uses the two cells of a serial 1 x 1 mesh")
def test_tip_rule_singular_triangle_vertex():
    """Tip at the right-angle vertex of a reference-like triangle (a single fan triangle)."""
    msh = _square(1, TRI)  # two triangles; (0,0) is a vertex of both
    c = Crack([[-0.5, -0.5], [0.0, 0.0]])  # ends at the corner: not a tip, build one by hand
    tip = Tip(np.zeros(2), np.array([1.0, 1.0]) / math.sqrt(2), 1, c)
    cells = np.arange(2, dtype=np.int32)
    rule = tip_rule(msh, cells, tip, n_radial=4, n_angular=14)
    r = np.linalg.norm(rule.x, axis=-1)
    got = np.einsum("cq,cq->c", rule.wdet, np.where(rule.wdet > 0, r, 1.0) ** -0.5)
    P = cell_polygons(msh, cells)
    ref = np.array([_polar_ref(p, np.zeros(2)) for p in P])
    assert np.allclose(got, ref, rtol=1e-10, atol=0)
    # the triangles (0,0),(1,0),(1,1) and (0,0),(1,1),(0,1) seen from (0,0): R = sec(phi) on a
    # quarter angle, so both integrals are 2/3 int_0^{pi/4} sec^{3/2}(phi) d phi
    v = integrate.quad(lambda t: 2 / 3 * math.cos(t) ** -1.5, 0, math.pi / 4, epsabs=1e-15)[0]
    assert np.allclose(ref, v, rtol=1e-12)


@pytest.mark.parametrize("ct", [TRI, QUAD])
@pytest.mark.parametrize(
    "pts",
    [
        [[0.0, 0.52], [0.46, 0.52]],  # straight edge crack, tip inside a cell
        [[0.0, 0.3], [0.35, 0.44], [0.45, 0.6]],  # kinked; kink and tip close together
    ],
)
def test_tip_rule(ct, pts):
    msh = _square(5, ct, perturb=0.2)
    c = Crack(pts)
    cc = c.classify(msh)
    assert len(cc.tips) == 1
    tip = cc.tips[0]
    cells = cc.tip_cells[0]
    assert COMM.allreduce(len(cells)) == 1
    if len(cells) == 0:  # another rank owns the tip cell
        return
    rule = tip_rule(msh, cells, tip, n_radial=6, n_angular=16)
    P = cell_polygons(msh, cells)
    # singular integrand: r^{-1/2} to 1e-8 (reference: adaptive polar integral)
    r = np.linalg.norm(rule.x - tip.position, axis=-1)
    got = np.einsum("cq,cq->c", rule.wdet, np.where(rule.wdet > 0, r, 1.0) ** -0.5)
    ref = np.array([_polar_ref(p, tip.position) for p in P])
    assert np.allclose(got, ref, rtol=1e-8, atol=0)
    # a stiffness-like integrand of the tip functions, sin(theta/2) / r: discontinuous across
    # the crack and ~1/r; in polar form int sin(theta/2) R(theta) d theta
    rr, th = c.polar(rule.x.reshape(-1, 2), tip)
    val = np.sin(th / 2) / np.where(rr > 0, rr, 1.0)
    got = np.einsum("cq,cq->c", rule.wdet, val.reshape(rule.wdet.shape))
    ref = np.array([_polar_ref(p, tip.position, f=lambda R: R, g=lambda t: math.sin(t / 2),
                               d=tip.direction) for p in P])
    assert np.allclose(got, ref, rtol=1e-8, atol=1e-12)
    # polynomials exact per side: + side = cell on the left of the tip segment's line (the
    # sign ahead of the tip follows the extended segment) and left of earlier segments
    if len(pts) == 2:
        a, b = np.asarray(pts[0], float), np.asarray(pts[1], float)
        far = 10 * (b - a) / np.linalg.norm(b - a)
        nrm = np.array([-far[1], far[0]])
        plus = [a - far, b + far, b + far + nrm, a - far + nrm]
        minus = [a - far - nrm, b + far - nrm, b + far, a - far]
        ref_p = np.array([_moments(_clip_convex(plus, p)) for p in P])
        ref_m = np.array([_moments(_clip_convex(minus, p)) for p in P])
        assert np.allclose(_rule_moments(rule, 1), ref_p, atol=1e-14)
        assert np.allclose(_rule_moments(rule, -1), ref_m, atol=1e-14)
    ref_all = np.array([_moments(p) for p in P])
    assert np.allclose(_rule_moments(rule, 1) + _rule_moments(rule, -1), ref_all, atol=1e-14)
    # the side agrees with the sign of phi and is constant on each fan triangle (no straddle)
    assert np.array_equal(rule.side[rule.wdet > 0],
                          np.where(c.signed_distance(rule.x[rule.wdet > 0]) >= 0, 1, -1))


def test_tip_rule_convergence():
    """Error in int r^{-1/2} decays exponentially in n_angular (n_radial = 3 is exact in s)."""
    msh = _square(3, TRI)
    c = Crack([[0.0, 0.5], [0.45, 0.55]])
    cc = c.classify(msh)
    tip, cells = cc.tips[0], cc.tip_cells[0]
    ref = COMM.allreduce(sum(_polar_ref(p, tip.position) for p in cell_polygons(msh, cells)))
    errs = []
    for na in (2, 4, 8, 16):
        rule = tip_rule(msh, cells, tip, n_radial=3, n_angular=na)
        r = np.linalg.norm(rule.x - tip.position, axis=-1)
        got = COMM.allreduce(float(np.sum(rule.wdet * np.where(rule.wdet > 0, r, 1.0) ** -0.5)))
        errs.append(abs(got - ref))
    assert errs[-1] < 1e-10 * ref
    assert errs[1] < errs[0] and errs[2] < errs[1]


# --------------------------------------------------------------------------------------------
# hostile geometry
# --------------------------------------------------------------------------------------------
HOSTILE = {
    "tip_on_node": [[0.0, 0.5], [0.5, 0.5]],  # along a mesh line, tip on a vertex
    "tip_on_edge": [[0.0, 0.6], [0.375, 0.6]],  # tip on a vertical edge x = 0.375
    "along_edge": [[-0.1, 0.25], [1.1, 0.25]],  # through the whole mesh along y = 0.25
    "through_vertex": [[-0.1, -0.1 + 0.0], [1.1, 1.1]],  # diagonal through vertices
    "through_vertex_kink": [[0.0, 0.125], [0.5, 0.5], [0.8, 0.3]],  # kink on a vertex
    "vertex_transversal": [[-0.1, 0.32], [1.1, 0.68]],  # slope 0.3 through the vertex (.5, .5)
    "near_vertex": [[-0.1, 0.32 + 1e-9], [1.1, 0.68 + 1e-9]],  # within snap * h of a vertex
    "tip_near_node": [[0.0, 0.5 + 1e-9], [0.5 - 1e-9, 0.5 + 1e-9]],
}


def _check_consistent(msh, c, cc):
    """Every owned cell that the crack splits into two non-empty sides is a cut or a tip cell;
    rules on all cells are finite and sum to the cell areas."""
    allc = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    rule = split_cells(msh, allc, c)
    assert np.all(np.isfinite(rule.wdet)) and np.all(np.isfinite(rule.X))
    assert np.allclose(rule.wdet.sum(1), cell_volumes(msh, allc), rtol=1e-13)
    h = cc.h
    area_p = np.where(rule.side > 0, rule.wdet, 0.0).sum(1)
    area_m = np.where(rule.side < 0, rule.wdet, 0.0).sum(1)
    two = (area_p > 1e-6 * h**2) & (area_m > 1e-6 * h**2)
    # only the crack itself separates (the sign also flips on the rays beyond the ends)
    P = cell_polygons(msh, allc)
    touch = np.zeros(len(allc), bool)
    for a, b in itertools.pairwise(c.points):
        touch |= segments_touch_polygons(P, a, b, 1e-9)
    two &= touch
    classified = np.zeros(len(allc), bool)
    classified[cc.cut] = True
    classified[cc.all_tip_cells()] = True
    assert np.all(classified[two]), allc[two & ~classified]


@pytest.mark.parametrize("ct", [TRI, QUAD])
@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile(ct, name):
    msh = _square(8, ct)
    c = Crack(HOSTILE[name])
    cc = c.classify(msh)
    cut = cc.cut
    tipc = cc.all_tip_cells()
    assert len(np.intersect1d(cut, tipc)) == 0
    _check_consistent(msh, c, cc)
    assert len(np.unique(cut)) == len(cut)
    rule = split_cells(msh, cut, c)
    vol = cell_volumes(msh, cut)
    for arr in (rule.X, rule.x, rule.w, rule.wdet):
        assert np.all(np.isfinite(arr))
    assert np.allclose(rule.wdet.sum(1), vol, rtol=1e-13)
    assert set(np.unique(rule.side)) <= {-1, 1}
    assert np.all(rule.wdet >= 0)
    for i, tip in enumerate(cc.tips):
        tr = tip_rule(msh, cc.tip_cells[i], tip)
        assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.wdet))
        assert np.allclose(tr.wdet.sum(1), cell_volumes(msh, cc.tip_cells[i]), rtol=1e-13)
    # node sets finite and disjoint
    V = fem.functionspace(msh, ("Lagrange", 1))
    hn, tn = cc.heaviside_nodes(V), cc.tip_nodes(V)
    assert len(np.intersect1d(hn, tn)) == 0
    n_tip = {"tip_on_node": 6 if ct == TRI else 4, "tip_on_edge": 2}.get(name, 0)
    n_tip = n_tip or (6 if ct == TRI else 4) * (name == "tip_near_node")
    if name in ("tip_on_node", "tip_on_edge", "tip_near_node"):
        assert len(cc.tips) == 1 and COMM.allreduce(len(cc.tip_cells[0])) == n_tip
    if name == "along_edge":
        # the crack lies on y = 0.25: cells below (phi < 0) are cut (entirely on the - side),
        # cells above are not; the + side of every cut cell has zero area
        mid = cell_polygons(msh, cut).mean(axis=1)
        assert np.all(mid[:, 1] < 0.25)
        assert COMM.allreduce(len(cut)) == (16 if ct == TRI else 8)
        assert np.allclose(np.where(rule.side > 0, rule.wdet, 0).sum(), 0.0)
        xs = np.concatenate(COMM.allgather(V.tabulate_dof_coordinates()[hn]))
        assert np.allclose(np.unique(np.round(xs[:, 1], 10)), [0.125, 0.25])
        assert COMM.allreduce(int(np.sum(hn < V.dofmap.index_map.size_local))) == 18


def test_empty_and_invalid_inputs():
    msh = _square(4)
    c = Crack([[0.0, 0.4], [0.6, 0.4]])
    r = split_cells(msh, np.zeros(0, np.int32), c)
    assert r.X.shape[0] == 0 and r.wdet.shape[0] == 0
    cc = c.classify(msh)
    allc = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    far = allc[cell_polygons(msh, allc).mean(axis=1)[:, 1] > 0.75][:1]
    if len(far) == 0:
        return
    with pytest.raises(ValueError, match="does not lie in"):
        tip_rule(msh, far, cc.tips[0])
    # an uncut cell passed to split_cells is just fanned (all one side)
    r = split_cells(msh, far, c)
    assert np.allclose(r.wdet.sum(), 1 / 32) and len(np.unique(r.side[r.wdet > 0])) == 1


# --------------------------------------------------------------------------------------------
# node sets, hand counted
# --------------------------------------------------------------------------------------------
def _coords(V, dofs):
    x = V.tabulate_dof_coordinates()[dofs, :2]
    return {(round(a, 6), round(b, 6)) for a, b in x}


def _grid(xs, ys):
    return {(round(a, 6), round(b, 6)) for a in xs for b in ys}


@pytest.mark.skipif(COMM.size > 1, reason="serial hand count")
def test_node_sets_hand_counted():
    # 4 x 4 quads (h = 0.25); crack y = 0.4 from outside to x = 0.6: cut cells are columns 0, 1
    # of row 1 (y in [0.25, 0.5]), the tip cell is column 2 of row 1
    msh = _square(4, QUAD)
    c = Crack([[-0.1, 0.4], [0.6, 0.4]])
    cc = c.classify(msh)
    mids = cell_polygons(msh, cc.cut).mean(axis=1)
    assert np.allclose(np.sort(mids[:, 0]), [0.125, 0.375]) and np.allclose(mids[:, 1], 0.375)
    assert len(cc.tips) == 1 and len(cc.tip_cells[0]) == 1
    V = fem.functionspace(msh, ("Lagrange", 1))
    assert _coords(V, cc.heaviside_nodes(V)) == _grid([0, 0.25], [0.25, 0.5])
    assert _coords(V, cc.tip_nodes(V)) == _grid([0.5, 0.75], [0.25, 0.5])
    # geometric zone r = 0.3 about (0.6, 0.4): the same 4 nodes (next ones at 0.364)
    assert _coords(V, cc.tip_nodes(V, radius=0.3)) == _grid([0.5, 0.75], [0.25, 0.5])
    # r = 0.4 adds (0.25, 0.25), (0.25, 0.5) at 0.381/0.364 and (0.5, 0.75), (0.75, 0.75)
    t4 = _grid([0.5, 0.75], [0.25, 0.5]) | {(0.25, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 0.75)}
    assert _coords(V, cc.tip_nodes(V, radius=0.4)) == t4
    assert _coords(V, cc.heaviside_nodes(V, tip_radius=0.4)) == _grid([0], [0.25, 0.5])
    assert len(nodes_within(msh, 0.4, cc.tips[0])) == 8
    # vector P1: blocked indices, the same nodes
    Vv = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    assert _coords(Vv, cc.heaviside_nodes(Vv)) == _grid([0, 0.25], [0.25, 0.5])
    # Q2: all 9 nodes of the cut cells minus those of the tip cell (x = 0.5)
    V2 = fem.functionspace(msh, ("Lagrange", 2))
    assert _coords(V2, cc.heaviside_nodes(V2)) == _grid([0, 0.125, 0.25, 0.375],
                                                        [0.25, 0.375, 0.5])
    assert _coords(V2, cc.tip_nodes(V2)) == _grid([0.5, 0.625, 0.75], [0.25, 0.375, 0.5])


# --------------------------------------------------------------------------------------------
# MPI consistency (this file is also the MPI script)
# --------------------------------------------------------------------------------------------
def _mpi_case(out):
    comm = MPI.COMM_WORLD
    res = {}
    for ct in (TRI, QUAD):
        msh = mesh.create_unit_square(comm, 12, 12, ct, ghost_mode=mesh.GhostMode.shared_facet)
        c = Crack([[0.2, 0.31], [0.5, 0.5], [0.77, 0.42]])
        cc = c.classify(msh)
        V = fem.functionspace(msh, ("Lagrange", 1))
        im = V.dofmap.index_map
        for key, dofs in (("H", cc.heaviside_nodes(V)), ("T", cc.tip_nodes(V)),
                          ("G", cc.tip_nodes(V, radius=0.2)),
                          ("HG", cc.heaviside_nodes(V, tip_radius=0.2))):
            # ghost consistency: owner's marks copied forward equal the local marks
            vec = dolfinx.la.vector(im, 1)
            vec.array[:] = 0.0
            vec.array[dofs] = 1.0
            loc = vec.array.copy()
            vec.scatter_forward()
            assert np.array_equal(loc, vec.array), "ghost marks differ from the owner's"
            owned = dofs[dofs < im.size_local]
            xs = V.tabulate_dof_coordinates()[owned, :2]
            allx = np.concatenate(comm.allgather(xs))
            allx = np.round(allx, 10)
            res[f"{ct.name}_{key}"] = allx[np.lexsort(allx.T[::-1])]
        rule = split_cells(msh, cc.cut, c)
        ap = comm.allreduce(float(np.where(rule.side > 0, rule.wdet, 0).sum()), op=MPI.SUM)
        res[f"{ct.name}_area"] = np.array([ap, comm.allreduce(len(cc.cut), op=MPI.SUM)])
        res[f"{ct.name}_tips"] = np.array([t.position for t in cc.tips])
    if comm.rank == 0:
        np.savez(out, **res)


def _run(n, out):
    exe = Path(sys.executable)
    cmd = [str(exe), str(Path(__file__).resolve()), str(out)]
    if n > 1:
        mpiexec = exe.parent / "mpiexec"
        cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "-n", str(n), *cmd]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run(cmd, cwd=HERE, env=env, check=True, timeout=300)
    return dict(np.load(out))


@pytest.mark.skipif(COMM.size > 1, reason="spawns its own MPI runs")
def test_mpi_node_sets_equal_serial(tmp_path):
    s = _run(1, tmp_path / "s.npz")
    assert len(s["triangle_H"]) > 0 and len(s["triangle_T"]) > 0
    for n in (2, 3):
        p = _run(n, tmp_path / f"p{n}.npz")
        assert s.keys() == p.keys()
        for k in s:
            assert s[k].shape == p[k].shape, (n, k)
            assert np.allclose(s[k], p[k], atol=1e-12), (n, k)


if __name__ == "__main__":
    _mpi_case(sys.argv[1])


def test_tips_and_cells_kept_per_mesh():
    """Crack.tips/classify are kept per mesh (tips as copies, the cells shared); the cache
    stays behind in copies and pickles, which compute the same again."""
    import copy
    import pickle

    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    c = Crack([[-0.1, 0.53], [0.44, 0.53]])
    first = c.tips(msh)[0]
    assert np.allclose(first.position, [0.44, 0.53]) and c.tips(msh)[0] is not first
    assert c.classify(msh) is c.classify(msh)
    for d in (copy.deepcopy(c), pickle.loads(pickle.dumps(c))):
        assert np.allclose(d.tips(msh)[0].position, [0.44, 0.53])
        assert np.array_equal(d.classify(msh).cut, c.classify(msh).cut)


def _cut_centroids(msh, crack):
    """Sorted centroids of the cut and tip cells on all ranks (independent of the numbering)."""
    cc = crack.classify(msh)
    cells = np.concatenate([cc.cut, *cc.tip_cells]).astype(np.int32)
    x = cell_polygons(msh, cells).mean(axis=1)
    x = np.concatenate(msh.comm.allgather(x))
    return x[np.lexsort(x.T[::-1])]


def test_mesh_polygons_follow_a_mesh_moved_in_place():
    """The cells' polygons, boxes and h are kept per mesh, keyed by its coordinates: a mesh
    stretched in place gets new ones, and a crack's cells and tip size are those of a mesh
    built stretched (h: the diagonal of a cell of the 8 x 8 grid)."""
    from dolfinx_meshfree.fracture.jdomain import _tip_size
    from dolfinx_meshfree.fracture.mesh_polygons import owned_polygons

    msh = mesh.create_unit_square(COMM, 8, 8)
    ref = mesh.create_rectangle(COMM, [[0.0, 0.0], [2.0, 1.0]], [8, 8])
    crack = Crack([[-0.1, 0.53], [0.9, 0.53]])
    assert owned_polygons(msh).h == pytest.approx(math.hypot(1 / 8, 1 / 8), rel=1e-14)
    before = _cut_centroids(msh, crack)
    tip = np.array([0.9, 0.53])
    assert _tip_size(msh, tip, COMM) == pytest.approx(math.hypot(1 / 8, 1 / 8), rel=1e-14)
    msh.geometry.x[:, 0] *= 2.0
    op = owned_polygons(msh)
    assert np.array_equal(op.P, cell_polygons(msh, op.cells))
    assert op.h == pytest.approx(math.hypot(2 / 8, 1 / 8), rel=1e-14)
    assert _tip_size(msh, tip, COMM) == pytest.approx(math.hypot(2 / 8, 1 / 8), rel=1e-14)
    after = _cut_centroids(msh, crack)
    assert len(after) < len(before)  # the crack now crosses half as many columns
    assert np.allclose(after, _cut_centroids(ref, crack), atol=1e-14)
