"""Keep freed memory in the process between batches of the assembly (glibc ``malloc``).

The assembly works batch by batch of cells, and each batch allocates a few large numpy
temporaries (RK tables of shape (cells, points, 1+gdim, functions), operator tables, element
blocks: 1–30 MB each) and frees them at its end. With glibc's default settings the top of
the heap is returned to the kernel as soon as more than twice the largest such block is free,
so every batch faults its pages in again. Page faults are slow on virtual machines and slower
still when two MPI ranks fault at once: measured on a 2-core VM (P1 + quadratic RK, Poisson
n = 48 / elasticity n = 32, the enrichment assembly), 1 rank 1.07 / 0.64 s -> 1.01 / 0.67 s,
2 ranks 0.64 / 0.52 s -> 0.52 / 0.37 s, i.e. the 2-rank speed-up of the assembly goes from
1.6-1.7x to 1.8-2.0x.

:func:`retain_freed_memory` fixes the two thresholds at values glibc's own adaptive rule
could reach (blocks up to 32 MiB come from the heap; up to 256 MiB of free heap is kept),
once, when the package is imported. Memory is still reused, not leaked; only its return to
the kernel is delayed. ``DOLFINX_MESHFREE_MALLOC=default`` in the environment leaves malloc
alone; on a C library without ``mallopt`` (not glibc) nothing is done.
"""

from __future__ import annotations

import ctypes
import os
import platform

__all__ = ["retain_freed_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 2**20
TRIM_THRESHOLD = 256 * 2**20


def retain_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (see the module docstring); True if set."""
    if os.environ.get("DOLFINX_MESHFREE_MALLOC", "").lower() == "default":
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    return bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok)
