"""Dirichlet data on meshfree regions by constraints (seed eqs. 52–61, 67–72).

Theory asserted here:
- Lagrange multipliers (eq. 55) with an inf-sup stable multiplier space (lattice of 2 particle
  spacings) converge at the optimal rates of the RK order n: L2 n+1, H1 n.
- The transformation method imposes u^h(x_I) = g(x_I) exactly at the boundary particles
  (eq. 71) and equals the explicit elimination of eq. 70; for n = 1 it is optimal, for n = 2 the
  nodal enforcement caps the H1 rate near 1 (the boundary flux is missing from the weak form:
  the "O(h) barrier" of strong nodal enforcement, meshfree-anchors.md 3.4).
- A multiplier space finer than the particles violates the inf-sup condition: the multipliers
  oscillate (error against the exact flux grows) and the condition number grows.
"""

from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from manufactured import (
    DIRECT,
    assert_same_values,
    boundary_kept_cloud,
    dirichlet_square,
    grad_el,
    grad_exact,
    rates,
    run_script,
    slopes,
    u_el,
    u_exact,
)

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.boundary.multipliers import multiplier_error as multiplier_error_of

HERE = Path(__file__).parent


def flux_exact(x, nrm):
    """κ ∂u/∂n of u = exp(0.7x) sin(2.3y+0.4) (the multiplier of eq. 52 for Poisson)."""
    gx = 0.7 * np.exp(0.7 * x[0]) * np.sin(2.3 * x[1] + 0.4)
    gy = 2.3 * np.exp(0.7 * x[0]) * np.cos(2.3 * x[1] + 0.4)
    return gx * nrm[0] + gy * nrm[1]


def solve(n, order, method, multipliers=None, support=None, transformation="boundary",
          singular=False, cloud=None):
    """``cloud(msh, n)``: the particles (default: the lattice of spacing 1/n on the nodes)."""
    msh, V, a, L, facets, bc = dirichlet_square(n)
    u_fn = u_exact
    particles = dmf.sprinkle(msh, 1.0 / n) if cloud is None else cloud(msh, n)
    W = dmf.MeshfreeSpace(particles, V, order=order,
                          support=order + 0.5 if support is None else support,
                          singular_facets=facets if singular else None)
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="cons_",
                          petsc_options=DIRECT, dirichlet_values=[u_fn],
                          enrichment_dirichlet=method, multipliers=multipliers,
                          transformation=transformation)
    uh = P.solve()
    return P, uh


def multiplier_error(P):
    """Relative L2(Γ_D) distance of λ_h (eq. 54) to the exact flux."""
    return multiplier_error_of(P.constraints, P.multiplier, flux_exact, P.W.mesh.comm)


@pytest.mark.parametrize("degree", [0, 1])
@pytest.mark.parametrize("order", [1, 2])
def test_lagrange_multipliers_optimal_rates(order, degree):
    # measured (n = 8, 16, 32), lattice of 2 particle spacings: P0, order 1: L2 2.31, 2.13 /
    # H1 1.09, 1.03; order 2: L2 3.04, 3.02 / H1 1.99, 2.00. P1 hats, order 1: 2.09, 2.04 /
    # 1.04, 1.02; order 2: 3.37, 3.40 / 2.32, 2.30 (H1 error 5.6e-4 at n = 32, 5x below P0).
    e = []
    for n in (8, 16, 32):
        _P, uh = solve(n, order, "lagrange", dmf.MultiplierSpace(2.0 / n, degree))
        e.append(dmf.error_norms(uh, u_exact, grad_exact))
    r_l2, r_h1 = rates(e, "L2"), rates(e, "H1_semi")
    print(f"LM degree {degree} order {order}: L2 {r_l2} H1 {r_h1}", [x["H1_semi"] for x in e])
    assert r_l2.min() >= order + 1 - 0.1
    assert r_h1.min() >= order - 0.1


