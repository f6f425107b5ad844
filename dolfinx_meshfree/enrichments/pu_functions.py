r"""The user's enrichment functions :math:`L_j` of a :class:`~.pu.PUEnrichment`, at any points.

A function is a UFL expression of ``ufl.SpatialCoordinate(msh)`` or a numpy callable. UFL
expressions are evaluated, with their UFL gradients, by one ``fem.Expression`` compiled once per
enrichment on a small auxiliary mesh on ``COMM_SELF``: the points of the plugin's rules differ
from cell to cell (the almost-polar rule of a singular point, cut cells), so the expression is
compiled at the single reference point :math:`X = 0` (vertex 0 of a simplex) and the auxiliary
cells are moved so that their vertex 0 is the physical point to evaluate: :math:`F_T(0) = x`.
The functions depend on :math:`x` only, so no other geometry enters. ``COMM_SELF``: the JIT is
collective on its communicator and ranks evaluate different point sets (or none), as in
:mod:`~dolfinx_meshfree.assembly.pointwise`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import basix.ufl
import dolfinx
import ufl
from dolfinx import fem

__all__: list[str] = []

_SIMPLEX = {1: "interval", 2: "triangle", 3: "tetrahedron"}
#: Points per evaluation of the auxiliary mesh (its creation costs grow like its size squared).
CHUNK = 2048


def describe(f: object) -> str:
    """A short name of an enrichment function for error messages."""
    if isinstance(f, ufl.core.expr.Expr):
        s = str(f)
        return s if len(s) <= 80 else s[:77] + "..."
    return getattr(f, "__name__", type(f).__name__)


class _UFLEvaluator:
    """Values and gradients of UFL expressions of the spatial coordinate at physical points."""

    def __init__(self, exprs: Sequence[ufl.core.expr.Expr], gdim: int):
        from ufl.algorithms import replace
        from ufl.algorithms.analysis import extract_coefficients
        from ufl.algorithms.apply_algebra_lowering import apply_algebra_lowering
        from ufl.algorithms.apply_derivatives import apply_derivatives

        self.gdim = gdim
        self.m = len(exprs)
        el = basix.ufl.element("Lagrange", _SIMPLEX[gdim], 1, shape=(gdim,))
        self._domain = ufl.Mesh(el)
        comps = []
        for f in exprs:
            if f.ufl_shape != ():
                raise ValueError(f"PUEnrichment: function {describe(f)} is not scalar.")
            if extract_coefficients(f):
                raise ValueError(
                    f"PUEnrichment: function {describe(f)} depends on a Function; enrichment "
                    "functions must be expressions of ufl.SpatialCoordinate(msh) only."
                )
            comps.append(f)
        for f in exprs:
            if ufl.domain.extract_unique_domain(f) is None:
                comps += [ufl.as_ufl(0.0)] * gdim
            else:
                g = ufl.grad(f)
                comps += [g[i] for i in range(gdim)]
        vec = apply_derivatives(apply_algebra_lowering(ufl.as_vector(comps)))
        xa = ufl.SpatialCoordinate(self._domain)
        domains = {ufl.domain.extract_unique_domain(f) for f in exprs} - {None}
        vec = replace(vec, {ufl.SpatialCoordinate(d): xa for d in domains})
        self._vec = vec
        self._expr: PhysicalExpression | None = None

    def __call__(self, x: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray]:
        """F (n, m) and grad F (n, m, gdim) at the points x (n, gdim), in chunks."""
        if x.shape[0] == 0:
            return np.zeros((0, self.m)), np.zeros((0, self.m, self.gdim))
        if self._expr is None:
            self._expr = PhysicalExpression(self._vec, self._domain, self.gdim)
        n, d = x.shape[0], self.gdim
        out = self._expr(x).reshape(n, self.m * (d + 1))
        return out[:, : self.m].copy(), out[:, self.m :].reshape(n, self.m, d).copy()


def is_physical(expr: ufl.core.expr.Expr, normal: bool = False) -> bool:
    """Whether ``expr`` depends on x only (no Function, no geometry but the coordinate).

    With ``normal``, the facet normal is allowed too (a ``ds`` integrand; see
    :class:`PhysicalExpression`).
    """
    from ufl.algorithms.analysis import extract_coefficients, extract_type

    allowed = ((ufl.classes.SpatialCoordinate, ufl.classes.FacetNormal) if normal
               else ufl.classes.SpatialCoordinate)
    geo = extract_type(expr, ufl.classes.GeometricQuantity)
    return not extract_coefficients(expr) and all(isinstance(g, allowed) for g in geo)


class PhysicalExpression:
    """A UFL expression of the spatial coordinate (and Constants) at any physical points.

    The expression is compiled once (``COMM_SELF``) at the reference point :math:`X = 0` of an
    auxiliary mesh of ``CHUNK`` disjoint simplices whose vertex 0 is moved onto each point
    (:math:`F_T(0) = x`); its cells carry the ufl ``domain`` of the expression, so no
    replacement is needed and Constants keep their current values.

    A ``FacetNormal`` in the expression (``is_physical(expr, normal=True)``: a ``ds``
    integrand) is replaced by a DG0 vector Function of the auxiliary mesh, set per point from
    the normals passed to the call.

    Args:
        expr: A UFL expression with :func:`is_physical`.
        domain: Its ufl domain (e.g. ``msh.ufl_domain()``).
        gdim: Geometric dimension.
    """

    def __init__(self, expr: ufl.core.expr.Expr, domain: ufl.Mesh, gdim: int):
        from ufl.algorithms.analysis import extract_type

        self.gdim = gdim
        self.shape = tuple(expr.ufl_shape)
        d = gdim
        corners = np.vstack([np.zeros(d), np.eye(d)])
        x = np.tile(corners, (CHUNK, 1)) + np.repeat(3.0 * np.arange(CHUNK), d + 1)[:, None]
        cells = np.arange(CHUNK * (d + 1), dtype=np.int64).reshape(CHUNK, d + 1)
        # dolfinx binds a ufl domain to the last mesh created on it (its "cargo"): the user's
        # mesh must stay bound, or their next fem.form on it fails ("Incompatible mesh")
        cargo = getattr(domain, "_ufl_cargo", None)
        try:
            self._aux = dolfinx.mesh.create_mesh(MPI.COMM_SELF, cells, domain, x)
            self._dm = np.asarray(self._aux.geometry.dofmaps[0])
            self._normal = None
            normals = extract_type(expr, ufl.classes.FacetNormal)
            if normals:
                self._normal = fem.Function(fem.functionspace(self._aux, ("DG", 0, (d,))))
                self._ndofs = np.asarray(self._normal.function_space.dofmap.list)[:, 0]
                expr = ufl.replace(expr, dict.fromkeys(normals, self._normal))
            self._expr = fem.Expression(expr, np.zeros((1, d)), comm=MPI.COMM_SELF,
                                        dtype=dolfinx.default_scalar_type)
        finally:
            if cargo is not None:
                domain._ufl_cargo = cargo

    def __call__(self, x: npt.NDArray[np.float64],
                 n: npt.NDArray[np.float64] | None = None) -> npt.NDArray[np.float64]:
        """Values ``(n, *shape)`` at the points x (n, gdim), in chunks of ``CHUNK``.

        ``n`` (n, gdim): the facet normal at each point, for an expression with one.
        """
        if self._normal is not None and n is None:
            raise ValueError("PhysicalExpression: this expression needs the facet normals n.")
        n_pts, d = x.shape[0], self.gdim
        normal = self._normal.x.array.reshape(-1, d) if self._normal is not None else None
        size = int(np.prod(self.shape, dtype=np.int64))
        out = np.zeros((n_pts, size))
        X = self._aux.geometry.x
        shifts = np.vstack([np.zeros(d), np.eye(d)])
        for s in range(0, n_pts, CHUNK):  # a few chunks; vectorised inside
            xs = x[s : s + CHUNK, :d]
            k = len(xs)
            for j in range(d + 1):  # keep the moved cells non-degenerate (unused at X = 0)
                X[self._dm[:k, j], :d] = xs + shifts[j]
            if normal is not None:
                normal[self._ndofs[:k]] = n[s : s + k, :d]
            out[s : s + k] = self._expr.eval(self._aux, np.arange(k, dtype=np.int32)).reshape(
                k, -1).real
        return out.reshape(n_pts, *self.shape)


class EnrichmentFunctions:
    """The functions :math:`L_j` of a PU enrichment: UFL expressions and numpy callables.

    Args:
        functions: UFL expressions of ``ufl.SpatialCoordinate(msh)`` and/or callables
            ``f(x) -> (values (n,), gradients (n, gdim))`` with ``x`` of shape ``(gdim, n)``
            (the dolfinx convention: ``x[0]`` are the first coordinates).
        gdim: Geometric dimension.
    """

    def __init__(self, functions: Sequence[ufl.core.expr.Expr | Callable], gdim: int):
        self.functions = list(functions)
        self.gdim = gdim
        self.names = [describe(f) for f in self.functions]
        is_ufl = [isinstance(f, ufl.core.expr.Expr) for f in self.functions]
        for f, u in zip(self.functions, is_ufl):
            if not u and not callable(f):
                raise TypeError(
                    f"PUEnrichment: {f!r} is neither a UFL expression nor a callable "
                    "f(x) -> (values, gradients)."
                )
        self._ufl_idx = np.flatnonzero(is_ufl)
        self._py_idx = np.flatnonzero(~np.asarray(is_ufl, dtype=bool))
        self._ufl = (
            _UFLEvaluator([self.functions[i] for i in self._ufl_idx], gdim)
            if len(self._ufl_idx) else None
        )

    def __len__(self) -> int:
        return len(self.functions)

    def __call__(self, x: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray]:
        """Values (n, m) and gradients (n, m, gdim) of all functions at points x (n, gdim)."""
        x = np.ascontiguousarray(np.asarray(x, dtype=np.float64)[:, : self.gdim])
        n, d, m = x.shape[0], self.gdim, len(self.functions)
        F = np.zeros((n, m))
        dF = np.zeros((n, m, d))
        if self._ufl is not None:
            F[:, self._ufl_idx], dF[:, self._ufl_idx] = self._ufl(x)
        for j in self._py_idx:
            val, grad = self.functions[j](x.T.copy())
            val = np.asarray(val, dtype=np.float64)
            grad = np.asarray(grad, dtype=np.float64)
            if val.shape != (n,) or grad.shape != (n, d):
                raise ValueError(
                    f"PUEnrichment: function {self.names[j]} returned values {val.shape} and "
                    f"gradients {grad.shape} for {n} points; expected ({n},) and ({n}, {d})."
                )
            F[:, j], dF[:, j] = val, grad
        return F, dF
