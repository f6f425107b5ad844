r"""Material interfaces on meshes that ignore them: the ridge enrichment (issue 8, seed eqs. 45–47).

``dmf.PUEnrichment.ridge(level_set=phi)`` is the kink enrichment of Moës et al. (CMAME 192,
2003), :math:`\psi = \sum_I N_I|\phi_I| - |\sum_I N_I\phi_I|`, on the nodes of the cut cells;
cut cells are integrated on the level-set sub-triangles, their FE-FE block included, so a
coefficient that jumps across :math:`\phi = 0` is sampled on one side per point.

Numbers asserted and where they come from:

- reproduction: a straight interface :math:`\phi = g\cdot x + c` across the unit square and
  :math:`u = \alpha + \beta\cdot x + \gamma|\phi|` (scalar and vector). :math:`|\phi| = I_h|\phi|
  - \psi` lies in span{P1, ridge} and every integrand is a polynomial on each side, so the
  H1 projection (with the jumping coefficient) returns u: FE coefficients u(x_I) and ridge
  coefficients :math:`-\gamma` to 1e-12 (measured 1.5e-15);
- circular inclusion (below): P1 + ridge H1 rates 1.11, 1.25 at n = 16, 32, 64 (asserted
  >= 0.95); unenriched P1 (dolfinx, the same conditional coefficient) 0.25, 0.66, mean 0.46
  (asserted < 0.7: the kink inside the cells limits P1 to O(h^1/2)). On finer meshes (not
  run here) the ridge rate oscillates about 1 as the circle crosses the cells differently:
  n = 64, 96, 128, 192, 256 give 0.79, 0.88, 1.11, 1.01 (16 -> 256 overall: 1.04);
- 2 ranks give the serial error and dof count to 1e-10 (each rank also solves on COMM_SELF);
- a level set that cuts no cell and a non-P1 space are named errors.

The bimaterial cylinder (plane strain; Sukumar et al., CMAME 190, 2001, section 6.2): an
inclusion r < a (E_1 = 10) in a matrix (E_2 = 1), ν = 0.3 in both, radial displacement
:math:`u_r(b) = b` at r = b. The displacement is radial, :math:`u = u_r(r)\,x / r`, with
equilibrium :math:`(r^{-1}(r u_r)')' = 0` on each side, so

.. math::
    u_r = c_1 r \quad (r \le a), \qquad u_r = c_2 r + c_3 / r \quad (a \le r \le b)

(no 1/r term at the centre). In plane strain :math:`\sigma_{rr} = (\lambda + 2\mu) u_r' +
\lambda u_r / r`, i.e. :math:`2(\lambda_1 + \mu_1) c_1` inside and :math:`2(\lambda_2 + \mu_2)
c_2 - 2\mu_2 c_3 / r^2` outside. Continuity of :math:`u_r` and :math:`\sigma_{rr}` at r = a and
:math:`u_r(b) = b` give the 3x3 system of :func:`_cylinder_constants`. The mesh is the square
[-1, 1]^2 (structured, interface radius a = 0.4123 so that no node lies on it) inside the
cylinder of radius b = 2, with the exact displacement as Dirichlet data on its boundary (the
outer formula is an exact elasticity solution wherever it is used).
"""

import warnings

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import DIRECT

import dolfinx.fem.petsc
import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh

# -- reproduction across a straight interface ---------------------------------------------------
GRAD, OFF = np.array([1.0, 0.37]), -0.52  # phi = g . x + c crosses the unit square
K_IN, K_OUT = 1.0, 7.0


def _line(x):
    return GRAD[0] * x[0] + GRAD[1] * x[1] + OFF


def _line_level_set(msh, kind):
    """The straight interface as a callable or (``kind="function"``) a P1 Function."""
    if kind != "function":
        return _line
    level_set = fem.Function(fem.functionspace(msh, ("Lagrange", 1)))
    level_set.interpolate(_line)
    return level_set


