"""MUMPS orderings on the plugin's systems and on dolfinx's own: METIS against AMD, 1 and 2 ranks.

``LinearProblem`` sets MUMPS's ordering to AMD (``mat_mumps_icntl_7 = 0``) on 2D meshes unless
the options choose one (``solve_checks.MUMPS_ORDERING_2D``). This benchmark is the measurement
behind that default. Systems:

* ``rk2d``: P1 + quadratic RK Poisson on the unit square (``_problems.py``, particles on the
  lattice of spacing 1/n, support 2.5), n = 48 and 96;
* ``p2``: dolfinx P2 Poisson on the unit square (``dolfinx.fem.petsc`` assembly), n = 100;
* ``rk3d``: P1 + linear RK Poisson on the unit cube, n = 10;
* ``p1_3d``: dolfinx P1 Poisson on the unit cube, n = 30.

Each system is factorised with ``preonly`` + ``lu`` + MUMPS, ICNTL(7) = 5 (METIS, MUMPS's own
choice on all of them) and 0 (AMD), best of 2 solves (wall time, slowest rank), in one process
(1 rank) and under ``mpiexec -n 2``. Prints the times, the ratio METIS / AMD and MUMPS's
elimination flops (RINFOG(3)); writes ``results/bench_ordering.csv`` (also the factor entries,
INFOG(29)).

The flops show what the times hide: AMD depends on the numbering it starts from, METIS hardly
does. On 2 ranks the global numbering is dolfinx's per-rank FE numbering, rank after rank
(each rank's enrichment dofs after its FE dofs), and AMD does more flops than on one rank
(measured on the Poisson n = 96 and 192 systems: +34 % and +68 % when the 2-rank matrix is
factored in one process; the RK dofs' place does not matter, the FE dofs' order does: a global
reverse Cuthill-McKee order of the FE dofs gives the 1-rank flops back exactly). AMD still wins
on time at these sizes: METIS's ordering of the dense RK graph costs more than it saves.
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
from petsc4py import PETSc

import numpy as np

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx.fem import petsc as fp

CASES = (("rk2d", 48), ("rk2d", 96), ("p2", 100), ("rk3d", 10), ("p1_3d", 30))
ORDERINGS = {"metis": 5, "amd": 0}
HERE = Path(__file__).resolve()


def _fe_system(comm, kind: str, n: int):
    """A dolfinx Poisson system (P2 square or P1 cube), u = 0 on one side / the boundary."""
    if kind == "p2":
        msh, deg, fdim = mesh.create_unit_square(comm, n, n), 2, 1
    else:
        msh, deg, fdim = mesh.create_unit_cube(comm, n, n, n), 1, 2
    V = fem.functionspace(msh, ("Lagrange", deg))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = fem.form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx)
    L = fem.form(v * ufl.dx)
    facets = mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[0], 0.0))
    bc = fem.dirichletbc(0.0, fem.locate_dofs_topological(V, fdim, facets), V)
    A = fp.assemble_matrix(a, bcs=[bc])
    A.assemble()
    b = fp.assemble_vector(L)
    fp.apply_lifting(b, [a], [[bc]])
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fp.set_bc(b, [bc])
    return A, b, (msh, V, a, L)  # the mesh keeps the communicator of A alive


def _enriched_system(comm, kind: str, n: int):
    """The assembled P1 + RK system of ``_problems.py`` (2D) or of a cube (3D)."""
    if kind == "rk2d":
        p = P.build("poisson", n, 1, comm)
        W = dmf.EnrichedSpace(p.V, [dmf.RKEnrichment(dmf.sprinkle(p.msh, 1.0 / n), order=2)])
        lp = dmf.LinearProblem(p.a, p.L, W, bcs=[p.bc], petsc_options_prefix=P.prefix("ord"),
                               petsc_options=P.DIRECT, dirichlet_values=[p.u_exact])
    else:
        msh = mesh.create_unit_cube(comm, n, n, n)
        V = fem.functionspace(msh, ("Lagrange", 1))
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        msh.topology.create_connectivity(2, 3)
        dofs = fem.locate_dofs_topological(V, 2, mesh.exterior_facet_indices(msh.topology))
        W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(dmf.sprinkle(msh, 1.0 / n), order=1)])
        x = ufl.SpatialCoordinate(msh)
        lp = dmf.LinearProblem(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx,
                               ufl.sin(3 * x[0]) * v * ufl.dx, W,
                               bcs=[fem.dirichletbc(0.0, dofs, V)],
                               petsc_options_prefix=P.prefix("ord"), petsc_options=P.DIRECT)
    lp.assemble()
    return lp.A, lp.b, lp


def worker(kind: str, n: int, out: str) -> None:
    """Factorise and solve the system with each ordering; rank 0 writes the best times."""
    comm = MPI.COMM_WORLD
    build = _fe_system if kind in ("p2", "p1_3d") else _enriched_system
    A, b, keep = build(comm, kind, n)
    info = A.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)
    row = {"dofs": A.getSize()[0], "nnz_per_row": info["nz_used"] / A.getSize()[0]}
    for name, icntl in ORDERINGS.items():
        best = np.inf
        for _ in range(2):
            ksp = PETSc.KSP().create(comm)
            ksp.setOperators(A)
            pre = P.prefix(f"ord_{name}")
            ksp.setOptionsPrefix(pre)
            opts = PETSc.Options()
            for k, v in dict(P.DIRECT, mat_mumps_icntl_7=icntl).items():
                opts[pre + k] = v
            ksp.setFromOptions()
            x = b.duplicate()
            comm.barrier()
            t0 = time.perf_counter()
            ksp.solve(b, x)
            t = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
            assert ksp.getConvergedReason() > 0
            best = min(best, t)
            F = ksp.getPC().getFactorMatrix()
            row[f"flops_{name}"] = F.getMumpsRinfog(3)  # elimination flops (analysis)
            row[f"entries_{name}"] = F.getMumpsInfog(29)  # entries in the factors
            ksp.destroy()
            x.destroy()
        row[f"t_{name}"] = best
    if comm.rank == 0:
        Path(out).write_text(json.dumps(row))
    del keep


def main() -> None:
    tmp = P.RESULTS / "bench_ordering_tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    for kind, n in CASES:
        for ranks in (1, 2):
            out = tmp / f"{kind}_{n}_{ranks}.json"
            cmd = [sys.executable, str(HERE), "worker", kind, str(n), str(out)]
            if ranks > 1:
                cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks), *cmd]
            subprocess.run(cmd, check=True, timeout=1800)
            r = json.loads(out.read_text())
            r.update(case=f"{kind} n={n}", ranks=ranks, metis_over_amd=r["t_metis"] / r["t_amd"])
            rows.append(r)
            print(f"{kind:6s} n={n:<4d} {r['dofs']:7d} dofs ({r['nnz_per_row']:5.1f} nnz/row), "
                  f"{ranks} rank(s): METIS {r['t_metis']:.3f} s, AMD {r['t_amd']:.3f} s, "
                  f"METIS / AMD {r['metis_over_amd']:.2f}; flops METIS {r['flops_metis']:.2e}, "
                  f"AMD {r['flops_amd']:.2e}", flush=True)
    P.save_csv("bench_ordering.csv", rows)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "worker":
        worker(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    else:
        main()
