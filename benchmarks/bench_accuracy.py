"""Accuracy against cost: P1, P2 (dolfinx) and P1 + quadratic RK; enriched-cell quadrature study.

Problem: the manufactured Poisson problem of ``tests/manufactured.py`` (u = exp(0.7x)
sin(2.3y + 0.4) on the unit square, Dirichlet on x=0, y=0, y=1, Neumann on x=1), n x n
triangles, MUMPS.

1. Convergence vs time and vs dofs, n = 8 ... 128:

   * P1, P2: ``dolfinx.fem.petsc.LinearProblem``; errors by ``manufactured.fe_errors``;
   * P1 + RK (order 2, support 2.5 h, cubic spline, uniform lattice particles at the mesh
     spacing h = 1/n, no jitter, the space's default enriched rule); errors by
     ``dmf.error_norms``.

   time = space + UFL forms + bc + (``sprinkle`` + ``EnrichedSpace``) + problem construction +
   ``solve()`` (assembly + MUMPS); the mesh and the error evaluation are not timed. Best of 3
   for cheap runs. JIT compilation is excluded by a warm-up on a 4 x 4 mesh (FFCx disk cache).

2. Quadrature study: P1 + quadratic RK, lattice particles with jitter 0.2 (seed 3, as in
   ``manufactured.poisson``), n = 16, 32, 64, enriched-cell rules
   ``dmf.subcell_rule("triangle", degree, s)`` for (s, degree) in (2, 6) (the default until
   commit 8deabcd), (3, 6), (4, 5), (4, 6), (1, 10), and the current default (``quadrature=None``).
   All errors are integrated with one fixed rule on enriched cells (``ERROR_RULE``, 16
   sub-triangles x degree 4), so the rules are compared on the solutions they produce, not on
   how they integrate the error; the script checks that rule against a finer one.

Timer: CPU time of the single-threaded process (``_problems.clock``; = wall time on an idle
core, much less disturbed by other jobs); wall times are in the CSV too.

Writes ``results/bench_accuracy.csv``, ``results/bench_accuracy.png`` (error vs time and vs
dofs), ``results/bench_quadrature.csv`` and ``results/bench_quadrature.png``.
"""

from __future__ import annotations

import _problems as P  # first: BLAS threads, dolfinx_meshfree before dolfinx

_ = P  # (a statement: keeps isort from moving the import above below numpy)

import gc
import itertools
import os
import time

import numpy as np

import dolfinx_meshfree as dmf
from dolfinx.fem.petsc import LinearProblem

MAX_N = int(os.environ.get("BENCH_ACCURACY_MAX_N", "128"))
NS = [n for n in (8, 16, 32, 64, 128) if n <= MAX_N]
NS_QUAD = (16, 32, 64)
RULES = [  # label, (subdivisions, degree) or None for the space's default
    ("(2,6) old default", (2, 6)),
    ("(3,6)", (3, 6)),
    ("(4,5)", (4, 5)),
    ("(4,6)", (4, 6)),
    ("(1,10)", (1, 10)),
    ("default", None),
]
ERROR_RULE = dmf.subcell_rule("triangle", 4, 4)
CHECK_RULE = dmf.subcell_rule("triangle", 8, 4)


def rule_of(spec):
    return None if spec is None else dmf.subcell_rule("triangle", spec[1], spec[0])


def run_fe(n: int, degree: int) -> dict:
    """dolfinx LinearProblem on P``degree``: one timed pipeline."""
    msh = P.unit_square(n)
    gc.collect()
    c0, w0 = P.clock(), time.perf_counter()
    p = P.build("poisson", n, degree, msh=msh)
    c1 = P.clock()
    lp = LinearProblem(p.a, p.L, bcs=[p.bc], petsc_options_prefix=P.prefix("fe"),
                       petsc_options=P.DIRECT)
    uh = lp.solve()
    c2, w2 = P.clock(), time.perf_counter()
    e = P.manufactured.fe_errors(uh)
    dofs = P.ndofs_fe(p.V)
    lp.solver.destroy()
    lp.A.destroy()
    return {"method": f"P{degree}", "n": n, "dofs": dofs, "L2": e["L2"], "H1": e["H1_semi"],
            "time": c2 - c0, "time_build": c1 - c0, "wall": w2 - w0}


