r"""The compiled RK hot path: ``rk_kernels.c`` built through cffi, cached on disk, MPI-safe.

:func:`kernel` returns the compiled evaluation of the RK values and gradients (the C twin of
:func:`~dolfinx_meshfree.rk.evaluation.eval_chunk_numpy`, which stays as the reference the tests
compare against and as the path of Hessians and singular kernels). The C source is compiled
into one module per (dimension, order), on the first use of that pair (:func:`kernel`), by
:func:`~dolfinx_meshfree.jit.load_module` (cffi, cached on disk, MPI-safe).

Backend (``$DOLFINX_MESHFREE_RK_BACKEND`` or :func:`set_backend`): ``"auto"`` (the default:
the compiled kernel; if it cannot be built, one warning and the numpy code), ``"compiled"``
(an error if it cannot be built) or ``"numpy"`` (the reference code only). The kernel was
checked with AddressSanitizer over the whole MPI pass of the test suite (no report); the
failures once blamed on it were MPI running out of communicators (see
:func:`~dolfinx_meshfree.assembly.petsc.destroy`).
"""

from __future__ import annotations

import contextlib
import functools
import os
import pathlib
import warnings
from collections.abc import Callable, Iterator
from math import comb
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ..jit import CompiledKernelError, LazyModule, cache_dir, load_module
from .basis import BasisTables
from .kernels import _GAUSS_C, _GAUSS_E1, _QUINTIC_SCALE, KERNELS, SHAPES

if TYPE_CHECKING:
    from .shape_functions import RKShapeFunctions

__all__ = [
    "BACKENDS",
    "CompiledKernelError",
    "LazyModule",
    "backend",
    "cache_dir",
    "far_groups",
    "get_backend",
    "kernel",
    "load_module",
    "set_backend",
]

BACKENDS: tuple[str, ...] = ("auto", "compiled", "numpy")
"""Valid values of ``$DOLFINX_MESHFREE_RK_BACKEND`` / :func:`set_backend`."""

_SOURCE = pathlib.Path(__file__).with_name("rk_kernels.c")
_CDEF = """
typedef struct {
  int64_t g, q, k;
  const double *x; const int64_t *cand; const double *pts; const double *radii;
  int32_t kernel, shape, deriv;
  double cond_max;
  double *phi; double *dphi; int32_t stacked; uint8_t *ok; double *cond; int64_t *nb;
} rk_args;
int rk_eval(int d, int order, const rk_args *a);
void rk_far_groups(int64_t g, int64_t q, int64_t k, int32_t d, const double *x,
                   const int64_t *cand, const double *radii, uint8_t *far);
"""
Kernel = Callable[..., tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray]]


# the modules and the build errors per (d, order)
_state: dict[str, Any] = {"backend": None, "libs": {}, "errors": {}, "warned": False}


def get_backend() -> str:
    """The current backend: :func:`set_backend`'s, else ``$DOLFINX_MESHFREE_RK_BACKEND``."""
    name = _state["backend"] or os.environ.get("DOLFINX_MESHFREE_RK_BACKEND", "auto") or "auto"
    if name not in BACKENDS:
        raise ValueError(
            f"DOLFINX_MESHFREE_RK_BACKEND must be one of {', '.join(BACKENDS)}, got {name!r}"
        )
    return name


def set_backend(name: str | None) -> str | None:
    """Select the RK backend for this process (None: back to the environment); return the old.

    Raises:
        ValueError: If ``name`` is not None or one of :data:`BACKENDS`.
    """
    if name is not None and name not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    old = _state["backend"]
    _state["backend"] = name
    return old


@contextlib.contextmanager
def backend(name: str) -> Iterator[None]:
    """Context manager: evaluate RK functions with the backend ``name`` inside the block."""
    old = set_backend(name)
    try:
        yield
    finally:
        set_backend(old)


