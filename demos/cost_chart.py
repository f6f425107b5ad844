"""Error against cost for the demos: run method ladders, find the winner per second, chart.

A *ladder* is a method run at a list of sizes, each run returning a dict with at least
``dofs``, the error (``H1`` by default, see ``report``) and ``time`` (wall seconds of mesh,
space, assembly and solve). Every method is run once at its first size before the timed runs,
so JIT compilation is never timed.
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

def time_at(rows, target, error="H1"):
    """Wall time a method needs for the error ``target``, and whether it is extrapolated.

    Errors falling run by run: log-log interpolation between the runs, or extrapolation from
    the last two below the finest error (inf if the error did not fall there). Otherwise (an
    erratic error): the time of the cheapest run that reached the target, inf if none did.
    """
    e = np.log([r[error] for r in rows])
    t = np.log([r["time"] for r in rows])
    if np.any(np.diff(e) >= 0):
        reached = [r["time"] for r in rows if r[error] <= target * (1 + 1e-12)]
        return (min(reached) if reached else float("inf")), False
    if np.log(target) >= e[-1] - 1e-12:
        return float(np.exp(np.interp(np.log(target), e[::-1], t[::-1]))), False
    slope = (t[-1] - t[-2]) / (e[-1] - e[-2])
    return float(np.exp(t[-1] + slope * (np.log(target) - e[-1]))), True


def report(results, title, png, error="H1", per="h"):
    """Print the table (rate per h from the dofs, or per dof with ``per="dof"``) and the winner
    per second at the finest error of every method; chart the error (key ``error`` of the
    rows) against dofs and wall time into ``png``."""
    if comm.rank != 0:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    print(f"{title}, {comm.size} rank(s)")
    scale = 2 if per == "h" else 1  # dofs ~ h^-2 in 2D
    print(f"{'method':<26} {'dofs':>7} {error + ' error':>10} {'rate/' + per:>7} {'time [s]':>9}")
    for name, rows in results.items():
        for i, r in enumerate(rows):
            p = rows[i - 1]
            slope = -scale * np.log(r[error] / p[error]) / np.log(r["dofs"] / p["dofs"])
            rate = f"{slope:.2f}" if i else ""
            print(f"{name:<26} {r['dofs']:>7d} {r[error]:>10.3e} {rate:>7} {r['time']:>9.2f}")
    finest = [rows[-1][error] for rows in results.values()]
    for target in sorted(finest, reverse=True):
        need = {k: time_at(rows, target, error) for k, rows in results.items()}
        best = min(need, key=lambda k: need[k][0])
        print(f"time to reach the {error} error {target:.2e} (* extrapolated): " + ", ".join(
            f"{k} {v:.2f} s{'*' if ex else ''}" for k, (v, ex) in need.items()))
        print(f"  winner per second: {best}, " + ", ".join(
            f"{need[k][0] / need[best][0]:.1f}x faster than {k}" for k in need if k != best))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for name, rows in results.items():
        for ax, key in zip(axes, ("dofs", "time")):
            ax.loglog([r[key] for r in rows], [r[error] for r in rows], "o-", label=name)
    axes[0].set(xlabel="dofs", ylabel=f"{error} error", title="error against dofs")
    axes[1].set(xlabel="wall time [s] (mesh, space, assembly, solve)", ylabel=f"{error} error",
                title="error against wall time")
    axes[0].legend()
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.savefig(png, dpi=130)
    plt.close(fig)
    print(f"wrote {png}")
