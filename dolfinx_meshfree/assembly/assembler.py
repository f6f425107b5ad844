r"""Assembly of the user's UFL forms on an enriched space into one PETSc system.

The FE-FE block is assembled by dolfinx itself, in place, into the leading block of a monolithic
AIJ matrix (so it is dolfinx's matrix, Dirichlet rows and columns included). The blocks that
involve enrichment functions come from the *same* forms: the integrand is written pointwise as

.. math::
    a(u, v) = \int \eta(v)^T D(x)\,\xi(u)\,dx,\qquad \xi = (u, \nabla u),

with D evaluated by ``dolfinx.fem.Expression`` at the enriched quadrature points
(:mod:`~.assembly.forms`), and contracted with the tabulated FE and enrichment functions
in batched numpy (one matmul per block and batch of cells, :mod:`~.assembly.cells`).

Dirichlet data. ``fem.dirichletbc`` acts on FE dofs unchanged (the hierarchical enrichment
vanishes at FE nodes, seed eq. 77); the enrichment gets a Nitsche term on :math:`\Gamma_D`
(:mod:`~.assembly.nitsche`). The pattern and the insertion are in :mod:`~.assembly.petsc`,
the VCI corrections in :mod:`~.assembly.vci`. The assembler keeps the steps as thin methods
(``benchmarks/bench_assembly.py`` times them on the instance, :mod:`~.boundary.multipliers`
reuses them).
"""

from __future__ import annotations

from collections.abc import Sequence

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import numpy.typing as npt

import basix
import ufl
from dolfinx import fem

from ..collective import raised_together
from ..quadrature.rules import boundary_facet_rule
from ..space.enriched_space import EnrichedSpace
from . import cells as _cells
from . import coo as _coo
from . import petsc as _petsc
from .cut_facets import (
    cut_facet_group,
    exterior_mask,
    facet_lattice,
    split_facets,
    whole_facets,
)
from .dirichlet import boundary_data
from .forms import memoized, pointwise_bilinear, pointwise_linear
from .ghost_penalty import ghost_penalty
from .nitsche import (
    NitscheData,
    dirichlet_facets,
    dirichlet_values,
    facet_reference_points,
    neumann_components,
    nitsche_blocks,
)
from .restrict import restricted_form
from .vci import VciCorrection, vci_corrections

__all__ = ["EnrichedAssembler", "NitscheData"]


