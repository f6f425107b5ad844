"""Benchmark RK shape-function evaluation (values + gradients): µs per evaluation point.

Cases: 2D/3D x linear/quadratic on jittered particle lattices (jitter 0.45 h, seed 0), cubic
spline, circular support. Two patterns:

* ``per-point``: ``rk(x)`` — candidates per point + evaluation (q = 1);
* ``per-cell``: one candidate list per cell of a structured grid of cells of size h, q Gauss-like
  points per cell (2D: 3x3, 3D: 3x3x3), i.e. the assembler's call pattern; also values only
  (``derivatives=0``), the call of the projected-gradient default rule.

Each pattern is timed with the numpy reference code (backend ``"numpy"``) and the compiled C
kernel (``"compiled"``, :mod:`dolfinx_meshfree.rk.compiled`) in the same run, with the ratio
(``speedup_*`` columns); the compiled kernel's lanes (8 points per AVX-512 operation, 4 per
AVX2 operation, chosen by the CPU) are printed first. ``rk(x)`` includes the candidate search
(cKDTree, not compiled).

Times are the best of 5 runs (numpy and compiled alternately), measured as CPU time of this
(single-threaded, ``OPENBLAS_NUM_THREADS=1``) process, so that other jobs on a shared machine
distort them less than wall-clock time would (cache/memory-bandwidth contention still does).
Writes
``results/bench_rk.csv`` (in the repository root).
"""

from __future__ import annotations

import os

# one core: the targets are per core (BLAS threads would only blur the small matmuls)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import csv
import pathlib
import time

import numpy as np

from dolfinx_meshfree.rk import compiled
from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions

ROOT = pathlib.Path(__file__).resolve().parents[1]


def lattice(d: int, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    g = np.arange(n) * h
    pts = np.stack(np.meshgrid(*([g] * d), indexing="ij"), axis=-1).reshape(-1, d)
    return pts + rng.uniform(-0.45 * h, 0.45 * h, pts.shape)


def best_time(fn, repeat: int = 5) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def best_times_ab(fn, repeat: int = 5) -> dict[str, float]:
    """Best CPU times of ``fn`` with the numpy and the compiled backend, run alternately.

    Alternating the two (instead of all numpy runs, then all compiled runs) gives both the same
    share of the machine's load: on a shared machine the ratio then varies less between runs.
    """
    best = {"numpy": np.inf, "compiled": np.inf}
    for _ in range(repeat):
        for name in best:
            with compiled.backend(name):
                t0 = time.process_time()
                fn()
                best[name] = min(best[name], time.process_time() - t0)
    return best


def run_case(d: int, order: int, support: float, n_side: int, n_eval: int, ncell_side: int):
    rng = np.random.default_rng(0)
    h = 1.0 / (n_side - 1)
    pts = lattice(d, n_side, h, rng)
    rk = RKShapeFunctions(pts, np.full(len(pts), support * h), order)
    # per point, in the interior
    x = rng.uniform(0.25, 0.75, (n_eval, d))
    idx, vals = rk(x)
    nb = float((vals.phi != 0).sum(axis=1).mean())
    # per cell: cells of size h in the interior, 3^d points per cell
    ref = np.array([0.5 - 0.5 * np.sqrt(0.6), 0.5, 0.5 + 0.5 * np.sqrt(0.6)])
    qpts = np.stack(np.meshgrid(*([ref] * d), indexing="ij"), axis=-1).reshape(-1, d) * h
    corner = 0.3 + np.stack(
        np.meshgrid(*([np.arange(ncell_side) * h] * d), indexing="ij"), axis=-1
    ).reshape(-1, d)
    xc = corner[:, None, :] + qpts[None, :, :]
    centres = corner + 0.5 * h
    reach = 0.5 * np.sqrt(d) * h
    cand = rk.candidates(centres, reach)
    npts = xc.shape[0] * xc.shape[1]
    row = {
        "d": d,
        "order": order,
        "support_h": support,
        "N": len(pts),
        "neighbours_per_point": round(nb, 1),
        "k_per_cell": cand.shape[1],
        "us_per_point_cell_candidates": round(
            best_time(lambda: rk.candidates(centres, reach)) / npts * 1e6, 3
        ),
    }
    # the same calls with the numpy reference code and the compiled kernel, alternately
    calls = {
        "call": (lambda: rk(x), n_eval),
        "evaluate": (lambda: rk.evaluate(x[:, None, :], idx), n_eval),
        "cell_evaluate": (lambda: rk.evaluate(xc, cand), npts),
        # values only: the call of the projected-gradient default (quadrature/projection)
        "cell_values": (lambda: rk.evaluate(xc, cand, derivatives=0), npts),
    }
    for what, (fn, n) in calls.items():
        for name, t in best_times_ab(fn).items():
            row[f"us_per_point_{what}_{name}"] = round(t / n * 1e6, 3)
    for what in ("call", "evaluate", "cell_evaluate", "cell_values"):
        row[f"speedup_{what}"] = round(
            row[f"us_per_point_{what}_numpy"] / row[f"us_per_point_{what}_compiled"], 1
        )
    return row


def main() -> None:
    cases = [
        (2, 1, 2.0, 201, 40000, 60),
        (2, 2, 3.0, 201, 20000, 40),
        (3, 1, 2.0, 31, 10000, 10),
        (3, 2, 3.0, 31, 4000, 8),
    ]
    rows = []
    print(f"compiled kernel: {compiled._lanes()} points per vector operation (AVX-512: 8, AVX2: 4)")
    for case in cases:
        r = run_case(*case)
        rows.append(r)
        print(
            f"{r['d']}D order {r['order']} (a = {r['support_h']} h, {r['neighbours_per_point']} "
            f"neighbours, k/cell {r['k_per_cell']}), µs per point, numpy -> compiled (ratio): "
            f"per cell {r['us_per_point_cell_evaluate_numpy']} -> "
            f"{r['us_per_point_cell_evaluate_compiled']} ({r['speedup_cell_evaluate']}x), "
            f"values only {r['us_per_point_cell_values_numpy']} -> "
            f"{r['us_per_point_cell_values_compiled']} ({r['speedup_cell_values']}x); "
            f"per point evaluate {r['us_per_point_evaluate_numpy']} -> "
            f"{r['us_per_point_evaluate_compiled']} ({r['speedup_evaluate']}x), "
            f"rk(x) {r['us_per_point_call_numpy']} -> {r['us_per_point_call_compiled']} "
            f"({r['speedup_call']}x); cell candidates {r['us_per_point_cell_candidates']} µs",
            flush=True,
        )
    out = ROOT / "results"
    out.mkdir(exist_ok=True)
    with open(out / "bench_rk.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    print(f"wrote {out / 'bench_rk.csv'}")


if __name__ == "__main__":
    main()
