"""The exceptions of hopperflow.

Every error raised on purpose by hopperflow is a :class:`HopperflowError`; each is also the
usual Python class for its kind (``ValueError`` for bad input, ``RuntimeError`` for a run
that became unstable), so either can be caught.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ._core import ConfigError, HopperflowError, SnapshotError, UnstableError

__all__ = [
    "ConfigError",
    "DataFileError",
    "HopperflowError",
    "MpiError",
    "SnapshotError",
    "UnstableError",
]


class MpiError(HopperflowError, RuntimeError):
    """A run under ``mpirun`` cannot split its simulation (no MPI in this build, or MPI
    cannot be initialised)."""


class DataFileError(HopperflowError, ValueError):
    """A data file is missing, unreadable or malformed.

    Attributes:
        path: the file.
        line: the 1-based line number of the offending line, or None for the whole file.
    """

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {message}")


DataFileError.__module__ = "hopperflow"


@contextmanager
def naming(path: str | Path) -> Iterator[None]:
    """Give an ``OSError`` raised inside the block ``path`` as its file name if it has none.

    A write that fails when the buffer is flushed or the file closed (a full disk, say)
    raises an ``OSError`` that names no file; the command line's message then could not say
    which file it was.
    """
    try:
        yield
    except OSError as e:
        if e.filename is not None or e.errno is None:
            raise
        # (OSError picks the subclass for the errno, as the original's was picked.)
        raise OSError(e.errno, e.strerror or str(e), str(path)) from e
