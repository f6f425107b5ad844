"""dolfinx_meshfree: reproducing-kernel particle and partition-of-unity enrichment for dolfinx.

The package adds enrichment functions (RK particles) to an ordinary dolfinx ``FunctionSpace`` and
assembles the user's own UFL forms into one PETSc system whose first block is exactly dolfinx's
FE matrix. Typical use::

    import dolfinx_meshfree as dmf
    particles = dmf.sprinkle(msh, spacing=h / 2, where=lambda x: x[0] < 0.5)
    W = dmf.EnrichedSpace(V, [dmf.RKEnrichment(particles, order=2, support=2.5)])
    uh = dmf.LinearProblem(a, L, W, bcs=[bc], petsc_options_prefix="enr_").solve()
"""

try:  # the PyPI dolfinx wheel must set up PETSc/MPI before dolfinx or petsc4py is imported
    import dolfinx_solver  # noqa: F401
except ImportError:  # another dolfinx >= 0.11 installation
    pass

from .assembly import UnsupportedFormError
from .assembly.dirichlet import dirichletbc
from .boundary import MeshfreeSpace, MultiplierSpace, boundary_layer
from .dispatch_cache import disable_singledispatchmethod_cache
from .enrichments import (
    CrackTip,
    Enrichment,
    Heaviside,
    PUEnrichment,
    RKEnrichment,
    Void,
    cut_by,
    near_point,
)
from .fracture import Crack, interaction_integral, output, stress_intensity_factors
from .function import EnrichedFunction, error_norms
from .geometry import PointsOutsideMeshError
from .growth import CrackGrowth
from .heap import retain_freed_memory
from .problem import LinearProblem
from .quadrature import QuadratureRule, gauss, subcell_rule
from .rk import Particles, RKShapeFunctions, SingularMomentMatrixError, sprinkle
from .space import EnrichedSpace

retain_freed_memory()  # batch temporaries stay in the heap: no page faults per batch
disable_singledispatchmethod_cache()  # Python 3.13.0/3.13.1 only: else UFL's forms stay alive

__all__ = [
    "Crack",
    "CrackGrowth",
    "CrackTip",
    "EnrichedFunction",
    "EnrichedSpace",
    "Enrichment",
    "Heaviside",
    "LinearProblem",
    "MeshfreeSpace",
    "MultiplierSpace",
    "PUEnrichment",
    "Particles",
    "PointsOutsideMeshError",
    "QuadratureRule",
    "RKEnrichment",
    "RKShapeFunctions",
    "SingularMomentMatrixError",
    "UnsupportedFormError",
    "Void",
    "boundary_layer",
    "cut_by",
    "dirichletbc",
    "error_norms",
    "gauss",
    "interaction_integral",
    "near_point",
    "output",
    "sprinkle",
    "stress_intensity_factors",
    "subcell_rule",
]
