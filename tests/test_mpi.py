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