def run_enriched(n: int, order: int = 2, jitter: float = 0.0, quadrature=None,
                 error_rule=None, check_rule=None) -> dict:
    """P1 + RK: one timed pipeline (build is inside the timer, as for the FE runs)."""
    msh = P.unit_square(n)
    gc.collect()
    c0, w0 = P.clock(), time.perf_counter()
    p = P.build("poisson", n, 1, msh=msh)
    c1 = P.clock()
    lp, t = P.enriched(p, n, order, jitter=jitter, quadrature=quadrature)
    r = P.enriched_solve(lp)
    c2, w2 = P.clock(), time.perf_counter()
    e = dmf.error_norms(lp.u, p.u_exact, p.grad_exact, quadrature=error_rule)
    row = {"method": f"P1+RK{order}", "n": n, "dofs": lp.A.getSize()[0],
           "L2": e["L2"], "H1": e["H1_semi"], "time": c2 - c0, "time_build": c1 - c0,
           "wall": w2 - w0, "setup": t["setup"], "assembly": r["assembly"], "solve": r["solve"],
           "nq": lp.W.quadrature.num_points, "rule_s": lp.W.quadrature.subdivisions,
           "rule_degree": lp.W.quadrature.degree}
    if check_rule is not None:
        ec = dmf.error_norms(lp.u, p.u_exact, p.grad_exact, quadrature=check_rule)
        row["H1_check"] = ec["H1_semi"]
        row["L2_check"] = ec["L2"]
    P.destroy_enriched(lp)
    return row


def best(fn, repeat: int) -> dict:
    rows = [fn() for _ in range(repeat)]
    out = min(rows, key=lambda r: r["time"])
    out["repeats"] = repeat
    return out


def add_rates(rows: list[dict], key: str) -> None:
    for a, b in itertools.pairwise(rows):
        b[f"rate_{key}"] = float(np.log(a[key] / b[key]) / np.log(b["n"] / a["n"]))


def warm_up() -> None:
    for deg in (1, 2):
        run_fe(4, deg)
    run_enriched(4)
    for _, spec in RULES:
        run_enriched(4, jitter=0.2, quadrature=rule_of(spec), error_rule=ERROR_RULE)
    gc.collect()


def convergence() -> list[dict]:
    rows = []
    for method in ("P1", "P2", "P1+RK2"):
        part = []
        for n in NS:
            if method == "P1+RK2":
                r = best(lambda n=n: run_enriched(n), 3 if n <= 16 else 1)
            else:
                deg = int(method[1])
                r = best(lambda n=n, d=deg: run_fe(n, d), 3 if n <= 64 else 1)
            part.append(r)
        add_rates(part, "L2")
        add_rates(part, "H1")
        rows += part
    return rows


def quadrature_study() -> list[dict]:
    rows = []
    for label, spec in RULES:
        part = []
        for n in NS_QUAD:
            check = CHECK_RULE if (spec is None and n == NS_QUAD[-1]) else None
            r = run_enriched(n, jitter=0.2, quadrature=rule_of(spec), error_rule=ERROR_RULE,
                             check_rule=check)
            r["rule"] = label if spec else f"default ({r['rule_s']},{r['rule_degree']})"
            part.append(r)
        add_rates(part, "L2")
        add_rates(part, "H1")
        rows += part
    return rows


def plot_convergence(rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 9))
    for method, mk in (("P1", "o-"), ("P2", "s-"), ("P1+RK2", "^-")):
        rs = [r for r in rows if r["method"] == method]
        t = [r["time"] for r in rs]
        d = [r["dofs"] for r in rs]
        for j, key in enumerate(("L2", "H1")):
            e = [r[key] for r in rs]
            ax[0, j].loglog(t, e, mk, label=method)
            ax[1, j].loglog(d, e, mk, label=method)
            for r in rs:
                ax[0, j].annotate(str(r["n"]), (r["time"], r[key]), fontsize=6,
                                  textcoords="offset points", xytext=(3, 3))
    for j, key in enumerate(("L2 error", "H1 seminorm error")):
        ax[0, j].set_xlabel("time: set-up + assembly + solve (s, CPU, 1 core)")
        ax[1, j].set_xlabel("dofs")
        for i in range(2):
            ax[i, j].set_ylabel(key)
            ax[i, j].grid(True, which="both", alpha=0.3)
            ax[i, j].legend()
    fig.suptitle("Manufactured Poisson: P1, P2 (dolfinx) and P1 + quadratic RK "
                 "(uniform particles at h; labels: n)")
    fig.tight_layout()
    fig.savefig(P.RESULTS / "bench_accuracy.png", dpi=120)


