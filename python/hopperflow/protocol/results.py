"""The protocol's phases and criteria, its progress records, the results of each phase and the
run's counters that checkpoints keep."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

PHASES = ("pour", "settle", "open", "flow", "done")

#: The flow criteria (``protocol.flow_criterion``), each recorded in the run's events when met.
CRITERIA = ("cycled", "steady", "both", "stationary")

#: Fewest grains per window, on average, for the "steady" criterion to be decidable.
STEADY_MIN_COUNT = 10

FloatArray = NDArray[np.float64]


def _core() -> Any:
    from hopperflow import _core as core

    return core


def _error(msg: str) -> Exception:
    """A ``hopperflow.HopperflowError``."""
    return _core().HopperflowError(msg)  # type: ignore[no-any-return]




@dataclass
class Progress:
    """One progress report (the CLI prints :meth:`line`)."""

    phase: str
    time: float
    """Simulated time [tau]."""
    phase_time: float
    """Simulated time since the phase began [tau]."""
    step: int
    steps_per_s: float
    """Timesteps per wall-clock second over the last chunk."""
    grain_steps_per_s: float
    n_grains: int
    """Grains in the simulation."""
    n_target: int
    """Grains the scenario asks for."""
    n_through: int = 0
    """Passages through the aperture since the opening."""
    n_cycled: int = 0
    """Grains that have gone through at least once."""
    flow_rate: float | None = None
    """Recent flow rate [grains/tau]."""
    ke_per_grain: float = 0.0
    """Kinetic energy per grain [mgd]."""
    eta_s: float | None = None
    """Estimated wall-clock seconds to the end of the phase (None: unknown)."""
    message: str = ""
    tick: bool = False
    """A report from inside a chunk (time and speed only; the counts are the last sample's)."""

    def line(self) -> str:
        eta = "?" if self.eta_s is None else _fmt_s(self.eta_s)
        parts = [
            f"[{self.phase:6s}] t = {self.time:9.2f} tau",
            f"{self.steps_per_s:8.0f} steps/s ({self.grain_steps_per_s / 1e6:.2f} M grain-steps/s)",
            f"N = {self.n_grains}/{self.n_target}",
            f"KE/N = {self.ke_per_grain:.2e}",
        ]
        if self.phase == "flow":
            rate = "-" if self.flow_rate is None else f"{self.flow_rate:.2f}/tau"
            parts.append(f"through = {self.n_through} (cycled {self.n_cycled}, rate {rate})")
        parts.append(f"ETA {eta}")
        if self.message:
            parts.append(self.message)
        return "  ".join(parts)


def _fmt_s(s: float) -> str:
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


ProgressCallback = Callable[[Progress], None]


def _note(phase: str, message: str, n_target: int = 0) -> Progress:
    """A progress record that only carries a message."""
    return Progress(phase, 0.0, 0.0, 0, 0.0, 0.0, 0, n_target, message=message)


@dataclass
class PourResult:
    n_inserted: int
    batches: int
    duration: float
    """Simulated time of the pour [tau]."""
    wall_s: float


@dataclass
class SettleResult:
    settled: bool
    ke_per_grain: float
    """Kinetic energy per grain at the end [mgd]."""
    duration: float
    wall_s: float


@dataclass
class FlowResult:
    r_f: float
    """Aperture radius [d]."""
    criterion: str
    criterion_met: bool
    criterion_time: float | None
    """Time from the opening to the criterion [tau]."""
    jammed: bool
    jam_time: float | None
    """Time from the opening to the last passage before the jam [tau]."""
    stop_reason: str
    """"criterion", "jammed" or "run_time"."""
    n_through: int
    """Passages through the aperture since the opening."""
    n_cycled: int
    flow_rate: float
    """Grains per tau over the measurement interval (see :attr:`rate_interval`)."""
    mass_flow_rate: float
    """Mass per tau over the same interval [m/tau]."""
    rate_interval: tuple[float, float]
    """Times since the opening over which the rates were taken [tau]."""
    duration: float
    """Simulated time of the flow phase [tau]."""
    wall_s: float
    events: dict[str, float] = field(default_factory=dict)
    """Time from the opening at which each flow criterion was first met (``CRITERIA``)."""
    cpu_s: float | None = None
    """Processor seconds of the flow phase, every thread's, summed over resumes (None when it
    resumed from a checkpoint written before they were kept): with ``wall_s``, what a machine
    shared with other work took from the run."""
    threads: int | None = None
    """Engine threads of the run (of its last part, when it resumed with others)."""
    thread_s: float | None = None
    """Processor seconds of the flow phase over the engine threads of each part, summed over
    resumes (the wall time the run would have taken on a machine of its own; None as for
    ``cpu_s``)."""


@dataclass
class RunResult:
    pour: PourResult | None
    settle: SettleResult | None
    flow: FlowResult | None
    folder: Path | None


@dataclass
class _State:
    """The protocol's counters: JSON-able, saved in checkpoints."""

    phase: str = "pour"
    phase_start: float = 0.0
    n_inserted: int = 0
    batches: int = 0
    next_id: int = 1
    last_ckpt_time: float = 0.0
    last_frame_time: float = -math.inf
    wall_log: list[dict[str, Any]] = field(default_factory=list)
    hopper_id: int | None = None
    plate_id: int | None = None
    rng: dict[str, Any] | None = None
    pour: dict[str, Any] | None = None
    settle: dict[str, Any] | None = None
    flow: dict[str, Any] | None = None
    wall_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float | None] = field(default_factory=dict)
    """Processor seconds per phase (None: the phase resumed from a checkpoint without them)."""
    thread_s: dict[str, float | None] = field(default_factory=dict)
    """Processor seconds per phase over the engine threads of each chunk (None as for ``cpu_s``)."""
    open_time: float | None = None
    last_passage: float | None = None
    criterion_time: float | None = None
    r_f: float | None = None
    prev_ke: float | None = None
    phase_start_step: int = 0
    started: str = ""
    """The phase whose start event the observers have had."""
    pending_end: int | None = None
    """While a chunk runs: the step at which it ends (a checkpoint written mid-chunk resumes it)."""
    tracer_tagged: bool = False
    events: dict[str, float] = field(default_factory=dict)
    """Time from the opening at which each flow criterion was first met ("steady",
    "stationary", "cycled", "both"), whichever one the run uses."""
