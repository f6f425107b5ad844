r"""Quasi-static LEFM crack growth without remeshing (seed section 3.4; eqs. 34, 45–47).

Each step solves the user's elasticity problem on the FE space enriched with the Heaviside and
crack-tip functions of the current cracks, computes K_I, K_II at every tip (interaction
integral), turns them into a kink angle (:mod:`~.criteria`) and an increment, and extends the
crack polylines. The mesh, the FE space and the user's forms never change.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

import ufl
from dolfinx import fem

from ..enrichments import CrackTip, Heaviside
from ..fracture.crack import Crack
from ..fracture.sif import stress_intensity_factors
from ..problem import LinearProblem
from ..space import EnrichedSpace
from .advance import advance_tips, check_no_crossings
from .corrector import corrected_kinks
from .criteria import check_criterion, equivalent_sif, kink_angle
from .records import GrowthStep, TipRecord, load_state, restore_checkpoint, save_checkpoint
from .symmetry import symmetric_kinks
from .tip_cloud import check_tip_particles, tip_cloud

__all__ = ["CrackGrowth"]


class CrackGrowth:
    r"""A quasi-static crack-growth study on a fixed dolfinx mesh.

    Args:
        V: The user's vector P1/P2 (or Q1) displacement space on a 2D mesh.
        cracks: The initial cracks (a :class:`~dolfinx_meshfree.Crack` or a list).
        forms: ``forms(u, v) -> (a, L)``: the bilinear and linear UFL forms of the elasticity
            problem for a trial function ``u`` and a test function ``v`` of ``V``.
        bcs: dolfinx Dirichlet conditions on ``V``.
        E: Young's modulus (for the interaction integral).
        nu: Poisson ratio.
        plane: ``"strain"`` or ``"stress"``.
        increment: Crack increment :math:`\Delta a` per step (the largest, with
            ``growth_exponent``).
        criterion: ``"max_hoop_stress"`` (Erdogan & Sih), ``"max_energy_release"`` or
            ``"local_symmetry"`` (the kink is corrected with trial solves until
            :math:`|K_{II}| \le` ``symmetry_tol`` :math:`K_I` at the new tip).
        growth_exponent: :math:`m` of the per-tip increment
            :math:`\Delta a_i = \Delta a\,(K_{eq,i}/K_{eq,\max})^m` (Paris-type: the most loaded
            tip grows by :math:`\Delta a`, the others by less). Default 0: every tip grows by
            :math:`\Delta a`.
        K_Ic: Fracture toughness; each step then reports the load factor
            :math:`\lambda = K_{Ic}/K_{eq,\max}`.
        tip_radius: Geometric radius of the crack-tip enrichment zone (None: the tip cells).
        sif_radius: Radius of the interaction-integral disc (None: the default of
            :func:`~dolfinx_meshfree.stress_intensity_factors`).
        predictor_corrector: Grow each segment along the mean of the directions the
            criterion gives at the tip and at the predicted tip (Heun's rule,
            :mod:`~.corrector`: one more solve per step; measured 2.3-2.6x closer paths at
            the same increment). For ``"max_hoop_stress"`` and
            ``"max_energy_release"``; ``"local_symmetry"`` corrects by its own trial solves.
        symmetry_tol: Tolerance of the local symmetry criterion on :math:`|K_{II}/K_I|`.
        symmetry_iterations: Most trial solves per step of the local symmetry criterion.
        petsc_options_prefix: Prefix of the PETSc options (as in ``LinearProblem``).
        petsc_options: PETSc options of every solve (default: MUMPS Cholesky, the matrix
            flagged SPD; MUMPS LU if that fails).
        tip_particles: ``dict(radius, spacing, order=2, support=3.2, diffraction_power=2.0)``:
            an RK cloud around every growing tip enriches each step's space (:mod:`~.tip_cloud`,
            seed section 3.4). None (default): X-FEM enrichments only.

    Raises:
        ValueError: A non-positive increment, an unknown criterion, a crack outside the
            domain, a crack with no tip inside the body (both ends outside or in holes),
            cracks that cross, a space that is not 2D vector, or bad ``tip_particles``.
    """

    def __init__(
        self,
        V: fem.FunctionSpace,
        cracks: Crack | Sequence[Crack],
        forms: Callable,
        bcs: Sequence[fem.DirichletBC] = (),
        *,
        E: float,
        nu: float,
        plane: str = "strain",
        increment: float,
        criterion: str = "max_hoop_stress",
        growth_exponent: float = 0.0,
        K_Ic: float | None = None,
        tip_radius: float | None = None,
        sif_radius: float | None = None,
        predictor_corrector: bool = False,
        symmetry_tol: float = 0.01,
        symmetry_iterations: int = 6,
        petsc_options_prefix: str = "growth_",
        petsc_options: dict | None = None,
        tip_particles: dict | None = None,
    ):
        if not (np.isfinite(increment) and increment > 0):
            raise ValueError(f"increment must be a positive length, got {increment!r}")
        if not growth_exponent >= 0:
            raise ValueError(f"growth_exponent must be >= 0, got {growth_exponent!r}")
        self.criterion = check_criterion(criterion)
        if predictor_corrector and self.criterion == "local_symmetry":
            raise ValueError("local_symmetry corrects the kink by its own trial solves: use "
                             "predictor_corrector=False with it (or another criterion)")
        self.predictor_corrector = bool(predictor_corrector)
        self.tip_particles = check_tip_particles(tip_particles)
        msh = V.mesh
        if msh.topology.dim != 2 or V.dofmap.index_map_bs != 2:
            raise ValueError("CrackGrowth needs a 2D vector displacement space, "
                             "e.g. fem.functionspace(msh, ('Lagrange', 1, (2,)))")
        self.V, self.msh = V, msh
        self.cracks = [cracks] if isinstance(cracks, Crack) else list(cracks)
        if not self.cracks:
            raise ValueError("give at least one crack")
        check_no_crossings(self.cracks)
        for k, c in enumerate(self.cracks):
            if not c.tips(msh):  # raises if the crack misses the mesh
                raise ValueError(
                    f"crack {k} ({c.points[0]} ... {c.points[-1]}) has no tip inside the body: "
                    "both ends lie outside the mesh or in holes, so nothing can grow; put the "
                    "end that should grow inside the body"
                )
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        self._a, self._L = forms(u, v)
        self.bcs = list(bcs)
        self.E, self.nu, self.plane = float(E), float(nu), plane
        self.increment = float(increment)
        self.growth_exponent = float(growth_exponent)
        self.K_Ic = None if K_Ic is None else float(K_Ic)
        self.tip_radius, self.sif_radius = tip_radius, sif_radius
        self.symmetry_tol, self.symmetry_iterations = float(symmetry_tol), int(symmetry_iterations)
        self.prefix = petsc_options_prefix
        self.petsc_options, self._spd = _solver(petsc_options)
        self.steps: list[GrowthStep] = []
        self.stopped: dict[str, str] = {}
        self.stop_reason: str | None = None
        self.solution = None
        self._cache: tuple | None = None

    # -- settings kept in the checkpoint -----------------------------------------------------
    def _settings(self) -> dict:
        return {"criterion": self.criterion, "increment": self.increment,
                "growth_exponent": self.growth_exponent, "K_Ic": self.K_Ic,
                "tip_radius": self.tip_radius, "sif_radius": self.sif_radius,
                "E": self.E, "nu": self.nu, "plane": self.plane,
                "predictor_corrector": self.predictor_corrector,
                "symmetry_tol": self.symmetry_tol,
                "symmetry_iterations": self.symmetry_iterations,
                "tip_particles": self.tip_particles}

    # -- one solve ---------------------------------------------------------------------------
    def _key(self, cracks: list[Crack]) -> tuple:
        return tuple(c.points.tobytes() for c in cracks)

    def _enrichments(self, cracks: list[Crack]) -> list:
        """One step's enrichments: Heaviside, tip functions, the tip particles (if any)."""
        enr = []
        for c in cracks:
            enr.append(Heaviside(c))
            if c.tips(self.msh):
                enr.append(CrackTip(c, radius=self.tip_radius))
        return enr + tip_cloud(self.msh, cracks, self.stopped, self.tip_particles)

    def solve(self, cracks: list[Crack] | None = None) -> tuple:
        """Solve on ``cracks`` (default: the current ones) and compute every tip's SIFs.

        Returns:
            ``(uh, K, timings, dofs)``: the enriched solution, a dict ``(crack, end) ->``
            the SIF record of :func:`~dolfinx_meshfree.stress_intensity_factors` with the
            :class:`~dolfinx_meshfree.fracture.crack.Tip` under ``"tip_object"``, the wall
            times and the global number of unknowns.
        """
        cracks = self.cracks if cracks is None else cracks
        key = self._key(cracks)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        t0 = time.perf_counter()
        W = EnrichedSpace(self.V, self._enrichments(cracks))
        t1 = time.perf_counter()
        problem, uh = _linear_solve(self, W)
        t3 = time.perf_counter()
        K = {}
        for k, c in enumerate(cracks):
            tips = c.tips(self.msh)
            if not tips:
                continue
            res = stress_intensity_factors(uh, c, self.E, self.nu, self.plane,
                                           radius=self.sif_radius)
            for t, r in zip(tips, res):
                K[(k, t.end)] = {**r, "tip_object": t}
        t4 = time.perf_counter()
        timings = {"update": t1 - t0,
                   "assembly": t3 - t1 - problem.timings["solve"],  # set-up + assembly
                   "solve": problem.timings["solve"], "sif": t4 - t3}
        dofs = problem.A.getSize()[0]
        out = (uh, K, timings, dofs)
        self._cache = (key, out)
        return out

    # -- the step ----------------------------------------------------------------------------
    def step(self, index: int) -> GrowthStep | None:
        """Advance every growing tip once; None (and ``stop_reason``) if none is left."""
        growing = [(k, t.end) for k, c in enumerate(self.cracks) for t in c.tips(self.msh)
                   if f"{k}:{t.end}" not in self.stopped]
        if not growing:
            self.stop_reason = "no tip is left growing"
            return None
        try:
            uh, K, timings, dofs = self.solve()
        except RuntimeError as err:
            cut = [k for k, c in enumerate(self.cracks) if not c.tips(self.msh)]
            if not cut:
                raise
            self.stop_reason = (f"crack {cut[0]} has no tip left (it ends in a hole or cuts "
                                f"through the body) and the solve failed: {err}")
            return None
        except ValueError as err:
            if not self.steps:  # the initial geometry: the user's to mend
                raise ValueError(
                    f"the SIFs of the initial crack tips failed: {err}; move the tips away from "
                    "the boundary and the holes, or refine the mesh around them") from err
            self.stop_reason = (f"the interaction integral failed at a grown tip ({err}): the "
                                "tip came too close to a boundary or a hole for its SIF disc; "
                                "a smaller increment or a finer mesh there lets it go on")
            return None
        self.solution, self._solved_cracks = uh, self.cracks  # the fields of the step
        active = {key: K[key]["tip_object"] for key in sorted(growing)}
        theta = {key: kink_angle(K[key]["K_I"], K[key]["K_II"], self.criterion) for key in active}
        keq = {key: equivalent_sif(K[key]["K_I"], K[key]["K_II"], theta[key], self.criterion)
               for key in active}
        kmax = max(keq.values())
        if not kmax > 0:
            raise RuntimeError("no tip is loaded (K_eq = 0 at every tip): check the loads")
        m = self.growth_exponent
        da = {key: self.increment * (keq[key] / kmax) ** m for key in active}
        iterations = 1
        if self.criterion == "local_symmetry":
            iterations += symmetric_kinks(self, active, theta, da, timings)
        elif self.predictor_corrector:
            iterations += corrected_kinks(self, active, theta, da, timings)
        new, res = advance_tips(self.msh, self.cracks, active, theta, da)
        tips = []
        for key, t in active.items():
            b, status = res[key]
            r = K[key]
            tips.append(TipRecord(
                crack=key[0], end=key[1], position=[float(x) for x in t.position],
                direction=[float(x) for x in t.direction], K_I=float(r["K_I"]),
                K_II=float(r["K_II"]), J=float(r["J"]), theta=float(theta[key]),
                K_eq=float(keq[key]), increment=float(np.linalg.norm(b - t.position)),
                new_position=[float(x) for x in b], status=status))
            if status != "growing":
                self.stopped[f"{key[0]}:{key[1]}"] = status
        self.cracks = new
        lf = None if self.K_Ic is None else self.K_Ic / kmax
        return GrowthStep(index=index, tips=tips, load_factor=lf, iterations=iterations,
                          timings=timings, dofs=int(dofs))

    # -- the run -----------------------------------------------------------------------------
    def run(self, max_steps: int = 20, output: str | Path | None = None, resume: bool = False,
            progress: bool = True, fields: bool = True) -> Iterator[GrowthStep]:
        """Grow the cracks step by step (a generator of :class:`GrowthStep` records).

        Args:
            max_steps: Total number of steps of the study (a resumed run counts the steps
                already done).
            output: Folder for the checkpoint (``state.json``), ``path_crack<k>.csv``,
                ``history.csv``, the per-step fields ``fields/step_<i>.bp`` (VTX) and, at the
                end, ``paths.png`` and ``sifs.png``. None: nothing is written.
            resume: Continue from the checkpoint in ``output`` if there is one.
            progress: Show a progress bar (rank 0).
            fields: Write the displacement of every step (VTX).
        """
        from .output import plot_run, write_fields

        comm = self.msh.comm
        folder = None if output is None else Path(output)
        if folder is not None:
            if comm.rank == 0:
                folder.mkdir(parents=True, exist_ok=True)
            comm.barrier()
            if resume:
                restore_checkpoint(self, load_state(comm, folder))
        bar = _progress(max_steps, len(self.steps), progress and comm.rank == 0)
        while len(self.steps) < max_steps and self.stop_reason is None:
            t0 = time.perf_counter()
            step = self.step(len(self.steps))
            if step is None:
                break
            if folder is not None and fields:
                write_fields(self.solution, self._solved_cracks, folder, step.index)
            self.steps.append(step)
            if folder is not None:
                save_checkpoint(self, folder)
            if bar is not None:
                bar.set_postfix_str(f"{time.perf_counter() - t0:.2f} s/step")
                bar.update(1)
            yield step
        if self.stop_reason is None:
            self.stop_reason = (f"max_steps = {max_steps} reached" if len(self.steps) >= max_steps
                                else "no tip is left growing")
        if bar is not None:
            bar.close()
        if folder is not None:
            save_checkpoint(self, folder)
            plot_run(self, folder)
            comm.barrier()  # the files exist on return, on every rank