def plot_quadrature(rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    for label, _ in RULES:
        rs = [r for r in rows if r["rule"].split(" (")[0] == label.split(" (")[0]]
        lab = (f"{rs[0]['rule']}, nq={rs[0]['nq']}, H1 rate "
               f"{rs[-1].get('rate_H1', float('nan')):.2f}")
        n = [r["n"] for r in rs]
        ax[0].loglog(n, [r["H1"] for r in rs], "o-", label=lab)
        ax[1].loglog([r["time"] for r in rs], [r["H1"] for r in rs], "o-", label=lab)
        ax[2].loglog(n, [r["L2"] for r in rs], "o-", label=lab)
    n = np.array(NS_QUAD, dtype=float)
    ref = next(r for r in rows if r["rule"].startswith("default"))["H1"]
    ax[0].loglog(n, ref * (n / n[0]) ** -2.0, "k:", label="slope 2")
    ax[0].set_xlabel("n (cells per side)")
    ax[0].set_ylabel("H1 seminorm error (legend: rate 32 -> 64)")
    ax[1].set_xlabel("time: set-up + assembly + solve (s, CPU, 1 core)")
    ax[1].set_ylabel("H1 seminorm error")
    ax[2].set_xlabel("n (cells per side)")
    ax[2].set_ylabel("L2 error")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("P1 + quadratic RK, jitter 0.2: enriched-cell rule subcell_rule(triangle, "
                 "degree, s), labels (s, degree)")
    fig.tight_layout()
    fig.savefig(P.RESULTS / "bench_quadrature.png", dpi=120)


def main() -> None:
    w_start = time.perf_counter()
    warm_up()
    quad = quadrature_study()
    print(f"  quadrature study done ({time.perf_counter() - w_start:.0f} s)", flush=True)
    conv = convergence()
    print(f"  convergence study done ({time.perf_counter() - w_start:.0f} s)", flush=True)
    P.RESULTS.mkdir(exist_ok=True)
    p1 = P.save_csv("bench_accuracy.csv", conv)
    p2 = P.save_csv("bench_quadrature.csv", quad)
    print("\n1. Convergence and cost (time = set-up + assembly + solve, CPU s; rates vs n)")
    print(P.table(conv, ["method", "n", "dofs", "L2", "rate_L2", "H1", "rate_H1", "time",
                         "wall", "setup", "assembly", "solve", "repeats"],
                  fmt={"rate_L2": ".2f", "rate_H1": ".2f"}))
    # equal-error comparison: time to reach the RK H1 error by the FE methods (interpolated)
    print("\n   time to reach a given H1 error (log-log interpolation between runs)")
    targets = [r["H1"] for r in conv if r["method"] == "P1+RK2"]
    eq = []
    for tgt in targets:
        row = {"H1_target": tgt}
        for method in ("P1", "P2", "P1+RK2"):
            rs = [r for r in conv if r["method"] == method]
            e = np.log([r["H1"] for r in rs])[::-1]
            t = np.log([r["time"] for r in rs])[::-1]
            row[f"time_{method}"] = (float(np.exp(np.interp(np.log(tgt), e, t)))
                                     if e[0] <= np.log(tgt) <= e[-1] else float("nan"))
        eq.append(row)
    print(P.table(eq, ["H1_target", "time_P1", "time_P2", "time_P1+RK2"]))
    print("\n2. Quadrature study, P1 + RK2, jitter 0.2 (errors with the fixed rule "
          f"s={ERROR_RULE.subdivisions}, degree {ERROR_RULE.degree})")
    print(P.table(quad, ["rule", "nq", "n", "dofs", "L2", "rate_L2", "H1", "rate_H1", "time",
                         "setup", "assembly", "solve"], fmt={"rate_L2": ".2f",
                                                             "rate_H1": ".2f"}))
    chk = [r for r in quad if "H1_check" in r]
    for r in chk:
        print(f"   error-rule check (default rule, n={r['n']}): H1 {r['H1']:.6e} vs "
              f"{r['H1_check']:.6e} with s={CHECK_RULE.subdivisions}, degree "
              f"{CHECK_RULE.degree} (rel. diff {abs(r['H1'] / r['H1_check'] - 1):.1e})")
    plot_convergence(conv)
    plot_quadrature(quad)
    print(f"wrote {p1}, {p2}, {P.RESULTS / 'bench_accuracy.png'}, "
          f"{P.RESULTS / 'bench_quadrature.png'} ({time.perf_counter() - w_start:.0f} s wall)")


if __name__ == "__main__":
    main()
