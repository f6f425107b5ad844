r"""What the plugin reads off a UFL form: checks, integral groups, symbolic operators.

The checks of what the extraction can represent, the groups by ``(integral_type,
subdomain_id)`` and their pointwise operators :math:`D_g`, :math:`l_g` (``ufl.diff`` on
placeholders of :math:`\eta(v)`, :math:`\xi(u)`; see :mod:`~.assembly.forms`).
"""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass, field

import numpy as np

import dolfinx
import ufl
from dolfinx import fem
from ufl.algorithms import strip_variables
from ufl.algorithms.check_arities import ArityMismatch, check_integrand_arity
from ufl.algorithms.compute_form_data import preprocess_form
from ufl.algorithms.estimate_degrees import estimate_total_polynomial_degree
from ufl.corealg.traversal import traverse_unique_terminals, unique_pre_traversal

from .opaque import hide_argument_free, restore

__all__ = [
    "EVERYWHERE",
    "IntegralGroup",
    "UnsupportedFormError",
    "build_groups",
    "check_arguments",
    "check_real",
    "xi_size",
]

_SUPPORTED_TYPES = ("cell", "exterior_facet")
EVERYWHERE = -1


class UnsupportedFormError(ValueError):
    """A UFL form that the pointwise-operator extraction cannot represent.

    The message names the offending integral, operator or argument and says what to do.
    """


def _snippet(e: typing.Any, n: int = 160) -> str:
    """Return a short ``repr``-like string of a UFL object for error messages."""
    s = str(e)
    return s if len(s) <= n else s[: n - 3] + "..."


def xi_size(bs: int, gdim: int) -> int:
    """Size of the pointwise vector ``ξ(u) = [u, ∇u]``.

    Args:
        bs: Block size (value size) of the space.
        gdim: Geometric dimension.

    Returns:
        ``n_ξ = bs * (1 + gdim)``.
    """
    return bs * (1 + gdim)


@dataclass(eq=False)
class IntegralGroup:
    """All integrals of one form sharing ``(integral_type, subdomain_id)``.

    Attributes:
        integral_type: ``"cell"`` (``dx``) or ``"exterior_facet"`` (``ds``).
        subdomain_id: Integer id, ``-1`` for "everywhere".
        subdomain_data: The measure's ``subdomain_data`` (``MeshTags``, a list of
            ``(id, entities)`` pairs, or ``None``).
        operator: UFL expression of ``D`` (``n_η × n_ξ``) or ``l`` (``n_η``), already
            multiplied by ``fem.Constant(msh, 1.0)``; ``None`` if identically zero.
        sources: The form's integrals in the group.
    """

    integral_type: str
    subdomain_id: int
    subdomain_data: typing.Any = None
    operator: ufl.core.expr.Expr | None = None
    sources: tuple = ()
    _expressions: dict = field(default_factory=dict, repr=False)

    @functools.cached_property
    def integrand(self) -> ufl.core.expr.Expr:
        """Sum of the lowered integrands.

        ``preprocess_form``: algebra lowering, derivatives applied, complex nodes removed; the
        user's ``ufl.variable`` stripped.
        """
        lowered = [i.integrand() for orig in self.sources
                   for i in preprocess_form(ufl.Form([orig]), False).integrals()]
        return strip_variables(sum(lowered[1:], lowered[0]))

    @functools.cached_property
    def degree(self) -> int:
        """Estimated total polynomial degree of the integrand, arguments included.

        UFL's estimate, the one FFCx uses without metadata; a hint for the plugin's rule.
        """
        return int(max(estimate_total_polynomial_degree(i.integrand())
                       for orig in self.sources
                       for i in preprocess_form(ufl.Form([orig]), False).integrals()))


def _is_complex(dtype: typing.Any) -> bool:
    return np.issubdtype(np.dtype(dtype), np.complexfloating)


