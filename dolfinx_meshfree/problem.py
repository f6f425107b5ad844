"""Linear variational problems on enriched spaces, mirroring ``dolfinx.fem.petsc.LinearProblem``."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from petsc4py import PETSc

import numpy as np

import ufl
from dolfinx import fem

from .assemble import EnrichedAssembler, NitscheData
from .function import EnrichedFunction
from .scaling import block_scaling, condition_estimate
from .space import EnrichedSpace

__all__ = ["LinearProblem"]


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
        dirichlet_values: Optional exact Dirichlet data per bc, callables x (gdim, n) -> values,
            used by the Nitsche term of the enrichment on Gamma_D (default: the bc's values).
        nitsche_penalty: Dimensionless Nitsche penalty (see :mod:`dolfinx_meshfree.assemble`).
        enrichment_dirichlet: How the enrichment meets Γ_D: ``"nitsche"`` (default, optimal
            rates), ``"penalty"`` (α ∫ (u - g)·v, seed eqs. 62–66, α = ``penalty``), ``"flux"``
            (boundary flux term only: the consistent weak form of an FE layer) or ``"none"``
            (plain weak form: only the FE nodes carry the data).
        penalty: α of the penalty method.
        form_compiler_options: Passed to dolfinx.
        jit_options: Passed to dolfinx.
        scaling: ``"block"``: solve with Béchet's block scaling of the enrichment dofs
            (:mod:`dolfinx_meshfree.scaling`), ``"none"``: solve A x = b as assembled. Default:
            block scaling when node-attached (X-FEM) enrichments are present.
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
    ):
        if scaling not in (None, "block", "none"):
            raise ValueError(f"scaling must be 'block', 'none' or None, got {scaling!r}")
        methods = ("nitsche", "penalty", "flux", "none")
        if enrichment_dirichlet not in methods:
            raise ValueError(
                f"enrichment_dirichlet must be one of {methods}, got {enrichment_dirichlet!r}"
            )
        if not isinstance(W, EnrichedSpace):
            raise TypeError("W must be a dolfinx_meshfree.EnrichedSpace (wrap V with it).")
        self.W = W
        nitsche = NitscheData(
            gamma=nitsche_penalty, values=dirichlet_values,
            enabled=enrichment_dirichlet != "none",
            method=enrichment_dirichlet if enrichment_dirichlet != "none" else "nitsche",
            alpha=penalty,
        )
        self.assembler = EnrichedAssembler(
            W, a, L, bcs, nitsche, form_compiler_options=form_compiler_options,
            jit_options=jit_options,
        )
        self._A = self.assembler.create_matrix()
        self._b = W.layout.create_vector()
        self._x = W.layout.create_vector()
        self.u = EnrichedFunction(W)
        if scaling is None:
            scaling = "block" if any(hasattr(e, "nfun") for e in W.enrichments) else "none"
        self.scaling = scaling
        self._T = None
        self._ksp = PETSc.KSP().create(W.mesh.comm)
        self._ksp.setOperators(self._A)
        self._prefix = petsc_options_prefix
        self._ksp.setOptionsPrefix(petsc_options_prefix)
        self._A.setOptionsPrefix(petsc_options_prefix)
        self._b.setOptionsPrefix(petsc_options_prefix)
        opts = PETSc.Options()
        opts.prefixPush(petsc_options_prefix)
        for k, v in (petsc_options or {}).items():
            opts[k] = v
        opts.prefixPop()
        self._option_keys = [petsc_options_prefix + k for k in (petsc_options or {})]
        self._ksp.setFromOptions()
        self._A.setFromOptions()
        self._b.setFromOptions()
        pc = self._ksp.getPC()
        if pc.getType() == "fieldsplit":
            fe, en = W.layout.index_sets()
            pc.setFieldSplitIS(("fe", fe), ("enr", en))

    def __del__(self):
        """Remove this problem's options from the PETSc database (as dolfinx does)."""
        try:
            opts = PETSc.Options()
            for k in self._option_keys:
                opts.delValue(k)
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
        T = block_scaling(self._A, lay.offset, lay.n_fe_owned, self.W.owned_dof_groups())
        As = self._A.PtAP(T)
        return T, As

    @property
    def operator(self) -> PETSc.Mat:
        """The matrix the KSP solves with (T^T A T with block scaling, else A)."""
        return self._ksp.getOperators()[0]

    def condition_number(self) -> float:
        """Condition estimate of the solved operator (see :func:`scaling.condition_estimate`)."""
        return condition_estimate(self.operator)

    def solve(self) -> EnrichedFunction:
        """Assemble, solve, and return the enriched solution."""
        self.assemble()
        self._x.set(0.0)
        if self.scaling == "block":
            T, As = self._scaled_system()
            self._T = T
            self._ksp.setOperators(As)
            bs = self._b.duplicate()
            T.multTranspose(self._b, bs)
            y = self._x.duplicate()
            self._ksp.solve(bs, y)
            T.mult(y, self._x)
        else:
            self._ksp.solve(self._b, self._x)
        reason = self._ksp.getConvergedReason()
        if reason < 0:
            raise RuntimeError(
                f"The PETSc solver (prefix {self._prefix!r}) diverged with reason {reason}; "
                "check the options, or try a direct solver (pc_type lu, mumps)."
            )
        self._x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self.u.set_from_system(self._x)
        if not np.all(np.isfinite(self.u.fe.x.array)):
            raise FloatingPointError("The solution contains non-finite values.")
        return self.u
