r"""Pointwise operators extracted from a user's UFL forms.

The enrichment blocks of the system are integrated by the plugin in numpy, at its own
quadrature points. What it needs from the user's form is the *pointwise* operator. For a
bilinear form :math:`a(u, v) = \sum_g \int_{\Omega_g} I_g(u, v)` on a Lagrange space
:math:`V` (scalar, ``bs = 1``, or blocked, ``bs`` = value size) write

.. math::

    \xi(u) = [u_0, \dots, u_{bs-1},\;
               \partial_0 u_0, \dots, \partial_{d-1} u_0,\;
               \partial_0 u_1, \dots]
    \in \mathbb{R}^{n_\xi}, \qquad n_\xi = bs\,(1 + d),

with :math:`d` = ``gdim`` (values, then the gradient flattened row-major, i.e.
component-major), and likewise :math:`\eta(v)`. Every integrand bilinear in
:math:`(u, \nabla u) \times (v, \nabla v)` is

.. math::

    I_g(u, v)(x) = \eta(v)(x)^T D_g(x)\, \xi(u)(x), \qquad
    D_g = \frac{\partial^2 I_g}{\partial \eta\, \partial \xi}
    \in \mathbb{R}^{n_\eta \times n_\xi}

(test rows, trial columns), and a linear form has :math:`I_g(v) = \eta(v)^T l_g(x)`.
:math:`D_g` and :math:`l_g` are obtained symbolically: the arguments and their gradients
are replaced by placeholder vectors (``ufl.variable`` of a ``fem.Constant``) and the
integrand is differentiated with ``ufl.diff``. The result is compiled to a
``dolfinx.fem.Expression`` and tabulated at any reference points, on cells or on
(cell, local facet) pairs. The element matrix of two sets of functions with
:math:`\xi`-tables :math:`\Xi` (see :func:`eta_basis`) is then

.. math::

    K_e = \sum_q w_q |J_q|\, \Xi_{test,q}^T D_q\, \Xi_{trial,q}.

Grouping by ``(integral_type, subdomain_id)`` and the form checks are in
:mod:`~.assembly.extraction` (quadrature metadata is ignored, see
:func:`~.assembly.extraction.build_groups`), the evaluation in :mod:`~.assembly.pointwise`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx
import ufl
from dolfinx import fem

from . import pointwise as _pw
from .extraction import (
    EVERYWHERE,
    IntegralGroup,
    UnsupportedFormError,
    build_groups,
    check_arguments,
    check_form,
    check_real,
    xi_size,
)

__all__ = [
    "IntegralGroup",
    "PointwiseBilinear",
    "PointwiseLinear",
    "UnsupportedFormError",
    "eta_basis",
    "memoized",
    "pointwise_bilinear",
    "pointwise_linear",
    "xi_size",
]


def eta_basis(
    bs: int,
    gdim: int,
    N: npt.NDArray[np.floating],
    dN: npt.NDArray[np.floating],
) -> npt.NDArray[np.floating]:
    r"""ξ-table of blocked (unrolled) basis functions.

    The unrolled function ``j = k*bs + c`` is :math:`\phi_j = N_k e_c`, so

    .. math::

        \xi(\phi_j)_{c'} = \delta_{c c'} N_k, \qquad
        \xi(\phi_j)_{bs + c' d + i} = \delta_{c c'} \partial_i N_k .

    Args:
        bs: Block size of the space (1 for scalar spaces).
        gdim: Geometric dimension.
        N: Scalar basis values, shape ``(nc, nq, nf)``.
        dN: Physical gradients of the scalar basis, shape ``(nc, nq, nf, gdim)``.

    Returns:
        ``Xi`` of shape ``(nc, nq, n_ξ, nf*bs)`` with ``n_ξ = bs*(1+gdim)``; an element
        matrix is ``K_e = Σ_q w_q |J_q| Xi_testᵀ D_q Xi_trial``.
    """
    N = np.asarray(N)
    dN = np.asarray(dN)
    if N.ndim != 3 or dN.ndim != 4 or dN.shape[:3] != N.shape or dN.shape[3] != gdim:
        raise ValueError(
            f"eta_basis expects N (nc, nq, nf) and dN (nc, nq, nf, {gdim}); "
            f"got {N.shape} and {dN.shape}."
        )
    nc, nq, nf = N.shape
    eye = np.eye(bs, dtype=N.dtype)
    vals = np.einsum("cqk,ab->cqakb", N, eye).reshape(nc, nq, bs, nf * bs)
    grads = np.einsum("cqkd,ab->cqadkb", dN, eye).reshape(nc, nq, bs * gdim, nf * bs)
    return np.concatenate([vals, grads], axis=2)


class _PointwiseOperator:
    """Shared machinery of :class:`PointwiseBilinear` and :class:`PointwiseLinear`."""

    _rank: int = -1

    def __init__(self, form: ufl.Form, V: fem.FunctionSpace | None = None):
        check_form(form)
        self._form = form
        self._V = check_arguments(form, V, self._rank)
        self._msh = self._V.mesh
        check_real(form)
        self._bs = int(self._V.dofmap.bs)
        self._gdim = int(self._msh.geometry.dim)
        self._tdim = int(self._msh.topology.dim)
        self._placeholders: list = []
        self._groups = build_groups(
            form, self._msh, self._rank, self._bs, self._gdim, self._placeholders
        )
        if any(g.integral_type == "exterior_facet" for g in self._groups):
            # collective topology work happens here, once, so that facets()/evaluate_facets()
            # need no collective call afterwards
            top = self._msh.topology
            top.create_connectivity(self._tdim - 1, self._tdim)
            top.create_connectivity(self._tdim, self._tdim - 1)
            top.create_entity_permutations()

    # -- public API ------------------------------------------------------------------------
    @property
    def V(self) -> fem.FunctionSpace:
        """The space of the form's arguments."""
        return self._V

    @property
    def mesh(self) -> dolfinx.mesh.Mesh:
        """The mesh of V."""
        return self._msh

    @property
    def form(self) -> ufl.Form:
        """The UFL form the operator was extracted from."""
        return self._form

    @property
    def bs(self) -> int:
        """Block size (value size) of V."""
        return self._bs

    @property
    def nxi(self) -> int:
        """Size ``bs*(1+gdim)`` of ξ and η."""
        return xi_size(self._bs, self._gdim)

    @property
    def groups(self) -> list[IntegralGroup]:
        """Integral groups, one per ``(integral_type, subdomain_id)``, in form order."""
        return list(self._groups)

    def group(self, integral_type: str, subdomain_id: int = EVERYWHERE) -> IntegralGroup:
        """Return the group with the given type and id (``-1`` = everywhere).

        Raises:
            KeyError: No such group in the form.
        """
        for g in self._groups:
            if g.integral_type == integral_type and g.subdomain_id == subdomain_id:
                return g
        raise KeyError((integral_type, subdomain_id))

    def cells(self, group: IntegralGroup) -> npt.NDArray[np.int32]:
        """Owned cells of a cell-integral group.

        "Everywhere" gives all owned cells; an id gives the owned cells tagged with it in the
        measure's ``MeshTags`` (through ``compute_integration_domains``) or listed for it in
        the ``[(id, cells)]`` form of ``subdomain_data`` (ghost cells dropped).

        Args:
            group: A group with ``integral_type == "cell"``.

        Returns:
            Sorted local indices of owned cells, int32.
        """
        self._expect(group, "cell")
        return _pw.group_cells(self._msh, group)

    def facets(self, group: IntegralGroup) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]:
        """Owned exterior-facet integration entities of a ``ds`` group.

        Args:
            group: A group with ``integral_type == "exterior_facet"``.

        Returns:
            ``(cells, local_facets)``, int32 arrays of equal length: the owned cell attached
            to each owned exterior facet (of the id, or all for "everywhere") and the
            facet's local index in that cell.
        """
        self._expect(group, "exterior_facet")
        return _pw.group_facets(self._msh, group)

    def _expect(self, group: IntegralGroup, integral_type: str) -> None:
        if group not in self._groups:
            raise ValueError("Integral group does not belong to this operator.")
        if group.integral_type != integral_type:
            raise ValueError(
                f"Group ({group.integral_type}, {group.subdomain_id}) is not of type "
                f"'{integral_type}'."
            )

    def _value_shape(self) -> tuple[int, ...]:
        n = self.nxi
        return (n, n) if self._rank == 2 else (n,)

    def evaluate(
        self, group: IntegralGroup, cells: npt.ArrayLike, X: npt.ArrayLike
    ) -> npt.NDArray[np.floating]:
        """Tabulate the pointwise operator of a cell group.

        Args:
            group: A ``"cell"`` group of this operator.
            cells: Local cell indices (owned; ghosts work if coefficients are updated).
            X: Reference points, shape ``(nq, tdim)``. One ``fem.Expression`` is compiled
                per distinct X (cached by its bytes).

        Returns:
            ``D`` of shape ``(nc, nq, n_η, n_ξ)`` (bilinear) or ``l`` of shape
            ``(nc, nq, n_η)`` (linear).

        Note:
            Not collective: the expression is JIT-compiled on ``MPI.COMM_SELF``, so ranks may
            pass different (or empty) cell lists and point sets.
        """
        self._expect(group, "cell")
        cells = np.ascontiguousarray(cells, dtype=np.int32).ravel()
        return _pw.evaluate(self._msh, group, cells, X, self._tdim, self._value_shape())

    def evaluate_facets(
        self,
        group: IntegralGroup,
        cells: npt.ArrayLike,
        local_facets: npt.ArrayLike,
        Xf: npt.ArrayLike,
    ) -> npt.NDArray[np.floating]:
        """Tabulate the pointwise operator of an exterior-facet group.

        Args:
            group: An ``"exterior_facet"`` group of this operator.
            cells: Local cell index of each facet entity.
            local_facets: Local facet index (in the cell) of each entity.
            Xf: Reference *facet* points, shape ``(nqf, tdim-1)``; point ``Xf_j`` is mapped
                to the cell's reference facet ``f`` as ``v_0 + T_f Xf_j`` (basix facet
                geometry, the ``facet_jacobians`` ``T_f``), as FFCx does.

        Returns:
            ``D`` of shape ``(ne, nqf, n_η, n_ξ)`` or ``l`` of shape ``(ne, nqf, n_η)``.
        """
        self._expect(group, "exterior_facet")
        return _pw.evaluate_facets(self._msh, group, cells, local_facets, Xf,
                                   self._value_shape())


