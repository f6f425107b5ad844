r"""The Dirichlet data the enrichment's boundary terms use on :math:`\Gamma_D`, per bc.

``fem.dirichletbc`` keeps only the FE interpolant of g, which is all the FE dofs need; the
Nitsche (and multiplier, collocation) terms of the enrichment integrate g between the nodes,
where a P1 interpolant caps P1 + quadratic RK at H1 rate ≈ 1.5 and L2 ≈ 2 (measured: 1.50, 1.59
and 2.02, 2.02 on n = 8, 16, 32, against 2.27, 2.24 and 3.23, 3.30 with the exact g). The data of
bc i are, first found first used (:func:`boundary_data`):

1. ``LinearProblem(..., dirichlet_values=[...])[i]`` if given (a callable x -> values);
2. the exact data recorded by :func:`dirichletbc` (a callable, or a UFL expression kept as its
   interpolant of degree ``degree + 2``);
3. for a bc on a Lagrange space of degree ≥ 2, or a constant value: the bc's own values with the
   FE basis (g itself);
4. for a bc on a P1 space of a 2D mesh: the recovery along straight edges of
   :mod:`~.assembly.recovery` (optimal rates again), unless more than a quarter of its
   :math:`\Gamma_D` edges have no collinear neighbour (a curved boundary);
5. otherwise the P1 interpolant, with a ``UserWarning`` when a quadratic enrichment meets
   :math:`\Gamma_D` (the rate cap and the one-line fix; Python shows it once per call site).
"""

from __future__ import annotations

import warnings
import weakref
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

import basix
import ufl
from dolfinx import fem

from ..geometry import tabulate_basis
from .recovery import EdgeRecovery

__all__ = ["ExactData", "FunctionData", "boundary_data", "dirichletbc", "recorded_data"]

#: Exact data of the bcs built by :func:`dirichletbc`, keyed by the bc (dies with it).
_RECORDED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

P1_WARNING = (
    "The enrichment meets Gamma_D of a bc whose only data is a P1 interpolant (no recovery "
    "applies: 3D, curved sides, or dirichlet_recovery=False), which caps P1 + quadratic RK "
    "at H1 rate ~1.5 and L2 ~2.0 (measured; optimal 2.2 / 3.3). Give the exact data: "
    "bc = dmf.dirichletbc(f, dofs, V), or LinearProblem(..., dirichlet_values=[f])."
)


