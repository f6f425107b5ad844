"""Crack growth without remeshing (dolfinx_meshfree.CrackGrowth).

Where the expected numbers come from:

* Kink criteria: the maximum hoop stress angle solves d(sigma_tt)/d(theta) = 0, i.e.
  k_2(theta) = 0 for the Williams field (Erdogan & Sih 1963); it is checked against a dense scan
  of sigma_tt, and the energy angle against a scan of k_1^2 + k_2^2. For the inclined centre
  crack (beta = 30 deg) the exact K give theta_c = -43.2 deg (Tada, Paris & Irwin K with the
  closed form).
* Straight mode-I growth: by symmetry an edge crack in remote tension grows along its line, and
  K_I follows Tada's formula for the current length (quoted to 0.5 % for a/W <= 0.6).
* Local symmetry: the kink is corrected until K_II at the new tip vanishes (Goldstein &
  Salganik); the driver's tolerance is 1 % of K_I.
* Path convergence: the explicit step follows the criterion's direction at the start of each
  segment (Euler's polygon of the direction field), so its path error is O(da): halving da
  must change the path less than the previous halving did. Heun's predictor-corrector is
  O(da^2): each halving must shrink the change by more than 2 (4 expected).
* Resume: the checkpoint stores the crack geometry with repr precision, so a resumed run (also
  after SIGKILL in the middle of a step) repeats the uninterrupted path exactly.
* MPI: every geometric decision uses replicated polylines and allreduced point location; K are
  allreduced sums, so 2 ranks give the serial path to rounding (we ask 1e-10).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from growth_problems import NU, E, edge_crack, inclined_crack, tada

import dolfinx_meshfree as dmf
from dolfinx import mesh
from dolfinx_meshfree.growth import criteria as C
from dolfinx_meshfree.growth import path_distance

HERE = Path(__file__).resolve().parent
COMM = MPI.COMM_WORLD
serial_only = pytest.mark.skipif(COMM.size > 1, reason="serial (MPI: its own 2-rank run)")


@pytest.mark.parametrize("KI, KII", [(1.0, 0.0), (1.0, 0.3), (1.0, -0.7), (0.2, 1.0),
                                     (0.0, 1.0), (1.0, 1e-9)])
def test_hoop_stress_angle_maximises_hoop_stress(KI, KII):
    th = C.max_hoop_stress_angle(KI, KII)
    assert abs(C.kinked_sifs(KI, KII, th)[1]) <= 1e-12 * max(KI, abs(KII))  # k_2(theta_c) = 0
    ts = np.linspace(-np.pi + 1e-3, np.pi - 1e-3, 200001)
    k1 = C.kinked_sifs(KI, KII, ts)[0]
    assert abs(ts[np.argmax(k1)] - th) <= 2e-5  # the scan's resolution
    if KI == 0.0:  # pure mode II: -sign(K_II) 70.53 deg
        assert np.degrees(th) == pytest.approx(-70.5288, abs=1e-4)


@pytest.mark.parametrize("KI, KII", [(1.0, 0.3), (1.0, -0.7), (0.2, 1.0), (0.0, 1.0)])
def test_energy_angle_maximises_kinked_energy(KI, KII):
    th = C.max_energy_release_angle(KI, KII)
    ts = np.linspace(-np.radians(85), np.radians(85), 400001)
    g = C.kinked_energy(KI, KII, ts)
    assert abs(ts[np.argmax(g)] - th) <= 1e-5
    assert np.sign(th) == -np.sign(KII)
    assert C.kinked_energy(KI, KII, 0.0) == pytest.approx(KI**2 + KII**2, rel=1e-14)
    # the two criteria agree to a few degrees (they coincide for pure mode I); the energy
    # kink is the larger one (Hussain, Pu & Underwood: 75.2 deg in pure mode II vs 70.5)
    th_h = C.max_hoop_stress_angle(KI, KII)
    assert abs(th_h) < abs(th) < abs(th_h) + np.radians(6.0)
    if KI == 0.0:
        assert np.degrees(th) == pytest.approx(-75.2, abs=0.05)
    assert C.max_energy_release_angle(1.0, 0.0) == 0.0
    keq = C.equivalent_sif(KI, KII, th, "max_energy_release")
    assert keq**2 == pytest.approx(g.max(), rel=1e-9)


def test_equivalent_sif_mode_one():
    assert C.equivalent_sif(2.5, 0.0, 0.0) == 2.5
    th = C.max_hoop_stress_angle(1.0, 0.5)
    assert C.equivalent_sif(1.0, 0.5, th) == pytest.approx(C.kinked_sifs(1.0, 0.5, th)[0])


@serial_only  # 2 ranks: test_two_ranks_equal_serial compares a kinking path
def test_inclined_crack_kink_angle_and_local_symmetry():
    """beta = 30 deg: theta_c(computed K) = the formula; near -43.2 deg (exact K)."""
    V, forms, bcs, crack, (KI, KII) = inclined_crack(n=40)
    th_exact = C.max_hoop_stress_angle(KI, KII)
    assert np.degrees(th_exact) == pytest.approx(-43.2, abs=0.05)
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.04, tip_radius=0.1)
    s = next(sim.run(max_steps=1, progress=False))
    assert len(s.tips) == 2
    for t in s.tips:
        formula = 2 * np.arctan((t.K_I - np.sqrt(t.K_I**2 + 8 * t.K_II**2)) / (4 * t.K_II))
        assert t.theta == pytest.approx(formula, abs=1e-12)
        assert abs(t.K_I / KI - 1) < 0.01 and abs(t.K_II / KII - 1) < 0.01  # SIF accuracy
        assert np.degrees(t.theta) == pytest.approx(-43.2, abs=0.5)
        assert t.increment == pytest.approx(0.04, rel=1e-12)
    # local symmetry: K_II at the new tips below 1 % of K_I
    sym = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.04, tip_radius=0.1,
                          criterion="local_symmetry")
    s0, s1 = list(sym.run(max_steps=2, progress=False))
    assert 2 <= s0.iterations <= 5  # one solve, then a hoop-stress step and secant steps
    for t in s1.tips:
        assert abs(t.K_II) < 0.01 * t.K_I
    # The finite kink (0.04 = 16 % of a) with K_II = 0 at its end turns less than the
    # infinitesimal hoop-stress kink: the T-stress of this load is negative (T = -0.5 sigma)
    # and straightens the path (Cotterell & Rice 1980); measured -33.4 deg (n = 40).
    for a, b in zip(s0.tips, s.tips):
        assert np.sign(a.theta) == np.sign(b.theta) and abs(a.theta) < abs(b.theta)


@serial_only  # 2 ranks: test_two_ranks_equal_serial compares a kinking path
def test_straight_mode_one_growth_follows_tada():
    """10 steps, a = 0.2 -> 0.45: straight to 1e-3 W, K_I within 0.5 % of Tada every step."""
    V, forms, bcs, crack = edge_crack(n=41, a0=0.2)
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.025, tip_radius=0.2)
    steps = list(sim.run(max_steps=10, progress=False))
    assert len(steps) == 10 and sim.stop_reason == "max_steps = 10 reached"
    for s in steps:
        (t,) = s.tips
        assert abs(t.position[1]) <= 1e-3
        assert abs(t.K_I / tada(t.position[0]) - 1) <= 0.005, (t.position, t.K_I)
        assert abs(t.K_II) <= 1e-3 * t.K_I
    assert sim.cracks[0].points[-1][0] == pytest.approx(0.45, abs=1e-3)
    assert np.abs(sim.cracks[0].points[:, 1]).max() <= 1e-3


def test_p2_growth_step_with_a_wide_tip_zone():
    """P2 edge crack (n = 41, 34.6k dofs), tip zone of radius 0.2 (8 cells): the default
    solver gives K_I(a = 0.2) within 1e-4 of the converged 1.0843805 (benchmarks/bench_growth.py:
    P2 on a slit mesh graded to h = 3e-5 at the tip, disc 0.15; measured 1.5e-5). Unscaled, as
    on P1, MUMPS Cholesky broke down (residual NaN) and so did the LU retry (it lost the AMD
    ordering to the first problem's options); the crack enrichments block-scale direct solves
    above degree 1."""
    V, forms, bcs, crack = edge_crack(n=41, a0=0.2, degree=2)
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.025, tip_radius=0.2)
    (step,) = list(sim.run(max_steps=1, progress=False, fields=False))
    (t,) = step.tips
    assert abs(t.K_I / 1.0843805 - 1) < 1e-4, t.K_I
    assert sim.petsc_options["pc_type"] == "cholesky"  # no LU retry was needed


def test_p2_tip_zone_rule_on_an_unstructured_mesh():
    """P2 edge crack on an unstructured gmsh mesh (h = 0.025, 32k dofs), tip zone 0.1:
    K_I(a = 0.2) within 5e-5 of the converged 1.0843805 (measured 8e-6 with the zone rule
    of degree 10 that CrackTip takes on P2; 1.3e-4 with the P1 rule of degree 6)."""
    V, forms, bcs, crack = edge_crack(a0=0.2, degree=2, mesh_size=0.025)
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.025, tip_radius=0.1)
    (step,) = list(sim.run(max_steps=1, progress=False, fields=False))
    (t,) = step.tips
    assert abs(t.K_I / 1.0843805 - 1) < 5e-5, t.K_I


def test_default_cholesky_equals_lu_and_falls_back():
    """The default solver (MUMPS Cholesky, the block-scaled operator flagged SPD: half the
    factor of LU) gives LU's K to 1e-9 over 3 steps of a kinking crack; with a form that is
    not symmetric (an added 0.5 u_x,y v_y: Cholesky reads one triangle, the residual check
    fails) the run continues with LU, with one warning, to LU's K on that form."""
    import ufl
    from dolfinx_meshfree.problem import LinearProblem

    lu = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}

    def run(opts, unsymmetric=False):
        V, forms, bcs, crack, _ = inclined_crack(n=21)

        def fs(u, v):
            a, L = forms(u, v)
            return (a + 0.5 * u[0].dx(1) * v[1] * ufl.dx if unsymmetric else a), L

        sim = dmf.CrackGrowth(V, crack, fs, bcs, E=E, nu=NU, increment=0.05, tip_radius=0.15,
                              petsc_options=opts)
        return sim, [(t.K_I, t.K_II) for s in sim.run(max_steps=3, progress=False)
                     for t in s.tips]

    sim, K_chol = run(None)
    assert sim._spd and sim.petsc_options["pc_type"] == "cholesky"
    _, K_lu = run(lu)
    assert np.allclose(K_chol, K_lu, rtol=1e-9, atol=0.0)
    seen = []
    orig = LinearProblem.solve

    def solve(self):
        seen.append(self.spd)
        return orig(self)

    LinearProblem.solve = solve
    try:
        with pytest.warns(RuntimeWarning, match="continues with MUMPS LU"):
            sim, K_uns = run(None, unsymmetric=True)
    finally:
        LinearProblem.solve = orig
    assert seen[0] and not any(seen[2:]) and sim.petsc_options["pc_type"] == "lu"
    _, K_uns_lu = run(lu, unsymmetric=True)
    assert np.allclose(K_uns, K_uns_lu, rtol=1e-9, atol=0.0)
    assert not np.allclose(K_uns_lu, K_lu, rtol=1e-3)  # the term matters


