r"""Quadrature rules on reference cells: Gauss rules, composite sub-cell rules, facet rules.

Enrichment functions (RK particles, Heaviside, ...) are not polynomials, so the cells they touch
are integrated with a *composite* rule: the reference cell is split uniformly into sub-cells and a
Gauss rule of the requested degree is mapped affinely onto each sub-cell. Every rule here lives on
the basix reference cell, so the points can be passed straight to
:func:`dolfinx_meshfree.geometry.cell_geometry` / ``tabulate_basis``.

Sub-division of the reference cell with ``s`` subdivisions per edge:

* interval: ``s`` sub-intervals; quadrilateral: ``s^2`` sub-squares; hexahedron: ``s^3`` sub-cubes.
* simplices (triangle: ``s^2``, tetrahedron: ``s^3`` pieces): the Freudenthal-Kuhn
  triangulation. The unit cube :math:`[0,1]^d` split into ``s^d`` sub-cubes, each cut into the
  ``d!`` Kuhn simplices :math:`\{0 \le y_{\sigma_1} \le \dots \le y_{\sigma_d} \le 1\}`,
  triangulates the big Kuhn simplex :math:`K = \{1 \ge y_1 \ge \dots \ge y_d \ge 0\}` with
  exactly ``s^d`` of them. The linear map :math:`X_i = y_i - y_{i+1}` (:math:`y_{d+1} = 0`) has
  determinant 1 and maps :math:`K` onto the reference simplex
  :math:`\{X \ge 0, \sum_i X_i \le 1\}`, so the reference simplex is split into ``s^d``
  simplices of equal volume :math:`1/(d!\, s^d)`.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

import basix

from ..geometry import cell_diameters

__all__ = [
    "FACET_DEGREE",
    "FACET_SUBDIVISIONS",
    "QuadratureRule",
    "boundary_facet_rule",
    "enriched_rule",
    "facet_rule",
    "gauss",
    "reference_subcells",
    "resolved_batches",
    "resolved_subdivisions",
    "subcell_rule",
    "to_basix_cell",
]


@dataclass(frozen=True)
class QuadratureRule:
    """A quadrature rule on a reference cell.

    Attributes:
        points: Reference points, shape ``(nq, tdim)``.
        weights: Weights, shape ``(nq,)``; they sum to the reference cell volume.
        degree: Polynomial degree integrated exactly (on every sub-cell).
        subdivisions: Number of subdivisions per reference edge (1 for a plain Gauss rule).
    """

    points: npt.NDArray[np.float64]
    weights: npt.NDArray[np.float64]
    degree: int
    subdivisions: int = 1

    @property
    def num_points(self) -> int:
        """Number of quadrature points ``nq``."""
        return int(self.weights.shape[0])


def to_basix_cell(cell: basix.CellType | object | str) -> basix.CellType:
    """Convert a basix ``CellType``, a dolfinx ``mesh.CellType`` or a name to a basix cell.

    Args:
        cell: ``basix.CellType``, ``dolfinx.mesh.CellType`` or a string such as
            ``"triangle"``.

    Returns:
        The basix cell type.
    """
    if isinstance(cell, basix.CellType):
        return cell
    name = cell if isinstance(cell, str) else getattr(cell, "name", None)
    if name is None:
        raise TypeError(f"Cannot interpret {cell!r} as a cell type")
    try:
        return getattr(basix.CellType, name.lower())
    except AttributeError as err:
        raise ValueError(f"Unknown cell type {name!r}") from err


def _reference_volume(cell: basix.CellType) -> float:
    return float(basix.cell.volume(cell))


def gauss(cell: basix.CellType | object | str, degree: int) -> QuadratureRule:
    """Basix default Gauss rule exact for polynomials of degree ``degree``.

    Args:
        cell: Reference cell (see :func:`to_basix_cell`).
        degree: Polynomial degree integrated exactly.

    Returns:
        The rule; ``weights.sum()`` is the reference volume.
    """
    c = to_basix_cell(cell)
    if c == basix.CellType.point:
        return QuadratureRule(np.zeros((1, 0)), np.ones(1), int(degree), 1)
    X, w = basix.make_quadrature(c, max(int(degree), 0))
    return QuadratureRule(np.ascontiguousarray(X, dtype=np.float64), np.asarray(w, np.float64),
                          int(degree), 1)


def reference_subcells(
    cell: basix.CellType | object | str, subdivisions: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""Affine maps of a uniform subdivision of the reference cell onto itself.

    Sub-cell ``k`` is the image :math:`X = b_k + A_k \hat X` of the reference cell, with all
    sub-cells of equal volume :math:`|\hat T| / s^d`.

    Args:
        cell: Reference cell (interval, triangle, quadrilateral, tetrahedron, hexahedron).
        subdivisions: ``s >= 1`` subdivisions per edge.

    Returns:
        ``(b, A)``: offsets ``(nsub, tdim)`` and matrices ``(nsub, tdim, tdim)``;
        ``nsub = s**tdim``.
    """
    c = to_basix_cell(cell)
    s = int(subdivisions)
    if s < 1:
        raise ValueError("subdivisions must be >= 1")
    CT = basix.CellType
    if c in (CT.interval, CT.quadrilateral, CT.hexahedron):
        d = {CT.interval: 1, CT.quadrilateral: 2, CT.hexahedron: 3}[c]
        corners = np.stack(np.meshgrid(*[np.arange(s)] * d, indexing="ij"), -1).reshape(-1, d)
        b = corners[:, ::-1].astype(np.float64) / s  # x fastest
        A = np.broadcast_to(np.eye(d) / s, (len(b), d, d)).copy()
        return b, A
    if c in (CT.triangle, CT.tetrahedron):
        d = 2 if c == CT.triangle else 3
        corners = np.stack(np.meshgrid(*[np.arange(s)] * d, indexing="ij"), -1).reshape(-1, d)
        verts = []
        for perm in itertools.permutations(range(d)):
            # Kuhn simplex: c, c+e_p0, c+e_p0+e_p1, ... (in the cube of side 1)
            steps = np.zeros((d + 1, d))
            for k, p in enumerate(perm):
                steps[k + 1 :, p] += 1.0
            verts.append(corners[:, None, :] + steps[None])
        Y = np.concatenate(verts, axis=0) / s  # (s^d d!, d+1, d) in the unit cube
        cen = Y.mean(axis=1)
        keep = np.all(np.diff(cen, axis=1) < 0.0, axis=1)  # inside y_1 > y_2 > ... > y_d
        Y = Y[keep]
        # map y -> X, X_i = y_i - y_{i+1}
        X = Y - np.concatenate([Y[..., 1:], np.zeros((*Y.shape[:-1], 1))], axis=-1)
        b = X[:, 0, :]
        A = np.swapaxes(X[:, 1:, :] - X[:, :1, :], 1, 2)  # columns: edge vectors
        order = np.lexsort(np.round(X.mean(axis=1), 12).T)
        assert len(b) == s**d
        return np.ascontiguousarray(b[order]), np.ascontiguousarray(A[order])
    raise NotImplementedError(f"Sub-cell subdivision not implemented for {c.name}")


