"""Assembly throughput, set-up + assembly time and memory of P1 + RK against dolfinx P2.

Cases: 2D scalar Poisson (the manufactured problem of ``tests/manufactured.py``) and 2D vector
elasticity (vector P1), RK order 1 and 2, uniform particles at the mesh spacing (``sprinkle``
lattice, no jitter), support 2.5 h, the space's default enriched-cell quadrature (projected
gradients: 6 points per triangle, ``quadrature/projection.py``). Everything is
measured in one run on one machine, single-threaded, as CPU time of the process
(``time.process_time``, see ``_problems.py``: equals wall time on an idle core). dolfinx forms
and the plugin's Expressions are JIT-compiled (and cached) by a warm-up on a 4 x 4 mesh first,
so no timing below contains compilation.

1. Throughput, in element-matrix entries per second:

   * enrichment: entries = Σ over enriched cells of n_f² x nq, n_f = (FE + enrichment functions
     active on the cell) x bs (unrolled, padding excluded), nq = points of the enriched rule;
     time t_enr = t(``assemble_system``) - t_FE, where t_FE is the dolfinx part measured on its
     own: ``fem.petsc.assemble_matrix`` + ``assemble_vector`` + ``apply_lifting`` + ``set_bc``
     of the assembler's own compiled forms (``assembler.a``/``.L``) into a dolfinx matrix/vector
     of the same P1 space (best of several runs each). "matrix only" uses
     ``assembler.assemble_matrix`` minus dolfinx's ``assemble_matrix`` in the same way.
     A second estimate wraps the assembler's internal steps with timers in one
     ``assemble_system`` call (breakdown columns ``fe_block``, ``tabulate``, ``insert``, ...).
   * dolfinx P2 on the same mesh: entries = n_cells x (6 bs)² x nq, nq of the rule FFCx uses
     for the P2 bilinear form (degree from UFL's estimate: 2, 3 points); time = best of 7
     ``fem.petsc.assemble_matrix`` (pre-created form and matrix, ``zeroEntries`` +
     ``assemble`` included).

   ratio = dolfinx throughput / enrichment throughput (target: <= 3).

2. Equal dofs: P1 + RK on the n x n mesh vs P2 on the m x m mesh with the closest number of dofs.
   Enriched: set-up = ``sprinkle`` + ``EnrichedSpace`` + ``LinearProblem`` (incl. the sparsity
   pattern), assembly = ``assemble_system`` (best run), solve = MUMPS. P2: set-up =
   ``fem.form`` (cached JIT) + matrix/vector/KSP creation, assembly = matrix + vector, solve =
   MUMPS (best of 3). Ratio ``enr_setup_asm / p2_asm_solve`` as the issue asks, and the ratio of
   full pipelines.

3. Memory: each variant (P1 + RK at the highest RK order, plain P1 on the same mesh, P2 at
   equal dofs) in a fresh
   subprocess; once mesh, space and UFL forms exist the kernel's peak-RSS mark is reset
   (``/proc/self/clear_refs``; the import of dolfinx alone peaks higher than most variants),
   then the increase of the peak RSS (VmHWM) over that baseline after set-up, assembly
   and solve is reported, plus the RSS retained at the end; nnz of the matrix (``getInfo``).

Writes ``results/bench_assembly.csv``, ``results/bench_assembly_memory.csv``,
``results/bench_assembly.png`` and ``results/bench_assembly_profile.txt`` (cProfile of one
``assemble_system``, largest case).
"""

from __future__ import annotations

import _problems as P  # first: BLAS threads, dolfinx_meshfree before dolfinx

_ = P  # (a statement: keeps isort from moving the import above below numpy)

import cProfile
import gc
import io
import json
import pstats
import subprocess
import sys
import time
from collections import defaultdict

from petsc4py import PETSc

import numpy as np

import dolfinx_meshfree as dmf
from dolfinx.fem import petsc as fp

CASES = [  # (kind, n, RK order)
    ("poisson", 48, 1),
    ("poisson", 48, 2),
    ("elasticity", 48, 1),
    ("elasticity", 48, 2),
]
REPEAT_ENR = 2  # enriched assemblies are seconds long; the dolfinx ones are repeated more
# (assemble_system: the first run + the timed breakdown run; assemble_matrix: REPEAT_ENR - 1)
REPEAT_FE = 7
TARGET = 3.0


