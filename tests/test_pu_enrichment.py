"""PUEnrichment: the user's own functions on the FE partition of unity (issue 8, seed eqs. 45–47).

Numbers asserted and where they come from:
- a field g + sum_j c_j sum_{I in S} N_I (L_j - L_j(x_I)) (g in P1, S a disc of nodes, cubic L_j
  integrated exactly with degree=8) is in the enriched space: the H1 projection returns it, FE
  and enrichment coefficients to 1e-12 (measured 1e-14), for UFL and numpy functions, scalar and
  vector fields, one and two functions per node;
- L-shaped domain, u = r^(2/3) sin(2θ/3), enrichment within r <= 0.5 of the corner with the
  almost-polar rule at the corner, P1 at h = 1/8, 1/16, 1/32: H1 rates 0.98, 0.99 with the
  corrected (ramp) blending of Fries (2008); 0.89, 0.92 with standard blending (the naive
  interpolant's 0.5 in the blending ring, partly recovered by Galerkin); uniform P1: 0.67;
- 2 ranks give the serial errors to 1e-10 (each rank also solves the problem on COMM_SELF);
- bad input (no node selected, a function P1 reproduces, NaN/inf at a quadrature point or a
  node) raises a ValueError naming the function and the fix, collectively at setup.
"""

from mpi4py import MPI

import numpy as np
import pytest
from manufactured import DIRECT

import dolfinx.fem.petsc
import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.geometry import cell_geometry, dof_coordinates
from dolfinx_meshfree.quadrature import subcell_rule

CENTRE, RADIUS = np.array([0.45, 0.55]), 0.3


def _cubics(x):
    """Two cubics (not in P1) as UFL expressions of x."""
    return (x[0] ** 2 * x[1] - x[1] ** 3 + 0.5 * x[0] ** 3,
            x[0] * x[1] ** 2 - 0.3 * x[0] ** 3 + x[1] ** 2)


def _cubics_np():
    """The same cubics as numpy callables f(x) -> (values (n,), gradients (n, 2))."""
    def f1(x):
        return (x[0] ** 2 * x[1] - x[1] ** 3 + 0.5 * x[0] ** 3,
                np.stack([2 * x[0] * x[1] + 1.5 * x[0] ** 2, x[0] ** 2 - 3 * x[1] ** 2], axis=1))

    def f2(x):
        return (x[0] * x[1] ** 2 - 0.3 * x[0] ** 3 + x[1] ** 2,
                np.stack([x[1] ** 2 - 0.9 * x[0] ** 2, 2 * x[0] * x[1] + 2 * x[1]], axis=1))

    return f1, f2


@pytest.mark.parametrize("kind, bs, nfun", [("ufl", 1, 1), ("numpy", 1, 1), ("ufl", 2, 1),
                                            ("numpy", 2, 1), ("both", 1, 2), ("both", 2, 2)])
def test_reproduces_fields_in_the_enriched_span(kind, bs, nfun):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1, (bs,)) if bs > 1 else ("Lagrange", 1))
    x = ufl.SpatialCoordinate(msh)
    Lu, Ln = _cubics(x), _cubics_np()
    fun = {"ufl": list(Lu), "numpy": list(Ln), "both": [Lu[0], Ln[1]]}[kind][:nfun]
    zone = dmf.near_point(CENTRE, RADIUS)
    W = dmf.EnrichedSpace(V, [dmf.PUEnrichment(fun, where=zone, degree=8)])
    # the exact field: g + sum_j c_j (m L_j - I(m L_j)), m = the indicator of the zone nodes
    S = fem.functionspace(msh, ("Lagrange", 1))
    xd = S.tabulate_dof_coordinates().T
    m = fem.Function(S)
    m.x.array[:] = zone(xd)
    c = np.array([[0.7, -1.3], [0.4, 2.1]])[:nfun, :bs]
    g = fem.Function(V)
    g.interpolate(lambda x: np.array([1 + x[0] - 2 * x[1] * x[0], x[1] - x[0] ** 2])[:bs].squeeze())
    ue = g
    for j in range(nfun):
        mL = fem.Function(S)
        mL.x.array[:] = m.x.array * Ln[j](xd)[0]
        cj = c[j, 0] if bs == 1 else ufl.as_vector(c[j])
        ue = ue + cj * (m * Lu[j] - mL)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = (ufl.inner(ufl.grad(u), ufl.grad(v)) + ufl.inner(u, v)) * ufl.dx
    rhs = (ufl.inner(ufl.grad(ue), ufl.grad(v)) + ufl.inner(ue, v)) * ufl.dx
    uh = dmf.LinearProblem(a, rhs, W, bcs=[], petsc_options_prefix=f"pur_{kind}{bs}{nfun}_",
                           petsc_options=DIRECT).solve()
    assert np.abs(uh.fe.x.array - g.x.array).max() < 1e-12
    d = uh.enrichment.reshape(-1, nfun, bs)  # per node: functions, then components
    assert d.shape[0] > 0 or MPI.COMM_WORLD.size > 1
    assert np.abs(d - c).max(initial=0.0) < 1e-12


