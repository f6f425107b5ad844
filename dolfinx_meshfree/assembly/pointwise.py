"""Evaluation of the pointwise operators of integral groups at reference points.

The integration entities of a group (its cells, its exterior facets), one ``fem.Expression``
per group and point set, and its tabulation on cells and on (cell, local facet) pairs, with the
facet points unpermuted so that every entity is evaluated at the caller's points.
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import fem

from ..arrays import unique
from .extraction import EVERYWHERE, IntegralGroup

__all__ = [
    "compile_expression",
    "evaluate",
    "evaluate_facets",
    "facet_permutation_codes",
    "facet_type",
    "group_cells",
    "group_facets",
    "unpermute_facet_points",
]


# -- integration entities ---------------------------------------------------------------------
def _tags(group: IntegralGroup, dim: int):
    sd = group.subdomain_data
    if sd is None:
        raise ValueError(
            f"Integral group ({group.integral_type}, {group.subdomain_id}) has a subdomain "
            "id but its measure has no subdomain_data."
        )
    if isinstance(sd, list | tuple):
        return dict((int(i), np.asarray(e, dtype=np.int32)) for i, e in sd)
    if sd.dim != dim:
        raise ValueError(
            f"subdomain_data of ({group.integral_type}, {group.subdomain_id}) has "
            f"dimension {sd.dim}, expected {dim}."
        )
    return sd


def group_cells(msh: dolfinx.mesh.Mesh, group: IntegralGroup) -> npt.NDArray[np.int32]:
    """Owned cells of a cell-integral group (all, or those tagged with its id)."""
    tdim = msh.topology.dim
    n_owned = msh.topology.index_map(tdim).size_local
    if group.subdomain_id == EVERYWHERE:
        return np.arange(n_owned, dtype=np.int32)
    tags = _tags(group, tdim)
    if isinstance(tags, dict):
        c = tags.get(group.subdomain_id, np.zeros(0, dtype=np.int32)).ravel()
        return unique(c[c < n_owned]).astype(np.int32)
    ent = fem.compute_integration_domains(
        fem.IntegralType.cell, msh.topology, tags.find(group.subdomain_id)
    )
    return np.asarray(ent, dtype=np.int32)


def group_facets(
    msh: dolfinx.mesh.Mesh, group: IntegralGroup
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]:
    """Owned exterior-facet entities ``(cells, local_facets)`` of a ``ds`` group."""
    tdim = msh.topology.dim
    top = msh.topology
    top.create_connectivity(tdim - 1, tdim)
    top.create_connectivity(tdim, tdim - 1)
    n_owned = top.index_map(tdim).size_local
    if group.subdomain_id == EVERYWHERE:
        facets = dolfinx.mesh.exterior_facet_indices(top)
    else:
        tags = _tags(group, tdim - 1)
        if isinstance(tags, dict):
            e = tags.get(group.subdomain_id, np.zeros(0, dtype=np.int32)).reshape(-1, 2)
            e = e[e[:, 0] < n_owned]
            return e[:, 0].copy(), e[:, 1].copy()
        facets = np.intersect1d(
            tags.find(group.subdomain_id), dolfinx.mesh.exterior_facet_indices(top)
        )
    ent = fem.compute_integration_domains(
        fem.IntegralType.exterior_facet, top, facets.astype(np.int32)
    )
    ent = np.asarray(ent, dtype=np.int32).reshape(-1, 2)
    ent = ent[ent[:, 0] < n_owned]
    return ent[:, 0].copy(), ent[:, 1].copy()


# -- tabulation ---------------------------------------------------------------------------------
def compile_expression(group: IntegralGroup, X: npt.NDArray[np.floating]) -> fem.Expression:
    """The group's ``fem.Expression`` at points ``X`` (cached on the group by the bytes of X)."""
    key = (X.shape, X.tobytes())
    expr = group._expressions.get(key)
    if expr is None:
        # COMM_SELF: the JIT is collective on its communicator, and ranks may evaluate
        # different point sets (or none); FFCx's file cache handles concurrent compiles.
        expr = fem.Expression(
            group.operator, X, comm=MPI.COMM_SELF, dtype=dolfinx.default_scalar_type
        )
        group._expressions[key] = expr
    return expr


def evaluate(msh: dolfinx.mesh.Mesh, group: IntegralGroup, entities, X, dim: int,
             value_shape: tuple[int, ...]) -> npt.NDArray[np.floating]:
    """Operator of ``group`` on ``entities`` (cells, or (cell, facet) rows) at points ``X``."""
    X = np.ascontiguousarray(np.asarray(X, dtype=np.float64).reshape(-1, dim))
    n = entities.shape[0]
    shape = (n, X.shape[0], *value_shape)
    if group.operator is None or n == 0:
        return np.zeros(shape, dtype=dolfinx.default_scalar_type)
    return compile_expression(group, X).eval(msh, entities).reshape(shape)