@pytest.mark.parametrize("bs, kind", [(1, "callable"), (1, "function"), (2, "callable")])
def test_reproduces_fields_in_the_ridge_span(bs, kind):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 7, 7)
    V = fem.functionspace(msh, ("Lagrange", 1, (bs,)) if bs > 1 else ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    phi = _line(x)
    kappa = ufl.conditional(ufl.lt(phi, 0.0), K_IN, K_OUT)
    alpha, beta = np.array([0.3, -1.1])[:bs], np.array([[0.7, -0.4], [1.3, 0.2]])[:bs]
    gamma = np.array([-0.9, 0.6])[:bs]
    if bs == 1:
        ue = alpha[0] + beta[0, 0] * x[0] + beta[0, 1] * x[1] + gamma[0] * abs(phi)
    else:
        ue = ufl.as_vector([alpha[i] + beta[i, 0] * x[0] + beta[i, 1] * x[1]
                            + gamma[i] * abs(phi) for i in range(bs)])
    level_set = _line_level_set(msh, kind)
    W = dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=level_set)])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (kappa * ufl.inner(ufl.grad(u), ufl.grad(v)) + ufl.inner(u, v)) * ufl.dx
    L = (kappa * ufl.inner(ufl.grad(ue), ufl.grad(v)) + ufl.inner(ue, v)) * ufl.dx
    uh = dmf.LinearProblem(a, L, W, bcs=[], petsc_options_prefix=f"rip_{bs}_{kind}_",
                           petsc_options=DIRECT).solve()
    xd = V.tabulate_dof_coordinates()[:, :2].T
    exact = (alpha[:, None] + beta @ xd + gamma[:, None] * np.abs(_line(xd))).T.ravel()
    assert np.abs(uh.fe.x.array - exact).max() < 1e-12
    d = uh.enrichment.reshape(-1, bs)
    assert d.shape[0] > 0 or MPI.COMM_WORLD.size > 1
    assert np.abs(d + gamma).max(initial=0.0) < 1e-12  # |phi| = I_h|phi| - psi


