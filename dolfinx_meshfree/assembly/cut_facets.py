r"""The user's ``ds`` integrals on exterior facets a level set splits: piece by piece.

dolfinx integrates a ``ds`` term over whole facets with a Gauss rule. Where the level set of a
:class:`~dolfinx_meshfree.Void` or of a material interface (``PUEnrichment.ridge``) reaches the
boundary of the mesh, that is wrong inside the facets it crosses: part of a void-cut facet lies
in the hole (a traction or flux there would load the body where it has no material), and on an
interface-cut facet the integrand jumps (a coefficient given on each side) or kinks (the ridge
function). So:

- dolfinx is given only the exterior facets that no level set crosses and that lie in the
  material (:func:`~.restrict.restricted_form` with :func:`whole_facets`);
- the others are split at the roots of the level sets, linear along each facet
  (:meth:`~dolfinx_meshfree.enrichments.base.Enrichment.facet_level_set`), into pieces
  :math:`[s_0, s_1]` of the reference interval; the pieces in the material (on the positive
  side of every void's level set) are integrated by the plugin, FE-FE block and FE load
  included, with the boundary facet rule mapped onto each: :math:`s = s_0 + (s_1 - s_0)\,t`,
  :math:`w = (s_1 - s_0)\,w_t`;
- facets entirely in a void are integrated by neither.

The operator D at these per-piece points is evaluated exactly when it depends on x, Constants
and the facet normal only (:class:`~dolfinx_meshfree.enrichments.pu_functions.PhysicalExpression`:
e.g. ``ufl.conditional`` coefficients of x, exact fluxes), so each piece sees its own side;
otherwise (Functions in D) it is interpolated from its values at the Lagrange points of
degree ``operator_degree`` on the reference facet: exact when D is a polynomial of that degree
along the facet, and a jump of a Function-valued coefficient inside a facet is smeared, as on
the cut cells (:func:`~.cells.operator_at`).
"""

from __future__ import annotations

import typing

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
from dolfinx import fem

from ..geometry import facet_geometry
from .cells import _physical, drop_test_rows
from .petsc import chunks

if typing.TYPE_CHECKING:
    from ..space.enriched_space import EnrichedSpace
    from .assembler import EnrichedAssembler

__all__ = ["cut_facet_group", "exterior_mask", "facet_lattice", "split_facets", "whole_facets"]


def facet_lattice(msh, degree: int) -> basix.finite_element.FiniteElement:
    """Lagrange element of ``degree`` on the reference facet: the points D is evaluated at."""
    ct = basix.cell.sub_entity_type(msh.basix_cell(), msh.topology.dim - 1, 0)
    return basix.create_element(basix.ElementFamily.P, ct, degree,
                                basix.LagrangeVariant.equispaced)


def split_facets(W: EnrichedSpace, cells: npt.NDArray[np.int32], lf: npt.NDArray[np.int32]):
    """Split (cell, local facet) pairs at the roots of the space's level sets.

    Returns:
        ``(whole, pieces)``: the mask of the pairs dolfinx integrates (no root inside, in the
        material), and ``(pair, s0, s1)``: the material pieces of the others (pair: index
        into ``cells``), or None when no enrichment splits facets.
    """
    whole = np.ones(len(cells), dtype=bool)
    level_sets = [(e.facet_level_set(cells, lf), e.void_side)
                  for e in (W.enrichments if W.cuts_facets else ())]
    level_sets = [(ls, void) for ls, void in level_sets if ls is not None]
    if not level_sets:
        return whole, None
    ends = [np.zeros(len(cells)), np.ones(len(cells))]
    for (pa, pb), _ in level_sets:
        cut = ((pa < 0.0) & (pb > 0.0)) | ((pa > 0.0) & (pb < 0.0))
        ends.append(np.where(cut, pa / np.where(cut, pa - pb, 1.0), 1.0))
    s = np.sort(np.stack(ends, axis=1), axis=1)
    s0, s1 = s[:, :-1], s[:, 1:]
    mid = 0.5 * (s0 + s1)
    keep = s1 > s0
    for (pa, pb), void in level_sets:
        if void:
            keep &= pa[:, None] + mid * (pb - pa)[:, None] > 0.0
    whole = keep[:, 0] & (s0[:, 0] == 0.0) & (s1[:, 0] == 1.0)
    keep[whole] = False
    pair, piece = np.nonzero(keep)
    return whole, (pair.astype(np.int32), s0[pair, piece], s1[pair, piece])


