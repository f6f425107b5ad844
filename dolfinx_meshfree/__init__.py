"""dolfinx_meshfree: reproducing-kernel particle and partition-of-unity enrichment for dolfinx.

The package adds enrichment functions (RK particles, later Heaviside and crack-tip functions) to
an ordinary dolfinx ``FunctionSpace`` and assembles the user's own UFL forms into one PETSc
system whose first block is exactly dolfinx's FE matrix.
"""

try:  # the PyPI dolfinx wheel must set up PETSc/MPI before dolfinx or petsc4py is imported
    import dolfinx_solver  # noqa: F401
except ImportError:  # another dolfinx >= 0.11 installation
    pass

__all__: list[str] = []