# -- helpers -----------------------------------------------------------------------------------
def enrichment_entries(W) -> tuple[int, float, float]:
    """Σ_cells n_f² nq over enriched cells, mean n_f and mean enrichment functions per cell."""
    bs = W.bs
    cells = W.cells
    nfe = W.V.dofmap.list.shape[1]
    nq = cell_points(W)
    if hasattr(W, "cell_dofs"):
        kact = (W.cell_dofs(cells) >= 0).sum(axis=1)
    else:
        kact = (W.tabulate(cells, W.quadrature.points[:1]).dofs >= 0).sum(axis=1)
    nf = (nfe + kact) * bs
    return int(np.sum(nf**2 * nq)), float(nf.mean()), float(kact.mean())


def cell_points(W) -> np.ndarray:
    """Integration points per enriched cell, as the assembler uses them (the projected rule's
    6 per triangle, or the Gauss rule's), in the order of ``W.cells``."""
    nq = np.full(len(W.cells), W.quadrature.num_points)
    for cb, X, *_ in W.quadrature_batches(W.cells, smoothing=True):
        nq[np.searchsorted(W.cells, cb)] = X.shape[-2]  # W.cells is sorted
    return nq


# internal steps of EnrichedAssembler timed by the breakdown: category -> method names (the
# first existing name of "tabulate" only, since _tables calls _scalar_tables)
_STEPS = {
    "fe_block": ["_fe_matrix_begin"],
    "mat_finalize": ["_fe_matrix_end"],
    "vector_finish": ["_finish_vector"],
    "tabulate": ["_scalar_tables", "_tables"],
    "operator": ["_operator"],
    "contract": ["_blocked_matrix", "_blocked_vector", "_bilinear_blocks"],
    "insert": ["_insert"],
    "accumulate": ["_accumulate"],
}


def timed_breakdown(asm, A, b) -> dict:
    """One ``assemble_system`` with timers around the assembler's internal steps.

    The steps are private methods of ``EnrichedAssembler`` (wrapped on the instance, restored
    afterwards); a step whose method no longer exists is reported as NaN.
    """
    acc = defaultdict(float)
    wrapped = []
    found = set()
    for cat, names in _STEPS.items():
        for name in names:
            f = getattr(asm, name, None)
            if f is None:
                continue

            def wrap(*args, _f=f, _c=cat, **kw):
                t0 = P.clock()
                try:
                    return _f(*args, **kw)
                finally:
                    acc[_c] += P.clock() - t0

            setattr(asm, name, wrap)
            wrapped.append(name)
            found.add(cat)
            if cat == "tabulate":
                break
    try:
        t0 = P.clock()
        asm.assemble_system(A, b)
        total = P.clock() - t0
    finally:
        for name in wrapped:
            delattr(asm, name)
    out = {"bd_total": total}
    for cat in _STEPS:
        out[f"bd_{cat}"] = acc[cat] if cat in found else float("nan")
    fe = acc["fe_block"] + acc["mat_finalize"] + acc["vector_finish"]
    out["bd_enrichment"] = total - fe
    return out


def warm_up() -> None:
    """JIT-compile every form/Expression used below on a tiny mesh (disk-cached by FFCx)."""
    for kind in ("poisson", "elasticity"):
        for deg in (1, 2):
            s = P.FESystem(P.build(kind, 4, deg))
            s.run()
            s.destroy()
        for order in (1, 2):
            p = P.build(kind, 4, 1)
            lp, _ = P.enriched(p, 4, order)
            P.enriched_solve(lp)
            P.destroy_enriched(lp)
    gc.collect()


# -- memory (fresh subprocess per variant) -------------------------------------------------------
def memory_child(kind: str, variant: str, n: int, order: int) -> None:
    degree = 2 if variant == "p2" else 1
    p = P.build(kind, n, degree)
    gc.collect()
    peak0 = P.peak_rss_mib()
    reset = P.reset_peak_rss()
    rss0 = P.rss_mib()
    out = {"kind": kind, "variant": variant, "n": n, "order": order if variant == "enr" else "",
           "rss_baseline_MiB": rss0, "peak_before_MiB": peak0, "peak_reset": reset}
    if variant == "enr":
        lp, _ = P.enriched(p, n, order)
        out["d_peak_setup_MiB"] = P.peak_rss_mib() - rss0
        lp.assemble()
        out["d_peak_assembly_MiB"] = P.peak_rss_mib() - rss0
        P.enriched_solve(lp)
        A, dofs = lp.A, lp.A.getSize()[0]
    else:
        s = P.FESystem(p)
        out["d_peak_setup_MiB"] = P.peak_rss_mib() - rss0
        s.assemble_matrix()
        s.assemble_vector()
        out["d_peak_assembly_MiB"] = P.peak_rss_mib() - rss0
        s.solve()
        A, dofs = s.A, s.A.getSize()[0]
    out["d_peak_solve_MiB"] = P.peak_rss_mib() - rss0
    out["d_rss_retained_MiB"] = P.rss_mib() - rss0
    out["dofs"] = dofs
    out["nnz"] = int(A.getInfo()["nz_used"])
    print("MEMORY " + json.dumps(out))


