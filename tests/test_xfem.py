"""X-FEM Heaviside and crack-tip enrichment of vector P1 elasticity (work towards issue 3).

Numbers asserted and where they come from:
- a body split by a through crack moving rigidly is in the Heaviside-enriched space: reproduced
  to round-off (Galerkin exactness);
- the exact Williams field imposed on a square patch: energy-norm rate about 0.5 with the
  topological tip zone (the singularity limits it) and about 1 with a geometric zone (Laborde et
  al. 2005; measured here 0.445 and 0.98 at 33 -> 65 cells per side);
- K_I, K_II from the interaction integral of the enriched solution converge to the imposed ones;
- the inclined centre crack (Westergaard, a = 0.25, beta = 30° and 60°, geometric zone 0.1,
  64 x 64 P1, 10.6k dofs): both tips within 0.1 % (measured K_I / K_II errors 0.056 % / 0.041 %
  at 30°, 0.056 % / 0.014 % at 60°; the Heaviside enrichment is kept on the zone nodes outside
  the tip cells — excluding them, as often done, gave 2.5x larger errors).
"""

import gc
import warnings

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from manufactured import DIRECT, free_context_ids

import dolfinx.fem.petsc  # noqa: F401
import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.fracture import williams
from dolfinx_meshfree.geometry import cell_geometry
from dolfinx_meshfree.quadrature.cut import cell_polygons, side_areas

E, NU = 1.0, 0.3

# no test here expects a UserWarning (the SIF discs fit: the shrinking/inner-radius warnings of
# fracture/sif.py are asserted in test_sif.py); an unexpected one fails the test
pytestmark = pytest.mark.filterwarnings("error::UserWarning")


def _elasticity(msh, plane="strain", degree=1):
    V = fem.functionspace(msh, ("Lagrange", degree, (2,)))
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return 2 * mu * eps(w) + lmbda * ufl.tr(eps(w)) * ufl.Identity(2)

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(sigma(u), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx
    return V, a, L


def _boundary_bc(msh, V, g_exact):
    g = fem.Function(V)
    g.interpolate(g_exact)
    msh.topology.create_connectivity(1, 2)
    dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    return fem.dirichletbc(g, dofs)


def test_heaviside_reproduces_rigid_split():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 9, 9)
    V, a, L = _elasticity(msh)
    crack = dmf.Crack([[-0.1, 0.47], [1.1, 0.53]])  # ends outside: cuts the body in two

    def u_exact(x):
        up = crack.signed_distance(x[:2].T) >= 0
        return np.array([np.where(up, 0.1, 0.0), np.where(up, 0.2, 0.0)])

    bot = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[1], 0))
    top = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[1], 1))
    bcs = [fem.dirichletbc(np.zeros(2), bot, V), fem.dirichletbc(np.array([0.1, 0.2]), top, V)]
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack)])
    uh = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="hs_", petsc_options=DIRECT,
                           dirichlet_values=[u_exact, u_exact]).solve()
    e = dmf.error_norms(uh, u_exact, lambda x: np.zeros((2, 2, x.shape[1])))
    assert e["L2"] < 1e-12 * e["L2_exact"]
    assert e["H1_semi"] < 1e-12


TIP = np.array([0.013, 0.007])
DIR = np.array([1.0, 0.05]) / np.linalg.norm([1.0, 0.05])
KI, KII = 1.0, 0.6


def _tip_patch(n, radius):
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[-1, -1], [1, 1]], [n, n])
    V, a, L = _elasticity(msh)
    crack = dmf.Crack([TIP - 2.0 * DIR, TIP])

    def u_exact(x):
        return williams.displacement(x[:2].T, TIP, DIR, KI, KII, E, NU, "strain").T

    def g_exact(x):
        g = williams.displacement_gradient(x[:2].T, TIP, DIR, KI, KII, E, NU, "strain")
        return np.moveaxis(g, 0, -1)

    bc = _boundary_bc(msh, V, u_exact)
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack),
                              dmf.CrackTip(crack, radius=radius)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="tip_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    e = dmf.error_norms(uh, u_exact, g_exact)
    K = dmf.stress_intensity_factors(uh, crack, E, NU, "strain", radius=0.5)[0]
    return e["H1_semi"] / e["H1_semi_exact"], K