def test_tip_leaving_the_body_stops_the_run(tmp_path):
    """A crack that reaches the boundary ends outside it (a through cut) and the run stops."""
    V, forms, bcs, _ = edge_crack(n=15, a0=0.2)
    crack = dmf.Crack([[-0.1, 0.0], [0.8, 0.0]])
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.3, tip_radius=0.15)
    out = Path(COMM.bcast(str(tmp_path), root=0))  # one folder for all ranks
    steps = list(sim.run(max_steps=5, output=out, progress=False, fields=False))
    assert len(steps) == 1
    (t,) = steps[0].tips
    assert t.status.startswith("stopped: left the body at (1, ")
    assert sim.cracks[0].points[-1][0] > 1.0  # the end lies outside: no tip left
    assert sim.stop_reason == "no tip is left growing"
    hist = (out / "history.csv").read_text().splitlines()
    assert len(hist) == 2 and "left the body" in hist[1]
    assert (out / "paths.png").stat().st_size > 0
    assert (out / "sifs.png").stat().st_size > 0


def test_tip_near_the_boundary_goes_through_or_stops_cleanly():
    """A step that would end a tip within half an increment of the boundary goes through it;
    a tip the SIF disc cannot fit at the start is refused with the fix."""
    V, forms, bcs, _ = edge_crack(n=41)
    sim = dmf.CrackGrowth(V, dmf.Crack([[-0.1, 0.0], [0.8, 0.0]]), forms, bcs, E=E, nu=NU,
                          increment=0.195, tip_radius=0.06)  # would end 0.005 from the edge
    steps = list(sim.run(max_steps=3, progress=False))
    assert len(steps) == 1 and steps[0].tips[0].status.startswith("stopped: left the body")
    assert sim.stop_reason == "no tip is left growing"
    near = dmf.CrackGrowth(V, dmf.Crack([[-0.1, 0.0], [0.99, 0.0]]), forms, bcs, E=E, nu=NU,
                           increment=0.01)
    with pytest.raises(ValueError, match=r"initial crack tips failed.*move the tips away"):
        list(near.run(max_steps=1, progress=False))