@pytest.mark.parametrize("kind", ["callable", "function"])
def test_ridge_neumann_data_across_the_interface(kind):
    """The flux on sides the interface crosses: each piece of a facet sees its own side.

    u = alpha + beta.x + gamma|phi| with gamma = (K_in - K_out) beta.grad(phi) / ((K_in +
    K_out) |grad(phi)|^2), so that the flux kappa du/dn is continuous across phi = 0; then
    -div(kappa grad u) + u = u holds on each side and u is the solution of (kappa grad u,
    grad v) + (u, v) = (u, v) + <kappa grad(u).n, v> on the boundary. The flux jumps where phi
    = 0 meets the boundary, so the facets there are split at the root and each piece gets the
    exact flux of its side: FE coefficients u(x_I) and ridge coefficients -gamma to 1e-12
    (measured 1e-14; the whole facets, dolfinx's Gauss rule for the FE part, gave 0.23).
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 7, 7)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    phi = _line(x)
    kappa = ufl.conditional(ufl.lt(phi, 0.0), K_IN, K_OUT)
    alpha, beta = 0.3, np.array([0.7, -0.4])
    gamma = (K_IN - K_OUT) * (beta @ GRAD) / ((K_IN + K_OUT) * (GRAD @ GRAD))
    ue = alpha + beta[0] * x[0] + beta[1] * x[1] + gamma * abs(phi)
    level_set = _line_level_set(msh, kind)
    W = dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=level_set)])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    n = ufl.FacetNormal(msh)
    a = (kappa * ufl.inner(ufl.grad(u), ufl.grad(v)) + u * v) * ufl.dx
    L = ue * v * ufl.dx + kappa * ufl.dot(ufl.grad(ue), n) * v * ufl.ds
    uh = dmf.LinearProblem(a, L, W, petsc_options_prefix=f"ridge_ds_{kind}_",
                           petsc_options=DIRECT).solve()
    xd = V.tabulate_dof_coordinates()[:, :2].T
    exact = alpha + beta @ xd + gamma * np.abs(_line(xd))
    assert np.abs(uh.fe.x.array - exact).max() < 1e-12
    assert np.abs(uh.enrichment + gamma).max(initial=0.0) < 1e-12


# -- the circular inclusion -----------------------------------------------------------------------
RADIUS, OUTER = 0.4123, 2.0
E_IN, E_OUT, NU = 10.0, 1.0, 0.3


def _lame(E):
    return E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))


def _cylinder_constants():
    """c1, c2, c3 of u_r: continuity of u_r and sigma_rr at r = a, u_r(b) = b."""
    (l1, m1), (l2, m2) = _lame(E_IN), _lame(E_OUT)
    a, b = RADIUS, OUTER
    M = np.array([[a, -a, -1 / a], [2 * (l1 + m1), -2 * (l2 + m2), 2 * m2 / a**2], [0, b, 1 / b]])
    return np.linalg.solve(M, [0.0, 0.0, b])


C1, C2, C3 = _cylinder_constants()


def _u_exact(x):
    r2 = np.maximum(x[0] ** 2 + x[1] ** 2, 1e-300)
    f = np.where(r2 < RADIUS**2, C1, C2 + C3 / r2)
    return np.array([f * x[0], f * x[1]])


def _grad_exact(x):
    r2 = np.maximum(x[0] ** 2 + x[1] ** 2, 1e-300)
    inside = r2 < RADIUS**2
    g = np.zeros((2, 2, x.shape[1]))
    for i in range(2):
        for j in range(2):
            outside = C2 * (i == j) + C3 * ((i == j) / r2 - 2 * x[i] * x[j] / r2**2)
            g[i, j] = np.where(inside, C1 * (i == j), outside)
    return g


def _circle(x):
    return np.hypot(x[0], x[1]) - RADIUS


def inclusion(comm, n, enrich=True):
    """P1 (+ ridge) on an n x n mesh of [-1, 1]^2: returns (dofs, H1 seminorm error)."""
    msh = mesh.create_rectangle(comm, [[-1.0, -1.0], [1.0, 1.0]], [n, n])
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    x = ufl.SpatialCoordinate(msh)
    r = ufl.sqrt(x[0] ** 2 + x[1] ** 2)
    E = ufl.conditional(ufl.lt(r, RADIUS), E_IN, E_OUT)
    lmbda, mu = E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(2 * mu * eps(u) + lmbda * ufl.tr(eps(u)) * ufl.Identity(2), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, (0.0, 0.0)), v) * ufl.dx
    g = fem.Function(V)
    g.interpolate(_u_exact)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    prefix = f"incl_{comm.size}_{n}_{int(enrich)}_"
    if not enrich:
        uh = dolfinx.fem.petsc.LinearProblem(a, L, bcs=[bc], petsc_options_prefix=prefix,
                                             petsc_options=DIRECT).solve()
        f = ufl.conditional(ufl.lt(r, RADIUS), C1, C2 + C3 / r**2)
        e = ufl.grad(uh - f * x)
        h1 = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx(degree=8))))
        return V.dofmap.index_map.size_global * 2, np.sqrt(h1)
    W = dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=_circle)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=prefix,
                           petsc_options=DIRECT).solve()
    err = dmf.error_norms(uh, _u_exact, _grad_exact)
    return V.dofmap.index_map.size_global * 2 + W.num_enrichment_dofs, err["H1_semi"]


def _rates(errs):
    e = np.asarray(errs)
    return np.log2(e[:-1] / e[1:])


def test_inclusion_rates():
    comm = MPI.COMM_WORLD
    ns = (16, 32, 64)
    ridge = [inclusion(comm, n)[1] for n in ns]
    plain = [inclusion(comm, n, enrich=False)[1] for n in ns]
    print("ridge", ridge, _rates(ridge), "P1", plain, _rates(plain))
    assert np.all(_rates(ridge) >= 0.95), _rates(ridge)  # measured 1.11, 1.25
    assert _rates(plain).mean() < 0.7, _rates(plain)  # measured 0.25, 0.66
    assert ridge[-1] < plain[-1] / 4  # measured 0.048 vs 0.287


def test_two_ranks_equal_serial():
    """Each rank solves on COMM_SELF too: the distributed run must give the same numbers."""
    serial = inclusion(MPI.COMM_SELF, 16)
    dist = inclusion(MPI.COMM_WORLD, 16)
    assert serial[0] == dist[0]
    assert abs(serial[1] - dist[1]) <= 1e-10 * serial[1]


# -- bad input ------------------------------------------------------------------------------------
def test_level_set_that_cuts_no_cell_is_a_named_error():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    V = fem.functionspace(msh, ("Lagrange", 1))
    with pytest.raises(ValueError, match="cuts no cell"):
        dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=lambda x: x[0] + 2.0)])


def test_ridge_needs_p1_triangles():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    V = fem.functionspace(msh, ("Lagrange", 2))
    with pytest.raises(NotImplementedError, match="P1 spaces on affine triangle"):
        dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=_line)])


# -- holes described by a level set: Void -------------------------------------------------------
MU_K, NU_K = 1.0 / (2 * 1.3), 0.3  # E = 1, nu = 0.3
LAM_K, KAPPA_K = 1.0 * NU_K / (1.3 * 0.4), 3 - 4 * NU_K  # plane strain


def _kirsch(x):
    r"""Kirsch's displacement (plane strain) around a hole of radius 1, sigma_xx = 1 at infinity.

    :math:`u_r = \frac{1}{4\mu}[r(\frac{\kappa-1}{2} + \cos 2\theta) + \frac{a^2}{r}(1 + (1+\kappa)
    \cos 2\theta) - \frac{a^4}{r^3}\cos 2\theta]`, :math:`u_\theta = \frac{1}{4\mu}[(1-\kappa)
    \frac{a^2}{r} - r - \frac{a^4}{r^3}]\sin 2\theta`, :math:`\kappa = 3 - 4\nu` (checked by finite
    differences: sigma_xx(0, a) = 3, traction-free hole, sigma -> diag(1, 0) far away).
    """
    r = np.maximum(np.hypot(x[0], x[1]), 1e-12)
    t = np.arctan2(x[1], x[0])
    c2, s2 = np.cos(2 * t), np.sin(2 * t)
    ur = (r * ((KAPPA_K - 1) / 2 + c2) + (1 + (1 + KAPPA_K) * c2) / r - c2 / r**3) / (4 * MU_K)
    ut = ((1 - KAPPA_K) / r - r - 1 / r**3) * s2 / (4 * MU_K)
    return np.array([ur * np.cos(t) - ut * np.sin(t), ur * np.sin(t) + ut * np.cos(t)])


def _elastic(msh, degree):
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(2 * MU_K * eps(u) + LAM_K * ufl.tr(eps(u)) * ufl.Identity(2), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, (0.0, 0.0)), v) * ufl.dx
    return V, a, L


def _stress(G):
    e = 0.5 * (G + np.swapaxes(G, -1, -2))
    return 2 * MU_K * e + LAM_K * np.trace(e, axis1=-2, axis2=-1)[..., None, None] * np.eye(2)


def plate_with_hole(comm, n, degree=2, half=3.0):
    """[-half, half]^2, hole r < 1 given by phi = r - 1 only, exact Kirsch data on the sides."""
    msh = mesh.create_rectangle(comm, [[-half, -half], [half, half]], [n, n])
    V, a, L = _elastic(msh, degree)
    g = fem.Function(V)
    g.interpolate(_kirsch)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    hole = dmf.Void(level_set=lambda x: np.hypot(x[0], x[1]) - 1.0)
    W = dmf.EnrichedSpace(V, [hole])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=f"kir_{comm.size}_{n}_",
                           petsc_options=DIRECT).solve()
    top = np.array([[0.0, 1.0 + 1e-9, 0.0]])  # the hole's top point, from the material side
    return uh, hole, _stress(np.asarray(uh.eval_gradient(top)).reshape(2, 2))[0, 0]


def test_kirsch_stress_at_a_level_set_hole():
    """sigma_xx at the top of the hole: Kirsch's 3 within 2 %.

    Exact Kirsch displacement as Dirichlet data on a plate of 6 radii (cheaper than a plate of
    >= 10 radii with a far-field traction, and exact). P2 on a structured 101 x 101 mesh
    (h = 0.059 a), the hole only through phi = r - a. Measured sigma_xx = 2.982 (n = 75:
    2.998; n = 25, 37: 2.891, 2.930). The P1 chords of the circle turn by h / a at each
    vertex, which bounds the accuracy of boundary stresses to O(h / a). n is odd: for even n
    the point lies on the mesh line x = 0, on the edge between two cut cells whose (cell-wise)
    stresses differ, and the value depends on the cell point location picks (n = 50, 100:
    3.125, 3.131, from cells with 47 % and 11.5 % material; small cut cells are not
    stabilized, no ghost penalty).
    """
    _, hole, sxx = plate_with_hole(MPI.COMM_WORLD, 101)
    print("sigma_xx", sxx, "void cells", hole.num_void_cells, "cut cells", hole.num_cut_cells)
    assert abs(sxx - 3.0) < 0.02 * 3.0, sxx  # measured 2.982
    assert hole.num_void_cells == 1678 and hole.num_cut_cells == 230


def test_void_nodes_are_fixed_and_the_hole_is_traction_free():
    """A straight traction-free edge cut through the mesh, uniaxial stress along it.

    Material where phi = 0.6137 + 0.2 x - y > 0 (a line through the cells), exact linear
    displacement of sigma = t (x) t (t the edge direction, so sigma n = 0 on the cut) as
    Dirichlet data on the square's sides: P1 holds it, every integral is exact on the
    material sub-triangles, so the FE values equal it at every node of a material cell to
    1e-12 (measured 1e-15); the nodes only void cells carry are fixed to 0.
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 9, 9)
    V, a, L = _elastic(msh, 1)
    t = np.array([1.0, 0.2]) / np.hypot(1.0, 0.2)
    sig = np.outer(t, t)
    eps = (sig - LAM_K / (2 * MU_K + 2 * LAM_K) * np.trace(sig) * np.eye(2)) / (2 * MU_K)

    def exact(x):
        return eps @ x[:2]

    g = fem.Function(V)
    g.interpolate(exact)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(
        msh.topology)))
    hole = dmf.Void(level_set=lambda x: 0.6137 + 0.2 * x[0] - x[1])
    W = dmf.EnrichedSpace(V, [hole])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="voidpatch_",
                           petsc_options=DIRECT).solve()
    u = uh.fe.x.array.reshape(-1, 2)
    mat = hole.material_nodes()
    fixed = np.setdiff1d(np.arange(len(u)), mat)
    assert np.abs(u[mat] - g.x.array.reshape(-1, 2)[mat]).max() < 1e-12
    assert np.all(u[fixed] == 0.0)
    assert MPI.COMM_WORLD.allreduce(len(fixed)) > 0
    # error norms over the body only: exact there; the norm of 1 is the material area
    # int_0^1 (0.6137 + 0.2 x) dx = 0.7137 per component (void cells counted before: 1e-1)
    e = dmf.error_norms(uh, exact, lambda x: np.broadcast_to(eps[:, :, None], (2, 2, x.shape[1])))
    assert e["L2"] < 1e-12 and e["H1_semi"] < 1e-12
    one = dmf.error_norms(uh, lambda x: np.ones((2, x.shape[1])))
    assert abs(one["L2_exact"] ** 2 - 2 * 0.7137) < 1e-12


