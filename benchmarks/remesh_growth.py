"""Crack growth the way a dolfinx user does it today: a conforming gmsh mesh rebuilt every step.

The baseline of ``bench_growth.py`` (not a benchmark itself: ``make bench`` runs
``bench_*.py`` only). Problem: the edge-crack plate of ``tests/growth_problems.py``, plate
[0, 1] x [-1, 1], traction 1 on top and bottom, the corner (1, -1) pinned and u_x = 0 at
(1, 1), E = 1, nu = 0.3, plane strain.

Every step:

1. *mesh* (gmsh, OCC kernel): the rectangle is fragmented with the part of the crack polyline
   inside it (the crack curves are embedded, the mouth splits the left edge), a Distance +
   Threshold size field puts ``h_tip`` within ``tip_radius`` of the tip (growing to ``h`` over
   ``grading``), then the gmsh "Crack" plugin duplicates the nodes on the crack curves so the
   faces separate: the tip node stays single, the mouth node is duplicated too (it is on the
   plugin's ``OpenBoundaryPhysicalGroup``), so the mouth opens;
2. *convert*: ``dolfinx.io.gmsh.model_to_mesh``;
3. *solve*: plain dolfinx vector P1 or P2, ``dolfinx.fem.petsc.LinearProblem`` (form
   compilation from the FFCx cache, assembly, MUMPS);
4. *sif*: the interaction integral of the library (``dmf.fracture.interaction_integral`` with
   ``dmf.fracture.fe_gradient(uh)``, the routine behind ``dmf.stress_intensity_factors`` and
   ``dmf.CrackGrowth``) at the tip with the same default disc radius (:func:`default_radius`:
   90 % of the distance to the boundary and to the other polyline vertices, at least 4 h_tip).
   ``dmf.stress_intensity_factors(uh, crack, ...)`` itself cannot be used on a slit mesh:
   ``Crack.tips(msh)`` drops an end that lies on a boundary facet (meant for the mouth of an
   edge crack), and on a slit mesh the tip is the end vertex of the two face facets, so it
   finds no tip and returns ``[]``;

then the kink angle of ``dolfinx_meshfree.growth.criteria.kink_angle`` and the new tip
``tip + da * kinked_direction(direction, theta)`` (as ``CrackGrowth`` does; the tip never
leaves the plate in the cases run here, so no exit test).

``python benchmarks/remesh_growth.py [h_tip]``: the straight edge crack, P1 and P2, 10 steps
of 0.025 from a = 0.2, a table against Tada's K_I.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dolfinx_meshfree as dmf  # first: sets up PETSc/MPI for the dolfinx wheel

_ = dmf  # (a statement: keeps isort from moving the import above below petsc4py)

import sys
import time
import warnings

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import ufl
from dolfinx import default_scalar_type, fem, mesh
from dolfinx.fem import petsc as fem_petsc
from dolfinx_meshfree.growth.advance import kinked_direction
from dolfinx_meshfree.growth.criteria import kink_angle

E, NU, PLANE = 1.0, 0.3, "strain"
WIDTH = 1.0
# MUMPS with the AMD ordering on both sides (the plugin's default on 2D meshes)
# MUMPS Cholesky of the SPD elasticity matrix (flagged MAT_SPD in solve_direct), the
# factorisation dmf.CrackGrowth uses by default: the same solver on both sides
DIRECT = {"ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps",
          "mat_mumps_icntl_7": 0}
_prefix = [0]


def tada(a: float, width: float = WIDTH) -> float:
    """Tada's K_I of an edge crack of length a, remote tension 1 (as tests/growth_problems)."""
    r = a / width
    return (1.12 - 0.231 * r + 10.55 * r**2 - 21.72 * r**3 + 30.39 * r**4) * np.sqrt(np.pi * a)


def clip_to_plate(points: np.ndarray) -> np.ndarray:
    """The part of an edge-crack polyline inside the plate: from its crossing of x = 0 on.

    The crack starts outside (x < 0) as in ``tests/growth_problems.edge_crack``; the returned
    polyline starts at the mouth (x = 0) and ends at the tip.
    """
    P = np.asarray(points, dtype=np.float64)
    for j in range(len(P) - 1):
        a, b = P[j], P[j + 1]
        if a[0] < 0.0 <= b[0]:
            s = -a[0] / (b[0] - a[0])
            mouth = a + s * (b - a)
            rest = P[j + 1:]
            if np.linalg.norm(rest[0] - mouth) < 1e-12:
                rest = rest[1:]
            return np.vstack([mouth[None, :], rest])
    if P[0][0] >= 0.0:
        return P
    raise ValueError("the crack polyline does not reach into the plate")


