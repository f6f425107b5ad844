"""Crack growth in the Bouchard plate: the fixed enriched mesh against remeshing every step.

Problem: ``demos/demo_growth_bouchard.py`` (Bouchard, Bay & Chastel 2003): the plate
[-10, 10] x [-5, 5] with holes of radius 2 at (-7, 2) and (7, -2), edge cracks of length 1
inside the plate at y = -2.15 (left edge) and y = +2.15 (right edge), traction (0, 100) on top,
u_y = 0 at the bottom, u_x = 0 at the bottom-left corner, E = 98 000, nu = 0.3, plane strain;
maximum hoop stress, explicit steps of 0.7 for both tips (no predictor-corrector on either
side, so both are Euler polygons of the same criterion).

* enriched: ``dmf.CrackGrowth`` on the demo's fixed mesh (h = 0.4, 0.15 in the band
  -3 < y < 5 where the cracks grow, ``meshes/bouchard_plate.BAND``), on the band the demo had
  before (-7 < x < 7, |y| < 4: the cracks start outside it, at |x| = 9), and on uniform meshes
  h = 0.2, 0.1, 0.05; vector P1 with Heaviside and branch functions, ``tip_radius`` 3 times the
  band's or the uniform size (the demo's rule); vector P2 on h = 0.4 with 0.2 in the band and
  on uniform h = 0.2; a tip whose segment leaves the body ends just past the boundary and
  stops;
* remesh: gmsh rebuilds the plate, the holes and both slits every step (OCC fragment, then the
  "Crack" plugin duplicates the slit nodes; both mouths open), h = 0.4 away from the tips and
  ``h_tip`` within 1 of each tip (growing to h over 2), plain dolfinx vector P1 or P2, MUMPS with
  the same options, K_I and K_II by the library's interaction integral at each tip
  (``remesh_growth.slit_sif``, the default disc of ``CrackGrowth``); a tip whose next segment
  would run into a hole (within the look-ahead of ``CrackGrowth``: half an increment past
  it) ends on the hole's circle, the ligament cut as in the enriched model (the slit then has
  two open mouths); a tip whose next segment would leave the plate stops there
  (the slit mesh cannot hold a crack that splits the body). Before, the remeshed crack stopped
  short of the hole: the ligament it left (up to 0.7) changed K at the other tip by up to 7e-3
  in K_II / K_I and sent the right paths 0.013 apart, whatever the mesh.

Remeshed lines: far-field h = 0.4 (the demo's) with P1 and P2, and h = 0.2 with P2, each at
``h_tip`` = 0.15, 0.075, 0.0375. The reference is remeshed P2 fine in the far field and at
the tips (h = 0.1, ``h_tip`` = 0.01875, 440k dofs). The far field sets the stresses at the
tips as well, through the holes' polygons: at h = 0.4 the first step's K_II / K_I is
-0.16688 (left tip), at h = 0.2 -0.16737, at h = 0.1 -0.16759 (h_tip = 0.0375). And plain P2
converges at O(h_tip) only at the tip singularity: K_I at the left / right tip is 342.12 /
316.09 at h_tip = 0.075, 342.72 / 316.72 at 0.0375, 343.01 / 317.09 at 0.01875 (extrapolated
about 343.3 / 317.5), K_II / K_I -0.16730, -0.16759, -0.16767 (left). Enriched P2 at h = 0.1
gives 343.26 / 317.37 and -0.16774: the enriched P2 lines converge fastest. The reference's
own K is still about 0.1 % low: path distances below about 0.002 are not resolved.

Reported per line: steps, median wall time per step, where each crack ends, and the Hausdorff
distance (``dmf.growth.path_distance``) of each path from the reference, both truncated to
their common length from the mouth (the enriched path's last segment runs past the boundary,
the remeshed one stops short of it). ``DMF_BENCH_QUICK=1``: 3 steps, one remeshed line and a
coarser reference.

Writes ``results/bench_growth_bouchard.csv`` and ``results/bench_growth_bouchard.png``.
"""

from __future__ import annotations

import remesh_growth as R  # first: BLAS threads, dolfinx_meshfree before dolfinx

_ = R  # (a statement: keeps isort from moving the import above below numpy)

import os
import sys
import time
import warnings
from pathlib import Path

from mpi4py import MPI

import numpy as np
from _problems import save_csv