class ExactData:
    """Dirichlet data from a callable x (3, n) -> values, as ``Function.interpolate`` takes.

    Args:
        fn: The callable; returns (ncomp, n), or (n,) for one component.
        bs: Block size of the FE space.
        comps: The components the callable returns (all ``bs`` for ``dirichlet_values``).
    """

    def __init__(self, fn: Callable, bs: int, comps: Sequence[int]):
        self.fn, self.bs, self.comps = fn, int(bs), list(comps)

    def __call__(self, cells, X, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Values (nc, nq, bs) at physical points x (nc, nq, gdim or 3)."""
        nc, nq = x.shape[:2]
        pts = x.reshape(-1, x.shape[-1]).T
        gv = np.asarray(self.fn(pts), dtype=np.float64)
        if gv.size != len(self.comps) * pts.shape[1]:
            raise ValueError(
                f"The Dirichlet data callable returned shape {gv.shape} for points of shape "
                f"{pts.shape}; expected ({len(self.comps)}, {pts.shape[1]})"
                + (f" or ({pts.shape[1]},)" if len(self.comps) == 1 else "") + "."
            )
        out = np.zeros((nc, nq, self.bs))
        out[:, :, self.comps] = gv.reshape(len(self.comps), -1).T.reshape(nc, nq, -1)
        return out


class FunctionData:
    """Dirichlet data from a Lagrange Function on the same mesh (evaluated with its own basis).

    Args:
        g: The Function (e.g. an interpolant of higher degree than the FE space).
        bs: Block size of the FE space.
        comps: The FE components g's components stand for.
    """

    def __init__(self, g: fem.Function, bs: int, comps: Sequence[int]):
        self.g, self.bs, self.comps = g, int(bs), list(comps)

    def __call__(self, cells, X, x) -> npt.NDArray[np.float64]:
        """Values (nc, nq, bs) at reference points X (nc, nq, tdim) of ``cells``."""
        Q = self.g.function_space
        N, _ = tabulate_basis(Q, cells, X)
        qbs = Q.dofmap.index_map_bs
        coef = self.g.x.array.reshape(-1, qbs)[Q.dofmap.list[cells]]  # (nc, ndofs, qbs)
        vals = np.einsum("cqj,cjb->cqb", np.broadcast_to(N, (*X.shape[:2], N.shape[-1])), coef)
        out = np.zeros((*X.shape[:2], self.bs))
        out[:, :, self.comps] = vals
        return out


def _components(V: fem.FunctionSpace) -> list[int]:
    """The components of the parent space that a (sub)space V stands for."""
    comp = list(V.component())
    if comp:
        return comp[-1:]
    return list(range(V.dofmap.index_map_bs))


def _check_callable(fn: Callable, Vc: fem.FunctionSpace) -> None:
    """Call fn on a few points and check the shape against ``Vc``'s value size."""
    x = Vc.mesh.geometry.x[:3].T
    try:
        gv = np.asarray(fn(x))
    except Exception as err:
        raise ValueError(
            f"dirichletbc: the Dirichlet data callable failed on points x of shape {x.shape} "
            f"(x[0], x[1], x[2] are arrays, as Function.interpolate passes them): {err}"
        ) from err
    vs = Vc.value_size
    ok = gv.shape == (vs, x.shape[1]) or (vs == 1 and gv.shape == (x.shape[1],))
    if not ok:
        expect = f"({vs}, n)" + (" or (n,)" if vs == 1 else "")
        raise ValueError(
            f"dirichletbc: the Dirichlet data callable returned shape {gv.shape} for points of "
            f"shape {x.shape}; a space with value size {vs} needs {expect}."
        )
    if not np.issubdtype(gv.dtype, np.number):
        raise ValueError(f"dirichletbc: the callable returned values of dtype {gv.dtype}.")


def dirichletbc(
    value: fem.Function | fem.Constant | npt.ArrayLike | float | Callable | ufl.core.expr.Expr,
    dofs: npt.NDArray[np.int32] | Sequence[npt.NDArray[np.int32]],
    V: fem.FunctionSpace | None = None,
) -> fem.DirichletBC:
    """``fem.dirichletbc`` that also keeps the exact data for the enrichment.

    Accepts what :func:`dolfinx.fem.dirichletbc` accepts (a Function; a Constant, number or
    array with ``V``) and also a callable x (3, n) -> values (as ``Function.interpolate`` takes
    it), a UFL expression, or a Function of higher degree than ``V`` (e.g. a P2 interpolant for
    a P1 space), all with ``V``: the FE dofs get the interpolant of the value in V (for a
    subspace ``V = W.sub(i)``, in its collapse; ``dofs`` then is the pair of
    :func:`dolfinx.fem.locate_dofs_topological` as in dolfinx), and the enrichment's boundary
    terms get the value itself (a UFL expression through its interpolant of degree + 2).
    Collective for a UFL expression (it is compiled).

    Args:
        value: The Dirichlet data.
        dofs: Constrained dofs, as for :func:`dolfinx.fem.dirichletbc`.
        V: The space (required unless ``value`` is a Function).

    Returns:
        A genuine :class:`dolfinx.fem.DirichletBC`.
    """
    is_expr = isinstance(value, ufl.core.expr.Expr) and not isinstance(
        value, fem.Function | fem.Constant
    )
    if isinstance(value, fem.Function) and V is not None and _finer(value, V):
        return _from_function(value, dofs, V)
    if not (callable(value) or is_expr) or isinstance(value, fem.Function | fem.Constant):
        if isinstance(value, str | bytes) or value is None:
            raise TypeError(f"dirichletbc: unsupported value of type {type(value).__name__}.")
        if not isinstance(value, fem.Function | fem.Constant):
            value = np.asarray(value, dtype=np.float64)
        if V is None and not isinstance(value, fem.Function):
            raise ValueError("dirichletbc: a constant value needs the space V.")
        return fem.dirichletbc(value, dofs, V)
    if V is None:
        raise ValueError(
            "dirichletbc: a callable or UFL expression needs the space V to interpolate into."
        )
    sub = bool(V.component())
    Vc = V.collapse()[0] if sub else V
    g = fem.Function(Vc)
    bs = V.dofmap.index_map_bs
    comps = _components(V)
    if is_expr:
        shape = tuple(Vc.value_shape)
        if tuple(value.ufl_shape) != shape:
            raise ValueError(
                f"dirichletbc: the UFL expression has shape {value.ufl_shape}, the space "
                f"value shape {shape}."
            )
        g.interpolate(fem.Expression(value, Vc.element.interpolation_points))
        deg = Vc.element.basix_element.embedded_superdegree + 2
        Q = fem.functionspace(Vc.mesh, ("Lagrange", deg, shape))
        gq = fem.Function(Q)
        gq.interpolate(fem.Expression(value, Q.element.interpolation_points))
        data = FunctionData(gq, bs, comps)
    else:
        _check_callable(value, Vc)
        g.interpolate(value)
        data = ExactData(value, bs, comps)
    bc = fem.dirichletbc(g, dofs, V) if sub else fem.dirichletbc(g, dofs)
    _RECORDED[bc] = data
    return bc


def _finer(g: fem.Function, V: fem.FunctionSpace) -> bool:
    """Whether g lives in a Lagrange space of higher degree than V (on the same mesh)."""
    return (g.function_space.mesh is V.mesh and g.function_space.element.basix_element.degree
            > V.element.basix_element.degree)


def _from_function(g: fem.Function, dofs, V: fem.FunctionSpace) -> fem.DirichletBC:
    """The bc of g's interpolant in V, with g itself recorded for the enrichment."""
    sub = bool(V.component())
    Vc = V.collapse()[0] if sub else V
    if tuple(g.function_space.value_shape) != tuple(Vc.value_shape):
        raise ValueError(
            f"dirichletbc: the Function has value shape {g.function_space.value_shape}, the "
            f"space {Vc.value_shape}."
        )
    gi = fem.Function(Vc)
    gi.interpolate(g)
    bc = fem.dirichletbc(gi, dofs, V) if sub else fem.dirichletbc(gi, dofs)
    _RECORDED[bc] = FunctionData(g, V.dofmap.index_map_bs, _components(V))
    return bc


def recorded_data(bc: fem.DirichletBC):
    """The exact data :func:`dirichletbc` recorded for ``bc`` (None for a plain dolfinx bc)."""
    try:
        return _RECORDED.get(bc)
    except TypeError:
        return None


def _has_function_value(bc: fem.DirichletBC) -> bool:
    """Whether the bc's value is a Function (a Constant or array is exact at any point)."""
    return hasattr(bc.g, "x")


def _p1_lagrange_2d(V: fem.FunctionSpace) -> bool:
    """Continuous P1 Lagrange on a 2D mesh (dofs at the vertices): the recovery applies."""
    el = V.element.basix_element
    return (el.family == basix.ElementFamily.P and el.degree == 1 and not el.discontinuous
            and V.mesh.topology.dim == 2 and V.mesh.geometry.dim == 2)


def boundary_data(
    V: fem.FunctionSpace,
    bcs: Sequence[fem.DirichletBC],
    values: Sequence[Callable | None] | None,
    order: int,
    touches: Callable[[int], bool],
    recovery: bool = True,
) -> list:
    """The data of each user bc for the enrichment's boundary terms (collective).

    Args:
        V: The FE space.
        bcs: The user's bcs.
        values: ``dirichlet_values`` (explicit callables returning all ``bs`` components, or
            None entries).
        order: Highest polynomial order the enrichment reproduces (the warning is for >= 2).
        touches: ``touches(i)`` is True when the enrichment meets Γ_D of bc i on some rank
            (collective).
        recovery: Recover P1 data along straight edges (2D).

    Returns:
        One entry per bc: a data object ``d(cells, X, x) -> (nc, nq, bs)`` or None (the bc's
        own values with the FE basis).
    """
    if values is not None and len(values) != len(bcs):
        raise ValueError(
            f"dirichlet_values has {len(values)} entries for {len(bcs)} bcs: give one "
            "callable (or None) per bc, in the order of `bcs`."
        )
    bs = V.dofmap.index_map_bs
    degree = V.element.basix_element.embedded_superdegree
    out: list = []
    p1_only = False
    for i, bc in enumerate(bcs):
        fn = values[i] if values is not None else None
        if fn is not None:
            out.append(ExactData(fn, bs, range(bs)))
            continue
        rec = recorded_data(bc)
        if rec is not None or not _has_function_value(bc) or degree >= min(order, 2):
            out.append(rec)
            continue
        data = None
        if recovery and _p1_lagrange_2d(V):
            data = EdgeRecovery(V, bc)
            if data.linear_fraction > 0.25:
                p1_only = p1_only or touches(i)
                data = None
        else:
            p1_only = p1_only or touches(i)
        out.append(data)
    if p1_only:
        warnings.warn(P1_WARNING, UserWarning, stacklevel=4)
    return out
