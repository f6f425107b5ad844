"""Domain integration of the RK stiffness: Gauss, direct nodal (DNI) and SCNI (seed eqs. 89-91).

Theory (asserted):

* SCNI (smoothed gradients on conforming smoothing domains, eq. 91) satisfies the integration
  constraint sum_L |Omega_L| grad~Phi_I(x_L) = int_Gamma Phi_I n with the weak form's own
  boundary quadrature, so with linearly consistent RK functions the linear patch test is
  exact to round-off (measured, n = 8, jitter 0.25, relative L2 / H1: cell 1.3e-15 / 2.3e-14,
  voronoi 4.9e-16 / 9.7e-15; FE layer: cell 1.1e-15 / 5.5e-14, voronoi 8.2e-16 / 3.3e-14).
  The default Gauss rule is not exact (3.9e-5 / 1.0e-3; layer 4.2e-5 / 1.4e-3) and DNI is
  much worse (3.7e-2 / 0.69; layer 0.74 / 16.9).
* SCNI is linearly exact only: the quadratic patch test with quadratic RK fails (measured
  H1 2.0e-2 cell, 5.0e-3 voronoi; layer 6.9e-2, 1.2e-2) where Gauss gives 2.3e-5 (2.5e-5), and
  convergence with order 2 is capped near the linear rates (measured L2 rates 2.04, 2.08,
  H1 1.07, 1.80 cell; L2 2.01, 2.03, H1 1.54, 1.68 voronoi; Gauss 3.31, 2.95 / 2.26, 1.97).
* SCNI order 1 converges at the optimal rates L2 2, H1 1 (measured on 8, 16, 32, jitter 0.2:
  cell L2 2.04, 2.05 / H1 1.07, 1.03; voronoi 2.13, 2.01 / 1.10, 1.02).
* Zero-energy modes. With lattice particles and symmetric supports, the gradient of the
  checkerboard d_I = (-1)^(i+j) vanishes by symmetry at every particle whose support does not
  reach the boundary (grad Phi_I(x_J) = -grad Phi_I'(x_J) for the mirror I' = 2J - I, same
  parity), so DNI does not see this hourglass mode in the interior (measured 5e-15 and 8e-16
  of its largest nodal gradient for supports 1.5 and 2.0, n = 8) while Gauss and SCNI do
  (interior/overall ratios 0.49, 0.78, 0.67 and 0.11, 0.17, 0.14 for Gauss, SCNI cell,
  SCNI voronoi). The boundary particles (one-sided neighbourhoods) pin it, so on these bounded
  clouds no stiffness eigenvalue beyond the rigid ones is below 1e-6 lambda_max for any scheme
  (measured n = 8 and 12, supports 1.5, 2.0, 2.5, Poisson and elasticity: counts 0 at
  tolerances 1e-12 ... 1e-6; the smallest non-rigid ratio is 1e-4 at n = 8 and 3e-5 at
  n = 12, for support 2.5, where Gauss shows the same order: the RK basis itself is nearly
  dependent, not the integration).
"""

import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import (
    DIRECT,
    assert_same_values,
    dirichlet_square,
    elasticity_forms,
    grad_exact,
    rates,
    run_script,
    save_results,
    u_exact,
)

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.geometry import cell_geometry
from dolfinx_meshfree.quadrature.smoothing import smoothed_tables

HERE = Path(__file__).parent
SCHEMES = [("nodal", "cell"), ("gauss", "cell"), ("scni", "cell"), ("scni", "voronoi")]


def _linear(x):
    return 1.0 + x[0] + 2.0 * x[1]


def _grad_linear(x):
    return np.array([np.ones_like(x[0]), 2.0 * np.ones_like(x[0])])


def _quadratic(x):
    return 1.0 + x[0] + 2.0 * x[1] + x[0] ** 2 - x[0] * x[1] + 0.5 * x[1] ** 2


def _grad_quadratic(x):
    return np.array([1.0 + 2.0 * x[0] - x[1], 2.0 - x[0] + x[1]])


def _space(msh, V, n, layers, order, integration, smoothing, jitter, seed):
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    W = dmf.MeshfreeSpace(
        dmf.sprinkle(msh, 1.0 / n, jitter=jitter, seed=seed),
        V,
        fe_layer=dmf.boundary_layer(msh, facets, layers),
        order=order,
        support=order + 0.5,
        integration=integration,
        smoothing=smoothing,
    )
    return W, facets