class PointwiseBilinear(_PointwiseOperator):
    """Pointwise operator ``D(x)`` of a bilinear form: ``I(u, v) = η(v)ᵀ D ξ(u)``.

    Build with :func:`pointwise_bilinear`. Rows are test (η) components, columns trial (ξ)
    components, both ordered ``[values, gradient row-major]``.
    """

    _rank = 2


class PointwiseLinear(_PointwiseOperator):
    """Pointwise load ``l(x)`` of a linear form: ``I(v) = η(v)ᵀ l``.

    Build with :func:`pointwise_linear`.
    """

    _rank = 1


#: The last few operators built, keyed by the identity of (kind, form, space, options); the
#: entries hold the form and the space, so an identity cannot be reused while cached.
_MEMO: dict[tuple, tuple] = {}
_MEMO_SIZE = 8


def memoized(kind: str, form: ufl.Form, V, build, options: tuple = ()):
    """``build()``, or the object built before for the same form and space objects.

    A crack-growth study (or any loop) builds a new enriched system on the same mesh with
    the same UFL forms at every step; the form analysis, the compiled ``fem.Expression``
    kernels and dolfinx's ``fem.form`` are then made once. Keyed by object identity (a UFL
    form edited in place is not supported: UFL forms are immutable).
    """
    key = (kind, id(form), id(V), options)
    hit = _MEMO.get(key)
    if hit is not None and hit[0] is form and hit[1] is V:
        return hit[2]
    obj = build()
    _MEMO[key] = (form, V, obj)
    while len(_MEMO) > _MEMO_SIZE:
        del _MEMO[next(iter(_MEMO))]
    return obj