@pytest.mark.parametrize("flux_on_bottom", [False, True])
def test_void_dirichlet_side_with_enrichment_counts_only_the_material(flux_on_bottom):
    """Nitsche's Dirichlet term of the enrichment on a side a Void crosses: material part only.

    The problem of the test above (tilt 0.2, P1 + the PU function u on every node), with u
    given on the bottom instead of its flux (``fem.dirichletbc`` on the FE dofs, the exact u
    for the enrichment's Nitsche term): exact to rounding (measured 3e-16). With the Nitsche
    term over the whole facets, the void part added the flux term there: L2 error 0.18.
    ``flux_on_bottom``: the flux is also given on the Dirichlet bottom (a ``ds`` there, as over
    the whole boundary): the Nitsche term carries the flux on Γ_D, so the enrichment drops it
    on the cut facets too (measured 2e-16; counted twice on the cut facets: L2 error 1.7e-4).
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    nrm = np.array([1.0, -0.2]) / np.hypot(1.0, 0.2)
    tng, d = np.array([nrm[1], -nrm[0]]), nrm @ [0.4137, 0.5]
    x = ufl.SpatialCoordinate(msh)
    phi = nrm[0] * x[0] + nrm[1] * x[1] - d
    u_ex = (tng[0] * x[0] + tng[1] * x[1] + 1) ** 2 + phi**2

    def exact(x):
        return ((tng @ x[:2] + 1) ** 2 + (nrm @ x[:2] - d) ** 2)[None, :]

    fdim = msh.topology.dim - 1
    sides = [mesh.locate_entities_boundary(msh, fdim, m) for m in (
        lambda x: np.isclose(x[1], 1.0), lambda x: np.isclose(x[0], 1.0),
        lambda x: np.isclose(x[1], 0.0))]
    facets = np.concatenate(sides)
    order = np.argsort(facets)
    ids = np.concatenate([np.full(len(f), k + 1, dtype=np.int32) for k, f in enumerate(sides)])
    ds = ufl.Measure("ds", domain=msh, subdomain_data=mesh.meshtags(msh, fdim, facets[order],
                                                                      ids[order]))
    n = ufl.FacetNormal(msh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    flux = ufl.dot(ufl.grad(u_ex), n)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + 3.0 * u * v * ds(1)
    L = -4.0 * v * ufl.dx + (flux + 3.0 * u_ex) * v * ds(1) + flux * v * ds(2)
    if flux_on_bottom:
        L = L + flux * v * ds(3)
    g = fem.Function(V)
    g.interpolate(exact)
    bottom = mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[1], 0.0))
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, fdim, bottom))
    W = dmf.EnrichedSpace(V, [dmf.Void(level_set=lambda x: nrm @ x[:2] - d),
                              dmf.PUEnrichment([u_ex])])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], dirichlet_values=[exact],
                           petsc_options_prefix="voidnitsche_", petsc_options=DIRECT).solve()
    err = dmf.error_norms(uh, exact)["L2"]
    print("flux on the bottom" if flux_on_bottom else "no flux on the bottom", "L2", err)
    assert err < 1e-11


def test_cells_two_voids_cut_are_split_by_both():
    """A strip of material between two voids, thinner than the cells: both lines cut them.

    Material where d1 < n.x < d2 (width 0.06, half a cell of the 8 x 8 mesh), u = (t.x + 1)^2
    along the strip (t its direction): -Δu = -2 and du/dn = 0 on both lines, u on the
    square's sides. The cells both lines cut get the rule split by both
    (``split_by_level_sets``), so P2 holds u to rounding (measured 2e-14); with the rule of
    one void alone (before) the other void's part counted as material: L2 error 9.8e-3.
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 2))
    nrm = np.array([1.0, -0.2]) / np.hypot(1.0, 0.2)
    tng, d1 = np.array([nrm[1], -nrm[0]]), nrm @ [0.4137, 0.5]
    d2 = d1 + 0.06

    def exact(x):
        return ((tng @ x[:2] + 1) ** 2)[None, :]

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = -2.0 * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(exact)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(
        msh.topology)))
    W = dmf.EnrichedSpace(V, [dmf.Void(level_set=lambda x: nrm @ x[:2] - d1),
                              dmf.Void(level_set=lambda x: d2 - nrm @ x[:2])])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="twovoids_",
                           petsc_options=DIRECT).solve()
    assert dmf.error_norms(uh, exact)["L2"] < 1e-11
    # the norm of 1 is the strip's area: its length across the square times its width
    one = dmf.error_norms(uh, lambda x: np.ones((1, x.shape[1])))
    assert abs(one["L2_exact"] ** 2 - 0.06 * np.hypot(1.0, 0.2)) < 1e-12


