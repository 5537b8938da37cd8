"""Runs split across MPI processes (``mpirun.mpich -np N hopperflow run ...``).

Every process runs the same protocol; each simulation it builds
(:func:`hopperflow.protocol.build_simulation`) is split into slabs along z across the
processes (``Simulation.split_across_processes``). Every ``run`` of a split simulation ends
with every process holding the whole state again, so the protocol, its diagnostics and its
checkpoints are those of one process, bitwise, on every process; only process 0 writes
outputs (see ``hopperflow run``). Needs an extension built with the cargo feature ``mpi``
(``make setup`` does where MPI is installed) and Debian's MPICH launcher (``mpirun.mpich``).
"""

from __future__ import annotations

import atexit
import os
from collections.abc import Mapping

from .errors import MpiError

__all__ = ["enable", "enabled", "launched", "rank", "split"]

_ON = False

# The launchers' variables: MPICH's hydra (PMI), Open MPI's, and PMIx's.
_RANK_SIZE = (
    ("PMI_RANK", "PMI_SIZE"),
    ("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE"),
    ("PMIX_RANK", "PMIX_SIZE"),
)


def launched(env: Mapping[str, str] | None = None) -> tuple[int, int] | None:
    """(rank, size) of this process if an MPI launcher started it as one of several, else
    None (from the launcher's environment variables; MPI is not initialised)."""
    e = os.environ if env is None else env
    for r, s in _RANK_SIZE:
        if r in e and s in e:
            try:
                rank, size = int(e[r]), int(e[s])
            except ValueError:
                continue
            if size > 1 and 0 <= rank < size:
                return rank, size
    return None


def enable() -> None:
    """Split every simulation built from now on; a clear error if this build has no MPI."""
    global _ON
    from . import _core

    if not getattr(_core, "MPI_BUILT", False):
        raise MpiError(
            "this build has no MPI: hopperflow's extension was built without the cargo feature"
            " `mpi`; install MPI (Debian: libmpich-dev mpich libclang-dev) and run `make setup`"
            " again, or `maturin develop --release --features mpi`"
        )
    if not _ON:
        atexit.register(_core.mpi_finalize)
    _ON = True


def enabled() -> bool:
    """Whether simulations are split (:func:`enable`)."""
    return _ON


def rank() -> int:
    """This process's rank (0 when not launched by MPI)."""
    got = launched()
    return 0 if got is None else got[0]


def split(sim: object) -> None:
    """Split ``sim`` across the processes if :func:`enable` was called."""
    if _ON:
        try:
            sim.split_across_processes()  # type: ignore[attr-defined]
        except RuntimeError as e:
            raise MpiError(f"cannot split the simulation across MPI processes: {e}") from e
