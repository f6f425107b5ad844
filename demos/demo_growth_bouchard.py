r"""Two edge cracks growing in a plate with two holes, without remeshing (Bouchard et al. 2003).

The plate :math:`[-10, 10] \times [-5, 5]` has holes of radius 2 at :math:`(-7, 2)` and
:math:`(7, -2)` and two edge cracks of length 1: from the left edge at :math:`y = -2.15` and from
the right edge at :math:`y = +2.15`. The bottom edge is fixed in :math:`y`, the bottom-left
corner also in :math:`x`; the top edge carries the traction :math:`t = (0, 100)`; plane strain,
:math:`E = 98\,000`, :math:`\nu = 0.3` (Bouchard, Bay & Chastel, CMAME 192, 2003).

Each step solves the user's plain UFL elasticity on the fixed P1 mesh enriched with Heaviside
functions on the nodes whose support a crack cuts and the four branch functions around each tip
(seed eqs. 34, 45–47), computes :math:`K_I, K_{II}` by the interaction integral and kinks both
tips by the criterion (:math:`\Delta a = 0.7`; the maximum hoop stress and energy release
criteria with Heun's predictor-corrector, whose paths change by 0.55 % / 0.31 % of the plate
width when the increment is halved). The published paths bend towards the holes: the
holes attract the cracks, which end on the hole surfaces. A tip that reaches a hole or the outer
boundary stops there (the crack then ends inside the hole, outside the mesh).

Output (``results/bouchard_<criterion>/`` or ``$DMF_DEMO_OUT``): ``paths.png``, ``sifs.png``,
``history.csv``, ``path_crack0.csv``, ``path_crack1.csv``, ``fields/step_*.bp`` (VTX, the
displacement per step) and the checkpoint ``state.json`` (rerun with ``DMF_RESUME=1`` to
continue a stopped run). The paths of the criteria are compared by their Hausdorff distance.
``DMF_DEMO_QUICK=1``: a coarse mesh, 3 steps, one criterion.
"""

import os
import sys
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx_meshfree as dmf
import ufl
from dolfinx import default_scalar_type, fem, mesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "meshes"))
from bouchard_plate import BOTTOM, BOTTOM_LEFT, TOP, bouchard_plate

QUICK = os.environ.get("DMF_DEMO_QUICK", "0") not in ("", "0")
RESUME = os.environ.get("DMF_RESUME", "0") not in ("", "0")
OUT = Path(os.environ.get("DMF_DEMO_OUT", ROOT / "results"))
comm = MPI.COMM_WORLD

E, NU, TRACTION = 98_000.0, 0.3, 100.0
INCREMENT = 0.7
H, H_MIN = (0.5, 0.25) if QUICK else (0.4, 0.15)
CRITERIA = ("max_hoop_stress",) if QUICK else ("max_hoop_stress", "max_energy_release",
                                                "local_symmetry")
MAX_STEPS = 3 if QUICK else 30

msh, facet_tags = bouchard_plate(comm, h=H, h_min=H_MIN)
V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))


def eps(w):
    return ufl.sym(ufl.grad(w))


def sigma(w):
    return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)


ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
t = fem.Constant(msh, default_scalar_type((0.0, TRACTION)))


def forms(u, v):
    return ufl.inner(sigma(u), eps(v)) * ufl.dx, ufl.inner(t, v) * ds(TOP)


bottom = facet_tags.find(BOTTOM)
corner = mesh.locate_entities_boundary(
    msh, 0, lambda x: np.isclose(x[0], BOTTOM_LEFT[0]) & np.isclose(x[1], BOTTOM_LEFT[1]))
zero = default_scalar_type(0.0)
bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(1), 1, bottom), V.sub(1)),
       fem.dirichletbc(zero, fem.locate_dofs_topological(V.sub(0), 0, corner), V.sub(0))]


def cracks():
    """The initial edge cracks (they start outside the plate, so each has one tip)."""
    return [dmf.Crack([[-10.2, -2.15], [-9.0, -2.15]]), dmf.Crack([[10.2, 2.15], [9.0, 2.15]])]


def main():
    paths = {}
    for criterion in CRITERIA:
        # Heun's predictor-corrector for the two explicit criteria (path error O(da^2));
        # local symmetry corrects the kink by its own trial solves
        sim = dmf.CrackGrowth(V, cracks(), forms, bcs, E=E, nu=NU, plane="strain",
                              increment=INCREMENT, criterion=criterion, tip_radius=3 * H_MIN,
                              predictor_corrector=criterion != "local_symmetry",
                              petsc_options_prefix="bouchard_")
        t0 = time.perf_counter()
        for step in sim.run(max_steps=MAX_STEPS, output=OUT / f"bouchard_{criterion}",
                            resume=RESUME, progress=comm.rank == 0):
            if comm.rank == 0:
                ks = "  ".join(f"K_I {r['K_I']:8.1f} K_II {r['K_II']:+7.1f} "
                               f"kink {r['theta']:+6.1f}°" for r in step.K)
                print(f"step {step.index:2d}  {ks}  {sum(step.timings.values()):.2f} s",
                      flush=True)
        paths[criterion] = [c.points for c in sim.cracks]
        if comm.rank == 0:
            print(f"{criterion}: {len(sim.steps)} steps in {time.perf_counter() - t0:.1f} s; "
                  f"{sim.stop_reason}")
            for k, c in enumerate(sim.cracks):
                end = c.points[-1]
                status = sim.stopped.get(f"{k}:1", "still growing")
                print(f"  crack {k}: ends at ({end[0]:.3f}, {end[1]:.3f}), {status}")
    if comm.rank == 0:
        for i, ci in enumerate(CRITERIA):
            for cj in CRITERIA[i + 1:]:
                for k in range(2):
                    d = dmf.growth.path_distance(paths[ci][k], paths[cj][k])
                    print(f"crack {k}: {ci} vs {cj}: paths {d:.3f} apart "
                          f"({d / 20 * 100:.1f} % of the plate width)")


if __name__ == "__main__":
    main()