def test_ridge_and_void_in_one_cell():
    """An interface and a void boundary crossing inside cells: the rule split by both lines.

    The H1 projection (with the jumping coefficient) of u = alpha + beta.x + gamma|phi| in
    span{P1, ridge} onto the body above the void line 0.31 - 0.3 x - y < 0 is exact on any
    domain; what the cells both lines cross change is the domain: split by both lines, the
    norm of 1 is the body's area to 1e-12 (with one line's rule, before, the void part of those
    cells counted: area 0.8714).
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 7, 7)
    V = fem.functionspace(msh, ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    phi = _line(x)
    kappa = ufl.conditional(ufl.lt(phi, 0.0), K_IN, K_OUT)
    ue = 0.3 + 0.7 * x[0] - 0.4 * x[1] - 0.9 * abs(phi)
    W = dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=_line),
                              dmf.Void(level_set=lambda x: x[1] + 0.3 * x[0] - 0.31)])
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (kappa * ufl.inner(ufl.grad(u), ufl.grad(v)) + u * v) * ufl.dx
    L = (kappa * ufl.inner(ufl.grad(ue), ufl.grad(v)) + ue * v) * ufl.dx
    uh = dmf.LinearProblem(a, L, W, petsc_options_prefix="ridgevoid_",
                           petsc_options=DIRECT).solve()

    def exact(x):
        return (0.3 + 0.7 * x[0] - 0.4 * x[1] - 0.9 * np.abs(_line(x)))[None, :]

    assert dmf.error_norms(uh, exact)["L2"] < 1e-12
    # the body's area int_0^1 (1 - 0.31 + 0.3 x) dx = 0.84
    one = dmf.error_norms(uh, lambda x: np.ones((1, x.shape[1])))
    assert abs(one["L2_exact"] ** 2 - 0.84) < 1e-12


def _sliver_problem(degree, x0, gamma, comm=MPI.COMM_WORLD,
                    ghost_mode=mesh.GhostMode.shared_facet, cell=mesh.CellType.triangle):
    """-Δu = 1 right of the void x < x0, u'(x0) = 0, u(1) = 0, on 8 x 8 cells: (problem, W)."""
    msh = mesh.create_unit_square(comm, 8, 8, cell, ghost_mode=ghost_mode)
    V = fem.functionspace(msh, ("Lagrange", degree))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 1.0) * v * ufl.dx
    right = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 1.0))
    bc = fem.dirichletbc(0.0, fem.locate_dofs_topological(V, 1, right), V)
    W = dmf.EnrichedSpace(V, [dmf.Void(level_set=lambda x: x[0] - x0, ghost_penalty=gamma)])
    return dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="sliver_",
                             petsc_options=DIRECT), W


