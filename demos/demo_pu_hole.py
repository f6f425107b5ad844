r"""A hole described only by a level set (``dmf.Void``) against meshing it with gmsh: Kirsch.

An infinite plate in plane strain with a hole of radius :math:`a = 1`, under
:math:`\sigma_{xx} \to 1` at infinity, has Kirsch's solution with :math:`\sigma_{xx}(0, a) = 3`
at the top of the hole. We solve on the quarter :math:`[0, 3]^2` (symmetry :math:`u_x = 0` on
x = 0, :math:`u_y = 0` on y = 0, Kirsch's exact displacement on x = 3 and y = 3, a traction-free
hole), so the finite model has exactly the Kirsch field as its solution.

Two ways a dolfinx user gets there, each a ladder of meshes in one run:

* **body-fitted**: mesh the quarter plate minus the disc with gmsh (``meshes/plate_hole.py``,
  uniform size h), P1 or P2, plain ``dolfinx.fem.petsc.LinearProblem``; the time includes gmsh;
* **level set**: a structured n x n mesh of the square that ignores the hole, the same P1/P2
  space and forms, and ``dmf.Void(level_set=r - a)``: cells inside the hole dropped, cut cells
  integrated on their material side, nodes of void cells fixed. No mesh generator.

The metric is the relative error of :math:`\sigma_{xx}` at the top of the hole (evaluated just
inside the material), charted against dofs and against wall time. Output:
``results/pu_hole.png``, ``results/pu_hole.bp`` (VTX, the finest level-set P2 solution) and
the table. Set ``DMF_DEMO_QUICK=1`` for a small run.
"""

import os
import sys
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
from cost_chart import comm, report, run_ladders

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, geometry, io, mesh
from dolfinx.fem.petsc import LinearProblem

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "meshes"))
from plate_hole import BOTTOM, LEFT, RIGHT, TOP, plate_with_hole

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", ROOT / "results"))
OUT.mkdir(parents=True, exist_ok=True)
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
DIRECT = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
HALF = 3.0  # the quarter plate [0, HALF]^2, hole radius 1
MU, NU = 1.0 / (2 * 1.3), 0.3  # E = 1
LAM, KAPPA = NU / (1.3 * 0.4), 3 - 4 * NU  # plane strain
TOP_OF_HOLE = np.array([[1e-6, 1.0 + 1e-6, 0.0]])  # just inside the material


def kirsch(x):
    r"""Kirsch's displacement, plane strain, hole radius 1, :math:`\sigma_{xx} \to 1`."""
    r = np.maximum(np.hypot(x[0], x[1]), 1e-12)
    t = np.arctan2(x[1], x[0])
    c2, s2 = np.cos(2 * t), np.sin(2 * t)
    ur = (r * ((KAPPA - 1) / 2 + c2) + (1 + (1 + KAPPA) * c2) / r - c2 / r**3) / (4 * MU)
    ut = ((1 - KAPPA) / r - r - 1 / r**3) * s2 / (4 * MU)
    return np.array([ur * np.cos(t) - ut * np.sin(t), ur * np.sin(t) + ut * np.cos(t)])


def sigma_xx(grad_u):
    """sigma_xx from a displacement gradient (2, 2)."""
    return 2 * MU * grad_u[0, 0] + LAM * (grad_u[0, 0] + grad_u[1, 1])


def problem(msh, degree, sides):
    """The user's dolfinx problem: space, forms, bcs (``sides(dim)`` -> the outer facets
    ``{LEFT: ..., BOTTOM: ..., RIGHT + TOP: ...}``)."""
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(2 * MU * eps(u) + LAM * ufl.tr(eps(u)) * ufl.Identity(2), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, (0.0, 0.0)), v) * ufl.dx
    msh.topology.create_connectivity(1, 2)
    left, bottom, outer = sides
    g = fem.Function(V)
    g.interpolate(kirsch)
    bcs = [fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, outer))]
    for i, facets in ((0, left), (1, bottom)):
        bcs.append(fem.dirichletbc(np.float64(0.0), fem.locate_dofs_topological(V.sub(i), 1,
                                                                                facets), V.sub(i)))
    return V, a, L, bcs


