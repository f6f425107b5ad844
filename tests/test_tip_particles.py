"""Tip-following RK particles: diffracted RK functions and the ``tip_particles`` of CrackGrowth.

Where the expected numbers come from:

* Reproduction: the RK correction makes :math:`\\sum_I \\Psi_I(x) p(x_I) = p(x)` for every
  polynomial of the order, at every point, for *any* positive windows (seed eqs. 37-39); the
  diffraction method (Organ et al. 1996) only changes the windows, so the identity holds on
  each side of the crack to rounding (we ask 1e-12 for values, 1e-9 for gradients, whose
  rounding error is amplified by 1/a and the conditioning near the tip).
* Jump: behind the tip the window of a particle on the other side is evaluated at the path
  length around the tip, so :math:`\\Psi_I` jumps across the faces; ahead of the tip (and on
  the shadow lines) the diffracted distance equals the straight one: no jump.
* Gradients: central differences with step 1e-6 (truncation ~1e-12 a^-3, rounding ~1e-10).
* K_I: the edge crack of ``growth_problems`` (a = 0.2, W = 1); the converged reference
  K_ref(0.2) = 1.084380 is the graded-P2 value of ``benchmarks/bench_growth.py``. Tada's formula
  is within 0.5 %; the enriched P1 solution at n = 21 is 0.66 % low without the cloud, so the
  growth test asks 1 % of Tada.
"""

from __future__ import annotations

import warnings

from mpi4py import MPI

import numpy as np
import pytest
from growth_problems import NU, E, edge_crack, tada

import dolfinx_meshfree as dmf
import ufl
from dolfinx_meshfree.problem import LinearProblem
from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions

COMM = MPI.COMM_WORLD
serial_only = pytest.mark.skipif(COMM.size > 1, reason="serial (MPI: the growth test)")
TIP = np.array([0.013, 0.004])
SEG = np.array([[[-2.0, 0.0], [TIP[0], TIP[1]]]])
K_REF_02 = 1.084380491692019
LU = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}


def _cloud(jitter: float, order: int, power: float = 2.0) -> RKShapeFunctions:
    h = 0.1
    g = np.arange(-8, 9) * h
    p = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    rng = np.random.default_rng(1)
    p = p + jitter * h * (2.0 * rng.random(p.shape) - 1.0)
    return RKShapeFunctions(p, 3.2 * h, order, crack_segments=SEG, crack_tips=[TIP],
                            diffraction_power=power)


def _points() -> np.ndarray:
    """Random points of the cloud, points just above/below the faces, near and behind the tip."""
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.4, 0.4, (1500, 2))
    faces = np.array([[xs, TIP[1] * (xs + 2.0) / (TIP[0] + 2.0) + s]
                      for xs in (-0.35, -0.2, -0.05, 0.0, TIP[0] - 1e-4) for s in (1e-9, -1e-9)])
    near = TIP + 1e-3 * np.array([[np.cos(t), np.sin(t)] for t in np.linspace(-3, 3, 13)])
    return np.concatenate([x, faces, near])


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_diffracted_rk_reproduces_on_each_side(order, jitter):
    rk = _cloud(jitter, order)
    x = _points()
    idx, v = rk(x)
    xp = rk.points[np.maximum(idx, 0)]
    for e in rk.exponents:
        pI = np.prod(xp**e, axis=2) * (idx >= 0)
        exact = np.prod(x**e, axis=1)
        grad = np.stack([e[0] * x[:, 0] ** max(e[0] - 1, 0) * x[:, 1] ** e[1],
                         e[1] * x[:, 1] ** max(e[1] - 1, 0) * x[:, 0] ** e[0]], axis=1)
        assert np.abs((v.phi * pI).sum(axis=1) - exact).max() <= 1e-12
        # measured up to 1.8e-10, at the points 1e-3 from the tip (|grad Psi| ~ 1/a there)
        assert np.abs((v.dphi * pI[..., None]).sum(axis=1) - grad).max() <= 1e-9


@pytest.mark.parametrize("power", [1.0, 2.0])
def test_diffracted_rk_jumps_across_the_faces_only(power):
    rk = _cloud(0.0, 2, power)

    def pair(x0, y0):
        xs = np.array([[[x0, y0 + 1e-10], [x0, y0 - 1e-10]]])
        v = rk.evaluate(xs, rk.candidates(np.array([[x0, y0]]), 1e-8), derivatives=0)
        return np.abs(v.phi[0, 0] - v.phi[0, 1]).max()

    y_face = TIP[1] * (-0.2 + 2.0) / (TIP[0] + 2.0)
    assert pair(-0.2, y_face) > 0.5  # behind the tip: a jump of order one
    assert pair(0.2, TIP[1]) < 1e-8  # ahead of the tip, on the extension line: continuous
    # a shadow line: the ray from a particle behind the tip through the tip
    xi = np.array([-0.2, 0.1])
    x = TIP + 0.7 * (TIP - xi)
    t = (TIP - xi) / np.linalg.norm(TIP - xi)
    n = np.array([-t[1], t[0]])
    xs = np.array([[x + 1e-9 * n, x - 1e-9 * n]])
    v = rk.evaluate(xs, rk.candidates(x[None], 1e-8), derivatives=1)
    assert np.abs(v.phi[0, 0] - v.phi[0, 1]).max() < 1e-7
    assert np.abs(v.dphi[0, 0] - v.dphi[0, 1]).max() < 1e-5