# -- checks -------------------------------------------------------------------------------------
def check_form(form: typing.Any) -> None:
    """Reject anything but a UFL form (e.g. a compiled ``dolfinx.fem.Form``)."""
    if not isinstance(form, ufl.Form):
        raise UnsupportedFormError(
            f"Expected a ufl.Form, got {type(form).__name__}: {_snippet(form)}. "
            "Pass the UFL form (not a compiled dolfinx.fem.Form)."
        )


def check_arguments(
    form: ufl.Form, V: fem.FunctionSpace | None, rank: int
) -> fem.FunctionSpace:
    """The space of the form's ``rank`` arguments: one scalar or blocked Lagrange-type space."""
    args = sorted(form.arguments(), key=lambda a: a.number())
    kind = "bilinear" if rank == 2 else "linear"
    if len(args) != rank:
        raise UnsupportedFormError(
            f"Form is not {kind}: it has {len(args)} argument(s) "
            f"{[_snippet(a, 40) for a in args]}, expected {rank}. Use "
            + ("pointwise_linear for linear forms." if len(args) == 1 else
               "pointwise_bilinear for bilinear forms." if len(args) == 2 else
               "a form with TestFunction and TrialFunction of the same space.")
        )
    spaces = [a.ufl_function_space() for a in args]
    if any(s != spaces[0] for s in spaces[1:]):
        raise UnsupportedFormError(
            f"Test and trial functions live on different spaces ({_snippet(spaces[0], 60)}"
            f" vs {_snippet(spaces[1], 60)}); mixed test/trial spaces are not supported for "
            "enriched spaces. Use the same FunctionSpace V for both."
        )
    if V is None:
        V = spaces[0]
    elif spaces[0] != V:
        raise UnsupportedFormError(
            f"The form's arguments live on {_snippet(spaces[0], 60)}, not on the given V. "
            "Build the form on V."
        )
    el = V.ufl_element()
    value_size = int(np.prod(V.value_shape, dtype=int))
    if (
        getattr(el, "is_mixed", False)
        or type(el.pullback).__name__ != "IdentityPullback"
        or V.dofmap.bs != value_size
    ):
        raise UnsupportedFormError(
            f"Space with element {_snippet(el, 80)} is not a scalar or blocked "
            "Lagrange-type space (identity pull-back, block size = value size). "
            "Use e.g. functionspace(msh, ('Lagrange', k, (gdim,)))."
        )
    return V


def check_real(form: ufl.Form) -> None:
    """Reject complex mode (complex default scalar type, coefficients or constants)."""
    culprits = []
    if _is_complex(dolfinx.default_scalar_type):
        culprits.append("dolfinx.default_scalar_type")
    for c in form.coefficients():
        dt = getattr(getattr(c, "x", None), "array", None)
        if dt is not None and _is_complex(dt.dtype):
            culprits.append(_snippet(c, 40))
    for c in form.constants():
        val = getattr(c, "value", None)
        if val is not None and _is_complex(np.asarray(val).dtype):
            culprits.append(_snippet(c, 40))
    if culprits:
        raise UnsupportedFormError(
            f"Complex mode is not supported (complex: {', '.join(culprits)}). "
            "Use a real (float64) dolfinx build and real coefficients."
        )


def _check_integral_types(form: ufl.Form, msh: dolfinx.mesh.Mesh) -> None:
    for itg in form.integrals():
        t = itg.integral_type()
        if t not in _SUPPORTED_TYPES:
            extra = (
                " (jumps/averages couple two cells)" if t == "interior_facet" else ""
            )
            raise UnsupportedFormError(
                f"Integral of type '{t}'{extra} is not supported for enriched spaces: "
                f"{_snippet(itg)}. Only dx (cell) and ds (exterior_facet) integrals are; "
                "drop the term or assemble it for the FE block only."
            )
        domains = itg.ufl_domain()
        if domains is not None and domains != msh.ufl_domain():
            raise UnsupportedFormError(
                f"Integral {_snippet(itg, 80)} is on a different mesh than V."
            )


