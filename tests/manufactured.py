"""Manufactured problems shared by the enriched-space tests (smooth exact solutions)."""

from mpi4py import MPI

import numpy as np

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh

DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}


def u_exact(x):
    return np.exp(0.7 * x[0]) * np.sin(2.3 * x[1] + 0.4)


def grad_exact(x):
    e = np.exp(0.7 * x[0])
    return np.array([0.7 * e * np.sin(2.3 * x[1] + 0.4), 2.3 * e * np.cos(2.3 * x[1] + 0.4)])


def dirichlet_square(n, cell=mesh.CellType.triangle, comm=MPI.COMM_WORLD, elasticity=False):
    """A manufactured problem on the unit square with u = g on the whole boundary.

    Poisson -Δu = f with u = :func:`u_exact` (P1), or with ``elasticity`` the vector P1
    problem of :func:`elasticity_forms` with u = :func:`u_el`.

    Returns:
        (msh, V, a, L, facets, bc): the exterior facets and the bc of the exact solution.
    """
    msh = mesh.create_unit_square(comm, n, n, cell)
    if elasticity:
        V, _, a, L = elasticity_forms(msh)
    else:
        V = fem.functionspace(msh, ("Lagrange", 1))
        x = ufl.SpatialCoordinate(msh)
        ue = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
        L = -ufl.div(ufl.grad(ue)) * v * ufl.dx
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    g = fem.Function(V)
    g.interpolate(u_el if elasticity else u_exact)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    return msh, V, a, L, facets, bc


def poisson(
    n,
    order=2,
    kernel="cubic_spline",
    enrich=True,
    dirichlet="nitsche",
    cell=mesh.CellType.triangle,
    degree=1,
    support=2.5,
    jitter=0.2,
    neumann=True,
    robin=0.0,
    comm=MPI.COMM_WORLD,
    opts=None,
    graded=False,
    rk_options=None,
):
    """-Δu = f on the unit square, u = g on x=0, y=0, y=1 and ∇u·n + robin u = g_N on x=1.

    The x=1 condition is a ds(1) term with MeshTags (Neumann, or Robin when ``robin`` > 0).
    ``graded``: the particle spacing grows linearly from 0.7 h at x = 0 to 1.3 h at x = 1
    (``pattern="cells"``), instead of the lattice of spacing h = 1/n. ``rk_options``: more
    keyword arguments of ``RKEnrichment`` (e.g. ``integration``).
    """
    msh = mesh.create_unit_square(comm, n, n, cell)
    V = fem.functionspace(msh, ("Lagrange", degree))
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
    f = -ufl.div(ufl.grad(ue))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    right = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 1.0))
    tags = mesh.meshtags(msh, 1, right, np.full(len(right), 1, dtype=np.int32))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = f * v * ufl.dx
    if neumann:
        n_ = ufl.FacetNormal(msh)
        L = L + (ufl.dot(ufl.grad(ue), n_) + robin * ue) * v * ds(1)
        if robin:
            a = a + robin * u * v * ds(1)
        where = lambda x: ~np.isclose(x[0], 1.0)  # noqa: E731
    else:
        where = lambda x: np.full(x.shape[1], True)  # noqa: E731
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    bf = mesh.exterior_facet_indices(msh.topology)
    mid = mesh.compute_midpoints(msh, 1, bf)
    bf = bf[where(mid.T)]
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, bf))
    if not enrich:
        from dolfinx.fem.petsc import LinearProblem

        p = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="fe_", petsc_options=opts or DIRECT)
        uh = p.solve()
        return msh, uh, None
    if graded:
        particles = dmf.sprinkle(msh, spacing=lambda x: (0.7 + 0.6 * x[0]) / n, jitter=jitter,
                                 seed=3, pattern="cells")
    else:
        particles = dmf.sprinkle(msh, spacing=1.0 / n, jitter=jitter, seed=3)
    W = dmf.EnrichedSpace(
        V, [dmf.RKEnrichment(particles, order=order, support=support, kernel=kernel,
                             **(rk_options or {}))]
    )
    problem = dmf.LinearProblem(
        a,
        L,
        W,
        bcs=[bc],
        petsc_options_prefix="enr_",
        petsc_options=opts or DIRECT,
        dirichlet_values=[u_exact],
        enrichment_dirichlet=dirichlet,
    )
    return msh, problem.solve(), problem


