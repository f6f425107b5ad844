r"""Face ghost penalty on the cells a :class:`~dolfinx_meshfree.Void` cuts (Burman 2010).

A cut cell with little material carries FE functions whose support in the body is tiny: their
rows of the stiffness scale with the material area, and the condition number grows without
bound as the boundary moves across the mesh (measured on a column of cells cut at material
fraction δ: like δ⁻² for P1, δ⁻⁴ for P2; 7e12 and 7e24 at δ = 1e-6). The ghost penalty of
CutFEM (Burman, C. R. Acad. Sci. Paris 348, 2010; Burman & Hansbo, Appl. Numer. Math. 62, 2012)
adds, on every interior facet F of two active (not void) cells of which one is cut,

.. math::
    j(u, v) = \gamma\, s \sum_F \sum_{k=1}^{p} h_F^{2k-1}
        \int_F [\![\partial_n^k u]\!] \cdot [\![\partial_n^k v]\!] \, ds,

p the FE degree, :math:`h_F` the mean diameter of the two cells and s the mean diagonal of the
gradient block of the user's pointwise operator D on the cut cells (the stiffness scale: 1 for
-Δ, ~μ to λ + 2μ for elasticity), so γ is dimensionless. It controls the functions of a cut cell
through its neighbours with more material: the condition number stays bounded as δ → 0. It
vanishes for functions whose derivatives up to order p are continuous across F, hence on any
smooth exact solution: consistent, the rates are kept. Normal derivatives only (the full
derivative tensors perturbed the Kirsch stress at the hole 8x more: σ_xx(0, a) = 2.9950
against 2.9983 at n = 97, γ = 0.01).

The facets need both cells on the rank: on more than one rank the mesh must have ghost cells
(``GhostMode.shared_facet``, dolfinx's default for its built-in meshes).
"""

from __future__ import annotations

from dataclasses import dataclass

from mpi4py import MPI

import numpy as np
import numpy.typing as npt

import basix
import dolfinx
import ufl
from dolfinx import fem

__all__ = ["GhostPenalty", "ghost_penalty"]

_TAG = 1


@dataclass
class GhostPenalty:
    """The penalty term of a space: its UFL form, FE node couplings and a cache key.

    Attributes:
        form: :math:`j(u, v)` as a UFL form on ``dS`` of the tagged facets.
        rows, cols: Local FE nodes (owned and ghost) the facets couple across cells.
        key: Identifies facets and coefficient, for the form cache.
        num_facets: Global number of penalised facets.
    """

    form: ufl.Form
    rows: npt.NDArray[np.int64]
    cols: npt.NDArray[np.int64]
    key: tuple
    num_facets: int


def _cell_states(V: fem.FunctionSpace, phi: npt.NDArray[np.float64]) -> npt.NDArray[np.int8]:
    """0 material, 1 cut, -1 void for every local cell (owned and ghost), from the vertices."""
    p = phi[V.dofmap.list[:, :len(basix.topology(V.mesh.basix_cell())[0])]]
    state = np.zeros(len(p), dtype=np.int8)
    state[(p.min(axis=1) < 0.0) & (p.max(axis=1) > 0.0)] = 1
    state[p.max(axis=1) <= 0.0] = -1
    return state


def _facets(V: fem.FunctionSpace, voids: list) -> npt.NDArray[np.int32]:
    """Owned interior facets of two active cells of which one is cut by some void."""
    msh = V.mesh
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    f2c = msh.topology.connectivity(tdim - 1, tdim)
    nf = msh.topology.index_map(tdim - 1).size_local
    ncell = f2c.offsets[1 : nf + 1] - f2c.offsets[:nf]
    two = np.flatnonzero(ncell == 2)
    c = f2c.array[f2c.offsets[two][:, None] + np.arange(2)]
    states = np.stack([_cell_states(V, e._phi) for e in voids])  # (nvoid, ncells)
    void = (states == -1).any(axis=0)
    cut = (states == 1).any(axis=0) & ~void
    keep = ~void[c].any(axis=1) & cut[c].any(axis=1)
    return two[keep].astype(np.int32)


