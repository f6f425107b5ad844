"""The compiled RK kernel (rk/compiled.py, rk/rk_kernels.c) against the numpy reference code.

Same groups, candidates and options through ``RKShapeFunctions.evaluate`` with the backend
``"numpy"`` (the reference, ``evaluation.eval_chunk_numpy``) and ``"compiled"``: values and
gradients agree to ~1e-12 relative on lattice and jittered clouds (2D order 1 and 2, 3D order 2,
every window and support shape), the failure flags and condition estimates agree, and a
singular moment matrix raises the same error. Also the fallback when no C compiler exists.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from dolfinx_meshfree.rk import compiled
from dolfinx_meshfree.rk.kernels import KERNELS, SHAPES
from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions, SingularMomentMatrixError

RTOL = 1e-12


def cloud(d: int, n: int, jitter: float, seed: int = 3) -> tuple[np.ndarray, float]:
    h = 1.0 / (n - 1)
    g = np.arange(n) * h
    pts = np.stack(np.meshgrid(*([g] * d), indexing="ij"), axis=-1).reshape(-1, d)
    rng = np.random.default_rng(seed)
    return pts + rng.uniform(-jitter * h, jitter * h, pts.shape), h


def cell_groups(d: int, h: float, ncell: int, q: int, seed: int = 5) -> np.ndarray:
    """``ncell`` groups of ``q`` points, each inside a box of side h (like a cell's rule)."""
    rng = np.random.default_rng(seed)
    corner = rng.uniform(0.0, 1.0 - h, (ncell, 1, d))
    return corner + h * rng.uniform(0.0, 1.0, (ncell, q, d))


def both(rk: RKShapeFunctions, x: np.ndarray, cand: np.ndarray, **kw):
    with compiled.backend("numpy"):
        ref = rk.evaluate(x, cand, **kw)
    with compiled.backend("compiled"):
        got = rk.evaluate(x, cand, **kw)
    return ref, got


def assert_close(ref, got):
    assert np.array_equal(ref.ok, got.ok)
    scale = np.abs(ref.phi).max()
    np.testing.assert_allclose(got.phi, ref.phi, rtol=0, atol=RTOL * scale)
    if ref.dphi is None:
        assert got.dphi is None
    else:
        np.testing.assert_allclose(got.dphi, ref.dphi, rtol=0, atol=RTOL * np.abs(ref.dphi).max())


@pytest.mark.parametrize(
    ("d", "order", "support", "n", "jitter"),
    [
        (2, 1, 2.0, 17, 0.0),
        (2, 1, 2.0, 17, 0.45),
        (2, 2, 3.0, 17, 0.0),
        (2, 2, 3.0, 17, 0.45),
        (3, 2, 3.0, 8, 0.0),
        (3, 2, 3.0, 8, 0.45),
    ],
)
def test_compiled_matches_numpy(d, order, support, n, jitter):
    pts, h = cloud(d, n, jitter)
    rk = RKShapeFunctions(pts, support * h, order)
    x = cell_groups(d, h, 40 if d == 2 else 12, 9 if d == 2 else 27)
    cand = rk.candidates(x.mean(axis=1), 0.5 * np.sqrt(d) * h)
    ref, got = both(rk, x, cand)
    assert ref.ok.all()
    assert_close(ref, got)
    # values only, and single points (q = 1, the basis centred at the point, eq. (31))
    assert_close(*both(rk, x, cand, derivatives=0))
    xs = x.reshape(-1, 1, d)[::3]
    assert_close(*both(rk, xs, rk.candidates(xs[:, 0], 0.0)))
    # the stacked layout (values and gradients in one (G, q, 1 + d, k) array, written directly
    # by the kernel) holds the same numbers, on both backends
    for name in ("numpy", "compiled"):
        with compiled.backend(name):
            st = rk.evaluate(x, cand, stacked=True)
        assert st.stack.shape == (*x.shape[:2], 1 + d, cand.shape[1])
        assert np.shares_memory(st.phi, st.stack) and np.shares_memory(st.dphi, st.stack)
        assert compiled._stacked(st.phi[1:], st.dphi[1:])  # the kernel's in-place path
        assert_close(ref, st)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("shape", SHAPES)
def test_compiled_kernels_and_shapes(kernel, shape):
    pts, h = cloud(2, 13, 0.3)
    rk = RKShapeFunctions(pts, 2.6 * h, 2, kernel=kernel, shape=shape)
    x = cell_groups(2, h, 20, 6)
    cand = rk.candidates(x.mean(axis=1), np.sqrt(2) * h)
    assert_close(*both(rk, x, cand))
    assert_close(*both(rk, x, cand, derivatives=0))  # the 4-lane values-only kernel
    # 1D, order 3 and per-particle radii
    p1 = np.sort(np.random.default_rng(1).uniform(0, 1, 30))[:, None]
    rad = np.random.default_rng(2).uniform(5.0, 6.0, 30) / 29
    rk1 = RKShapeFunctions(p1, rad, 3, kernel=kernel, shape=shape)
    x1 = np.random.default_rng(4).uniform(0.1, 0.9, (10, 4, 1)) * 0.02 + 0.4
    assert_close(*both(rk1, x1, rk1.candidates(x1.mean(axis=1), 0.02)))
    assert_close(*both(rk1, x1, rk1.candidates(x1.mean(axis=1), 0.02), derivatives=0))


def test_compiled_kernel_writes_every_entry():
    """The kernel overwrites every entry of its output rows, zeros included.

    ``RKShapeFunctions.evaluate`` relies on it: with the compiled kernel evaluating every
    group, its tables are allocated with ``np.empty``. Output arrays prefilled with NaN must come
    back NaN-free and equal to the numpy values, with masked (singular) points among them, in
    the plain and the stacked layouts and values only.
    """
    pts, h = cloud(2, 9, 0.3)
    rk = RKShapeFunctions(pts, 2.2 * h, 2)
    x = cell_groups(2, h, 30, 7)
    x[0] += 3.0  # outside the cloud: no neighbours, a singular moment matrix
    cand = rk.candidates(x.mean(axis=1), np.sqrt(2) * h)
    with compiled.backend("numpy"):
        ref = rk.evaluate(x, cand, on_singular="mask")
    kern = compiled.kernel(2, 2)
    g, q, _ = x.shape
    k = cand.shape[1]
    for layout in ("plain", "stacked", "values"):
        if layout == "stacked":
            S = np.full((g, q, 3, k), np.nan)
            phi, dphi = S[:, :, 0], S[:, :, 1:].swapaxes(2, 3)
        else:
            phi = np.full((g, q, k), np.nan)
            dphi = np.full((g, q, k, 2), np.nan) if layout == "plain" else None
        ok, _, _ = kern(rk, x, cand, phi, dphi)
        assert not ok[0].any() and ok[1:].all()
        assert not np.isnan(phi).any()
        np.testing.assert_allclose(phi, ref.phi, rtol=0, atol=RTOL * np.abs(ref.phi).max())
        if dphi is not None:
            assert not np.isnan(dphi).any()
            np.testing.assert_allclose(dphi, ref.dphi, rtol=0,
                                       atol=RTOL * np.abs(ref.dphi).max())


def test_compiled_far_groups_equal_the_numpy_test():
    """``compiled.far_groups`` flags the groups ``evaluate`` takes point by point.

    The flag is max_p |x_p - centroid| > min over the valid candidates of their radius (the
    numpy expression in ``RKShapeFunctions.evaluate``): the same flags on graded radii, groups
    spread over one to four supports, groups without valid candidates (never far) and 3D; a
    group that is far is evaluated point by point, and both backends give the same values.
    """
    rng = np.random.default_rng(7)
    for d in (2, 3):
        pts, h = cloud(d, 9 if d == 2 else 5, 0.3)
        radii = rng.uniform(1.6, 3.2, len(pts)) * h
        rk = RKShapeFunctions(pts, radii, 1)
        centre = rng.uniform(0.3, 0.7, (60, 1, d))
        scale = rng.uniform(0.0, 4.0, (60, 1, 1)) * h  # spreads from 0 to several supports
        x = np.clip(centre + scale * rng.uniform(-1.0, 1.0, (60, 6, d)), 0.15, 0.85)
        cand = rk.candidates(x.mean(axis=1), 4.0 * h * np.sqrt(d) + 3.2 * h)
        cand[:3] = -1  # no valid candidate: never far
        valid = cand >= 0
        rad = np.where(valid, radii[np.where(valid, cand, 0)], np.inf).min(axis=1)
        spread = np.linalg.norm(x - x.mean(axis=1, keepdims=True), axis=2).max(axis=1)
        with compiled.backend("compiled"):
            far = compiled.far_groups(x, cand, radii, 1)
        assert np.array_equal(far, spread > rad)
        assert 5 < far.sum() < 55 and not far[:3].any()
        with compiled.backend("numpy"):
            assert compiled.far_groups(x, cand, radii, 1) is None
        ref, got = both(rk, x[3:], cand[3:])
        assert ref.ok.all()
        assert_close(ref, got)


def _mpi_size() -> int:
    from mpi4py import MPI

    return MPI.COMM_WORLD.size


@pytest.mark.skipif(_mpi_size() > 1, reason="spawns its own process (serial run only)")
@pytest.mark.parametrize(
    "env", [{"DOLFINX_MESHFREE_NO_AVX2": "1"}, {"DOLFINX_MESHFREE_RK_LANES": "4"}],
    ids=["scalar", "4-lanes"])
def test_kernel_other_builds_match_numpy(env):
    """The kernel runs 8 points per AVX-512 operation where the CPU has AVX-512F/DQ/VL, else 4
    per AVX2 operation where it has AVX2 (the build chosen by compiled._lanes, the path checked
    at run time), else the scalar build. The scalar build (forced by DOLFINX_MESHFREE_NO_AVX2,
    read once per process) and the 4-lane build (DOLFINX_MESHFREE_RK_LANES=4; on a CPU without
    AVX2 this is the scalar build again) are run here in fresh processes: they also equal the
    numpy values and gradients to RTOL (also stacked), for both windows, both shapes, 1D-3D
    and orders 1-3."""
    import os
    import pathlib
    import subprocess
    import sys

    code = (
        "import sys\n"
        f"sys.path.insert(0, {str(pathlib.Path(__file__).parent)!r})\n"
        "import numpy as np\n"
        "from test_compiled import assert_close, both, cell_groups, cloud\n"
        "from dolfinx_meshfree.rk.shape_functions import RKShapeFunctions\n"
        "for d, order, kernel, shape, n in ((2, 2, 'cubic_spline', 'circular', 13),\n"
        "        (3, 1, 'quintic_spline', 'tensor', 6), (2, 3, 'cubic_spline', 'circular', 13),\n"
        "        (1, 2, 'quintic_spline', 'circular', 30)):\n"
        "    pts, h = cloud(d, n, 0.3)\n"
        "    rk = RKShapeFunctions(pts, (order + 1.6) * h, order, kernel=kernel, shape=shape)\n"
        "    x = cell_groups(d, h, 6, 5)\n"
        "    cand = rk.candidates(x.mean(axis=1), np.sqrt(d) * h)\n"
        "    for kw in ({}, {'derivatives': 0}, {'stacked': True}):\n"
        "        ref, got = both(rk, x, cand, **kw)\n"
        "        assert ref.ok.all()\n"
        "        assert_close(ref, got)\n"
        "from dolfinx_meshfree.rk import compiled\n"
        "print('build ok, lanes', compiled._lanes())\n"
    )
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, **env),
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0 and "build ok" in r.stdout, r.stderr[-2000:]
    if "DOLFINX_MESHFREE_RK_LANES" in env:
        assert "lanes 4" in r.stdout


