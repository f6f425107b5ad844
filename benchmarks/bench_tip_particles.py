"""What the tip-following RK particles buy: K_I error and time per step with and without them.

Problem: the straight edge crack of ``bench_growth.py`` (plate [0, 1] x [-1, 1], traction 1,
crack (-0.1, 0) -> (0.2, 0), 10 steps of 0.025, maximum hoop stress, vector P1 on
``edge_crack(n)``, ``tip_radius = 0.2``). Lines:

* ``xfem n``: Heaviside + geometric crack-tip enrichment only (n = 21, 41, 81);
* ``cloud n h/k``: the same plus ``tip_particles=dict(radius=0.15, spacing=1/(k n), order=2)``
  (the RK cloud follows the tip; default support 3.2 spacings, diffraction power 2), for
  n = 21, 41 and k = 2, 4.

K_I error of a step: |K_I / K_ref(a) - 1| against the converged conforming reference of
``bench_growth.py`` (graded P2 slit meshes; read from ``results/bench_growth_steps.csv`` if it is
there, else recomputed), max over the 10 steps. Time per step: median wall and CPU time of a
step of ``CrackGrowth.run`` (JIT excluded by a warm-up run). "At equal wall time": the error of
the X-FEM-only curve (log-log interpolation over n = 21, 41, 81) at the cloud line's time per
step, against the cloud line's error.

Writes ``results/bench_tip_particles.csv``, ``results/bench_tip_particles_steps.csv`` and
``results/bench_tip_particles.png``.
"""

from __future__ import annotations

import _problems as P  # first: BLAS threads, dolfinx_meshfree before dolfinx

_ = P  # (a statement: keeps isort from moving the import above below numpy)

import csv
import time
import warnings

import numpy as np
from bench_growth import DA, STEPS, STRAIGHT0, TIP_RADIUS, interp_loglog, reference_K
from growth_problems import NU, E, edge_crack, tada  # tests/growth_problems.py

import dolfinx_meshfree as dmf

NS_XFEM = (21, 41, 81)
NS_CLOUD = (21, 41)
REFINE = (2, 4)
CLOUD_RADIUS = 0.15


def growth(n: int, tip_particles: dict | None, steps: int = STEPS) -> list[dict]:
    """One straight growth run; per step the tip, K, dofs, wall/CPU time and the split."""
    V, forms, bcs, _ = edge_crack(n=n)
    sim = dmf.CrackGrowth(V, dmf.Crack(STRAIGHT0), forms, bcs, E=E, nu=NU, increment=DA,
                          tip_radius=TIP_RADIUS, tip_particles=tip_particles)
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the disc is clipped to the boundary at n = 21
        w, c = time.perf_counter(), time.process_time()
        for s in sim.run(max_steps=steps, progress=False, fields=False):
            (t,) = s.tips
            rows.append({"x_tip": t.position[0], "y_tip": t.position[1], "K_I": t.K_I,
                         "K_II": t.K_II, "dofs": s.dofs, "t_step": time.perf_counter() - w,
                         "cpu_step": time.process_time() - c,
                         **{f"t_{k}": v for k, v in s.timings.items()},
                         "max_abs_y": float(np.abs(sim.cracks[0].points[:, 1]).max())})
            w, c = time.perf_counter(), time.process_time()
    return rows


def reference() -> tuple[np.ndarray, np.ndarray]:
    """K_ref at the 10 tip positions (from bench_growth's CSV if present)."""
    xs = 0.2 + DA * np.arange(STEPS)
    path = P.RESULTS / "bench_growth_steps.csv"
    if path.exists():
        rows = [r for r in csv.DictReader(path.open()) if r["method"] == "enriched"
                and r["line"] == "n=81"]
        if len(rows) == STEPS:
            return xs, np.array([float(r["K_ref"]) for r in rows])
    return xs, reference_K(xs)


