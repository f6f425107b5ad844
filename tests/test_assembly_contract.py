"""The blocked contraction of enriched element matrices against a plain ξ-table einsum.

:func:`~dolfinx_meshfree.assembly.cells.blocked_matrix` takes shortcuts (ξ-rows of D that are
zero on the batch are left out, D = w(x) C with C constant on each cell is contracted over the
points first, a symmetric case is one product BᵀB that BLAS does as syrk, the output is
written in the unrolled layout directly); every shortcut must give
K[c] = Σ_q Ξ_testᵀ (w D) Ξ_trial to round-off, for scalar and vector spaces.
"""

from __future__ import annotations

import dolfinx_meshfree  # noqa: F401  (must precede dolfinx)

# isort: split

import numpy as np
import pytest

from dolfinx_meshfree.assembly.cells import blocked_matrix, xi_tables

TOL = 1e-13


def _reference(bs, S_test, D, S_trial, w):
    Dw = D if w is None else D * w[:, :, None, None]
    Xt, Xs = xi_tables(bs, S_test), xi_tables(bs, S_trial)
    return np.einsum("cqai,cqab,cqbj->cij", Xt, Dw, Xs)


def _check(bs, S_test, D, S_trial, w):
    K = blocked_matrix(bs, S_test, D, S_trial, w)
    ref = _reference(bs, S_test, D, S_trial, w)
    assert K.shape == ref.shape
    assert K.flags.c_contiguous
    assert np.abs(K - ref).max() <= TOL * np.abs(ref).max()


@pytest.mark.parametrize("gdim", [2, 3])
@pytest.mark.parametrize("bs", [1, 2, 3])
@pytest.mark.parametrize("kind", ["pointwise", "cellwise", "stiffness", "diagonal", "signed"])
@pytest.mark.parametrize("same", [True, False])
def test_blocked_matrix_matches_einsum(bs, gdim, kind, same):
    """Random tables, random non-symmetric D; D varying per point, constant per cell, with
    zero value rows and columns (a stiffness operator), or diagonal (Poisson: B = sqrt(D) S,
    K = BᵀB) with entries >= 0 or of both signs (no square root: the general path); test and
    trial the same object or not.
    """
    rng = np.random.default_rng(10 * bs + gdim)
    nc, nq, nt, ns = 5, 7, 6, 4
    nxi = bs * (1 + gdim)
    S_test = rng.standard_normal((nc, nq, 1 + gdim, nt))
    S_trial = S_test if same else rng.standard_normal((nc, nq, 1 + gdim, ns))
    if kind == "pointwise":
        D = rng.standard_normal((nc, nq, nxi, nxi))
    else:
        D = np.broadcast_to(rng.standard_normal((nc, 1, nxi, nxi)), (nc, nq, nxi, nxi)).copy()
    if kind == "stiffness":
        D[:, :, :bs, :] = 0.0
        D[:, :, :, :bs] = 0.0
    if kind in ("diagonal", "signed"):
        d = rng.random((nc, nq, nxi)) - (0.5 if kind == "signed" else 0.0)
        d[:, :, :bs] = 0.0  # no value rows: the range of rows left is a view
        D = np.einsum("cqa,ab->cqab", d, np.eye(nxi))
    w = rng.random((nc, nq))
    _check(bs, S_test, D, S_trial, w)
    _check(bs, S_test, D * w[:, :, None, None], S_trial, None)


@pytest.mark.parametrize("bs", [1, 2, 3])
def test_blocked_matrix_degenerate(bs):
    """A D that is zero everywhere, and a table without functions (a void cell's)."""
    rng = np.random.default_rng(bs)
    nc, nq, gdim = 3, 4, 2
    nxi = bs * (1 + gdim)
    S = rng.standard_normal((nc, nq, 1 + gdim, 5))
    w = rng.random((nc, nq))
    K = blocked_matrix(bs, S, np.zeros((nc, nq, nxi, nxi)), S, w)
    assert K.shape == (nc, 5 * bs, 5 * bs) and not K.any()
    E = np.zeros((nc, nq, 1 + gdim, 0))
    D = rng.standard_normal((nc, nq, nxi, nxi))
    assert blocked_matrix(bs, S, D, E, w).shape == (nc, 5 * bs, 0)
    assert blocked_matrix(bs, E, D, E, w).shape == (nc, 0, 0)