def test_one_module_per_dimension_and_order():
    """Each (d, order) is its own C module, built on its first use (a 2D user does not wait
    for the 3D builds): its source holds that instantiation's tables only, the module refuses
    another (d, order) (rk_eval returns -2), and an unsupported one is a ValueError naming it."""
    src = compiled._source(2, 2)
    assert "#define RK_D 2" in src and "#define RK_O 2" in src
    assert "#define RK_M 6" in src and "#define RK_N2 15" in src  # C(4, 2), C(6, 2)
    assert "RK_S2_2_2" in src and "RK_S2_2_1" not in src and "RK_S2_3_2" not in src
    with compiled.backend("compiled"):
        mod = compiled._module(2, 2)
        assert compiled._module(2, 2) is mod  # (built once per process)
        assert mod.lib.rk_eval(3, 2, compiled._module(2, 2).ffi.new("rk_args *")) == -2
        for d, order in ((4, 1), (2, 4)):
            with pytest.raises(ValueError, match=f"does not support d = {d}, order {order}"):
                compiled.kernel(d, order)


def test_lanes_choice_and_bad_override(monkeypatch):
    """The lanes follow the CPU flags (8 with AVX-512F/DQ/VL, else 4; the RK_AVX512 define is
    in the source exactly then), $DOLFINX_MESHFREE_RK_LANES = 4 or 8 overrides them, another
    value is an error naming the allowed ones, and a failed 8-lane build falls back to the
    4-lane one."""
    import pathlib

    try:
        flags = next(ln for ln in pathlib.Path("/proc/cpuinfo").read_text().splitlines()
                     if ln.startswith("flags")).split(":", 1)[1].split()
        want = 8 if {"avx512f", "avx512dq", "avx512vl"} <= set(flags) else 4
    except (OSError, StopIteration):
        want = 4
    monkeypatch.delenv("DOLFINX_MESHFREE_RK_LANES", raising=False)
    assert compiled._lanes() == want
    assert ("#define RK_AVX512" in compiled._source(2, 1)) == (want == 8)
    for v in ("4", "8"):
        monkeypatch.setenv("DOLFINX_MESHFREE_RK_LANES", v)
        assert compiled._lanes() == int(v)
    monkeypatch.setenv("DOLFINX_MESHFREE_RK_LANES", "16")
    with pytest.raises(ValueError, match="use 4 or 8"):
        compiled._lanes()
    # a compiler that cannot build the 8-lane source: the 4-lane one is built instead
    monkeypatch.setenv("DOLFINX_MESHFREE_RK_LANES", "8")
    built = []
    real = compiled.load_module

    def load(prefix, src, cdef):
        built.append("#define RK_AVX512" in src)
        if built[-1]:
            raise compiled.CompiledKernelError("no AVX-512 target (test)")
        return real(prefix, src, cdef)

    monkeypatch.setattr(compiled, "load_module", load)
    assert compiled._load_library(2, 1) is not None and built == [True, False]


