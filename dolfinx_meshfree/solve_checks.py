"""The solve: PETSc options with MUMPS defaults, null-pivot detection, residual checks."""

from __future__ import annotations

import warnings
from collections import Counter

from petsc4py import PETSc

import numpy as np

__all__ = [
    "DEFAULT_SOLVER",
    "ITERATIVE_RESIDUAL_FACTOR",
    "MUMPS_ORDERING_2D",
    "MUMPS_WORKSPACE_ERRORS",
    "check_direct_solve",
    "check_finite_system",
    "check_iterative_solve",
    "checked_solve",
    "mumps_null_pivot_detection",
    "relative_residual",
    "release_options",
    "set_options",
    "solve_direct",
]

#: Full option keys put into PETSc's database by live problems, with how many hold each: a
#: key is removed when the last problem holding it goes (two problems with one prefix alive at
#: once, e.g. CrackGrowth's LU retry after a failed Cholesky, lost the MUMPS ordering of the
#: second when the first went: it factored with MUMPS's default and broke down, measured).
_HELD: Counter = Counter()

#: MUMPS ordering (ICNTL(7)) set on 2D meshes unless the options choose one: 0, approximate
#: minimum degree. MUMPS's own choice there is METIS, whose ordering time dominates the
#: factorisation (measured in this PETSc 3.25 wheel, ``benchmarks/bench_ordering.py``, METIS /
#: AMD solve time: P1 + quadratic RK 4.8k-19k dofs 1.75-2.2x, dolfinx P2 40k dofs 3.0-3.8x,
#: on one and two ranks). On 3D meshes MUMPS's choice stays (plain P1: AMD 2x slower there).
MUMPS_ORDERING_2D = 0

#: The solver of a problem whose options choose none (neither ``ksp_type`` nor ``pc_type``):
#: MUMPS's LU. PETSc's own default, GMRES with ILU(0) (what dolfinx's ``LinearProblem`` gets
#: without options), stops on enriched systems at a wrong solution: measured on P1 + quadratic
#: RK (n = 32, particles at h / 2): converged (rtol) after 1 iteration with a true relative
#: residual of 1.0 and an L2 error of 0.74, against 2.2e-6 with MUMPS.
DEFAULT_SOLVER = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}

#: An iterative solve that reports convergence with a true relative residual |b - A x| / |b|
#: above ITERATIVE_RESIDUAL_FACTOR x rtol is an error (:func:`check_iterative_solve`).
ITERATIVE_RESIDUAL_FACTOR = 100.0


def set_options(prefix: str, options: dict | None, tdim: int | None,
                spd: bool = False) -> list[str]:
    """Put ``options`` under ``prefix`` into PETSc's database, with the plugin's MUMPS default.

    Options that choose no solver (no ``ksp_type`` or ``pc_type``, here or in the database
    under the prefix) get :data:`DEFAULT_SOLVER`, MUMPS's LU (Cholesky with ``spd``), instead
    of PETSc's GMRES + ILU(0).
    On a 2D mesh (``tdim`` 2) MUMPS's ordering ICNTL(7) is set to :data:`MUMPS_ORDERING_2D`
    unless ``options`` or the database (with or without the prefix) set
    ``mat_mumps_icntl_7``; it acts only when MUMPS factors the system. ``tdim`` None: no
    default (the saddle-point systems of the constrained Dirichlet methods: with AMD their
    serial and 2-rank solutions agreed to 3.2e-12 instead of 6e-13, measured).

    Returns:
        The full keys set, to be given back with :func:`release_options` when the problem is
        destroyed (dolfinx removes its keys then; here the last problem holding a key does).
    """
    opts = PETSc.Options()
    options = dict(options or {})

    def user(key: str) -> bool:  # set in the database by the user (not by a live problem)
        return opts.hasName(prefix + key) and not _HELD[prefix + key]

    if not any(k in options or user(k) for k in ("ksp_type", "pc_type")):
        options = {**DEFAULT_SOLVER, **({"pc_type": "cholesky"} if spd else {}), **options}
    key = "mat_mumps_icntl_7"
    if tdim == 2 and key not in options and not (opts.hasName(key) or user(key)):
        options[key] = MUMPS_ORDERING_2D
    opts.prefixPush(prefix)
    for k, v in options.items():
        opts[k] = v
    opts.prefixPop()
    keys = [prefix + k for k in options]
    _HELD.update(keys)
    return keys