def _sliver(degree, delta, gamma, comm=MPI.COMM_WORLD, ghost_mode=mesh.GhostMode.shared_facet):
    """The sliver problem with x0 = 0.5 - δ/8: the column of cut cells has material at distance
    δh from its right edge (area fraction ~δ² in the smallest piece). u is quadratic: P2 holds
    it. Returns (condition number, relative L2 error, the Void)."""
    x0 = 0.5 - delta / 8
    lp, W = _sliver_problem(degree, x0, gamma, comm, ghost_mode)
    uh = lp.solve()
    e = dmf.error_norms(uh, lambda x: ((1 - x0) ** 2 - (x[0] - x0) ** 2) / 2)
    return lp.condition_number(), e["L2"] / e["L2_exact"], W.enrichments[0]


@pytest.mark.parametrize("degree,small", [(1, 1e-5), (2, 1e-4)])
def test_void_ghost_penalty_bounds_the_condition_number(degree, small):
    """Small cut cells: the condition number grows like δ^(-2p) without the ghost penalty
    (measured P1 7.7e2 -> 7.3e10 from δ = 1e-1 to 1e-5, P2 8.5e5 -> 1.3e18 to 1e-4, with the
    setup warning) and stays bounded with it (γ = 0.01: P1 2.2e2 -> 7.5e2, P2 2.5e3 -> 8.8e3,
    also at δ = 1e-6); the penalty is consistent: P2 still reproduces the quadratic solution."""
    c_big, _, _ = _sliver(degree, 1e-1, None)
    with pytest.warns(RuntimeWarning, match="ghost_penalty=0.01"):
        c_small, _, void = _sliver(degree, small, None)
    assert void.min_material_fraction < 2 * small**2
    assert c_small / c_big > 1e5
    g_big, err_big, _ = _sliver(degree, 1e-1, 0.01)
    g_small, err_small, _ = _sliver(degree, small, 0.01)
    print(f"P{degree}: cond {c_big:.2e} -> {c_small:.2e} without, {g_big:.2e} -> {g_small:.2e} "
          f"with the ghost penalty")
    assert g_small / g_big < 10 and g_small < 1e5
    if degree == 2:
        assert err_big < 1e-12 and err_small < 1e-12


