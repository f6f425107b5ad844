"""What a growth run keeps: per-tip and per-step records, the checkpoint, the CSV files.

The checkpoint (``state.json`` in the output folder) holds the crack polylines after the last
complete step, the tips that stopped and why, the settings and every step record. It is
written atomically (a temporary file, flushed and synced, then renamed over the old one) by
rank 0 after every step, so a run killed at any moment leaves the state of its last complete
step; floats are stored with ``repr`` precision, so a resumed run continues from exactly the
same geometry.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mpi4py import MPI

import numpy as np

from ..fracture.crack import Crack

if TYPE_CHECKING:
    from .driver import CrackGrowth

__all__ = [
    "GrowthStep",
    "TipRecord",
    "load_state",
    "restore_checkpoint",
    "save_checkpoint",
    "write_atomic",
    "write_csvs",
    "write_state",
]

FORMAT = 1


@dataclass
class TipRecord:
    """One tip in one step.

    Attributes:
        crack: Index of the crack.
        end: ``0`` (first polyline point) or ``1`` (last).
        position: Tip position when the step was solved.
        direction: Unit growth direction of the tip before the kink.
        K_I: Mode I stress intensity factor.
        K_II: Mode II stress intensity factor.
        J: Energy release rate :math:`(K_I^2 + K_{II}^2)/E^*`.
        theta: Kink angle (radians, counter-clockwise from ``direction``).
        K_eq: Equivalent SIF at the kink angle.
        increment: Length the tip advanced in this step (0 if it did not).
        new_position: Tip position after the step (where the crack now ends).
        status: ``"growing"``, or why the tip stopped.
    """

    crack: int
    end: int
    position: list[float]
    direction: list[float]
    K_I: float
    K_II: float
    J: float
    theta: float
    K_eq: float
    increment: float
    new_position: list[float]
    status: str = "growing"

    @property
    def kink_angle(self) -> float:
        """The kink angle in degrees."""
        return float(np.degrees(self.theta))


@dataclass
class GrowthStep:
    r"""The record of one growth step (yielded by :meth:`CrackGrowth.run`).

    Attributes:
        index: Step number (0, 1, ...).
        tips: One :class:`TipRecord` per tip that was inside the body.
        load_factor: :math:`\lambda = K_{Ic}/\max K_{eq}` (the load multiple at which the
            most loaded tip propagates), None without ``K_Ic``.
        iterations: Solves the step took (more than 1 for ``"local_symmetry"``).
        timings: Wall time per phase (``update``, ``assembly``, ``solve``, ``sif``), seconds.
        dofs: Global number of unknowns of the enriched system.
    """

    index: int
    tips: list[TipRecord]
    load_factor: float | None = None
    iterations: int = 1
    timings: dict[str, float] = field(default_factory=dict)
    dofs: int = 0

    @property
    def K(self) -> list[dict]:
        """Per tip: ``K_I``, ``K_II``, ``J`` and the kink angle ``theta`` (degrees)."""
        return [{"K_I": t.K_I, "K_II": t.K_II, "J": t.J, "theta": t.kink_angle}
                for t in self.tips]

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> GrowthStep:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["tips"] = [TipRecord(**t) for t in d["tips"]]
        return cls(**d)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file, fsync, rename)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_state(comm: MPI.Comm, folder: Path, state: dict) -> None:
    """Write the checkpoint ``state.json`` (rank 0, atomically; collective)."""
    if comm.rank == 0:
        write_atomic(folder / "state.json", json.dumps({"format": FORMAT, **state}, indent=1))
    comm.barrier()


def load_state(comm: MPI.Comm, folder: Path) -> dict | None:
    """The checkpoint of ``folder`` (read on rank 0, broadcast), None if there is none."""
    state = None
    if comm.rank == 0:
        p = folder / "state.json"
        if p.exists():
            state = json.loads(p.read_text())
    state = comm.bcast(state, root=0)
    if state is not None and state.get("format") != FORMAT:
        raise ValueError(
            f"{folder / 'state.json'} has checkpoint format {state.get('format')}, this version "
            f"writes {FORMAT}: start a new run (resume=False) or use another output folder"
        )
    return state


def write_csvs(comm: MPI.Comm, folder: Path, cracks: list[np.ndarray], steps: list[GrowthStep]):
    """``path_crack<k>.csv`` (every vertex of crack k) and ``history.csv`` (rank 0, atomic)."""
    if comm.rank != 0:
        return
    for k, P in enumerate(cracks):
        rows = ["vertex,x,y"] + [f"{i},{float(x)!r},{float(y)!r}" for i, (x, y) in enumerate(P)]
        write_atomic(folder / f"path_crack{k}.csv", "\n".join(rows) + "\n")
    head = ("step,crack,end,x,y,K_I,K_II,J,kink_deg,K_eq,increment,new_x,new_y,load_factor,"
            "iterations,status")
    rows = [head]
    for s in steps:
        lf = "" if s.load_factor is None else repr(s.load_factor)
        for t in s.tips:
            rows.append(
                f"{s.index},{t.crack},{t.end},{t.position[0]!r},{t.position[1]!r},{t.K_I!r},"
                f"{t.K_II!r},{t.J!r},{t.kink_angle!r},{t.K_eq!r},{t.increment!r},"
                f"{t.new_position[0]!r},{t.new_position[1]!r},{lf},{s.iterations},"
                f"\"{t.status}\""
            )
    write_atomic(folder / "history.csv", "\n".join(rows) + "\n")


def save_checkpoint(sim: CrackGrowth, folder: Path) -> None:
    """Write the study's state (atomically) and its CSV files after a step."""
    comm = sim.msh.comm
    state = {"settings": sim._settings(),
             "cracks": [c.points.tolist() for c in sim.cracks],
             "snap": [c.snap for c in sim.cracks],
             "stopped": sim.stopped, "stop_reason": sim.stop_reason,
             "steps": [s.to_dict() for s in sim.steps]}
    write_state(comm, folder, state)
    write_csvs(comm, folder, [c.points for c in sim.cracks], sim.steps)


def restore_checkpoint(sim: CrackGrowth, state: dict | None) -> None:
    """Continue ``sim`` from a checkpoint written with the same settings (None: nothing)."""
    if state is None:
        return
    mine = sim._settings()
    diff = [k for k in mine if state["settings"].get(k) != mine[k]]
    if diff:
        raise ValueError(
            f"the checkpoint was written with other settings ({', '.join(diff)}): resume "
            "with the same settings, or start a new run (resume=False)"
        )
    if len(state["cracks"]) != len(sim.cracks):
        raise ValueError("the checkpoint has another number of cracks than this study")
    sim.cracks = [Crack(np.array(p), snap=s) for p, s in zip(state["cracks"], state["snap"])]
    sim.stopped = dict(state["stopped"])
    sim.steps = [GrowthStep.from_dict(s) for s in state["steps"]]
    sim.stop_reason = None  # a resumed run may be given more steps
    sim._cache = None