def subcell_rule(
    cell: basix.CellType | object | str, degree: int, subdivisions: int
) -> QuadratureRule:
    r"""Composite Gauss rule over a uniform subdivision of the reference cell.

    With sub-cell maps :math:`X = b_k + A_k \hat X` and a Gauss rule
    :math:`(\hat X_q, \hat w_q)` of degree ``degree``, the points are
    :math:`b_k + A_k \hat X_q` and the weights :math:`|\det A_k| \hat w_q`. Affine maps preserve
    polynomial degree, so the rule is exact for polynomials of degree ``degree``; it also
    integrates piecewise polynomials on the sub-cells exactly, and converges for smooth
    non-polynomial integrands (RK functions) as ``s`` grows.

    Args:
        cell: Reference cell.
        degree: Degree of the Gauss rule on every sub-cell.
        subdivisions: ``s`` subdivisions per edge (``s**tdim`` sub-cells).

    Returns:
        The rule with ``s**tdim * nq`` points.
    """
    c = to_basix_cell(cell)
    base = gauss(c, degree)
    if int(subdivisions) == 1:
        return QuadratureRule(base.points, base.weights, int(degree), 1)
    b, A = reference_subcells(c, subdivisions)
    X = b[:, None, :] + np.einsum("kij,qj->kqi", A, base.points)
    w = np.abs(np.linalg.det(A))[:, None] * base.weights[None, :]
    return QuadratureRule(np.ascontiguousarray(X.reshape(-1, base.points.shape[1])),
                          w.reshape(-1), int(degree), int(subdivisions))


