"""Patch tests: every Dirichlet method on meshfree regions × every integration scheme.

The linear patch u = 1 + x + 2y (f = 0, data on the whole boundary) is in the span of linear RK
functions (reproduction, seed eq. 38), so a method and scheme pass it exactly iff the discrete
weak form is consistent for linear fields:

* SCNI (cell or Voronoi smoothing, eqs. 89–91) satisfies the integration constraint
  Σ_L A_L ∇̃Φ_I(x_L) = ∫_Γ Φ_I n with the weak form's own boundary rule, so every method whose
  weak form is consistent passes to round-off: Nitsche (pure RK and FE layer), the consistent
  flux form of the FE layer, and Lagrange multipliers whose space holds the exact flux
  (constants per side: P0 multipliers split by face direction), and the ramp coupling of an
  FE layer (eq. 75: the RK functions vanish on Γ_D, so the plain weak form is consistent).
* Gauss with VCI (``vci=True``: test gradients corrected so the quadrature meets the
  integration constraints) passes too, even with 3 points per triangle; with quadratic RK the
  correction is quadratic and the quadratic patch passes as well.
* Known failures, shown failing with a floor ~10x below the measured error (see
  ``fails_above``): Gauss quadrature of RK functions (not polynomial; the error falls with the
  rule, measured 4.6e-2 with 3 points, 6e-4 with the default 96), direct nodal integration (no
  integration constraint, O(1)), the plain weak form of an FE layer (boundary flux missing),
  penalty (variationally inconsistent: error ∝ α^-0.85 over α = 1e5..1e8), the transformation
  method (data only at the particles, the flux term is missing).
* The quadratic patch with quadratic RK: SCNI is only linearly exact (fails by ~1e-2);
  Gauss fails by its integration error.

Errors are relative L2 / H1-seminorm errors (``dmf.error_norms``), n = 6, jitter 0.2 h.
"""

import numpy as np
import pytest
from manufactured import DIRECT

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh


def linear(x):
    return 1.0 + x[0] + 2.0 * x[1]


def linear_grad(x):
    return np.array([np.ones_like(x[0]), 2.0 * np.ones_like(x[0])])


def quadratic(x):
    return 1.0 + x[0] + 2.0 * x[1] + 0.5 * x[0] ** 2 - x[0] * x[1] + 0.7 * x[1] ** 2


def quadratic_grad(x):
    return np.array([1.0 + x[0] - x[1], 2.0 - x[0] + 1.4 * x[1]])


SCHEMES = {  # name: MeshfreeSpace options
    "projected": {"integration": "projected"},  # quadrature/projection.py
    "gauss": {"integration": "gauss"},
    "gauss3": {"quadrature": dmf.gauss("triangle", 2)},
    "scni-cell": {"integration": "scni", "smoothing": "cell"},
    "scni-voronoi": {"integration": "scni", "smoothing": "voronoi"},
    "nodal": {"integration": "nodal"},
    "gauss-vci": {"vci": True},
    "gauss3-vci": {"quadrature": dmf.gauss("triangle", 2), "vci": True},
}


def patch(method, layers, scheme, order=1, exact="linear", n=6, jitter=0.2, **kw):
    """Relative L2 and H1-seminorm errors of the patch test (see :func:`patch_problem`)."""
    P, fn, gfn = patch_problem(method, layers, scheme, order, exact, n, jitter, **kw)
    e = dmf.error_norms(P.solve(), fn, gfn)
    return e["L2"] / e["L2_exact"], e["H1_semi"] / e["H1_semi_exact"]


