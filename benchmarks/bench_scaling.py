"""One MPI rank against two, phase by phase, beside the machine's own ceiling in the same run.

Problems (``_problems.py``): Poisson n = 48, 96, 192 and elasticity n = 32, 64, 128 on the
unit square (4.4k to 74k unknowns), P1 + quadratic RK (particles on the lattice of spacing 1/n,
support 2.5), MUMPS Cholesky (``SOLVER``).

Three runs of the same script, one after the other, in one invocation:

* ``1 rank``: the pipeline alone, one process;
* ``ceiling``: two independent one-process copies of that pipeline at once; what two
  processes of the same work lose to each other on this machine (memory bandwidth, caches,
  other jobs): ``ceiling = 2 * t(alone) / t(two at once)`` is the best speed-up 2 ranks can
  reach here;
* ``2 ranks``: the same problem under ``mpiexec -n 2``.

Phases (wall time, each closed by a barrier, slowest rank): ``sprinkle``, ``space``
(``EnrichedSpace``: halo, moments, dofs), ``problem`` (``LinearProblem`` set-up: forms,
pattern), ``assembly``, ``solve``. The speed-up of a phase is t(1 rank) / t(2 ranks). A kernel
change that serialises a phase shows as a speed-up near 1 while the ceiling stays near 2.

Beside each case, plain dolfinx P2 with about as many unknowns runs on one and two ranks
(``fe_*`` columns): at these sizes MUMPS itself gains little from a second rank, and that
bounds the whole pipeline's speed-up of the plugin too.

Writes ``results/bench_scaling.csv`` and ``results/bench_scaling.png``.
"""

from __future__ import annotations

import _problems as P  # first: BLAS threads, dolfinx_meshfree before dolfinx

_ = P  # (a statement: keeps isort from moving the import above below numpy)

import json
import subprocess
import sys
import time
from pathlib import Path

from mpi4py import MPI

import dolfinx_meshfree as dmf

# MUMPS Cholesky: the systems are SPD (the plugin's flagged with ``spd=True``); on 2 ranks it
# gains more than LU (Poisson n = 192, factorisation: LU 2.2-2.4 s on 1 and on 2 ranks,
# Cholesky 2.2 s on 1 rank, 1.75-1.87 s on 2; measured 2026-12-25)
SOLVER = dict(P.DIRECT, pc_type="cholesky")
CASES = (("poisson", 48), ("elasticity", 32), ("poisson", 96), ("elasticity", 64),
         ("poisson", 192), ("elasticity", 128))
PHASES = ("sprinkle", "space", "problem", "assembly", "solve")
HERE = Path(__file__).resolve()


def worker(kind: str, n: int, out: str) -> None:
    """Run the pipeline once on COMM_WORLD; rank 0 writes the phase times (slowest rank).

    ``kind`` ``"fe:<problem>"``: plain dolfinx P2 on an n x n mesh instead (forms, matrix and
    KSP in ``problem``, matrix and vector in ``assembly``), the reference of what MUMPS and
    dolfinx themselves gain from a second rank at these sizes.
    """
    comm = MPI.COMM_WORLD
    fe = kind.startswith("fe:")
    p = P.build(kind.removeprefix("fe:"), n, 2 if fe else 1, comm)
    t = {}

    def phase(name, fn):
        comm.barrier()
        t0 = time.perf_counter()
        r = fn()
        comm.barrier()
        t[name] = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        return r

    if fe:
        t["sprinkle"] = t["space"] = 0.0
        sys_ = phase("problem", lambda: P.FESystem(p, SOLVER))
        phase("assembly", lambda: (sys_.assemble_matrix(), sys_.assemble_vector()))
        phase("solve", sys_.solve)
        t["total"] = sum(t[k] for k in PHASES)
        t["dofs"] = sys_.A.getSize()[0]
        sys_.destroy()
        if comm.rank == 0:
            Path(out).write_text(json.dumps(t))
        return
    particles = phase("sprinkle", lambda: dmf.sprinkle(p.msh, spacing=1.0 / n))
    W = phase("space", lambda: dmf.EnrichedSpace(p.V, [dmf.RKEnrichment(particles, order=2)]))
    lp = phase("problem", lambda: dmf.LinearProblem(
        p.a, p.L, W, bcs=[p.bc], petsc_options_prefix=P.prefix("sc"), petsc_options=SOLVER,
        dirichlet_values=[p.u_exact], spd=True))
    phase("assembly", lp.assemble)
    phase("solve", lambda: lp.solver.solve(lp.b, lp.x))
    assert lp.solver.getConvergedReason() > 0
    t["total"] = sum(t[k] for k in PHASES)
    t["dofs"] = lp.A.getSize()[0]
    if comm.rank == 0:
        Path(out).write_text(json.dumps(t))


