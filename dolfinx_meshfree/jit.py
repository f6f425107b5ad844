r"""Building the package's C modules: cffi, the compiler of dolfinx's JIT, a cache on disk.

The C hot paths (the RK kernel :mod:`.rk.compiled`, the neighbour search
:mod:`.rk.neighbours`, the COO insertion :mod:`.assembly.coo`) are compiled once per machine
and source text, like dolfinx's own JIT (cffi, the C compiler of the Python build or ``$CC``),
into the cache directory ``$DOLFINX_MESHFREE_CACHE_DIR``, else
``$XDG_CACHE_HOME/dolfinx_meshfree``, else ``~/.cache/dolfinx_meshfree``; the module name
carries a hash of the source, the flags, the cffi version and the Python ABI, so a changed
source is rebuilt and never confused with an old build. ``$DOLFINX_MESHFREE_CFLAGS`` adds
compiler flags.

MPI: no collective call (the first use need not happen on every rank at once). Each process
takes an exclusive ``flock`` on ``<module>.lock`` in the cache directory, builds in a private
temporary directory and moves the library into place with an atomic ``os.replace``, so two
ranks (or two jobs) never load a half-written file, whether or not the lock works on the file
system.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import pathlib
import shlex
import shutil
import sys
import sysconfig
import tempfile
from typing import Any

try:
    import fcntl
except ImportError:  # not POSIX: no lock, the atomic rename alone keeps the cache consistent
    fcntl = None

__all__ = ["CompiledKernelError", "LazyModule", "cache_dir", "load_module"]

# -fassociative-math (with its prerequisites) lets the sums over particles vectorise; the
# results differ from the numpy ones by rounding only (the tests compare to 1e-12)
_CFLAGS = ("-O3", "-fno-math-errno", "-fassociative-math", "-fno-signed-zeros",
           "-fno-trapping-math", "-Wno-psabi")


class CompiledKernelError(RuntimeError):
    """A compiled module could not be built or loaded (e.g. no C compiler found)."""


def cache_dir() -> pathlib.Path:
    """The directory of the compiled kernels (see the module docstring)."""
    env = os.environ.get("DOLFINX_MESHFREE_CACHE_DIR")
    if env:
        return pathlib.Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "dolfinx_meshfree"


def _flags() -> list[str]:
    return [*_CFLAGS, *shlex.split(os.environ.get("DOLFINX_MESHFREE_CFLAGS", ""))]


def _module_name(prefix: str, src: str, cdef: str, flags: list[str]) -> str:
    import cffi

    key = "\0".join(
        [src, cdef, " ".join(flags), cffi.__version__, str(sysconfig.get_config_var("SOABI"))]
    )
    return prefix + hashlib.sha256(key.encode()).hexdigest()[:24]


def _check_compiler() -> None:
    """Raise :class:`CompiledKernelError` with the fix if no C compiler is on the PATH."""
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    exe = shlex.split(cc)[0] if cc.strip() else "cc"
    if shutil.which(exe) is None:
        raise CompiledKernelError(
            f"no C compiler found (looked for {exe!r}, from $CC or the Python build): the "
            "compiled RK kernel cannot be built. Install one (e.g. `apt install gcc`) or point "
            "$CC at it; DOLFINX_MESHFREE_RK_BACKEND=numpy selects the (about 10x slower) numpy "
            "code instead."
        )


def _build(name: str, src: str, cdef: str, flags: list[str], target: pathlib.Path) -> None:
    """Compile ``src`` into ``target`` (a private temporary directory, then an atomic rename)."""
    import cffi

    _check_compiler()
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    ffi.set_source(name, src, extra_compile_args=flags)
    tmp = tempfile.mkdtemp(prefix=f"{name}-", dir=target.parent)
    try:
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            built = ffi.compile(tmpdir=tmp, verbose=False)
        os.replace(built, target)
    except Exception as e:
        raise CompiledKernelError(f"building the compiled kernel {name} failed: {e}") from e
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _build_locked(name: str, src: str, cdef: str, flags: list[str],
                  target: pathlib.Path) -> None:
    """Build ``target`` under an exclusive lock unless another process has built it meanwhile."""
    with open(target.parent / f"{name}.lock", "w") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not target.exists():
                _build(name, src, cdef, flags, target)
        finally:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_UN)


def load_module(prefix: str, src: str, cdef: str) -> Any:
    """Build ``src`` once per cache (module docstring) and import it; return the module.

    Args:
        prefix: Start of the module name (the rest is a hash of source, declarations, flags,
            cffi version and Python ABI).
        src: The C source.
        cdef: Its cffi declarations.

    Raises:
        CompiledKernelError: No cffi, no C compiler, or the build or import failed.
    """
    try:
        import cffi  # noqa: F401
    except ImportError as e:
        raise CompiledKernelError(
            "cffi is not installed (dolfinx depends on it; `pip install cffi`), so the "
            f"compiled kernel {prefix} cannot be built"
        ) from e
    flags = _flags()
    name = _module_name(prefix, src, cdef, flags)
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CompiledKernelError(f"cannot create the kernel cache {folder}: {e}") from e
    target = folder / (name + (sysconfig.get_config_var("EXT_SUFFIX") or ".so"))
    if not target.exists():
        try:
            _build_locked(name, src, cdef, flags, target)
        except OSError as e:
            raise CompiledKernelError(
                f"cannot build the compiled kernel {name} in {folder}: {e}"
            ) from e
    spec = importlib.util.spec_from_file_location(name, target)
    if spec is None or spec.loader is None:
        raise CompiledKernelError(f"cannot load the compiled kernel {target}")
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except ImportError as e:
        raise CompiledKernelError(f"cannot load the compiled kernel {target}: {e}") from e
    sys.modules[name] = mod
    return mod


class LazyModule:
    """A C module of the package, built and loaded on first use (:func:`load_module`).

    Attributes:
        state: ``{"lib": module or None, "error": CompiledKernelError or None}``; a failed
            build is remembered (not retried in this process).
    """

    def __init__(self, prefix: str, source: pathlib.Path, cdef: str):
        self.prefix, self.source, self.cdef = prefix, source, cdef
        self.state: dict[str, Any] = {"lib": None, "error": None}

    def get(self) -> Any:
        """The module, or None if it cannot be built (no C compiler)."""
        st = self.state
        if st["lib"] is None and st["error"] is None:
            try:
                st["lib"] = load_module(self.prefix, self.source.read_text(), self.cdef)
            except CompiledKernelError as e:
                st["error"] = e
        return st["lib"]
