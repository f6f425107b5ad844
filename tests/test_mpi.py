"""The enriched solution is the same on 2 ranks as in serial, no particle gathered.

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
    p = run_script(HERE / "mpi_enriched.py", 2, tmp_path / "parallel.npz")
    assert_same_values(s, p)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_problem_collected_on_one_rank_neither_hangs_nor_leaks(tmp_path):
    """``mpi_collected_problem.py``: problems in reference cycles, collected on rank 0 only.

    Before the fix ``LinearProblem.__del__`` destroyed the PETSc objects collectively from
    inside the collector, and the two ranks hung (the script timed out); asserted: the run
    ends, and once the next problem's set-up has cleaned up, no communicator is lost.
    """
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "lost.txt"
    exe = Path(sys.executable)
    cmd = [str(exe.parent / "mpiexec"), "-n", "2", str(exe),
           str(HERE / "mpi_collected_problem.py"), str(out)]
    p = subprocess.Popen(cmd, cwd=HERE, env=dict(os.environ, OMP_NUM_THREADS="1"),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        log, _ = p.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail("the 2-rank run hung (a collective destroy inside the garbage collector)")
    assert p.returncode == 0, log
    assert int(out.read_text()) <= 0