def _source(d: int, order: int, lanes: int | None = None) -> str:
    """The C source of the module of ``(d, order)``, constants and tables prepended.

    The window constants come from :mod:`.kernels`, the basis tables from :mod:`.basis`.

    ``RK_D``, ``RK_O``, ``RK_M`` (= C(n + d, d)) and ``RK_N2`` (= C(2n + d, d)) select the
    module's one instantiation. Its tables become static constants (``RK_S2_<d>_<o>`` the
    monomial steps, ``RK_MI_`` the moment index, ``RK_DS_``/``RK_DF_``/``RK_NDS_`` the derivative
    steps), so the instantiation's loops over them unroll to register operations. Where
    ``lanes`` (default :func:`_lanes`) is 8, ``RK_AVX512`` is defined: the lane code runs 8
    points per AVX-512 operation instead of 4 per AVX2 operation.

    Raises:
        ValueError: If ``d`` is not 1, 2 or 3 or ``order`` not 0 to 3.
    """
    if d not in (1, 2, 3) or order not in (0, 1, 2, 3):
        raise ValueError(f"the compiled RK kernel does not support d = {d}, order {order}")
    lanes = _lanes() if lanes is None else lanes
    head = [
        "#include <stdint.h>",
        *(["#define RK_AVX512 1"] if lanes == 8 else []),
        f"#define RK_GAUSS_C {_GAUSS_C!r}\n#define RK_GAUSS_E1 {_GAUSS_E1!r}",
        f"#define RK_QUINTIC_SCALE {_QUINTIC_SCALE!r}",
        f"#define RK_D {d}\n#define RK_O {order}",
        f"#define RK_M {comb(order + d, d)}\n#define RK_N2 {comb(2 * order + d, d)}",
    ]

    def array(ctype: str, name: str, values: npt.NDArray) -> str:
        body = ", ".join(repr(v) for v in values.ravel().tolist()) or "0"  # (no empty arrays)
        return f"static const {ctype} {name}[] = {{{body}}};"

    steps2, mom_index, ds_idx, ds_fac = _tables(d, order)
    tag = f"{d}_{order}"
    head += [
        array("int32_t", f"RK_S2_{tag}", steps2),
        array("int32_t", f"RK_MI_{tag}", mom_index),
        array("int32_t", f"RK_DS_{tag}", ds_idx),
        array("double", f"RK_DF_{tag}", ds_fac),
        f"#define RK_NDS_{tag} {ds_fac.shape[0]}",
    ]
    return "\n".join(head) + "\n" + _SOURCE.read_text()


def _lanes() -> int:
    """Points per vector operation of the compiled kernel: 8 with AVX-512F/DQ/VL, else 4.

    ``$DOLFINX_MESHFREE_RK_LANES`` = 4 or 8 overrides the choice (the kernel checks the CPU
    again at run time and takes its scalar build where the instructions are missing).
    """
    env = os.environ.get("DOLFINX_MESHFREE_RK_LANES", "").strip()
    if env in ("4", "8"):
        return int(env)
    if env:
        raise ValueError(f"DOLFINX_MESHFREE_RK_LANES={env!r}: use 4 or 8 (or unset it)")
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln.split(":", 1)[1].split() for ln in f if ln.startswith("flags")), [])
    except OSError:  # (not Linux: the 4-lane AVX2 build)
        return 4
    return 8 if {"avx512f", "avx512dq", "avx512vl"} <= set(flags) else 4


def _load_library(d: int, order: int) -> Any:
    """Build (once per cache) and import the compiled RK module of ``(d, order)``.

    If the 8-lane build fails (a compiler without AVX-512 targets), the 4-lane build is tried.
    """
    lanes = _lanes()
    prefix = f"_rk_kernels_{d}d{order}_"
    try:
        return load_module(prefix, _source(d, order, lanes), _CDEF)
    except CompiledKernelError:
        if lanes != 8:
            raise
        return load_module(prefix, _source(d, order, 4), _CDEF)


def _module(d: int, order: int) -> Any:
    """The compiled module of ``(d, order)``, or None (numpy backend, or no build).

    Where it cannot be built, the ``"auto"`` backend warns once per process (with the reason).

    Raises:
        CompiledKernelError: If the backend is ``"compiled"`` and the kernel cannot be built.
    """
    name = get_backend()
    if name == "numpy":
        return None
    key = (int(d), int(order))
    libs, errors = _state["libs"], _state["errors"]
    if key not in libs and key not in errors:
        try:
            libs[key] = _load_library(*key)
        except CompiledKernelError as e:
            errors[key] = e
    if key in libs:
        return libs[key]
    if name == "compiled":
        raise errors[key]
    if not _state["warned"]:
        _state["warned"] = True
        warnings.warn(
            f"{errors[key]} Falling back to the numpy RK code (about 10x slower).",
            RuntimeWarning,
            stacklevel=4,
        )
    return None