# -- the L-shaped domain ----------------------------------------------------------------------
ALPHA = 2.0 / 3.0


def _polar(x):
    th = np.arctan2(x[1], x[0])
    return np.hypot(x[0], x[1]), np.where(th < -np.pi / 4, th + 2 * np.pi, th)


def _u_exact(x):
    r, th = _polar(x)
    return r**ALPHA * np.sin(ALPHA * th)


def _grad_exact(x):
    r, th = _polar(x)
    r = np.maximum(r, 1e-300)
    return ALPHA * r ** (ALPHA - 1) * np.array([np.sin((ALPHA - 1) * th),
                                                np.cos((ALPHA - 1) * th)])


def _corner_problem(comm, n, blending, enrich=True):
    """Laplace on the L-shape (h = 1/n), exact Dirichlet data; returns (dofs, H1 error)."""
    sq = mesh.create_rectangle(comm, [[-1.0, -1.0], [1.0, 1.0]], [2 * n, 2 * n])
    cells = np.arange(sq.topology.index_map(2).size_local, dtype=np.int32)
    mid = mesh.compute_midpoints(sq, 2, cells)
    msh = mesh.create_submesh(sq, 2, cells[(mid[:, 0] < 0.0) | (mid[:, 1] > 0.0)])[0]
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx
    g = fem.Function(V)
    g.interpolate(_u_exact)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, facets))
    prefix = f"puc_{comm.size}_{n}_{blending}_{int(enrich)}_"
    if not enrich:
        uh = dolfinx.fem.petsc.LinearProblem(a, L, bcs=[bc], petsc_options_prefix=prefix,
                                             petsc_options=DIRECT).solve()
        x = ufl.SpatialCoordinate(msh)
        r, th = ufl.sqrt(x[0] ** 2 + x[1] ** 2), ufl.atan2(x[1], x[0])
        th = ufl.conditional(ufl.lt(th, -np.pi / 4), th + 2 * np.pi, th)
        e = ufl.grad(uh - r**ALPHA * ufl.sin(ALPHA * th))
        h1 = fem.assemble_scalar(fem.form(ufl.inner(e, e) * ufl.dx(degree=8)))
        return V.dofmap.index_map.size_global, np.sqrt(comm.allreduce(h1))
    x = ufl.SpatialCoordinate(msh)
    th = ufl.atan2(x[1], x[0])
    th = ufl.conditional(ufl.lt(th, -np.pi / 4), th + 2 * np.pi, th)
    sing = (x[0] ** 2 + x[1] ** 2) ** (ALPHA / 2) * ufl.sin(ALPHA * th)
    corner = dmf.PUEnrichment([sing], where=dmf.near_point([0, 0], 0.5), singular_point=[0, 0],
                              blending=blending)
    W = dmf.EnrichedSpace(V, [corner])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix=prefix, petsc_options=DIRECT,
                           dirichlet_values=[_u_exact]).solve()
    err = dmf.error_norms(uh, _u_exact, _grad_exact)
    return V.dofmap.index_map.size_global + W.num_enrichment_dofs, err["H1_semi"]


def _rates(errs):
    return np.log(np.asarray(errs[:-1]) / np.asarray(errs[1:])) / np.log(2.0)


def test_corner_singularity_rates():
    comm = MPI.COMM_WORLD
    corrected = [_corner_problem(comm, n, "corrected")[1] for n in (8, 16, 32)]
    standard = [_corner_problem(comm, n, "standard")[1] for n in (16, 32)]
    uniform = [_corner_problem(comm, n, "standard", enrich=False)[1] for n in (16, 32)]
    assert np.all(_rates(corrected) >= 0.95), _rates(corrected)  # measured 0.98, 0.99
    assert 0.88 <= _rates(standard)[0] < 0.95, _rates(standard)  # measured 0.92
    assert abs(_rates(uniform)[0] - 2 / 3) < 0.05, _rates(uniform)  # measured 0.67
    print("corrected", corrected, "standard", standard, "uniform", uniform)
    assert corrected[2] < standard[1] / 1.5 < uniform[1] / 5  # measured 0.0074, 0.013, 0.050


def test_two_ranks_equal_serial():
    """Each rank solves on COMM_SELF too: the distributed run must give the same numbers."""
    serial = _corner_problem(MPI.COMM_SELF, 8, "corrected")
    dist = _corner_problem(MPI.COMM_WORLD, 8, "corrected")
    assert serial[0] == dist[0]
    assert abs(serial[1] - dist[1]) <= 1e-10 * serial[1]


