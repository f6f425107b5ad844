"""The enriched solution is the same on 2 and 3 ranks as in serial, no particle gathered.

Counts (null-space dimension, enrichment dofs, SIF warnings) exactly; point values, gradients,
K and the norm of to_dolfinx to 1e-13 of their own magnitude (measured <= 7.9e-14); error norms
to 1e-11 (measured <= 2.7e-13 here; see manufactured.VALUE_RTOL, NORM_RTOL).
"""

from pathlib import Path

from mpi4py import MPI

import pytest
from manufactured import assert_same_values, run_script

HERE = Path(__file__).parent


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_two_ranks_equal_serial(tmp_path):
    s = run_script(HERE / "mpi_enriched.py", 1, tmp_path / "serial.npz")
    # 2 ranks, and 3 (an odd partition, a rank with few enrichment dofs; 3 processes on 2
    # cores take about 5 s here)
    for n in (2, 3):
        p = run_script(HERE / "mpi_enriched.py", n, tmp_path / f"parallel{n}.npz")
        assert_same_values(s, p)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_a_cloud_on_one_ranks_cells_does_not_hang(tmp_path):
    """``mpi_local_cloud.py``: a rank without enriched cells, a mesh without facets (it hung).

    The solution at fixed points and the enrichment dofs on 2 ranks equal serial's.
    """
    s = run_script(HERE / "mpi_local_cloud.py", 1, tmp_path / "serial.npz", timeout=120)
    p = run_script(HERE / "mpi_local_cloud.py", 2, tmp_path / "parallel.npz", timeout=120)
    assert_same_values(s, p)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_what_happens_on_one_rank_only_does_not_hang_the_other(tmp_path):
    """``mpi_no_hang.py`` on 2 ranks: both ways the ranks hung before (the script timed out).

    1. Problems in reference cycles, collected on rank 0 only: ``LinearProblem.__del__``
       destroyed the PETSc objects collectively from inside the collector. Asserted: once
       the next problem's set-up has cleaned up, no communicator is lost.
    2. A local evaluation failing on rank 0 only inside ``eval``, ``eval_gradient``,
       ``to_dolfinx``, ``error_norms`` and the RK space's test of its moment matrices: rank 1
       waited in the collective that follows.
       Asserted: rank 0 raises its error, rank 1 a RuntimeError naming another rank.
    """
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "out.txt"
    exe = Path(sys.executable)
    cmd = [str(exe.parent / "mpiexec"), "-n", "2", str(exe), str(HERE / "mpi_no_hang.py"),
           str(out)]
    p = subprocess.Popen(cmd, cwd=HERE, env=dict(os.environ, OMP_NUM_THREADS="1"),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        log, _ = p.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail("the 2-rank run hung")
    assert p.returncode == 0, log
    lost, *ops = out.read_text().splitlines()
    assert int(lost) <= 0
    assert ops == [f"{op}: ValueError, RuntimeError (another rank)"
                   for op in ("eval", "eval_gradient", "to_dolfinx", "error_norms", "space")]