def _progress(total: int, done: int, show: bool):
    if not show:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional (pinned in requirements.txt): no bar without it
        return None

    return tqdm(total=total, initial=done, desc="crack growth", unit="step")


def _solver(petsc_options: dict | None) -> tuple[dict, bool]:
    """The PETSc options of :class:`CrackGrowth`'s solves and whether they declare SPD.

    Default: MUMPS Cholesky of the SPD elasticity system (no pivoting, half the factor of LU;
    measured on the edge crack at n = 81, 33.6k dofs: 0.11 s against 0.19-0.20 s), unscaled
    as every direct solve of the crack enrichments (their ``direct_scaling``).
    """
    opts = petsc_options or {
        "ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"}
    return opts, petsc_options is None


def _linear_solve(sim: CrackGrowth, W: EnrichedSpace) -> tuple[LinearProblem, object]:
    """Solve on ``W``; if the default Cholesky fails (a form that is not SPD), LU from then on."""
    def problem():
        return LinearProblem(sim._a, sim._L, W, bcs=sim.bcs, petsc_options=sim.petsc_options,
                             petsc_options_prefix=sim.prefix, spd=sim._spd)

    lp = problem()
    try:
        return lp, lp.solve()
    except RuntimeError:
        if not sim._spd:
            raise
    sim._spd = False
    sim.petsc_options = dict(sim.petsc_options, pc_type="lu")
    lp = problem()
    uh = lp.solve()
    warnings.warn("CrackGrowth: the Cholesky factorisation of the default solver failed (is the "
                  "form symmetric positive definite?); the growth continues with MUMPS LU.",
                  RuntimeWarning, stacklevel=3)
    return lp, uh