def _launch(kind: str, n: int, out: Path, ranks: int = 1) -> subprocess.Popen:
    cmd = [sys.executable, str(HERE), "worker", kind, str(n), str(out)]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks), *cmd]
    return subprocess.Popen(cmd)


def _run(procs: list[subprocess.Popen]) -> None:
    for q in procs:
        if q.wait(timeout=1800) != 0:
            raise RuntimeError(f"a benchmark worker failed: {q.args}")


def main() -> None:
    tmp = P.RESULTS / "bench_scaling_tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    for kind, n in CASES:
        _run([_launch(kind, n, tmp / "warm.json")])  # JIT caches, compiled RK kernel
        _run([_launch(kind, n, tmp / "one.json")])
        _run([_launch(kind, n, tmp / "a.json"), _launch(kind, n, tmp / "b.json")])
        _run([_launch(kind, n, tmp / "two.json", ranks=2)])
        one, two = (json.loads((tmp / f).read_text()) for f in ("one.json", "two.json"))
        pair = [json.loads((tmp / f).read_text()) for f in ("a.json", "b.json")]
        ceiling = 2.0 * one["total"] / max(r["total"] for r in pair)
        row = {"case": f"{kind} n={n}", "dofs": one["dofs"], "ceiling": ceiling}
        for k in (*PHASES, "total"):
            row[f"t1_{k}"], row[f"t2_{k}"] = one[k], two[k]
            row[f"speedup_{k}"] = one[k] / two[k]
        rows.append(row)
        print(f"\n{kind} n={n} ({one['dofs']} unknowns): machine ceiling for 2 processes "
              f"{ceiling:.2f}x")
        for k in (*PHASES, "total"):
            print(f"  {k:9s} 1 rank {one[k]:7.3f} s   2 ranks {two[k]:7.3f} s   "
                  f"speed-up {one[k] / two[k]:5.2f}x")
        # dolfinx P2 with as many unknowns, the same MUMPS options: what it gains itself
        m = P.p2_size_for(one["dofs"], 2 if kind == "elasticity" else 1)
        _run([_launch(f"fe:{kind}", m, tmp / "fe1.json")])
        _run([_launch(f"fe:{kind}", m, tmp / "fe2.json", ranks=2)])
        f1, f2 = (json.loads((tmp / f).read_text()) for f in ("fe1.json", "fe2.json"))
        for k in ("problem", "assembly", "solve", "total"):
            row[f"fe_t1_{k}"], row[f"fe_t2_{k}"] = f1[k], f2[k]
        row["fe_dofs"] = f1["dofs"]
        print(f"  dolfinx P2 ({f1['dofs']} unknowns): " + ", ".join(
            f"{k} {f1[k] / f2[k]:.2f}x" for k in ("problem", "assembly", "solve", "total"))
            + f" (total 1 rank {f1['total']:.3f} s, 2 ranks {f2['total']:.3f} s)")
    P.save_csv("bench_scaling.csv", rows)
    plot(rows)


def plot(rows) -> None:
    """Speed-up per phase and the ceiling, one group of bars per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = (*PHASES, "total")
    fig, ax = plt.subplots(figsize=(9, 4.5))
    w = 0.8 / len(rows)
    x = np.arange(len(keys))
    for i, r in enumerate(rows):
        ax.bar(x + i * w, [r[f"speedup_{k}"] for k in keys], w, label=r["case"])
        ax.axhline(r["ceiling"], color=f"C{i}", ls="--", lw=1,
                   label=f"{r['case']}: 2 independent processes ({r['ceiling']:.2f}x)")
    ax.axhline(1.0, color="gray", lw=0.8)
    ax.set_xticks(x + 0.4 - w / 2, keys)
    ax.set_ylabel("t(1 rank) / t(2 ranks)")
    ax.set_title("two MPI ranks against one, per phase (P1 + quadratic RK, MUMPS Cholesky)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(P.RESULTS / "bench_scaling.png", dpi=120)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "worker":
        worker(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    else:
        main()