def _solve(n, layers, order, integration, smoothing, f, uex, gex, jitter=0.25, seed=1):
    """Poisson -Δu = f on the unit square, u = uex on Γ (FE nodes + Nitsche on the RK part)."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = f(msh) * v * ufl.dx
    W, facets = _space(msh, V, n, layers, order, integration, smoothing, jitter, seed)
    g = fem.Function(V)
    g.interpolate(uex)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    uh = dmf.LinearProblem(
        a, L, W, bcs=[bc], petsc_options_prefix="int_", petsc_options=DIRECT,
        dirichlet_values=[uex],
    ).solve()
    fine = dmf.subcell_rule("triangle", 6, 4)  # the same accurate error rule for every scheme
    e = dmf.error_norms(uh, uex, gex, quadrature=fine)
    return uh, e["L2"] / e["L2_exact"], e["H1_semi"] / e["H1_semi_exact"]


def _zero(msh):
    return fem.Constant(msh, 0.0)


def _manufactured_f(msh):
    x = ufl.SpatialCoordinate(msh)
    return -ufl.div(ufl.grad(ufl.exp(0.7 * x[0]) * ufl.sin(2.3 * x[1] + 0.4)))


@pytest.mark.parametrize("layers", [0, 1])
def test_linear_patch_test(layers):
    # u = 1 + x + 2y, f = 0, linear RK on jittered particles (0.25): SCNI exact (module doc)
    err = {
        s: _solve(8, layers, 1, *s, _zero, _linear, _grad_linear)[1:] for s in SCHEMES
    }
    print(f"layers={layers} linear patch (rel L2, H1):", err)
    for sm in ("cell", "voronoi"):
        assert max(err[("scni", sm)]) < 1e-10
    gauss, dni = err[("gauss", "cell")], err[("nodal", "cell")]
    assert gauss[1] > 1e-5  # measured 1.0e-3, 1.4e-3: the default Gauss rule is not exact
    assert dni[1] > 100 * gauss[1]  # measured 0.69, 16.9


@pytest.mark.parametrize("layers", [0, 1])
def test_quadratic_patch_test_fails_with_scni(layers):
    # u quadratic, f = -Δu = -3, quadratic RK: SCNI is only linearly exact (module doc)
    err = {
        s: _solve(8, layers, 2, *s, lambda m: fem.Constant(m, -3.0), _quadratic,
                  _grad_quadratic)[1:]
        for s in SCHEMES[1:]
    }
    print(f"layers={layers} quadratic patch (rel L2, H1):", err)
    assert err[("gauss", "cell")][1] < 1e-4  # measured 2.3e-5, 2.5e-5
    for sm in ("cell", "voronoi"):
        assert err[("scni", sm)][1] > 1e-3  # measured 2.0e-2 / 6.9e-2 cell, 5.0e-3 / 1.2e-2
        assert err[("scni", sm)][1] > 30 * err[("gauss", "cell")][1]


@pytest.mark.parametrize("smoothing", ["cell", "voronoi"])
def test_scni_linear_rk_optimal_rates(smoothing):
    # order 1: L2 rate 2, H1 rate 1 (measured cell 2.04, 2.05 / 1.07, 1.03; voronoi 2.13,
    # 2.01 / 1.10, 1.02)
    e = [
        _solve(n, 0, 1, "scni", smoothing, _manufactured_f, u_exact, grad_exact, jitter=0.2,
               seed=0)[1:]
        for n in (8, 16, 32)
    ]
    e = [{"L2": a, "H1_semi": b} for a, b in e]
    r_l2, r_h1 = rates(e, "L2"), rates(e, "H1_semi")
    print(f"SCNI-{smoothing} order 1: L2 rates {r_l2}, H1 rates {r_h1}")
    assert r_l2.min() >= 2 - 0.15
    assert r_h1.min() >= 1 - 0.1


def test_scni_caps_quadratic_rk_at_linear_rates():
    # SCNI smooths with constant gradients per domain: order 2 converges no faster than
    # linear in L2 (measured L2 rates 2.04, 2.08, H1 1.07, 1.80; Gauss 3.31, 2.95)
    e = [
        _solve(n, 0, 2, "scni", "cell", _manufactured_f, u_exact, grad_exact, jitter=0.2,
               seed=0)[1:]
        for n in (8, 16, 32)
    ]
    r_l2 = rates([{"L2": a} for a, _ in e], "L2")
    print("SCNI-cell order 2: L2 rates", r_l2, "errors", e)
    assert r_l2.max() < 2.5


def _assembled(n, problem, integration, smoothing, support):
    """Pure-RK stiffness with no Dirichlet data, restricted to the enrichment rows (serial)."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    if problem == "poisson":
        V = fem.functionspace(msh, ("Lagrange", 1))
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
        L = _zero(msh) * v * ufl.dx
    else:
        V, _, a, _ = elasticity_forms(msh)
        L = ufl.inner(fem.Constant(msh, np.zeros(2)), ufl.TestFunction(V)) * ufl.dx
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1.0 / n), V, order=1, support=support,
                          integration=integration, smoothing=smoothing)
    p = dmf.LinearProblem(a, L, W, bcs=[], petsc_options_prefix="zem_",
                          enrichment_dirichlet="none")
    p.assemble()
    from petsc4py import PETSc

    A = p.A.convert("dense", PETSc.Mat()).getDenseArray()
    nf = W.layout.n_fe_owned
    return A[nf:, nf:]


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="dense eigenvalues of the serial matrix")
@pytest.mark.parametrize("problem,rigid", [("poisson", 1), ("elasticity", 3)])
def test_no_spurious_zero_energy_modes_on_bounded_lattice(problem, rigid):
    # exactly the rigid modes (constants / rigid motions, reproduced by linear RK, so zero
    # strain under every rule) lie below 1e-8 lambda_max; the next ratio is >= 1e-4 (measured
    # n = 8: smallest non-rigid ratio 1.0e-4 .. 4.8e-2), see the module doc
    for support in (1.5, 2.0, 2.5):
        for scheme in SCHEMES:
            K = _assembled(8, problem, *scheme, support)
            lam = np.linalg.eigvalsh(0.5 * (K + K.T))
            r = lam / lam.max()
            print(problem, support, scheme, "smallest ratios", r[: rigid + 2])
            assert int((r < 1e-8).sum()) == rigid
            assert r[rigid] > 1e-6