def test_compiled_singular_moment_matrix():
    """Support 0.6 h: M is singular at many points; both backends flag the same points, with
    the same diagnosis, and raise the same error."""
    pts, h = cloud(2, 11, 0.0)
    rk = RKShapeFunctions(pts, 0.6 * h, 1)
    x = np.random.default_rng(9).uniform(0.1, 0.9, (200, 2))
    errs = []
    for name in ("numpy", "compiled"):
        with compiled.backend(name), pytest.raises(SingularMomentMatrixError) as info:
            rk(x)
        errs.append(info.value)
    # the same message but for the condition estimate of nearly singular matrices (rounding)
    def strip(e):
        return re.sub(r"\(estimated condition number up to [^;]*;", "(", str(e))

    assert strip(errs[0]) == strip(errs[1])
    np.testing.assert_array_equal(errs[0].points, errs[1].points)
    np.testing.assert_array_equal(errs[0].n_neighbours, errs[1].n_neighbours)
    assert np.all(errs[0].cond > rk.cond_max) and np.all(errs[1].cond > rk.cond_max)
    with compiled.backend("numpy"):
        _, ref = rk(x, on_singular="mask")
    with compiled.backend("compiled"):
        _, got = rk(x, on_singular="mask")
    assert (~got.ok).sum() == errs[0].points.shape[0]
    assert np.all(got.phi[~got.ok] == 0.0) and np.all(got.dphi[~got.ok] == 0.0)
    assert_close(ref, got)
    # groups of points (one candidate list per cell) with failures inside
    xg = cell_groups(2, h, 30, 5)
    cand = rk.candidates(xg.mean(axis=1), np.sqrt(2) * h)
    r0, r1 = both(rk, xg, cand, on_singular="mask")
    assert not r0.ok.all()
    assert_close(r0, r1)


