r"""The user's form restricted to the cells dolfinx integrates.

On cells cut by a material interface or a void boundary (``replaced_cells`` of an enrichment)
the plugin integrates the FE-FE block itself, on the level-set sub-triangles; on cells in the
void (``void_cells``) nothing is integrated. dolfinx must then skip those cells: every ``dx``
integral of the form is given the ``[(id, cells)]`` subdomain data of its own cells minus the
dropped ones (the ``ds`` integrals are kept as they are).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

import dolfinx
import ufl

from .extraction import EVERYWHERE, UnsupportedFormError
from .pointwise import group_cells

__all__ = ["restricted_form"]


class _Group:
    """The (integral_type, subdomain_id, subdomain_data) of one integral, for group_cells."""

    def __init__(self, sid, data):
        self.integral_type = "cell"
        self.subdomain_id = sid
        self.subdomain_data = data


def restricted_form(form: ufl.Form, msh: dolfinx.mesh.Mesh,
                    drop: npt.NDArray[np.int32]) -> ufl.Form:
    """``form`` with its cell integrals restricted to the owned cells not in ``drop``.

    Args:
        form: The user's UFL form.
        msh: Its mesh.
        drop: Owned cells dolfinx must not integrate.

    Returns:
        A form with the same integrands and metadata; each ``dx`` integral has subdomain data
        ``[(k, cells_k)]`` with ``cells_k`` its original cells (all owned cells for ``dx``)
        minus ``drop``.
    """
    tdim = msh.topology.dim
    ncells = msh.topology.index_map(tdim).size_local
    keep = np.ones(ncells, dtype=bool)
    keep[drop] = False
    data: list[tuple[int, npt.NDArray[np.int32]]] = []
    ids: dict = {}
    out = []
    for itg in form.integrals():
        if itg.integral_type() != "cell":
            out.append(itg)
            continue
        sid = itg.subdomain_id()
        if sid == "everywhere":
            sid = EVERYWHERE
        elif not isinstance(sid, int | np.integer):
            raise UnsupportedFormError(
                f"dx subdomain id {sid!r} on an enriched space with cut or void cells; use one "
                "integer id per integral."
            )
        key = (int(sid), id(itg.subdomain_data()))
        if key not in ids:
            cells = group_cells(msh, _Group(int(sid), itg.subdomain_data()))
            ids[key] = len(data)
            data.append((len(data), np.ascontiguousarray(cells[keep[cells]], dtype=np.int32)))
        out.append(itg.reconstruct(subdomain_id=ids[key], subdomain_data=data))
    return ufl.Form(out)