def _check_integrand(e: ufl.core.expr.Expr, orig: ufl.Integral, arguments, rank: int) -> None:
    """Reject higher derivatives of arguments and non-(bi)linear integrands."""
    for node in unique_pre_traversal(e):
        if isinstance(node, ufl.classes.Grad) and not isinstance(
            node.ufl_operands[0], ufl.classes.Argument
        ):
            inner = node.ufl_operands[0]
            if any(
                isinstance(t, ufl.classes.Argument) for t in traverse_unique_terminals(inner)
            ):
                raise UnsupportedFormError(
                    f"Second (or higher) derivative of an argument, "
                    f"'{_snippet(node, 60)}', in integral {_snippet(orig)}: only u and "
                    "grad(u) may appear (no grad(grad(u)), div(grad(u)), hessians). "
                    "Rewrite in first-order (mixed) form."
                )
        if isinstance(node, ufl.classes.Restricted | ufl.classes.ReferenceGrad) and any(
            isinstance(t, ufl.classes.Argument) for t in traverse_unique_terminals(node)
        ):
            raise UnsupportedFormError(
                f"Operator '{_snippet(node, 60)}' on an argument in {_snippet(orig)} is "
                "not supported for enriched spaces."
            )
    try:
        check_integrand_arity(e, arguments, complex_mode=False)
    except ArityMismatch as err:
        kind = "bilinear in (u, v)" if rank == 2 else "linear in v"
        raise UnsupportedFormError(
            f"Integral {_snippet(orig)} is not {kind} ({_snippet(err, 120)}). Nonlinear "
            "problems: "
            "linearise first (ufl.derivative) and pass the Jacobian/residual."
        ) from err


# -- the integral groups and their operators --------------------------------------------------
def build_groups(form: ufl.Form, msh: dolfinx.mesh.Mesh, rank: int, bs: int, gdim: int,
                 placeholders: list) -> list[IntegralGroup]:
    """The integral groups of ``form`` with their pointwise operators.

    Integrals are grouped by ``(integral_type, subdomain_id)``, as dolfinx does with
    ``do_append_everywhere_integrals=False``: ``dx`` ("everywhere", id ``-1``) covers all
    cells, ``dx(1)`` the tagged cells, and the contributions add up. Quadrature metadata
    (``quadrature_degree``, ``quadrature_rule``, ...) is **ignored** here: integrals differing
    only in metadata are merged, because the plugin integrates enrichment blocks with its own
    rule. The estimated polynomial degree of each group is exposed as a hint.

    Args:
        form: The (checked) form.
        msh: Its mesh.
        rank: 2 (bilinear) or 1 (linear).
        bs: Block size of the arguments' space.
        gdim: Geometric dimension.
        placeholders: The placeholder constants created are appended here.
    """
    _check_integral_types(form, msh)
    arguments = sorted(form.arguments(), key=lambda a: a.number())
    merged: dict[tuple[str, int], list] = {}
    for orig in form.integrals():
        # lower one integral at a time (integrals that vanish are dropped by UFL), its
        # argument-free factors kept as written (opaque.py: FFCx lowers them when it
        # compiles the operator)
        hidden, back = hide_argument_free(orig.integrand(), orig.ufl_domain())
        for itg in preprocess_form(ufl.Form([orig.reconstruct(integrand=hidden)]),
                                   False).integrals():
            _check_integrand(itg.integrand(), orig, arguments, rank)
            sid = itg.subdomain_id()
            for i in sid if isinstance(sid, tuple) else (sid,):
                everywhere = i in ("everywhere", "otherwise")
                key = (itg.integral_type(), EVERYWHERE if everywhere else int(i))
                merged.setdefault(key, []).append((itg, orig, back))
    groups = []
    for (t, sid), entries in merged.items():
        itgs = [e[0] for e in entries]
        back = {k: v for e in entries for k, v in e[2].items()}
        integrand = sum((i.integrand() for i in itgs[1:]), itgs[0].integrand())
        # a user's ufl.variable (e.g. F in a hyperelastic P = diff(psi, F)) survives the
        # lowering; its label carries UFL's running count into the FFCx signature of the
        # operator, so every new instance of the form would be a JIT cache miss
        integrand = strip_variables(integrand)
        sd = next((i.subdomain_data() for i in itgs if i.subdomain_data() is not None), None)
        sources = tuple(dict.fromkeys(e[1] for e in entries))
        g = IntegralGroup(t, sid, sd, sources=sources)
        g.operator = restore(
            _operator(integrand, arguments, itgs, msh, rank, bs, gdim, placeholders), back)
        groups.append(g)
    return groups