def test_jittered_cloud_lagrange_multipliers_rates():
    """Quadratic RK, P1 multiplier hats on 2 spacings, cloud jittered by 0.3 spacings.

    Measured (n = 8, 16, 32, 48): H1 2.17, 1.92, 1.96 / L2 3.23, 2.90, 2.96 (quadratic VCI
    changes them by < 0.01: the 16 -> 32 dip is the jitter pattern, not the quadrature; P0
    multipliers: 1.85, 2.01 / 2.90, 3.03 on n = 8, 16, 32). Asserted on n = 8, 16, 32: the
    least-squares slopes (measured 2.05, 3.06) at the optimal rates, every rate within 0.15.
    """
    ns = (8, 16, 32)
    e = [dmf.error_norms(solve(n, 2, "lagrange", dmf.MultiplierSpace(2.0 / n, 1),
                               cloud=lambda m, n: dmf.sprinkle(m, 1.0 / n, jitter=0.3))[1],
                         u_exact, grad_exact) for n in ns]
    slope = slopes(e, ns)
    r_h1, r_l2 = rates(e, "H1_semi"), rates(e, "L2")
    print("jittered LM: slopes", slope, "H1", r_h1, "L2", r_l2)
    assert slope["H1_semi"] >= 1.9 and slope["L2"] >= 2.9
    assert r_h1.min() >= 1.75 and r_l2.min() >= 2.75


def test_lagrange_multiplier_approximates_the_flux():
    # λ of eq. 52 is the boundary flux κ ∂u/∂n; with a stable space it converges to it
    # (measured, P1 hats on 2 spacings, quadratic RK: 4.0e-2, 1.5e-2 at n = 8, 16)
    errs = [multiplier_error(solve(n, 2, "lagrange", dmf.MultiplierSpace(2.0 / n, 1))[0])
            for n in (8, 16)]
    print("multiplier L2(Γ) errors", errs)
    assert errs[1] < 0.6 * errs[0] and errs[1] < 0.05


def test_transformation_nodal_values_and_rates():
    e1, e2 = [], []
    for n in (8, 16, 32):
        _P, uh = solve(n, 1, "transformation")
        e1.append(dmf.error_norms(uh, u_exact, grad_exact))
        P2, uh2 = solve(n, 2, "transformation", transformation="full")
        e2.append(dmf.error_norms(uh2, u_exact, grad_exact))
    # eq. 71: the data hold exactly at the boundary particles
    C = P2.constraints
    vals = uh2.eval(C.points)[:, 0]
    assert np.abs(vals - u_exact(C.points.T)).max(initial=0.0) < 1e-10  # solver round-off
    # full transformation: the nodal values of all particles are reported
    assert P2.nodal_values.shape[0] == P2.nodal_points.shape[0]
    r1l, r1h = rates(e1, "L2"), rates(e1, "H1_semi")
    r2h = rates(e2, "H1_semi")
    print("transformation order 1: L2", r1l, "H1", r1h, "; order 2 H1", r2h)
    assert r1l.min() >= 1.9 and r1h.min() >= 0.9
    # order 2 loses its rate: measured H1 1.53, 1.11 (nodal enforcement barrier)
    assert r2h[-1] < 1.4


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="dense serial reference")
def test_transformation_equals_explicit_elimination():
    # eq. 70: d_b = (D^b)^{-1} (g - D^nb d_nb); the reduced Galerkin system T^T A T in the
    # unknowns (u_b, d_nb) with u_b = g fixed must give the constrained solution
    P, _uh = solve(6, 2, "transformation")
    A = P.A.convert("dense", PETSc.Mat()).getDenseArray()
    b = P.b.getArray().copy()
    C = P.constraints
    lay = P.W.layout
    nb = C.n_owned
    D = np.zeros((nb, A.shape[0]))
    np.add.at(D, (C.rows, C.cols), C.vals)
    # the boundary particles' own columns
    from dolfinx_meshfree.boundary.multipliers import boundary_dofs

    dof, comp, _ = boundary_dofs(P.assembler)
    bcol = lay.local_to_global[lay.enr_to_local[dof * lay.bs + comp]]
    rest = np.setdiff1d(np.arange(A.shape[0]), bcol)
    Db, Dnb = D[:, bcol], D[:, rest]
    T = np.zeros((A.shape[0], A.shape[0]))
    Dbi = np.linalg.inv(Db)
    T[np.ix_(bcol, np.arange(nb))] = Dbi
    T[np.ix_(bcol, nb + np.arange(len(rest)))] = -Dbi @ Dnb
    T[rest, nb + np.arange(len(rest))] = 1.0
    At, bt = T.T @ A @ T, T.T @ b
    ub = C.q
    free = nb + np.arange(len(rest))
    y = np.zeros(A.shape[0])
    y[:nb] = ub
    rhs = bt[free] - At[np.ix_(free, np.arange(nb))] @ ub
    y[free] = np.linalg.solve(At[np.ix_(free, free)], rhs)
    d_ref = T @ y
    d = P.x.getArray()
    print("max |d - d_ref|", np.abs(d - d_ref).max(), "cond(D^b)", np.linalg.cond(Db))
    assert np.abs(d - d_ref).max() < 1e-9 * max(1.0, np.abs(d_ref).max())