def mesh_slits(mouths: list[int], tips: list[int], h: float, h_tip: float,
               tip_radius: float, grading: float) -> None:
    """Mesh the current gmsh model with its crack curves (physical group 2) opened as slits.

    ``mouths`` (gmsh points, physical group 3) open too; the size is ``h_tip`` within
    ``tip_radius`` of the ``tips``, growing to ``h`` over ``grading``; then the "Crack"
    plugin duplicates the nodes of the crack curves.
    """
    import gmsh

    gmsh.model.addPhysicalGroup(0, mouths, 3)
    f_dist = gmsh.model.mesh.field.add("Distance")
    gmsh.model.mesh.field.setNumbers(f_dist, "PointsList", tips)
    f_thr = gmsh.model.mesh.field.add("Threshold")
    gmsh.model.mesh.field.setNumber(f_thr, "InField", f_dist)
    gmsh.model.mesh.field.setNumber(f_thr, "SizeMin", h_tip)
    gmsh.model.mesh.field.setNumber(f_thr, "SizeMax", h)
    gmsh.model.mesh.field.setNumber(f_thr, "DistMin", tip_radius)
    gmsh.model.mesh.field.setNumber(f_thr, "DistMax", tip_radius + grading)
    gmsh.model.mesh.field.setAsBackgroundMesh(f_thr)
    for opt in ("Mesh.MeshSizeFromPoints", "Mesh.MeshSizeFromCurvature",
                "Mesh.MeshSizeExtendFromBoundary"):
        gmsh.option.setNumber(opt, 0)
    gmsh.model.mesh.generate(2)
    gmsh.plugin.setNumber("Crack", "Dimension", 1)
    gmsh.plugin.setNumber("Crack", "PhysicalGroup", 2)
    gmsh.plugin.setNumber("Crack", "OpenBoundaryPhysicalGroup", 3)
    gmsh.plugin.run("Crack")
    gmsh.model.mesh.renumberNodes()
    gmsh.model.mesh.renumberElements()


def build_mesh(points, h: float, h_tip: float, tip_radius: float = 0.05,
               grading: float = 0.3, comm=MPI.COMM_WORLD):
    """gmsh: the plate with the crack polyline as a slit (duplicated nodes), refined at the tip.

    Returns ``(msh, t_mesh, t_convert)``: the dolfinx mesh and the wall times of the gmsh part
    and of ``model_to_mesh``.
    """
    import gmsh

    from dolfinx.io import gmsh as dgmsh

    t0 = time.perf_counter()
    C = clip_to_plate(points)
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("slit")
        occ = gmsh.model.occ
        plate = occ.addRectangle(0.0, -WIDTH, 0.0, WIDTH, 2 * WIDTH)
        pts = [occ.addPoint(x, y, 0.0) for x, y in C]
        lines = [occ.addLine(pts[i], pts[i + 1]) for i in range(len(pts) - 1)]
        _, out_map = occ.fragment([(2, plate)], [(1, ln) for ln in lines])
        occ.synchronize()
        surf = [t for d, t in out_map[0] if d == 2]
        crack_curves = sorted({t for m in out_map[1:] for d, t in m if d == 1})
        if len(surf) != 1:
            raise RuntimeError(f"the crack cut the plate into {len(surf)} pieces")
        gmsh.model.addPhysicalGroup(2, surf, 1)
        gmsh.model.addPhysicalGroup(1, crack_curves, 2)
        # the mouth: the crack end on the plate boundary (opened by the plugin)
        ends = gmsh.model.getBoundary([(1, c) for c in crack_curves], combined=True,
                                      oriented=False)
        mouth = [t for d, t in ends
                 if abs(gmsh.model.getValue(0, t, [])[0]) < 1e-12]
        tip = [t for d, t in ends if t not in mouth]
        if len(mouth) != 1 or len(tip) != 1:
            raise RuntimeError(f"crack ends: mouth {mouth}, tip {tip}")
        mesh_slits(mouth, tip, h, h_tip, tip_radius, grading)
        t1 = time.perf_counter()
        msh = dgmsh.model_to_mesh(gmsh.model, comm, 0, gdim=2).mesh
        t2 = time.perf_counter()
    finally:
        gmsh.finalize()
    return msh, t1 - t0, t2 - t1


def strain_stress(E: float, nu: float):
    """``(eps, sigma)``: the UFL strain and the isotropic stress (plane strain Lamé values)."""
    mu, lmbda = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)

    return eps, sigma


