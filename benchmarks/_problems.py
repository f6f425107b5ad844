"""Shared problem builders and timing helpers of the benchmarks (not a benchmark itself).

``make bench`` runs ``benchmarks/bench_*.py`` only; this module is imported by them (the script
directory is on ``sys.path`` when a script runs).

Problems (unit square, triangles):

* ``poisson``: the manufactured problem of ``tests/manufactured.py`` (-Δu = f,
  u = exp(0.7x) sin(2.3y + 0.4), Dirichlet on x=0, y=0, y=1, Neumann on x=1);
* ``elasticity``: linear elasticity (E = 10, ν = 0.3), manufactured smooth displacement,
  clamped to the exact values on the whole boundary (as in ``tests/test_convergence.py``).

Timer: CPU time of the process (``time.process_time``). Everything timed is single-threaded
(BLAS threads are set to 1 here, PETSc/MUMPS run on one MPI rank without OpenMP), so on an idle
core it equals wall time; on a shared machine (other jobs on the 2 cores) it is much less
distorted than ``perf_counter`` (measured here: wall times up to 1.5-2x the CPU times under a
load average of 4).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dolfinx_meshfree as dmf  # first: sets up PETSc/MPI for the dolfinx wheel

_ = dmf  # (a statement: keeps isort from moving the import above below petsc4py)

import pathlib
import resource
import sys
import time
from dataclasses import dataclass

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import basix
import ufl
from dolfinx import fem, mesh
from dolfinx.fem import petsc as fem_petsc

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
sys.path.insert(0, str(ROOT / "tests"))
import manufactured  # tests/manufactured.py

# MUMPS with the AMD ordering for the plugin and for dolfinx alike (the plugin's default on
# 2D meshes, solve_checks.MUMPS_ORDERING_2D; benchmarks/bench_ordering.py)
DIRECT = dict(manufactured.DIRECT, mat_mumps_icntl_7=0)
_counter = [0]


def prefix(tag: str) -> str:
    """A fresh PETSc options prefix (options are global)."""
    _counter[0] += 1
    return f"bench_{tag}{_counter[0]}_"


def clock() -> float:
    """The benchmarks' timer: CPU time of this process (see the module docstring)."""
    return time.process_time()


def best_of(fn, repeat: int) -> float:
    """Best time (:func:`clock`) of ``repeat`` calls."""
    best = np.inf
    for _ in range(repeat):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux clear_refs "5")."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def rss_mib() -> float:
    """Current resident set size (MiB), from /proc/self/statm."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_rss_mib() -> float:
    """Peak resident set size of this process (MiB): VmHWM, else ``getrusage``.

    VmHWM (/proc/self/status) is the mark :func:`reset_peak_rss` resets; ``ru_maxrss`` also
    keeps the peak recorded when a thread exits, so it may stay at the import peak.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- exact solutions ---------------------------------------------------------------------------
E_MOD, NU = 10.0, 0.3
MU, LMBDA = E_MOD / (2 * (1 + NU)), E_MOD * NU / ((1 + NU) * (1 - 2 * NU))


def el_exact(x):
    return np.array([np.sin(1.3 * x[0] + 0.2) * np.cos(0.9 * x[1]),
                     np.exp(0.5 * x[0]) * np.sin(1.1 * x[1] + 0.3)])


def el_grad(x):
    return np.array([
        [1.3 * np.cos(1.3 * x[0] + 0.2) * np.cos(0.9 * x[1]),
         -0.9 * np.sin(1.3 * x[0] + 0.2) * np.sin(0.9 * x[1])],
        [0.5 * np.exp(0.5 * x[0]) * np.sin(1.1 * x[1] + 0.3),
         1.1 * np.exp(0.5 * x[0]) * np.cos(1.1 * x[1] + 0.3)],
    ])


@dataclass
class FEProblem:
    """UFL forms, bc and exact data of one problem on one dolfinx space."""

    msh: mesh.Mesh
    V: fem.FunctionSpace
    a: ufl.Form
    L: ufl.Form
    bc: fem.DirichletBC
    u_exact: object
    grad_exact: object


