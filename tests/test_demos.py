"""The headline demo runs to completion (small size) and writes its figures."""

import os
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import pytest

ROOT = Path(__file__).resolve().parents[1]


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
