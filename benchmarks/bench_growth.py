"""Crack growth: ``dmf.CrackGrowth`` on a fixed mesh against remeshing every step (dolfinx today).

Problem: the edge-crack plate of ``tests/growth_problems.py`` ([0, 1] x [-1, 1], traction 1 on
top and bottom, pinned corner (1, -1), u_x = 0 at (1, 1), E = 1, nu = 0.3, plane strain).

Straight case (mode I): the crack (-0.1, 0) -> (0.2, 0) grows in 10 steps of 0.025 (tips at
a = 0.2 ... 0.425, the crack ends at 0.45), maximum hoop stress criterion.

* enriched: ``dmf.CrackGrowth`` on the fixed structured mesh of ``edge_crack(n)``,
  n = 21, 41, 61, 81, 121, vector P1, and n = 11, 21, vector P2 (lines ``n=.. P2``),
  ``tip_radius = 0.2`` (as in ``tests/test_growth.py``,
  ``test_straight_mode_one_growth_follows_tada``);
* remesh: ``remesh_growth.remesh_edge_crack_growth``: a gmsh slit mesh rebuilt every step
  (h = 0.05, h_tip within 0.05 of the tip), plain dolfinx P1 and P2, MUMPS, the library's
  interaction integral with the same default disc.

K_I error of a step: |K_I / K_ref(a) - 1| at the step's tip, max over the 10 steps, against

* ``tada``: Tada's formula (the issue's reference; it is itself only accurate to ~0.5 %), and
* ``ref``: a converged conforming solution computed here at the 10 tip positions (P2 on a
  slit mesh graded linearly to h = 3e-5 at the tip, disc R = 0.15; changing the grading
  changes it by < 3e-5). Tada's formula is +0.19 % (a = 0.2) to -0.39 % (a = 0.425) off it,
  so errors below ~0.5 % can only be ranked against ``ref``; the comparison at equal error
  uses ``ref``.

Time per step: the median over the steps of the wall time of one step (the enriched step is
timed around ``CrackGrowth.run``'s iteration: space update, assembly, solve, SIF, advance),
with the split (enriched: ``update`` / ``assembly`` / ``solve`` / ``sif`` of the step record;
remesh: ``mesh`` (gmsh) / ``convert`` (gmsh -> dolfinx) / ``solve`` (forms, assembly, MUMPS) /
``sif``) and the median CPU time (the process is single-threaded; the CPU time is less
disturbed by other jobs on the 2 cores). JIT compilation is excluded by warm-up runs.
"Remesh / enriched at equal error": the remesh time per step interpolated (log-log) on the
remesh curve at each enriched line's K error.

Mixed-mode case: the inclined edge crack of ``growth_problems.main``
(Crack([[-0.1, 0.05], [0.2, 0.0]]), da = 0.05, 5 steps, maximum hoop stress; enriched with
``tip_radius = 0.15``; P1 as above, P2 n = 11, 21, 41) by both methods; the paths are compared
tip by tip against the finest remeshed P2 path (h_tip = 0.0025, 3e-6 from h_tip = 0.000625).

Writes ``results/bench_growth.csv`` (one row per line), ``results/bench_growth_steps.csv``
(every step) and ``results/bench_growth.png``.
"""

from __future__ import annotations

import _problems as P  # first: BLAS threads, dolfinx_meshfree before dolfinx

_ = P  # (a statement: keeps isort from moving the import above below numpy)

import time
import warnings

import numpy as np
import remesh_growth as RG
from growth_problems import NU, E, edge_crack, tada  # tests/growth_problems.py

import dolfinx_meshfree as dmf