def memory(kind: str, variant: str, n: int, order: int) -> dict:
    r = subprocess.run(
        [sys.executable, __file__, "--memory", kind, variant, str(n), str(order)],
        capture_output=True, text=True, check=True,
    )
    line = [x for x in r.stdout.splitlines() if x.startswith("MEMORY ")][-1]
    return json.loads(line[len("MEMORY "):])


# -- main measurements ---------------------------------------------------------------------------
def run_case(kind: str, n: int, order: int, profile: bool = False) -> dict:
    row = {"kind": kind, "n": n, "order": order}
    p = P.build(kind, n, 1)
    bs = p.V.dofmap.index_map_bs
    ncells = p.msh.topology.index_map(2).size_local
    # -- enriched: set-up, first assembly + solve
    gc.collect()
    lp, t_set = P.enriched(p, n, order)
    first = P.enriched_solve(lp)
    W, asm = lp.W, lp.assembler
    A, b = lp.A, lp.b
    bd = timed_breakdown(asm, A, b)  # also the second timing of assemble_system
    t_sys = min(first["assembly"], bd["bd_total"])
    t_mat = P.best_of(lambda: asm.assemble_matrix(A), REPEAT_ENR - 1)
    if profile:
        pr = cProfile.Profile()
        pr.enable()
        asm.assemble_system(A, b)
        pr.disable()
        s = io.StringIO()
        st = pstats.Stats(pr, stream=s)
        s.write(f"cProfile of one assemble_system: {kind}, n = {n}, RK order {order}\n")
        st.sort_stats("tottime").print_stats(25)
        st.sort_stats("cumulative").print_stats(30)
        P.RESULTS.mkdir(exist_ok=True)
        (P.RESULTS / "bench_assembly_profile.txt").write_text(s.getvalue())
    # -- the dolfinx part of assemble_system, on its own (same compiled forms, P1 space)
    a_fe, L_fe = asm.a, asm.L
    A1 = fp.create_matrix(a_fe)
    b1 = fp.create_vector(p.V)

    def fe_mat():
        A1.zeroEntries()
        fp.assemble_matrix(A1, a_fe, bcs=[p.bc])
        A1.assemble()

    def fe_vec():
        with b1.localForm() as bl:
            bl.set(0.0)
        fp.assemble_vector(b1, L_fe)
        fp.apply_lifting(b1, [a_fe], bcs=[[p.bc]])
        b1.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fp.set_bc(b1, [p.bc])

    t_fe_mat = P.best_of(fe_mat, REPEAT_FE)
    t_fe_vec = P.best_of(fe_vec, REPEAT_FE)
    A1.destroy()
    b1.destroy()
    entries, nf_mean, k_mean = enrichment_entries(W)
    t_enr = t_sys - t_fe_mat - t_fe_vec
    t_enr_mat = t_mat - t_fe_mat
    dofs_enr = A.getSize()[0]
    row.update({
        "enriched_cells": len(W.cells), "cells": ncells, "nq_enr": float(cell_points(W).mean()),
        "k_mean": k_mean, "nf_mean": nf_mean, "dofs_enr": dofs_enr,
        "nnz_enr": int(A.getInfo()["nz_used"]),
        "entries_enr": entries,
        "t_assemble_system": t_sys, "t_assemble_matrix": t_mat,
        "t_fe_part_matrix": t_fe_mat, "t_fe_part_vector": t_fe_vec,
        "t_enr": t_enr, "t_enr_matrix": t_enr_mat,
        "thr_enr": entries / t_enr, "thr_enr_matrix": entries / t_enr_mat,
        "thr_enr_breakdown": entries / bd["bd_enrichment"],
    })
    row.update(bd)
    row.update({f"enr_{k}": v for k, v in t_set.items()})
    row["enr_assembly"] = t_sys
    row["enr_solve"] = first["solve"]
    e = dmf.error_norms(lp.u, p.u_exact, p.grad_exact)
    row["enr_L2"], row["enr_H1"] = e["L2"], e["H1_semi"]
    P.destroy_enriched(lp)
    lp = W = asm = A = b = None
    gc.collect()
    # -- dolfinx P2 throughput on the same mesh
    p2 = P.build(kind, n, 2)
    s2 = P.FESystem(p2)
    deg, nq2 = P.quadrature_points(p2.a)
    t_p2 = P.best_of(s2.assemble_matrix, REPEAT_FE)
    entries_p2 = ncells * (6 * bs) ** 2 * nq2
    row.update({"p2_qdeg": deg, "p2_nq": nq2, "entries_p2_same_mesh": entries_p2,
                "t_p2_matrix_same_mesh": t_p2, "thr_p2": entries_p2 / t_p2})
    row["ratio_thr"] = row["thr_p2"] / row["thr_enr"]
    row["ratio_thr_matrix"] = row["thr_p2"] / row["thr_enr_matrix"]
    row["ratio_thr_breakdown"] = row["thr_p2"] / row["thr_enr_breakdown"]
    s2.destroy()
    # -- dolfinx P2 at equal dofs: set-up, assembly, MUMPS solve
    m = P.p2_size_for(dofs_enr, bs)
    gc.collect()
    p2e = P.build(kind, m, 2)
    s2 = P.FESystem(p2e)
    runs = [s2.run() for _ in range(3)]
    row.update({
        "p2_m": m, "dofs_p2": s2.A.getSize()[0], "nnz_p2": int(s2.A.getInfo()["nz_used"]),
        "p2_setup": s2.t_setup, "p2_assembly": min(r["assembly"] for r in runs),
        "p2_solve": min(r["solve"] for r in runs),
    })
    if kind == "poisson":
        e2 = P.manufactured.fe_errors(s2.uh)
        row["p2_L2"], row["p2_H1"] = e2["L2"], e2["H1_semi"]
    s2.destroy()
    row["enr_setup_asm"] = row["enr_setup"] + row["enr_assembly"]
    row["p2_asm_solve"] = row["p2_assembly"] + row["p2_solve"]
    row["ratio_setup_asm_vs_p2_asm_solve"] = row["enr_setup_asm"] / row["p2_asm_solve"]
    row["enr_total"] = row["enr_setup_asm"] + row["enr_solve"]
    row["p2_total"] = row["p2_setup"] + row["p2_asm_solve"]
    row["ratio_total"] = row["enr_total"] / row["p2_total"]
    return row