def test_growth_exponent_scales_increments():
    """Delta a_i = Delta a (K_eq,i / K_eq,max)^m: the most loaded tip grows by Delta a."""
    V, forms, bcs, crack, _ = inclined_crack(n=24)
    # an off-centre crack: its two tips see different K
    crack = dmf.Crack([[0.3, 0.45], [0.6, 0.55]])
    sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.04, growth_exponent=2.0,
                          K_Ic=2.0)
    s = next(sim.run(max_steps=1, progress=False))
    keq = np.array([t.K_eq for t in s.tips])
    da = np.array([t.increment for t in s.tips])
    np.testing.assert_allclose(da, 0.04 * (keq / keq.max()) ** 2, rtol=1e-12)
    assert s.load_factor == pytest.approx(2.0 / keq.max(), rel=1e-14)


@serial_only
def test_resume_repeats_the_uninterrupted_path(tmp_path):
    V, forms, bcs, _ = edge_crack(n=21, a0=0.2)

    def make():
        return dmf.CrackGrowth(V, dmf.Crack([[-0.1, 0.05], [0.2, 0.0]]), forms, bcs, E=E, nu=NU,
                               increment=0.05, tip_radius=0.15)

    full = make()
    list(full.run(max_steps=5, progress=False))
    part = make()
    list(part.run(max_steps=2, output=tmp_path, progress=False, fields=False))
    state = json.loads((tmp_path / "state.json").read_text())
    assert len(state["steps"]) == 2
    rest = make()
    more = list(rest.run(max_steps=5, output=tmp_path, resume=True, progress=False,
                         fields=False))
    assert [s.index for s in more] == [2, 3, 4]
    np.testing.assert_array_equal(rest.cracks[0].points, full.cracks[0].points)
    assert len(full.cracks[0].points) == 7  # 5 kinked segments were added
    assert abs(full.steps[0].tips[0].theta) > np.radians(1.0)  # the path does kink
    # another setting: refused, naming it
    other = dmf.CrackGrowth(V, dmf.Crack([[-0.1, 0.05], [0.2, 0.0]]), forms, bcs, E=E, nu=NU,
                            increment=0.07, tip_radius=0.15)
    with pytest.raises(ValueError, match="increment"):
        list(other.run(max_steps=6, output=tmp_path, resume=True, progress=False))