def solve_elasticity(msh, degree: int):
    """Plain dolfinx vector P``degree`` elasticity of the edge-crack plate (MUMPS).

    Returns ``(uh, dofs)``.
    """
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
    eps, sigma = strain_stress(E, NU)
    top = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], WIDTH))
    bot = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], -WIDTH))
    facets = np.concatenate([top, bot])
    tags = np.concatenate([np.full(len(top), 1), np.full(len(bot), 2)]).astype(np.int32)
    order = np.argsort(facets)
    ds = ufl.Measure("ds", domain=msh,
                     subdomain_data=mesh.meshtags(msh, 1, facets[order], tags[order]))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(sigma(u), eps(v)) * ufl.dx
    L = v[1] * ds(1) - v[1] * ds(2)

    def corner(y):
        return mesh.locate_entities_boundary(
            msh, 0, lambda x: np.isclose(x[0], WIDTH) & np.isclose(x[1], y))

    zero = default_scalar_type(0.0)
    pin, roller = corner(-WIDTH), corner(WIDTH)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(i), 0, pin), V.sub(i))
           for i in (0, 1)]
    bcs.append(fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(0), 0, roller),
                               V.sub(0)))
    return solve_direct(a, L, bcs)


def solve_direct(a, L, bcs) -> tuple:
    """dolfinx's ``LinearProblem`` with MUMPS (``DIRECT``); ``(uh, dofs)``, PETSc objects freed."""
    _prefix[0] += 1
    problem = fem_petsc.LinearProblem(a, L, bcs=bcs, petsc_options=DIRECT,
                                      petsc_options_prefix=f"remesh{_prefix[0]}_")
    problem.A.setOption(PETSc.Mat.Option.SPD, True)
    uh = problem.solve()
    if problem.solver.getConvergedReason() <= 0:
        raise RuntimeError("the MUMPS solve failed")
    dofs = problem.A.getSize()[0]
    for o in (problem.solver, problem.A, problem.b, problem.x):
        o.destroy()
    return uh, dofs


def _tip_size(msh, tip) -> float:
    """Largest diameter of the cells with a vertex within one diameter of the tip."""
    tdim = msh.topology.dim
    ncell = msh.topology.index_map(tdim).size_local
    xv = msh.geometry.x[msh.geometry.dofmaps[0][:ncell, :3], :2]
    d = np.linalg.norm(xv - tip, axis=-1).min(axis=1)
    edges = xv - np.roll(xv, 1, axis=1)
    hc = np.linalg.norm(edges, axis=-1).max(axis=1)  # a triangle's diameter: its longest edge
    return float(hc[d <= hc * (1 + 1e-12)].max())