def test_too_rich_multipliers_lose_inf_sup():
    # Linear RK, support 1.5 spacings, n = 8, P1 multiplier hats. Measured: lattice 2h:
    # multiplier error 4.5e-2, cond 1.8e3; lattice 1.5h: 54 and 2.8e8 (the multipliers
    # oscillate: inf-sup lost); lattice h (P0): MUMPS finds null pivots -> a clear error.
    n = 8
    P_ok, _ = solve(n, 1, "lagrange", dmf.MultiplierSpace(2.0 / n, 1))
    P_bad, _ = solve(n, 1, "lagrange", dmf.MultiplierSpace(1.5 / n, 1))
    m_ok, m_bad = multiplier_error(P_ok), multiplier_error(P_bad)
    print("multiplier errors", m_ok, m_bad)
    assert m_ok < 0.06 and m_bad > 300 * m_ok
    if MPI.COMM_WORLD.size == 1:  # dense SVD
        c_ok, c_bad = P_ok.condition_number(), P_bad.condition_number()
        print("condition numbers", c_ok, c_bad)
        assert c_ok < 1e4 and c_bad > 1e4 * c_ok
    with pytest.raises(RuntimeError, match="inf-sup"):
        solve(n, 1, "lagrange", dmf.MultiplierSpace(1.0 / n, 0))


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_constrained_methods_two_ranks_equal_serial(tmp_path):
    s = run_script(HERE / "mpi_constraints.py", 1, tmp_path / "serial.npz")
    p = run_script(HERE / "mpi_constraints.py", 2, tmp_path / "parallel.npz")
    assert_same_values(s, p)


def test_singular_kernel_method():
    # eq. 73 makes the RK functions interpolating at the boundary particles: the collocation
    # rows are Kronecker rows, the data are d_I = g(x_I); nodal enforcement again: order 1
    # optimal, order 2 capped (measured, n = 8, 16, 32: order 1 L2 2.03, 2.01 / H1 1.09,
    # 1.05; order 2 H1 1.64, 1.16)
    e1, e2 = [], []
    for n in (8, 16, 32):
        _P, uh = solve(n, 1, "singular_kernel", singular=True)
        e1.append(dmf.error_norms(uh, u_exact, grad_exact))
        P2, uh2 = solve(n, 2, "singular_kernel", singular=True)
        e2.append(dmf.error_norms(uh2, u_exact, grad_exact))
    C = P2.constraints
    lay = P2.W.layout
    from dolfinx_meshfree.boundary.multipliers import boundary_dofs

    dof, comp, _ = boundary_dofs(P2.assembler)
    own_cols = lay.local_to_global[lay.enr_to_local[dof * lay.bs + comp]]
    diag = C.cols == own_cols[C.rows - C.offset]
    assert np.abs(C.vals[diag] - 1.0).max(initial=0.0) < 1e-12
    assert np.abs(C.vals[~diag]).max(initial=0.0) < 1e-12
    assert np.abs(P2.x.getArray()[own_cols - lay.offset] - C.q).max(initial=0.0) < 1e-10
    r1l, r1h, r2h = rates(e1, "L2"), rates(e1, "H1_semi"), rates(e2, "H1_semi")
    print("singular kernel: order 1 L2", r1l, "H1", r1h, "; order 2 H1", r2h)
    assert r1l.min() >= 1.9 and r1h.min() >= 0.95
    assert r2h[-1] < 1.4


def _elasticity(n, order, method, multipliers=None):
    msh, V, a, L, _, bc = dirichlet_square(n, elasticity=True)
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1 / n), V, order=order, support=order + 0.5)
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="cel_", petsc_options=DIRECT,
                          dirichlet_values=[u_el], enrichment_dirichlet=method,
                          multipliers=multipliers)
    return P, dmf.error_norms(P.solve(), u_el, grad_el)