@pytest.mark.filterwarnings("ignore:Void.*:RuntimeWarning")  # the setup's small-cut warning
def test_void_ghost_penalty_on_quadrilaterals():
    """Q2 on quadrilaterals, the sliver at δ = 1e-1 and 1e-4 (material fraction δ): the
    condition number grows 1.3e9x without the ghost penalty (measured 1.8e5 -> 2.3e14) and
    4x with it (7.5e2 -> 3.1e3); Q2 holds the quadratic solution either way (3e-15)."""
    def run(delta, gamma):
        x0 = 0.5 - delta / 8
        lp, _ = _sliver_problem(2, x0, gamma, cell=mesh.CellType.quadrilateral)
        e = dmf.error_norms(lp.solve(), lambda x: ((1 - x0) ** 2 - (x[0] - x0) ** 2) / 2)
        return lp.condition_number(), e["L2"] / e["L2_exact"]

    (c_big, _), (c_small, _) = run(1e-1, None), run(1e-4, None)
    (g_big, e_big), (g_small, e_small) = run(1e-1, 0.01), run(1e-4, 0.01)
    assert c_small / c_big > 1e8 and g_small / g_big < 10 and g_small < 1e4
    assert e_big < 1e-12 and e_small < 1e-12


def test_void_ghost_penalty_two_ranks_equal_serial():
    """The penalised facets across a rank boundary see both cells (ghosts): same solution."""
    u_s, u_d = _sliver_solution(MPI.COMM_SELF), _sliver_solution(MPI.COMM_WORLD)
    assert abs(u_s - u_d) <= 1e-10 * abs(u_s)


def _sliver_solution(comm):
    """||u_h||_L2 of the P1 sliver (x0 = 0.4) with a ghost penalty, on ``comm``."""
    lp, _ = _sliver_problem(1, 0.4, 1.0, comm)
    return dmf.error_norms(lp.solve(), lambda x: 0 * x[0])["L2"]


def test_void_ghost_penalty_without_ghost_cells_is_a_named_error():
    if MPI.COMM_WORLD.size == 1:
        pytest.skip("ghost cells matter on more than one rank")
    with pytest.raises(ValueError, match=r"GhostMode\.shared_facet"):
        _sliver(1, 1e-1, 0.01, ghost_mode=mesh.GhostMode.none)


def test_void_two_ranks_equal_serial():
    """Each rank solves on COMM_SELF too: the same sigma_xx and cell counts on 2 ranks."""
    _, hs, serial = plate_with_hole(MPI.COMM_SELF, 25)
    _, hd, dist = plate_with_hole(MPI.COMM_WORLD, 25)
    assert (hs.num_void_cells, hs.num_cut_cells) == (hd.num_void_cells, hd.num_cut_cells)
    assert abs(serial - dist) <= 1e-10 * abs(serial)


def test_void_that_cuts_no_cell_is_a_named_error():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    V = fem.functionspace(msh, ("Lagrange", 1))
    with pytest.raises(ValueError, match="cuts no cell"):
        dmf.EnrichedSpace(V, [dmf.Void(level_set=lambda x: x[0] - 5.0)])


@pytest.mark.parametrize("tilt, pu, cell", [
    (0.0, False, mesh.CellType.triangle), (0.2, False, mesh.CellType.triangle),
    (0.2, True, mesh.CellType.triangle), (0.2, False, mesh.CellType.quadrilateral),
    (0.2, True, mesh.CellType.quadrilateral)])