def patch_problem(method, layers, scheme, order=1, exact="linear", n=6, jitter=0.2,
                  space_options=None, **kw):
    """The patch problem: (LinearProblem, exact solution, its gradient)."""
    from mpi4py import MPI

    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    fn, gfn = (linear, linear_grad) if exact == "linear" else (quadratic, quadratic_grad)
    f = 0.0 if exact == "linear" else -(1.0 + 1.4)  # -Δu
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, f) * v * ufl.dx
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    g = fem.Function(V)
    g.interpolate(fn)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    space = dict(SCHEMES[scheme]) | (space_options or {})
    if method == "singular_kernel":
        space["singular_facets"] = facets
    if method == "ramp":  # eq. 75: RK ramped to zero on Γ_D, plain weak form
        space["ramp_facets"] = facets
        method = "none"
    if method in ("transformation", "singular_kernel"):
        jitter = 0.0  # the nodal methods need particles on Γ_D
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1.0 / n, jitter=jitter), V,
                          fe_layer=dmf.boundary_layer(msh, facets, layers), order=order,
                          support=order + 0.5, **space)
    if method == "lagrange":
        kw.setdefault("multipliers", dmf.MultiplierSpace(2.0 / n, 0))
    P = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="patch_", petsc_options=DIRECT,
                          dirichlet_values=[fn], enrichment_dirichlet=method, **kw)
    return P, fn, gfn


METHODS = [  # (method, FE layers)
    ("nitsche", 0), ("nitsche", 1), ("flux", 1), ("none", 1), ("penalty", 0), ("lagrange", 0),
    ("transformation", 0), ("ramp", 1),
]
EXACT = {(m, la, s) for m, la in [("nitsche", 0), ("nitsche", 1), ("flux", 1), ("lagrange", 0),
                                  ("ramp", 1)]
         for s in ("projected", "scni-cell", "scni-voronoi", "gauss-vci", "gauss3-vci")}
# Measured relative H1 errors of the failing pairs (n = 6, jitter 0.2; the nodal methods use the
# unjittered lattice), smallest per class; each floor below is that minimum / ~10:
#   direct nodal integration          0.175 (transformation)  .. 7.1      -> 1e-2
#   transformation (data at particles) 4.6e-6 (gauss3-vci)    .. 6.8e-6   -> 4e-7
#   plain weak form of the FE layer   5.1e-2 (gauss)          .. 0.31     -> 5e-3
#   3-point Gauss rule (jittered)     3.5e-2 (penalty)        .. 0.11     -> 3e-3
#   penalty at the default α          3.0e-5 (gauss-vci)      .. 5.5e-4   -> 3e-6
#   default Gauss rule (96 points)    6.1e-4 (nitsche)        .. 1.4e-3   -> 5e-5
def fails_above(method, scheme):
    if scheme == "nodal":
        return 1e-2
    if method == "transformation":
        return 4e-7
    if method == "none":
        return 5e-3
    if scheme == "gauss3":
        return 3e-3
    if method == "penalty":
        return 3e-6
    assert scheme == "gauss", (method, scheme)
    return 5e-5


# the README's "linear patch (SCNI)" column quotes the SCNI-cell failures: 0.3 for the plain
# weak form of an FE layer (measured 0.31) and 6e-6 for the transformation method (5.9e-6);
# asserted to a factor 2
README_SCNI_FAILS = {("none", 1): 0.3, ("transformation", 0): 6e-6}


@pytest.mark.parametrize("scheme", list(SCHEMES))
@pytest.mark.parametrize(("method", "layers"), METHODS)
def test_linear_patch(method, layers, scheme):
    l2, h1 = patch(method, layers, scheme)
    print(f"{method:15s} layers={layers} {scheme:13s} L2 {l2:.2e} H1 {h1:.2e}")
    if (method, layers, scheme) in EXACT:
        assert l2 < 1e-10 and h1 < 1e-10
    else:
        assert h1 > fails_above(method, scheme)
    if scheme == "scni-cell" and (method, layers) in README_SCNI_FAILS:
        quoted = README_SCNI_FAILS[method, layers]
        assert quoted / 2 < h1 < 2 * quoted


