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
  (asserted < 0.7: the kink inside the cells limits P1 to O(h^1/2));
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
    if kind == "function":
        level_set = fem.Function(fem.functionspace(msh, ("Lagrange", 1)))
        level_set.interpolate(_line)
    else:
        level_set = _line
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