# -- node selection and bad input --------------------------------------------------------------
def _space(n=8):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, n, n)
    return msh, fem.functionspace(msh, ("Lagrange", 1)), ufl.SpatialCoordinate(msh)


def test_where_by_cells_tags_and_callable_agree():
    msh, V, x = _space()
    ncells = msh.topology.index_map(2).size_local
    cells = np.arange(ncells, dtype=np.int32)
    cells = cells[mesh.compute_midpoints(msh, 2, cells)[:, 0] < 0.25]
    tags = mesh.meshtags(msh, 2, cells, np.ones(len(cells), dtype=np.int32))
    f = ufl.sin(3 * x[0]) * x[1]
    counts = []
    for where in (cells, tags, lambda y: y[0] <= 0.25 + 1e-12):
        e = dmf.PUEnrichment([f], where=where)
        dmf.EnrichedSpace(V, [e])
        counts.append(e.num_nodes)
    assert counts == [27, 27, 27]  # the 3 x 9 nodes with x <= 1/4


def test_where_cut_by_a_level_set_selects_the_nodes_of_the_cut_cells():
    # phi = x - 0.37 cuts the column of cells between x = 1/4 and 3/8 (8 x 8 mesh): their
    # 2 x 9 nodes; a level set that cuts no cell is a named error (level_set.cut_cells)
    _, V, x = _space()
    e = dmf.PUEnrichment([ufl.sin(3 * x[0]) * x[1]], where=dmf.cut_by(lambda y: y[0] - 0.37))
    dmf.EnrichedSpace(V, [e])
    assert e.num_nodes == 18
    nown = V.dofmap.index_map.size_local
    xs = V.tabulate_dof_coordinates()[e._nodes[e._nodes < nown]]  # the owned enriched nodes
    assert np.all(np.isclose(xs[:, 0], 0.25) | np.isclose(xs[:, 0], 0.375))
    bad = dmf.PUEnrichment([ufl.sin(x[0])], where=dmf.cut_by(lambda y: y[0] + 2.0))
    with pytest.raises(ValueError, match="cuts no cell"):
        dmf.EnrichedSpace(V, [bad])


def test_empty_node_set_is_a_named_error():
    _, V, x = _space()
    e = dmf.PUEnrichment([ufl.sin(x[0])], where=dmf.near_point([5.0, 5.0], 0.1))
    with pytest.raises(ValueError, match="selects no FE node"):
        dmf.EnrichedSpace(V, [e])


@pytest.mark.parametrize("which", ["linear", "constant", "linear everywhere"])
def test_function_the_fe_space_reproduces_is_a_named_error(which):
    """Everywhere: exactly dependent (sum_I psi_I = 0; MUMPS solves it silently otherwise)."""
    _, V, x = _space()
    f = ufl.as_ufl(3.0) + 0 * x[0] if which == "constant" else 2 * x[0] - x[1] + 1
    where = None if which.endswith("everywhere") else dmf.near_point([0.5, 0.5], 0.3)
    e = dmf.PUEnrichment([ufl.sin(4 * x[1]), f], where=where)
    with pytest.raises(ValueError, match="already reproduces") as info:
        dmf.EnrichedSpace(V, [e])
    assert str(f) in str(info.value) and "sin(" not in str(info.value)


def test_non_finite_function_is_a_named_error():
    msh, V, x = _space()
    # a point of the enriched cells' Gauss rule, where grad (r^2)^(1/4) is 0 * inf = NaN
    q = subcell_rule("triangle", 6, 1)
    p = cell_geometry(msh, np.zeros(1, np.int32), q.points)[0][0, 0] if msh.comm.rank == 0 else 0
    p = msh.comm.bcast(p, root=0)[:2]
    f = ((x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2) ** 0.25
    with pytest.raises(ValueError, match="singular_point=") as info:
        dmf.EnrichedSpace(V, [dmf.PUEnrichment([f], where=dmf.near_point(p, 0.3))])
    assert "NaN/inf at a quadrature point" in str(info.value)
    W = dmf.EnrichedSpace(V, [dmf.PUEnrichment([f], where=dmf.near_point(p, 0.3),
                                               singular_point=p)])  # the fix
    assert W.num_enrichment_dofs > 0
    node = dof_coordinates(V)[0, :2] if msh.comm.rank == 0 else 0  # exact, unlike dolfinx's
    node = msh.comm.bcast(node, root=0)
    g = 1.0 / ufl.sqrt((x[0] - node[0]) ** 2 + (x[1] - node[1]) ** 2)
    with pytest.raises(ValueError, match="at an enriched FE node"):
        dmf.EnrichedSpace(V, [dmf.PUEnrichment([g], where=dmf.near_point(node, 0.3))])