def evaluate_facets(msh: dolfinx.mesh.Mesh, group: IntegralGroup, cells, local_facets, Xf,
                    value_shape: tuple[int, ...]) -> npt.NDArray[np.floating]:
    """Operator of a ``ds`` group on (cell, local facet) pairs at reference facet points ``Xf``.

    Entities are grouped by facet permutation code; each group is evaluated with the
    points unpermuted by :func:`unpermute_facet_points`.
    """
    tdim = msh.topology.dim
    cells = np.asarray(cells, dtype=np.int32).ravel()
    local_facets = np.asarray(local_facets, dtype=np.int32).ravel()
    ent = np.ascontiguousarray(np.column_stack([cells, local_facets]), dtype=np.int32)
    Xf = np.asarray(Xf, dtype=np.float64).reshape(-1, tdim - 1)
    codes = facet_permutation_codes(msh, cells, local_facets)
    out = np.zeros((len(cells), Xf.shape[0], *value_shape), dolfinx.default_scalar_type)
    for code in unique(codes):
        sel = codes == code
        Y = unpermute_facet_points(Xf, int(code), facet_type(msh))
        out[sel] = evaluate(msh, group, ent[sel], Y, tdim - 1, value_shape)
    return out


# -- facet permutations -------------------------------------------------------------------------
def facet_type(msh: dolfinx.mesh.Mesh) -> str:
    """Name of the (single) facet type of the mesh's cells."""
    cell = msh.basix_cell()
    tdim = msh.topology.dim
    types = {
        basix.cell.sub_entity_type(cell, tdim - 1, i)
        for i in range(len(basix.topology(cell)[tdim - 1]))
    }
    if len(types) != 1:
        raise NotImplementedError(f"Facet integrals on {cell.name} cells (mixed facet types).")
    return types.pop().name


def facet_permutation_codes(msh: dolfinx.mesh.Mesh, cells, local_facets) -> npt.NDArray[np.uint8]:
    """Per-entity facet permutation code ``2*rotations + reflection`` (dolfinx).

    The permutations must have been created (collectively) beforehand.
    """
    tdim = msh.topology.dim
    if tdim < 2 or len(cells) == 0:
        return np.zeros(len(cells), dtype=np.uint8)
    top = msh.topology
    perms = top.get_facet_permutations()
    nfc = dolfinx.cpp.mesh.cell_num_entities(top.cell_type, tdim - 1)
    return perms[cells.astype(np.int64) * nfc + local_facets]


def unpermute_facet_points(
    Xf: npt.NDArray[np.float64], code: int, facet_type: str
) -> npt.NDArray[np.float64]:
    """Points ``Y`` with ``P_code(Y) = Xf`` for FFCx's facet point permutation ``P_code``.

    On entities whose facet is rotated/reflected relative to the reference, a facet
    ``fem.Expression`` is tabulated at the *permuted* points ``P(Y)`` of its compiled points
    ``Y`` (FFCx ``permute_quadrature_*``: ``rot`` rotations ``R``, then the reflection
    ``(x, y) -> (y, x)``; ``x -> 1 - x`` on intervals; ``code = 2*rot + ref``). Compiling at
    ``Y = P^{-1}(Xf) = R^{-rot}(S^{ref}(Xf))`` makes it evaluate at ``Xf`` itself, the points
    the caller's basis tables use. Triangle ``R(x, y) = (y, 1-x-y)`` (``R^3 = I``),
    quadrilateral ``R(x, y) = (y, 1-x)`` (``R^4 = I``).

    Args:
        Xf: Reference facet points ``(nq, tdim-1)``.
        code: dolfinx facet permutation code.
        facet_type: ``"interval"``, ``"triangle"`` or ``"quadrilateral"``.

    Returns:
        The pre-image points ``(nq, tdim-1)``.
    """
    if code == 0:
        return Xf
    ref, rot = code % 2, code // 2
    if facet_type == "interval":
        return 1.0 - Xf if ref else Xf.copy()
    Y = Xf[:, ::-1].copy() if ref else Xf.copy()
    if facet_type == "triangle":
        for _ in range((3 - rot) % 3):
            Y = np.column_stack([Y[:, 1], 1.0 - Y[:, 0] - Y[:, 1]])
    elif facet_type == "quadrilateral":
        for _ in range((4 - rot) % 4):
            Y = np.column_stack([Y[:, 1], 1.0 - Y[:, 0]])
    else:
        raise NotImplementedError(f"Facet point permutations on {facet_type} facets.")
    return Y
