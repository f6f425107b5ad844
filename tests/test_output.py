"""Cracked-field output: the sub-cell mesh covers the domain, carries the jump, files are written.

Numbers asserted and where they come from:
- the sub-cells of the owned cells tile the domain: their total area is the domain's (1e-12);
- a body split by a through crack moving rigidly is reproduced to round-off by the Heaviside
  enrichment (test_xfem), so every sub-cell vertex holds the exact value of its side and the
  jump between the two copies of a crack-face vertex is the exact rigid jump (1e-12);
- with a crack tip the field is continuous away from the crack faces: coincident vertices of
  different sub-cells off the crack carry the same value (up to the 1e-9 pull towards the
  sub-cell centroid), and the crack opens (positive normal jump) behind the tip;
- 2 ranks give the same integrals of the output field as 1 rank (each rank writes its own
  sub-cells, nothing gathered).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from mpi4py import MPI

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
from manufactured import DIRECT

import dolfinx_meshfree as dmf
import ufl
from dolfinx import fem, mesh
from dolfinx_meshfree.fracture import output

E, NU = 1.0, 0.3
JUMP = np.array([0.1, 0.2])


def _elasticity(msh):
    V = fem.functionspace(msh, ("Lagrange", 1, (2,)))
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))

    def eps(w):
        return ufl.sym(ufl.grad(w))

    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(2 * mu * eps(u) + lmbda * ufl.tr(eps(u)) * ufl.Identity(2), eps(v)) * ufl.dx
    L = ufl.inner(fem.Constant(msh, np.zeros(2)), v) * ufl.dx
    return V, a, L


def _solve(msh, crack, enrichments, top_value, u_exact=None):
    V, a, L = _elasticity(msh)
    bot = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[1], 0))
    top = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[1], 1))
    bcs = [fem.dirichletbc(np.zeros(2), bot, V), fem.dirichletbc(top_value, top, V)]
    W = dmf.EnrichedSpace(V, enrichments)
    vals = None if u_exact is None else [u_exact, u_exact]
    return dmf.LinearProblem(a, L, W, bcs=bcs, petsc_options_prefix="out_",
                             petsc_options=DIRECT, dirichlet_values=vals).solve()


def _cells(msub, u):
    """Vertex coordinates (nc, 3, 2) and values (nc, 3, 2) of the owned output cells."""
    n = msub.topology.index_map(2).size_local
    X = msub.geometry.x[msub.geometry.dofmaps[0][:n]][..., :2]
    vals = u.x.array.reshape(-1, 2)[u.function_space.dofmap.list[:n]]
    return X, vals


def _area(msub):
    one = fem.form(fem.Constant(msub, 1.0) * ufl.dx(domain=msub))
    return msub.comm.allreduce(fem.assemble_scalar(one), op=MPI.SUM)


def _groups(X, tol=1e-12):
    """Groups of coincident points: (sorted order, group id per sorted point)."""
    key = np.round(X / tol).astype(np.int64)
    order = np.lexsort(key.T[::-1])
    k = key[order]
    new = np.concatenate([[True], np.any(k[1:] != k[:-1], axis=1)])
    return order, np.cumsum(new) - 1


@pytest.mark.parametrize("cell", [mesh.CellType.triangle, mesh.CellType.quadrilateral])
def test_rigid_split_area_and_exact_jump(cell, tmp_path):
    comm = MPI.COMM_WORLD
    msh = mesh.create_unit_square(comm, 9, 9, cell)
    crack = dmf.Crack([[-0.1, 0.47], [1.1, 0.53]])  # a through crack

    def u_exact(x):
        up = crack.signed_distance(x[:2].T) >= 0
        return np.where(up, JUMP[:, None], 0.0)

    uh = _solve(msh, crack, [dmf.Heaviside(crack)], JUMP, u_exact)
    msub, u = output.cracked_mesh(uh, crack, refine=1)
    assert abs(_area(msub) - 1.0) < 1e-12
    X, vals = _cells(msub, u)
    up = crack.signed_distance(X.mean(axis=1)) >= 0  # side of each sub-cell
    expected = np.where(up[:, None, None], JUMP, 0.0)
    assert np.abs(vals - expected).max(initial=0.0) < 1e-12
    # the two copies of every crack-face vertex: + side minus - side is the exact jump
    on = np.abs(crack.signed_distance(X.reshape(-1, 2))).reshape(X.shape[:2]) < 1e-12
    side = np.broadcast_to(up[:, None], on.shape)
    P, V, S = X[on], vals[on], side[on]
    plus, minus = P[S], P[~S]
    n_faces = comm.allreduce(len(plus), op=MPI.SUM)
    assert n_faces > 20
    if len(plus):
        d = np.linalg.norm(plus[:, None] - minus[None], axis=-1)
        j = np.argmin(d, axis=1)
        assert d[np.arange(len(plus)), j].max() < 1e-14
        assert np.abs(V[S] - V[~S][j] - JUMP).max() < 1e-12
    # the mesh built by dolfinx.mesh.create_mesh instead is the same
    sub = output.crack_subcells(msh, crack)
    for direct in (True, False):
        m2, src = output._subcell_mesh(comm, sub.triangles, direct=direct)
        n2 = m2.topology.index_map(2).size_local
        x2 = m2.geometry.x[m2.geometry.dofmaps[0][:n2], :2]
        assert np.allclose(x2, sub.triangles.reshape(-1, 2)[src[m2.geometry.dofmaps[0][:n2]]],
                           atol=0, rtol=0)
        assert abs(_area(m2) - 1.0) < 1e-12


@pytest.mark.parametrize("y_upper", [0.60, 0.47])
def test_two_cracks_split_the_cells_they_share(y_upper):
    """Two through cracks, far apart (0.60) or cutting some cells both (0.47).

    Far apart: three rigid pieces, which Heaviside enrichment of both cracks reproduces
    exactly, so every sub-cell vertex carries its piece's value to round-off. Close: the cut
    quadrature of a cell handles one crack (a cell cut by two is not integrated exactly), so
    only the geometry is asserted: the sub-cells tile the square and none of them has
    vertices on both sides of either crack.
    """
    comm = MPI.COMM_WORLD
    msh = mesh.create_unit_square(comm, 9, 9)
    lower = dmf.Crack([[-0.1, 0.42], [1.1, 0.48]])
    upper = dmf.Crack([[-0.1, y_upper], [1.1, y_upper + 0.06]])

    def pieces(x):
        return ((lower.signed_distance(x) >= 0).astype(float)
                + (upper.signed_distance(x) >= 0).astype(float))

    def u_exact(x):
        return JUMP[:, None] * pieces(x[:2].T)[None, :]

    # the middle strip touches the left and right edges only: u_exact on the whole boundary
    V, a, L = _elasticity(msh)
    g = fem.Function(V)
    g.interpolate(u_exact)
    msh.topology.create_connectivity(1, 2)
    dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    W = dmf.EnrichedSpace(V, [dmf.Heaviside(lower), dmf.Heaviside(upper)])
    uh = dmf.LinearProblem(a, L, W, bcs=[fem.dirichletbc(g, dofs)], petsc_options_prefix="o2_",
                           petsc_options=DIRECT, dirichlet_values=[u_exact]).solve()
    both = np.intersect1d(lower.classify(msh).cut, upper.classify(msh).cut)
    shared = comm.allreduce(len(both), op=MPI.SUM)
    msub, u = output.cracked_mesh(uh, [lower, upper])
    assert abs(_area(msub) - 1.0) < 1e-12
    X, vals = _cells(msub, u)
    for c in (lower, upper):
        phi = c.signed_distance(X.reshape(-1, 2)).reshape(X.shape[:2])
        assert np.all((phi.min(axis=1) > -1e-12) | (phi.max(axis=1) < 1e-12))
    if y_upper > 0.5:
        assert shared == 0
        expected = JUMP[None, None, :] * pieces(X.mean(axis=1))[:, None, None]
        assert np.abs(vals - expected).max(initial=0.0) < 1e-12
    else:
        assert shared > 0


def test_tip_crack_continuity_opening_and_files(tmp_path):
    comm = MPI.COMM_WORLD
    msh = mesh.create_unit_square(comm, 12, 12)
    tip = np.array([0.52, 0.53])
    crack = dmf.Crack([[-0.1, 0.5], tip])  # an edge crack with a tip inside
    uh = _solve(msh, crack, [dmf.Heaviside(crack),
                             dmf.CrackTip(crack, radius=0.15)], np.array([0.0, 0.01]))
    msub, u = output.cracked_mesh(uh, crack, refine=1)
    assert abs(_area(msub) - 1.0) < 1e-12
    X, vals = _cells(msub, u)
    side = np.broadcast_to((crack.signed_distance(X.mean(axis=1)) >= 0)[:, None], X.shape[:2])
    P, V, S = X.reshape(-1, 2), vals.reshape(-1, 2), side.ravel()
    order, gid = _groups(P)
    P, V, S = P[order], V[order], S[order]
    first = np.concatenate([[0], np.flatnonzero(np.diff(gid)) + 1])
    ref_V, ref_S = V[first][gid], S[first][gid]  # the first copy of each point
    _, _, c = crack.closest(P)
    on_face = np.linalg.norm(P - c, axis=1) < 1e-12
    near_tip = np.linalg.norm(P - tip, axis=1) < 1e-3
    scale = np.abs(uh.fe.x.array).max()
    off = ~on_face & ~near_tip
    assert np.abs(V[off] - ref_V[off]).max(initial=0.0) < 1e-7 * scale  # continuous
    # behind the tip the lips separate: (u+ - u-) . n > 0
    behind = on_face & (ref_S != S) & (np.linalg.norm(P - tip, axis=1) > 0.05)
    jump = np.where(S[behind, None], V[behind] - ref_V[behind], ref_V[behind] - V[behind])
    opening = jump @ crack.normals[0]
    assert comm.allreduce(len(opening), op=MPI.SUM) > 10
    assert opening.min(initial=1.0) > 0.0
    # files
    out = Path(comm.bcast(str(tmp_path), root=0))
    output.write_cracked(uh, crack, out / "u.bp")
    msd, _ = output.write_cracked(uh, crack, out / "u_deformed.bp", scale=5.0, refine=1)
    assert abs(_area(msd) - 1.0) > 1e-6  # the written geometry is the deformed one
    for field in ("syy", "displacement"):
        fig = output.plot_cracked(uh, crack, out / f"{field}.png", scale=5.0, field=field,
                                  E=E, nu=NU, xlim=(0.3, 0.7), ylim=(0.3, 0.7), refine=1)
        if comm.rank == 0:
            assert fig is not None
            assert (out / f"{field}.png").stat().st_size > 0
            plt.close(fig)
    comm.barrier()
    if comm.rank == 0:
        for name in ("u.bp", "u_deformed.bp"):
            assert (out / name).is_dir() and any((out / name).iterdir())
    with pytest.raises(ValueError, match="field must be one of"):
        output.plot_cracked(uh, crack, None, field="pressure")


_PARALLEL = """
    import sys
    import numpy as np
    from mpi4py import MPI
    import dolfinx_meshfree as dmf
    from dolfinx_meshfree.fracture import output
    import ufl
    from dolfinx import fem, mesh
    sys.path.insert(0, {tests!r})
    from test_output import _solve
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 10, 10)
    crack = dmf.Crack([[-0.1, 0.45], [0.55, 0.52]])
    uh = _solve(msh, crack, [dmf.Heaviside(crack),
                             dmf.CrackTip(crack, radius=0.15)], np.array([0.0, 0.01]))
    msub, u = output.cracked_mesh(uh, crack, refine=1)
    forms = [fem.Constant(msub, 1.0) * ufl.dx(domain=msub), u[1] * ufl.dx,
             ufl.inner(u, u) * ufl.dx]
    vals = [msh.comm.allreduce(fem.assemble_scalar(fem.form(f))) for f in forms]
    output.write_cracked(uh, crack, {out!r} + "/u.bp")
    if msh.comm.rank == 0:
        np.save({out!r} + "/vals.npy", np.array(vals))
"""


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="spawns its own MPI runs")
def test_two_ranks_match_serial(tmp_path):
    here = Path(__file__).parent
    res = []
    for n in (1, 2):
        out = tmp_path / f"np{n}"
        out.mkdir()
        script = out / "run.py"
        script.write_text(textwrap.dedent(_PARALLEL.format(tests=str(here), out=str(out))))
        exe = Path(sys.executable)
        cmd = [str(exe), str(script)]
        if n > 1:
            mpiexec = exe.parent / "mpiexec"
            cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "-n", str(n), *cmd]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        subprocess.run(cmd, cwd=here, env=env, check=True, timeout=300)
        res.append(np.load(out / "vals.npy"))
        assert (out / "u.bp").is_dir()
    assert abs(res[0][0] - 1.0) < 1e-12
    assert np.allclose(res[1], res[0], rtol=1e-10, atol=1e-14)