@pytest.mark.parametrize("support", [1.5, 2.0])
def test_dni_does_not_see_the_interior_checkerboard(support):
    # the hourglass mode d_I = (-1)^(i+j) has zero gradient at interior particles (symmetry,
    # module doc): DNI's integrand vanishes there (measured 5e-15, 8e-16 of the largest
    # nodal gradient), Gauss and SCNI see it (interior/overall ratios 0.11 .. 0.78)
    n = 8
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    parts = dmf.sprinkle(msh, 1.0 / n)
    comm = msh.comm
    ratio = {}
    for integ, sm in SCHEMES:
        W = dmf.MeshfreeSpace(parts, V, order=1, support=support, integration=integ,
                              smoothing=sm)
        ij = np.rint(W.enrichments[0].dof_coordinates() * n).astype(np.int64)
        d = (-1.0) ** (ij[:, 0] + ij[:, 1])
        gi = ga = 0.0
        for c, X, w, *smo in W.quadrature_batches(W.cells, smoothing=True):
            if X.ndim == 2:
                X = np.broadcast_to(X, (len(c), *X.shape))
                w = np.broadcast_to(w, X.shape[:2])
            t = W.tabulate(c, X)
            dpsi = t.dpsi
            if smo:
                SE = np.zeros((*X.shape[:2], 3, t.psi.shape[-1]))
                SF = np.zeros((*X.shape[:2], 3, V.dofmap.list.shape[1]))
                dpsi = np.swapaxes(smoothed_tables(W, c, SF, SE, *smo[0])[1][:, :, 1:], 2, 3)
            coef = np.where(t.dofs >= 0, d[np.maximum(t.dofs, 0)], 0.0)
            gn = np.linalg.norm(np.einsum("cqkd,ck->cqd", dpsi, coef), axis=-1)
            x = cell_geometry(msh, c, X)[0]
            a = support / n
            inner = (x.min(-1) > a + 1e-9) & (x.max(-1) < 1 - a - 1e-9) & (w > 0)
            gi = max(gi, float(gn[inner].max(initial=0.0)))
            ga = max(ga, float(gn[w > 0].max(initial=0.0)))
        ratio[(integ, sm)] = comm.allreduce(gi, op=MPI.MAX) / comm.allreduce(ga, op=MPI.MAX)
    print(f"support {support}: interior/overall checkerboard gradient", ratio)
    assert ratio[("nodal", "cell")] < 1e-10
    for s in SCHEMES[1:]:
        assert ratio[s] > 0.05