import dolfinx_meshfree as dmf
import ufl
from dolfinx import default_scalar_type, fem, mesh
from dolfinx_meshfree.growth.advance import _LOOK_AHEAD as LOOK_AHEAD
from dolfinx_meshfree.growth.advance import kinked_direction
from dolfinx_meshfree.growth.criteria import kink_angle

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "meshes"))
from bouchard_plate import (
    HOLE_CENTRES,
    HOLE_RADIUS,
    X_MAX,
    X_MIN,
    Y_MAX,
    Y_MIN,
    bouchard_plate,
)

QUICK = os.environ.get("DMF_BENCH_QUICK", "0") not in ("", "0")
E, NU, TRACTION, DA = 98_000.0, 0.3, 100.0, 0.7
H, H_MIN = 0.4, 0.15
STEPS = 3 if QUICK else 30
H_TIPS = (0.1,) if QUICK else (0.15, 0.075, 0.0375)
# remeshed lines: (far-field h, h_tip, degree); the reference: remeshed P2 fine everywhere
REMESHED = (((H, 0.1, 2),) if QUICK else
            tuple((H, t, d) for t in H_TIPS for d in (1, 2)) + tuple((0.2, t, 2) for t in H_TIPS))
REFERENCE = (0.2, 0.1, 2) if QUICK else (0.1, 0.01875, 2)
# the enriched meshes: the demo's (0.15 in the band -7 < x < 7, |y| < 4, 0.4 outside, where the
# cracks start), and uniform ones
OLD_BAND = (-7.0, 7.0, -4.0, 4.0)
# (h, h_min in the band, band, FE degree)
ENRICHED = (((H, H_MIN, None, 1),) if QUICK else
            ((H, H_MIN, None, 1), (H, H_MIN, OLD_BAND, 1), (0.2, None, None, 1),
             (0.1, None, None, 1), (0.05, None, None, 1), (H, 0.2, None, 2), (0.2, None, None, 2)))
START = ([[-10.2, -2.15], [-9.0, -2.15]], [[10.2, 2.15], [9.0, 2.15]])


def in_plate(points: np.ndarray) -> np.ndarray:
    """The part of a starting crack inside the plate: from its crossing of x = +-10 on."""
    P = np.asarray(points, dtype=np.float64)
    edge = X_MIN if P[0, 0] < X_MIN else X_MAX
    s = (edge - P[0, 0]) / (P[1, 0] - P[0, 0])
    return np.vstack([P[0] + s * (P[1] - P[0]), P[1:]])