def test_elasticity_lagrange_multipliers_and_transformation():
    # vector field: one multiplier per constrained component (the traction components).
    # Measured (n = 8, 16, 32), quadratic RK: LM (P1 hats on 2 spacings) L2 3.40, 3.38 / H1
    # 2.31, 2.27 (optimal); transformation H1 1.08, 1.00 (capped, as for Poisson)
    lm, tr = [], []
    for n in (8, 16, 32):
        P, e = _elasticity(n, 2, "lagrange", dmf.MultiplierSpace(2.0 / n, 1))
        lm.append(e)
        tr.append(_elasticity(n, 2, "transformation")[1])
    assert P.constraints.n_global == 2 * 4 * (n // 2 + 1)  # 2 components, 4 sides, n/2+1 hats
    r_l2, r_h1, r_tr = rates(lm, "L2"), rates(lm, "H1_semi"), rates(tr, "H1_semi")
    print("elasticity LM: L2", r_l2, "H1", r_h1, "; transformation H1", r_tr)
    assert r_l2.min() >= 2.9 and r_h1.min() >= 1.9
    assert r_tr[-1] < 1.5


def test_nodal_methods_warn_about_uncovered_boundary(recwarn):
    # a jittered lattice moves particles off Γ_D: the nodal conditions then hold only at the
    # particles still on it, which the user is told (the lattice itself is covered: no warning)
    import warnings

    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    g = fem.Function(V)
    g.interpolate(u_exact)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a, L = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx, fem.Constant(msh, 1.0) * v * ufl.dx
    # boundary_kept_cloud: interior jittered, boundary particles moved along Γ_D; some facets
    # then hold no particle, but every midpoint has one on Γ_D within 0.8 spacings (no warning)
    clouds = {0.0: dmf.sprinkle(msh, 1 / 8), 0.3: dmf.sprinkle(msh, 1 / 8, jitter=0.3),
              "kept": boundary_kept_cloud(msh, 8)}
    for jitter, expect in ((0.0, False), (0.3, True), ("kept", False)):
        W = dmf.MeshfreeSpace(clouds[jitter], V, order=1, support=1.5)
        P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="cov_",
                              petsc_options=DIRECT, enrichment_dirichlet="transformation")
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            _ = P.constraints
        hit = [w for w in rec if "no particle on Γ_D" in str(w.message)]
        assert bool(hit) == expect, (jitter, [str(w.message) for w in rec])


@pytest.mark.parametrize("method", ["transformation", "singular_kernel"])
def test_nodal_methods_on_jittered_clouds(method):
    """Linear RK, nodal enforcement (eqs. 71, 73) on jittered clouds.

    Interior particles jittered by 0.3 spacings, those on Γ_D moved only along it
    (manufactured.boundary_kept_cloud): optimal, measured (n = 8, 16, 32) transformation L2
    2.15, 2.00 / H1 0.95, 1.03, singular kernel 2.03, 2.03 / 0.99, 1.05 (lattice: 2.03, 2.01 /
    1.09, 1.05). With ``sprinkle(jitter=0.3)`` about half the boundary particles move into the
    domain and the data hold only at the rest (the RuntimeWarning of
    test_nodal_methods_warn_about_uncovered_boundary): the H1 error does not converge,
    measured 1.03, 0.88, 0.83 (transformation) and 1.05, 0.89, 0.84 (singular kernel) against
    0.21, 0.11, 0.053 with the boundary kept. (Quadratic RK on the kept cloud stays capped:
    measured H1 rates 0.59, 0.58 transformation="full", 1.42, 0.89 singular kernel.)
    """
    singular = method == "singular_kernel"
    e = [dmf.error_norms(solve(n, 1, method, singular=singular, cloud=boundary_kept_cloud)[1],
                         u_exact, grad_exact) for n in (8, 16, 32)]
    r_l2, r_h1 = rates(e, "L2"), rates(e, "H1_semi")
    with pytest.warns(RuntimeWarning, match="no particle on Γ_D"):
        off = dmf.error_norms(solve(16, 1, method, singular=singular,
                                    cloud=lambda m, n: dmf.sprinkle(m, 1.0 / n, jitter=0.3))[1],
                              u_exact, grad_exact)
    print(f"{method} jittered, boundary kept: L2 {r_l2} H1 {r_h1}; boundary jittered off at "
          f"n = 16: H1 {off['H1_semi']:.3g} (kept {e[1]['H1_semi']:.3g})")
    assert r_l2.min() >= 1.9 and r_h1.min() >= 0.9
    assert off["H1_semi"] > 0.5 and off["H1_semi"] > 5 * e[1]["H1_semi"]
