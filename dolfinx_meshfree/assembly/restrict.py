r"""The user's form restricted to the cells dolfinx integrates.

On cells cut by a material interface or a void boundary (``replaced_cells`` of an enrichment)
the plugin integrates the FE-FE block itself, on the level-set sub-triangles; on cells in the
void (``void_cells``) nothing is integrated. dolfinx must then skip those cells: every ``dx``
integral of the form is given the ``[(id, cells)]`` subdomain data of its own cells minus the
dropped ones. Where a void clips exterior facets, every ``ds`` integral is likewise given its
own facets minus those a level set splits or voids (:mod:`.cut_facets`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx
import ufl

from .extraction import EVERYWHERE, UnsupportedFormError
from .pointwise import group_cells, group_facets

__all__ = ["restricted_form"]


class _Group:
    """The (integral_type, subdomain_id, subdomain_data) of one integral, for group_cells."""

    def __init__(self, sid, data, integral_type="cell"):
        self.integral_type = integral_type
        self.subdomain_id = sid
        self.subdomain_data = data


def restricted_form(form: ufl.Form, msh: dolfinx.mesh.Mesh, drop: npt.NDArray[np.int32],
                    facet_keep=None) -> ufl.Form:
    """``form`` with its cell integrals restricted to the owned cells not in ``drop``.

    Args:
        form: The user's UFL form.
        msh: Its mesh.
        drop: Owned cells dolfinx must not integrate.
        facet_keep: ``keep(cells, local_facets) -> mask`` of the exterior-facet pairs dolfinx
            integrates; None: the ``ds`` integrals are kept as they are.

    Returns:
        A form with the same integrands and metadata; each ``dx`` integral has subdomain data
        ``[(k, cells_k)]`` with ``cells_k`` its original cells (all owned cells for ``dx``)
        minus ``drop``; with ``facet_keep``, each ``ds`` integral ``[(k, pairs_k)]`` likewise.
    """
    tdim = msh.topology.dim
    ncells = msh.topology.index_map(tdim).size_local
    keep = np.ones(ncells, dtype=bool)
    keep[drop] = False
    data: list[tuple[int, npt.NDArray[np.int32]]] = []
    ids: dict = {}
    fdata: list[tuple[int, npt.NDArray[np.int32]]] = []
    fids: dict = {}
    out = []
    for itg in form.integrals():
        kind = itg.integral_type()
        if kind != "cell" and (kind != "exterior_facet" or facet_keep is None):
            out.append(itg)
            continue
        sid = itg.subdomain_id()
        if sid == "everywhere":
            sid = EVERYWHERE
        elif not isinstance(sid, int | np.integer):
            raise UnsupportedFormError(
                f"{'dx' if kind == 'cell' else 'ds'} subdomain id {sid!r} on an enriched space "
                "with cut or void cells; use one integer id per integral."
            )
        key = (int(sid), id(itg.subdomain_data()))
        if kind == "exterior_facet":
            if key not in fids:
                c, lf = group_facets(msh, _Group(int(sid), itg.subdomain_data(), kind))
                k = facet_keep(c, lf)
                fids[key] = len(fdata)
                fdata.append((len(fdata), np.ascontiguousarray(
                    np.stack([c[k], lf[k]], axis=1).ravel(), dtype=np.int32)))
            out.append(itg.reconstruct(subdomain_id=fids[key], subdomain_data=fdata))
            continue
        if key not in ids:
            cells = group_cells(msh, _Group(int(sid), itg.subdomain_data()))
            ids[key] = len(data)
            data.append((len(data), np.ascontiguousarray(cells[keep[cells]], dtype=np.int32)))
        out.append(itg.reconstruct(subdomain_id=ids[key], subdomain_data=data))
    return ufl.Form(out)