def test_backend_switch_and_fallback(monkeypatch, tmp_path):
    with pytest.raises(ValueError, match="backend must be one of"):
        compiled.set_backend("fortran")
    monkeypatch.setenv("DOLFINX_MESHFREE_RK_BACKEND", "gpu")
    with pytest.raises(ValueError, match="DOLFINX_MESHFREE_RK_BACKEND"):
        compiled.get_backend()
    monkeypatch.setenv("DOLFINX_MESHFREE_RK_BACKEND", "auto")
    with compiled.backend("numpy"):
        assert compiled.kernel(2, 1) is None
    # no C compiler and an empty cache: a clear error, or one warning and the numpy code
    monkeypatch.setattr(compiled, "_state", {**compiled._state, "libs": {}, "errors": {},
                                              "warned": False})
    monkeypatch.setenv("DOLFINX_MESHFREE_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-dmf")
    with compiled.backend("compiled"), pytest.raises(compiled.CompiledKernelError,
                                                     match="no C compiler found"):
        compiled.kernel(2, 1)
    # an unusable cache directory is reported the same way
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("DOLFINX_MESHFREE_CACHE_DIR", str(tmp_path / "file"))
    monkeypatch.setitem(compiled._state, "errors", {})
    with compiled.backend("compiled"), pytest.raises(compiled.CompiledKernelError,
                                                     match="kernel cache"):
        compiled.kernel(2, 1)
    monkeypatch.setenv("DOLFINX_MESHFREE_CACHE_DIR", str(tmp_path))
    monkeypatch.setitem(compiled._state, "errors", {})
    pts, h = cloud(2, 9, 0.2)
    rk = RKShapeFunctions(pts, 2.0 * h, 1)
    with pytest.warns(RuntimeWarning, match="no C compiler found.*numpy RK code"):
        _, v = rk(np.array([[0.5, 0.5]]))
    assert v.ok.all()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rk(np.array([[0.4, 0.5]]))  # warned once only
    assert all(p.suffix == ".lock" or p.name == "file" for p in tmp_path.iterdir())