def unit_square(n: int, comm=MPI.COMM_WORLD) -> mesh.Mesh:
    return mesh.create_unit_square(comm, n, n, mesh.CellType.triangle)


def build(kind: str, n: int, degree: int, comm=MPI.COMM_WORLD, msh=None) -> FEProblem:
    """Mesh (unless given), Lagrange space of ``degree``, forms and Dirichlet bc of ``kind``."""
    msh = unit_square(n, comm) if msh is None else msh
    x = ufl.SpatialCoordinate(msh)
    msh.topology.create_connectivity(1, 2)
    bf = mesh.exterior_facet_indices(msh.topology)
    if kind == "poisson":
        V = fem.functionspace(msh, ("Lagrange", degree))
        ue = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        right = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 1.0))
        tags = mesh.meshtags(msh, 1, right, np.full(len(right), 1, dtype=np.int32))
        ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
        a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
        L = -ufl.div(ufl.grad(ue)) * v * ufl.dx
        L = L + ufl.dot(ufl.grad(ue), ufl.FacetNormal(msh)) * v * ds(1)
        mid = mesh.compute_midpoints(msh, 1, bf)
        bf = bf[~np.isclose(mid[:, 0], 1.0)]
        uex, gex = manufactured.u_exact, manufactured.grad_exact
    elif kind == "elasticity":
        V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
        ue = ufl.as_vector([ufl.sin(1.3 * x[0] + 0.2) * ufl.cos(0.9 * x[1]),
                            ufl.exp(0.5 * x[0]) * ufl.sin(1.1 * x[1] + 0.3)])

        def eps(w):
            return ufl.sym(ufl.grad(w))

        def sigma(w):
            return 2 * MU * eps(w) + LMBDA * ufl.tr(eps(w)) * ufl.Identity(2)

        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = ufl.inner(sigma(u), eps(v)) * ufl.dx
        L = ufl.inner(-ufl.div(sigma(ue)), v) * ufl.dx
        uex, gex = el_exact, el_grad
    else:
        raise ValueError(kind)
    g = fem.Function(V)
    g.interpolate(uex)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, bf))
    return FEProblem(msh, V, a, L, bc, uex, gex)


def quadrature_points(a: ufl.Form, cell=basix.CellType.triangle) -> tuple[int, int]:
    """(degree, nq) of the cell rule dolfinx/FFCx uses for the bilinear form ``a``."""
    from ufl.algorithms import expand_derivatives
    from ufl.algorithms.estimate_degrees import estimate_total_polynomial_degree

    integrand = expand_derivatives(a).integrals()[0].integrand()
    deg = int(estimate_total_polynomial_degree(integrand))
    return deg, len(basix.make_quadrature(cell, deg)[1])


# -- enriched problem, timed by phase --------------------------------------------------------
def enriched(p: FEProblem, n: int, order: int, jitter: float = 0.0, seed: int = 3,
             support: float = 2.5, quadrature=None, opts=None, tag: str = "enr"):
    """Set up the P + RK problem with phase timings; returns (problem, times dict)."""
    t = {}
    t0 = clock()
    particles = dmf.sprinkle(p.msh, spacing=1.0 / n, jitter=jitter, seed=seed)
    t1 = clock()
    W = dmf.EnrichedSpace(p.V, [dmf.RKEnrichment(particles, order=order, support=support)],
                          quadrature=quadrature)
    t2 = clock()
    lp = dmf.LinearProblem(p.a, p.L, W, bcs=[p.bc], petsc_options_prefix=prefix(tag),
                           petsc_options=opts or DIRECT, dirichlet_values=[p.u_exact])
    t3 = clock()
    t.update(sprinkle=t1 - t0, space=t2 - t1, problem=t3 - t2, setup=t3 - t0)
    return lp, t


