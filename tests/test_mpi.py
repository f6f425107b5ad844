"""The enriched solution is the same on 2 ranks as in serial (1e-10), no particle gathered."""

import os
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

HERE = Path(__file__).parent


def _run(n, out):
    exe = Path(sys.executable)
    cmd = [str(exe), str(HERE / "mpi_enriched.py"), str(out)]
    if n > 1:
        mpiexec = exe.parent / "mpiexec"
        cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "-n", str(n), *cmd]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run(cmd, cwd=HERE, env=env, check=True, timeout=600)
    return np.load(out)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_two_ranks_equal_serial(tmp_path):
    s = _run(1, tmp_path / "serial.npy")
    p = _run(2, tmp_path / "parallel.npy")
    assert s.shape == p.shape
    assert np.abs(s - p).max() <= 1e-10 * max(1.0, np.abs(s).max())