def leaves_body(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the segment a -> b leaves the plate or touches a hole."""
    if not (X_MIN < b[0] < X_MAX and Y_MIN < b[1] < Y_MAX):
        return True
    for c in HOLE_CENTRES:
        ab, ac = b - a, np.asarray(c) - a
        s = np.clip(ac @ ab / (ab @ ab), 0.0, 1.0)
        if np.linalg.norm(a + s * ab - c) <= HOLE_RADIUS:
            return True
    return False


def hole_entry(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Where the segment a -> b first meets a hole's circle, if it does inside the plate."""
    ab = b - a
    best = None
    for c in HOLE_CENTRES:
        ac = a - np.asarray(c)
        # |ac + s ab|^2 = R^2: the smaller root in [0, 1]
        qa, qb, qc = ab @ ab, 2.0 * ac @ ab, ac @ ac - HOLE_RADIUS**2
        disc = qb * qb - 4.0 * qa * qc
        if disc < 0.0:
            continue
        s = (-qb - np.sqrt(disc)) / (2.0 * qa)
        if 0.0 <= s <= 1.0 and (best is None or s < best):
            best = s
    if best is None:
        return None
    p = a + best * ab
    return p if X_MIN < p[0] < X_MAX and Y_MIN < p[1] < Y_MAX else None


def _on_boundary(p) -> bool:
    """A point on the plate's left/right edge or on a hole's circle (a crack mouth)."""
    on_hole = any(abs(np.hypot(p[0] - c[0], p[1] - c[1]) - HOLE_RADIUS) < 1e-9
                  for c in HOLE_CENTRES)
    return on_hole or abs(abs(p[0]) - X_MAX) < 1e-9


def build_mesh(paths, h: float, h_tip: float, tip_radius: float = 1.0, grading: float = 2.0,
               comm=MPI.COMM_WORLD):
    """gmsh: the plate minus the holes, every crack polyline a slit, refined at the tips."""
    import gmsh

    from dolfinx.io import gmsh as dgmsh

    t0 = time.perf_counter()
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("bouchard_slits")
        occ = gmsh.model.occ
        plate = occ.addRectangle(X_MIN, Y_MIN, 0.0, X_MAX - X_MIN, Y_MAX - Y_MIN)
        holes = [occ.addDisk(x, y, 0.0, HOLE_RADIUS, HOLE_RADIUS) for x, y in HOLE_CENTRES]
        body, _ = occ.cut([(2, plate)], [(2, d) for d in holes])
        lines = []
        for P in paths:
            pts = [occ.addPoint(x, y, 0.0) for x, y in P]
            lines += [occ.addLine(pts[i], pts[i + 1]) for i in range(len(pts) - 1)]
        _, out_map = occ.fragment(body, [(1, ln) for ln in lines])
        occ.synchronize()
        surf = [t for d, t in out_map[0] if d == 2]
        curves = sorted({t for m in out_map[len(body):] for d, t in m if d == 1})
        if len(surf) != 1:
            raise RuntimeError(f"the cracks cut the plate into {len(surf)} pieces")
        gmsh.model.addPhysicalGroup(2, surf, 1)
        gmsh.model.addPhysicalGroup(1, curves, 2)
        ends = gmsh.model.getBoundary([(1, c) for c in curves], combined=True, oriented=False)
        mouths = [t for _, t in ends if _on_boundary(gmsh.model.getValue(0, t, []))]
        tips = [t for _, t in ends if t not in mouths]
        if len(mouths) + len(tips) != 2 * len(paths) or len(mouths) < len(paths):
            raise RuntimeError(f"crack ends: mouths {mouths}, tips {tips}")
        R.mesh_slits(mouths, tips, h, h_tip, tip_radius, grading)
        t1 = time.perf_counter()
        msh = dgmsh.model_to_mesh(gmsh.model, comm, 0, gdim=2).mesh
    finally:
        gmsh.finalize()
    return msh, t1 - t0


def elasticity(msh, degree: int):
    """The plain UFL forms and boundary conditions of the demo on a mesh, P``degree``."""
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
    eps, sigma = R.strain_stress(E, NU)
    top = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], Y_MAX))
    bottom = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], Y_MIN))
    corner = mesh.locate_entities_boundary(
        msh, 0, lambda x: np.isclose(x[0], X_MIN) & np.isclose(x[1], Y_MIN))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=mesh.meshtags(
        msh, 1, np.sort(top), np.full(len(top), 1, dtype=np.int32)))
    t = fem.Constant(msh, default_scalar_type((0.0, TRACTION)))
    zero = default_scalar_type(0.0)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(1), 1, bottom), V.sub(1)),
           fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(0), 0, corner), V.sub(0))]

    def forms(u, v):
        return ufl.inner(sigma(u), eps(v)) * ufl.dx, ufl.inner(t, v) * ds(1)

    return V, forms, bcs


def remeshed_growth(h: float, h_tip: float, degree: int) -> dict:
    """Both cracks grown by remeshing every step (far field ``h``); paths, wall time per step."""
    paths = [in_plate(p) for p in START]
    active = [True, True]
    times = []
    for _ in range(STEPS):
        if not any(active):
            break
        t0 = time.perf_counter()
        msh, _ = build_mesh(paths, h, h_tip)
        V, forms, bcs = elasticity(msh, degree)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        uh, dofs = R.solve_direct(*forms(u, v), bcs)
        new = []
        for k, P in enumerate(paths):
            if not active[k]:
                new.append(P)
                continue
            r = R.slit_sif(uh, P, E=E, nu=NU, plane="strain")
            theta = kink_angle(r["K_I"], r["K_II"], "max_hoop_stress")
            tip = np.asarray(r["tip"], dtype=np.float64)
            d = kinked_direction(r["direction"], theta)
            b = tip + DA * d
            # into a hole within the look-ahead of CrackGrowth (a ligament thinner than half
            # an increment is cut): the crack ends on the circle, as the enriched crack does
            # (its last segment runs into the hole); out of the plate: it stops here
            end = hole_entry(tip, tip + (1.0 + LOOK_AHEAD) * DA * d)
            if end is not None:
                active[k] = False
                new.append(np.vstack([P, end[None, :]]))
            elif leaves_body(tip, b):
                active[k] = False
                new.append(P)
            else:
                new.append(np.vstack([P, b[None, :]]))
        paths = new
        times.append(time.perf_counter() - t0)
        del uh, msh
    return {"line": f"remesh P{degree} h={h}, h_tip={h_tip}", "paths": paths, "times": times,
            "dofs": dofs}


