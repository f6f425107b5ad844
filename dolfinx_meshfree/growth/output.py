"""Pictures and fields of a growth run: per-step displacement (VTX), crack paths and K history.

Only the boundary facets of the mesh (for the picture of the paths) are sent to rank 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import dolfinx

if TYPE_CHECKING:
    from .driver import CrackGrowth

__all__ = ["boundary_segments", "plot_run", "write_fields"]


def write_fields(uh, cracks: list, folder: Path, index: int) -> Path:
    """Write the displacement of step ``index`` to ``fields/step_<index>.bp`` (VTX, collective).

    The enriched field is written on the open-crack sub-cell mesh of the step's cracks
    (:func:`~dolfinx_meshfree.fracture.output.cracked_mesh`: the cells the cracks touch are
    split along them, every sub-cell has its own vertices), so the crack opening shows (warp by
    ``displacement`` in ParaView) without any change of the user's mesh. The sub-cell mesh
    changes with the cracks, so each step is its own file, and a resumed run never rewrites
    the steps before it.
    """
    from ..fracture.output import cracked_mesh

    msh = uh.W.mesh
    msub, f = cracked_mesh(uh, list(cracks), name="displacement")
    path = folder / "fields" / f"step_{index:04d}.bp"
    if msh.comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
    msh.comm.barrier()
    with dolfinx.io.VTXWriter(msub.comm, path, [f], engine="BP4") as vtx:
        vtx.write(float(index))
    return path


def boundary_segments(msh: dolfinx.mesh.Mesh) -> np.ndarray | None:
    """The exterior facets as segments ``(n, 2, 2)`` on rank 0 (None elsewhere; collective)."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    nown = msh.topology.index_map(tdim - 1).size_local
    facets = facets[facets < nown]
    g = dolfinx.mesh.entities_to_geometry(msh, tdim - 1, facets)
    seg = msh.geometry.x[g[:, :2], :2]
    parts = msh.comm.gather(seg, root=0)
    return np.concatenate(parts) if msh.comm.rank == 0 else None


def plot_run(sim: CrackGrowth, folder: Path) -> None:
    """``paths.png`` (the crack paths over the body) and ``sifs.png`` (K against growth)."""
    seg = boundary_segments(sim.msh)
    if sim.msh.comm.rank != 0:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(8, 5))
    ax.add_collection(LineCollection(seg, colors="0.3", linewidths=0.8))
    for k, c in enumerate(sim.cracks):
        ax.plot(c.points[:, 0], c.points[:, 1], "-", lw=1.6, label=f"crack {k}")
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_title(f"crack paths ({sim.criterion}, {len(sim.steps)} steps): {sim.stop_reason}",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "paths.png", dpi=150)
    plt.close(fig)

    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    grown: dict[tuple[int, int], list] = {}
    for s in sim.steps:
        for t in s.tips:
            rows = grown.setdefault((t.crack, t.end), [])
            a = rows[-1][0] + rows[-1][3] if rows else 0.0
            rows.append((a, t.K_I, t.K_II, t.increment))
    for (k, end), rows in grown.items():
        r = np.array(rows)
        axs[0].plot(r[:, 0], r[:, 1], "o-", ms=3, label=f"crack {k}, end {end}")
        axs[1].plot(r[:, 0], r[:, 2], "o-", ms=3, label=f"crack {k}, end {end}")
    for ax_, name in zip(axs, ("K_I", "K_II")):
        ax_.set_xlabel("crack growth Δa (sum of increments)")
        ax_.set_ylabel(name)
        ax_.grid(alpha=0.3)
        ax_.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "sifs.png", dpi=150)
    plt.close(fig)

