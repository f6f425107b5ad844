"""Linear variational problems on enriched spaces, mirroring ``dolfinx.fem.petsc.LinearProblem``."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import ufl
from dolfinx import fem

from .assembly.assembler import EnrichedAssembler, NitscheData
from .assembly.petsc import destroy
from .assembly.scaling import block_scaled_system, condition_estimate
from .boundary.multipliers import (
    Constraints,
    MultiplierSpace,
    collocation_constraints,
    lagrange_constraints,
    saddle_point_system,
)
from .function import EnrichedFunction
from .solve_checks import (
    ITERATIVE_RESIDUAL_FACTOR,
    check_finite_system,
    checked_solve,
    relative_residual,
    release_options,
    set_options,
    solve_direct,
)
from .space.enriched_space import EnrichedSpace

__all__ = ["LinearProblem"]

_CONSTRAINED = ("lagrange", "transformation", "singular_kernel")

_collecting = [False]  # the cyclic garbage collector is running


def _gc_phase(phase: str, info: dict) -> None:
    _collecting[0] = phase == "start"


gc.callbacks.append(_gc_phase)


def _collective_now(comm: MPI.Comm) -> bool:
    """Whether a finaliser may destroy PETSc objects on ``comm`` (collective) now.

    Not when the cyclic garbage collector frees them in parallel (a reference cycle held
    them: an exception's traceback is enough). The collector may run on one rank and not
    (yet) on the others, and a collective destroy then hangs the ranks (it did: a crack
    growth on 2 ranks that stopped on a failed SIF). petsc4py defers such objects to PETSc's
    garbage list, which the next :class:`LinearProblem` set-up on the same communicator cleans
    up on every rank (``PETSc.garbage_cleanup``). An object freed by its last reference going
    away is freed at the same point on every rank: destroyed at once, as dolfinx does.
    """
    return comm.size == 1 or not _collecting[0]


def _check_arguments(W, scaling, enrichment_dirichlet: str, transformation: str) -> None:
    """The argument checks of :class:`LinearProblem` (a clear error for each bad choice)."""
    if scaling not in (None, "block", "none"):
        raise ValueError(f"scaling must be 'block', 'none' or None, got {scaling!r}")
    methods = ("nitsche", "penalty", "flux", "none", *_CONSTRAINED)
    if enrichment_dirichlet not in methods:
        raise ValueError(
            f"enrichment_dirichlet must be one of {methods}, got {enrichment_dirichlet!r}"
        )
    if not isinstance(W, EnrichedSpace):
        raise TypeError("W must be a dolfinx_meshfree.EnrichedSpace (wrap V with it).")
    if transformation not in ("boundary", "full"):
        raise ValueError(f"transformation must be 'boundary' or 'full', got {transformation!r}")
    if enrichment_dirichlet == "singular_kernel" and not any(
        e.singular_facets is not None for e in W.enrichments
    ):
        raise ValueError(
            "enrichment_dirichlet='singular_kernel' needs a space whose RK functions have "
            "singular boundary kernels: build it with MeshfreeSpace(..., "
            "singular_facets=<the Dirichlet facets>)."
        )


class LinearProblem:
    """Solve a(u, v) = L(v) on an enriched space with PETSc.

    The FE-FE block of the matrix is dolfinx's own; ``bcs`` are ordinary ``fem.dirichletbc``
    objects on FE dofs of ``W.V``; the solver is configured by PETSc options under
    ``petsc_options_prefix`` exactly as in :class:`dolfinx.fem.petsc.LinearProblem`.

    Args:
        a: Bilinear form written for ``W.V``.
        L: Linear form written for ``W.V``.
        W: The enriched space.
        bcs: Dirichlet conditions on FE dofs.
        petsc_options_prefix: Options prefix of the KSP, matrix and vectors (required, as in
            dolfinx 0.11).
        petsc_options: Options set under the prefix (e.g. ``{"ksp_type": "preonly",
            "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}``).
        dirichlet_values: Optional exact Dirichlet data per bc, callables x (3, n) -> values,
            used by the Nitsche term of the enrichment on Gamma_D. Default (and for None
            entries): the data :func:`dolfinx_meshfree.dirichletbc` recorded, else the bc's own
            values (g itself for degree >= 2), recovered along straight edges for a 2D P1 bc
            (:mod:`~.assembly.dirichlet`: optimal rates either way).
        dirichlet_recovery: Recover the data of P1 bcs along straight edges (default True);
            False uses the P1 interpolant (with a warning where it caps the rates).
        nitsche_penalty: Dimensionless Nitsche penalty (see :mod:`~.assembly.nitsche`).
        enrichment_dirichlet: How the enrichment meets Γ_D: ``"nitsche"`` (default, optimal
            rates), ``"penalty"`` (α ∫ (u - g)·v, seed eqs. 62–66, α = ``penalty``), ``"flux"``
            (boundary flux term only: the consistent weak form of an FE layer), ``"none"``
            (plain weak form: only the FE nodes carry the data), ``"lagrange"`` (Lagrange
            multipliers, eqs. 52–61, space ``multipliers``), ``"transformation"`` (eqs. 67–72,
            u(x_I) = g(x_I) at the particles on Γ_D) or ``"singular_kernel"`` (eqs. 73–74: the
            same nodal conditions on a space built with ``singular_facets``, where they read
            d_I = g(x_I)). The last three solve a saddle-point system
            (:mod:`dolfinx_meshfree.boundary.multipliers`); use a direct solver (MUMPS) for them.
        penalty: α of the penalty method.
        multipliers: Multiplier space of ``"lagrange"`` (default: constants on a lattice of
            twice the finest particle spacing).
        transformation: ``"boundary"`` or ``"full"`` transformation (same solution; ``"full"``
            also fills :attr:`nodal_values` for every particle).
        form_compiler_options: Passed to dolfinx.
        jit_options: Passed to dolfinx.
        scaling: ``"block"``: solve with Béchet's block scaling of the enrichment dofs
            (:mod:`~.assembly.scaling`), ``"none"``: solve A x = b as assembled. Default:
            what the enrichments ask for (``default_scaling``, or ``direct_scaling`` with a
            direct solver): block scaling for node-attached enrichments, except cracks
            factored directly (the same K unscaled).
        spd: The system is symmetric positive definite: the operator (also the block-scaled
            one) is flagged ``MAT_SPD``, so that ``pc_type cholesky`` with MUMPS factors
            without pivoting (SYM = 1; measured on an X-FEM crack system of 33.6k dofs: 0.11 s
            against 0.19-0.20 s for LU); without a solver in the options, MUMPS Cholesky is
            the default then. A matrix that is not SPD then gives a wrong factorisation, which
            the residual check of the solve reports.
    """

    def __init__(
        self,
        a: ufl.Form,
        L: ufl.Form,
        W: EnrichedSpace,
        bcs: Sequence[fem.DirichletBC] = (),
        petsc_options_prefix: str = "dmf_",
        petsc_options: dict | None = None,
        dirichlet_values: Sequence[Callable | None] | None = None,
        nitsche_penalty: float = 50.0,
        penalty: float = 1e6,
        enrichment_dirichlet: str = "nitsche",
        form_compiler_options: dict | None = None,
        jit_options: dict | None = None,
        scaling: str | None = None,
        multipliers: MultiplierSpace | None = None,
        transformation: str = "boundary",
        dirichlet_recovery: bool = True,
        spd: bool = False,
    ):
        _check_arguments(W, scaling, enrichment_dirichlet, transformation)
        if W.mesh.comm.size > 1:
            # the PETSc objects of problems the cyclic garbage collector freed (``__del__``),
            # destroyed collectively here, where every rank is
            PETSc.garbage_cleanup(W.mesh.comm)
        self.W = W
        self.spd = bool(spd)
        self.method = enrichment_dirichlet
        self.transformation = transformation
        self.multiplier_space = multipliers
        constrained = enrichment_dirichlet in _CONSTRAINED
        nitsche = NitscheData(
            gamma=nitsche_penalty, values=dirichlet_values,
            enabled=enrichment_dirichlet != "none" and not constrained,
            method=enrichment_dirichlet if enrichment_dirichlet != "none" else "nitsche",
            alpha=penalty, recovery=dirichlet_recovery,
        )
        self.assembler = EnrichedAssembler(
            W, a, L, bcs, nitsche, form_compiler_options=form_compiler_options,
            jit_options=jit_options,
        )
        self._A = self.assembler.create_matrix()
        if self.spd:
            self._A.setOption(PETSc.Mat.Option.SPD, True)
        self._b = W.layout.create_vector()
        self._x = W.layout.create_vector()
        self.u = EnrichedFunction(W)
        self._constraints: Constraints | None = None
        self._K: PETSc.Mat | None = None
        self.multiplier: np.ndarray | None = None
        self.nodal_values: np.ndarray | None = None
        self._T: PETSc.Mat | None = None
        self._As: PETSc.Mat | None = None
        self._rhs: PETSc.Vec | None = None
        self._y: PETSc.Vec | None = None
        self.timings: dict[str, float] = {}
        self._ksp = PETSc.KSP().create(W.mesh.comm)
        self._ksp.setOperators(self._A)
        self._prefix = petsc_options_prefix
        self._ksp.setOptionsPrefix(petsc_options_prefix)
        self._A.setOptionsPrefix(petsc_options_prefix)
        self._b.setOptionsPrefix(petsc_options_prefix)
        # saddle-point systems keep MUMPS's ordering (solve_checks.set_options)
        tdim = None if constrained else W.mesh.topology.dim
        self._option_keys = set_options(petsc_options_prefix, petsc_options, tdim, self.spd)
        self._ksp.setFromOptions()
        self._A.setFromOptions()
        self._b.setFromOptions()
        pc = self._ksp.getPC()
        if scaling is None:  # what the enrichments ask for, with this kind of solver
            direct = self._ksp.getType() == "preonly" and pc.getType() in ("lu", "cholesky")
            block = any((e.direct_scaling if direct and e.direct_scaling else e.default_scaling)
                        == "block" for e in W.enrichments)
            scaling = "block" if block else "none"
        self.scaling = "none" if constrained else scaling
        if pc.getType() == "fieldsplit":
            fe, en = W.layout.index_sets()
            pc.setFieldSplitIS(("fe", fe), ("enr", en))
            destroy(fe, en)

    def __del__(self):
        """Destroy the PETSc objects held here (see :func:`_collective_now`), drop the options."""
        try:
            if _collective_now(self.W.mesh.comm):
                destroy(self._ksp, self._A, self._b, self._x, self._T, self._As, self._K,
                        self._rhs, self._y)
            release_options(self._option_keys)
        except Exception:
            pass

    @property
    def A(self) -> PETSc.Mat:
        """The system matrix."""
        return self._A

    @property
    def b(self) -> PETSc.Vec:
        """The right-hand side."""
        return self._b

    @property
    def x(self) -> PETSc.Vec:
        """The solution vector (monolithic layout)."""
        return self._x

    @property
    def solver(self) -> PETSc.KSP:
        """The PETSc KSP."""
        return self._ksp

    def assemble(self) -> None:
        """Assemble A and b (done by :meth:`solve`)."""
        self.assembler.assemble_system(self._A, self._b)

    def _scaled_system(self):
        """T and T^T A T for the block scaling (rebuilt at every assembly)."""
        lay = self.W.layout
        return block_scaled_system(self._A, lay.offset, lay.n_fe_owned, self.W.owned_dof_groups())

    @property
    def operator(self) -> PETSc.Mat:
        """The matrix the KSP solves with (T^T A T with block scaling, else A)."""
        return self._ksp.getOperators()[0]

    def condition_number(self) -> float:
        """Condition estimate of the solved operator (see :func:`scaling.condition_estimate`)."""
        return condition_estimate(self.operator)

    def solve(self) -> EnrichedFunction:
        """Assemble, solve, and return the enriched solution.

        The wall times of the two phases are kept in ``timings`` (``"assembly"``, ``"solve"``,
        seconds, this rank).
        """
        t0 = time.perf_counter()
        self.assemble()
        t1 = time.perf_counter()
        self._x.set(0.0)
        if self.scaling == "block":
            destroy(self._T, self._As)
            T, As = self._scaled_system()
            self._T, self._As = T, As
            if self.spd:  # T^T A T is SPD with A
                As.setOption(PETSc.Mat.Option.SPD, True)
            self._ksp.setOperators(As)
            # (again after the new operator: else its factor gets no options prefix, and
            # MUMPS none of the problem's options, e.g. the 2D ordering: measured on the P2
            # Bouchard plate, METIS chosen by MUMPS did 1.9x the flops of AMD)
            self._ksp.setFromOptions()
            bs = self._b.duplicate()
            T.multTranspose(self._b, bs)
            y = self._x.duplicate()
            checked_solve(self._ksp, As, bs, y)
            T.mult(y, self._x)
            destroy(bs, y)
        elif self.method in _CONSTRAINED:
            self._solve_constrained()
        else:
            checked_solve(self._ksp, self._A, self._b, self._x)
        reason = self._ksp.getConvergedReason()
        if reason < 0:
            raise RuntimeError(
                f"The PETSc solver (prefix {self._prefix!r}) diverged with reason {reason}; "
                "check the options, or try a direct solver (pc_type lu, mumps)."
            )
        self._x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self.u.set_from_system(self._x)
        self.timings = {"assembly": t1 - t0, "solve": time.perf_counter() - t1}
        if not np.all(np.isfinite(self.u.fe.x.array)):
            raise FloatingPointError("The solution contains non-finite values.")
        if self.method in _CONSTRAINED and self.transformation == "full":
            self._fill_nodal_values()
        return self.u

    # -- constrained methods (Lagrange multipliers, transformation, singular kernel) ------------
    @property
    def constraints(self) -> Constraints:
        """The constraint rows of a constrained method (built on first use)."""
        if self._constraints is None:
            if self.method == "lagrange":
                space = self.multiplier_space
                if space is None:
                    space = MultiplierSpace(spacing=2.0 * self._particle_spacing())
                    self.multiplier_space = space
                self._constraints = lagrange_constraints(self.assembler, space)
            else:
                self._constraints = collocation_constraints(self.assembler)
        return self._constraints

    def _particle_spacing(self) -> float:
        comm = self.W.mesh.comm
        h = np.inf
        for e in self.W.enrichments:
            p = e.particles
            if p is not None and len(p.spacing):
                h = min(h, float(np.min(p.spacing)))
        h = comm.allreduce(h, op=MPI.MIN)
        if not np.isfinite(h):
            raise ValueError("No particle spacing found: give multipliers=MultiplierSpace(...).")
        return h

    def _solve_constrained(self) -> None:
        """Solve [[A, B^T], [B, 0]] [d; λ] = [b; q] (seed eq. 55) with the problem's KSP."""
        C = self.constraints
        K, rhs, n_sys = saddle_point_system(self._A, self._b, C, self.W.layout)
        destroy(self._K, self._rhs, self._y)
        self._K, self._rhs = K, rhs
        K.setOptionsPrefix(self._prefix)
        self._ksp.setOperators(K)
        self._ksp.setFromOptions()
        y = self._y = K.createVecRight()
        check_finite_system(K, rhs)
        F = solve_direct(self._ksp, rhs, y)
        null_pivots = F.getMumpsInfog(28) if F is not None else 0
        destroy(F)
        rel = relative_residual(K, y, rhs)
        bad = not rel <= (1e-6 if self._ksp.getType() == "preonly"
                          else ITERATIVE_RESIDUAL_FACTOR * self._ksp.getTolerances()[0])
        if self._ksp.getConvergedReason() < 0 or null_pivots > 0 or bad:
            raise RuntimeError(
                f"The saddle-point system of enrichment_dirichlet={self.method!r} could not be "
                f"solved (PETSc reason {self._ksp.getConvergedReason()}, {null_pivots} null "
                f"pivots, relative residual {rel:.1e}): it is singular when "
                "the constraints are linearly dependent on the RK trace — for 'lagrange' the "
                "multiplier space is too rich for the particles (inf-sup): use a coarser "
                "MultiplierSpace(spacing=...) (>= 2 particle spacings is stable); for the nodal "
                "methods check for duplicate boundary particles. Use a direct solver (MUMPS)."
            )
        arr = y.getArray(readonly=True)
        with self._x.localForm() as xl:
            xl.array[:n_sys] = arr[:n_sys]
        self.multiplier = arr[n_sys:].copy()

    def _fill_nodal_values(self) -> None:
        """u^h at every owned particle of the space (the unknowns of the full transformation)."""
        pts = [e.dof_coordinates()[: e.index_map.size_local] for e in self.W.enrichments
               if e.dof_coordinates() is not None]
        x = np.concatenate(pts) if pts else np.zeros((0, self.W.mesh.geometry.dim))
        self.nodal_points = x
        self.nodal_values = self.u.eval(x)