def pointwise_bilinear(a: ufl.Form, V: fem.FunctionSpace | None = None) -> PointwiseBilinear:
    """Extract the pointwise operator ``D(x)`` of a bilinear form.

    Args:
        a: Bilinear UFL form with TestFunction and TrialFunction on the same scalar or
            blocked Lagrange space; only ``dx``/``ds`` integrals whose integrands are
            bilinear in ``(u, ∇u) × (v, ∇v)``.
        V: The space (defaults to the arguments' space; must equal it if given).

    Returns:
        The operator; ``D`` per group from :meth:`PointwiseBilinear.evaluate`.

    Raises:
        UnsupportedFormError: dS/vertex integrals, wrong number of arguments, different
            test/trial spaces, nonlinear integrands, second derivatives of an argument,
            complex mode.

    Note:
        Construction is collective when the form has ``ds`` integrals (facet connectivity
        and permutations are created on the mesh topology); ``cells``/``facets``/
        ``evaluate*`` are local afterwards. Quadrature metadata is ignored.
    """
    return memoized("bilinear", a, V, lambda: PointwiseBilinear(a, V))


def pointwise_linear(L: ufl.Form, V: fem.FunctionSpace | None = None) -> PointwiseLinear:
    """Extract the pointwise load ``l(x)`` of a linear form ``L(v) = ∫ η(v)ᵀ l``.

    Args:
        L: Linear UFL form (one TestFunction), ``dx``/``ds`` integrals only.
        V: The test space (defaults to the argument's space).

    Returns:
        The operator; ``l`` per group from :meth:`PointwiseLinear.evaluate`.

    Raises:
        UnsupportedFormError: As :func:`pointwise_bilinear`.
    """
    return memoized("linear", L, V, lambda: PointwiseLinear(L, V))