def exterior_mask(W: EnrichedSpace, keep) -> npt.NDArray[np.bool_] | None:
    """The mask ``keep`` gives on all owned exterior facets (None without it).

    Part of the key of the restricted dolfinx forms: two spaces may drop the same cells and
    split other facets (e.g. a void and an interface with the same cut cells).
    """
    if keep is None:
        return None
    msh = W.mesh
    top = msh.topology
    top.create_connectivity(top.dim - 1, top.dim)
    ent = fem.compute_integration_domains(fem.IntegralType.exterior_facet, top,
                                          dolfinx.mesh.exterior_facet_indices(top))
    ent = np.asarray(ent, dtype=np.int32).reshape(-1, 2)
    ent = ent[ent[:, 0] < top.index_map(top.dim).size_local]
    return np.asarray(keep(ent[:, 0], ent[:, 1]), dtype=bool)


def whole_facets(W: EnrichedSpace):
    """``keep(cells, lf)``: the mask of the pairs dolfinx integrates."""
    return lambda c, lf: split_facets(W, c, lf)[0]


def _operator(P, grp, cells, lf, S, x, n, lattice):
    """D (or l) at per-piece reference points ``S`` (nc, nq); ``x``, ``n`` physical."""
    nc, nq = S.shape
    ev = _physical(P, grp, normal=True)
    if ev is not None:
        gdim = x.shape[-1]
        return ev(x.reshape(nc * nq, gdim), n.reshape(nc * nq, gdim)).reshape(nc, nq, *ev.shape)
    Dn = P.evaluate_facets(grp, cells, lf, lattice.points)  # (nc, nl, ...)
    tab = lattice.tabulate(0, S.reshape(-1, 1))[0, :, :, 0].reshape(nc, nq, -1)
    return np.einsum("cqn,cn...->cq...", tab, Dn)


def cut_facet_group(asm: EnrichedAssembler, kind: str, P, grp, cells, lf, pieces,
                    free=None):
    """Element blocks of one ``ds`` group on the material pieces of split facets.

    FE-FE blocks and FE loads included (dolfinx skips these facets); ``pieces`` as returned
    by :func:`split_facets` (pair indices into ``cells`` / ``lf``). 2D: facets are intervals.
    ``free`` (npieces, bs): 0.0 for the components whose enrichment test rows drop the term
    on a piece of a Γ_D facet (:func:`~.nitsche.neumann_components`); None: all kept.
    """
    if pieces is None or len(pieces[0]) == 0:
        return
    msh = asm.V.mesh
    gdim = msh.geometry.dim
    rule = asm._facet_rule
    t = rule.points[:, 0]
    pair, s0, s1 = pieces
    for s in chunks(len(pair), 4000):
        c, f = cells[pair[s]], lf[pair[s]]
        length = s1[s] - s0[s]
        S = s0[s][:, None] + length[:, None] * t[None, :]
        X, x, dsm, n = facet_geometry(msh, c, f, S[..., None])
        wq = dsm * rule.weights[None, :] * length[:, None]
        XiF, XiE, edofs = asm._tables(c, X)
        blk = {"fe": asm._fe_dofs(c), "en": asm._enr_dofs(edofs)}
        op = _operator(P, grp, c, f, S, x[..., :gdim], n[..., :gdim], asm._facet_lattice)
        if kind == "a":
            asm._bilinear_blocks(blk, XiF, XiE, op * wq[:, :, None, None], ff=True)
            blk["replace"] = True
        else:
            lv = op * wq[:, :, None]
            blk["bE"] = np.einsum("cqa,cqaj->cj", lv, XiE)
            blk["bF"] = np.einsum("cqa,cqaj->cj", lv, XiF)
        drop_test_rows(blk, None if free is None else free[s], edofs.shape[1])
        yield blk