def _substitution(arg: ufl.Argument, Y: ufl.core.expr.Expr, gdim: int) -> dict:
    """Map ``arg -> Y[:bs]`` and ``grad(arg) -> Y[bs:]`` (reshaped, row-major)."""
    shape = arg.ufl_shape
    gshape = (*shape, gdim)
    bs = int(np.prod(shape, dtype=int))

    def as_shaped(offset: int, sh: tuple[int, ...]) -> ufl.core.expr.Expr:
        idx = offset + np.arange(int(np.prod(sh, dtype=int))).reshape(sh)
        if len(sh) == 0:
            return Y[int(idx)]

        def nest(a):
            return [nest(b) for b in a] if a.ndim > 1 else [Y[int(i)] for i in a]

        return ufl.as_tensor(nest(idx))

    return {ufl.grad(arg): as_shaped(bs, gshape), arg: as_shaped(0, shape)}


def _operator(integrand, arguments, itgs, msh, rank, bs, gdim,
              placeholders) -> ufl.core.expr.Expr | None:
    r"""``D = ∂²I/∂η∂ξ`` (or ``l = ∂I/∂η``) of an integrand, times ``fem.Constant(msh, 1.0)``.

    The arguments and their gradients are replaced by placeholder vectors (``ufl.variable`` of
    a ``fem.Constant``) and the integrand is differentiated with ``ufl.diff``.
    """
    n = xi_size(bs, gdim)
    mapping: dict = {}
    variables = []
    for number, arg in enumerate(arguments):
        c = fem.Constant(msh, np.zeros(n, dtype=dolfinx.default_scalar_type))
        placeholders.append(c)
        # fixed labels (UFL's own count from 0 up, so no clash with a user's ufl.variable):
        # the signature of the (derivative-carrying) operator, hence FFCx's cache key, is then
        # the same for every instance of the same form
        Y = ufl.classes.Variable(c, ufl.classes.Label(-1 - number))
        mapping.update(_substitution(arg, Y, gdim))
        variables.append(Y)
    replaced = ufl.replace(integrand, mapping)
    left = [
        a for a in traverse_unique_terminals(replaced) if isinstance(a, ufl.classes.Argument)
    ]
    if left:
        raise UnsupportedFormError(
            f"Argument {_snippet(left[0], 40)} appears in a form other than u or grad(u) "
            f"in {_snippet(itgs[0])}. Only u and grad(u) (and v, grad(v)) are supported."
        )
    if isinstance(replaced, ufl.classes.Zero):
        return None
    # The derivatives are left to FFCx (applied when it compiles the fem.Expression, on a cache
    # miss only): applying them here re-traversed the whole lowered integrand, loads included
    # (half of the form analysis). The integrand is linear in each argument (checked above by
    # UFL's arity check), so no placeholder survives the differentiation.
    expr = ufl.diff(replaced, variables[0])  # test: eta
    if rank == 2:
        expr = ufl.diff(expr, variables[1])  # trial: xi -> (n_eta, n_xi)
    return fem.Constant(msh, dolfinx.default_scalar_type(1.0)) * expr
