"""The enriched solution is the same on 2 ranks as in serial (1e-10), no particle gathered."""

from pathlib import Path

from mpi4py import MPI

import pytest
from manufactured import assert_same_values, run_script

HERE = Path(__file__).parent


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_two_ranks_equal_serial(tmp_path):
    s = run_script(HERE / "mpi_enriched.py", 1, tmp_path / "serial.npy")
    p = run_script(HERE / "mpi_enriched.py", 2, tmp_path / "parallel.npy")
    assert_same_values(s, p)