class EnrichedAssembler:
    """Assemble ``a`` and ``L`` on an :class:`EnrichedSpace` into PETSc objects.

    Args:
        W: Enriched space.
        a: Bilinear UFL form on ``W.V`` (test and trial from ``W.V``).
        L: Linear UFL form on ``W.V``.
        bcs: dolfinx Dirichlet conditions on FE dofs of ``W.V``.
        nitsche: Options of the Dirichlet treatment of the enrichment.
        form_compiler_options: Passed to :func:`dolfinx.fem.form`.
        jit_options: Passed to :func:`dolfinx.fem.form`.
        operator_degree: Degree of the Lagrange interpolation of D at per-cell quadrature
            points (cut cells); see :func:`~.assembly.cells.operator_at`.
    """

    def __init__(
        self,
        W: EnrichedSpace,
        a: ufl.Form,
        L: ufl.Form,
        bcs: Sequence[fem.DirichletBC] = (),
        nitsche: NitscheData | None = None,
        form_compiler_options: dict | None = None,
        jit_options: dict | None = None,
        operator_degree: int = 2,
    ):
        self.W = W
        self.V = W.V
        self.user_bcs = list(bcs)
        # FE dofs the space itself fixes to zero (the interior of a meshfree region)
        self.bcs = self.user_bcs + list(W.fe_constraints())
        self.nitsche = nitsche if nitsche is not None else NitscheData()
        self._pa = pointwise_bilinear(a, self.V)
        self._pl = pointwise_linear(L, self.V)
        opts = (repr(form_compiler_options), repr(jit_options))
        # cells the plugin integrates itself (cut) or not at all (void): dolfinx skips them
        drop = np.union1d(W.replaced_cells, W.void_cells).astype(np.int32)
        # and the exterior facets a level set or a crack splits (the plugin integrates pieces)
        keep = whole_facets(W) if W.cuts_facets else None
        mask = exterior_mask(W, keep)
        split = 0 if mask is None else int((~mask).sum())
        if self.V.mesh.comm.allreduce(len(drop) + split, op=MPI.SUM):
            # the same key on every rank: a cache hit on some ranks only would hang fem.form
            key = hash((drop.tobytes(), b"" if mask is None else np.packbits(mask).tobytes()))
            opts = (*opts, hash(tuple(self.V.mesh.comm.allgather(key))))

            def restrict(f):
                return restricted_form(f, self.V.mesh, drop, keep)
        else:
            def restrict(f):
                return f
        # the ghost penalty of cut void cells joins dolfinx's FE form (it is FE-FE only)
        self._gp = ghost_penalty(W, self._pa, W.quadrature.points)
        gp_key = opts if self._gp is None else (*opts, self._gp.key)

        def fe_a():
            f = restrict(a)
            return f if self._gp is None else f + self._gp.form

        self.a = memoized("form", a, self.V, lambda: fem.form(
            fe_a(), form_compiler_options=form_compiler_options, jit_options=jit_options),
            gp_key)
        self.L = memoized("form", L, self.V, lambda: fem.form(
            restrict(L), form_compiler_options=form_compiler_options, jit_options=jit_options),
            opts)
        self.layout = W.layout
        bs = W.bs
        im = self.V.dofmap.index_map
        self._nfl = (im.size_local + im.num_ghosts) * bs
        self._bc_mask = np.zeros(self._nfl, dtype=bool)
        self._g = np.zeros(self._nfl)
        self._bc_index = -np.ones(self._nfl, dtype=np.int64)  # first user bc of a dof
        for i, bc in enumerate(self.bcs):
            dofs = bc.dof_indices()[0]
            self._bc_mask[dofs] = True
            if i < len(self.user_bcs):
                self._bc_index[dofs] = np.where(self._bc_index[dofs] < 0, i, self._bc_index[dofs])
            bc.set(self._g)
        # the user's values alone (the space's zeros may share their dofs: pure RK) for Γ_D data
        self._g_user = np.zeros(self._nfl)
        for bc in self.user_bcs:
            bc.set(self._g_user)
        self._pivot_mask = np.zeros((W.im_enr.size_local + W.im_enr.num_ghosts) * bs, dtype=bool)
        if W.null_space is not None:
            self._pivot_mask[W.null_space.pivots_local] = True
        self._pivot_mask[W.void_dofs] = True
        self._gamma_d = dirichlet_facets(self.V, W, self.user_bcs, self._bc_index)
        self._nitsche_facets = self._find_nitsche_facets() if self.nitsche.enabled else None
        order = max((e.order or 1 for e in W.enrichments), default=1)  # None: not polynomial
        self._data = boundary_data(self.V, self.user_bcs, self.nitsche.values, order,
                                   self._touches, recovery=self.nitsche.recovery)
        self._vci: VciCorrection | None = None
        msh = self.V.mesh
        self._facet_rule = boundary_facet_rule(msh.topology.cell_name())
        self._facet_X = facet_reference_points(msh, self._facet_rule.points)
        self._facet_lattice = facet_lattice(msh, operator_degree)
        self._lattice = basix.create_element(
            basix.ElementFamily.P, msh.basix_cell(), operator_degree,
            basix.LagrangeVariant.equispaced,
        )
        # compile every pointwise Expression on every rank (JIT compilation is collective)
        nitsche_X = self._facet_X if self.nitsche.enabled and self.user_bcs else []
        _cells.compile_expressions(self._pa, self._pl, W.quadrature.points, self._lattice.points,
                                   nitsche_X, self._facet_rule.points,
                                   self._facet_lattice.points if W.cuts_facets else None)

    # -- index helpers ---------------------------------------------------------------------
    def _fe_dofs(self, cells: npt.NDArray[np.int32]) -> npt.NDArray[np.int64]:
        """Unrolled local FE dofs (nc, ndofs*bs) in the order k*bs + c."""
        return _petsc.fe_dofs(self.V, self.W.bs, cells)

    def _enr_dofs(self, edofs: npt.NDArray[np.int32]) -> npt.NDArray[np.int64]:
        """Unrolled local enrichment dofs (nc, k*bs), -1 for padding."""
        return _petsc.enr_dofs(self.W.bs, edofs)

    def _to_local(self, fe: npt.NDArray | None, en: npt.NDArray | None) -> npt.NDArray[np.int32]:
        return _petsc.to_local(self.layout, fe, en)

    def _pivot_local(self) -> npt.NDArray[np.int32]:
        return _petsc.pivot_local(self.W, self.layout)

    def _touches(self, i: int) -> bool:
        """Whether Γ_D facets of bc ``i`` bound enriched cells on some rank (collective)."""
        found = self._gamma_d is not None and bool((self._gamma_d[1] == i).any())
        return self.V.mesh.comm.allreduce(found, op=MPI.LOR)

    def _find_nitsche_facets(self):
        """Exterior facets of enriched cells whose closure dofs are Dirichlet, per component."""
        found = self._gamma_d
        if found is None:
            return None
        facets, self._nitsche_bc = found  # bc of each facet and component
        return facets

    # -- element kernels (module functions of cells.py; methods for timing and reuse) -------
    def _tables(self, cells, X):
        """ξ-tables of FE and enrichment functions and enrichment dofs on ``cells`` at ``X``."""
        SF, SE, edofs = self._scalar_tables(cells, X)
        return _cells.xi_tables(self.W.bs, SF), _cells.xi_tables(self.W.bs, SE), edofs

    def _scalar_tables(self, cells, X, projection=None):
        """Scalar tables S = [N; ∇N] (nc, nq, 1+gdim, n) of FE and enrichment functions."""
        return _cells.scalar_tables(self.V, self.W, cells, X, projection)

    def _blocked_matrix(self, S_test, D, S_trial, w=None):
        return _cells.blocked_matrix(self.W.bs, S_test, D, S_trial, w)

    def _blocked_vector(self, S_test, lv):
        return _cells.blocked_vector(self.W.bs, S_test, lv)

    def _bilinear_blocks(self, blk, XiF, XiE, D, ff: bool = False):
        _cells.bilinear_blocks(blk, XiF, XiE, D, ff)

    def _operator(self, P, grp, cells, X, exact=False):
        """D (or l) at reference points (see :func:`~.assembly.cells.operator_at`)."""
        return _cells.operator_at(P, grp, cells, X, self._lattice, exact)

    def _facet_points(self, cells, lf):
        return _cells.facet_points(self.V.mesh, self._facet_rule, cells, lf)

    def _nitsche_values(self, cells, X, x, which):
        """Dirichlet data at facet points (see :func:`~.assembly.nitsche.dirichlet_values`)."""
        g_fe = self._g_user[self._fe_dofs(cells)]
        return dirichlet_values(self.V, self.W.bs, g_fe, self._data, cells, X, x, which)

    def _vci_xi(self):
        r"""VCI corrections :math:`\xi_I` and particle positions (computed once, collective).

        See :func:`~.assembly.vci.vci_corrections`.
        """
        if self._vci is None:
            self._vci = vci_corrections(self.W, self.V.mesh, self._facet_rule)
        return self._vci.xi, self._vci.xd

    def _vci_test_tables(self, SE, edofs, x):
        """Test tables with the VCI-corrected gradients; ``x`` the physical points."""
        self._vci_xi()
        return self._vci.test_tables(SE, edofs, x)

    # -- matrix and vector ------------------------------------------------------------------
    def create_matrix(self) -> PETSc.Mat:
        """Monolithic AIJ matrix preallocated for FE and enrichment couplings (COO, local)."""
        extra = None if self._gp is None else (self._gp.rows, self._gp.cols)
        return _petsc.create_matrix(self.V, self.W, self.layout, self._pivot_local(), extra)

    def assemble_system(
        self, A: PETSc.Mat | None = None, b: PETSc.Vec | None = None
    ) -> tuple[PETSc.Mat, PETSc.Vec]:
        """Assemble matrix and right-hand side in one pass over the enriched cells."""
        if A is None:
            A = self.create_matrix()
        if b is None:
            b = self.layout.create_vector()
        loc = np.zeros(len(self.layout.local_to_global))
        sink = _coo.coo_values(A)
        with self._local_phase("assembling the enriched system"):
            if sink is None:
                self._fe_matrix_begin(A)
            for blk in self._element_blocks(matrix=True, vector=True):
                self._insert(A if sink is None else sink, blk)
                self._accumulate(loc, blk)
        self._fe_matrix_finish(A, sink)
        self._finish_vector(b, loc)
        return A, b

    def assemble_matrix(self, A: PETSc.Mat | None = None) -> PETSc.Mat:
        """Assemble the enriched matrix (FE block by dolfinx, enrichment blocks here)."""
        if A is None:
            A = self.create_matrix()
        sink = _coo.coo_values(A)
        with self._local_phase("assembling the enriched matrix"):
            if sink is None:
                self._fe_matrix_begin(A)
            for blk in self._element_blocks(matrix=True, vector=False):
                self._insert(A if sink is None else sink, blk)
        self._fe_matrix_finish(A, sink)
        return A

    def assemble_vector(self, b: PETSc.Vec | None = None) -> PETSc.Vec:
        """Assemble the right-hand side, with lifting of the FE Dirichlet values into all rows.

        The lifting needs the coupling blocks, so this recomputes them; use
        :meth:`assemble_system` to get both in one pass.
        """
        if b is None:
            b = self.layout.create_vector()
        loc = np.zeros(len(self.layout.local_to_global))
        with self._local_phase("assembling the enriched vector"):
            for blk in self._element_blocks(matrix=True, vector=True):
                self._accumulate(loc, blk)
        self._finish_vector(b, loc)
        return b

    def _local_phase(self, what: str):
        """The element loop, its errors raised on every rank (:mod:`..collective`).

        The lazily collective VCI corrections are computed before it.
        """
        if self.W.vci:
            self._vci_xi()
        return raised_together(self.V.mesh.comm, what)

    def _fe_matrix_begin(self, A: PETSc.Mat, zero: bool = True) -> None:
        self._isfe = _petsc.fe_matrix_begin(A, self.layout, self.a, self.bcs, zero)

    def _fe_matrix_finish(self, A: PETSc.Mat, sink: _coo.COOValues | None) -> None:
        """The plugin's summed values (collective) then dolfinx's FE block, diagonals, assembly.

        With ``sink`` (:mod:`.coo`), the values replace A's in one call and dolfinx adds the
        FE block on top; without, the FE block went in before the element loop.
        """
        if sink is not None:
            sink.set_into(A)
            self._fe_matrix_begin(A, zero=False)
        self._fe_matrix_end(A)

    def _fe_matrix_end(self, A: PETSc.Mat) -> None:
        _petsc.fe_matrix_end(A, self._isfe, self.V, self.bcs, self.layout, self._pivot_local())
        self._isfe.destroy()
        self._isfe = None

    def _insert(self, A: PETSc.Mat, blk: dict) -> None:
        _petsc.insert(A, blk, self.layout, self._bc_mask, self._pivot_mask)

    def _accumulate(self, loc: npt.NDArray[np.float64], blk: dict) -> None:
        """Add a block's load and the lifting of FE Dirichlet values to the local vector."""
        _petsc.accumulate(loc, blk, self.layout, self._g, self._bc_mask, self._pivot_mask)

    def _finish_vector(self, b: PETSc.Vec, loc: npt.NDArray[np.float64]) -> None:
        """Reverse-scatter plugin contributions and add dolfinx's FE vector (with its BCs)."""
        _petsc.finish_vector(b, loc, self.layout, self.L, self.a, self.bcs, self._bc_mask,
                             self._pivot_local())

    # -- the element blocks ------------------------------------------------------------------
    def _element_blocks(self, matrix: bool, vector: bool):
        """Yield dicts of element blocks for every enriched integral (cells, ds, Nitsche)."""
        msh = self.V.mesh
        enr = np.setdiff1d(self.W.cells, self.W.void_cells).astype(np.int32)
        enriched = np.zeros(msh.topology.index_map(msh.topology.dim).size_local, dtype=bool)
        enriched[enr] = True
        # cell integrals of a and L: one tabulation per batch of cells, shared by all groups
        yield from _cells.cell_blocks(self, matrix, vector, enr)
        for kind, P in (("a", self._pa), ("L", self._pl)):
            if (kind == "a" and not matrix) or (kind == "L" and not vector):
                continue
            for grp in P.groups:
                if grp.integral_type == "exterior_facet":
                    c, lf = P.facets(grp)
                    whole, pieces = split_facets(self.W, c, lf)
                    keep = enriched[c] & whole
                    c_, l_ = c[keep], lf[keep]  # Γ_D components: the Nitsche term's flux
                    free = neumann_components(self._nitsche_facets, msh, c_, l_, self.W.bs)
                    yield from _cells.facet_group(self, kind, P, grp, c_, l_, free)
                    free = None if pieces is None else neumann_components(
                        self._nitsche_facets, msh, c[pieces[0]], lf[pieces[0]], self.W.bs)
                    yield from cut_facet_group(self, kind, P, grp, c, lf, pieces, free)
        if self._nitsche_facets is not None:
            yield from nitsche_blocks(self, matrix, vector)