def _script(n, *args):
    env = dict(os.environ)
    cmd = [sys.executable, str(HERE / "growth_problems.py"), *map(str, args)]
    if n > 1:
        mpiexec = Path(sys.executable).parent / "mpiexec"
        cmd = [str(mpiexec), "-n", str(n), *cmd]
    # the output goes to a file, not a pipe: a child whose output filled the pipe while the
    # test waited for another process would block until the timeout
    log = tempfile.TemporaryFile("w+")
    p = subprocess.Popen(cmd, env=env, cwd=str(HERE), stdout=log, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True)
    p.log = log
    return p


def _output(p) -> str:
    """What ``p`` (from :func:`_script`) printed."""
    p.log.seek(0)
    return p.log.read()


def _wait(p, timeout=600):
    """Exit code of ``p``; on a timeout its whole process group (mpiexec and ranks) is killed."""
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        raise


@serial_only
def test_sigkill_mid_step_loses_at_most_that_step(tmp_path):
    ref = tmp_path / "ref.npz"
    p = _script(1, ref, 5)
    assert _wait(p) == 0, _output(p)
    folder = tmp_path / "run"
    p = _script(1, tmp_path / "killed.npz", 5, folder)
    state = folder / "state.json"
    t0 = time.time()
    while time.time() - t0 < 300:  # wait for step 2 to be checkpointed, then kill in step 3
        if state.exists() and len(json.loads(state.read_text())["steps"]) >= 2:
            break
        time.sleep(0.05)
    time.sleep(0.1)
    p.send_signal(signal.SIGKILL)
    _wait(p, 60)
    done = len(json.loads(state.read_text())["steps"])
    assert 2 <= done < 5, "the kill must land inside the run"
    q = _script(1, tmp_path / "resumed.npz", 5, folder, "resume")
    assert _wait(q) == 0, _output(q)
    a, b = np.load(ref), np.load(tmp_path / "resumed.npz")
    np.testing.assert_array_equal(a["path"], b["path"])
    np.testing.assert_array_equal(a["K"], b["K"])