def test_void_ds_counts_only_the_material_part_of_the_facets(tilt, pu, cell):
    """Neumann and Robin data on sides a Void cuts: only the material part of each facet.

    Void phi = n.x - d < 0 (n the unit normal of a line through the cells, tilted by ``tilt``),
    u = (t.x + 1)^2 + phi^2 (t the line's direction): -Δu = -4, and du/dn = 2 phi = 0 on the
    line (the Void's natural condition). Flux on the bottom (ds(1)), Robin du/dn + 3u = g on
    the top (ds(2)), flux on the right side (ds(3)). P2 holds u; so does P1 + the PU enrichment
    with u itself on every node (``pu``: u = I_h u + sum_J N_J (u - u(x_J)), so the clipped
    facets' enrichment blocks count too; the functions of nodes only void cells carry are fixed
    to zero, as the FE nodes there). Every integral is exact
    on the material sub-triangles and sub-segments, so the error is rounding (measured 1e-14,
    3e-15). Integrating the whole facets of the cut cells, void parts included (before), gave
    P2 L2 errors of 3.6e-2 and 5.6e-2; and error_norms counted the void cells an enrichment
    also covers (L2 0.09 for the exact ``pu`` solution).
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8, cell)
    V = fem.functionspace(msh, ("Lagrange", 1 if pu else 2))
    nrm = np.array([1.0, -tilt]) / np.hypot(1.0, tilt)
    tng, d = np.array([nrm[1], -nrm[0]]), nrm @ [0.4137, 0.5]
    x = ufl.SpatialCoordinate(msh)
    phi = nrm[0] * x[0] + nrm[1] * x[1] - d
    u_ex = (tng[0] * x[0] + tng[1] * x[1] + 1) ** 2 + phi**2
    fdim = msh.topology.dim - 1
    sides = [mesh.locate_entities_boundary(msh, fdim, m) for m in (
        lambda x: np.isclose(x[1], 0.0), lambda x: np.isclose(x[1], 1.0),
        lambda x: np.isclose(x[0], 1.0))]
    facets = np.concatenate(sides)
    order = np.argsort(facets)
    ids = np.concatenate([np.full(len(f), k + 1, dtype=np.int32) for k, f in enumerate(sides)])
    ds = ufl.Measure("ds", domain=msh, subdomain_data=mesh.meshtags(msh, fdim, facets[order],
                                                                      ids[order]))
    n = ufl.FacetNormal(msh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    if pu:  # a Function in the Robin term: D interpolated along the pieces (exact here)
        alpha = fem.Function(fem.functionspace(msh, ("Lagrange", 1)))
        alpha.x.array[:] = 3.0
    else:  # D of x, Constants and n only: evaluated exactly at the pieces' points
        alpha = fem.Constant(msh, 3.0)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + alpha * u * v * ds(2)
    flux = ufl.dot(ufl.grad(u_ex), n)
    L = -4.0 * v * ufl.dx + flux * v * (ds(1) + ds(3)) + (flux + alpha * u_ex) * v * ds(2)

    def level_set(x):
        return nrm[0] * x[0] + nrm[1] * x[1] - d

    hole = dmf.Void(level_set=level_set)
    enr = [hole]
    if pu:  # on every node: the functions of nodes in the void alone are fixed to 0
        enr.append(dmf.PUEnrichment([u_ex]))
    W = dmf.EnrichedSpace(V, enr)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a singular system would warn (before: 25 null pivots)
        uh = dmf.LinearProblem(a, L, W, petsc_options_prefix=f"voidds{tilt}{pu}{cell.name}_",
                               petsc_options=DIRECT).solve()

    def exact(x):
        return ((tng @ x[:2] + 1) ** 2 + (nrm @ x[:2] - d) ** 2)[None, :]

    assert dmf.error_norms(uh, exact)["L2"] < 1e-11


def test_a_second_problem_on_the_mesh_after_exact_facet_operators():
    """Problems built one after another on one mesh from the same forms, a Void then a ridge.

    The Void's ds operator (a Constant) is evaluated exactly at the facet pieces on an
    auxiliary mesh; creating that mesh re-bound the user's ufl domain to it, and the next
    ``fem.form`` on the user's mesh failed ("Incompatible mesh"). Level set x - 0.03 on
    8 x 8 cells cuts the first column and leaves no cell entirely negative, so both drop the
    same cells while the left side lies in the Void's hole and in the ridge's material (the
    cached dolfinx forms are keyed by the kept facets too). The ridge problem equals the one
    built from fresh forms to 1e-12.
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))

    def forms():
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        return (ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + u * v * ufl.ds,
                fem.Constant(msh, 1.0) * v * ufl.ds)

    def solve(W, a, L, tag):
        return dmf.LinearProblem(a, L, W, petsc_options_prefix=f"samecut_{tag}_",
                                 petsc_options=DIRECT).solve().fe.x.array.copy()

    def level(x):
        return x[0] - 0.03

    a, L = forms()
    void = dmf.EnrichedSpace(V, [dmf.Void(level_set=level)])
    ridge = dmf.EnrichedSpace(V, [dmf.PUEnrichment.ridge(level_set=level)])
    assert len(void.void_cells) == 0
    np.testing.assert_array_equal(void.replaced_cells, ridge.replaced_cells)
    solve(void, a, L, "void")
    after = solve(ridge, a, L, "ridge")
    fresh = solve(ridge, *forms(), "fresh")
    assert np.abs(after - fresh).max() < 1e-12