def release_options(keys: list[str]) -> None:
    """Give back the keys of :func:`set_options`: each leaves the database with its last holder."""
    opts = PETSc.Options()
    for k in keys:
        _HELD[k] -= 1
        if _HELD[k] <= 0:
            del _HELD[k]
            opts.delValue(k)


def mumps_null_pivot_detection(ksp: PETSc.KSP) -> PETSc.Mat | None:
    """Ask MUMPS (if it is the factorisation) to detect null pivots (ICNTL(24)).

    Without it, parallel MUMPS factors a singular saddle-point matrix silently.
    """
    pc = ksp.getPC()
    if ksp.getType() != "preonly" or pc.getType() not in ("lu", "cholesky"):
        return None
    if pc.getFactorSolverType() != "mumps":
        return None
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    F.setMumpsIcntl(24, 1)
    return F


def check_direct_solve(
    ksp: PETSc.KSP, F: PETSc.Mat | None, A: PETSc.Mat, x: PETSc.Vec, b: PETSc.Vec
) -> None:
    """Check a direct solve: MUMPS null pivots (ICNTL 24) and the residual.

    A direct solver returns *something* for a singular matrix (parallel MUMPS does not
    even report the null pivot). A consistent singular system (residual at round-off:
    linearly dependent enrichment functions, whose null vectors are the zero function)
    only warns; an inconsistent one (a part of the body without Dirichlet data under
    load) raises.
    """
    if ksp.getType() != "preonly":
        return  # iterative solvers report through their converged reason
    info = F.getMumpsInfog(1) if F is not None else 0
    if info in MUMPS_WORKSPACE_ERRORS or info == -13:
        raise RuntimeError(
            f"The direct solve failed: MUMPS ran out of working space (INFOG(1) = {info}, "
            f"INFOG(2) = {F.getMumpsInfog(2)}; -13: a memory allocation failed), also with "
            f"the relaxation ICNTL(14) = {F.getMumpsIcntl(14)}. Give MUMPS more: the option "
            "mat_mumps_icntl_14 (percent over its estimate), or more memory or ranks.")
    nulls = F.getMumpsInfog(28) if F is not None else 0
    rel = relative_residual(A, x, b)
    if rel > 1e-6 or not np.isfinite(rel):
        raise RuntimeError(
            f"The direct solve failed: relative residual {rel:.1e} ({nulls} null pivots "
            "reported). The system matrix is singular or numerically singular: typically a "
            "part of the domain without Dirichlet data (a rigid piece cut off by a crack), "
            "enrichment functions without support on any integration point, or nearly "
            "dependent enrichment functions (e.g. too many plane-wave directions for the "
            "mesh: the condition number grows by orders of magnitude per direction added; "
            "or a geometric crack-tip zone many cells wide on P2: the P2 edge crack broke "
            "down with a radius of 16 cells, not with 8 or less). Check the bcs and the "
            "enrichments."
        )
    if nulls > 0:
        warnings.warn(
            f"The system matrix is singular (MUMPS: {nulls} null pivots) but consistent "
            f"(relative residual {rel:.1e}): linearly dependent functions; the solution "
            "is one of the equivalent ones.", RuntimeWarning, stacklevel=4,
        )


#: MUMPS errors (INFOG(1)) of a working space smaller than the factorisation needed, which
#: a larger relaxation ICNTL(14) of the analysis' estimate cures (MUMPS user's guide, "Error
#: diagnostics"): integer / real arrays too small for the factorisation (-8, -9), the solve
#: (-11, -14), the refinement (-12, -15), and communication buffers (-17, -20).
MUMPS_WORKSPACE_ERRORS = (-8, -9, -11, -12, -14, -15, -17, -20)


def solve_direct(ksp: PETSc.KSP, b: PETSc.Vec, x: PETSc.Vec) -> PETSc.Mat | None:
    """``ksp.solve(b, x)`` with MUMPS's null-pivot detection and enough working space.

    A MUMPS factorisation whose working space was estimated too small
    (:data:`MUMPS_WORKSPACE_ERRORS`; PETSc then returns an infinite solution without an error)
    is done again with twice the relaxation ICNTL(14), up to 4 times (measured: the default
    Cholesky of an X-FEM growth step, 1.5k dofs, failed with INFOG(1) = -9 on one partition of
    4 ranks and passed with ICNTL(14) = 40; INFOG(1) is the same on every rank).

    Returns:
        MUMPS's factor (the caller destroys it, see :func:`checked_solve`), or None.
    """
    F = mumps_null_pivot_detection(ksp)
    ksp.solve(b, x)
    for _ in range(4):
        if F is None or F.getMumpsInfog(1) not in MUMPS_WORKSPACE_ERRORS:
            break
        relax = 2 * max(F.getMumpsIcntl(14), 20)
        F.destroy()
        ops = ksp.getOperators()
        ksp.getPC().reset()  # (PETSc does not factor again a factor that failed: a new one)
        ksp.setOperators(*ops)
        F = mumps_null_pivot_detection(ksp)
        F.setMumpsIcntl(14, relax)
        ksp.solve(b, x)
    return F