def body_fitted(n, degree):
    """gmsh mesh of the quarter plate minus the disc, h = HALF / n; plain dolfinx."""
    t0 = time.perf_counter()
    msh, _, ft = plate_with_hole(comm, HALF / n, radius=1.0, length=HALF)
    V, a, L, bcs = problem(msh, degree, (ft.find(LEFT), ft.find(BOTTOM),
                                         np.concatenate([ft.find(RIGHT), ft.find(TOP)])))
    uh = LinearProblem(a, L, bcs=bcs, petsc_options_prefix="bf_", petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    tree = geometry.bb_tree(msh, 2)
    hits = geometry.compute_colliding_cells(
        msh, geometry.compute_collisions_points(tree, TOP_OF_HOLE), TOP_OF_HOLE).links(0)
    # the gradient at the point itself, in one cell whatever the partition (the P1 gradient
    # jumps between cells: of the cells found, the one first in the mesh input), on the rank
    # that holds it; an Expression is compiled collectively: every rank makes it (at the
    # point's reference coordinates)
    first = msh.topology.original_cell_index[hits] if len(hits) else np.zeros(0, np.int64)
    first_all = comm.allreduce(int(first.min(initial=np.iinfo(np.int64).max)), op=MPI.MIN)
    cell = np.asarray(hits, dtype=np.int32)[first == first_all][:1]
    X = np.full((1, 2), -np.inf)
    if len(cell):
        X = msh.geometry.cmaps[0].pull_back(TOP_OF_HOLE[:, :2],
                                        msh.geometry.x[msh.geometry.dofmaps[0][cell[0]], :2])
    comm.Allreduce(MPI.IN_PLACE, X, op=MPI.MAX)
    grad_u = fem.Expression(ufl.grad(uh), X)
    grad = grad_u.eval(msh, cell).reshape(-1) if len(cell) else np.full(4, -np.inf)
    comm.Allreduce(MPI.IN_PLACE, grad, op=MPI.MAX)
    err = abs(sigma_xx(grad.reshape(2, 2)) - 3.0) / 3.0
    return dict(dofs=2 * V.dofmap.index_map.size_global, sxx=err, time=elapsed)


def level_set(n, degree, keep=False):
    """Structured n x n mesh of the square, the hole only through phi = r - 1 (dmf.Void)."""
    t0 = time.perf_counter()
    msh = mesh.create_rectangle(comm, [[0.0, 0.0], [HALF, HALF]], [n, n])

    def on(f):
        return mesh.locate_entities_boundary(msh, 1, f)

    sides = (on(lambda x: np.isclose(x[0], 0.0)), on(lambda x: np.isclose(x[1], 0.0)),
             on(lambda x: np.isclose(x[0], HALF) | np.isclose(x[1], HALF)))
    V, a, L, bcs = problem(msh, degree, sides)
    hole = dmf.Void(level_set=lambda x: np.hypot(x[0], x[1]) - 1.0)
    W = dmf.EnrichedSpace(V, [hole])
    uh = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="ls_",
                           petsc_options=DIRECT).solve()
    elapsed = time.perf_counter() - t0
    grad = np.asarray(uh.eval_gradient(TOP_OF_HOLE)).reshape(2, 2)
    row = dict(dofs=2 * V.dofmap.index_map.size_global, sigma=sigma_xx(grad),
               sxx=abs(sigma_xx(grad) - 3.0) / 3.0, time=elapsed)
    if keep:
        row["uh"] = uh
    return row


sizes = [12, 24] if QUICK else [12, 24, 48, 96]
odd = [s + 1 for s in sizes]  # odd n: no mesh line through the evaluation point's cell edge
results = run_ladders({
    "P1 + Void (structured)": (odd, lambda n: level_set(n, 1)),
    "P2 + Void (structured)": (odd, lambda n: level_set(n, 2)),
    "P1 body-fitted (gmsh)": (sizes, lambda n: body_fitted(n, 1)),
    "P2 body-fitted (gmsh)": (sizes, lambda n: body_fitted(n, 2)),
})
report(results, "Kirsch, sigma_xx at the hole top (relative error)", OUT / "pu_hole.png",
       error="sxx")
finest = level_set(odd[-1], 2, keep=True)
u_out = finest["uh"].to_dolfinx()
u_out.name = "u"
with io.VTXWriter(comm, str(OUT / "pu_hole.bp"), [u_out], engine="BP4") as vtx:
    vtx.write(0.0)
if comm.rank == 0:
    print(f"P2 + Void, n = {odd[-1]}: sigma_xx(0, a) = {finest['sigma']:.4f} (Kirsch: 3); "
          f"wrote {OUT}/pu_hole.png, pu_hole.bp")