def facet_rule(
    cell: basix.CellType | object | str, degree: int, subdivisions: int = 1
) -> QuadratureRule:
    """Rule on the reference facet of ``cell`` (for exterior-facet integrals ``ds``).

    Args:
        cell: The (volume) reference cell; its facets must all be of one type.
        degree: Degree of the Gauss rule.
        subdivisions: Subdivisions per facet edge.

    Returns:
        A rule with points of shape ``(nq, tdim - 1)`` on the reference facet (interval,
        triangle or quadrilateral; a single point of weight 1 for an interval cell).
    """
    c = to_basix_cell(cell)
    tdim = len(basix.topology(c)) - 1
    ftypes = set(basix.cell.subentity_types(c)[tdim - 1])
    if len(ftypes) != 1:
        raise NotImplementedError(f"{c.name} has facets of several types")
    ftype = ftypes.pop()
    if ftype == basix.CellType.point:
        return QuadratureRule(np.zeros((1, 0)), np.ones(1), int(degree), 1)
    return subcell_rule(ftype, degree, subdivisions)


# The rule of every boundary (``ds``, Nitsche, SCNI contour) integral the plugin evaluates itself.
# The SCNI contour rule must be the same as the one of the weak form's ``ds`` terms: that is what
# makes the integration constraint of the smoothed gradients hold to round-off.
FACET_DEGREE = 6
FACET_SUBDIVISIONS = 4


def boundary_facet_rule(cell: basix.CellType | object | str) -> QuadratureRule:
    """The facet rule of the plugin's boundary integrals (degree 6 Gauss on 4 sub-facets).

    Args:
        cell: The (volume) reference cell.
    """
    return facet_rule(cell, FACET_DEGREE, subdivisions=FACET_SUBDIVISIONS)


# (subdivisions, base degree) of the default enriched-cell rule, per cell type.
# Measured (P1 + quadratic RK, support 2.5, triangles): 4 sub-triangles x degree 6 (48 points)
# loses the H1 rate at 32 -> 64 cells per side (elasticity 1.47, Poisson with jitter 0.2: 1.54);
# every rule with 16 sub-triangles (96-192 points) keeps 2.0-2.15. Sub-cell size matters more
# than the degree, because the cubic-spline window has jumps in its third derivative.
_ENRICHED_DEFAULTS: dict[basix.CellType, tuple[int, int]] = {
    basix.CellType.interval: (4, 5),
    basix.CellType.triangle: (4, 3),  # 16 sub-triangles x 6 points (96) for RK order <= 2
    basix.CellType.quadrilateral: (4, 5),  # 16 sub-squares x 9 points
    basix.CellType.tetrahedron: (2, 4),  # 8 sub-tets x 14 points
    basix.CellType.hexahedron: (2, 5),  # 8 sub-cubes x 27 points
}


def enriched_rule(cell: basix.CellType | object | str, rk_order: int = 1) -> QuadratureRule:
    """Default rule for cells touched by enrichment functions (the one place to tune it).

    Defaults (``s`` subdivisions per edge x Gauss degree ``p``) are the table
    ``_ENRICHED_DEFAULTS`` of this module (e.g. triangle 4 x 3: 16 sub-triangles x 6 points;
    tetrahedron 2 x 4: 8 sub-tets x 14 points). The degree is raised by
    ``max(0, rk_order - 1)`` for higher-order RK bases (the integrand of a stiffness matrix
    contains products of two degree-``rk_order`` corrections times a kernel).

    Args:
        cell: Reference cell.
        rk_order: Polynomial order of the RK correction basis.

    Returns:
        The composite rule.
    """
    c = to_basix_cell(cell)
    if c not in _ENRICHED_DEFAULTS:
        raise NotImplementedError(f"No enriched rule for {c.name}")
    s, p = _ENRICHED_DEFAULTS[c]
    return subcell_rule(c, p + max(0, int(rk_order) - 1), s)