@serial_only
def test_two_ranks_equal_serial(tmp_path):
    ps = [_script(1, tmp_path / "s.npz", 3), _script(2, tmp_path / "p.npz", 3)]
    for p in ps:
        assert _wait(p) == 0, _output(p)
    s, p = np.load(tmp_path / "s.npz"), np.load(tmp_path / "p.npz")
    np.testing.assert_allclose(p["path"], s["path"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(p["K"], s["K"], rtol=1e-10, atol=1e-12)


@serial_only
def test_two_ranks_equal_serial_with_a_tip_cloud(tmp_path):
    """The kinking crack with an RK cloud following its tip (diffraction across the faces).

    On 2 ranks, and on 3 (measured: path to 6e-15, K to 3e-14 of its scale).
    """
    ps = [_script(1, tmp_path / "s.npz", 3, "-", "new", 21, "cloud"),
          _script(2, tmp_path / "p2.npz", 3, "-", "new", 21, "cloud")]
    for p in ps:
        assert _wait(p) == 0, _output(p)
    p = _script(3, tmp_path / "p3.npz", 3, "-", "new", 21, "cloud")
    assert _wait(p) == 0, _output(p)
    s = np.load(tmp_path / "s.npz")
    assert len(s["K"]) == 3  # every step grew (measured: 2 ranks = serial to 1.1e-11)
    for n in (2, 3):
        p = np.load(tmp_path / f"p{n}.npz")
        np.testing.assert_allclose(p["path"], s["path"], rtol=0, atol=1e-10)
        # K_I, K_II, kink at the scale of K (K_II is 1e-2 K_I here; the RK moment solves sum
        # in another order on 2 ranks)
        np.testing.assert_allclose(p["K"], s["K"], rtol=0, atol=1e-10 * np.abs(s["K"]).max())


def _kinked_path(n: int, degree: int) -> np.ndarray:
    """The inclined edge crack's path after 5 steps of 0.05 (it kinks at every step)."""
    V, forms, bcs, _ = edge_crack(n=n, a0=0.2, degree=degree)
    sim = dmf.CrackGrowth(V, dmf.Crack([[-0.1, 0.05], [0.2, 0.0]]), forms, bcs, E=E, nu=NU,
                          increment=0.05, tip_radius=0.15)
    for _ in sim.run(max_steps=5, progress=False, fields=False):
        pass
    return sim.cracks[0].points[2:]


# the converged path: remeshed P2 on slit meshes graded to h_tip = 0.000625 (0.0025 and 0.00125
# give it to 3e-6; benchmarks/bench_growth.py, mixed-mode case)
_KINKED = np.array([[0.249975, 0.0015825], [0.2999748, 0.0014656], [0.3499748, 0.0015037],
                    [0.3999748, 0.00151], [0.4499748, 0.0015134]])


@serial_only  # 2 ranks: test_two_ranks_equal_serial compares a kinking path
def test_kinked_path_converges_to_the_remeshed_one():
    """P1, n = 41 and 81: the enriched path converges to the converged remeshed one, about at
    O(h^2) (measured 1.23e-4 and 3.7e-5, ratio 3.3; n = 121 / 161: 1.9e-5 / 1.1e-5).

    Two things make it converge. The default SIF disc keeps off the last kink down to 2 h_tip
    (``jdomain._sif_radius``; with at least 4 h_tip across kinks: 8.0e-4 and 1.4e-4). The branch
    functions jump across the crack behind a kink, not across the straight line behind the
    tip (``CrackTip._wedge``; without: 7.6e-5 and 3.4e-5, ratio 2.2, and 6.1e-5 / 7.0e-5 at
    n = 121 / 161: converging to another path).
    """
    d41, d81 = (path_distance(_kinked_path(n, 1), _KINKED) for n in (41, 81))
    assert d81 < 5e-5 and d41 / d81 > 2.5, (d41, d81)


@serial_only  # 2 ranks: test_two_ranks_equal_serial compares a kinking path
def test_kinked_path_p2():
    """P2, n = 41: within 2.5e-5 of the converged path (measured 9.8e-6). The SIF disc goes
    down to h_tip next to a kink on P2 (at least 4 h_tip across kinks: 1.2e-3 at n = 21); the
    branch functions follow the kinks (without: 8.0e-5)."""
    d = path_distance(_kinked_path(41, 2), _KINKED)
    assert d < 2.5e-5, d


@serial_only  # 2 ranks: test_two_ranks_equal_serial compares a kinking path
def test_straight_growth_k_converges():
    """Straight edge-crack growth, 3 steps of 0.025 from a = 0.2, P1, n = 41 and 81: K_I
    against the converged K (remeshed P2 graded to h_tip = 3e-5, ``benchmarks/bench_growth.py``)
    converges, faster than O(h^2) here (measured: max errors 1.56e-3 and 1.7e-4, ratio 9.2; the
    disc is 4 h_tip behind a straight crack, so it shrinks with h).

    With a disc of at least 2 h_tip whatever the vertex (R = 0.05 at n = 41, 0.025 at 81) the
    errors were 7.2e-4 and 3.6e-4 (ratio 2.0; at n = 121, 4.2e-4 over 10 steps: not converging).
    """
    a = np.array([0.225, 0.25, 0.275])
    K = np.array([1.201884, 1.327991, 1.464323])
    err = []
    for n in (41, 81):
        V, forms, bcs, crack = edge_crack(n=n, a0=0.2)
        sim = dmf.CrackGrowth(V, crack, forms, bcs, E=E, nu=NU, increment=0.025,
                              tip_radius=0.2)
        steps = list(sim.run(max_steps=4, progress=False, fields=False))[1:]
        assert np.allclose([s.tips[0].position[0] for s in steps], a, atol=1e-4)
        err.append(np.abs(np.array([s.tips[0].K_I for s in steps]) / K - 1).max())
    assert err[1] < 3e-4 and err[0] / err[1] > 4.0, err


@serial_only  # 42 solves; the 2-rank run of test_two_ranks_equal_serial covers MPI
def test_path_converges_when_the_increment_is_halved():
    """The slightly inclined edge crack kinks and turns back to mode I over a length 0.16.

    Measured (n = 25): explicit 2.1e-3, 1.2e-3 (ratio 1.7); predictor-corrector 9.3e-4,
    4.9e-4 (ratio 1.9). Both converge about linearly in the increment here (n = 81: ratios 1.9
    and 1.6), the corrected paths 2.3-2.6x closer. (Before the branch functions followed the
    kinks, the corrector's 7.3 at n = 25 was a coarse-mesh effect: 1.7 at n = 81.)
    """
    length = 0.16
    d = {}
    for pc in (False, True):
        paths = []
        for da in (length / 2, length / 4, length / 8):
            V, forms, bcs, _ = edge_crack(n=25, a0=0.2)
            sim = dmf.CrackGrowth(V, dmf.Crack([[-0.1, 0.05], [0.2, 0.0]]), forms, bcs, E=E,
                                  nu=NU, increment=da, tip_radius=0.15, predictor_corrector=pc)
            for _ in sim.run(max_steps=round(length / da), progress=False):
                pass
            assert sim.steps[-1].tips[0].status == "growing"
            paths.append(sim.cracks[0].points[1:])
        d[pc] = path_distance(paths[0], paths[1]), path_distance(paths[1], paths[2])
        assert d[pc][1] < 0.75 * d[pc][0], d
    assert max(d[True][0] / d[False][0], d[True][1] / d[False][1]) < 0.5, d


def test_bad_input():
    V, forms, bcs, crack = edge_crack(n=9, a0=0.4)

    def make(c=crack, **kw):
        args = {"E": E, "nu": NU, "increment": 0.05} | kw
        return dmf.CrackGrowth(V, c, forms, bcs, **args)

    with pytest.raises(ValueError, match="increment must be a positive length"):
        make(increment=0.0)
    with pytest.raises(ValueError, match=r"criterion .hoop.: use one of max_hoop_stress"):
        make(criterion="hoop")
    with pytest.raises(ValueError, match="outside the domain"):
        make(dmf.Crack([[2.0, 0.0], [3.0, 0.0]]))
    with pytest.raises(ValueError, match="no tip inside the body"):
        make(dmf.Crack([[-0.1, 0.1], [1.1, 0.1]]))
    with pytest.raises(ValueError, match="local_symmetry corrects the kink by its own"):
        make(criterion="local_symmetry", predictor_corrector=True)
    with pytest.raises(ValueError, match="cracks 0 and 1 cross"):
        make([crack, dmf.Crack([[0.3, -0.2], [0.3, 0.2]])])
    msh3 = mesh.create_unit_cube(COMM, 2, 2, 2)
    from dolfinx import fem

    with pytest.raises(ValueError, match="2D vector displacement space"):
        dmf.CrackGrowth(fem.functionspace(msh3, ("Lagrange", 1, (3,))), crack, forms, [],
                        E=E, nu=NU, increment=0.1)