@pytest.mark.parametrize("power", [1.0, 2.0])
def test_diffracted_rk_gradients_match_finite_differences(power):
    rk = _cloud(0.3, 2, power)
    x = np.random.default_rng(3).uniform(-0.35, 0.35, (400, 2))
    y_face = TIP[1] * (x[:, 0] + 2.0) / (TIP[0] + 2.0)
    x = x[(np.abs(x[:, 1] - y_face) > 1e-4) | (x[:, 0] > TIP[0])]  # not across the faces
    eps = 1e-6
    cand = rk.candidates(x, 2 * eps)
    v = rk.evaluate(x[:, None], cand)
    fd = np.zeros_like(v.dphi[:, 0])
    for j in range(2):
        e = np.zeros(2)
        e[j] = eps
        fd[..., j] = (rk.evaluate((x + e)[:, None], cand, 0).phi[:, 0]
                      - rk.evaluate((x - e)[:, None], cand, 0).phi[:, 0]) / (2 * eps)
    assert np.abs(fd - v.dphi[:, 0]).max() <= 1e-6 * np.abs(v.dphi).max()


def test_diffraction_options_are_checked():
    p = np.random.default_rng(0).random((30, 2))
    with pytest.raises(ValueError, match="diffraction_power must be >= 1"):
        RKShapeFunctions(p, 0.5, 1, crack_segments=SEG, crack_tips=[TIP], diffraction_power=0.5)
    with pytest.raises(ValueError, match=r"shape \(S, 2, 2\)"):
        RKShapeFunctions(p, 0.5, 1, crack_segments=[[0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="circular"):
        RKShapeFunctions(p, 0.5, 1, shape="tensor", crack_segments=SEG)
    with pytest.raises(NotImplementedError, match="second derivatives"):
        _cloud(0.0, 1)(np.array([[-0.1, 0.05]]), derivatives=2)


def _edge_crack_K(cloud: bool, n: int = 21) -> float:
    V, forms, bcs, crack = edge_crack(n=n, a0=0.2)
    enr = [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.2)]
    if cloud:
        p = dmf.sprinkle(V.mesh, 0.0125, where=lambda x: np.hypot(x[0] - 0.2, x[1]) < 0.2,
                         anchor=(0.0, 0.0))
        enr.append(dmf.RKEnrichment(p, order=2, support=2.5, cracks=[crack]))
    W = dmf.EnrichedSpace(V, enr)
    a, L = forms(ufl.TrialFunction(V), ufl.TestFunction(V))
    uh = LinearProblem(a, L, W, bcs=bcs, petsc_options=LU, petsc_options_prefix="tp_").solve()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the default disc is clipped at n = 21
        return dmf.stress_intensity_factors(uh, crack, E, NU, "strain")[0]["K_I"]


@serial_only
def test_cloud_with_heaviside_and_tip_improves_K_at_fixed_mesh():
    e0 = abs(_edge_crack_K(False) / K_REF_02 - 1)
    e1 = abs(_edge_crack_K(True) / K_REF_02 - 1)
    assert e1 < e0 < 0.01  # measured: 0.66 % -> 0.64 % (support 2.5), 0.59 % (3.2)


def test_growth_with_tip_particles(tmp_path):
    tmp_path = type(tmp_path)(COMM.bcast(str(tmp_path), root=0))  # one folder for all ranks
    V, forms, bcs, crack = edge_crack(n=21, a0=0.2)
    tp = dict(radius=0.15, spacing=0.025, order=2)
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.025, tip_radius=0.2,
                          tip_particles=tp)
    clouds = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s in sim.run(max_steps=2, output=tmp_path, progress=False, fields=False):
            (t,) = s.tips
            assert abs(t.K_I / tada(t.position[0]) - 1) < 0.01
            (rk,) = [e for e in sim._enrichments(sim.cracks) if isinstance(e, dmf.RKEnrichment)]
            x = rk.particles.x
            clouds.append(np.concatenate(COMM.allgather(x)))
    assert np.abs(sim.cracks[0].points[:, 1]).max() <= 1e-3
    # the particles are lattice points h k within the radius of the tip, fixed in space
    for c, a in zip(clouds, (0.225, 0.25)):
        assert np.abs(c / 0.025 - np.round(c / 0.025)).max() < 1e-9
        assert np.hypot(c[:, 0] - a, c[:, 1]).max() < 0.15 + 1e-6
    kept = {tuple(np.round(p / 0.025).astype(int)) for p in clouds[0]}
    later = {tuple(np.round(p / 0.025).astype(int)) for p in clouds[1]}
    assert kept & later and later - kept and kept - later  # kept, added ahead, dropped behind
    assert max(k[0] for k in later - kept) > max(k[0] for k in kept & later)
    import json

    state = json.loads((tmp_path / "state.json").read_text())
    assert state["settings"]["tip_particles"] == {**tp, "support": 3.2, "diffraction_power": 2.0}


@pytest.mark.parametrize("tp, match", [
    (dict(radius=-1.0, spacing=0.1), "radius.*positive"),
    (dict(radius=1.0, spacing=0.0), "spacing.*positive"),
    (dict(radius=1.0, spacing=0.1, oder=2), "unknown tip_particles key.*oder.*valid keys"),
    (dict(spacing=0.1), "needs radius"),
    (dict(radius=0.05, spacing=0.1), "must exceed the spacing"),
    (dict(radius=1.0, spacing=0.1, order=5), "order"),
    ([1.0, 0.1], "must be a dict"),
])
def test_bad_tip_particles(tp, match):
    V, forms, bcs, crack = edge_crack(n=5, a0=0.2)
    with pytest.raises(ValueError, match=match):
        dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.05, tip_particles=tp)