STRAIGHT0 = [[-0.1, 0.0], [0.2, 0.0]]
DA, STEPS, TIP_RADIUS = 0.025, 10, 0.2
NS = (21, 41, 61, 81, 121)
NS_P2 = (11, 21)  # enriched vector P2 (the zone rule of degree 10, block-scaled Cholesky)
MIXED_NS_P2 = (11, 21, 41)  # (P2 n = 41 is 9.8e-6 from the converged kinked path)
H = 0.05
REMESH = {1: (0.01, 0.005, 0.0025, 0.00125), 2: (0.02, 0.01, 0.005, 0.0025, 0.00125)}
MIXED0 = [[-0.1, 0.05], [0.2, 0.0]]
MIXED_DA, MIXED_STEPS, MIXED_TIP_RADIUS = 0.05, 5, 0.15
MIXED_REMESH = {1: (0.005, 0.0025), 2: (0.01, 0.005, 0.0025)}
REF_H_TIP, REF_GRADING, REF_RADIUS = 3e-5, 0.35, 0.15


def enriched_growth(n: int, points0, da: float, steps: int, tip_radius: float,
                    degree: int = 1) -> list[dict]:
    V, forms, bcs, _ = edge_crack(n=n, degree=degree)
    sim = dmf.CrackGrowth(V, dmf.Crack(points0), forms, bcs, E=E, nu=NU, increment=da,
                          tip_radius=tip_radius)
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the disc is clipped to the boundary at n = 21
        w, c = time.perf_counter(), time.process_time()
        for s in sim.run(max_steps=steps, progress=False, fields=False):
            (t,) = s.tips
            w1, c1 = time.perf_counter(), time.process_time()
            rows.append({"tip": np.array(t.position), "K_I": t.K_I, "K_II": t.K_II,
                         "theta": t.theta, "dofs": s.dofs, "t_step": w1 - w,
                         "cpu_step": c1 - c, **{f"t_{k}": v for k, v in s.timings.items()},
                         "path": sim.cracks[0].points.copy()})
            w, c = time.perf_counter(), time.process_time()
    return rows


def reference_K(xs) -> np.ndarray:
    out = []
    for a in xs:
        pts = [[-0.1, 0.0], [a, 0.0]]
        msh, _, _ = RG.build_mesh(pts, H, REF_H_TIP, tip_radius=0.0, grading=REF_GRADING)
        uh, _ = RG.solve_elasticity(msh, 2)
        out.append(RG.slit_sif(uh, pts, REF_RADIUS)["K_I"])
    return np.array(out)


def summary(method: str, label: str, rows: list[dict], Kref=None, xs=None) -> dict:
    a = np.array([r["tip"][0] for r in rows])
    KI = np.array([r["K_I"] for r in rows])
    out = {"method": method, "line": label, "dofs": int(np.median([r["dofs"] for r in rows])),
           "t_step": float(np.median([r["t_step"] for r in rows])),
           "cpu_step": float(np.median([r["cpu_step"] for r in rows]))}
    parts = (("t_update", "t_assembly", "t_solve", "t_sif") if method == "enriched"
             else ("t_mesh", "t_convert", "t_solve", "t_sif"))
    for p in parts:
        out[p] = float(np.median([r[p] for r in rows]))
    out["err_tada"] = float(np.max(np.abs(KI / np.array([tada(x) for x in a]) - 1)))
    if Kref is not None:
        out["err_ref"] = float(np.max(np.abs(KI / np.interp(a, xs, Kref) - 1)))
    out["max_KII_over_KI"] = float(np.max(np.abs([r["K_II"] / r["K_I"] for r in rows])))
    out["max_abs_y"] = float(np.max(np.abs(rows[-1]["path"][:, 1])))
    return out


def interp_loglog(err, t, e):
    """t at error e on the curve (err, t): log-log, linear between points; below the smallest
    error, extrapolated along the last two points (up to a factor 2 in error).

    Returns ``(t, extrapolated)`` or ``(None, None)`` outside.
    """
    err, t = np.asarray(err), np.asarray(t)
    o = np.argsort(err)
    le, lt = np.log(err[o]), np.log(t[o])
    x = np.log(e)
    if le[0] <= x <= le[-1]:
        return float(np.exp(np.interp(x, le, lt))), False
    if le[0] - np.log(2.0) <= x < le[0] and le[1] > le[0]:
        slope = (lt[1] - lt[0]) / (le[1] - le[0])
        return float(np.exp(lt[0] + slope * (x - le[0]))), True
    return None, None


