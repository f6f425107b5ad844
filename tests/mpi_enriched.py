"""Solve enriched problems and save values at fixed points (run serially and under mpiexec).

Usage: python mpi_enriched.py OUT.npz
"""

import sys

from mpi4py import MPI

import numpy as np
from manufactured import DIRECT, grad_exact, poisson, save_results, u_exact

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh

comm = MPI.COMM_WORLD
pts = np.random.default_rng(7).random((60, 2))
values, counts = {}, {}

# 1. Poisson, uniform sprinkling, Nitsche on Gamma_D, Neumann on x = 1
msh, uh, prob = poisson(12, jitter=0.2)
values["poisson.eval"] = uh.eval(pts)
values["poisson.eval_gradient"] = uh.eval_gradient(pts)
e = dmf.error_norms(uh, u_exact, grad_exact)
norms = {"poisson.L2": e["L2"], "poisson.H1_semi": e["H1_semi"]}
counts["poisson.null_space"] = prob.W.null_space.dimension

# 2. partial sprinkling (blended ramp), vector P1 elasticity-like system, iterative solver
msh = mesh.create_unit_square(comm, 10, 10)
V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
x = ufl.SpatialCoordinate(msh)


def eps(w):
    return ufl.sym(ufl.grad(w))


a = (2.0 * ufl.inner(eps(u), eps(v)) + ufl.div(u) * ufl.div(v)) * ufl.dx
L = ufl.inner(ufl.as_vector([ufl.sin(3 * x[1]), x[0] * x[1]]), v) * ufl.dx
msh.topology.create_connectivity(1, 2)
bc = fem.dirichletbc(
    np.zeros(2), fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology)), V
)
parts = dmf.sprinkle(
    msh, 0.05, where=lambda x: np.hypot(x[0] - 0.4, x[1] - 0.6) < 0.3, jitter=0.3, seed=2
)
W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2, support=2.5)])
uh2 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="m2_", petsc_options=DIRECT).solve()
values["partial.eval"] = uh2.eval(pts)
counts["partial.enrichment_dofs"] = W.num_enrichment_dofs
counts["partial.null_space"] = W.null_space.dimension
vout = uh2.to_dolfinx()
values["partial.to_dolfinx_L2"] = np.sqrt(
    comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(vout, vout) * ufl.dx))))

# 3. X-FEM: inclined centre crack, Heaviside + geometric tip zones, K at both tips
import warnings  # noqa: E402

from dolfinx_meshfree.fracture import williams  # noqa: E402

c = np.array([0.5, 0.5])
(t0, _), (t1, _) = williams.centre_crack_tips(0.25, np.radians(30.0), c)
msh = mesh.create_unit_square(comm, 24, 24)
V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
a = (0.7 * ufl.inner(eps(u), eps(v)) + 0.6 * ufl.div(u) * ufl.div(v)) * ufl.dx
L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx
crack = dmf.Crack([t0, t1])


def u_cc(x):
    return williams.centre_crack_displacement(x[:2].T, 0.25, np.radians(30.0), 1.0, 1.0, 0.3,
                                              "strain", centre=c).T


g = fem.Function(V)
g.interpolate(u_cc)
msh.topology.create_connectivity(1, 2)
bdofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
bc = fem.dirichletbc(g, bdofs)
W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.15)])
uh3 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="m3_", petsc_options=DIRECT,
                        dirichlet_values=[u_cc]).solve()
values["crack.eval"] = uh3.eval(pts)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    Ks = dmf.stress_intensity_factors(uh3, crack, 1.0, 0.3, "strain")
counts["crack.sif_warnings"] = len(caught)
values["crack.K_I"] = [k["K_I"] for k in Ks]
values["crack.K_II"] = [k["K_II"] for k in Ks]

# 4. meshfree region: RK everywhere, FE boundary layer (eqs. 76-77) and pure RK, Nitsche
for layers in (1, 0):
    msh = mesh.create_unit_square(comm, 10, 10)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    ue = ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = -ufl.div(ufl.grad(ue)) * v * ufl.dx
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    g = fem.Function(V)
    g.interpolate(u_exact)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 0.1, jitter=0.2, seed=4), V,
                          fe_layer=dmf.boundary_layer(msh, facets, layers), order=2)
    uh4 = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="m4_", petsc_options=DIRECT,
                            dirichlet_values=[u_exact]).solve()
    values[f"meshfree_layers{layers}.eval"] = uh4.eval(pts)

save_results(sys.argv[1], values, counts, norms=norms)