def _partial_cloud_problem(elasticity: bool, prefix: str):
    """The LinearProblem of P1 + quadratic RK on a partial jittered cloud with Dirichlet rows,
    null-space pivots and Nitsche blocks (the matrix-path tests below)."""
    from manufactured import dirichlet_square, u_el, u_exact

    import dolfinx_meshfree as dmf

    msh, V, a, L, _, bc = dirichlet_square(6, elasticity=elasticity)
    parts = dmf.sprinkle(msh, 1.0 / 6, where=lambda x: x[0] < 0.7, jitter=0.3, seed=2)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2)])
    return dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=prefix,
                             dirichlet_values=[u_el if elasticity else u_exact])


@pytest.mark.parametrize("elasticity", [False, True])
def test_coo_insertion_equals_petsc_insertion(elasticity):
    """The element matrices summed into the COO value array (compiled pass along the block
    pattern, assembly/coo.py; then into the matrix's own arrays, assembly/aij.py) give the
    matrix of PETSc's own
    per-element ``MatSetValuesLocal`` path, to round-off (the order of the sums differs), on
    a partial jittered cloud with Dirichlet rows, null-space pivots, Nitsche and ``ds``
    blocks; in serial and under ``mpiexec -n 2`` (ghost rows go to their owners); and with one
    rank unable to build the kernel, all ranks take the PETSc path (no hang)."""
    from mpi4py import MPI

    from dolfinx_meshfree.assembly import coo

    lp = _partial_cloud_problem(elasticity, "coo_")
    asm = lp.assembler
    A1 = asm.assemble_matrix()
    assert coo.coo_values(A1) is not None  # the compiled path
    A2 = asm.create_matrix()
    A2.setAttr("dmf_block_pattern", None)  # no pattern: PETSc's per-element path
    assert coo.coo_values(A2) is None
    asm.assemble_matrix(A2)
    A2.axpy(-1.0, A1)
    assert A2.norm() <= 1e-14 * A1.norm()
    # rank 0 without the compiled kernel (a failed build): every rank takes PETSc's path,
    # since MatSetValuesCOO is collective (no hang), with the same matrix
    saved = dict(coo._state)
    try:
        if MPI.COMM_WORLD.rank == 0:
            coo._state.update(lib=None, error=RuntimeError("no compiler"))
        A3 = asm.create_matrix()
        assert coo.coo_values(A3) is None
        asm.assemble_matrix(A3)
    finally:
        coo._state.update(saved)
    A3.axpy(-1.0, A1)
    assert A3.norm() <= 1e-14 * A1.norm()
    for A in (A1, A2, A3):
        A.destroy()


@pytest.mark.parametrize("bs", [1, 2, 3])
def test_coo_keys_are_sorted_and_follow_the_value_layout(bs):
    """The COO keys of a block pattern (assembly/coo.py) are sorted by scalar row, then
    column (PETSc's COO set-up then skips its sort), the compiled and the numpy construction
    agree, and entry (a, b) of block entry j of block row i is at
    indptr[i] bs² + a n_i bs + (j - indptr[i]) bs + b, where COOValues.add puts it."""
    from scipy.sparse import random as sprandom

    from dolfinx_meshfree.assembly import coo

    G = sprandom(40, 40, density=0.2, random_state=bs, format="csr")
    G.sum_duplicates()
    pattern = coo.BlockPattern(G.indptr.astype(np.int64), G.indices.astype(np.int32), bs)
    I, J = pattern.keys()
    key = I.astype(np.int64) * (40 * bs) + J
    assert len(I) == G.nnz * bs * bs and np.all(np.diff(key) > 0)
    saved = dict(coo._state)
    try:
        coo._state.update(lib=None, error=RuntimeError("no compiler"))
        I2, J2 = pattern.keys()
    finally:
        coo._state.update(saved)
    assert np.array_equal(I, I2) and np.array_equal(J, J2)
    i = 7  # a row with blocks
    n = G.indptr[i + 1] - G.indptr[i]
    for j in range(G.indptr[i], G.indptr[i + 1]):
        for a in range(bs):
            for b in range(bs):
                p = G.indptr[i] * bs * bs + a * n * bs + (j - G.indptr[i]) * bs + b
                assert (I[p], J[p]) == (i * bs + a, G.indices[j] * bs + b)


