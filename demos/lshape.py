r"""The L-shaped domain of the corner demos: exact solution, meshes, the FE baselines, the chart.

On :math:`\Omega = (-1, 1)^2 \setminus [0, 1] \times [-1, 0]` the harmonic function
:math:`u = r^{2/3} \sin(\tfrac23 \theta)`, :math:`\theta \in [0, 3\pi/2]`, solves
:math:`-\Delta u = 0` with its own Dirichlet data; its gradient grows like :math:`r^{-1/3}` at
the re-entrant corner, so uniform P1 and P2 converge like :math:`h^{2/3}` in H1.
``demo_reentrant_corner.py`` (graded RK particles) and ``demo_pu_corner.py`` (one PU function)
share this module: the problem, uniform and corner-refined meshes (``dolfinx.mesh.refine``) and
the plain dolfinx solves they are measured against (charted by ``cost_chart.py``).
"""

import time

from mpi4py import MPI

import numpy as np

import ufl
from dolfinx import fem, mesh
from dolfinx.fem.petsc import LinearProblem

comm = MPI.COMM_WORLD
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
ALPHA = 2.0 / 3.0


# --- the exact solution, in numpy and in UFL -------------------------------------------------
def polar(x):
    """r and theta in [0, 3 pi/2] (the branch cut at theta = -pi/4 lies outside the domain)."""
    th = np.arctan2(x[1], x[0])
    return np.hypot(x[0], x[1]), np.where(th < -np.pi / 4, th + 2 * np.pi, th)


def u_exact(x):
    r, th = polar(x)
    return r**ALPHA * np.sin(ALPHA * th)


def grad_exact(x):
    r, th = polar(x)
    r = np.maximum(r, 1e-300)
    return ALPHA * r ** (ALPHA - 1) * np.array([np.sin((ALPHA - 1) * th),
                                                np.cos((ALPHA - 1) * th)])


def u_ufl(msh):
    x = ufl.SpatialCoordinate(msh)
    th = ufl.atan2(x[1], x[0])
    th = ufl.conditional(ufl.lt(th, -np.pi / 4), th + 2 * np.pi, th)
    return (x[0] ** 2 + x[1] ** 2) ** (ALPHA / 2) * ufl.sin(ALPHA * th)


# --- meshes: uniform, and refined toward the corner -------------------------------------------
def l_shape(n):
    """Uniform mesh (h = 1/n) of (-1, 1)^2 without the quadrant x > 0, y < 0."""
    square = mesh.create_rectangle(comm, [[-1.0, -1.0], [1.0, 1.0]], [2 * n, 2 * n])
    cells = np.arange(square.topology.index_map(2).size_local, dtype=np.int32)
    mid = mesh.compute_midpoints(square, 2, cells)  # by midpoint: no cell of x > 0, y < 0
    return mesh.create_submesh(square, 2, cells[(mid[:, 0] < 0.0) | (mid[:, 1] > 0.0)])[0]


def refined_l_shape(n, levels):
    """l_shape(n), then ``levels`` refinements of the cells within 0.5^l of the corner."""
    msh = l_shape(n)
    for level in range(1, levels + 1):
        cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
        mid = mesh.compute_midpoints(msh, 2, cells)
        near = cells[np.hypot(mid[:, 0], mid[:, 1]) < 0.5**level]
        msh.topology.create_entities(1)
        edges = mesh.compute_incident_entities(msh.topology, near, 2, 1)
        msh = mesh.refine(msh, edges)[0]
    return msh


# --- the user's problem: Laplace with exact Dirichlet data -----------------------------------
def laplace(msh, degree=1):
    """``(V, a, L, bc)`` of -Δu = 0 with u = u_exact on the whole boundary."""
    V = fem.functionspace(msh, ("Lagrange", degree))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    return V, a, L, fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))


def solve_fe(make_mesh, degree, label):
    """Plain dolfinx: mesh, space, LinearProblem (MUMPS); the wall time and the H1 error."""
    t0 = time.perf_counter()
    msh = make_mesh()
    V, a, L, bc = laplace(msh, degree)
    uh = LinearProblem(a, L, bcs=[bc], petsc_options_prefix="fe_", petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    e = ufl.grad(uh - u_ufl(msh))
    h1 = fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx(degree=8)))
    return dict(label=label, dofs=V.dofmap.index_map.size_global,
                H1=np.sqrt(comm.allreduce(h1)), time=elapsed, uh=uh)


def fe_baselines(sizes):
    """What a dolfinx user does instead: uniform P1 (one size finer) and P2, and P1 refined
    log2(n) - 1 times toward the corner (cells down to h / (n / 2) there)."""
    return {
        "P1 uniform": ([2 * s for s in sizes],
                       lambda n: solve_fe(lambda: l_shape(n), 1, "P1 uniform")),
        "P2 uniform": (sizes, lambda n: solve_fe(lambda: l_shape(n), 2, "P2 uniform")),
        "P1 refined to the corner": (sizes, lambda n: solve_fe(
            lambda: refined_l_shape(n, int(np.log2(n)) - 1), 1, "P1 refined to the corner")),
    }