def enriched_growth(h: float, h_min: float | None, band=None, degree: int = 1) -> dict:
    """``dmf.CrackGrowth`` on a fixed mesh (``h``; ``h_min`` in ``band``), explicit steps."""
    kw = {} if band is None else {"band": band}
    msh, _ = bouchard_plate(MPI.COMM_WORLD, h=h, h_min=h_min, **kw)
    V, forms, bcs = elasticity(msh, degree)
    cracks = [dmf.Crack(p) for p in START]
    sim = dmf.CrackGrowth(V, cracks, forms, bcs, E=E, nu=NU, plane="strain", increment=DA,
                          criterion="max_hoop_stress", tip_radius=3 * (h_min or h),
                          petsc_options_prefix="bouchard_bench_")
    times, t0 = [], time.perf_counter()
    dofs = 0
    for step in sim.run(max_steps=STEPS, progress=False):
        times.append(time.perf_counter() - t0)
        dofs = step.dofs
        t0 = time.perf_counter()
    paths = [in_plate(c.points) for c in sim.cracks]
    name = f"h={h}" if not h_min else f"h={h}, {h_min} {'old band' if band else 'band'}"
    return {"line": f"enriched P{degree} {name}", "paths": paths, "times": times, "dofs": dofs,
            "stop": sim.stop_reason}


def common(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both polylines truncated to the shorter one's arc length from the mouth."""
    def length(P):
        return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())

    def cut(P, s_end):
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        keep = s < s_end - 1e-12
        j = int(np.flatnonzero(keep)[-1])
        f = (s_end - s[j]) / (s[j + 1] - s[j]) if j + 1 < len(P) else 0.0
        end = P[j] + f * (P[j + 1] - P[j]) if j + 1 < len(P) else P[j]
        return np.vstack([P[: j + 1], end[None, :]])

    s = min(length(a), length(b))
    return cut(a, s), cut(b, s)


def main() -> None:
    # the SIF routine says when it shrinks a disc at a boundary (both methods, by design here)
    warnings.filterwarnings("ignore", message="interaction_integral")
    t_start = time.perf_counter()
    lines = [enriched_growth(*e) for e in ENRICHED]
    n_enr = len(lines)
    for h, h_tip, degree in REMESHED:
        lines.append(remeshed_growth(h, h_tip, degree))
        print(f"  done {lines[-1]['line']} ({time.perf_counter() - t_start:.0f} s)", flush=True)
    ref = remeshed_growth(*REFERENCE)
    ref["line"] += " (reference)"
    lines.append(ref)
    rows = []
    print(f"\nBouchard plate, max hoop stress, explicit steps of {DA}; distances to {ref['line']}"
          " (paths truncated to their common length)")
    print(f"{'line':>44} {'steps':>5} {'dofs':>7} {'s/step':>7}  {'crack 0 end':>16} "
          f"{'crack 1 end':>16} {'dist 0':>7} {'dist 1':>7}")
    for ln in lines:
        d = [dmf.growth.path_distance(*common(ln["paths"][k], ref["paths"][k])) for k in (0, 1)]
        t = float(np.median(ln["times"]))
        ends = [ln["paths"][k][-1] for k in (0, 1)]
        print(f"{ln['line']:>44} {len(ln['times']):5d} {ln['dofs']:7d} {t:7.3f}  "
              f"({ends[0][0]:6.2f}, {ends[0][1]:6.2f}) ({ends[1][0]:6.2f}, {ends[1][1]:6.2f}) "
              f"{d[0]:7.3f} {d[1]:7.3f}")
        rows.append({"line": ln["line"], "steps": len(ln["times"]), "dofs": ln["dofs"],
                     "s_per_step": t,
                     "end0_x": ends[0][0], "end0_y": ends[0][1], "end1_x": ends[1][0],
                     "end1_y": ends[1][1], "dist0": d[0], "dist1": d[1]})
    out = save_csv("bench_growth_bouchard.csv", rows).parent
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.8))
    ax.add_patch(plt.Rectangle((X_MIN, Y_MIN), X_MAX - X_MIN, Y_MAX - Y_MIN, fill=False))
    for c in HOLE_CENTRES:
        ax.add_patch(plt.Circle(c, HOLE_RADIUS, fill=False))
    for i, ln in enumerate(lines):
        for k, P in enumerate(ln["paths"]):
            ax.plot(P[:, 0], P[:, 1], "-o" if i < n_enr else "-", ms=2,
                    label=ln["line"] if k == 0 else None)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Bouchard plate: fixed enriched mesh against remeshing")
    fig.savefig(out / "bench_growth_bouchard.png", dpi=130, bbox_inches="tight")
    print(f"wrote {out / 'bench_growth_bouchard.csv'}, {out / 'bench_growth_bouchard.png'} "
          f"({time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()
