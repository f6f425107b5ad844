"""Error against cost for the demos: run method ladders, find the winner per second, chart.

A *ladder* is a method run at a list of sizes, each run returning a dict with at least
``dofs``, ``H1`` (error) and ``time`` (wall seconds of mesh, space, assembly and solve). Every
method is run once at its first size before the timed runs, so JIT compilation is never timed.
"""

from mpi4py import MPI

import numpy as np

comm = MPI.COMM_WORLD


def run_ladders(methods):
    """``{name: (sizes, run)}`` -> ``{name: [run(n) for n in sizes]}``, each after a JIT
    warm-up ``run(sizes[0])`` (not timed)."""
    results = {}
    for name, (sizes, run) in methods.items():
        run(sizes[0])
        results[name] = [run(n) for n in sizes]
    return results

def time_at(rows, target):
    """Wall time a method needs for the H1 error ``target``: log-log interpolation between its
    runs, or extrapolation from its last two runs below its finest error (then True)."""
    e = np.log([r["H1"] for r in rows])
    t = np.log([r["time"] for r in rows])
    if np.log(target) >= e[-1] - 1e-12:
        return float(np.exp(np.interp(np.log(target), e[::-1], t[::-1]))), False
    slope = (t[-1] - t[-2]) / (e[-1] - e[-2])
    return float(np.exp(t[-1] + slope * (np.log(target) - e[-1]))), True


def report(results, title, png):
    """Print the table (H1 rate per h from the dofs) and the winner per second at the finest
    error of every method; chart H1 error against dofs and wall time into ``png``."""
    if comm.rank != 0:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    print(f"{title}, {comm.size} rank(s)")
    print(f"{'method':<26} {'dofs':>7} {'H1 error':>10} {'rate/h':>7} {'time [s]':>9}")
    for name, rows in results.items():
        for i, r in enumerate(rows):
            p = rows[i - 1]
            slope = -2 * np.log(r["H1"] / p["H1"]) / np.log(r["dofs"] / p["dofs"]) if i else 0
            rate = f"{slope:.2f}" if i else ""
            print(f"{name:<26} {r['dofs']:>7d} {r['H1']:>10.3e} {rate:>7} {r['time']:>9.2f}")
    finest = [rows[-1]["H1"] for rows in results.values()]
    for target in sorted(finest, reverse=True):
        need = {k: time_at(rows, target) for k, rows in results.items()}
        best = min(need, key=lambda k: need[k][0])
        print(f"time to reach the H1 error {target:.2e} (* extrapolated): " + ", ".join(
            f"{k} {v:.2f} s{'*' if ex else ''}" for k, (v, ex) in need.items()))
        print(f"  winner per second: {best}, " + ", ".join(
            f"{need[k][0] / need[best][0]:.1f}x faster than {k}" for k in need if k != best))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for name, rows in results.items():
        for ax, key in zip(axes, ("dofs", "time")):
            ax.loglog([r[key] for r in rows], [r["H1"] for r in rows], "o-", label=name)
    axes[0].set(xlabel="dofs", ylabel="H1 error", title="error against dofs")
    axes[1].set(xlabel="wall time [s] (mesh, space, assembly, solve)", ylabel="H1 error",
                title="error against wall time")
    axes[0].legend()
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.savefig(png, dpi=130)
    plt.close(fig)
    print(f"wrote {png}")