def test_compiled_with_singular_particles():
    """Singular kernels (eq. 73) stay on the numpy code: the groups without a singular
    candidate take the compiled kernel, the others numpy, with the results of numpy alone."""
    pts, h = cloud(2, 13, 0.2)
    sing = (pts[:, 0] < 0.5 * h) | (pts[:, 0] > 1 - 0.5 * h)
    rk = RKShapeFunctions(pts, 2.5 * h, 2, singular=sing)
    x = cell_groups(2, h, 40, 6)
    cand = rk.candidates(x.mean(axis=1), np.sqrt(2) * h)
    sg = (sing[np.where(cand >= 0, cand, 0)] & (cand >= 0)).any(axis=1)
    assert sg.any() and not sg.all()  # both paths in one call
    assert_close(*both(rk, x, cand))


def test_diffracted_windows_stay_on_numpy():
    """Windows cut by a crack (diffraction, rk/diffraction.py) are not compiled: the
    ``"compiled"`` backend gives the numpy results, which differ from the uncut functions."""
    pts, h = cloud(2, 13, 0.2)
    seg = [[[0.0, 0.5 + 0.3 * h], [0.5 + 0.3 * h, 0.5 + 0.3 * h]]]
    tip = [[0.5 + 0.3 * h, 0.5 + 0.3 * h]]
    rk = RKShapeFunctions(pts, 2.5 * h, 1, crack_segments=seg, crack_tips=tip)
    x = 0.5 + 0.3 * h + h * np.random.default_rng(7).uniform(-2, 2, (30, 4, 2))
    cand = rk.candidates(x.mean(axis=1), 2 * np.sqrt(2) * h)
    ref, got = both(rk, x, cand)
    assert_close(ref, got)
    plain = RKShapeFunctions(pts, 2.5 * h, 1)
    with compiled.backend("compiled"):
        uncut = plain.evaluate(x, cand)
    assert np.abs(uncut.phi - got.phi).max() > 1e-3
