"""The demos run to completion (small sizes) and write their figures and fields; the numbers the
README quotes from them are asserted where a run takes a few seconds.

* ``demo_poisson_layer.py``: H1 error 0.495 with 1 037 dofs (P1 + RK on 16 x 16) against 2.57
  for P1 at equal dofs (31 x 31): the demo's own solve functions at the demo's settings.
* ``demo_plate_hole.py``: σ_xx at the top of the hole 2.955 (P1 + RK) and 2.01 (P1) against
  Kirsch's 3, at the demo's settings.
* ``demo_edge_crack.py``: K_I -> 3.5412 (the full run's Richardson limit, order 1.97, from
  21 ... 161 cells; the 161-cell solve alone takes ~50 s, so the limit itself is not
  recomputed): the quick run's two meshes (the first two of the full run) approach that limit
  at order 2.
* ``demo_mesh_alignment.py``: no mesh-alignment bias: the cos 2θ ellipticity of the RK2
  contour is < 1 % of P1's on the aligned mesh, and the RK2 errors do not depend on the
  background mesh (aligned slivers or the structured mesh) while P1's change by ~3x.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _import_demo(name, tmp_path, monkeypatch):
    """Import demos/<name>.py (its main() does not run), writing to tmp_path."""
    import importlib

    monkeypatch.setenv("DMF_DEMO_OUT", str(tmp_path))
    monkeypatch.setenv("DMF_DEMO_QUICK", "0")
    monkeypatch.syspath_prepend(str(ROOT / "demos"))
    return importlib.import_module(name)


def _quick(tmp_path, demo, timeout=120, nproc=1):
    """Run demos/<demo> with DMF_DEMO_QUICK=1 into tmp_path (on ``nproc`` MPI ranks); the
    finished process. A run still going after ``timeout`` s (a hang) is killed with its ranks."""
    env = dict(os.environ, DMF_DEMO_QUICK="1", DMF_DEMO_OUT=str(tmp_path), OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(ROOT / "demos" / demo)]
    if nproc > 1:
        mpiexec = Path(sys.executable).parent / "mpiexec"
        cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "-n", str(nproc), *cmd]
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"{demo} on {nproc} rank(s) did not finish in {timeout} s")
    assert p.returncode == 0, err[-2000:]
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def _tables(stdout):
    """The rows of a demo's tables without their last column (the wall time): a label, then
    numbers only."""
    rows = []
    for line in stdout.splitlines():
        tokens = line.split()
        nums = 0
        for t in reversed(tokens):
            try:
                float(t)
            except ValueError:
                break
            nums += 1
        if line[:1].isalpha() and nums >= 2:
            rows.append(" ".join(tokens[:-1]))
    return rows


def _same_in_parallel(tmp_path, demo, serial, lines=(), timeout=120, nproc=2):
    """The demo's quick run on ``nproc`` (2) ranks prints the serial run's tables (times aside)
    and its lines starting with one of ``lines`` (up to a ";"), to the last printed digit.

    (The demos are user scripts: a collective called on one rank only, such as a dolfinx
    ``fem.Expression`` made where a point lies or ``eval`` inside ``if comm.rank == 0``, hangs
    2 ranks; a pickled ``comm.allreduce`` of a numpy array with ``MPI.MAX`` raises.)
    """
    par = _quick(tmp_path / f"ranks_{nproc}", demo, timeout=timeout, nproc=nproc)

    def picked(out):
        return _tables(out) + [x.split(";")[0] for x in out.splitlines() if x.startswith(lines)]

    rows = picked(serial.stdout)
    assert _tables(serial.stdout) and picked(par.stdout) == rows, par.stdout
    return par


def _dofs_at(stdout, label, target):
    """Dofs a ladder of ``cost_chart.report``'s table needs for the error ``target``: log-log
    interpolation of its rows, or extrapolation from its last two."""
    rows = [line[26:].split() for line in stdout.splitlines()
            if line[:26].strip() == label and len(line[26:].split()) in (3, 4)]
    d, e = np.log([float(r[0]) for r in rows]), np.log([float(r[1]) for r in rows])
    if np.log(target) >= e[-1]:
        return float(np.exp(np.interp(np.log(target), e[::-1], d[::-1])))
    return float(np.exp(d[-1] + (d[-1] - d[-2]) / (e[-1] - e[-2]) * (np.log(target) - e[-1])))


def _table_row(stdout, label):
    """The numbers after ``label`` in a demo's table line (a trailing ° is dropped)."""
    for line in stdout.splitlines():
        if line.startswith(label):
            return [float(t.rstrip("°")) for t in line[len(label):].split()]
    raise AssertionError(f"no row {label!r} in\n{stdout}")


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="serial, like the README's run")
def test_poisson_layer_readme_numbers(tmp_path, monkeypatch):
    # README (Demos): "H1 error 0.495 with 1 037 dofs vs 2.57 for P1 at equal dofs"; measured
    # 0.4954 and 2.5702 (the demo's table)
    demo = _import_demo("demo_poisson_layer", tmp_path, monkeypatch)
    row, _ = demo.solve_enriched(16)
    p1 = demo.solve_p1(round(np.sqrt(row["dofs"])) - 1, "P1, same dofs")
    print("P1 + RK", row["dofs"], row["H1"], "P1", p1["dofs"], p1["H1"])
    assert row["dofs"] == 1037 and p1["dofs"] == 1024
    assert abs(row["H1"] - 0.495) < 0.005 and abs(p1["H1"] - 2.57) < 0.01