def test_branch_functions_jump_across_a_kinked_crack_not_across_the_tip_line():
    """Behind a kink the branch functions follow the crack (theta from the crack's side,
    Stolarska et al. 2001): F is continuous across the straight line behind the tip, where the
    body is whole, and F_1 jumps by 2 sqrt(r) sin(theta_0 / 2) across the crack faces,
    theta_0 the faces' angle in the tip frame. Behind a straight crack F is the tip-frame one
    to the bit."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 41, 41)  # (the tip is not a mesh vertex)
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    tip = np.array([0.5, 0.5])
    for points in ([[-0.1, 0.66], [0.4, 0.5], tip], [[-0.1, 0.5], tip]):
        W = dmf.EnrichedSpace(V, [dmf.CrackTip(dmf.Crack(points), radius=0.25)])
        (e,) = W.enrichments
        F = lambda x: e._functions(np.array(x, dtype=np.float64))[0]  # noqa: E731
        eps = 1e-9
        if len(points) == 2:
            x = np.random.default_rng(0).uniform(0.3, 0.7, (200, 2))
            np.testing.assert_array_equal(F(x), williams.branch_functions(x, tip, [1, 0]))
            continue
        y_face = 0.5 + 0.16 * (0.4 - 0.3) / 0.5  # the crack at x = 0.3, behind the kink
        line = F([[0.3, 0.5 + eps], [0.3, 0.5 - eps]])
        assert np.abs(line[0] - line[1]).max() < 1e-7
        faces = F([[0.3, y_face + eps], [0.3, y_face - eps]])
        r, th0 = np.hypot(0.2, y_face - 0.5), np.pi - np.arctan2(y_face - 0.5, 0.2)
        assert faces[0, 0] - faces[1, 0] == pytest.approx(2 * np.sqrt(r) * np.sin(th0 / 2),
                                                          rel=1e-6)
        np.testing.assert_allclose(faces[0, 1:3], faces[1, 1:3], atol=1e-7)  # F_2, F_3 even
        # the same crack given from the tip (the tip at end 0): the same functions
        W0 = dmf.EnrichedSpace(V, [dmf.CrackTip(dmf.Crack(points[::-1]), radius=0.25)])
        (e0,) = W0.enrichments
        x = np.random.default_rng(1).uniform(0.26, 0.74, (400, 2))
        np.testing.assert_allclose(e0._functions(x)[0], F(x), rtol=0, atol=1e-14)
        assert e._wedge(x).any()


def test_near_tip_field_rates_topological_and_geometric():
    topo = [_tip_patch(n, None) for n in (17, 33)]
    r_topo = np.log2(topo[0][0] / topo[1][0]) / np.log2(33 / 17)
    geo = [_tip_patch(n, 0.3) for n in (33, 65)]
    r_geo = np.log2(geo[0][0] / geo[1][0]) / np.log2(65 / 33)
    print("energy-norm rates: topological", r_topo, "geometric", r_geo)
    assert 0.35 < r_topo < 0.65  # the tip singularity limits the topological zone to ~1/2
    assert r_geo >= 0.95  # geometric zone: optimal P1 rate
    K = geo[1][1]
    print("K_I, K_II", K["K_I"], K["K_II"])
    assert abs(K["K_I"] / KI - 1) < 2e-3 and abs(K["K_II"] / KII - 1) < 2e-3


@pytest.mark.parametrize("beta_deg", [30.0, 60.0])
def test_inclined_centre_crack_sifs(beta_deg):
    # issue target: 0.1 % at <= 17 000 dofs (GetFEM 5.4: 0.035 % / 0.032 % at 16.5k dofs)
    a_, beta, sigma = 0.25, np.radians(beta_deg), 1.0
    c = np.array([0.5, 0.5])
    (t0, _), (t1, _) = williams.centre_crack_tips(a_, beta, c)
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 64, 64)
    V, a, L = _elasticity(msh)
    crack = dmf.Crack([t0, t1])

    def u_exact(x):
        return williams.centre_crack_displacement(x[:2].T, a_, beta, sigma, E, NU, "strain",
                                                  centre=c).T

    bc = _boundary_bc(msh, V, u_exact)
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.1)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="cc_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    ndofs = V.dofmap.index_map.size_global * 2 + W.num_enrichment_dofs
    assert ndofs <= 17000
    KI_ex = sigma * np.sqrt(np.pi * a_) * np.cos(beta) ** 2
    KII_ex = sigma * np.sqrt(np.pi * a_) * np.sin(beta) * np.cos(beta)
    Ks = dmf.stress_intensity_factors(uh, crack, E, NU, "strain")
    assert len(Ks) == 2
    for K in Ks:
        print("tip", K["tip"], "K_I err", K["K_I"] / KI_ex - 1, "K_II err", K["K_II"] / KII_ex - 1)
        assert abs(K["K_I"] / KI_ex - 1) < 1e-3
        assert abs(K["K_II"] / KII_ex - 1) < 1e-3


@pytest.mark.parametrize(
    "name,tip,direction",
    [
        ("tip on a node, crack along element edges", [0.0, 0.0], [1.0, 0.0]),
        ("tip on an edge", [0.0625, 0.0], [1.0, 0.3]),
        ("crack through a vertex", [0.05, 0.02], [1.0, 0.4]),
        ("crack 1e-7 above a row of nodes (tiny cut fractions)", [0.01, 1e-7], [1.0, 0.0]),
        ("crack 1e-7 below a row of nodes", [0.01, -1e-7], [1.0, 0.0]),
    ],
)
def test_hostile_crack_positions(name, tip, direction):
    # Every case must give a finite solution as accurate as a generic position (measured on a
    # 16 x 16 patch, geometric zone 0.3: relative H1 error 0.086, K errors ~1 %).
    global TIP, DIR
    saved = TIP, DIR
    TIP, DIR = np.array(tip), np.array(direction) / np.linalg.norm(direction)
    try:
        err, K = _tip_patch(16, 0.3)
    finally:
        TIP, DIR = saved
    print(name, err, K["K_I"], K["K_II"])
    assert np.isfinite(err) and err < 0.11
    assert abs(K["K_I"] / KI - 1) < 0.03 and abs(K["K_II"] / KII - 1) < 0.03


def test_crack_outside_domain_is_a_named_error():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    V, _, _ = _elasticity(msh)
    crack = dmf.Crack([[2.0, 2.0], [3.0, 2.5]])
    with pytest.raises(ValueError, match="outside the domain"):
        dmf.EnrichedSpace(V, [dmf.Heaviside(crack)])


def test_edge_crack_matches_tada():
    # a/W = 0.5 in a W x 2W plate, remote tension sigma on top and bottom, plane strain:
    # Tada's K_I = C sigma sqrt(pi a), C = 1.12 - 0.231 r + 10.55 r^2 - 21.72 r^3 + 30.39 r^4
    # (good to ~0.5 %); measured -0.28 % at 64 x 129 cells.
    nx = 64
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [1, 2]], [nx, 2 * nx + 1])
    V, a, _ = _elasticity(msh)
    v = ufl.TestFunction(V)
    top = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], 2))
    bot = mesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], 0))
    ids = np.concatenate([np.full(len(top), 1), np.full(len(bot), 2)]).astype(np.int32)
    tags = mesh.meshtags(msh, 1, np.concatenate([top, bot]).astype(np.int32), ids)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
    L = (ufl.inner(fem.Constant(msh, np.array([0.0, 1.0])), v) * ds(1)
         + ufl.inner(fem.Constant(msh, np.array([0.0, -1.0])), v) * ds(2))
    pin = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[0], 1) & np.isclose(x[1], 0))
    V0, _ = V.sub(0).collapse()
    px = fem.locate_dofs_geometrical(
        (V.sub(0), V0), lambda x: np.isclose(x[0], 1) & np.isclose(x[1], 2))
    bcs = [fem.dirichletbc(np.zeros(2), pin, V), fem.dirichletbc(0.0, px[0], V.sub(0))]
    crack = dmf.Crack([[-0.1, 1.0], [0.5, 1.0]])  # the mouth lies outside: an edge crack
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack),
                              dmf.CrackTip(crack, radius=0.15)])
    uh = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="edge_",
                           petsc_options=DIRECT).solve()
    (K,) = dmf.stress_intensity_factors(uh, crack, E, NU, "strain")
    r = 0.5
    tada = (1.12 - 0.231 * r + 10.55 * r**2 - 21.72 * r**3 + 30.39 * r**4) * np.sqrt(np.pi * 0.5)
    print("edge crack K_I", K["K_I"], "Tada", tada, "K_II", K["K_II"])
    assert abs(K["K_I"] / tada - 1) < 5e-3
    assert abs(K["K_II"]) < 1e-3 * tada  # symmetric loading: pure mode I


def test_block_scaling_restores_conditioning_and_iterative_solves():
    # Geometric tip zones make A very ill-conditioned (measured cond 3.7e7 at 16 x 16); Béchet's
    # block scaling T^T A T, one block per FE node over all its enrichments, brings it to the
    # FE level (3.0e2).
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[-1, -1], [1, 1]], [16, 16])
    V, a, L = _elasticity(msh)
    crack = dmf.Crack([TIP - 2.0 * DIR, TIP])

    def u_exact(x):
        return williams.displacement(x[:2].T, TIP, DIR, KI, KII, E, NU, "strain").T

    bc = _boundary_bc(msh, V, u_exact)
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack),
                              dmf.CrackTip(crack, radius=0.3)])
    direct = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="bsd_",
                               petsc_options=DIRECT, dirichlet_values=[u_exact], scaling="block")
    u1 = direct.solve()
    assert direct.scaling == "block"
    if MPI.COMM_WORLD.size == 1:
        c_plain = dmf.assembly.scaling.condition_estimate(direct.A)
        c_scaled = direct.condition_number()
        print("cond A", c_plain, "cond T^T A T", c_scaled)
        assert c_plain > 1e6 and c_scaled < 1e3
    opts = {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-12, "ksp_max_it": 3000}
    it = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="bsi_", petsc_options=opts,
                           dirichlet_values=[u_exact])
    u2 = it.solve()
    print("CG + GAMG iterations", it.solver.getIterationNumber())
    pts = np.random.default_rng(2).uniform(-0.9, 0.9, (40, 2))
    assert np.abs(u1.eval(pts) - u2.eval(pts)).max() < 1e-8 * np.abs(u1.eval(pts)).max()
    K1 = dmf.stress_intensity_factors(u1, crack, E, NU, "strain")[0]
    K2 = dmf.stress_intensity_factors(u2, crack, E, NU, "strain")[0]
    assert abs(K1["K_I"] - K2["K_I"]) < 1e-8 and abs(K1["K_II"] - K2["K_II"]) < 1e-8


@pytest.mark.parametrize("degree, tip", [(1, None), (2, None), (1, (-0.8, -0.85))])
def test_block_scaled_operator_equals_ptap(degree, tip):
    """``block_scaled_system`` computes T^T A T on A's own pattern (T is the identity but on
    the enrichment groups, whose rows and columns of A are full blocks, ``scaling_kernels.c``).
    It equals PETSc's MatPtAP with the same T to round-off, serial and on 2 ranks (where the T
    blocks of the off-rank columns come from their owners), with a P2 tip zone and two
    enrichments of one node, and a short crack at a corner (on 2 ranks its enrichment dofs lie
    on one rank or have other group sizes there); its enrichment diagonal is 1 (the point of
    the scaling). The compiled path is taken, not the MatPtAP fallback."""
    from dolfinx_meshfree.assembly import scaling

    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[-1, -1], [1, 1]], [10, 10])
    V, a, L = _elasticity(msh, degree=degree)
    if tip is None:
        crack, radius = dmf.Crack([TIP - 2.0 * DIR, TIP]), 0.35
    else:  # a short edge crack at the corner (-1, -1)
        crack, radius = dmf.Crack([[-1.1, -0.85], tip]), 0.1
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=radius)])
    p = dmf.LinearProblem(a, L, W, bcs=[], petsc_options_prefix=f"bsp{degree}_",
                          petsc_options=DIRECT, scaling="block")
    p.assemble()
    lay, groups = W.layout, W.owned_dof_groups()
    T, As = scaling.block_scaled_system(p.A, lay.offset, lay.n_fe_owned, groups)
    ref = p.A.PtAP(T)
    ai, aj, av = p.A.getValuesCSR()
    rows, blocks = scaling._group_blocks(ai, aj, av, lay.offset, lay.n_fe_owned, groups)
    compiled = scaling._scaled_values(p.A.getComm(), ai, aj, av, lay.offset, lay.n_fe_owned,
                                      rows, blocks) is not None
    assert MPI.COMM_WORLD.allreduce(compiled, op=MPI.LAND)
    assert W.num_enrichment_dofs > 0
    diff = ref.copy()
    diff.axpy(-1.0, As)
    assert diff.norm(PETSc.NormType.INFINITY) < 1e-13 * ref.norm(PETSc.NormType.INFINITY)
    d = As.getDiagonal()
    assert np.allclose(d.getArray()[lay.n_fe_owned:], 1.0, atol=1e-12)
    # without a C compiler: MatPtAP, the same operator
    state = dict(scaling.kernels.state)
    scaling.kernels.state.update(lib=None, error=RuntimeError("no C compiler (test)"))
    try:
        T2, As2 = scaling.block_scaled_system(p.A, lay.offset, lay.n_fe_owned, groups)
    finally:
        scaling.kernels.state.update(state)
    diff.axpy(-1.0, ref)
    diff.axpy(1.0, As2)  # (As2 - As)
    assert diff.norm(PETSc.NormType.INFINITY) < 1e-13 * ref.norm(PETSc.NormType.INFINITY)
    for obj in (T, As, ref, diff, d, T2, As2):
        obj.destroy()


def test_two_cracks_three_rigid_pieces():
    # two through cracks split the square into three pieces; each piece translates rigidly:
    # the field is in the space spanned by FE + both Heaviside enrichments (round-off)
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 12, 12)
    V, a, L = _elasticity(msh)
    c1 = dmf.Crack([[-0.1, 0.31], [1.1, 0.36]])
    c2 = dmf.Crack([[-0.1, 0.71], [0.45, 0.69], [1.1, 0.66]])  # kinked

    def u_exact(x):
        p = x[:2].T
        up1 = c1.signed_distance(p) >= 0
        up2 = c2.signed_distance(p) >= 0
        ux = np.where(up2, 0.3, np.where(up1, 0.1, 0.0))
        uy = np.where(up2, -0.2, np.where(up1, 0.05, 0.0))
        return np.array([ux, uy])

    bot = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[1], 0))
    top = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[1], 1))
    # the middle piece is held at two nodes (one node would leave its rotation free)
    mid = fem.locate_dofs_geometrical(
        V, lambda x: (np.isclose(x[0], 0) | np.isclose(x[0], 1)) & np.isclose(x[1], 0.5)
    )
    bcs = [fem.dirichletbc(np.zeros(2), bot, V), fem.dirichletbc(np.array([0.3, -0.2]), top, V),
           fem.dirichletbc(np.array([0.1, 0.05]), mid, V)]
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(c1), dmf.Heaviside(c2)])
    uh = dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="two_", petsc_options=DIRECT,
                           dirichlet_values=[u_exact] * 3).solve()
    e = dmf.error_norms(uh, u_exact, lambda x: np.zeros((2, 2, x.shape[1])))
    assert e["L2"] < 1e-12 * e["L2_exact"] and e["H1_semi"] < 1e-11


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
def test_two_cracks_cutting_the_same_cells(cell):
    # Two parallel interior cracks (one kinked, both along t) cut the same cells. u = t . x has
    # zero flux through the crack faces, so it solves the cracked problem and is in the space
    # (FE part; enrichment coefficients 0): the discrete solution is exact iff every enriched
    # integral is, i.e. iff the cells cut by both cracks are split along both. Before the joint
    # rule (one crack's split only) the H1 error was 8.7e-4 (triangles), 1.2e-2 (quads).
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8, cell)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    L = fem.Constant(msh, 0.0) * v * ufl.dx
    t = np.array([1.0, 0.3]) / np.hypot(1.0, 0.3)
    c1 = dmf.Crack([[0.2, 0.40], [0.8, 0.58]])
    c2 = dmf.Crack([[0.3, 0.475], [0.5, 0.535], [0.7, 0.595]])
    both = np.intersect1d(c1.classify(msh).cut, c2.classify(msh).cut)
    assert msh.comm.allreduce(len(both)) >= 2

    def u_exact(x):
        return t[0] * x[0] + t[1] * x[1]

    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    bc = fem.dirichletbc(g, fem.locate_dofs_topological(
        V, 1, mesh.exterior_facet_indices(msh.topology)))
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(c1), dmf.Heaviside(c2)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="twocut_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    e = dmf.error_norms(uh, u_exact, lambda x: np.repeat(t[:, None], x.shape[1], axis=1))
    assert e["H1_semi"] < 1e-12 and e["L2"] < 1e-12


@pytest.mark.parametrize("degree,cell,tol", [(2, mesh.CellType.triangle, 2e-4),
                                             (1, mesh.CellType.quadrilateral, 1e-3)])
def test_centre_crack_p2_and_quadrilaterals(degree, cell, tol):
    # same benchmark on 32 x 32 cells: vector P2 triangles (10.7k dofs; measured K errors
    # 0.003 % / 0.009 %) and Q1 quadrilaterals (2.8k dofs; 0.075 % / 0.072 %)
    a_, beta = 0.25, np.radians(30.0)
    c = np.array([0.5, 0.5])
    (t0, _), (t1, _) = williams.centre_crack_tips(a_, beta, c)
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 32, 32, cell)
    V, a, L = _elasticity(msh, degree=degree)
    crack = dmf.Crack([t0, t1])

    def u_exact(x):
        return williams.centre_crack_displacement(x[:2].T, a_, beta, 1.0, E, NU, "strain",
                                                  centre=c).T

    bc = _boundary_bc(msh, V, u_exact)
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.1)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="pq_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    KI_ex = np.sqrt(np.pi * a_) * np.cos(beta) ** 2
    KII_ex = np.sqrt(np.pi * a_) * np.sin(beta) * np.cos(beta)
    for K in dmf.stress_intensity_factors(uh, crack, E, NU, "strain"):
        assert abs(K["K_I"] / KI_ex - 1) < tol and abs(K["K_II"] / KII_ex - 1) < tol


def test_condition_estimate_leaves_the_matrix_untouched():
    # petsc4py's Mat.convert without a target converts in place; the estimate must not
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    _, a, _ = _elasticity(msh)
    A = fem.petsc.assemble_matrix(fem.form(a))
    A.assemble()
    t = A.getType()
    c = dmf.assembly.scaling.condition_estimate(A)
    assert A.getType() == t and np.isfinite(c)


def test_problems_release_their_communicators():
    # petsc4py frees a parallel PETSc object that is only garbage-collected in a collective
    # PETSc.garbage_cleanup, never otherwise; each such object keeps a communicator, and on
    # 2 ranks the suite (and a crack-growth run of a few hundred steps) aborted with MPICH's
    # "Too many communicators" (measured before the fix: 6 context ids lost per X-FEM
    # solve, 7 per LinearProblem(...).solve() on a temporary). Asserted: building and
    # solving enriched systems (block scaling + MUMPS, CG + GAMG, a condition estimate) in a
    # loop loses no context id once the form caches are warm.
    def solve_once():
        msh = mesh.create_rectangle(MPI.COMM_WORLD, [[-1, -1], [1, 1]], [6, 6])
        V, a, L = _elasticity(msh)
        crack = dmf.Crack([TIP - 2.0 * DIR, TIP])
        bc = _boundary_bc(msh, V, lambda x: np.zeros((2, x.shape[1])))
        W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.3)])
        dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="ids_d_",
                          petsc_options=DIRECT).solve()
        it = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="ids_i_",
                               petsc_options={"ksp_type": "cg", "pc_type": "gamg"})
        it.solve()
        it.condition_number()

    for _ in range(2):  # warm the memoized forms (a bounded cache of meshes)
        solve_once()
    gc.collect()
    before = free_context_ids()
    for _ in range(4):
        solve_once()
    gc.collect()
    lost = before - free_context_ids()
    assert MPI.COMM_WORLD.allreduce(lost, op=MPI.MAX) <= 0, f"{lost} communicators leaked"


def test_singledispatchmethod_keeps_no_instance_alive():
    # Python 3.13.0 and 3.13.1 cache singledispatchmethod's bound methods per instance in a
    # WeakKeyDictionary whose values hold the instance (CPython gh-127750): UFL's derivative
    # rule sets kept every differentiated form, its spaces and meshes alive, and the test
    # above lost 7 communicators per solve there (measured on 3.13.0). dolfinx_meshfree turns
    # the cache off on those releases (dispatch_cache.py); elsewhere there is none.
    import functools
    import weakref

    class Rules:
        @functools.singledispatchmethod
        def process(self, x):
            return x

    rules = Rules()
    assert rules.process(1) == 1
    ref = weakref.ref(rules)
    del rules
    gc.collect()
    assert ref() is None
    from ufl.algorithms.apply_derivatives import GradRuleset

    assert getattr(vars(GradRuleset)["process"], "_method_cache", None) is None


def test_an_error_on_one_rank_is_raised_on_every_rank(monkeypatch):
    # a failure of the local element loop on one rank only (here rank 0's tabulation; in
    # practice a singular RK moment matrix at its points) must not leave the other ranks
    # waiting in the matrix assembly that follows: every rank raises (collective.py)
    msh = mesh.create_rectangle(MPI.COMM_WORLD, [[-1, -1], [1, 1]], [6, 6])
    V, a, L = _elasticity(msh)
    crack = dmf.Crack([TIP - 2.0 * DIR, TIP])
    bc = _boundary_bc(msh, V, lambda x: np.zeros((2, x.shape[1])))
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(crack), dmf.CrackTip(crack, radius=0.3)])
    problem = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="one_rank_",
                                petsc_options=DIRECT)
    if MPI.COMM_WORLD.rank == 0:
        def fail(cells, X, fe=None):
            raise ValueError("a failure on rank 0 only")

        monkeypatch.setattr(W, "tabulate", fail)
    expected = "rank 0 only" if MPI.COMM_WORLD.rank == 0 else "failed on another MPI rank"
    with pytest.raises((ValueError, RuntimeError), match=expected):
        problem.solve()


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
@pytest.mark.parametrize("void", [False, True])
def test_through_crack_with_robin_data_and_a_void(cell, void):
    # A through crack crosses the left and right sides inside a facet. On each piece
    # u = a + b (t . x) (t along the crack) is harmonic with zero flux through the crack faces,
    # so with the Robin condition du/dn + alpha u = g on all four sides (g jumps where the crack
    # meets the side) it is the solution, and it lies in span{P1, Heaviside}: the discrete
    # solution is exact iff the ds terms are split at the crack's crossings and every cell the
    # crack cuts is split along it. With `void`, a Void below a line parallel to the crack
    # (0.05 below it: zero flux through its boundary too) leaves a strip of material under the
    # crack, and the cells both cut are split by both lines. Before: whole facets, L2 error
    # 7.5e-3 (triangles) / 5.7e-3 (quads); one of the two rules in the cells both cut, 1.1e-3 /
    # 1.2e-3.
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8, cell)
    V = fem.functionspace(msh, ("Lagrange", 1))
    p0, p1 = np.array([-0.1, 0.43]), np.array([1.1, 0.58])
    crack = dmf.Crack([p0, p1])
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    nrm = np.array([-t[1], t[0]])
    x, n = ufl.SpatialCoordinate(msh), ufl.FacetNormal(msh)
    above = ufl.gt(nrm[0] * (x[0] - p0[0]) + nrm[1] * (x[1] - p0[1]), 0)
    tx = t[0] * x[0] + t[1] * x[1]
    (a_top, b_top), (a_bot, b_bot), alpha = (1.0, 0.7), (-0.5, 0.3), 2.0
    u_top, u_bot = a_top + b_top * tx, a_bot + b_bot * tx
    g = ufl.conditional(above, ufl.dot(ufl.grad(u_top), n) + alpha * u_top,
                        ufl.dot(ufl.grad(u_bot), n) + alpha * u_bot)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + alpha * u * v * ufl.ds
    enrichments = [dmf.Heaviside(crack)]
    if void:
        enrichments.insert(0, dmf.Void(
            lambda X: nrm[0] * (X[0] - p0[0]) + nrm[1] * (X[1] - p0[1]) + 0.05))
    W = dmf.EnrichedSpace(V, enrichments)
    if void:
        both = np.intersect1d(enrichments[0].cells, crack.classify(msh).cut)
        assert msh.comm.allreduce(len(both)) >= 6
    uh = dmf.LinearProblem(a, g * v * ufl.ds, W, petsc_options_prefix="crackds_",
                           petsc_options=DIRECT).solve()

    def u_exact(X):
        up, s = crack.signed_distance(X[:2].T) >= 0, t[0] * X[0] + t[1] * X[1]
        return np.where(up, a_top + b_top * s, a_bot + b_bot * s)

    def grad_exact(X):
        b = np.where(crack.signed_distance(X[:2].T) >= 0, b_top, b_bot)
        return np.array([b * t[0], b * t[1]])

    e = dmf.error_norms(uh, u_exact, grad_exact)
    assert e["L2"] < 1e-12 and e["H1_semi"] < 1e-12


def _tip_cell_integrals(msh, enrichments, crack, f):
    """Integral of f(x) over each tip cell of ``crack``, with the space's rule there."""
    W = dmf.EnrichedSpace(fem.functionspace(msh, ("Lagrange", 1)), enrichments)
    out = []
    for c, X, w in W.quadrature_batches(crack.classify(msh).tip_cells[0]):
        x, _, detJ, _ = cell_geometry(msh, c, X)
        out.append((c, (w * np.abs(detJ) * f(x[..., :2])).sum(axis=1)))
    return out


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
def test_tip_cell_cut_by_another_crack(cell):
    # A crack runs into a through crack: the tip cell of the first is cut by the second. The
    # tip rule's fans are clipped by the other crack's lines too, so a function that jumps
    # across it (its side H_b) is integrated exactly: the signed area of the two sides.
    # The plain tip rule (before): error 1.3e-4 (1.7 % of the cell's area).
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8, cell)
    a = dmf.Crack([[-0.1, 0.53], [0.44, 0.53]])
    b = dmf.Crack([[0.47, -0.1], [0.49, 1.1]])

    def side_b(x):
        return np.where(b.signed_distance(x.reshape(-1, 2)) >= 0, 1.0, -1.0).reshape(x.shape[:2])

    got = _tip_cell_integrals(msh, [dmf.Heaviside(a), dmf.CrackTip(a), dmf.Heaviside(b)],
                              a, side_b)
    for c, val in got:
        ar = side_areas(cell_polygons(msh, c), b)
        assert np.abs(val - (ar[:, 0] - ar[:, 1])).max() < 1e-15
    assert msh.comm.allreduce(sum(len(c) for c, _ in got)) >= 1


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
def test_tip_cell_cut_by_a_void(cell):
    # A crack growing toward a hole (a Void right of a line through x ~ 0.48) whose boundary
    # crosses the tip cell. Triangles: the fans are clipped by the void's zero line and its
    # side gets weight 0, so the tip cell's material area is exact (the plain tip rule:
    # the whole cell, 7.8e-3 for 5.6e-3). Quadrilaterals (no straight zero line): the plain
    # rule and a RuntimeWarning.
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8, cell)
    a = dmf.Crack([[-0.1, 0.53], [0.44, 0.53]])
    edge = dmf.Crack([[0.47, -0.1], [0.49, 1.1]])  # the hole's boundary, as a line
    t = np.array([0.02, 1.2]) / np.hypot(0.02, 1.2)
    void = dmf.Void(lambda X: -t[1] * (X[0] - 0.47) + t[0] * (X[1] + 0.1))  # > 0 left of it
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        got = _tip_cell_integrals(msh, [void, dmf.Heaviside(a), dmf.CrackTip(a)], a,
                                  lambda x: np.ones(x.shape[:2]))
    said = any("contain a crack tip and a void" in str(w.message) for w in seen)
    if cell == mesh.CellType.triangle:
        for c, val in got:
            assert np.abs(val - side_areas(cell_polygons(msh, c), edge)[:, 0]).max() < 1e-15
        assert not said
    else:
        assert msh.comm.allreduce(int(said)) >= 1  # on the rank(s) owning the tip cell
