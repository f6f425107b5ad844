"""Python 3.13.0 and 3.13.1: ``functools.singledispatchmethod`` keeps every instance alive.

Those two releases cache the bound method of each instance in a ``WeakKeyDictionary`` whose
value (a closure over the instance) holds the key: the entries are never dropped (CPython
gh-127750; 3.13.2 removed the cache). UFL's derivative rule sets dispatch with
``singledispatchmethod``, so every form differentiated there (each ``fem.form``) stays alive
with its arguments, their function spaces and meshes, and each mesh with its MPI
communicators: measured on 3.13.0, 7 communicators lost per X-FEM solve of a new mesh
(``tests/test_xfem.py::test_problems_release_their_communicators``), which ends a long
crack-growth run with MPICH's "Too many communicators". The fix here turns that cache off,
as 3.13.2 does; on other versions it does nothing.
"""

from __future__ import annotations

import functools
import sys

__all__ = ["AFFECTED", "disable_singledispatchmethod_cache"]

#: True on the Python releases whose ``singledispatchmethod`` cache keeps instances alive.
AFFECTED = (3, 13, 0) <= sys.version_info[:3] < (3, 13, 2)


def disable_singledispatchmethod_cache() -> int:
    """On :data:`AFFECTED` releases, no ``singledispatchmethod`` caches bound methods.

    New ones are made without the cache (their ``__get__`` then builds the bound method at each
    call, as Python 3.12 and 3.13.2 do); the ones already made (by the modules imported so far,
    e.g. UFL's and FFCx's) lose theirs.

    Returns:
        How many existing ``singledispatchmethod`` objects were changed.
    """
    cls = functools.singledispatchmethod
    if not AFFECTED or getattr(cls, "_dmf_no_cache", False):
        return 0
    init = cls.__init__

    def __init__(self, func):
        init(self, func)
        self._method_cache = None

    cls.__init__ = __init__
    cls._dmf_no_cache = True
    changed = 0
    for module in list(sys.modules.values()):
        for owner in list(getattr(module, "__dict__", {}).values()):
            if not isinstance(owner, type):
                continue
            for attr in list(vars(owner).values()):
                if isinstance(attr, cls) and getattr(attr, "_method_cache", None) is not None:
                    attr._method_cache = None
                    changed += 1
    return changed
