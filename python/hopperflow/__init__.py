"""hopperflow: granular DEM of frictional spheres in hoppers (Rust engine, Python front).

The engine is the compiled module ``hopperflow._core``; this package re-exports its
``Simulation`` and exceptions and adds I/O (``hopperflow.lammps_data``), a demo and a CLI.
Units are the paper's: d = 1, m = 1, g = 1, tau = sqrt(d/g).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._malloc import fix_mmap_threshold, limit_arenas

# Before the engine starts its threads (see _malloc).
limit_arenas()
fix_mmap_threshold()

from ._core import (  # noqa: E402
    SNAPSHOT_VERSION,
    ConfigError,
    HopperflowError,
    Simulation,
    SnapshotError,
    UnstableError,
    __version__,
    law_from_silbert,
)
from .errors import DataFileError  # noqa: E402

if TYPE_CHECKING:
    from ._core import LawParams

#: The paper's contact law in LAMMPS' parameterisation (K_n = 4e5, K_t = 2/7 K_n, G_n = 100,
#: G_t = 0, mu = 0.5), i.e. Silbert's k_n = 2e5 mg/d, gamma_n = 50/tau for d = 1.
PAPER_LAW: LawParams = law_from_silbert()

#: The paper's timestep [tau].
PAPER_DT: float = 1e-4

__all__ = [
    "PAPER_DT",
    "PAPER_LAW",
    "SNAPSHOT_VERSION",
    "ConfigError",
    "DataFileError",
    "HopperflowError",
    "Simulation",
    "SnapshotError",
    "UnstableError",
    "__version__",
    "law_from_silbert",
]
