r"""Argument-free factors kept out of UFL's lowering of an integrand.

The plugin lowers each integral (``preprocess_form``: algebra lowering, derivatives applied)
only to read how the arguments enter it (:func:`~.extraction.build_groups`). The parts that do
not contain an argument, such as a manufactured load :math:`-\nabla\cdot\nabla u_e` or a
coefficient expression, need none of that lowering there: FFCx lowers them anyway when it
compiles the operator's ``fem.Expression`` (on a JIT cache miss only). So the largest
argument-free subexpressions are replaced by placeholder constants before the lowering, and
the originals are put back into the operator afterwards; the operator is the same expression,
written with fewer lowered nodes (``tests/test_forms.py`` compares the assembled operators
with and without).

Not done where the lowering must see inside such a factor: Gateaux and variable derivatives
(``ufl.derivative``, ``ufl.diff``) anywhere in the integrand, form operators
(``Interpolate``, external operators), and the operand of a derivative that contains an
argument (``grad(f * u)`` needs ``grad(f)``).
"""

from __future__ import annotations

import ufl
from ufl.algorithms import strip_variables
from ufl.core.expr import Expr

__all__ = ["hide_argument_free", "restore"]

_UNSAFE = (
    ufl.classes.CoefficientDerivative,
    ufl.classes.VariableDerivative,
    ufl.classes.BaseFormOperator,
)
_NOT_VALUES = (ufl.classes.Condition, ufl.classes.ExprList, ufl.classes.ExprMapping)


def hide_argument_free(e: Expr, domain: ufl.AbstractDomain) -> tuple[Expr, dict]:
    """``e`` with its largest argument-free subexpressions replaced by placeholder constants.

    A subexpression is replaced if it has no argument, no free index, is not a terminal or a
    condition, and does not occur inside the operand of a derivative that contains an
    argument.

    Args:
        e: An integrand.
        domain: Its integration domain (of the placeholders).

    Returns:
        ``(e', back)``: the integrand with placeholders and the map placeholder -> original
        (empty, with ``e`` unchanged, where the lowering must see everything).
    """
    nodes = _post_order(e)
    if any(isinstance(n, _UNSAFE) for n in nodes):
        return e, {}
    has_arg: dict[int, bool] = {}
    for n in nodes:  # operands first
        has_arg[id(n)] = isinstance(n, ufl.classes.Argument) or any(
            has_arg[id(o)] for o in n.ufl_operands)
    # everything inside the operand of a derivative acting on an argument stays as written
    zone: set[int] = set()
    for n in nodes:
        if isinstance(n, ufl.classes.Derivative) and has_arg[id(n)]:
            for o in n.ufl_operands:
                zone.update(id(m) for m in _post_order(o))
    mapping: dict = {}
    seen: set[int] = set()
    stack = [e]
    while stack:
        n = stack.pop()
        if id(n) in seen:
            continue
        seen.add(id(n))
        if isinstance(n, ufl.classes.Terminal):
            continue
        if (not has_arg[id(n)] and id(n) not in zone and not isinstance(n, _NOT_VALUES)
                and n.ufl_free_indices == ()):
            mapping[n] = ufl.Constant(domain, shape=n.ufl_shape)
            continue
        stack.extend(n.ufl_operands)
    if not mapping:
        return e, {}
    return ufl.replace(e, mapping), {p: s for s, p in mapping.items()}


def _post_order(e: Expr) -> list[Expr]:
    """The nodes of ``e``, each object once (by identity), operands before their operators."""
    out: list[Expr] = []
    seen: set[int] = set()
    stack = [(e, False)]
    while stack:
        n, done = stack.pop()
        if done:
            out.append(n)
            continue
        if id(n) in seen:
            continue
        seen.add(id(n))
        stack.append((n, True))
        stack.extend((o, False) for o in n.ufl_operands if id(o) not in seen)
    return out


def restore(e: Expr | None, back: dict) -> Expr | None:
    """Put the originals back into ``e``, an operator built from a hidden integrand.

    A user's ``ufl.variable`` inside them is stripped, as in the lowered integrand (its
    counted label would change FFCx's cache key with every new form).
    """
    if e is None or not back:
        return e
    return ufl.replace(e, {p: strip_variables(s) for p, s in back.items()})