def _check_ghosts(msh: dolfinx.mesh.Mesh, voids: list) -> None:
    """On several ranks the cells across a rank boundary must be ghosts (collective)."""
    comm = msh.comm
    if comm.size == 1:
        return
    tdim = msh.topology.dim
    ghosts = msh.topology.index_map(tdim).num_ghosts
    cut = sum(len(e.cells) for e in voids)
    if comm.allreduce(int(ghosts == 0 and cut > 0), op=MPI.MAX):
        raise ValueError(
            "Void ghost penalty on more than one rank needs the cells across the rank "
            "boundaries as ghosts: create the mesh with "
            "ghost_mode=dolfinx.mesh.GhostMode.shared_facet (dolfinx's default for "
            "create_unit_square and friends), or pass Void(..., ghost_penalty=None)."
        )


def _operator_scale(pa, W, X: npt.NDArray[np.float64]) -> float:
    """Mean diagonal of the gradient block of D on the cut cells (collective; 1 if none)."""
    bs, gdim = W.bs, W.mesh.geometry.dim
    total, count = 0.0, 0
    cut = np.asarray(W.replaced_cells, dtype=np.int32)
    for grp in pa.groups:
        if grp.integral_type != "cell":
            continue
        cells = np.intersect1d(pa.cells(grp), cut).astype(np.int32)
        D = pa.evaluate(grp, cells, X)  # every rank: the Expression is collective
        g = D[..., bs:, bs:]
        total += float(np.trace(g, axis1=-2, axis2=-1).sum())
        count += g.shape[0] * g.shape[1] * bs * gdim
    total = W.mesh.comm.allreduce(total, op=MPI.SUM)
    count = W.mesh.comm.allreduce(count, op=MPI.SUM)
    scale = total / count if count else 1.0
    return scale if scale > 0.0 else 1.0


def ghost_penalty(W, pa, X: npt.NDArray[np.float64]) -> GhostPenalty | None:
    """The ghost penalty of the voids of ``W`` with ``ghost_penalty`` set (collective).

    Args:
        W: The enriched space.
        pa: The pointwise operator of the user's bilinear form (for the scale s).
        X: Reference points at which ``pa`` is already compiled (the enriched rule).

    Returns:
        None if no void asks for it or no facet qualifies on any rank.
    """
    voids = [e for e in W.enrichments if getattr(e, "ghost_penalty", None) is not None]
    if not voids:
        return None
    V, msh = W.V, W.mesh
    _check_ghosts(msh, voids)
    facets = _facets(V, voids)
    nglobal = int(msh.comm.allreduce(len(facets), op=MPI.SUM))
    if nglobal == 0:
        return None
    gamma = max(float(e.ghost_penalty) for e in voids) * _operator_scale(pa, W, X)
    tdim = msh.topology.dim
    tags = dolfinx.mesh.meshtags(msh, tdim - 1, facets, np.full(len(facets), _TAG, np.int32))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    h = ufl.avg(ufl.CellDiameter(msh))
    dS = ufl.Measure("dS", domain=msh, subdomain_data=tags)
    c = fem.Constant(msh, gamma)
    n = ufl.FacetNormal(msh)("+")

    def normal_jump(w, k):
        """[[∂^k w / ∂n^k]]: the jump of the k-th derivative tensor contracted k times with n."""
        g = w
        for _ in range(k):
            g = ufl.grad(g)
        g = ufl.jump(g)
        for _ in range(k):
            g = ufl.dot(g, n)
        return g

    j = 0
    for k in range(1, V.element.basix_element.degree + 1):
        j = j + c * h ** (2 * k - 1) * ufl.inner(normal_jump(u, k), normal_jump(v, k)) * dS(_TAG)
    # the nodes of the two cells of a facet couple: beyond the cell-local FE pattern
    f2c = msh.topology.connectivity(tdim - 1, tdim)
    cells = f2c.array[f2c.offsets[facets][:, None] + np.arange(2)]
    d = V.dofmap.list[cells].astype(np.int64)  # (nf, 2, ndofs)
    n = d.shape[2]
    a, b = d[:, 0, :, None], d[:, 1, None, :]
    r = np.concatenate([np.broadcast_to(a, (len(d), n, n)).ravel(),
                        np.broadcast_to(b, (len(d), n, n)).ravel()])
    cc = np.concatenate([np.broadcast_to(b, (len(d), n, n)).ravel(),
                         np.broadcast_to(a, (len(d), n, n)).ravel()])
    key = ("ghost_penalty", gamma, hash(tuple(msh.comm.allgather(hash(facets.tobytes())))))
    return GhostPenalty(j, r, cc, key, nglobal)
