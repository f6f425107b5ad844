"""Tests of dolfinx_meshfree.williams (exact LEFM fields) and dolfinx_meshfree.sif (K_I, K_II).

Where the expected numbers come from:

* Williams fields: the textbook closed forms (e.g. Anderson, *Fracture Mechanics*, Table 2.1/2.2)
  of u and sigma in polar coordinates, compared to rounding with the complex-potential
  implementation; gradient vs. central finite differences; Hooke's law; div sigma = 0 and
  traction-free faces (the defining properties of an LEFM crack field).
* Centre crack (Westergaard/Muskhelishvili): remote stress sigma e_y (x) e_y, free faces and
  K_I = sigma sqrt(pi a) cos^2 beta, K_II = sigma sqrt(pi a) sin beta cos beta (Tada, Paris &
  Irwin; also /work/shared/notes/xfem-anchors.md section 4c).
* Interaction integral: for an exact field the domain integral equals the contour integral for
  any weight q, so K is recovered to quadrature accuracy (we ask 1e-6) independently of the
  radius; for FE fields K converges with h (we ask 1 %).
* MPI: sums over owned cells + allreduce, so 2 ranks give the serial numbers to rounding.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import assert_same_values, save_results

import basix.ufl
import dolfinx_meshfree  # noqa: F401  (sets up the dolfinx wheel before dolfinx is imported)
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.fracture import sif
from dolfinx_meshfree.fracture import williams as W
from dolfinx_meshfree.geometry import cell_geometry
from dolfinx_meshfree.quadrature.rules import subcell_rule

HERE = Path(__file__).parent
COMM = MPI.COMM_WORLD
E, NU = 210.0, 0.3


def _rot(deg):
    a = np.deg2rad(deg)
    return np.array([np.cos(a), np.sin(a)])


def _polar_points(n=40, rmin=0.05, rmax=1.0, seed=0, tmax=3.0):
    rng = np.random.default_rng(seed)
    r, th = rng.uniform(rmin, rmax, n), rng.uniform(-tmax, tmax, n)
    return r, th


def _to_global(r, th, tip, d):
    e1 = np.asarray(d, float) / np.linalg.norm(d)
    e2 = np.array([-e1[1], e1[0]])
    return np.asarray(tip) + (r * np.cos(th))[:, None] * e1 + (r * np.sin(th))[:, None] * e2


def _fd_gradient(f, x, h=1e-6):
    """Central differences of f (n, m) -> (n, m, 2)."""
    out = []
    for j in range(2):
        dx = np.zeros(2)
        dx[j] = h
        out.append((f(x + dx) - f(x - dx)) / (2 * h))
    return np.stack(out, axis=-1)


# ------------------------------------------------------------------------------------------
# Williams fields
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("plane", ["strain", "stress"])
@pytest.mark.parametrize("mode", [(1.0, 0.0), (0.0, 1.0)])
def test_williams_textbook(plane, mode):
    """Tip frame = global frame: the polar closed forms, to rounding."""
    KI, KII = mode
    k, mu = W.kappa(NU, plane), W.shear_modulus(E, NU)
    r, th = _polar_points()
    x = np.c_[r * np.cos(th), r * np.sin(th)]
    c2, s2, c32, s32 = np.cos(th / 2), np.sin(th / 2), np.cos(1.5 * th), np.sin(1.5 * th)
    f, g = np.sqrt(r / (2 * np.pi)) / (2 * mu), 1 / np.sqrt(2 * np.pi * r)
    if KI:
        ue = np.c_[f * c2 * (k - 1 + 2 * s2**2), f * s2 * (k + 1 - 2 * c2**2)]
        se = np.c_[g * c2 * (1 - s2 * s32), g * c2 * (1 + s2 * s32), g * s2 * c2 * c32]
    else:
        ue = np.c_[f * s2 * (k + 1 + 2 * c2**2), -f * c2 * (k - 1 - 2 * s2**2)]
        se = np.c_[-g * s2 * (2 + c2 * c32), g * s2 * c2 * c32, g * c2 * (1 - s2 * s32)]
    u = W.displacement(x, [0, 0], [1, 0], KI, KII, E, NU, plane)
    s = W.stress(x, [0, 0], [1, 0], KI, KII, E, NU, plane)
    assert np.abs(u - ue).max() <= 1e-14 * np.abs(ue).max()
    assert np.abs(s[:, 0, 0] - se[:, 0]).max() <= 1e-14 * np.abs(se).max() * 10
    assert np.abs(s[:, 1, 1] - se[:, 1]).max() <= 1e-14 * np.abs(se).max() * 10
    assert np.abs(s[:, 0, 1] - se[:, 2]).max() <= 1e-14 * np.abs(se).max() * 10
    assert np.allclose(s[:, 0, 1], s[:, 1, 0], rtol=0, atol=0)


@pytest.mark.parametrize("plane", ["strain", "stress"])
def test_williams_consistency(plane):
    """grad = FD(u); sigma = C : sym grad u; div sigma = 0 (FD); free faces; rotated frame."""
    tip, d, KI, KII = np.array([0.3, -0.2]), _rot(130.0), 1.7, -0.6
    r, th = _polar_points(rmin=0.2, rmax=1.0, tmax=2.8)
    x = _to_global(r, th, tip, d)

    def u(p):
        return W.displacement(p, tip, d, KI, KII, E, NU, plane)

    G = W.displacement_gradient(x, tip, d, KI, KII, E, NU, plane)
    S = W.stress(x, tip, d, KI, KII, E, NU, plane)
    assert np.abs(_fd_gradient(u, x) - G).max() <= 1e-7 * np.abs(G).max()
    assert np.abs(W.hooke(G, E, NU, plane) - S).max() <= 1e-13 * np.abs(S).max()
    dS = _fd_gradient(lambda p: W.stress(p, tip, d, KI, KII, E, NU, plane).reshape(-1, 4), x)
    div = dS.reshape(-1, 2, 2, 2).trace(axis1=2, axis2=3)  # d sigma_ij / d x_j
    assert np.abs(div).max() <= 1e-6 * np.abs(S).max() / 0.2
    # faces: theta = +-(pi - 1e-10), traction sigma . e2 vanishes
    e2 = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    rr = np.linspace(0.1, 1.0, 7)
    for side in (1, -1):
        xf = _to_global(rr, np.full(7, side * (np.pi - 1e-10)), tip, d)
        t = W.stress(xf, tip, d, KI, KII, E, NU, plane) @ e2
        assert np.abs(t).max() <= 1e-8 * (abs(KI) + abs(KII)) / np.sqrt(rr.min())
    # sign convention: sigma_12 ahead of the tip (tip frame) = K_II / sqrt(2 pi r)
    xa = _to_global(np.array([0.01]), np.array([0.0]), tip, d)
    e1 = d / np.linalg.norm(d)
    s = W.stress(xa, tip, d, KI, KII, E, NU, plane)[0]
    assert np.isclose(e1 @ s @ e2, KII / np.sqrt(2 * np.pi * 0.01), rtol=1e-13)
    assert np.isclose(e2 @ s @ e2, KI / np.sqrt(2 * np.pi * 0.01), rtol=1e-13)


def test_branch_functions():
    """FD gradients away from the crack; values/jumps on the faces; rotated frame."""
    tip, d = np.array([1.0, 2.0]), _rot(-70.0)
    r, th = _polar_points(rmin=0.1, rmax=1.0, tmax=3.0)
    x = _to_global(r, th, tip, d)
    F = W.branch_functions(x, tip, d)
    sr = np.sqrt(r)
    Fe = np.c_[sr * np.sin(th / 2), sr * np.cos(th / 2), sr * np.sin(th / 2) * np.sin(th),
               sr * np.cos(th / 2) * np.sin(th)]
    assert np.abs(F - Fe).max() <= 1e-14
    dF = W.branch_gradients(x, tip, d)
    dFd = _fd_gradient(lambda p: W.branch_functions(p, tip, d), x)
    assert np.abs(dF - dFd).max() <= 1e-8 * np.abs(dF).max()
    # across the faces only F1 jumps (by 2 sqrt r); F2..F4 are continuous
    rr = np.array([0.25, 0.64])
    up = W.branch_functions(_to_global(rr, np.full(2, np.pi - 1e-12), tip, d), tip, d)
    lo = W.branch_functions(_to_global(rr, np.full(2, -np.pi + 1e-12), tip, d), tip, d)
    assert np.allclose(up[:, 0] - lo[:, 0], 2 * np.sqrt(rr), atol=1e-10)
    assert np.allclose(up[:, 1:], lo[:, 1:], atol=1e-10)


# ------------------------------------------------------------------------------------------
# centre crack (Westergaard)
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("beta_deg", [0.0, 30.0, 60.0])
@pytest.mark.parametrize("plane", ["strain", "stress"])
def test_centre_crack_fields(beta_deg, plane):
    a, sig, c = 0.15, 2.0, np.array([0.5, 0.5])
    b = np.deg2rad(beta_deg)
    e1 = np.array([np.cos(b), np.sin(b)])
    e2 = np.array([-e1[1], e1[0]])
    # far field: sigma -> sig e_y e_y, u -> eps_inf (x - c)
    far = c + 1e4 * a * np.array([[1.0, 0.3], [-0.2, 1.0], [-1.0, -0.7]])
    S = W.centre_crack_stress(far, a, b, sig, E, NU, plane, c)
    assert np.abs(S - sig * np.diag([0.0, 1.0])).max() <= 1e-6 * sig
    G = W.centre_crack_displacement_gradient(far, a, b, sig, E, NU, plane, c)
    assert np.abs(W.hooke(G, E, NU, plane) - S).max() <= 1e-12 * sig
    # no rigid rotation at infinity: the skew part decays like (a/|x|)^2 = 1e-8
    assert np.abs(G - np.swapaxes(G, 1, 2)).max() <= 1e-7 * np.abs(G).max()
    # FD gradient, Hooke and div sigma at generic points (off the crack)
    rng = np.random.default_rng(1)
    x = c + rng.uniform(-0.5, 0.5, (40, 2))
    dist = np.abs((x - c) @ e2)
    x = x[dist > 0.02]

    def u(p):
        return W.centre_crack_displacement(p, a, b, sig, E, NU, plane, c)

    G = W.centre_crack_displacement_gradient(x, a, b, sig, E, NU, plane, c)
    S = W.centre_crack_stress(x, a, b, sig, E, NU, plane, c)
    assert np.abs(_fd_gradient(u, x) - G).max() <= 1e-7 * np.abs(G).max()
    assert np.abs(W.hooke(G, E, NU, plane) - S).max() <= 1e-12 * np.abs(S).max()
    dS = _fd_gradient(
        lambda p: W.centre_crack_stress(p, a, b, sig, E, NU, plane, c).reshape(-1, 4), x
    )
    assert np.abs(dS.reshape(-1, 2, 2, 2).trace(axis1=2, axis2=3)).max() <= 1e-6 * sig / 0.02
    # free faces, continuity across the crack line beyond the tips (branch cuts)
    s = np.linspace(-0.95, 0.95, 9) * a
    for side in (1, -1):
        xf = c + s[:, None] * e1 + side * 1e-11 * a * e2
        t = W.centre_crack_stress(xf, a, b, sig, E, NU, plane, c) @ e2
        assert np.abs(t).max() <= 1e-6 * sig
    s = np.array([-3.0, -1.5, 1.2, 4.0]) * a
    up = u(c + s[:, None] * e1 + 1e-12 * e2)
    lo = u(c + s[:, None] * e1 - 1e-12 * e2)
    assert np.abs(up - lo).max() <= 1e-10 * np.abs(up).max()
    # near-tip field -> Williams with the exact K (ratio -> 1 as r -> 0)
    KI = sig * np.sqrt(np.pi * a) * np.cos(b) ** 2
    KII = sig * np.sqrt(np.pi * a) * np.sin(b) * np.cos(b)
    for tip, d in W.centre_crack_tips(a, b, c):
        for rr in (1e-6 * a, 1e-8 * a):
            xs = _to_global(np.full(5, rr), np.linspace(-2.5, 2.5, 5), tip, d)
            Sc = W.centre_crack_stress(xs, a, b, sig, E, NU, plane, c)
            Sw = W.stress(xs, tip, d, KI, KII, E, NU, plane)
            # the difference is the T-stress (finite) plus O(sqrt r)
            assert np.abs(Sc - Sw).max() <= 1.01 * sig + 10 * sig * np.sqrt(rr / a)
            assert np.abs(Sc - Sw).max() <= 2e-3 * np.abs(Sw).max()
        xa = _to_global(np.array([1e-7 * a]), np.array([0.0]), tip, d)
        f = 1 / np.sqrt(2 * np.pi * 1e-7 * a)
        ee1 = np.asarray(d)
        ee2 = np.array([-ee1[1], ee1[0]])
        Sa = W.centre_crack_stress(xa, a, b, sig, E, NU, plane, c)[0]
        assert abs(ee2 @ Sa @ ee2 / f - KI) <= 1e-6 * sig * np.sqrt(np.pi * a)
        assert abs(ee1 @ Sa @ ee2 / f - KII) <= 1e-6 * sig * np.sqrt(np.pi * a)


# ------------------------------------------------------------------------------------------
# interaction integral: exact fields
# ------------------------------------------------------------------------------------------
def _rect(n=(40, 30), cell=mesh.CellType.triangle, comm=COMM):
    return mesh.create_rectangle(comm, [[0.0, 0.0], [2.0, 1.5]], list(n), cell)


CASES = [
    ((0.93, 0.71), 35.0, 1.3, -0.7, "strain"),
    ((1.1, 0.6), -120.0, 0.4, 1.1, "stress"),
    ((0.77, 0.88), 180.0, 1.0, 0.0, "strain"),
    ((1.02, 0.75), 90.0, 0.0, 1.0, "stress"),
]


@pytest.mark.parametrize("tip, ang, KI, KII, plane", CASES)
def test_exact_williams_domain_independent(tip, ang, KI, KII, plane):
    """Exact Williams gradient: K to <= 1e-6 for every radius (measured ~1e-8 or better)."""
    msh = _rect()
    d = _rot(ang)
    g = sif.analytic_gradient(
        msh, lambda x: W.displacement_gradient(x, tip, d, KI, KII, E, NU, plane)
    )
    Kref = np.hypot(KI, KII)
    for R in (None, 0.2, 0.35, 0.5):
        res = sif.interaction_integral(msh, g, tip, d, E, NU, plane, radius=R)
        assert not res["clipped"]
        assert abs(res["K_I"] - KI) <= 1e-6 * Kref, (R, res)
        assert abs(res["K_II"] - KII) <= 1e-6 * Kref, (R, res)
        Es = E / (1 - NU**2) if plane == "strain" else E
        assert np.isclose(res["J"], (KI**2 + KII**2) / Es, rtol=2e-6)
        assert np.isclose(res["J_domain"], res["J"], rtol=2e-6)
        if R is not None:
            assert res["radius"] == R and res["inner_radius"] == R / 2


def test_exact_williams_quadrilaterals_and_rules():
    """Quads (sub-cell rule) and a user rule, crack along mesh lines: same K."""
    tip, d, KI, KII = (0.95, 0.75), _rot(0.0), 0.8, 0.5
    for cell in (mesh.CellType.quadrilateral, mesh.CellType.triangle):
        msh = _rect(cell=cell)
        g = sif.analytic_gradient(msh, lambda x: W.displacement_gradient(x, tip, d, KI, KII, E,
                                                                          NU, "strain"))
        r63 = subcell_rule(msh.basix_cell(), 6, 3)
        r81 = subcell_rule(msh.basix_cell(), 8, 1)

        def per_cell(c):  # (nc, nq, 2) / (nc, nq) arrays
            return np.broadcast_to(r63.points, (len(c), *r63.points.shape)), np.broadcast_to(
                r63.weights, (len(c), len(r63.weights)))

        def groups(c):  # cell-id groups for a third of the cells (+ one unused id), default
            c3 = np.append(c[::3], 10**6)  # for the rest
            X = np.broadcast_to(r81.points, (len(c3), *r81.points.shape))
            return [(c[1::3], r63.points, r63.weights), (c3, X, r81.weights)]

        for rule in (None, r63, per_cell, groups):
            res = sif.interaction_integral(msh, g, tip, d, E, NU, rule=rule, radius=0.3)
            assert abs(res["K_I"] - KI) <= 1e-6 and abs(res["K_II"] - KII) <= 1e-6, res
        # (a rank without cells in the disc is told that another rank failed)
        with pytest.raises(ValueError, match=r"repeat a cell|on another rank"):
            sif.interaction_integral(msh, g, tip, d, E, NU,
                                     rule=lambda c: [(c[:3], r63.points, r63.weights)] * 2)


@pytest.mark.parametrize("beta_deg", [30.0, 60.0])
def test_exact_centre_crack(beta_deg):
    """Westergaard field in the unit square: K at both tips to <= 1e-4 (measured ~1e-9)."""
    a, sig, c = 0.15, 1.0, (0.5, 0.5)
    b = np.deg2rad(beta_deg)
    msh = mesh.create_unit_square(COMM, 40, 40)
    g = sif.analytic_gradient(
        msh, lambda x: W.centre_crack_displacement_gradient(x, a, b, sig, E, NU, "strain", c)
    )
    KI = sig * np.sqrt(np.pi * a) * np.cos(b) ** 2
    KII = sig * np.sqrt(np.pi * a) * np.sin(b) * np.cos(b)
    for tip, d in W.centre_crack_tips(a, b, c):
        for R in (None, 0.2):
            res = sif.interaction_integral(msh, g, tip, d, E, NU, "strain", radius=R)
            assert abs(res["K_I"] / KI - 1) <= 1e-4, res
            assert abs(res["K_II"] / KII - 1) <= 1e-4, res


def test_radius_clipped_at_boundary():
    """Tip 0.2 from the right edge: R is shrunk to 0.2, said so, and K stays exact."""
    msh = _rect()
    tip, d, KI, KII = (1.8, 0.7), _rot(180.0), 1.0, 0.4  # edge crack from x = 2
    g = sif.analytic_gradient(msh, lambda x: W.displacement_gradient(x, tip, d, KI, KII, E, NU))
    for R in (None, 0.6):
        with pytest.warns(UserWarning, match="shrinking"):
            res = sif.interaction_integral(msh, g, tip, d, E, NU, radius=R)
        assert res["clipped"] and np.isclose(res["radius"], 0.2, rtol=1e-12)
        assert np.isclose(res["boundary_distance"], 0.2, rtol=1e-12)
        assert abs(res["K_I"] - KI) <= 1e-6 and abs(res["K_II"] - KII) <= 1e-6, res
    with pytest.raises(ValueError, match="not inside"):
        sif.interaction_integral(msh, g, (3.0, 0.5), d, E, NU)


def test_default_disc_is_bounded_by_kinks_not_by_collinear_vertices():
    """``jdomain._sif_radius``: 0.9 x the distance to the boundary and the other crack
    vertices, at least 4 h_tip, but never across a kink unless below 2 h_tip / p.

    Unit square, 40 x 40 triangles (h_tip = sqrt(2)/40, the tip at a vertex): a straight crack
    with growth-step vertices 0.05 apart gets 4 h_tip (the 0.9 x 0.05 bound of the collinear
    vertex is below it); a kink 0.1 behind the tip bounds the disc to 0.09 instead; a kink
    0.02 behind it gets 2 h_tip on P1 and h_tip on P2 (the smallest discs allowed).
    """
    from dolfinx_meshfree import Crack
    from dolfinx_meshfree.fracture import jdomain

    msh = mesh.create_unit_square(MPI.COMM_WORLD, 40, 40)
    h = np.sqrt(2.0) / 40
    tip = [0.5, 0.5]
    straight = [[0.1, 0.5], [0.4, 0.5], [0.45, 0.5], tip]
    kinked = [[0.2, 0.6], [0.4, 0.5], tip]  # the kink 0.1 behind the tip
    near = [[0.2, 0.6], [0.48, 0.5], tip]  # the kink 0.02 behind it
    cases = ((straight, 1, 4 * h), (kinked, 1, 0.09), (near, 1, 2 * h), (near, 2, h),
             (straight[::-1], 1, 4 * h), (kinked[::-1], 1, 0.09))
    for points, degree, R in cases:
        crack = Crack(points)
        (t,) = [t for t in crack.tips(msh) if np.allclose(t.position, tip)]
        assert jdomain._sif_radius(msh, crack, t, degree) == pytest.approx(R, rel=1e-12)
    # a vertex 1e-3 rad off the tip's line is not a kink; 2e-2 rad off is
    for off, length in ((1e-3, 0.3), (2e-2, 0.1)):
        bent = [[0.5 - 0.3 * np.cos(off), 0.5 + 0.3 * np.sin(off)], [0.4, 0.5], tip]
        (t,) = [t for t in Crack(bent).tips(msh) if np.allclose(t.position, tip)]
        assert jdomain._straight_length(np.array(bent), t) == pytest.approx(length, rel=1e-12)


def test_cone_weight_normalised_by_q_at_tip():
    """inner_radius = 0 (cone q): the P1 interpolant of q is below 1 at the tip, and the domain
    integral equals q_h(tip) times the contour integral, so the result is divided by q_h(tip);
    the singular tip cells are then integrated by the plain rule: K within 1 % (measured
    0.04-0.5 %), with a warning. Without the division the error would be ~10 %."""
    msh = _rect()
    tip, d, KI, KII = (0.93, 0.71), _rot(35.0), 1.3, -0.7
    g = sif.analytic_gradient(msh, lambda x: W.displacement_gradient(x, tip, d, KI, KII, E, NU))
    with pytest.warns(UserWarning, match="below the tip cell size"):
        res = sif.interaction_integral(msh, g, tip, d, E, NU, radius=0.3, inner_radius=0.0)
    assert abs(res["K_I"] - KI) <= 1e-2 * np.hypot(KI, KII), res
    assert abs(res["K_II"] - KII) <= 1e-2 * np.hypot(KI, KII), res
    with pytest.raises(ValueError, match="inner_radius < radius"):
        sif.interaction_integral(msh, g, tip, d, E, NU, radius=0.3, inner_radius=0.3)


# ------------------------------------------------------------------------------------------
# FE fields on a mesh conforming to a slit crack
# ------------------------------------------------------------------------------------------
SLIT_TIP, SLIT_ANGLE = np.array([0.3, -0.2]), 120.0


def _slit_mesh(n, comm=COMM):
    """[-1, 1]^2 (n x n squares, 2 triangles each) cut along {y = 0, x < 0}, then rotated by
    SLIT_ANGLE and moved so that the tip (origin) is at SLIT_TIP: the crack is the negative
    tip-frame x axis. The nodes on the slit are duplicated (lower cells use the copies)."""
    assert n % 2 == 0
    if comm.rank == 0:
        s = np.linspace(-1.0, 1.0, n + 1)
        X, Y = np.meshgrid(s, s, indexing="ij")
        pts = np.c_[X.ravel(), Y.ravel()]
        idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
        slit = idx[: n // 2, n // 2]  # y = 0, x < 0 (the tip node x = 0 is not duplicated)
        dup = np.arange(len(pts), len(pts) + len(slit))
        pts = np.vstack([pts, pts[slit]])
        copy = np.arange((n + 1) ** 2)
        copy[slit] = dup
        cells = []
        for i in range(n):
            for j in range(n):
                v = [idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]]
                tri = [[v[0], v[1], v[2]], [v[0], v[2], v[3]]]
                if j < n // 2:  # below the x axis: use the copies on the slit
                    tri = [[copy[k] for k in t] for t in tri]
                cells += tri
        cells = np.array(cells, dtype=np.int64)
        e1 = _rot(SLIT_ANGLE)
        Rm = np.array([[e1[0], -e1[1]], [e1[1], e1[0]]])
        pts = SLIT_TIP + pts @ Rm.T
    else:
        cells, pts = np.zeros((0, 3), np.int64), np.zeros((0, 2))
    el = basix.ufl.element("Lagrange", "triangle", 1, shape=(2,))
    return mesh.create_mesh(comm, cells, ufl.Mesh(el), pts)


def _interpolate_sided(u, func):
    """Nodal interpolation of a field discontinuous across the slit: dofs on the slit are
    evaluated a hair inside their own side (the cell they belong to)."""
    V = u.function_space
    msh = V.mesh
    d = _rot(SLIT_ANGLE)
    e2 = np.array([-d[1], d[0]])
    xd = V.tabulate_dof_coordinates()[:, :2]
    ncell = msh.topology.index_map(2).size_local + msh.topology.index_map(2).num_ghosts
    mid = msh.geometry.x[msh.geometry.dofmaps[0][:ncell], :2].mean(axis=1)
    side = np.zeros(len(xd))
    dofs = V.dofmap.list[:ncell]
    side[dofs.ravel()] = np.repeat(np.sign((mid - SLIT_TIP) @ e2), dofs.shape[1])
    xl = (xd - SLIT_TIP) @ np.c_[d, e2]
    on = (np.abs(xl[:, 1]) < 1e-12) & (xl[:, 0] < 0)
    xd = xd + (on * side * 1e-13)[:, None] * e2
    bs = V.dofmap.index_map_bs
    u.x.array[:] = func(xd).reshape(-1)[: len(xd) * bs]
    u.x.scatter_forward()


def _slit_K(n, KI, KII, plane, solve, comm=COMM):
    msh = _slit_mesh(n, comm)
    V = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    d = _rot(SLIT_ANGLE)

    def exact(x):
        return W.displacement(x, SLIT_TIP, d, KI, KII, E, NU, plane)

    uex = fem.Function(V)
    _interpolate_sided(uex, exact)
    if solve:
        from dolfinx.fem.petsc import LinearProblem

        mu = W.shear_modulus(E, NU)
        lam = 2 * mu * NU / (1 - 2 * NU) if plane == "strain" else 2 * mu * NU / (1 - NU)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

        def sigma(w):
            eps = ufl.sym(ufl.grad(w))
            return 2 * mu * eps + lam * ufl.tr(eps) * ufl.Identity(2)

        a = ufl.inner(sigma(u), ufl.grad(v)) * ufl.dx
        L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx
        msh.topology.create_connectivity(1, 2)
        fac = mesh.exterior_facet_indices(msh.topology)
        mp = msh.geometry.x[mesh.entities_to_geometry(msh, 1, fac, False), :2].mean(axis=1)
        xl = (mp - SLIT_TIP) @ np.c_[d, [-d[1], d[0]]]
        outer = fac[~((np.abs(xl[:, 1]) < 1e-10) & (xl[:, 0] < 0))]
        bdofs = fem.locate_dofs_topological(V, 1, outer)
        bc = fem.dirichletbc(uex, bdofs)
        opts = {"ksp_type": "preonly", "pc_type": "lu"}
        uh = LinearProblem(a, L, bcs=[bc], petsc_options=opts,
                           petsc_options_prefix="sif_test_").solve()
        uh.x.scatter_forward()
    else:
        uh = uex
    res = sif.interaction_integral(msh, sif.fe_gradient(uh), SLIT_TIP, d, E, NU, plane,
                                   radius=0.6)
    assert not res["clipped"]  # the slit faces are not counted as boundary
    return res


@pytest.mark.parametrize("plane", ["strain", "stress"])
@pytest.mark.parametrize("solve", [False, True], ids=["interpolant", "fe_solution"])
def test_fe_on_slit_mesh(plane, solve):
    """P2 interpolant / P2 FE solution with exact Dirichlet data on a conforming slit mesh:
    K within 1 % (measured at n = 32, h = 1/16: interpolant ~1e-7; FE solution K_I 0.51 %,
    K_II 0.46 %, halving with h, independent of the radius: the FE tip pollution)."""
    KI, KII = 1.0, 0.6
    res = _slit_K(32, KI, KII, plane, solve)
    Kref = np.hypot(KI, KII)
    assert abs(res["K_I"] - KI) <= 1e-2 * Kref, res
    assert abs(res["K_II"] - KII) <= 1e-2 * Kref, res
    assert np.isclose(res["boundary_distance"], 1.0, rtol=1e-9)  # tip (0,0) to the box


def _centre_crack_mesh(a, beta, h, comm=COMM):
    """gmsh: unit square, the crack segment embedded and its nodes duplicated (Crack plugin)."""
    gmsh = pytest.importorskip("gmsh")
    from dolfinx.io import gmsh as dgmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("centre_crack")
        (t1, _), (t2, _) = W.centre_crack_tips(a, beta, (0.5, 0.5))
        sq = gmsh.model.occ.addRectangle(0, 0, 0, 1, 1)
        p1, p2 = gmsh.model.occ.addPoint(*t1, 0), gmsh.model.occ.addPoint(*t2, 0)
        line = gmsh.model.occ.addLine(p2, p1)
        gmsh.model.occ.synchronize()
        gmsh.model.mesh.embed(1, [line], 2, sq)
        gmsh.model.addPhysicalGroup(2, [sq], 1)
        gmsh.model.addPhysicalGroup(1, [line], 2)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.model.mesh.generate(2)
        gmsh.plugin.setNumber("Crack", "Dimension", 1)
        gmsh.plugin.setNumber("Crack", "PhysicalGroup", 2)
        gmsh.plugin.run("Crack")
        gmsh.model.mesh.renumberNodes()
        gmsh.model.mesh.renumberElements()
        return dgmsh.model_to_mesh(gmsh.model, comm, 0, gdim=2).mesh
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("beta_deg", [30.0, 60.0])
def test_fe_centre_crack_benchmark(beta_deg):
    """Inclined centre crack in the unit square, conforming gmsh mesh (a/h = 5), P2 FE
    solution with the exact Westergaard displacement on the whole outer boundary: K at both
    tips within 0.5 % (measured K_I 0.23-0.26 %, K_II 0.04-0.08 %; the anchor note quotes
    MOOSE at 1.8 % / 7.1 % for a/h ~ 5 with Heaviside-only X-FEM)."""
    from dolfinx.fem.petsc import LinearProblem

    a, sig, c, b = 0.15, 1.0, (0.5, 0.5), np.deg2rad(beta_deg)
    msh = _centre_crack_mesh(a, b, 0.03)
    V = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    uex = fem.Function(V)  # only its values on the outer boundary are used
    uex.interpolate(
        lambda x: W.centre_crack_displacement(x[:2].T, a, b, sig, E, NU, "strain", c).T
    )
    mu = W.shear_modulus(E, NU)
    lam = 2 * mu * NU / (1 - 2 * NU)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    eps = ufl.sym(ufl.grad(u))
    sigma = 2 * mu * eps + lam * ufl.tr(eps) * ufl.Identity(2)

    def on_box(x):
        return (np.isclose(x[0], 0) | np.isclose(x[0], 1) | np.isclose(x[1], 0)
                | np.isclose(x[1], 1))

    bc = fem.dirichletbc(uex, fem.locate_dofs_geometrical(V, on_box))
    L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx
    uh = LinearProblem(ufl.inner(sigma, ufl.grad(v)) * ufl.dx, L, bcs=[bc],
                       petsc_options={"ksp_type": "preonly", "pc_type": "lu"},
                       petsc_options_prefix="sif_centre_").solve()
    uh.x.scatter_forward()
    KI = sig * np.sqrt(np.pi * a) * np.cos(b) ** 2
    KII = sig * np.sqrt(np.pi * a) * np.sin(b) * np.cos(b)
    for tip, d in W.centre_crack_tips(a, b, c):
        res = sif.interaction_integral(msh, sif.fe_gradient(uh), tip, d, E, NU)
        assert not res["clipped"] and res["radius"] < 2 * a  # the other tip is outside
        assert abs(res["K_I"] / KI - 1) <= 5e-3, res
        assert abs(res["K_II"] / KII - 1) <= 5e-3, res


def test_fe_gradient_matches_exact_polynomial():
    """fe_gradient of the P2 interpolant of a quadratic field is its exact gradient."""
    msh = _rect((6, 5))
    V = fem.functionspace(msh, ("Lagrange", 2, (2,)))
    u = fem.Function(V)
    u.interpolate(lambda x: np.vstack([x[0] ** 2 + 2 * x[0] * x[1], 3 * x[1] ** 2 - x[0]]))
    cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    X = subcell_rule("triangle", 3, 1).points
    Gh = sif.fe_gradient(u)(cells, X)
    x = cell_geometry(msh, cells, X)[0]
    Ge = np.empty_like(Gh)
    Ge[..., 0, 0], Ge[..., 0, 1] = 2 * x[..., 0] + 2 * x[..., 1], 2 * x[..., 0]
    Ge[..., 1, 0], Ge[..., 1, 1] = -1.0, 6 * x[..., 1]
    assert np.abs(Gh - Ge).max() <= 1e-11

    class Enriched:  # stands in for an EnrichedFunction (values_on_cells interface)
        def values_on_cells(self, c, Xr, gradient=True):
            return None, Gh[np.searchsorted(cells, c)]

    assert np.array_equal(sif.fe_gradient(Enriched())(cells, X), Gh)


# ------------------------------------------------------------------------------------------
# MPI
# ------------------------------------------------------------------------------------------
def _mpi_values(comm):
    """K values (floats) and cell counts (integers) computed identically in serial and parallel."""
    values, counts = {}, {}
    msh = _rect(comm=comm)
    tip, d, KI, KII = (0.93, 0.71), _rot(35.0), 1.3, -0.7
    g = sif.analytic_gradient(msh, lambda x: W.displacement_gradient(x, tip, d, KI, KII, E, NU))
    r = sif.interaction_integral(msh, g, tip, d, E, NU)
    for k in ("K_I", "K_II", "J_domain", "radius"):
        values[f"inside.{k}"] = r[k]
    counts["inside.num_cells"] = r["num_cells"]
    tip, d = (1.8, 0.7), _rot(180.0)
    g = sif.analytic_gradient(msh, lambda x: W.displacement_gradient(x, tip, d, KI, KII, E, NU))
    with warnings.catch_warnings(record=True) as caught:  # radius 0.6 > 0.2 to the boundary
        warnings.simplefilter("always")
        r = sif.interaction_integral(msh, g, tip, d, E, NU, radius=0.6)
    counts["clipped.shrink_warnings"] = sum("shrinking" in str(w.message) for w in caught)
    for k in ("K_I", "K_II", "radius"):
        values[f"clipped.{k}"] = r[k]
    r = _slit_K(16, 1.0, 0.6, "strain", solve=False, comm=comm)
    for k in ("K_I", "K_II"):
        values[f"slit.{k}"] = r[k]
    counts["slit.num_cells"] = r["num_cells"]
    return values, counts


@pytest.mark.skipif(COMM.size > 1, reason="spawns its own MPI run")
def test_two_ranks_equal_serial(tmp_path):
    # counts exactly, each value to VALUE_RTOL of its own magnitude (sums over owned cells +
    # allreduce: rounding only)
    values, counts = _mpi_values(MPI.COMM_SELF)
    assert counts["clipped.shrink_warnings"] == 1  # the clipped disc says so, once
    save_results(tmp_path / "serial.npz", values, counts, MPI.COMM_SELF)
    with np.load(tmp_path / "serial.npz") as f:
        serial = dict(f)
    exe = Path(sys.executable)
    mpiexec = exe.parent / "mpiexec"
    for n in (2, 3):  # (3: an odd partition of the discs' cells)
        out = tmp_path / f"par{n}.npz"
        cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "-n", str(n), str(exe),
               str(Path(__file__).resolve()), str(out)]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        subprocess.run(cmd, cwd=HERE, env=env, check=True, timeout=300)
        with np.load(out) as f:
            par = dict(f)
        assert_same_values(serial, par)


if __name__ == "__main__":  # mpiexec -n 2 python test_sif.py out.npz
    save_results(sys.argv[1], *_mpi_values(COMM), COMM)


def test_a_failed_field_evaluation_leaves_no_reference_cycle():
    """The error of a field that cannot be evaluated in the disc frees what its frames held.

    ``interaction_integral`` keeps the error until every rank knows of it. Kept in its frame,
    the error's traceback held that frame: a reference cycle, freed only by the cyclic
    collector, at another time on each rank. A crack growth on 2 ranks that stopped on such
    an error then hung in the collective destroy of the step's ``LinearProblem``
    (``test_mpi.py``). Asserted, with the collector off: the object a failing frame held
    goes with the error.
    """
    import gc
    import weakref

    class Marker:
        pass

    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    marker = Marker()
    ref = weakref.ref(marker)

    def grad_u(cells, X, held=marker):
        raise ValueError(f"cannot evaluate the field here ({type(held).__name__})")

    was = gc.isenabled()
    gc.disable()
    try:
        with pytest.raises(ValueError, match=r"cannot evaluate the field here|another rank"):
            sif.interaction_integral(msh, grad_u, [0.5, 0.5], [1.0, 0.0], 1.0, 0.3, radius=0.2)
        del grad_u, marker
        assert ref() is None, "a reference cycle keeps the failed frames alive"
    finally:
        if was:
            gc.enable()