def plot(rows, mem_rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{r['kind'][:4]}\nRK{r['order']} n={r['n']}" for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    w = 0.27
    ax[0].bar(x - w, [r["thr_p2"] for r in rows], w, label="dolfinx P2 assemble_matrix")
    ax[0].bar(x, [r["thr_enr"] for r in rows], w, label="enrichment (assemble_system - FE)")
    ax[0].bar(x + w, [r["thr_enr_matrix"] for r in rows], w,
              label="enrichment (assemble_matrix - FE)")
    for i, r in enumerate(rows):
        ax[0].text(i, r["thr_enr"], f"{r['ratio_thr']:.1f}x", ha="center", va="bottom")
    ax[0].set_yscale("log")
    ax[0].set_ylabel("element-matrix entries (n_f² nq) / s")
    ax[0].set_xticks(x, labels)
    ax[0].legend(fontsize=7)
    ax[0].set_title("assembly throughput (ratio = P2 / enrichment)")
    comp_e = ["enr_sprinkle", "enr_space", "enr_problem", "enr_assembly", "enr_solve"]
    comp_p = ["p2_setup", "p2_assembly", "p2_solve"]
    bottom = np.zeros(len(rows))
    for c in comp_e:
        v = np.array([r[c] for r in rows])
        ax[1].bar(x - 0.2, v, 0.38, bottom=bottom, label=c)
        bottom += v
    bottom = np.zeros(len(rows))
    for c, hatch in zip(comp_p, ("//", "..", "xx")):
        v = np.array([r[c] for r in rows])
        ax[1].bar(x + 0.2, v, 0.38, bottom=bottom, label=c, hatch=hatch, fill=False)
        bottom += v
    ax[1].set_xticks(x, [f"{lab}\n{r['dofs_enr']} / {r['dofs_p2']} dofs"
                         for lab, r in zip(labels, rows)], fontsize=7)
    ax[1].set_ylabel("time (s, CPU, 1 core)")
    ax[1].set_title("equal dofs: P1+RK (left) vs P2 (right)")
    ax[1].legend(fontsize=7)
    kinds = list(dict.fromkeys(m["kind"] for m in mem_rows))
    xm = np.arange(len(kinds))
    for j, (var, lab) in enumerate((("enr", "P1+RK"), ("p1", "P1 (same mesh)"),
                                    ("p2", "P2 (equal dofs)"))):
        v = [next(m["d_peak_solve_MiB"] for m in mem_rows
                  if m["kind"] == k and m["variant"] == var) for k in kinds]
        ax[2].bar(xm + (j - 1) * w, v, w, label=lab)
    ax[2].set_xticks(xm, [f"{k} n={next(m['n'] for m in mem_rows if m['kind'] == k)}"
                          for k in kinds])
    ax[2].set_ylabel("peak RSS increase (MiB), through solve")
    ax[2].set_title("memory")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(P.RESULTS / "bench_assembly.png", dpi=120)


def main() -> None:
    t_start = time.perf_counter()
    warm_up()
    rows = []
    for i, (kind, n, order) in enumerate(CASES):
        rows.append(run_case(kind, n, order, profile=(i == len(CASES) - 1)))
        print(f"  done {kind} n={n} order={order} ({time.perf_counter() - t_start:.0f} s)",
              flush=True)
    mem_rows = []
    for kind, n in dict.fromkeys((c[0], c[1]) for c in CASES):
        m = next(r["p2_m"] for r in rows if r["kind"] == kind)
        mem_rows.append(memory(kind, "p1", n, 0))
        mem_rows.append(memory(kind, "p2", m, 0))
        # the sparsity does not depend on the RK order: the highest order only
        mem_rows.append(memory(kind, "enr", n, max(c[2] for c in CASES if c[0] == kind)))
    P.RESULTS.mkdir(exist_ok=True)
    path = P.save_csv("bench_assembly.csv", rows)
    mpath = P.save_csv("bench_assembly_memory.csv", mem_rows)
    print("\n1. Assembly throughput (element-matrix entries/s; ratio = dolfinx P2 / enrichment;"
          f" target <= {TARGET:g})")
    print(P.table(rows, ["kind", "n", "order", "enriched_cells", "nq_enr", "k_mean", "nf_mean",
                         "entries_enr", "t_assemble_system", "t_fe_part_matrix",
                         "t_fe_part_vector", "t_enr", "thr_enr", "thr_p2", "ratio_thr"]))
    print("\n   matrix only (assemble_matrix - dolfinx assemble_matrix) and the in-call breakdown")
    print(P.table(rows, ["kind", "order", "t_assemble_matrix", "t_enr_matrix", "thr_enr_matrix",
                         "ratio_thr_matrix", "bd_total", "bd_fe_block", "bd_mat_finalize",
                         "bd_vector_finish", "bd_enrichment", "bd_tabulate", "bd_operator",
                         "bd_contract", "bd_insert", "bd_accumulate", "ratio_thr_breakdown"]))
    print("\n2. Equal dofs: P1+RK (n x n) vs dolfinx P2 (m x m), CPU time (s)")
    print(P.table(rows, ["kind", "order", "n", "dofs_enr", "p2_m", "dofs_p2", "enr_sprinkle",
                         "enr_space", "enr_problem", "enr_assembly", "enr_solve", "p2_setup",
                         "p2_assembly", "p2_solve", "enr_setup_asm", "p2_asm_solve",
                         "ratio_setup_asm_vs_p2_asm_solve", "enr_total", "p2_total",
                         "ratio_total"]))
    print(P.table([r for r in rows if r["kind"] == "poisson"],
                  ["kind", "order", "dofs_enr", "enr_L2", "enr_H1", "dofs_p2", "p2_L2", "p2_H1"]))
    print("\n3. Memory (fresh process per variant; MiB over the RSS with mesh, space, forms)")
    print(P.table(mem_rows, ["kind", "variant", "n", "order", "dofs", "nnz",
                             "d_peak_setup_MiB", "d_peak_assembly_MiB", "d_peak_solve_MiB",
                             "d_rss_retained_MiB", "peak_before_MiB", "rss_baseline_MiB"],
                  fmt={k: ".1f" for k in ("d_peak_setup_MiB", "d_peak_assembly_MiB",
                                          "d_peak_solve_MiB", "d_rss_retained_MiB",
                                          "peak_before_MiB", "rss_baseline_MiB")}))
    met = [r["ratio_thr"] <= TARGET for r in rows]
    print(f"\nthroughput target (<= {TARGET:g}x of dolfinx P2): "
          + ", ".join(f"{r['kind']} RK{r['order']}: {r['ratio_thr']:.1f}x "
                      f"{'met' if ok else 'NOT met'}" for r, ok in zip(rows, met)))
    plot(rows, mem_rows)
    print(f"wrote {path}, {mpath}, {P.RESULTS / 'bench_assembly.png'}, "
          f"{P.RESULTS / 'bench_assembly_profile.txt'} ({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--memory":
        memory_child(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
    else:
        main()