@pytest.mark.parametrize("elasticity", [False, True])
def test_compiled_block_pattern_equals_scipy(elasticity):
    """The compiled block pattern (assembly/coo.block_pattern: union per block row over its
    cells, marker array, sort) is the scipy one (C^T C + FE pairs + pivots, sum_duplicates)
    entry for entry, on a partial jittered cloud with pivots and a ghost-penalty-free mesh."""
    from manufactured import dirichlet_square, u_el, u_exact

    import dolfinx_meshfree as dmf
    from dolfinx_meshfree.assembly import coo

    msh, V, a, L, _, bc = dirichlet_square(7, elasticity=elasticity)
    parts = dmf.sprinkle(msh, 1.0 / 7, where=lambda x: x[1] < 0.6, jitter=0.3, seed=4)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(parts, order=2)])
    lp = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="pat_",
                           dirichlet_values=[u_el if elasticity else u_exact])
    A1 = lp.assembler.create_matrix()
    saved = dict(coo._state)
    try:
        coo._state.update(lib=None, error=RuntimeError("no compiler"))
        A2 = lp.assembler.create_matrix()
    finally:
        coo._state.update(saved)
    p1, p2 = A1.getAttr("dmf_block_pattern"), A2.getAttr("dmf_block_pattern")
    assert np.array_equal(p1.indptr, p2.indptr) and np.array_equal(p1.indices, p2.indices)
    assert len(p1.indices) > 0
    A1.destroy()
    A2.destroy()


@pytest.mark.parametrize("elasticity", [False, True])
def test_split_arrays_matrix_equals_petsc_coo_matrix(elasticity):
    """The matrix on the plugin's own CSR arrays (assembly/aij.py: the ghost rows' patterns
    merged by their owners, values written into PETSc's storage in place) equals the matrix
    of PETSc's COO set-up (``MatSetPreallocationCOOLocal`` + ``MatSetValuesCOO``) to round-off
    (1e-14: the ghost rows' sums are added in another order), in serial and under
    ``mpiexec -n 2``; a second assembly into the same matrix replaces its values and a KSP
    factors it again (the state rises). (With one rank unable to build the compiled module,
    which holds these kernels too, every rank takes PETSc's path: the test above.)"""
    from petsc4py import PETSc

    from manufactured import DIRECT

    from dolfinx_meshfree.assembly import aij

    lp = _partial_cloud_problem(elasticity, "split_")
    asm, msh = lp.assembler, lp.W.mesh
    A1, b = asm.assemble_system()
    assert aij.split_aij(A1) is not None  # the plugin's arrays
    available = aij.available
    try:
        aij.available = lambda comm: False  # PETSc's COO set-up, the compiled sums
        A2 = asm.create_matrix()
    finally:
        aij.available = available
    assert aij.split_aij(A2) is None
    asm.assemble_matrix(A2)
    assert A2.getInfo()["nz_used"] == A1.getInfo()["nz_used"]
    A2.axpy(-1.0, A1)
    assert A2.norm() <= 1e-14 * A1.norm()
    # re-assembly: A1 scaled by 2 is factored, then reassembled in place and factored again
    ksp = PETSc.KSP().create(msh.comm)
    ksp.setOperators(A1)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("lu")
    pc.setFactorSolverType(DIRECT["pc_factor_mat_solver_type"])
    x1, x2 = A1.createVecRight(), A1.createVecRight()
    ksp.solve(b, x1)
    A1.scale(2.0)
    ksp.solve(b, x2)
    assert np.allclose(2.0 * x2.getArray(), x1.getArray(), rtol=1e-10, atol=1e-12)
    asm.assemble_matrix(A1)
    ksp.solve(b, x2)
    assert np.allclose(x2.getArray(), x1.getArray(), rtol=1e-10, atol=1e-12)
    for obj in (ksp, x1, x2, b, A1, A2):
        obj.destroy()


