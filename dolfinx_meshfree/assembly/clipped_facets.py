r"""The user's ``ds`` integrals on exterior facets a void clips: only their material part.

dolfinx integrates a ``ds`` term over whole facets. Where a :class:`~dolfinx_meshfree.Void`
reaches the boundary of the mesh, part of a facet lies in the hole, and a traction or flux
there would load the body where it has no material. So:

- dolfinx is given only the exterior facets entirely in the material
  (:func:`~.restrict.restricted_form` with :func:`whole_facets`);
- on a clipped facet, the material sub-segment :math:`[s_0, s_1]` of the reference interval
  (:meth:`~dolfinx_meshfree.enrichments.base.Enrichment.facet_material`, intersected over
  the enrichments; the level set is linear along the facet) is integrated by the plugin,
  FE-FE block and FE load included, with the boundary facet rule mapped onto it:
  :math:`s = s_0 + (s_1 - s_0)\,t`, :math:`w = (s_1 - s_0)\,w_t`;
- facets entirely in the void are integrated by neither.

The operator D at these per-facet points is evaluated exactly when it depends on x and
Constants only, and otherwise interpolated from its values at the Lagrange points of degree
``operator_degree`` on the reference facet: exact when D is a polynomial of that degree along
the facet (constants, the normal of a straight facet, P1/P2 coefficients, x), as for the cut
cells (:func:`~.cells.operator_at`).
"""

from __future__ import annotations

import typing

import numpy as np
import numpy.typing as npt

import basix

from ..geometry import facet_geometry
from .cells import _physical
from .petsc import chunks

if typing.TYPE_CHECKING:
    from ..space.enriched_space import EnrichedSpace
    from .assembler import EnrichedAssembler

__all__ = ["clipped_facet_group", "facet_lattice", "split_facets", "whole_facets"]


def facet_lattice(msh, degree: int) -> basix.finite_element.FiniteElement:
    """Lagrange element of ``degree`` on the reference facet: the points D is evaluated at."""
    ct = basix.cell.sub_entity_type(msh.basix_cell(), msh.topology.dim - 1, 0)
    return basix.create_element(basix.ElementFamily.P, ct, degree,
                                basix.LagrangeVariant.equispaced)


def split_facets(W: EnrichedSpace, cells: npt.NDArray[np.int32], lf: npt.NDArray[np.int32]):
    """Classify (cell, local facet) pairs by their material part.

    Returns:
        ``(whole, clipped, intervals)``: masks of the pairs entirely and partly in the
        material, and the material intervals (None when no enrichment clips facets).
    """
    iv = None
    for e in W.enrichments if W.cuts_facets else ():  # the intersection of their intervals
        m = e.facet_material(cells, lf)
        if m is not None:
            iv = m if iv is None else np.stack(
                [np.maximum(iv[:, 0], m[:, 0]), np.minimum(iv[:, 1], m[:, 1])], axis=1)
    if iv is None:
        return np.ones(len(cells), dtype=bool), np.zeros(len(cells), dtype=bool), None
    whole = (iv[:, 0] <= 0.0) & (iv[:, 1] >= 1.0)
    return whole, ~whole & (iv[:, 1] > iv[:, 0]), iv


def whole_facets(W: EnrichedSpace):
    """``keep(cells, lf)``: the mask of the pairs dolfinx integrates (all material)."""
    return lambda c, lf: split_facets(W, c, lf)[0]


def _operator(P, grp, cells, lf, S, x, lattice):
    """D (or l) at per-facet reference points ``S`` (nc, nq) of the facets, ``x`` physical."""
    nc, nq = S.shape
    ev = _physical(P, grp)
    if ev is not None:
        return ev(x.reshape(nc * nq, -1)).reshape(nc, nq, *ev.shape)
    Dn = P.evaluate_facets(grp, cells, lf, lattice.points)  # (nc, nl, ...)
    tab = lattice.tabulate(0, S.reshape(-1, 1))[0, :, :, 0].reshape(nc, nq, -1)
    return np.einsum("cqn,cn...->cq...", tab, Dn)


def clipped_facet_group(asm: EnrichedAssembler, kind: str, P, grp, cells, lf, iv):
    """Element blocks of one ``ds`` group on the material sub-segments of clipped facets.

    FE-FE blocks and FE loads included (dolfinx skips these facets); ``iv`` (nc, 2) are the
    material intervals; 2D (the facets are intervals).
    """
    if len(cells) == 0:
        return
    msh = asm.V.mesh
    rule = asm._facet_rule
    t = rule.points[:, 0]
    for s in chunks(len(cells), 4000):
        c, f, seg = cells[s], lf[s], iv[s]
        length = seg[:, 1] - seg[:, 0]
        S = seg[:, :1] + length[:, None] * t[None, :]
        X, x, dsm, _n = facet_geometry(msh, c, f, S[..., None])
        wq = dsm * rule.weights[None, :] * length[:, None]
        XiF, XiE, edofs = asm._tables(c, X)
        blk = {"fe": asm._fe_dofs(c), "en": asm._enr_dofs(edofs)}
        op = _operator(P, grp, c, f, S, x[..., : msh.geometry.dim], asm._facet_lattice)
        if kind == "a":
            asm._bilinear_blocks(blk, XiF, XiE, op * wq[:, :, None, None], ff=True)
            blk["replace"] = True
        else:
            lv = op * wq[:, :, None]
            blk["bE"] = np.einsum("cqa,cqaj->cj", lv, XiE)
            blk["bF"] = np.einsum("cqa,cqaj->cj", lv, XiF)
        yield blk