def test_plate_hole_readme_numbers(tmp_path, monkeypatch):
    # README (Demos): "σ_xx at the hole 2.955 vs exact 3 (P1: 2.01)"; measured 2.9548, 2.0124
    # (2.9404 with the 96-point Gauss rule, before the projected-gradient default)
    demo = _import_demo("demo_plate_hole", tmp_path, monkeypatch)
    row, _ = demo.solve_enriched(demo.H, demo.H_HOLE)
    p1 = demo.solve_p1(demo.H, demo.H_HOLE, "P1, coarse")
    print("sxx(0, a): P1 + RK", row["sxx"], "P1", p1["sxx"])
    assert abs(row["sxx"] - 2.955) < 0.005 and abs(p1["sxx"] - 2.01) < 0.005


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_demo_poisson_layer_quick(tmp_path):
    env = dict(os.environ, DMF_DEMO_QUICK="1", DMF_DEMO_OUT=str(tmp_path))
    proc = subprocess.run([sys.executable, str(ROOT / "demos" / "demo_poisson_layer.py")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=40)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "P1 + RK" in proc.stdout
    for name in ("solution", "particles", "error"):
        png = tmp_path / f"poisson_layer_{name}.png"
        assert png.is_file() and png.stat().st_size > 0
    assert (tmp_path / "poisson_layer_enriched.bp").is_dir()


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
@pytest.mark.parametrize("demo,stem", [("demo_edge_crack.py", "edge_crack"),
                                       ("demo_inclined_crack.py", "inclined_crack"),
                                       ("demo_mesh_alignment.py", "mesh_alignment")])
def test_more_demos_quick(tmp_path, demo, stem):
    env = dict(os.environ, DMF_DEMO_QUICK="1", DMF_DEMO_OUT=str(tmp_path))
    proc = subprocess.run([sys.executable, str(ROOT / "demos" / demo)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    png = tmp_path / f"{stem}.png"
    assert png.is_file() and png.stat().st_size > 0
    assert (tmp_path / f"{stem}.bp").is_dir()
    if stem == "edge_crack":
        # README: K_I -> 3.5412 (the full run's Richardson limit, order 1.97); the quick run
        # gives the full run's first two rows (h = 1/21, 1/41: K_I 3.4758, 3.5246), whose
        # errors against that limit fall at order ~2 (measured 2.05)
        (h1, _, k1, *_), (h2, _, k2, *_) = [
            [float(t) for t in line.split()] for line in proc.stdout.splitlines()
            if line.strip()[:1] == "0"]
        order = np.log((3.5412 - k1) / (3.5412 - k2)) / np.log(h1 / h2)
        print("K_I", k1, k2, "order against the limit", order)
        assert k1 < k2 < 3.5412 and 1.8 < order < 2.3
    if stem == "mesh_alignment":
        # columns: dofs, L2, H1, r_max/r_min - 1, max|r - rc|/rc, ellipticity, axis, time
        # (measured: P1 ellipticity 1.2e-2 on the aligned mesh, RK2 3.8e-5; RK2 L2 2.813e-4
        # / 2.815e-4 on the aligned / structured mesh, P1 2.7e-2 / 9.3e-3)
        p1a = _table_row(proc.stdout, "P1, aligned mesh")
        rk2a = _table_row(proc.stdout, "RK2 + FE layer, aligned mesh")
        p1s = _table_row(proc.stdout, "P1, 18x18 mesh")
        rk2s = _table_row(proc.stdout, "RK2 + FE layer, 18x18 mesh")
        assert rk2a[5] < 0.01 * p1a[5]
        assert abs(rk2a[1] / rk2s[1] - 1) < 0.01 and abs(rk2a[2] / rk2s[2] - 1) < 0.01
        assert p1a[1] / p1s[1] > 2


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_growth_bouchard_quick(tmp_path):
    """Both cracks turn towards their holes from the first steps (Bouchard et al. 2003, fig. 14):
    the left crack (y = -2.15) rises towards the hole at (-7, 2), the right one (y = 2.15)
    descends towards the hole at (7, -2)."""
    _quick(tmp_path, "demo_growth_bouchard.py")
    out = tmp_path / "bouchard_max_hoop_stress"
    for name in ("paths.png", "sifs.png", "history.csv", "state.json", "path_crack0.csv"):
        assert (out / name).stat().st_size > 0
    assert len(list((out / "fields").glob("step_*.bp"))) == 3
    left = np.loadtxt(out / "path_crack0.csv", delimiter=",", skiprows=1)
    right = np.loadtxt(out / "path_crack1.csv", delimiter=",", skiprows=1)
    assert len(left) == len(right) == 5  # two points + 3 steps each
    assert left[-1, 2] > -2.15 + 0.1 and right[-1, 2] < 2.15 - 0.1


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_growth_dcb_quick(tmp_path):
    """The offset DCB crack is unstable: every kink turns it further from the centre line
    (Belytschko & Black 1999; Sutula et al.), so |y| grows at every step."""
    _quick(tmp_path, "demo_growth_dcb.py")
    path = np.loadtxt(tmp_path / "growth_dcb" / "path_crack0.csv", delimiter=",", skiprows=1)
    y = path[1:, 2]  # from the initial tip on
    assert len(y) == 5 and np.all(np.diff(y) > 0) and y[-1] > 3 * 0.05
    assert (tmp_path / "growth_dcb" / "paths.png").stat().st_size > 0


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_reentrant_corner_quick(tmp_path):
    """demo_reentrant_corner.py: the graded RK cloud converges at rate ~1 in h where uniform
    P1 and P2 give the singularity's 2/3 (measured 1.03 against 0.67, 0.69, n = 8 -> 16); it
    writes the pictures, the field and the error-against-cost chart."""
    proc = _quick(tmp_path, "demo_reentrant_corner.py")
    for png in ("reentrant_corner.png", "reentrant_corner_cost.png"):
        assert (tmp_path / png).stat().st_size > 0
    assert (tmp_path / "reentrant_corner.bp").is_dir()

    def rates(label):
        return [float(line.split()[-2]) for line in proc.stdout.splitlines()
                if line.startswith(label) and len(line.split()) == len(label.split()) + 4]

    assert len(rates("P1 + graded RK")) == 1 and rates("P1 + graded RK")[0] > 0.9
    assert all(abs(r - 2 / 3) < 0.05 for r in rates("P1 uniform") + rates("P2 uniform"))

    def errors(label):
        return [float(line[26:].split()[1]) for line in proc.stdout.splitlines()
                if line[:26].strip() == label]

    # README: one RK particle per cell on the corner-refined mesh gains only ~1.2x in H1 error
    # (measured 5.74e-2 -> 4.78e-2, 2.60e-2 -> 2.15e-2): reproduction does not capture r^(2/3)
    gain = np.array(errors("P1 refined to the corner")) / np.array(errors("P1 refined + RK"))
    assert len(gain) == 2 and np.all((gain > 1.1) & (gain < 1.3))
    # the same tables on 2 ranks (the vertex values of the picture were evaluated on rank 0
    # only, a collective: the run hung)
    _same_in_parallel(tmp_path, "demo_reentrant_corner.py", proc)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_pu_corner_quick(tmp_path):
    """demo_pu_corner.py: the corner PU converges at rate ~1 in h (uniform P1/P2: 2/3)."""
    proc = _quick(tmp_path, "demo_pu_corner.py")
    assert (tmp_path / "pu_corner.png").stat().st_size > 0
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith("P1 + corner")]
    assert len(rows) == 3 and all(float(r[-2]) > 0.95 for r in rows[1:])  # measured 1.08, 1.04
    # at the corner PU's finest error (7.4e-3 at 3 907 dofs), refinement toward the corner (rate
    # 1.02) needs 2.8e4 dofs (extrapolated), uniform P2 2.2e5. Counted in dofs, not seconds: the
    # quick runs take 0.1 s, which a loaded CI machine cannot time (the README's per-second
    # ratios come from the full run).
    target = float(rows[-1][-3])
    need = {m: _dofs_at(proc.stdout, m, target)
            for m in ("P1 refined to the corner", "P2 uniform")}
    assert need["P1 refined to the corner"] > 5 * int(rows[-1][-4]) and need["P2 uniform"] > 1e5


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_pu_inclusion_quick(tmp_path):
    """demo_pu_inclusion.py: the ridge converges at rate ~1 in h (uniform P1/P2: ~1/2)."""
    proc = _quick(tmp_path, "demo_pu_inclusion.py")
    assert (tmp_path / "pu_inclusion.png").stat().st_size > 0
    assert (tmp_path / "pu_inclusion.bp").is_dir()
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith("P1 + ridge")]
    assert len(rows) == 3 and all(float(r[-2]) > 0.95 for r in rows[1:])  # measured 1.12, 1.22
    # at the ridge's finest error (1.13e-1 at 2 358 dofs), refinement at r = a (rate 0.94) needs
    # 1.8e4 dofs (extrapolated), uniform P2 2.2e5; in dofs, not seconds (see test_pu_corner_quick)
    target = float(rows[-1][-3])
    need = {m: _dofs_at(proc.stdout, m, target) for m in ("P1 refined at r = a", "P2 uniform")}
    assert need["P1 refined at r = a"] > 5 * int(rows[-1][-4]) and need["P2 uniform"] > 1e5


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_pu_waves_quick(tmp_path):
    """demo_pu_waves.py (Helmholtz, k = 20, plane wave at pi/7, none of the directions):
    the plane-wave PU error falls exponentially with the number of directions (Babuška &
    Melenk; measured on 8 x 8: 2.0e-1, 1.8e-3, 2.1e-6, 4.3e-8 for 2, 4, 6, 8 directions) while
    the condition number grows by orders of magnitude (4.0e3, 8.1e4, 7.3e7, 8.5e10); with 8
    directions the 8 x 8 mesh (1 377 dofs) is 4 orders below uniform P2 on 20 x 20 (1 681
    dofs, 1.1e-1)."""
    proc = _quick(tmp_path, "demo_pu_waves.py")
    assert (tmp_path / "pu_waves_k20.png").stat().st_size > 0
    assert (tmp_path / "pu_waves.bp").is_dir()
    lines = proc.stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("k = 20, 8 x 8 mesh"))
    rows = np.array([[float(t) for t in line.split()] for line in lines[i + 1:i + 5]])
    err, cond = rows[:, 2], rows[:, 3]
    assert list(rows[:, 0]) == [2, 4, 6, 8]
    assert np.all(err[1:] < 0.05 * err[:-1]) and err[-1] < 1e-6
    assert np.all(cond[1:] > 10 * cond[:-1])
    p2 = _table_row(proc.stdout, "P2 uniform")  # the first (coarsest) P2 row
    assert err[-1] < 1e-4 * p2[1]


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in a serial subprocess")
def test_pu_hole_quick(tmp_path):
    """demo_pu_hole.py: a hole given only by a level set (dmf.Void) on a structured mesh; with
    P2, sigma_xx at the hole top is within 2 % of Kirsch's 3 at n = 25 (measured 2.9617; the
    full run's n = 97: 2.9994) and its error falls at rate ~2 per h (measured 2.11)."""
    proc = _quick(tmp_path, "demo_pu_hole.py")
    assert (tmp_path / "pu_hole.png").stat().st_size > 0 and (tmp_path / "pu_hole.bp").is_dir()
    line = next(x for x in proc.stdout.splitlines() if x.startswith("P2 + Void, n = 25"))
    sxx = float(line.split("= ")[2].split()[0])
    assert abs(sxx - 3.0) < 0.02 * 3.0
    rows = [x.split() for x in proc.stdout.splitlines() if x.startswith("P2 + Void (struct")]
    assert len(rows) == 2 and float(rows[1][-2]) > 1.5
    # the same on 2 ranks (the body-fitted gradient's Expression was made on the point's rank
    # only: the run hung) and on 3 (each rank took the first cell it found at the point, a
    # vertex of the gmsh mesh where the P1 gradient jumps: the body-fitted P1 error was 3.8e-1
    # instead of 3.8e-2)
    for nproc in (2, 3):
        _same_in_parallel(tmp_path, "demo_pu_hole.py", proc, lines=("P2 + Void, n = 25",),
                          nproc=nproc)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="runs the demo in subprocesses")
def test_plate_hole_quick_on_two_ranks(tmp_path):
    """demo_plate_hole.py prints the same table in serial and on 2 ranks (the P1 stress at the
    hole top was evaluated on the rank holding the point only: the other rank raised)."""
    proc = _quick(tmp_path, "demo_plate_hole.py")
    assert (tmp_path / "plate_hole_sxx.png").stat().st_size > 0
    _same_in_parallel(tmp_path, "demo_plate_hole.py", proc)