def boundary_kept_cloud(msh, n, jitter=0.3, seed=3):
    """The lattice of spacing 1/n on the unit square jittered by ``jitter`` spacings, except
    that particles on a side move only along it (corners stay), so Γ_D keeps its particles.

    ``sprinkle(jitter=)`` moves about half the boundary particles into the domain, which the
    nodal Dirichlet methods (transformation, singular kernel) cannot live with; this is the
    jittered cloud they need. Rank 0 submits every point (partition independent).
    """
    h = 1.0 / n
    k = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"), -1).reshape(-1, 2)
    d = jitter * h * (2.0 * np.random.default_rng(seed).random(k.shape) - 1.0)
    x = k * h + np.where((k == 0) | (k == n), 0.0, d)  # a coordinate on a side stays there
    return dmf.Particles.from_points(msh, x if msh.comm.rank == 0 else x[:0], spacing=h,
                                     volume=h * h)


def slopes(errors, ns, keys=("H1_semi", "L2")):
    """Least-squares slopes of -log(error) against log(n) (the rate over all meshes)."""
    ln = np.log(np.asarray(ns, dtype=float))
    return {k: -np.polyfit(ln, np.log([r[k] for r in errors]), 1)[0] for k in keys}


def fe_errors(uh, degree=6):
    """L2 and H1-seminorm errors of a plain dolfinx Function against u_exact."""
    msh = uh.function_space.mesh
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
    dx = ufl.dx(metadata={"quadrature_degree": degree})
    e2 = fem.assemble_scalar(fem.form((uh - ue) ** 2 * dx))
    h2 = fem.assemble_scalar(fem.form(ufl.inner(ufl.grad(uh - ue), ufl.grad(uh - ue)) * dx))
    e2, h2 = msh.comm.allreduce(e2), msh.comm.allreduce(h2)
    return {"L2": np.sqrt(e2), "H1_semi": np.sqrt(h2)}


def rates(errors, key, ns=None):
    """Convergence rates between successive meshes (sizes ``ns``; default: halving)."""
    e = np.array([r[key] for r in errors])
    if ns is None:
        return np.log2(e[:-1] / e[1:])
    ns = np.asarray(ns, dtype=float)
    return np.log(e[:-1] / e[1:]) / np.log(ns[1:] / ns[:-1])


E_EL, NU_EL = 10.0, 0.3


def u_el(x):
    """Exact displacement of the manufactured elasticity problem."""
    return np.array([np.sin(1.3 * x[0] + 0.2) * np.cos(0.9 * x[1]),
                     np.exp(0.5 * x[0]) * np.sin(1.1 * x[1] + 0.3)])


def grad_el(x):
    """Its gradient, (2, 2, n)."""
    return np.array([
        [1.3 * np.cos(1.3 * x[0] + 0.2) * np.cos(0.9 * x[1]),
         -0.9 * np.sin(1.3 * x[0] + 0.2) * np.sin(0.9 * x[1])],
        [0.5 * np.exp(0.5 * x[0]) * np.sin(1.1 * x[1] + 0.3),
         1.1 * np.exp(0.5 * x[0]) * np.cos(1.1 * x[1] + 0.3)],
    ])


def elasticity_forms(msh):
    """Vector P1 space and forms of -div sigma(u) = f with u = u_el (E = 10, nu = 0.3)."""
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    mu, lmbda = E_EL / (2 * (1 + NU_EL)), E_EL * NU_EL / ((1 + NU_EL) * (1 - 2 * NU_EL))
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.as_vector([ufl.sin(1.3 * x[0] + 0.2) * ufl.cos(0.9 * x[1]),
                        ufl.exp(0.5 * x[0]) * ufl.sin(1.1 * x[1] + 0.3)])

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    return V, ue, ufl.inner(sigma(u), eps(v)) * ufl.dx, ufl.inner(-ufl.div(sigma(ue)), v) * ufl.dx