def relative_residual(A: PETSc.Mat, x: PETSc.Vec, b: PETSc.Vec) -> float:
    """The true relative residual |b - A x| / |b| (collective)."""
    r = b.duplicate()
    A.mult(x, r)
    r.axpy(-1.0, b)
    rel = r.norm() / max(b.norm(), 1e-300)
    r.destroy()
    return rel


def check_finite_system(A: PETSc.Mat, b: PETSc.Vec) -> None:
    """Raise if the assembled matrix or right-hand side holds a NaN or an infinity.

    Else a direct solve reports a singular matrix and an iterative one a divergence: neither
    names the cause, a form that is not finite at some quadrature point.
    """
    for what, norm, form in ((
            "right-hand side", b.norm(), "the linear form L (or the Dirichlet data lifted "
            "into it)"), ("matrix", A.norm(PETSc.NormType.FROBENIUS), "the bilinear form a")):
        if not np.isfinite(norm):
            raise FloatingPointError(
                f"The assembled {what} holds NaN or infinite entries: {form} is not finite at "
                "some quadrature point (e.g. a log or a square root of a negative number, or a "
                "division by zero there; or a user enrichment function or its gradient that "
                "is not finite). Check the form's coefficients on the whole domain.")


def check_iterative_solve(ksp: PETSc.KSP, A: PETSc.Mat, x: PETSc.Vec, b: PETSc.Vec) -> float:
    """The true relative residual |b - A x| / |b| of an iterative solve, checked.

    Raises if the solver converged (by its own norm) to a residual far above its tolerance.

    An iterative method stops on its preconditioned residual: with a preconditioner that fails
    on the system (ILU(0) on enriched matrices, whose enrichment rows are nearly dependent) it
    reports convergence at a wrong solution (measured: reason 2 after 1 iteration, true
    relative residual 1.0; with block Jacobi + ILU(0) on 2 ranks 1.6e-3 for rtol 1e-5, and an
    L2 error 50x the direct solve's). The threshold is :data:`ITERATIVE_RESIDUAL_FACTOR` x rtol.
    """
    rel = relative_residual(A, x, b)
    tol = ITERATIVE_RESIDUAL_FACTOR * ksp.getTolerances()[0]
    if ksp.getConvergedReason() > 0 and not rel <= tol:
        raise RuntimeError(
            f"The iterative solver ({ksp.getType()} with pc {ksp.getPC().getType()}, prefix "
            f"{ksp.getOptionsPrefix()!r}) reported convergence after "
            f"{ksp.getIterationNumber()} iterations, but the true relative residual "
            f"|b - A x| / |b| is {rel:.1e} (> {tol:.0e}): the solution is wrong (the "
            "preconditioner fails on this system, or the KSP's norm does not see the "
            "residual, e.g. ksp_norm_type none). Use a direct solver: petsc_options="
            "{'ksp_type': 'preonly', 'pc_type': 'lu', 'pc_factor_mat_solver_type': 'mumps'} "
            "(the default when no solver is chosen).")
    return rel


def checked_solve(ksp: PETSc.KSP, A: PETSc.Mat, b: PETSc.Vec, x: PETSc.Vec) -> None:
    """Solve: :func:`check_finite_system`, :func:`solve_direct`, then the checks.

    The checks: :func:`check_direct_solve`, or :func:`check_iterative_solve` for a KSP that is
    not ``preonly``.

    Our reference to MUMPS' factor is destroyed at once: kept in a Python object that outlives
    the KSP it would be the factor's last reference, which petsc4py frees only in a collective
    ``garbage_cleanup`` (see :func:`~dolfinx_meshfree.assembly.petsc.destroy`).
    """
    check_finite_system(A, b)
    F = None
    try:
        F = solve_direct(ksp, b, x)
        if ksp.getType() == "preonly":
            check_direct_solve(ksp, F, A, x, b)
        else:
            check_iterative_solve(ksp, A, x, b)
    finally:
        if F is not None:
            F.destroy()