def _boundary_distance(msh, tip, direction, h_tip) -> float:
    """Distance from the tip to the exterior facets, ignoring the faces just behind it."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    facets = mesh.exterior_facet_indices(msh.topology)
    g = mesh.entities_to_geometry(msh, tdim - 1, facets, False)
    a, b = msh.geometry.x[g[:, 0], :2], msh.geometry.x[g[:, 1], :2]
    e1 = np.asarray(direction, dtype=np.float64)
    e2 = np.array([-e1[1], e1[0]])
    la, lb = (a - tip) @ np.c_[e1, e2], (b - tip) @ np.c_[e1, e2]
    tol = 1e-8 * h_tip
    behind = (np.abs(la[:, 1]) <= tol) & (np.abs(lb[:, 1]) <= tol)
    behind &= (la[:, 0] <= tol) & (lb[:, 0] <= tol)
    ab = b - a
    s = np.clip(np.einsum("fi,fi->f", tip - a, ab) / np.einsum("fi,fi->f", ab, ab), 0, 1)
    dist = np.linalg.norm(a + s[:, None] * ab - tip, axis=1)[~behind]
    return float(dist.min())


def default_radius(msh, points, tip, direction) -> float:
    """The default disc of ``dmf.stress_intensity_factors``, computed on the slit mesh."""
    h_tip = _tip_size(msh, tip)
    d = _boundary_distance(msh, tip, direction, h_tip)
    d_pts = np.linalg.norm(np.asarray(points) - tip, axis=1)
    d_pts = d_pts[d_pts > 1e-12 * h_tip]
    d = min(d, d_pts.min() if len(d_pts) else np.inf)
    return float(max(0.9 * d, 4.0 * h_tip))


def slit_sif(uh, points, sif_radius: float | None = None, E: float = E, nu: float = NU,
             plane: str = PLANE) -> dict:
    """K_I, K_II at the end of the polyline ``points`` from a dolfinx Function on a slit mesh."""
    P = np.asarray(points, dtype=np.float64)
    tip = P[-1]
    direction = (P[-1] - P[-2]) / np.linalg.norm(P[-1] - P[-2])
    msh = uh.function_space.mesh
    R = default_radius(msh, P, tip, direction) if sif_radius is None else sif_radius
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = dmf.fracture.interaction_integral(msh, dmf.fracture.fe_gradient(uh), tip,
                                              direction, E, nu, plane, radius=R)
    r["tip"], r["direction"] = tip, direction
    return r


def remesh_edge_crack_growth(points0, steps: int, da: float, h: float, h_tip: float,
                             degree: int = 1, criterion: str = "max_hoop_stress",
                             tip_radius: float = 0.05, sif_radius: float | None = None,
                             comm=MPI.COMM_WORLD) -> list[dict]:
    """Grow the edge crack ``points0`` by ``steps`` increments ``da``, remeshing every step.

    Args:
        points0: The initial crack polyline (may start outside the plate, x < 0).
        steps: Number of steps.
        da: Crack increment.
        h: Mesh size away from the tip.
        h_tip: Mesh size within ``tip_radius`` of the tip.
        degree: 1 or 2 (vector Lagrange).
        criterion: ``"max_hoop_stress"`` or ``"max_energy_release"`` (no trial solves).
        tip_radius: Radius of the ``h_tip`` zone.
        sif_radius: Interaction-integral disc (None: the routine's default, as CrackGrowth).

    Returns:
        One dict per step: ``tip`` (position at the start of the step, where K is computed),
        ``K_I``, ``K_II``, ``theta``, ``new_tip``, ``dofs``, ``cells``, ``sif_radius``,
        ``path`` (the polyline after the step) and the wall times ``t_mesh``, ``t_convert``,
        ``t_solve``, ``t_sif`` and ``t_step`` (the whole step) in seconds, and the CPU time of the
        step ``cpu_step`` (this process: gmsh, dolfinx and MUMPS run single-threaded here).
    """
    if criterion == "local_symmetry":
        raise ValueError("the remeshing baseline has no trial solves: use max_hoop_stress")
    P = np.asarray(points0, dtype=np.float64)
    out = []
    for _ in range(steps):
        ts, cs = time.perf_counter(), time.process_time()
        msh, t_mesh, t_conv = build_mesh(P, h, h_tip, tip_radius, comm=comm)
        t0 = time.perf_counter()
        uh, dofs = solve_elasticity(msh, degree)
        t1 = time.perf_counter()
        r = slit_sif(uh, P, sif_radius)
        t2 = time.perf_counter()
        theta = kink_angle(r["K_I"], r["K_II"], criterion)
        tip = np.asarray(r["tip"], dtype=np.float64)
        new = tip + da * kinked_direction(r["direction"], theta)
        P = np.vstack([P, new[None, :]])
        out.append({"tip": tip.copy(), "K_I": float(r["K_I"]), "K_II": float(r["K_II"]),
                    "theta": float(theta), "new_tip": new, "dofs": int(dofs),
                    "cells": msh.topology.index_map(2).size_global,
                    "sif_radius": float(r["radius"]), "clipped": bool(r["clipped"]),
                    "path": P.copy(), "t_mesh": t_mesh, "t_convert": t_conv,
                    "t_solve": t1 - t0, "t_sif": t2 - t1, "t_step": time.perf_counter() - ts,
                    "cpu_step": time.process_time() - cs})
        del uh, msh
    return out


def main(argv: list[str]) -> None:
    h_tip = float(argv[1]) if len(argv) > 1 else 0.01
    for degree in (1, 2):
        rows = remesh_edge_crack_growth([[-0.1, 0.0], [0.2, 0.0]], 10, 0.025, 0.1, h_tip, degree)
        print(f"P{degree}, h = 0.1, h_tip = {h_tip}")
        print("     a      K_I   err %     K_II  dofs  mesh  conv  solve   sif  R_sif")
        for r in rows:
            a = r["tip"][0]
            print(f"{a:6.3f} {r['K_I']:8.4f} {100 * (r['K_I'] / tada(a) - 1):7.3f} "
                  f"{r['K_II']:8.1e} {r['dofs']:5d} {r['t_mesh']:5.2f} {r['t_convert']:5.2f} "
                  f"{r['t_solve']:6.2f} {r['t_sif']:5.2f} {r['sif_radius']:6.4f}")


if __name__ == "__main__":
    main(sys.argv)
