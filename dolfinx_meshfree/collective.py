"""Errors raised on one MPI rank, raised on every rank: a local failure must not hang the others.

The plugin's local phases (tabulating and contracting element blocks, inserting them) contain
no collective call, but they are followed by one (matrix assembly, a reverse scatter). An
exception on one rank alone (a singular RK moment matrix at its points, a function that is not
finite there) would leave the other ranks waiting in that collective forever. Inside
:func:`raised_together` every rank finishes its local phase, then one ``allreduce`` tells all
ranks whether any failed: the failing rank raises its own error, the others a RuntimeError
that says so.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from mpi4py import MPI

__all__ = ["raised_together"]


@contextlib.contextmanager
def raised_together(comm: MPI.Comm, what: str) -> Iterator[None]:
    """Run a local (non-collective) block; if it raises on any rank, raise on every rank.

    Args:
        comm: The communicator of the collective that follows the block.
        what: What the block does, for the message on the ranks that did not fail.

    Raises:
        The block's own exception on the ranks where it was raised; RuntimeError on the others.
    """
    failure: BaseException | None = None
    try:
        yield
    except Exception as err:
        failure = err
    failed = comm.allreduce(failure is not None, op=MPI.LOR) if comm.size > 1 else False
    if failure is not None:
        raise failure
    if failed:
        raise RuntimeError(
            f"{what} failed on another MPI rank; the error that rank raised (and printed) names "
            "the cause and its fix."
        )