def free_context_ids() -> int:
    """How many more communicators this process can create (MPICH has 2048 context ids)."""
    comms = []
    try:
        while len(comms) < 5000:
            comms.append(MPI.COMM_SELF.Dup())
    except MPI.Exception:
        pass
    for c in comms:
        c.Free()
    return len(comms)


def run_script(script, nproc: int, out, timeout: float = 600):
    """Run ``script OUT`` with ``nproc`` MPI ranks (the venv's mpiexec) and load OUT (.npz).

    Used by the serial-vs-parallel tests: each compares the values and counts a script saves
    (:func:`save_results`) in serial with those of a 2-rank run (:func:`assert_same_values`).
    A run still going after ``timeout`` seconds (a hang) is killed with its ranks (its own
    process group) and fails the test.
    """
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    import pytest

    exe = Path(sys.executable)
    cmd = [str(exe), str(script), str(out)]
    if nproc > 1:
        mpiexec = exe.parent / "mpiexec"
        cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "-n", str(nproc), *cmd]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    p = subprocess.Popen(cmd, cwd=Path(__file__).parent, env=env, start_new_session=True)
    try:
        rc = p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        pytest.fail(f"{Path(script).name} on {nproc} rank(s) did not finish in {timeout} s")
    if rc != 0:
        raise subprocess.CalledProcessError(rc, cmd)
    with np.load(out) as f:
        return dict(f)


def save_results(out, values, counts, comm=MPI.COMM_WORLD, norms=None):
    """Save named results to OUT (.npz) on rank 0 for :func:`assert_same_values`.

    ``values``: float arrays of the solution (point values, gradients, K, ...); ``norms``: error
    norms, which are small differences of O(1) fields; ``counts``: integers (dofs, cells, ...).
    """
    res = {f"value:{k}": np.asarray(v, dtype=float) for k, v in values.items()}
    res.update({f"norm:{k}": np.asarray(v, dtype=float) for k, v in (norms or {}).items()})
    res.update({f"count:{k}": np.asarray(c, dtype=np.int64) for k, c in counts.items()})
    if comm.rank == 0:
        np.savez(out, **res)


# The tolerances of "2 ranks give the serial results", measured over every serial-vs-2-rank
# comparison of the suite (test_mpi, test_constraints, test_integration, test_sif), each array
# relative to its own largest magnitude: solution values, gradients and K differ by at most
# 4.4e-13 (the partially enriched, jittered, quadratic-RK vector problem of mpi_enriched.py,
# whose particles at half the mesh size take 2 x 2 projected sub-triangles: the kernel sums
# over the particles in another order on 2 ranks; 2.2e-13 when the contour points were
# evaluated in a call of their own, 1.6e-13 with the Gauss rule); all other values by at most
# 2e-14; error norms by up to 2.4e-12 (H1 error of the transformation method in
# mpi_constraints.py: a norm of u_h - u amplifies the rounding of u_h by |u| / |u_h - u| ~ 100).
VALUE_RTOL = 6e-13
NORM_RTOL = 1e-11


def assert_same_values(serial, parallel, rtol=VALUE_RTOL, norm_rtol=NORM_RTOL):
    """A 2-rank run gives the serial results: counts exactly, values and norms to their rtol.

    ``serial`` and ``parallel`` are dicts of :func:`save_results`; each array is compared
    relative to its own largest magnitude (so a count or a large value never widens the
    tolerance of another quantity).
    """
    assert serial.keys() == parallel.keys()
    for k, s in serial.items():
        p = parallel[k]
        assert s.shape == p.shape, k
        if k.startswith("count:"):
            assert np.array_equal(s, p), (k, s, p)
            continue
        scale = np.abs(s).max()
        rel = np.abs(s - p).max() / scale if scale > 0 else np.abs(p).max()
        print(f"{k}: max serial/parallel difference {rel:.2e} relative")
        assert rel <= (norm_rtol if k.startswith("norm:") else rtol), (k, rel)