def plot(lines, steps, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(13, 5))
    for kind, mk in (("xfem", "o-"), ("cloud h/2", "s--"), ("cloud h/4", "^--")):
        sel = [r for r in lines if r["line"].startswith(kind.split()[0])
               and (kind == "xfem" or r["line"].endswith(kind.split()[1]))]
        if sel:
            ax[0].loglog([r["t_step"] for r in sel], [r["err_ref"] for r in sel], mk,
                         label=kind)
            for r in sel:
                ax[0].annotate(r["line"], (r["t_step"], r["err_ref"]), fontsize=7,
                               textcoords="offset points", xytext=(4, 3))
    ax[0].set_xlabel("wall time per step (s, median)")
    ax[0].set_ylabel("max over steps of |K_I/K_ref - 1|")
    ax[0].set_title("straight edge crack, 10 steps: with / without tip particles")
    ax[0].legend(fontsize=8)
    for lab, rows in steps.items():
        ax[1].plot([r["x_tip"] for r in rows], [100 * r["err"] for r in rows],
                   "o-" if lab.startswith("xfem") else "s--", ms=3, label=lab)
    ax[1].set_xlabel("crack length a")
    ax[1].set_ylabel("K_I / K_ref - 1 (%)")
    ax[1].set_title("K_I error at every step")
    ax[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    t_start = time.perf_counter()
    growth(11, dict(radius=0.3, spacing=0.05), steps=1)  # warm-up (JIT)
    xs, Kref = reference()
    configs = [(f"xfem n={n}", n, None) for n in NS_XFEM]
    configs += [(f"cloud n={n} h/{k}", n, dict(radius=CLOUD_RADIUS, spacing=1.0 / (k * n),
                                                  order=2))
                for n in NS_CLOUD for k in REFINE]
    lines, steps, per_step = [], {}, []
    for lab, n, tp in configs:
        rows = growth(n, tp)
        for i, r in enumerate(rows):
            r["K_ref"] = float(np.interp(r["x_tip"], xs, Kref))
            r["err"] = r["K_I"] / r["K_ref"] - 1
            r["err_tada"] = r["K_I"] / tada(r["x_tip"]) - 1
            per_step.append({"line": lab, "step": i, **r})
        steps[lab] = rows
        line = {"line": lab, "n": n, "cloud_spacing": None if tp is None else tp["spacing"],
                "dofs": int(np.median([r["dofs"] for r in rows])),
                "err_ref": float(np.max(np.abs([r["err"] for r in rows]))),
                "err_tada": float(np.max(np.abs([r["err_tada"] for r in rows]))),
                "max_abs_y": rows[-1]["max_abs_y"]}
        for k in ("t_step", "cpu_step", "t_update", "t_assembly", "t_solve", "t_sif"):
            line[k] = float(np.median([r[k] for r in rows]))
        lines.append(line)
        print(f"{lab}: err {100 * line['err_ref']:.3f} %, {line['t_step']:.2f} s/step "
              f"({line['dofs']} dofs)", flush=True)
    print()
    print(P.table(lines, list(lines[0]), {"err_ref": ".3e", "err_tada": ".3e", "t_step": ".3f",
                                          "cpu_step": ".3f", "t_update": ".3f",
                                          "t_assembly": ".3f", "t_solve": ".3f",
                                          "t_sif": ".3f", "max_abs_y": ".1e"}))
    xf = [r for r in lines if r["cloud_spacing"] is None]
    print("\nat equal time per step (X-FEM-only curve interpolated at the cloud's time):")
    for r in lines:
        if r["cloud_spacing"] is None:
            continue
        for key, timer in (("t_step", "wall"), ("cpu_step", "CPU")):
            # error of the X-FEM curve at this time: interpolate err(t) (swap the roles)
            e_x, extra = interp_loglog([c[key] for c in xf], [c["err_ref"] for c in xf], r[key])
            r[f"xfem_err_at_equal_{timer}"] = e_x
            if e_x is None:
                print(f"  {r['line']} ({timer} {r[key]:.2f} s): outside the X-FEM curve")
                continue
            verdict = ("the cloud pays" if r["err_ref"] < e_x else "the cloud does not pay")
            ex = " (extrap.)" if extra else ""
            print(f"  {r['line']} ({timer} {r[key]:.2f} s/step): error {100 * r['err_ref']:.3f} %"
                  f" vs X-FEM only {100 * e_x:.3f} % at the same time{ex}"
                  f": {verdict} (factor {e_x / r['err_ref']:.2f})")
    P.save_csv("bench_tip_particles.csv", lines)
    P.save_csv("bench_tip_particles_steps.csv", per_step)
    P.RESULTS.mkdir(exist_ok=True)
    plot(lines, steps, P.RESULTS / "bench_tip_particles.png")
    print(f"\nwrote results/bench_tip_particles.csv, bench_tip_particles_steps.csv, "
          f"bench_tip_particles.png ({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