def step_rows(method, label, rows):
    return [{"method": method, "line": label, "step": i, "x_tip": r["tip"][0],
             "y_tip": r["tip"][1], "K_I": r["K_I"], "K_II": r["K_II"], "theta": r["theta"],
             "dofs": r["dofs"], **{k: v for k, v in r.items() if k.startswith(("t_", "cpu_"))}}
            for i, r in enumerate(rows)]


def path_distance(pa, pb) -> float:
    """Largest distance between corresponding vertices of two growth paths (same steps)."""
    m = min(len(pa), len(pb))
    return float(np.max(np.linalg.norm(pa[:m] - pb[:m], axis=1)))


def plot(lines, steps_all, xs, Kref, mixed, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(13, 10))
    a0 = ax[0, 0]
    style = {"enriched": ("o-", "C0"), "remesh P1": ("s-", "C1"), "remesh P2": ("^-", "C2")}
    for key, (mk, col) in style.items():
        sel = [r for r in lines if f"{r['method']}" == key.split()[0]
               and (key == "enriched" or r["line"].startswith(key.split()[1]))]
        if not sel:
            continue
        t = [r["t_step"] for r in sel]
        a0.loglog(t, [r["err_ref"] for r in sel], mk, color=col, label=f"{key} (vs ref)")
        a0.loglog(t, [r["err_tada"] for r in sel], mk, color=col, alpha=0.35, mfc="none",
                  label=f"{key} (vs Tada)")
        for r in sel:
            a0.annotate(r["line"], (r["t_step"], r["err_ref"]), fontsize=7,
                        textcoords="offset points", xytext=(4, 3))
    a0.axhline(5e-3, color="gray", ls=":", lw=1)
    a0.text(a0.get_xlim()[0], 5.3e-3, " Tada's formula: 0.5 %", fontsize=7, color="gray")
    a0.set_xlabel("wall time per step (s, median)")
    a0.set_ylabel("max over steps of |K_I/K_ref - 1|")
    a0.set_title("straight edge crack, 10 steps: K_I error vs time per step")
    a0.legend(fontsize=7)
    a1 = ax[0, 1]
    names = [f"{r['method'][:3]} {r['line']}" for r in lines]
    parts = [("mesh (remesh) / space update (enriched)", "t_mesh", "t_update"),
             ("convert", "t_convert", None), ("assembly (enriched)", None, "t_assembly"),
             ("solve", "t_solve", "t_solve"), ("sif", "t_sif", "t_sif")]
    bottom = np.zeros(len(lines))
    for j, (lab, kr, ke) in enumerate(parts):
        keys = [ke if r["method"] == "enriched" else kr for r in lines]
        v = np.array([r[k] if k else 0.0 for r, k in zip(lines, keys)])
        a1.bar(names, v, bottom=bottom, color=f"C{j}", label=lab)
        bottom += v
    other = np.maximum(np.array([r["t_step"] for r in lines]) - bottom, 0.0)
    a1.bar(names, other, bottom=bottom, color="lightgray", label="other (advance, gc)")
    a1.set_ylabel("wall time per step (s, median of each part)")
    a1.set_title("time per step split (remesh 'solve' = forms + assembly + MUMPS)")
    a1.tick_params(axis="x", rotation=60, labelsize=7)
    a1.legend(fontsize=7)
    a2 = ax[1, 0]
    for (meth, lab), rows in steps_all.items():
        x = [r["tip"][0] for r in rows]
        e = [r["K_I"] / r["K_ref"] - 1 for r in rows]
        a2.plot(x, np.array(e) * 100, "o-" if meth == "enriched" else "s--", ms=3,
                label=f"{meth} {lab}")
    a2.plot(xs, 100 * (np.array([tada(x) for x in xs]) / Kref - 1), "k:", lw=2,
            label="Tada's formula")
    a2.set_xlabel("crack length a")
    a2.set_ylabel("K_I / K_ref - 1 (%)")
    a2.set_title("K_I error at every step")
    a2.legend(fontsize=6, ncol=2)
    a3 = ax[1, 1]
    for (meth, lab), p in mixed.items():
        a3.plot(p[:, 0], 1e3 * p[:, 1], "o-" if meth == "enriched" else "s--", ms=3,
                label=f"{meth} {lab}")
    a3.set_xlim(0.19, 0.46)
    a3.set_ylim(-0.5, 2.5)
    a3.set_xlabel("x")
    a3.set_ylabel("y (x 1e-3)")
    a3.set_title("mixed mode, 5 steps of 0.05: paths after the kink")
    a3.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    t_start = time.perf_counter()
    # warm-up: JIT of the enriched and of the P1/P2 forms, gmsh initialisation
    enriched_growth(11, STRAIGHT0, 0.05, 1, TIP_RADIUS)
    for deg in (1, 2):
        RG.remesh_edge_crack_growth(STRAIGHT0, 1, DA, 0.2, 0.05, deg)
    xs = 0.2 + DA * np.arange(STEPS)
    Kref = reference_K(xs)
    print("reference K_I (P2, graded slit mesh) vs Tada:")
    for x, k in zip(xs, Kref):
        print(f"  a = {x:.3f}  K_ref = {k:.6f}  Tada/K_ref - 1 = {100 * (tada(x) / k - 1):+.3f} %")

    lines, all_steps, per_step = [], {}, []
    for n, deg in [(n, 1) for n in NS] + [(n, 2) for n in NS_P2]:
        rows = enriched_growth(n, STRAIGHT0, DA, STEPS, TIP_RADIUS, deg)
        lab = f"n={n}" + (" P2" if deg == 2 else "")
        lines.append(summary("enriched", lab, rows, Kref, xs))
        all_steps[("enriched", lab)] = rows
        per_step += step_rows("enriched", lab, rows)
        print(f"enriched {lab}: {lines[-1]['t_step']:.2f} s/step")
    for deg, hts in REMESH.items():
        for ht in hts:
            rows = RG.remesh_edge_crack_growth(STRAIGHT0, STEPS, DA, H, ht, deg)
            lab = f"P{deg} h_tip={ht:g}"
            lines.append(summary("remesh", lab, rows, Kref, xs))
            all_steps[("remesh", lab)] = rows
            per_step += step_rows("remesh", lab, rows)
            print(f"remesh {lab}: {lines[-1]['t_step']:.2f} s/step")
    for rows in all_steps.values():
        for r in rows:
            r["K_ref"] = float(np.interp(r["tip"][0], xs, Kref))
    for r in per_step:
        r["K_ref"] = float(np.interp(r["x_tip"], xs, Kref))
        r["K_tada"] = float(tada(r["x_tip"]))
    print()
    print("straight edge crack, 10 steps of 0.025 from a = 0.2 (max over steps; times: median "
          "per step, wall s; cpu = CPU s)")
    cols = ["method", "line", "dofs", "err_ref", "err_tada", "t_step", "cpu_step", "t_update",
            "t_mesh", "t_convert", "t_assembly", "t_solve", "t_sif", "max_KII_over_KI",
            "max_abs_y"]
    print(P.table(lines, cols, {"err_ref": ".2e", "err_tada": ".2e", "t_step": ".3f",
                                "cpu_step": ".3f", "max_KII_over_KI": ".1e",
                                "max_abs_y": ".1e"}))

    # -- equal error ---------------------------------------------------------------------------
    print()
    enr = [r for r in lines if r["method"] == "enriched"]
    curves = {f"P{d}": [r for r in lines if r["line"].startswith(f"P{d}")] for d in REMESH}
    verdicts = []
    for key, timer in (("t_step", "wall"), ("cpu_step", "CPU")):
        print(f"remesh time per step / enriched time per step at equal K error ({timer}, vs ref):")
        for r in enr:
            parts = []
            best = None
            for name, cur in curves.items():
                t, extra = interp_loglog([c["err_ref"] for c in cur],
                                         [c[key] for c in cur], r["err_ref"])
                if t is None:
                    parts.append(f"{name}: outside its range")
                    continue
                note = " (extrapolated)" if extra else ""
                parts.append(f"{name}: {t:.3f} s -> ratio {t / r[key]:.3g}{note}")
                if best is None or t < best[0]:
                    best = (t, name, note)
            if best is not None:
                r[f"ratio_best_remesh_{timer}"] = best[0] / r[key]
                verdicts.append((timer, r["line"], r["err_ref"], best[0] / r[key], best[1],
                                 best[2]))
            print(f"  enriched {r['line']} (err {r['err_ref']:.2e}, {r[key]:.3f} s): "
                  + "; ".join(parts))
    for timer, lab, e, q, name, note in verdicts:
        if 0.8 <= q <= 1.25:
            verdict = f"about even (remesh/enriched = {q:.2f})"
        elif q < 1:
            verdict = f"remeshing ({name}) wins by {1 / q:.1f}x per step"
        else:
            verdict = f"the enriched CrackGrowth wins by {q:.1f}x per step"
        print(f"  at K error {100 * e:.3f} % (enriched {lab}): {verdict} ({timer}{note})")

    # -- mixed mode ------------------------------------------------------------------------------
    print()
    mixed, mixed_rows = {}, []
    for n, deg in [(n, 1) for n in NS] + [(n, 2) for n in MIXED_NS_P2]:
        rows = enriched_growth(n, MIXED0, MIXED_DA, MIXED_STEPS, MIXED_TIP_RADIUS, deg)
        lab = f"n={n}" + (" P2" if deg == 2 else "")
        mixed[("enriched", lab)] = rows[-1]["path"]
        mixed_rows.append(("enriched", lab, rows))
        per_step += step_rows("enriched mixed", lab, rows)
    for deg, hts in MIXED_REMESH.items():
        for ht in hts:
            rows = RG.remesh_edge_crack_growth(MIXED0, MIXED_STEPS, MIXED_DA, H, ht, deg)
            mixed[("remesh", f"P{deg} h_tip={ht:g}")] = rows[-1]["path"]
            mixed_rows.append(("remesh", f"P{deg} h_tip={ht:g}", rows))
            per_step += step_rows("remesh mixed", f"P{deg} h_tip={ht:g}", rows)
    ref_key = ("remesh", f"P2 h_tip={MIXED_REMESH[2][-1]:g}")
    pref = mixed[ref_key]
    print(f"mixed mode (inclined edge crack, 5 steps of 0.05): distances to the {ref_key[1]} path")
    mtab = []
    for meth, lab, rows in mixed_rows:
        p = mixed[(meth, lab)]
        mtab.append({"method": meth, "line": lab, "dofs": int(np.median([r["dofs"] for r in rows])),
                     "t_step": float(np.median([r["t_step"] for r in rows])),
                     "theta0_deg": np.degrees(rows[0]["theta"]),
                     "K_II/K_I step0": rows[0]["K_II"] / rows[0]["K_I"],
                     "final tip x": p[-1, 0], "final tip y": p[-1, 1],
                     "max tip distance": path_distance(p, pref)})
    print(P.table(mtab, list(mtab[0]), {"final tip x": ".5f", "final tip y": ".5f",
                                        "max tip distance": ".2e", "theta0_deg": ".3f",
                                        "K_II/K_I step0": ".4f", "t_step": ".3f"}))
    d_fin = path_distance(mixed[("enriched", f"n={NS[-1]}")], pref)
    print(f"max distance between the enriched n={NS[-1]} and the remesh {ref_key[1]} paths: "
          f"{d_fin:.2e} (da = {MIXED_DA})")
    for r in lines:
        r["mixed_max_tip_distance"] = None
    for m in mtab:
        lines.append({"method": m["method"] + " mixed", "line": m["line"], "dofs": m["dofs"],
                      "t_step": m["t_step"], "mixed_max_tip_distance": m["max tip distance"]})

    P.save_csv("bench_growth.csv", lines)
    P.save_csv("bench_growth_steps.csv", per_step)
    P.RESULTS.mkdir(exist_ok=True)
    plot([r for r in lines if r["method"] in ("enriched", "remesh")], all_steps, xs, Kref,
         mixed, P.RESULTS / "bench_growth.png")
    print(f"\nwrote results/bench_growth.csv, bench_growth_steps.csv, bench_growth.png "
          f"({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