def kernel(d: int, order: int) -> Kernel | None:
    """The compiled evaluation (:func:`_evaluate`) of order-``order`` RK in ``d`` dimensions.

    Each ``(d, order)`` is its own C module, built on its first use: a user of 2D linear and
    quadratic RK waits for those two builds (about 14 s on a 2-core VM), not for all twelve
    (about 2 minutes). None (the numpy code) if the backend is ``"numpy"``, or ``"auto"`` and
    the kernel cannot be built (then a ``RuntimeWarning`` once per process, with the reason).

    Raises:
        CompiledKernelError: If the backend is ``"compiled"`` and the kernel cannot be built.
        ValueError: If ``d`` is not 1, 2 or 3 or ``order`` not 0 to 3.
    """
    if d not in (1, 2, 3) or order not in (0, 1, 2, 3):
        raise ValueError(f"the compiled RK kernel does not support d = {d}, order {order}")
    mod = _module(d, order)
    return None if mod is None else functools.partial(_evaluate, mod)


def far_groups(
    x: npt.NDArray[np.float64],
    cand: npt.NDArray[np.int64],
    radii: npt.NDArray[np.float64],
    order: int,
) -> npt.NDArray[np.bool_] | None:
    """The groups of ``x (g, q, d)`` that spread over more than their smallest support radius.

    The compiled form of the test in
    :meth:`~.shape_functions.RKShapeFunctions.evaluate` (max over the points of the distance
    to the group's centroid > min radius over the valid candidates ``cand (g, k)``), one pass
    instead of five numpy temporaries; None where the kernel does not run (numpy backend, no
    compiler). It runs in the module of ``(d, order)``, which evaluates the groups next.
    """
    g, q, d = x.shape
    lib = _module(d, order)
    if lib is None:
        return None
    ffi = lib.ffi
    xa = np.ascontiguousarray(x, dtype=np.float64)
    ca = np.ascontiguousarray(cand, dtype=np.int64)
    ra = np.ascontiguousarray(radii, dtype=np.float64)
    far = np.zeros(g, dtype=np.uint8)
    lib.lib.rk_far_groups(g, q, ca.shape[1], d, ffi.from_buffer("double[]", xa),
                          ffi.from_buffer("int64_t[]", ca), ffi.from_buffer("double[]", ra),
                          ffi.from_buffer("uint8_t[]", far))
    return far.view(bool)


@functools.cache
def _tables(d: int, order: int) -> tuple[npt.NDArray[np.int32], ...]:
    """Basis tables of :class:`~.basis.BasisTables` as int32/float64 arrays for the C code."""
    t = BasisTables.build(d, order)
    n2 = t.exp2.shape[0]
    if t.m != comb(order + d, d) or n2 != comb(2 * order + d, d):  # the C instantiations
        raise AssertionError("basis sizes differ from the compiled instantiations")
    steps2 = np.array(t.steps2, dtype=np.int32).reshape(-1, 3)
    mom_index = np.ascontiguousarray(t.mom_index, dtype=np.int32)
    ds = [(j, a, lower, fac) for j in range(d) for a, lower, fac in t.dsteps[j]]
    ds_idx = np.array([s[:3] for s in ds], dtype=np.int32).reshape(-1, 3)
    ds_fac = np.array([s[3] for s in ds], dtype=np.float64)
    steps2.flags.writeable = mom_index.flags.writeable = False
    ds_idx.flags.writeable = ds_fac.flags.writeable = False
    return steps2, mom_index, ds_idx, ds_fac