def test_split_arrays_merge_ghost_rows():
    """The owners' merge (coo_kernels.c, aij_merge) on a hand-made pattern: owned rows' diagonal and
    off-diagonal columns sorted (local and global), received entries inserted or merged with
    the local ones, and every entry's code names its column."""
    from dolfinx_meshfree.assembly import aij

    lib = aij._module.get()
    if lib is None:
        pytest.skip("no C compiler")
    # 3 owned blocks (global 10, 11, 12), 2 ghosts (local 3 -> global 20, 4 -> global 5)
    gblk = np.array([10, 11, 12, 20, 5], dtype=np.int64)
    indptr = np.array([0, 3, 5, 7], dtype=np.int64)
    indices = np.array([0, 3, 4, 1, 2, 0, 2], dtype=np.int32)
    rrow = np.array([0, 2, 2], dtype=np.int32)  # received: (row 0, col 5), (2, 12), (2, 30)
    rcol = np.array([5, 12, 30], dtype=np.int64)
    m, nl, nr = 3, 7, 3
    dptr, optr = np.empty(m + 1, np.int64), np.empty(m + 1, np.int64)
    dcol, ocol = np.empty(nl + nr, np.int32), np.empty(nl + nr, np.int64)
    lcode, rcode = np.empty(nl, np.int64), np.empty(nr, np.int64)
    P = aij._ptr
    assert lib.lib.aij_merge(m, P(indptr), P(indices), P(gblk), 10, nr, P(rrow), P(rcol),
                             P(dptr), P(dcol), P(optr), P(ocol), P(lcode), P(rcode)) == 0
    assert dptr.tolist() == [0, 1, 3, 5] and dcol[:5].tolist() == [0, 1, 2, 0, 2]
    assert optr.tolist() == [0, 2, 2, 3] and ocol[:3].tolist() == [5, 20, 30]

    def column(code):
        return 10 + dcol[code] if code >= 0 else ocol[-code - 1]

    assert [column(c) for c in lcode] == [10, 20, 5, 11, 12, 10, 12]
    assert [column(c) for c in rcode] == [5, 12, 30]
    assert rcode[1] == lcode[6]  # merged with the local entry


def test_compiled_block_pattern_random_cells_and_unsymmetric_pairs():
    """The compiled block pattern (upper half of the cells' part, its mirror, then the extra
    pairs) equals scipy's C^T C + extra pairs on random cells with -1 padding, repeated
    blocks, and extra pairs that are not symmetric (they must not be mirrored)."""
    from dolfinx_meshfree.assembly import coo

    if coo._module.get() is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(5)
    nblk = 60
    blocks = rng.integers(-1, nblk, size=(40, 9)).astype(np.int32)
    blocks[:, 0] = blocks[:, 1]  # a block twice in a cell
    rows = rng.integers(0, nblk, size=50)
    cols = rng.integers(0, nblk, size=50)
    p1 = coo.block_pattern(blocks, nblk, rows, cols, 1)
    saved = dict(coo._state)
    try:
        coo._state.update(lib=None, error=RuntimeError("no compiler"))
        p2 = coo.block_pattern(blocks, nblk, rows, cols, 1)
    finally:
        coo._state.update(saved)
    assert np.array_equal(p1.indptr, p2.indptr) and np.array_equal(p1.indices, p2.indices)
    G = np.zeros((nblk, nblk), bool)
    G[rows, cols] = True
    assert not np.array_equal(G, G.T)  # the extra pairs are not symmetric