def enriched_solve(lp) -> dict:
    """Assemble and solve an enriched LinearProblem, timed (mirrors ``LinearProblem.solve``)."""
    t0 = clock()
    lp.assemble()
    t1 = clock()
    lp.x.set(0.0)
    lp.solver.solve(lp.b, lp.x)
    assert lp.solver.getConvergedReason() > 0
    lp.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    lp.u.set_from_system(lp.x)
    t2 = clock()
    return {"assembly": t1 - t0, "solve": t2 - t1}


class FESystem:
    """A plain dolfinx system (forms compiled, matrix/vector/KSP created), phase-timed."""

    def __init__(self, p: FEProblem, opts=None):
        t0 = clock()
        self.p = p
        self.a = fem.form(p.a)
        self.L = fem.form(p.L)
        self.A = fem_petsc.create_matrix(self.a)
        self.b = fem_petsc.create_vector(p.V)
        self.x = fem_petsc.create_vector(p.V)
        self.ksp = PETSc.KSP().create(p.msh.comm)
        self.ksp.setOperators(self.A)
        pre = prefix("fe")
        self.ksp.setOptionsPrefix(pre)
        o = PETSc.Options()
        self._options = [pre + k for k in (opts or DIRECT)]
        o.prefixPush(pre)
        for k, v in (opts or DIRECT).items():
            o[k] = v
        o.prefixPop()
        self.ksp.setFromOptions()
        self.uh = fem.Function(p.V)
        self.t_setup = clock() - t0

    def assemble_matrix(self):
        self.A.zeroEntries()
        fem_petsc.assemble_matrix(self.A, self.a, bcs=[self.p.bc])
        self.A.assemble()

    def assemble_vector(self):
        with self.b.localForm() as bl:
            bl.set(0.0)
        fem_petsc.assemble_vector(self.b, self.L)
        fem_petsc.apply_lifting(self.b, [self.a], bcs=[[self.p.bc]])
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fem_petsc.set_bc(self.b, [self.p.bc])

    def solve(self):
        self.ksp.solve(self.b, self.x)
        assert self.ksp.getConvergedReason() > 0
        self.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with self.x.localForm() as xl:
            self.uh.x.array[:] = xl.array_r[: len(self.uh.x.array)]

    def run(self) -> dict:
        t0 = clock()
        self.assemble_matrix()
        self.assemble_vector()
        t1 = clock()
        self.solve()
        t2 = clock()
        return {"setup": self.t_setup, "assembly": t1 - t0, "solve": t2 - t1}

    def destroy(self):
        for o in (self.ksp, self.A, self.b, self.x):
            o.destroy()
        opts = PETSc.Options()  # (as dolfinx's LinearProblem: an unused option warns at exit)
        for k in self._options:
            opts.delValue(k)


def destroy_enriched(lp) -> None:
    for o in (lp.solver, lp.A, lp.b, lp.x):
        o.destroy()


def ndofs_fe(V) -> int:
    return V.dofmap.index_map.size_global * V.dofmap.index_map_bs


def p2_size_for(dofs: int, bs: int) -> int:
    """Mesh size m whose P2 space on the unit square has the closest number of dofs."""
    ms = np.arange(2, 400)
    return int(ms[np.argmin(np.abs(bs * (2 * ms + 1) ** 2 - dofs))])


def save_csv(name: str, rows: list[dict]) -> pathlib.Path:
    import csv

    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / name
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=keys)
        wr.writeheader()
        wr.writerows(rows)
    return path


def table(rows: list[dict], cols: list[str], fmt: dict | None = None) -> str:
    """A plain text table of ``rows`` restricted to ``cols``."""
    fmt = fmt or {}

    def f(c, v):
        if c in fmt and isinstance(v, (int, float)):
            return format(v, fmt[c])
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cells = [[f(c, r.get(c, "")) for c in cols] for r in rows]
    w = [max(len(c), *(len(x[i]) for x in cells)) for i, c in enumerate(cols)]
    out = ["  ".join(c.rjust(w[i]) for i, c in enumerate(cols))]
    out.append("  ".join("-" * wi for wi in w))
    out += ["  ".join(x[i].rjust(w[i]) for i in range(len(cols))) for x in cells]
    return "\n".join(out)