def _evaluate(
    mod: Any,
    rk: RKShapeFunctions,
    x: npt.NDArray[np.float64],
    cand: npt.NDArray[np.int64],
    out_phi: npt.NDArray[np.float64],
    out_dphi: npt.NDArray[np.float64] | None,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    r"""Values (and gradients) of :math:`\Psi_I` on groups, in place: ``(ok, cond, nb)`` (g, q).

    Same arguments and results as :func:`~.evaluation.eval_chunk_numpy` without Hessians and
    singular particles (the caller checks): ``x (g, q, d)``, ``cand (g, k)``, ``out_phi
    (g, q, k)``, ``out_dphi (g, q, k, d)`` or None.
    """
    ffi, lib = mod.ffi, mod.lib
    g, q, d = x.shape
    k = cand.shape[1]
    xa = np.ascontiguousarray(x, dtype=np.float64)
    ca = np.ascontiguousarray(cand, dtype=np.int64)
    ok = np.zeros((g, q), dtype=np.uint8)
    cond = np.full((g, q), np.inf)
    nb = np.zeros((g, q), dtype=np.int64)
    if g * q * k == 0:
        out_phi[...] = 0.0
        if out_dphi is not None:
            out_dphi[...] = 0.0
        return ok.astype(bool), cond, nb
    stacked = out_dphi is not None and _stacked(out_phi, out_dphi)
    phi = out_phi if (stacked or out_phi.flags.c_contiguous) else np.empty(out_phi.shape)
    dphi = None
    if out_dphi is not None and not stacked:
        dphi = out_dphi if out_dphi.flags.c_contiguous else np.empty(out_dphi.shape)
    a = ffi.new("rk_args *")
    a.g, a.q, a.k = g, q, k
    keep = []  # the buffers must outlive the call

    def buf(ctype: str, arr: npt.NDArray) -> Any:
        b = ffi.from_buffer(ctype, arr, require_writable=False)
        keep.append(b)
        return b

    a.x = buf("double[]", xa)
    a.cand = buf("int64_t[]", ca)
    a.pts = buf("double[]", rk.points)
    a.radii = buf("double[]", rk.radii)
    a.kernel = KERNELS.index(rk.kernel)
    a.shape = SHAPES.index(rk.shape)
    a.deriv = int(out_dphi is not None)
    a.cond_max = rk.cond_max
    # stacked: one (g, q, 1 + d, k) slab, of which out_phi and out_dphi are views
    a.phi = ffi.cast("double *", phi.ctypes.data) if stacked else buf("double[]", phi)
    a.dphi = ffi.NULL if dphi is None else buf("double[]", dphi)
    a.stacked = int(stacked)
    a.ok = buf("uint8_t[]", ok)
    a.cond = buf("double[]", cond)
    a.nb = buf("int64_t[]", nb)
    rc = lib.rk_eval(d, rk.order, a)
    if rc == -1:
        raise MemoryError("the compiled RK kernel could not allocate its work arrays")
    if rc != 0:
        raise ValueError(f"the compiled RK kernel does not support d = {d}, order {rk.order}")
    if phi is not out_phi:
        out_phi[...] = phi
    if dphi is not None and dphi is not out_dphi:
        out_dphi[...] = dphi
    return ok.view(bool), cond, nb


def _stacked(phi: npt.NDArray[np.float64], dphi: npt.NDArray[np.float64]) -> bool:
    """Whether ``phi`` and ``dphi`` are views of one stacked array.

    That is ``S[:, :, 0]`` and ``S[:, :, 1:].swapaxes(2, 3)`` of one C-contiguous
    ``S (g, q, 1 + d, k)``, the layout of
    :meth:`~.shape_functions.RKShapeFunctions.evaluate` with ``stacked=True``.
    """
    _, q, k = phi.shape
    d = dphi.shape[3]
    row = (1 + d) * k * 8
    want_p, want_d = (q * row, row, 8), (q * row, row, 8, k * 8)
    sizes_p, sizes_d = phi.shape, dphi.shape
    if phi.dtype != np.float64 or dphi.dtype != np.float64:
        return False
    if any(n > 1 and st != w for n, st, w in zip(sizes_p, phi.strides, want_p, strict=True)):
        return False
    if any(n > 1 and st != w for n, st, w in zip(sizes_d, dphi.strides, want_d, strict=True)):
        return False
    return dphi.ctypes.data - phi.ctypes.data == k * 8