def test_penalty_patch_error_falls_as_alpha_to_the_minus_085():
    # with SCNI the only inconsistency left is the penalty's; the linear RK trace holds the
    # linear data, so the error -> 0 as α -> ∞ but is never round-off. Measured H1 3.2e-3,
    # 1.1e-3, 2.3e-4, 3.1e-5, 4.2e-6, 6.7e-7 at α = 1e3 ... 1e8: the slope steepens from 0.47
    # per decade to 0.87, 0.86, 0.80 over 1e5 -> 1e8, least-squares slope 0.847 there (the
    # README's α^-0.85); O(1/α) is not reached by 1e8.
    alphas = np.array([1e5, 1e6, 1e7, 1e8])
    e = np.array([patch("penalty", 0, "scni-cell", penalty=a)[1] for a in alphas])
    slope = -np.polyfit(np.log10(alphas), np.log10(e), 1)[0]
    print("penalty patch H1 errors at 1e5 ... 1e8:", e, "slope", slope)
    assert np.all(np.diff(np.log10(e)) < -0.75)  # every decade of α: at least 5.6x smaller
    assert 0.80 < slope < 0.90
    assert e[-1] > 1e-7  # never round-off


@pytest.mark.parametrize("scheme", ["projected", "gauss", "gauss3", "scni-cell", "scni-voronoi",
                                    "gauss-vci", "gauss3-vci"])
def test_quadratic_patch(scheme):
    # quadratic RK reproduces the quadratic; SCNI is exact for linears only (measured H1 1.2e-2
    # cell, 3.7e-3 Voronoi), Gauss leaves its integration error (1.6e-5 default, 1.0e-2 with 3
    # points); quadratic VCI (vci=True with order 2: corrections by 1, x, y) meets the
    # integration constraints of quadratic exactness: exact (measured 1.0e-14, 1.6e-14 with 3
    # points)
    l2, h1 = patch("nitsche", 0, scheme, order=2, exact="quadratic")
    print(f"quadratic patch {scheme}: L2 {l2:.2e} H1 {h1:.2e}")
    if scheme.endswith("vci") or scheme == "projected":  # projected: consistent of order 2
        assert l2 < 1e-10 and h1 < 1e-10
    elif scheme.startswith("scni") or scheme == "gauss3":
        assert h1 > 1e-3
    else:
        assert 1e-7 < h1 < 1e-3


def test_linear_patch_3d_scni_exact():
    # tetrahedra, jittered particles, pure RK order 1 + Nitsche: SCNI-cell exact (measured
    # 5.7e-16 / 7.8e-15 at n = 4; before the exact point-tetrahedron distance of
    # geometry.simplex_squared_distance some RK functions were cut off at facets: 1.6e-7)
    from mpi4py import MPI

    def lin3(x):
        return 1.0 + x[0] + 2.0 * x[1] - 0.5 * x[2]

    def lin3_grad(x):
        one = np.ones_like(x[0])
        return np.array([one, 2.0 * one, -0.5 * one])

    n = 3
    msh = mesh.create_unit_cube(MPI.COMM_WORLD, n, n, n)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    msh.topology.create_connectivity(2, 3)
    facets = mesh.exterior_facet_indices(msh.topology)
    g = fem.Function(V)
    g.interpolate(lin3)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 2, facets))
    W = dmf.MeshfreeSpace(dmf.sprinkle(msh, 1.0 / n, jitter=0.2), V, order=1, support=1.6,
                          integration="scni")
    P = dmf.LinearProblem(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx,
                          fem.Constant(msh, 0.0) * v * ufl.dx, W, bcs=[bc],
                          petsc_options_prefix="patch3_", petsc_options=DIRECT,
                          dirichlet_values=[lin3])
    e = dmf.error_norms(P.solve(), lin3, lin3_grad)
    l2, h1 = e["L2"] / e["L2_exact"], e["H1_semi"] / e["H1_semi_exact"]
    print(f"3D linear patch SCNI-cell: L2 {l2:.2e} H1 {h1:.2e}")
    assert l2 < 1e-10 and h1 < 1e-10