# Resolution of the default enriched rule. Its sub-cells were tuned where the particle spacing
# h_p is about the mesh spacing (cell diameter / h_p ~ 1.4 on the structured triangles), i.e.
# sub-cells of ~0.35 h_p. A cell much larger than the spacing of its particles (a cloud graded
# toward a singularity) holds many supports and their kinks per sub-cell: on the L-shape corner
# of demo_reentrant_corner.py (particles 20x finer than the cells there), at h = 1/32 the
# default rule gave an H1 error of 1.2e-1 where 64 sub-triangles everywhere give 1.5e-2 (at
# 2.6x the time). Cells with diameter / h_p > SPACING_RATIO * 2^(k-1) get 2^k times more
# subdivisions per edge, k <= MAX_EXTRA_LEVELS. Measured there (h = 1/16, 1/32; H1 error, wall
# time): (ratio 4, 1 level) 3.23e-2 0.75 s, 1.54e-2 4.3 s (before: 3.6e-2 0.74 s, 1.2e-1 4.2 s);
# (4, 2 levels) 3.23e-2 1.1 s, 1.52e-2 5.6 s; (2, 3 levels) 3.23e-2 4.9 s, 1.51e-2 20 s. Uniform
# and jittered clouds (ratio ~1.4) and the 0.7h..1.3h graded cloud of the tests keep the rule.
SPACING_RATIO = 4.0
MAX_EXTRA_LEVELS = 1


def resolved_subdivisions(
    ratio: npt.NDArray[np.float64], subdivisions: int
) -> npt.NDArray[np.int64]:
    """Subdivisions per edge of the default rule on cells with ``ratio`` = diameter / h_p.

    Args:
        ratio: Cell diameter over the smallest particle spacing on the cell (0 or inf-safe:
            cells without particles keep ``subdivisions``).
        subdivisions: The default rule's subdivisions per edge.

    Returns:
        ``subdivisions * 2**k`` per cell (see ``SPACING_RATIO``, ``MAX_EXTRA_LEVELS``).
    """
    r = np.where(np.isfinite(ratio) & (ratio > 0), ratio, 0.0)
    with np.errstate(divide="ignore"):
        k = np.ceil(np.log2(np.maximum(r, 1e-300) / SPACING_RATIO))
    k = np.clip(k, 0, MAX_EXTRA_LEVELS).astype(np.int64)
    return int(subdivisions) * 2**k


@functools.cache
def _subcell_rule_cached(cell: str, degree: int, subdivisions: int) -> QuadratureRule:
    return subcell_rule(cell, degree, subdivisions)


def resolved_batches(msh, cells: npt.NDArray[np.int32], rule: QuadratureRule,
                     spacing: npt.NDArray[np.float64]) -> list[tuple]:
    """Batches ``(cells, X, w)`` of ``rule``, finer on cells much larger than their particles.

    The subdivisions come from :func:`resolved_subdivisions` of diameter / ``spacing``.

    Args:
        msh: The mesh of ``cells`` (local indices).
        cells: The cells.
        rule: The default (composite) rule.
        spacing: Smallest particle spacing per cell (inf: no particles).
    """
    if not np.isfinite(spacing).any():
        return [(cells, rule.points, rule.weights)]
    with np.errstate(divide="ignore", invalid="ignore"):
        subdiv = resolved_subdivisions(cell_diameters(msh, cells) / spacing, rule.subdivisions)
    out = []
    for s in np.unique(subdiv):
        r = rule if s == rule.subdivisions else _subcell_rule_cached(
            msh.topology.cell_name(), rule.degree, int(s))
        out.append((cells[subdiv == s], r.points, r.weights))
    return out