def test_scni_rejects_unsupported_cases():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4, mesh.CellType.quadrilateral)
    V = fem.functionspace(msh, ("Lagrange", 1))
    with pytest.raises(ValueError, match="smoothing must be one of"):
        dmf.RKEnrichment(dmf.sprinkle(msh, 0.25), integration="scni", smoothing="nodes")
    with pytest.raises(ValueError, match="'scni'"):
        dmf.RKEnrichment(dmf.sprinkle(msh, 0.25), integration="smoothed")
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 0.25), V, order=1, support=2.0,
                          integration="scni", smoothing="voronoi")
    with pytest.raises(NotImplementedError, match="2D triangle mesh"):
        W.quadrature_batches(W.cells, smoothing=True)
    cube = mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2)
    V3 = fem.functionspace(cube, ("Lagrange", 1))
    W3 = dmf.MeshfreeSpace(dmf.sprinkle(cube, 0.5), V3, order=1, support=2.0,
                           integration="scni", smoothing="voronoi")
    with pytest.raises(NotImplementedError, match="smoothing='cell'"):
        W3.quadrature_batches(W3.cells, smoothing=True)


def _parallel_values(out):
    """Values of SCNI solutions at fixed points (run serially and on 2 ranks)."""
    pts = np.random.default_rng(5).random((40, 2))
    values, norms = {}, {}
    for sm in ("cell", "voronoi"):
        for layers in (0, 1):
            uh, el2, eh1 = _solve(12, layers, 1, "scni", sm, _manufactured_f, u_exact,
                                  grad_exact, jitter=0.3, seed=4)
            key = f"{sm}_layers{layers}"
            values[f"{key}.eval"] = uh.eval(pts)
            values[f"{key}.eval_gradient"] = uh.eval_gradient(pts)
            norms[f"{key}.L2"], norms[f"{key}.H1_semi"] = el2, eh1
    save_results(out, values, {}, norms=norms)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_scni_two_ranks_equal_serial(tmp_path):
    # cell pieces and Voronoi pieces live in owned cells: nothing crosses ranks (measured
    # max difference 2.1e-14 relative (gradients), 2.1e-14 for the error norms on 2 ranks)
    s = run_script(Path(__file__).resolve(), 1, tmp_path / "serial.npz")
    p = run_script(Path(__file__).resolve(), 2, tmp_path / "parallel.npz")
    assert_same_values(s, p)


def test_vci_restores_h1_convergence_of_a_cheap_rule():
    # linear VCI (corrected test gradients, Chen, Hillman & Rüter 2013) with 3 Gauss points per
    # triangle, linear RK, jitter 0.2: measured H1 rates 1.08, 1.01 (without: 0.78, 0.20; the
    # error stalls); the L2 error is not improved (the load term keeps its quadrature error:
    # measured L2 rates 1.96, 0.60 with VCI)
    rule = dmf.gauss("triangle", 2)
    e = {False: [], True: []}
    for vci in (False, True):
        for n in (8, 16, 32):
            msh, V, a, L, _, bc = dirichlet_square(n)
            W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1 / n, jitter=0.2), V, order=1,
                                  support=1.5, quadrature=rule, vci=vci)
            P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="vci_",
                                  petsc_options=DIRECT, dirichlet_values=[u_exact])
            e[vci].append(dmf.error_norms(P.solve(), u_exact, grad_exact))
    r0, r1 = rates(e[False], "H1_semi"), rates(e[True], "H1_semi")
    print("3-point rule H1 rates without / with VCI:", r0, r1)
    assert r1.min() >= 0.9 and r0[-1] < 0.5
    assert e[True][-1]["H1_semi"] < 0.5 * e[False][-1]["H1_semi"]


def test_vci_rejects_hierarchical_enrichment():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    V = fem.functionspace(msh, ("Lagrange", 1))
    rk = dmf.RKEnrichment(dmf.sprinkle(msh, 0.25), order=1, support=1.5)
    with pytest.raises(ValueError, match="meshfree regions"):
        dmf.EnrichedSpace(V, [rk], vci=True)


if __name__ == "__main__":
    _parallel_values(sys.argv[1])
