r"""Level sets on the FE nodes: nodal values, cut cells and their sub-triangle rule.

Shared by the ridge enrichment of material interfaces (:mod:`~.enrichments.ridge`) and the void
(:mod:`~.enrichments.void`): a level set :math:`\phi` is known through its nodal values
:math:`\phi_I` (decided by the owner of each node and sent to the ghosts, so every rank sees
the same cut cells), its geometry is the zero line of the P1 interpolant
:math:`\phi_h = \sum_I N_I \phi_I`, and the cut cells get the level-set split of
:func:`~dolfinx_meshfree.quadrature.cut.split_by_level_set`.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import fem

__all__: list[str] = []

LevelSet = Callable | fem.Function


def check_space(V: fem.FunctionSpace, who: str) -> None:
    """Level-set enrichments need P1 on affine triangles (phi_h is linear on each cell)."""
    msh = V.mesh
    if (msh.topology.cell_type != dolfinx.mesh.CellType.triangle
            or V.element.basix_element.degree != 1 or msh.geometry.cmaps[0].degree != 1):
        raise NotImplementedError(
            f"{who}: level sets are implemented for P1 spaces on affine triangle meshes "
            f"(got degree {V.element.basix_element.degree} on {msh.topology.cell_name()}s)."
        )


def nodal_values(V: fem.FunctionSpace, level_set: LevelSet, who: str) -> npt.NDArray:
    r"""The level set at every local FE node (owned and ghost), as the owner computes it.

    Args:
        V: The FE space (scalar or blocked); node ``i`` is blocked local dof ``i``.
        level_set: A callable ``x (3, n) -> (n,)`` (the convention of ``Function.interpolate``)
            or a scalar dolfinx ``Function`` on the mesh of ``V`` (interpolated into the
            scalar space of ``V``'s element first).
        who: The caller's name for error messages.
    """
    im = V.dofmap.index_map
    nloc = im.size_local + im.num_ghosts
    vec = dolfinx.la.vector(im, 1)
    vec.array[:] = 0.0
    if isinstance(level_set, fem.Function):
        if level_set.function_space.mesh is not V.mesh:
            raise ValueError(f"{who}: the level-set Function lives on another mesh.")
        if level_set.function_space.dofmap.index_map_bs != 1 or level_set.ufl_shape != ():
            raise ValueError(f"{who}: the level-set Function must be scalar.")
        if V.dofmap.index_map_bs == 1:
            Vs, node = V, np.arange(nloc)
        else:
            Vs, dofs = V.sub(0).collapse()
            node = np.asarray(dofs) // V.dofmap.index_map_bs
        f = fem.Function(Vs)
        f.interpolate(level_set)
        vec.array[node] = f.x.array[: len(node)]
    elif callable(level_set):
        x = V.tabulate_dof_coordinates()[: im.size_local].T.copy()
        val = np.asarray(level_set(x), dtype=np.float64).reshape(-1)
        if val.shape != (im.size_local,):
            raise ValueError(
                f"{who}: level_set(x) returned {val.shape} values for {im.size_local} points; "
                "expected one value per point (x of shape (3, n))."
            )
        vec.array[: im.size_local] = val
    else:
        raise TypeError(f"{who}: level_set must be a callable x -> phi(x) or a dolfinx Function.")
    vec.scatter_forward()
    phi = vec.array.copy()
    bad = int(V.mesh.comm.allreduce(int((~np.isfinite(phi[: im.size_local])).sum()), op=MPI.SUM))
    if bad:
        raise ValueError(f"{who}: the level set is NaN/inf at {bad} FE nodes.")
    return phi


def cut_cells(V: fem.FunctionSpace, phi: npt.NDArray, who: str,
              vertices: int | None = None) -> npt.NDArray[np.int32]:
    """Owned cells whose nodal values change sign (collective: none anywhere is an error).

    ``vertices``: use only the first ``vertices`` nodes of each cell (the vertices of a
    Lagrange cell), whose P1 interpolant is the geometry.
    """
    msh = V.mesh
    ncells = msh.topology.index_map(msh.topology.dim).size_local
    p = phi[V.dofmap.list[:ncells, :vertices]]
    cut = np.flatnonzero((p.min(axis=1) < 0.0) & (p.max(axis=1) > 0.0)).astype(np.int32)
    if msh.comm.allreduce(len(cut), op=MPI.SUM) == 0:
        lo = msh.comm.allreduce(float(phi.min(initial=np.inf)), op=MPI.MIN)
        hi = msh.comm.allreduce(float(phi.max(initial=-np.inf)), op=MPI.MAX)
        raise ValueError(
            f"{who}: the level set cuts no cell (nodal values in [{lo:.3g}, {hi:.3g}]: it "
            "does not change sign across any cell). Check its sign convention and that its "
            "zero set lies inside the mesh; an interface along cell edges needs no enrichment."
        )
    return cut


def cut_rule(V: fem.FunctionSpace, phi: npt.NDArray, cells: npt.NDArray[np.int32],
             degree: int):
    """The level-set sub-triangle rule on ``cells`` (:func:`~.quadrature.split_by_level_set`)."""
    from ..quadrature.level_set_cut import split_by_level_set

    dm = V.dofmap.list[cells]
    xn = V.tabulate_dof_coordinates()[dm]
    return split_by_level_set(V.mesh, cells, phi[dm], xn, degree=degree)


def facet_vertex_values(V: fem.FunctionSpace, phi: npt.NDArray, cells: npt.NDArray[np.int32],
                        local_facets: npt.NDArray[np.int32]) -> tuple[npt.NDArray, npt.NDArray]:
    r"""The nodal level set at the two vertices of (cell, local facet) pairs of a 2D mesh.

    Returns:
        ``(phi_a, phi_b)``: the values at the facet's first and second basix vertex, between
        which the P1 level set is linear: :math:`\phi(s) = \phi_a + s(\phi_b - \phi_a)` at
        the reference facet coordinate s (:func:`~dolfinx_meshfree.geometry.facet_geometry`).
    """
    fv = np.asarray(basix.topology(V.mesh.basix_cell())[1], dtype=np.int64)
    nv = len(basix.topology(V.mesh.basix_cell())[0])
    pv = phi[V.dofmap.list[np.asarray(cells, dtype=np.int32), :nv]]  # the vertices
    ab = fv[np.asarray(local_facets, dtype=np.int64)]
    return (np.take_along_axis(pv, ab[:, :1], axis=1)[:, 0],
            np.take_along_axis(pv, ab[:, 1:], axis=1)[:, 0])


def multi_cut_rules(enrichments: list, cells: npt.NDArray[np.int32]) -> list[tuple]:
    """The rule ``[(cells, X, w)]`` of the cells two level sets, or a level set and a crack, cut.

    Each level-set enrichment (a :class:`~dolfinx_meshfree.Void` or a ridge) supplies the
    sub-triangle rule of its own cut cells, and a crack's enrichments the split along their
    crack; where two of them cut one cell, the cell is split by all their zero lines and crack
    segment lines (:func:`~.quadrature.level_set_cut.split_by_level_sets`) and the weights of
    the points on a void's side are zeroed. Cells containing a crack tip keep the tip's rule.
    Otherwise ``[]``.
    """
    from ..quadrature.level_set_cut import split_by_level_sets

    # nodal level sets (a crack's Heaviside splits facets too, but has no nodal level set)
    level = [e for e in enrichments if e.cuts_facets and getattr(e, "_phi", None) is not None]
    if not level or len(cells) == 0:
        return []
    cells = np.asarray(cells, dtype=np.int32)
    count = sum(np.isin(cells, e.cells).astype(np.int64) for e in level)
    crack_of: dict[int, tuple] = {}  # id(crack) -> (crack, its cut cells, its tip cells)
    for e in enrichments:
        cc = getattr(e, "_cc", None)
        if cc is not None and getattr(e, "crack", None) is not None:
            crack_of.setdefault(id(e.crack), (e.crack, cc.cut, cc.all_tip_cells()))
    tip = np.zeros(len(cells), dtype=bool)
    cracked = np.zeros(len(cells), dtype=bool)
    for _c, cut, tips in crack_of.values():
        cracked |= np.isin(cells, cut)
        tip |= np.isin(cells, tips)
    multi = cells[(count >= 1) & ((count >= 2) | cracked) & ~tip]
    if len(multi) == 0:
        return []
    V = level[0].V
    dm = V.dofmap.list[multi]
    xn = V.tabulate_dof_coordinates()[dm]
    degree = max(getattr(e, "degree", 2) for e in (*level, *(
        e for e in enrichments if getattr(e, "_cc", None) is not None)))
    rule, sides = split_by_level_sets(V.mesh, multi, [e._phi[dm] for e in level], xn,
                                      degree=degree,
                                      cracks=[c for c, _, _ in crack_of.values()])
    w = rule.w.copy()
    for e, side in zip(level, sides):
        if e.void_side:
            w[side < 0] = 0.0
    return [(rule.cells, rule.X, w)]


def tip_cut_rules(enrichments: list, cells: npt.NDArray[np.int32]) -> list[tuple]:
    """The rules of crack-tip cells a void's or an interface's zero line crosses.

    The tip's almost-polar rule (:func:`~.quadrature.tip.tip_rule`) on fans clipped by the
    zero line of each P1 level set too (every piece on one side), the points on a void's side
    weighted 0. Triangles; on quadrilaterals (a bilinear level set has no straight zero line)
    the tip keeps its plain rule and a ``RuntimeWarning`` says so. ``[(cells, X, w)]`` or
    ``[]``.
    """
    from ..quadrature.level_set_cut import p1_zero_lines
    from ..quadrature.tip import tip_rule

    level = [e for e in enrichments if e.cuts_facets and getattr(e, "_phi", None) is not None]
    tips = [e for e in enrichments
            if getattr(e, "_tip", None) is not None and getattr(e, "_cc", None) is not None]
    if not level or not tips or len(cells) == 0:
        return []
    V = level[0].V
    msh = V.mesh
    out = []
    for e in tips:
        tc = np.intersect1d(cells, e._cc.tip_cells[e.tip]).astype(np.int32)
        crossed = [lv for lv in level if np.isin(tc, lv.cells).any()]
        if not crossed:
            continue
        tc = tc[np.any([np.isin(tc, lv.cells) for lv in crossed], axis=0)]
        if msh.topology.cell_type != dolfinx.mesh.CellType.triangle:
            warnings.warn(
                f"{len(tc)} quadrilateral cell(s) contain a crack tip and a void or interface "
                "boundary: they keep the tip's almost-polar rule, which does not see that "
                "boundary (a void part is integrated as material). Keep the tip a cell away "
                "from it (a finer mesh there), or use triangles.", RuntimeWarning, stacklevel=3)
            continue
        xv = msh.geometry.x[msh.geometry.dofmaps[0][tc][:, :3], :2]
        dm = V.dofmap.list[tc][:, :3]  # the vertices
        lines, coefs = [], []
        for lv in crossed:
            g, c, a, n = p1_zero_lines(xv, lv._phi[dm])
            n = np.where(np.isin(tc, lv.cells)[:, None], n, 0.0)
            lines.append((a, n))
            coefs.append((g, c, lv.void_side))
        r = tip_rule(msh, tc, e._tip, e.n_radial, e.n_angular, crack=e.crack, lines=lines)
        w = r.w.copy()
        for g, c, void in coefs:
            if void:
                w[np.einsum("cqi,ci->cq", r.x[..., :2], g) + c[:, None] < 0.0] = 0.0
        out.append((r.cells, r.X, w))
    return out
