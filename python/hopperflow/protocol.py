"""The paper's protocol on the engine: pour, settle, open, flow, and jam detection.

Landry & Grest prepare the hopper "by pouring particles into the top of the container with
aperture radius r_f = d and a plate at the bottom to prevent the exit of particles. After the
packing is formed, the plate is removed and the aperture widened to the desired radius. All
measurements are taken after the system has cycled particles through at least once and is in
a steady state." Here, on ``hopperflow._core.Simulation``:

1. **pour** (:meth:`HopperRun.pour`): the hopper wall with the aperture at ``r_f_pour`` and a
   plate at z = 0 facing up, gravity along -z, the box periodic in z with the aperture at z = 0
   and the top at z = height. Every ``pour_interval`` a batch of at most ``pour_rate *
   pour_interval`` grains goes in at random non-overlapping positions, at solid fraction
   ``pour_fill``, in the band z in [max(height - pour_band, z_top_grain + d_max), height - 1 -
   r_max] of the cylinder, i.e. above every grain present and 1 d below the top (so that no
   grain touches the periodic image of the grains on the plate), falling at ``pour_speed``.
2. **settle** (:meth:`HopperRun.settle`): run until the kinetic energy per grain is below
   ``settle_ke`` (checked every ``settle_interval``), or ``settle_max_time`` has passed.
3. **open** (:meth:`HopperRun.open`): remove the plate and replace the hopper wall by one with
   the aperture ``r_f`` (>= r_f_pour, so the new cone lies outside the old one and touches no
   grain). The unwrapped heights of all grains are recorded: the aperture count starts here.
4. **flow** (:meth:`HopperRun.flow`): every ``sample_interval`` the grains through the aperture
   are counted. A grain has gone through once more each time its unwrapped height (position
   plus image counter times the box height, so the engine's wrapping at neighbor rebuilds does
   not matter) falls below z = -d_max + k * height for an integer k, i.e. one grain diameter
   below the aperture plane, from where it cannot touch the wall again or come back.
   The flow stops when the criterion is met and ``measure_time`` more has run, when
   ``run_time`` has passed since the opening, or at a jam.

   - criterion ``"cycled"``: every grain has gone through at least once;
   - ``"steady"``: over the last ``steady_windows`` consecutive windows of ``steady_window``
     (none of them the first window after the opening, which holds the start-up transient),
     each window's flow rate is within ``max(steady_tolerance, 2 / sqrt(mean count per
     window))`` (relative) of their mean: the tolerance is never below twice the relative
     Poisson noise of a window's count, and a mean below 10 grains per window is never steady;
   - ``"both"``: both (the paper's condition);
   - ``"stationary"``: the ``"steady"`` condition, and over the same windows the funnel's state
     is stationary: its grain count, its contacts per grain and the mean normal force of its
     grain-grain contacts (sampled every ``sample_interval``) have window means whose spread
     (largest minus smallest) is within ``steady_tolerance`` of their mean, or within twice the
     standard error of a window mean where that is larger.

   Why "stationary" suffices for the funnel's measurements (P(f), P(i), collisions, profiles):
   they are time averages over the grains and contacts inside the funnel, so what they need is
   that the funnel's state is drawn from the same distribution all through the measurement
   window, not that every grain of the hopper has been through the aperture. A grain that has
   never left carries the memory of the pour only while it sits in the packing above; in the
   recirculating hopper the column above the funnel keeps its height, so once the outflow and
   the funnel's density, coordination and force scale have stopped changing, a window measures
   the steady state. "cycled" costs N / (flow rate), thousands of tau at narrow apertures of
   the paper's 40000-grain hopper; "stationary" costs the ``steady_windows + 1`` windows. The
   times at which every criterion is first met are recorded (``RunState.events``,
   ``result.json``'s ``events``) whichever one the run uses, so a measurement can start at
   another criterion than the run's (``hopperflow.measure.Window.at_event``), which is how
   ``reproduce`` checks "stationary" against full cycling where cycling is affordable.
5. **jam**: no grain through the aperture for ``jam_window`` (since the last one, or since the
   opening): the flow is reported as jammed, with the jam time = the time of the last passage
   after the opening (0 if none went through).

A settled packing is a checkpoint (:meth:`HopperRun.save_packing`); :func:`prepare_packing`
makes one once per packing-relevant scenario and :func:`sweep` reuses it for every r_f. A run
can also start from a LAMMPS data file of a settled pour (:meth:`HopperRun.from_lammps_data`,
e.g. ``shared/reference/hopper_settled_N40000.data``) and resume from any checkpoint
(:meth:`HopperRun.resume`). Progress goes to a callback as :class:`Progress` records.

Observers
---------
A run calls observers (after HOOMD's operations with triggers) while it runs, without changing
it: a run with observers is bitwise the run without them. An :class:`Observer` has a
:class:`Trigger` and is called as ``observer(sim, run_state)``, ``sim`` the
``hopperflow._core.Simulation`` and ``run_state`` a :class:`RunState`::

    from hopperflow.protocol import HopperRun, Observer, Trigger

    def profile(sim, st):          # st.phase, st.time, st.step, st.time_since_open, ...
        if st.measuring:           # after the flow criterion: st.measure_start, st.criterion_time
            v = sim.get("v"); ...

    run = HopperRun.new(sc, observers=[
        Observer(profile, every_time=1.0, phases=("flow",)),           # every 1 tau of flow
        Observer(log, Trigger(every_steps=1000, phases=("pour", "settle"))),
        Observer(final, phases=("flow",), at_end=True),                # once, at the end of flow
        Observer(begin, phases=("flow",), at_criterion=True),          # once, when measuring starts
    ])
    run.add_observer(Observer(rates, every_time=0.5, phases="flow", after_criterion=True))
    run.run()

- **When**: every ``every_steps`` steps or every ``every_time`` tau (a whole number of steps,
  ``round(every_time / dt)``, at least 1), counted from the step at which the phase began, in
  the phases ``phases`` (default: all of ``PHASES`` that take steps: pour, settle, flow); in the
  flow phase that is at ``k * every_time`` after the opening, k = 1, 2, ... Events:
  ``at_start`` (the phase begins; for the pour: after its first batch, when the simulation
  exists), ``at_end`` (it ends), ``at_criterion`` (the flow criterion is met);
  ``after_criterion=True`` keeps only the periodic calls of the measurement interval. The
  protocol runs in chunks (``sample_interval`` in the flow); the engine stops exactly at every
  step an observer is due. At a step where a chunk ends, observers are called after the
  protocol's own bookkeeping of that step (the aperture count, the criterion), so
  ``run_state.measuring`` is already true at the step the criterion is met.
- **What they see**: :class:`RunState`: ``phase``, ``event`` ("step", "start", "end",
  "criterion"), ``step``, ``time``, ``phase_time``, ``phase_start_time``/``_step``,
  ``open_time``, ``time_since_open``, ``criterion_time`` (since the opening), ``measure_start``
  (absolute time at which measurement starts: the ``steady``/``cycled`` criterion time),
  ``measuring``, ``n_through``, ``n_cycled``, ``passages()`` (per grain), ``samples``, ``tracer``
  (per grain tag), ``scenario``, ``folder``, ``flow_result`` and ``run`` (the :class:`HopperRun`).
- **Lifecycle** (override in a subclass): ``attach(run_state)`` before the first call (after a
  resume, at the checkpoint's step: drop what was written after it), ``on_checkpoint(run_state,
  path)`` after each checkpoint, ``detach(run_state)`` when :meth:`HopperRun.run` returns or is
  interrupted (or at :meth:`HopperRun.close`). Observers keep no state in checkpoints; a resumed
  run calls them at the same steps as the uninterrupted one would have from there on.
- **Built in**: with an output folder, the writers of :mod:`hopperflow.output` (the time series
  ``timeseries.h5`` and the snapshots in ``frames/``) are the first observers
  (``outputs=False`` leaves them out).

Stopping and resuming: :meth:`HopperRun.request_stop` (the CLI calls it on Ctrl-C; an observer
may call ``run_state.run.request_stop()``) or ``stop_at_step`` stop the run within about 0.2 s
of wall time, mid-chunk if need be, write a checkpoint and raise :class:`RunInterrupted`;
:meth:`HopperRun.resume` continues bitwise as if uninterrupted.
"""

from __future__ import annotations

import bisect
import csv
import hashlib
import json
import math
import time as _time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.checkpoint import Checkpoint, CheckpointSeries, load_any
from hopperflow.errors import naming
from hopperflow.pour import Band, extend, insert_band, random_diameters
from hopperflow.scenario import Scenario, ScenarioError

__all__ = [
    "PHASES",
    "FlowResult",
    "HopperRun",
    "Observer",
    "PourResult",
    "Progress",
    "ProgressCallback",
    "RunInterrupted",
    "RunResult",
    "RunState",
    "SettleResult",
    "Trigger",
    "build_simulation",
    "packing_key",
    "passages",
    "prepare_packing",
    "sweep",
    "tracer_band",
]

PHASES = ("pour", "settle", "open", "flow", "done")

#: Fewest grains per window, on average, for the "steady" criterion to be decidable.
STEADY_MIN_COUNT = 10

FloatArray = NDArray[np.float64]


def _core() -> Any:
    from hopperflow import _core as core

    return core


def _error(msg: str) -> Exception:
    """A ``hopperflow.HopperflowError``."""
    return _core().HopperflowError(msg)  # type: ignore[no-any-return]


# ---- progress and results ---------------------------------------------------------------------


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
    """Engine threads of the run."""


@dataclass
class RunResult:
    pour: PourResult | None
    settle: SettleResult | None
    flow: FlowResult | None
    folder: Path | None


# ---- building the simulation ------------------------------------------------------------------


def _box(sc: Scenario) -> tuple[list[float], list[float]]:
    g, gr = sc.geometry, sc.grains
    half = g.radius + 0.5 * gr.diameter * (1 + gr.polydispersity)  # the reference: R + 0.5 for d = 1
    return [-half, -half, 0.0], [half, half, g.height]


def build_simulation(
    sc: Scenario,
    ids: Any,
    x: Any,
    v: Any,
    omega: Any,
    radius: Any,
    mass: Any,
    *,
    threads: int | None = None,
) -> Any:
    """A ``hopperflow._core.Simulation`` of these grains in the scenario's box and law, no walls.

    The box is periodic in z over [0, height] (the aperture at z = 0), closed in x and y; its
    top reflects the grains thrown up through it unless ``geometry.top = "periodic"``.
    Under ``mpirun`` with :func:`hopperflow.mpi.enable`, split across the processes."""
    lo, hi = _box(sc)
    n = sc.numerics
    sim = _core().Simulation(
        np.asarray(ids, dtype=np.uint64),
        np.asarray(x, dtype=np.float64),
        np.asarray(v, dtype=np.float64),
        np.asarray(omega, dtype=np.float64),
        np.asarray(radius, dtype=np.float64),
        np.asarray(mass, dtype=np.float64),
        lo,
        hi,
        [False, False, True],
        **sc.engine_law(),
        dt=n.dt,
        skin=n.skin,
        gravity=[0.0, 0.0, -1.0],
        max_overlap=n.max_overlap,
        threads=n.threads if threads is None else threads,
        reflect_top=sc.geometry.top == "reflect",
    )
    # Under mpirun (hopperflow.mpi.enable): split across the processes.
    from . import mpi

    mpi.split(sim)
    return sim


def _hopper_op(sc: Scenario, r_f: float) -> dict[str, Any]:
    g = sc.geometry
    return {
        "op": "hopper",
        "radius": g.radius,
        "r_f": r_f,
        "z0": 0.0,
        "z_f": g.z_f,
        "z_top": g.height,
        "mu": sc.law.mu_wall,
        "curvature": sc.law.wall_curvature,
    }


def _plate_op(sc: Scenario) -> dict[str, Any]:
    return {"op": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "mu": sc.law.mu_wall}


def _apply_wall(sim: Any, op: dict[str, Any]) -> int | None:
    kind = op["op"]
    if kind == "hopper":
        return int(
            sim.add_hopper(
                op["radius"], op["r_f"], op["z0"], op["z_f"], op["z_top"], op["mu"], op["curvature"]
            )
        )
    if kind == "plane":
        return int(sim.add_plane(op["point"], op["normal"], op["mu"]))
    if kind == "remove":
        sim.remove_wall(op["id"])
        return None
    raise ValueError(f"unknown wall operation {kind!r}")


def packing_key(sc: Scenario) -> str:
    """A short hash of everything that shapes the settled packing (all but the flow aperture,
    the flow protocol, threads and output), naming the cached packing of :func:`prepare_packing`."""
    d = sc.key_dict()
    d["geometry"].pop("r_f", None)
    d["numerics"].pop("threads", None)
    d.pop("output", None)
    d.pop("name", None)
    d.pop("description", None)
    d["protocol"] = {k: v for k, v in d["protocol"].items() if k.startswith(("pour_", "settle_"))}
    text = json.dumps(d, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _packing_differences(a: Scenario, b: Scenario) -> list[str]:
    """Dotted fields that differ between two scenarios and shape the packing."""
    out = []
    for table in ("geometry", "grains", "law", "numerics"):
        sa, sb = getattr(a, table).to_dict(), getattr(b, table).to_dict()
        for k in sa:
            if (table, k) in (("geometry", "r_f"), ("numerics", "threads")):
                continue
            if sa[k] != sb[k]:
                out.append(f"{table}.{k} ({sa[k]!r} there, {sb[k]!r} here)")
    return out


def passages(u0: FloatArray, u: FloatArray, z_count: float, period: float) -> FloatArray:
    """Per grain, how many times it went down through the counting level since ``u0``.

    ``u0``, ``u``: unwrapped heights then and now [d]; the counting level is ``z_count`` and
    its periodic copies ``z_count + k period``. A grain counts once per copy it has crossed
    downward; net upward crossings are not counted (never negative)."""
    n: FloatArray = np.floor((u0 - z_count) / period) - np.floor((u - z_count) / period)
    return np.maximum(n, 0.0)


# ---- tracers ---------------------------------------------------------------------------------

#: The paper's tracer band (Fig. 1: grains with 120 d < z < 130 d), its funnel height and the
#: top of its settled pile (``Scenario().derived().pile_height``, 144.5 d).
PAPER_TRACER_BAND = (120.0, 130.0)
PAPER_Z_F = 50.0
PAPER_PILE_TOP = 144.5


def tracer_band(sc: Scenario) -> tuple[float, float]:
    """The tracer band [d]: ``output.tracer_z_lo`` .. ``tracer_z_hi`` when given, else the
    paper's 120 d < z < 130 d scaled to the geometry: the same fractions of the cylinder part of
    the pile, from z_f to the expected pile top (for the paper's scenario, 120 .. 130 d)."""
    o = sc.output
    if o.tracer_z_lo is not None and o.tracer_z_hi is not None:
        return float(o.tracer_z_lo), float(o.tracer_z_hi)
    z_f, top = sc.geometry.z_f, sc.derived().pile_height
    span = PAPER_PILE_TOP - PAPER_Z_F
    lo = z_f + (PAPER_TRACER_BAND[0] - PAPER_Z_F) / span * (top - z_f)
    hi = z_f + (PAPER_TRACER_BAND[1] - PAPER_Z_F) / span * (top - z_f)
    return lo, hi


# ---- observers --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trigger:
    """When an :class:`Observer` runs (after HOOMD's ``hoomd.trigger.Periodic``).

    Periodic calls happen every ``every_steps`` steps or every ``every_time`` tau (rounded to a
    whole number of steps, at least 1), counted from the step at which the current phase began:
    at steps ``s0 + k p``, k = 1, 2, ... (so in the flow phase at the times since the opening
    ``k * every_time``). Give at most one of the two; neither means no periodic calls (only the
    events below). ``phases`` limits the calls to those phases (``None``: all of them).

    Events: ``at_start`` calls once when each phase in ``phases`` begins, ``at_end`` once when it
    ends, ``at_criterion`` once when the flow criterion is met (at that sample).
    ``after_criterion`` restricts periodic calls of the flow phase to the measurement interval
    (from the step at which the criterion is met on)."""

    every_steps: int | None = None
    every_time: float | None = None
    phases: tuple[str, ...] | None = None
    at_start: bool = False
    at_end: bool = False
    at_criterion: bool = False
    after_criterion: bool = False

    def __post_init__(self) -> None:
        if self.every_steps is not None and self.every_time is not None:
            raise ValueError("Trigger: give every_steps or every_time, not both")
        if self.every_steps is not None and (isinstance(self.every_steps, bool) or self.every_steps < 1):
            raise ValueError(f"Trigger: every_steps = {self.every_steps!r} must be an integer >= 1")
        if self.every_time is not None and not (self.every_time > 0 and math.isfinite(self.every_time)):
            raise ValueError(f"Trigger: every_time = {self.every_time!r} must be > 0 tau")
        if self.phases is not None:
            phases = (self.phases,) if isinstance(self.phases, str) else tuple(self.phases)
            for ph in phases:
                if ph not in PHASES:
                    raise ValueError(f"Trigger: phase {ph!r} is not one of {', '.join(PHASES)}")
            object.__setattr__(self, "phases", phases)

    def period_steps(self, dt: float) -> int | None:
        """The period in steps (None: no periodic calls)."""
        if self.every_steps is not None:
            return int(self.every_steps)
        if self.every_time is not None:
            return max(1, round(self.every_time / dt))
        return None

    def active_in(self, phase: str) -> bool:
        return self.phases is None or phase in self.phases


class Observer:
    """Something called during a run with ``(sim, run_state)`` when its :class:`Trigger` fires.

    Either pass a callable, ``Observer(fn, every_time=1.0, phases=("flow",))``, or subclass and
    override :meth:`__call__` (and, if needed, :meth:`attach`, :meth:`on_checkpoint`,
    :meth:`detach`). Observers must not change the simulation: a run with observers is bitwise
    the run without them."""

    def __init__(
        self,
        callback: Callable[[Any, RunState], None] | None = None,
        trigger: Trigger | None = None,
        *,
        every_steps: int | None = None,
        every_time: float | None = None,
        phases: Iterable[str] | str | None = None,
        at_start: bool = False,
        at_end: bool = False,
        at_criterion: bool = False,
        after_criterion: bool = False,
        name: str | None = None,
    ) -> None:
        if trigger is None:
            trigger = Trigger(
                every_steps=every_steps,
                every_time=every_time,
                phases=None if phases is None else tuple([phases] if isinstance(phases, str) else phases),
                at_start=at_start,
                at_end=at_end,
                at_criterion=at_criterion,
                after_criterion=after_criterion,
            )
        elif any((every_steps, every_time, phases, at_start, at_end, at_criterion, after_criterion)):
            raise ValueError("Observer: give a trigger or the trigger's keywords, not both")
        self.trigger = trigger
        self.callback = callback
        self.name = name or getattr(callback, "__name__", None) or type(self).__name__

    def __call__(self, sim: Any, state: RunState) -> None:
        """Called when the trigger fires; the default calls ``callback``."""
        if self.callback is not None:
            self.callback(sim, state)

    def attach(self, state: RunState) -> None:
        """Called once before the run's first step or event with this observer (after a resume:
        at the checkpoint's step, so a writer can drop what it wrote after it). ``state.sim``
        may still be None (before the first grains of a pour)."""

    def on_checkpoint(self, state: RunState, path: Path | None) -> None:
        """Called after each checkpoint is written (flush files here)."""

    def detach(self, state: RunState) -> None:
        """Called when :meth:`HopperRun.run` returns or is interrupted, or at :meth:`HopperRun.close`."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.trigger})"


class RunState:
    """What an observer sees of the run besides the simulation (read-only, computed on access).

    ``event`` is why it was called: ``"step"`` (periodic), ``"start"``, ``"end"`` or
    ``"criterion"``. Times are in tau; ``criterion_time`` and ``time_since_open`` count from
    the opening, ``measure_start`` is the absolute time at which the flow criterion was met
    (the start of the measurement interval; None until it is met)."""

    def __init__(self, run: HopperRun, event: str = "step") -> None:
        self.run = run
        self.event = event

    @property
    def sim(self) -> Any:
        return self.run.sim

    @property
    def scenario(self) -> Scenario:
        return self.run.scenario

    @property
    def folder(self) -> Path | None:
        return self.run.folder

    @property
    def phase(self) -> str:
        return self.run.state.phase

    @property
    def step(self) -> int:
        return 0 if self.run.sim is None else int(self.run.sim.step)

    @property
    def time(self) -> float:
        return self.run.time

    @property
    def phase_start_time(self) -> float:
        return self.run.state.phase_start

    @property
    def phase_start_step(self) -> int:
        return self.run.state.phase_start_step

    @property
    def phase_time(self) -> float:
        """Time since the current phase began."""
        return self.run.time - self.run.state.phase_start

    @property
    def open_time(self) -> float | None:
        """Absolute time of the opening (None before it)."""
        return self.run.state.open_time

    @property
    def time_since_open(self) -> float | None:
        t0 = self.run.state.open_time
        return None if t0 is None else self.run.time - t0

    @property
    def criterion_time(self) -> float | None:
        """Time from the opening at which the flow criterion was met (None until then)."""
        return self.run.state.criterion_time

    @property
    def measure_start(self) -> float | None:
        """Absolute time at which measurement starts (the criterion time; None until met)."""
        st = self.run.state
        if st.criterion_time is None or st.open_time is None:
            return None
        return st.open_time + st.criterion_time

    @property
    def events(self) -> dict[str, float]:
        """Time from the opening at which each flow criterion was first met (see ``CRITERIA``)."""
        return dict(self.run.state.events)

    @property
    def measuring(self) -> bool:
        """In the flow phase (or done) with the criterion met: the measurement interval."""
        return self.run.state.criterion_time is not None and self.run.state.phase in ("flow", "done")

    @property
    def n_through(self) -> int:
        """Passages through the aperture since the opening, now (0 before the opening)."""
        return self.run._count()[0] if self.run._u0 is not None else 0

    @property
    def n_cycled(self) -> int:
        """Grains through at least once since the opening, now."""
        return self.run._count()[1] if self.run._u0 is not None else 0

    def passages(self) -> FloatArray | None:
        """Per grain (id order), passages through the aperture since the opening (None before)."""
        return self.run._passages()

    @property
    def samples(self) -> list[tuple[float, int, int, float]]:
        """The protocol's samples: (time since opening, passages, grains cycled, mass through)."""
        return list(self.run._samples)

    @property
    def tracer(self) -> NDArray[np.int8]:
        """Per grain (id order), 1 for the tracer grains (0 for all before they are tagged)."""
        return self.run.tracer()

    @property
    def flow_result(self) -> FlowResult | None:
        """The flow phase's result once it has ended."""
        fl = self.run.state.flow
        if not fl:
            return None
        d = dict(fl)
        d["rate_interval"] = tuple(d["rate_interval"])
        return FlowResult(**d)


class RunInterrupted(Exception):  # noqa: N818 - it is not an error
    """A run stopped early on request (Ctrl-C in the CLI, :meth:`HopperRun.request_stop`, or
    ``stop_at_step``), after writing a checkpoint from which it resumes bitwise."""

    def __init__(self, checkpoint: Path | None, step: int, time: float, reason: str) -> None:
        self.checkpoint = checkpoint
        self.step = step
        self.time = time
        self.reason = reason
        where = f"checkpoint {checkpoint}" if checkpoint is not None else "no checkpoint (no output folder)"
        super().__init__(f"run stopped ({reason}) at step {step}, t = {time:.4f} tau; {where}")


# ---- the run ----------------------------------------------------------------------------------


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


#: The flow criteria (``protocol.flow_criterion``), each recorded in ``_State.events`` when met.
CRITERIA = ("cycled", "steady", "both", "stationary")


class HopperRun:
    """One hopper driven through the paper's protocol.

    Create with :meth:`new` (pour from scratch), :meth:`from_packing` (a settled packing
    checkpoint), :meth:`from_lammps_data` or :meth:`resume`; then call :meth:`run` (all the
    remaining phases) or the phases one by one. ``folder`` (default: the scenario's
    ``output.folder``; ``None`` with ``write=False``) receives ``scenario.toml``,
    ``flow.csv``, ``result.json``, ``checkpoints/`` and ``frames/``.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        progress: ProgressCallback | None = None,
        folder: str | Path | None = None,
        write: bool = True,
        threads: int | None = None,
        observers: Iterable[Observer] = (),
        outputs: bool = True,
        stop_at_step: int | None = None,
    ) -> None:
        self.scenario = scenario.validate()
        self.progress = progress
        self.threads = threads
        self.observers: list[Observer] = []
        """Called as their triggers fire (see :class:`Observer`); the output writers first."""
        self.stop_at_step = stop_at_step
        """Stop (checkpoint and raise :class:`RunInterrupted`) when the step count reaches it."""
        self.resumed = False
        """True for a run continued from a checkpoint by :meth:`resume` (the writers then keep
        what they wrote up to the checkpoint)."""
        self._attached: list[Observer] = []
        self._stop_reason: str | None = None
        self._substeps = 1000
        self._csv_fresh = True
        self._tracer: NDArray[np.int8] | None = None
        self.sim: Any = None
        self.state = _State()
        self.rng = np.random.default_rng(scenario.numerics.seed)
        self.folder: Path | None = None
        if write:
            self.folder = Path(folder if folder is not None else scenario.output.folder)
        self._u0: FloatArray | None = None
        self._mass: FloatArray | None = None
        self._samples: list[tuple[float, int, int, float]] = []
        self._funnel: list[tuple[float, float, float, float]] = []
        self._cpu0: float | None = None
        """Per flow sample: (time since opening, grains in the funnel, contacts per funnel grain,
        mean normal force of the funnel's grain-grain contacts [mg])."""
        self._ckpts: CheckpointSeries | None = None
        if self.folder is not None:
            self._ckpts = CheckpointSeries(
                self.folder / "checkpoints",
                keep=scenario.output.checkpoint_keep,
                on_message=self._say,
            )
        if self.folder is not None and outputs:
            from hopperflow.output import default_writers

            self.observers.extend(default_writers(self.scenario, self.folder))
        for obs in observers:
            self.add_observer(obs)

    # ---- construction ---------------------------------------------------------------------

    @classmethod
    def new(cls, scenario: Scenario, **kw: Any) -> HopperRun:
        """A run that starts by pouring (or from ``protocol.packing`` when the scenario names one)."""
        if scenario.protocol.packing:
            path = scenario.resolve(scenario.protocol.packing)
            if path.suffix in (".data", ".lmp"):
                return cls.from_lammps_data(scenario, path, **kw)
            return cls.from_packing(scenario, path, **kw)
        return cls(scenario, **kw)

    @classmethod
    def from_packing(cls, scenario: Scenario, path: str | Path, **kw: Any) -> HopperRun:
        """Start from a settled packing checkpoint (made by :meth:`save_packing`): the next
        phase is the opening, at this scenario's r_f."""
        ck = load_any(path)
        run = cls._from_checkpoint(ck, scenario, **kw)
        if run.state.phase not in ("open",):
            raise _error(f"{path} is a checkpoint in phase {run.state.phase!r}, not a settled packing")
        return run

    @classmethod
    def resume(cls, path: str | Path, scenario: Scenario | None = None, **kw: Any) -> HopperRun:
        """Continue a run from a checkpoint file or folder (the newest sound checkpoint in it),
        with the scenario stored in it unless one is given."""
        p = Path(path)
        progress = kw.get("progress")
        ck = load_any(p, on_message=None if progress is None else lambda m: progress(_note("resume", m)))
        if scenario is None:
            scenario = Scenario.loads(ck.scenario_toml)
        if "folder" not in kw and p.is_dir() and p.name == "checkpoints":
            kw["folder"] = p.parent
        run = cls._from_checkpoint(ck, scenario, **kw)
        run.resumed = True
        return run

    @classmethod
    def _from_checkpoint(cls, ck: Checkpoint, scenario: Scenario, **kw: Any) -> HopperRun:
        stored = Scenario.loads(ck.scenario_toml)
        diff = _packing_differences(stored, scenario)
        if diff:
            field0 = diff[0].split(" ")[0]
            raise ScenarioError(
                field0,
                getattr(getattr(scenario, field0.split(".")[0]), field0.split(".")[1]),
                f"differs from the checkpoint {ck.path}: " + "; ".join(diff),
            )
        run = cls(scenario, **kw)
        s = ck.snapshot
        run.sim = build_simulation(
            scenario, s["id"], s["x"], s["v"], s["omega"], s["radius"], s["mass"], threads=run.threads
        )
        saved = dict(ck.protocol["state"])
        if "phase_start_step" not in saved:  # checkpoints written before observers existed
            saved["phase_start_step"] = round(float(saved.get("phase_start", 0.0)) / scenario.numerics.dt)
            saved.setdefault("started", saved.get("phase", ""))
        if "cpu_s" not in saved:  # checkpoints written before the processor time was kept
            saved["cpu_s"] = {str(saved.get("phase", "")): None}
        st = _State(**saved)
        for op in st.wall_log:
            _apply_wall(run.sim, op)
        if "reflect_top" not in s:  # checkpoints written before the top could reflect
            s = {**s, "reflect_top": scenario.geometry.top == "reflect"}
        run.sim.restore(s)
        run.state = st
        if st.rng is not None:
            run.rng.bit_generator.state = st.rng
        if "u0" in ck.arrays:
            run._u0 = np.asarray(ck.arrays["u0"], dtype=np.float64)
            run._mass = np.asarray(run.sim.get("mass"))
        if "tracer" in ck.arrays and st.tracer_tagged:
            run._tracer = np.asarray(ck.arrays["tracer"], dtype=np.int8)
        if "samples" in ck.arrays and ck.arrays["samples"].size:
            run._samples = [(float(a), int(b), int(c), float(d)) for a, b, c, d in ck.arrays["samples"]]
        if "funnel" in ck.arrays and ck.arrays["funnel"].size:
            run._funnel = [(float(a), float(b), float(c), float(d)) for a, b, c, d in ck.arrays["funnel"]]
        return run

    @classmethod
    def from_lammps_data(cls, scenario: Scenario, path: str | Path, **kw: Any) -> HopperRun:
        """Start from a LAMMPS data file of grains poured into this scenario's hopper with the
        aperture at r_f_pour and the plate (the walls are added); the next phase is settling
        (which ends at once if the kinetic energy is already below ``settle_ke``). The file
        holds no contact history: every contact starts from zero."""
        from hopperflow.lammps_data import read_lammps_data

        data = read_lammps_data(path)
        lo, hi = _box(scenario)
        if not (abs(data.box_lo[2] - lo[2]) < 1e-9 and abs(data.box_hi[2] - hi[2]) < 1e-9):
            raise ScenarioError(
                "geometry.height",
                scenario.geometry.height,
                f"must match the z extent [{data.box_lo[2]:g}, {data.box_hi[2]:g}] of the data file {path}",
            )
        if data.n != scenario.grains.n:
            raise ScenarioError(
                "grains.n", scenario.grains.n, f"must be {data.n}, the number of grains in {path}"
            )
        rho = np.hypot(data.x[:, 0], data.x[:, 1])
        outside = rho + data.radius > scenario.geometry.radius * (1 + 1e-6) + 0.05
        if np.any(outside):
            k = int(np.argmax(outside))
            raise ScenarioError(
                "geometry.radius",
                scenario.geometry.radius,
                f"grain {int(data.ids[k])} of {path} lies outside the cylinder"
                f" (rho + r = {rho[k] + data.radius[k]:.3f} d)",
            )
        run = cls(scenario, **kw)
        run.sim = build_simulation(
            scenario, data.ids, data.x, data.v, data.omega, data.radius, data.mass, threads=run.threads
        )
        if np.any(data.image):
            run.sim.set_state(image=data.image)
        run._add_wall(_hopper_op(scenario, scenario.geometry.r_f_pour), "hopper_id")
        run._add_wall(_plate_op(scenario), "plate_id")
        run.state.phase = "settle"
        run.state.phase_start = float(run.sim.time)
        run.state.phase_start_step = int(run.sim.step)
        run.state.n_inserted = data.n
        run.state.next_id = int(data.ids.max()) + 1
        return run

    # ---- helpers --------------------------------------------------------------------------

    def _say(self, msg: str) -> None:
        if self.progress is not None:
            self.progress(self._progress(0.0, 0, message=msg))

    def _add_wall(self, op: dict[str, Any], role: str | None = None) -> int | None:
        wid = _apply_wall(self.sim, op)
        self.state.wall_log.append(op)
        if role is not None:
            setattr(self.state, role, wid)
        return wid

    def _remove_wall(self, role: str) -> None:
        wid = getattr(self.state, role)
        if wid is not None:
            self._add_wall({"op": "remove", "id": wid})
            setattr(self.state, role, None)

    @property
    def n(self) -> int:
        return 0 if self.sim is None else int(self.sim.n)

    @property
    def time(self) -> float:
        return 0.0 if self.sim is None else float(self.sim.time)

    def ke_per_grain(self) -> float:
        return 0.0 if self.n == 0 else float(self.sim.kinetic_energy()) / self.n

    def _steps(self, duration: float) -> int:
        return max(1, round(duration / self.scenario.numerics.dt))

    def _advance(self, duration: float) -> tuple[int, float]:
        """Run one chunk of the protocol, ``duration`` tau (or, after a resume from a checkpoint
        written mid-chunk, the rest of that chunk); returns (steps, wall seconds) of this call.

        The chunk runs in pieces that end at the observers' periodic steps (they are called
        there) and about every 0.2 s of wall time, where a stop request is honoured (checkpoint,
        :class:`RunInterrupted`). Observers due at the chunk's last step are called by
        :meth:`_chunk_done`, after the protocol's own bookkeeping of that step."""
        if self.state.pending_end is None:
            self.state.pending_end = int(self.sim.step) + self._steps(duration)
        end = self.state.pending_end
        self._attach()  # before any step: a resumed writer drops what follows the checkpoint
        self._start_phase()
        ph = self.state.phase
        step0 = int(self.sim.step)
        t0 = last_tick = _time.perf_counter()
        self._cpu0 = _time.process_time()
        while int(self.sim.step) < end:
            s = int(self.sim.step)
            target = min(end, s + self._substeps)
            nxt = self._next_stop(s)
            if nxt is not None:
                target = min(target, nxt)
            ts = _time.perf_counter()
            self.sim.run(target - s)
            now = _time.perf_counter()
            took = now - ts
            # Pieces of about 0.2 s (results do not depend on it); split across processes,
            # fixed ones, so that every process runs the same pieces (their runs meet in
            # collectives).
            if took > 0 and getattr(self.sim, "size", 1) == 1:
                self._substeps = int(min(100_000, max(100, (target - s) * 0.2 / took)))
            if target < end:
                self._fire_periodic()
                self._check_stop(t0, ph)
                if self.progress is not None and now - last_tick > 1.0:
                    last_tick = now
                    p = self._progress(now - t0, int(self.sim.step) - step0)
                    p.tick = True
                    self.progress(p)
        wall = _time.perf_counter() - t0
        self.state.wall_s[ph] = self.state.wall_s.get(ph, 0.0) + wall
        self._add_cpu(ph)
        self.state.pending_end = None
        return end - step0, wall

    def _add_cpu(self, phase: str) -> None:
        """Add the processor time since the chunk began to ``phase``'s (unless unknown)."""
        cpu0 = self._cpu0
        if cpu0 is None:
            return
        self._cpu0 = None
        had = self.state.cpu_s.get(phase, 0.0)
        self.state.cpu_s[phase] = None if had is None else had + _time.process_time() - cpu0

    def _check_stop(self, t0: float | None = None, phase: str | None = None) -> None:
        if self.stop_at_step is not None and int(self.sim.step) >= self.stop_at_step:
            self.stop_at_step = None
            self._stop_reason = self._stop_reason or f"stop at step {int(self.sim.step)}"
        if self._stop_reason is None:
            return
        if t0 is not None and phase is not None:
            self.state.wall_s[phase] = self.state.wall_s.get(phase, 0.0) + _time.perf_counter() - t0
            self._add_cpu(phase)
        reason, self._stop_reason = self._stop_reason, None
        path = self.checkpoint()
        self._detach()
        raise RunInterrupted(path, int(self.sim.step), self.time, reason)

    def _chunk_done(self) -> None:
        """End of a chunk: observers due at this step, the periodic checkpoint, a stop request."""
        self._fire_periodic()
        self._maybe_checkpoint()
        self._check_stop()

    # ---- observers ------------------------------------------------------------------------

    def add_observer(self, observer: Observer) -> Observer:
        """Add an observer (called after those already there); returns it."""
        if not isinstance(observer, Observer):
            raise TypeError(f"add_observer: {observer!r} is not a hopperflow.protocol.Observer")
        self.observers.append(observer)
        return observer

    def request_stop(self, reason: str = "stop requested") -> None:
        """Stop at the next safe point (within about 0.2 s of wall time, or at once when called
        from an observer): write a checkpoint and raise :class:`RunInterrupted`. Safe to call
        from a signal handler."""
        self._stop_reason = reason

    def close(self) -> None:
        """Detach the observers (close the files of the output writers)."""
        self._detach()

    def _attach(self) -> None:
        for obs in self.observers:
            if not any(o is obs for o in self._attached):
                self._attached.append(obs)
                obs.attach(RunState(self, "attach"))

    def _detach(self) -> None:
        attached, self._attached = self._attached, []
        for obs in attached:
            obs.detach(RunState(self, "detach"))

    def _fire(self, event: str) -> None:
        """Call the observers of an event ("start", "end", "criterion") of the current phase."""
        if self.sim is None:
            return
        self._attach()
        ph = self.state.phase
        st = RunState(self, event)
        for obs in self.observers:
            t = obs.trigger
            wanted = {"start": t.at_start, "end": t.at_end, "criterion": t.at_criterion}[event]
            if wanted and t.active_in(ph):
                obs(self.sim, st)

    def _periodic_due(self, obs: Observer, k: int) -> bool:
        t = obs.trigger
        p = t.period_steps(self.scenario.numerics.dt)
        if p is None or k <= 0 or k % p or not t.active_in(self.state.phase):
            return False
        return not (t.after_criterion and self.state.criterion_time is None)

    def _fire_periodic(self) -> None:
        """Call the periodic observers due at the current step."""
        if self.sim is None:
            return
        self._attach()
        k = int(self.sim.step) - self.state.phase_start_step
        st: RunState | None = None
        for obs in self.observers:
            if self._periodic_due(obs, k):
                st = st or RunState(self, "step")
                obs(self.sim, st)

    def _next_stop(self, step: int) -> int | None:
        """The first step after ``step`` at which an observer is due or the run must stop."""
        s0 = self.state.phase_start_step
        best = self.stop_at_step if self.stop_at_step is not None and self.stop_at_step > step else None
        dt = self.scenario.numerics.dt
        for obs in self.observers:
            t = obs.trigger
            p = t.period_steps(dt)
            if p is None or not t.active_in(self.state.phase):
                continue
            nxt = s0 + ((step - s0) // p + 1) * p
            best = nxt if best is None else min(best, nxt)
        return best

    def _start_phase(self) -> None:
        """The start event of the current phase, once (the flag is checkpointed)."""
        if self.sim is not None and self.state.started != self.state.phase:
            self.state.started = self.state.phase
            self._fire("start")

    def _progress(self, wall: float, steps: int, eta: float | None = None, message: str = "") -> Progress:
        sps = steps / wall if wall > 0 else 0.0
        n_through, n_cycled, rate = 0, 0, None
        if self._samples:
            _, n_through, n_cycled, _ = self._samples[-1]
            rate = self._recent_rate()
        return Progress(
            phase=self.state.phase,
            time=self.time,
            phase_time=self.time - self.state.phase_start,
            step=0 if self.sim is None else int(self.sim.step),
            steps_per_s=sps,
            grain_steps_per_s=sps * self.n,
            n_grains=self.n,
            n_target=self.scenario.grains.n,
            n_through=n_through,
            n_cycled=n_cycled,
            flow_rate=rate,
            ke_per_grain=self.ke_per_grain(),
            eta_s=eta,
            message=message,
        )

    def _report(self, wall: float, steps: int, remaining_sim: float | None, message: str = "") -> None:
        if self.progress is None:
            return
        eta = None
        if remaining_sim is not None and wall > 0 and steps > 0:
            eta = remaining_sim / (steps * self.scenario.numerics.dt / wall)
        self.progress(self._progress(wall, steps, eta, message))

    def _enter(self, phase: str) -> None:
        if self.sim is not None and self.state.started == self.state.phase:
            self._fire("end")
        self.state.phase = phase
        self.state.phase_start = self.time
        self.state.phase_start_step = 0 if self.sim is None else int(self.sim.step)
        self._start_phase()

    # ---- checkpoints ----------------------------------------------------------------------

    def _state_arrays(self) -> dict[str, Any]:
        arrays: dict[str, Any] = {}
        if self._u0 is not None:
            arrays["u0"] = self._u0
        arrays["samples"] = np.asarray(self._samples, dtype=np.float64).reshape(-1, 4)
        arrays["funnel"] = np.asarray(self._funnel, dtype=np.float64).reshape(-1, 4)
        if self._tracer is not None:
            arrays["tracer"] = self._tracer
        return arrays

    def _protocol_dict(self) -> dict[str, Any]:
        self.state.rng = dict(self.rng.bit_generator.state)
        return {"state": asdict(self.state)}

    def checkpoint(self, path: str | Path | None = None) -> Path | None:
        """Write a checkpoint now (to ``path``, or the next in the run's series)."""
        if self.sim is None:
            return None
        snap = self.sim.snapshot()
        self.state.last_ckpt_time = self.time
        toml = self.scenario.to_toml()
        if path is not None:
            from hopperflow.checkpoint import save

            out: Path | None = save(path, snap, toml, self._protocol_dict(), self._state_arrays())
        elif self._ckpts is None:
            out = None
        else:
            out = self._ckpts.write(snap, toml, self._protocol_dict(), self._state_arrays())
        st = RunState(self, "checkpoint")
        for obs in self._attached:
            obs.on_checkpoint(st, out)
        return out

    def _maybe_checkpoint(self) -> None:
        iv = self.scenario.output.checkpoint_interval
        if iv > 0 and self.time - self.state.last_ckpt_time >= iv - 1e-9:
            self.checkpoint()

    def save_packing(self, path: str | Path) -> Path:
        """Save the settled packing (after :meth:`settle`, before :meth:`open`) for reuse."""
        if self.state.phase != "open":
            raise _error(f"save_packing: the run is in phase {self.state.phase!r}; settle it first")
        out = self.checkpoint(path)
        assert out is not None
        return out

    # ---- phases ---------------------------------------------------------------------------

    def pour(self) -> PourResult:
        """Insert the scenario's N grains by batches into the closed hopper (see the module doc)."""
        sc = self.scenario
        g, gr, p = sc.geometry, sc.grains, sc.protocol
        if self.state.phase != "pour":
            raise _error(f"pour: the run is in phase {self.state.phase!r}")
        d_max = gr.diameter * (1 + gr.polydispersity)
        z_hi = g.height - 1.0 * gr.diameter - 0.5 * d_max
        batch_max = max(1, round(p.pour_rate * p.pour_interval))
        stuck = 0
        while self.state.n_inserted < gr.n or self.state.pending_end is not None:
            remaining = gr.n - self.state.n_inserted
            inserted = 0
            resumed_chunk = self.state.pending_end is not None
            if not resumed_chunk:  # else: finish the chunk a checkpoint was written in
                if self.sim is None:
                    xs, rs, speed = np.zeros((0, 3)), np.zeros(0), np.zeros(0)
                else:
                    xs = np.asarray(self.sim.get("x"))
                    rs = np.asarray(self.sim.get("radius"))
                    speed = np.linalg.norm(np.asarray(self.sim.get("v")), axis=1)
                # The pile: grains at rest (falling ones move at >= pour_speed or faster).
                resting = speed < 0.5 * max(p.pour_speed, 1.0)
                z_pile = float(xs[resting, 2].max()) if np.any(resting) else -math.inf
                z_top = float(xs[:, 2].max()) if xs.shape[0] else -math.inf
                z_lo = max(g.height - p.pour_band, z_pile + d_max + 0.01)
                if z_hi - z_lo >= 0.25 * gr.diameter:
                    band = Band(g.radius, z_lo, z_hi)
                    near = xs[:, 2] > z_lo - d_max
                    occupied = float(np.sum(4.0 / 3.0 * math.pi * rs[near] ** 3))
                    room = p.pour_fill * band.volume - occupied
                    k = min(remaining, batch_max, int(room / gr.mean_volume))
                    if k > 0:
                        diam = random_diameters(self.rng, k, gr.diameter, gr.polydispersity)
                        batch = insert_band(self.rng, band, diam, obstacles_x=xs[near], obstacles_r=rs[near])
                        inserted = len(batch)
                        if inserted:
                            self._insert(batch.x, batch.diameter)
                if inserted == 0:
                    stuck += 1
                    if stuck > max(20, round(60.0 / p.pour_interval)) and z_pile > g.height - p.pour_band:
                        raise _error(
                            f"pour: the pile reached the insertion band (top at z = {z_top:.1f} d) with "
                            f"{remaining} of grains.n = {gr.n} grains still to insert; the hopper is too short "
                            f"for this N (geometry.height = {g.height:g} d)"
                        )
                else:
                    stuck = 0
            steps, wall = self._advance(p.pour_interval)
            rate = min(batch_max, batch_max if resumed_chunk else max(inserted, 1)) / p.pour_interval
            self._report(wall, steps, (gr.n - self.state.n_inserted) / rate, f"batch of {inserted}")
            self._chunk_done()
        res = PourResult(
            n_inserted=self.state.n_inserted,
            batches=self.state.batches,
            duration=self.time - self.state.phase_start,
            wall_s=self.state.wall_s.get("pour", 0.0),
        )
        self.state.pour = asdict(res)
        self._enter("settle")
        return res

    def _insert(self, x: FloatArray, diameter: FloatArray) -> None:
        sc = self.scenario
        n = x.shape[0]
        ids = np.arange(self.state.next_id, self.state.next_id + n, dtype=np.uint64)
        v = np.zeros((n, 3))
        v[:, 2] = -sc.protocol.pour_speed
        radius = 0.5 * diameter
        mass = sc.grains.density * math.pi / 6.0 * diameter**3
        if self.sim is None:
            self.sim = build_simulation(sc, ids, x, v, np.zeros((n, 3)), radius, mass, threads=self.threads)
            self._add_wall(_hopper_op(sc, sc.geometry.r_f_pour), "hopper_id")
            self._add_wall(_plate_op(sc), "plate_id")
        else:
            extend(self.sim, ids, x, v, radius, mass)
        self.state.next_id += n
        self.state.n_inserted += n
        self.state.batches += 1

    def settle(self) -> SettleResult:
        """Run until the kinetic energy per grain is below ``protocol.settle_ke``."""
        p = self.scenario.protocol
        if self.state.phase != "settle":
            raise _error(f"settle: the run is in phase {self.state.phase!r}")
        ke = self.ke_per_grain()
        settled = ke < p.settle_ke and self.sim.step > 0 and self.state.pending_end is None
        while self.state.pending_end is not None or (
            not settled and self.time - self.state.phase_start < p.settle_max_time - 1e-9
        ):
            steps, wall = self._advance(p.settle_interval)
            ke = self.ke_per_grain()
            settled = ke < p.settle_ke
            eta = None
            prev = self.state.prev_ke
            if prev is not None and 0 < ke < prev:
                decay = math.log(prev / ke) / p.settle_interval
                eta = math.log(ke / p.settle_ke) / decay
            left = p.settle_max_time - (self.time - self.state.phase_start)
            self.state.prev_ke = ke
            self._report(wall, steps, max(0.0, min(left, eta if eta is not None else left)))
            self._chunk_done()
        res = SettleResult(
            settled=settled,
            ke_per_grain=ke,
            duration=self.time - self.state.phase_start,
            wall_s=self.state.wall_s.get("settle", 0.0),
        )
        if not settled:
            self._say(
                f"not settled after protocol.settle_max_time = {p.settle_max_time:g} tau "
                f"(KE per grain {ke:.2e} >= protocol.settle_ke = {p.settle_ke:g}); opening anyway"
            )
        self.state.settle = asdict(res)
        self._enter("open")
        return res

    def open(self, r_f: float | None = None) -> None:
        """Remove the plate and widen the aperture to ``r_f`` (default: ``geometry.r_f``)."""
        sc = self.scenario
        if self.state.phase != "open":
            raise _error(f"open: the run is in phase {self.state.phase!r}")
        r = sc.geometry.r_f if r_f is None else float(r_f)
        if not (sc.geometry.r_f_pour <= r <= sc.geometry.radius):
            raise ScenarioError(
                "geometry.r_f",
                r,
                f"must be in [geometry.r_f_pour = {sc.geometry.r_f_pour:g},"
                f" geometry.radius = {sc.geometry.radius:g}] d",
            )
        if r != sc.geometry.r_f:
            self.scenario = sc = sc.updated({"geometry.r_f": r})
        self._remove_wall("plate_id")
        self._remove_wall("hopper_id")
        self._add_wall(_hopper_op(sc, r), "hopper_id")
        self.state.r_f = r
        self.state.open_time = self.time
        self.state.last_passage = None
        self.state.criterion_time = None
        self.state.events = {}
        self._u0 = np.asarray(self.sim.get("x_unwrapped"))[:, 2].copy()
        self._mass = np.asarray(self.sim.get("mass"))
        self._samples = [(0.0, 0, 0, 0.0)]
        self._funnel = [(0.0, *self._funnel_stats())]
        self.state.tracer_tagged = False
        self._tracer = None
        if sc.output.tracer_time <= 0:
            self._tag_tracers()
        self._enter("flow")
        if self.folder is not None:
            self._write_flow_csv(header_only=True)

    def tracer(self) -> NDArray[np.int8]:
        """Per grain (id order), 1 for the tracer grains: those in the band
        :func:`tracer_band` (``output.tracer_z_lo`` .. ``tracer_z_hi``) at ``output.tracer_time``
        after the opening. All 0 before they are tagged."""
        if self._tracer is not None:
            return self._tracer
        return np.zeros(self.n, dtype=np.int8)

    def _tag_tracers(self) -> None:
        lo, hi = tracer_band(self.scenario)
        h = self.scenario.geometry.height
        z = np.mod(np.asarray(self.sim.get("x_unwrapped"))[:, 2], h)
        self._tracer = ((z >= lo) & (z < hi)).astype(np.int8)
        self.state.tracer_tagged = True

    def _passages(self) -> FloatArray | None:
        """Per grain (id order) passages through the aperture since the opening (None before)."""
        if self._u0 is None or self.sim is None:
            return None
        zc = -self.scenario.grains.diameter * (1 + self.scenario.grains.polydispersity)
        u = np.asarray(self.sim.get("x_unwrapped"))[:, 2]
        return passages(self._u0, u, zc, self.scenario.geometry.height)

    def _count(self) -> tuple[int, int, float]:
        """(passages, grains through at least once, mass through) since the opening."""
        assert self._u0 is not None and self._mass is not None
        passes = self._passages()
        assert passes is not None
        return int(passes.sum()), int(np.count_nonzero(passes >= 1)), float((passes * self._mass).sum())

    def _count_at(self, t: float) -> tuple[float, float]:
        """(passages, mass) at time t since the opening, interpolated between samples."""
        s = self._samples
        k = bisect.bisect_right(s, t, key=lambda q: q[0])
        if k == 0:
            return float(s[0][1]), s[0][3]
        if k >= len(s):
            return float(s[-1][1]), s[-1][3]
        (t0, n0, _, m0), (t1, n1, _, m1) = s[k - 1], s[k]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        return n0 + f * (n1 - n0), m0 + f * (m1 - m0)

    def _windows(self) -> list[float] | None:
        """Rates of the last ``steady_windows`` windows [grains/tau], newest first, or None."""
        p = self.scenario.protocol
        t = self._samples[-1][0]
        w = p.steady_window
        # The first window after the opening (the start-up transient) is never one of them.
        if t < (p.steady_windows + 1) * w - 1e-9:
            return None
        return [
            (self._count_at(t - k * w)[0] - self._count_at(t - (k + 1) * w)[0]) / w
            for k in range(p.steady_windows)
        ]

    def _steady(self) -> bool:
        rates = self._windows()
        if rates is None:
            return False
        mean = sum(rates) / len(rates)
        p = self.scenario.protocol
        if mean * p.steady_window < STEADY_MIN_COUNT:
            return False
        tol = max(p.steady_tolerance, 2.0 / math.sqrt(mean * p.steady_window))
        return all(abs(r - mean) <= tol * mean for r in rates)

    def _funnel_stats(self) -> tuple[float, float, float]:
        """(grains in the funnel 0 <= z < z_f, contacts per funnel grain, mean normal force of the
        grain-grain contacts whose contact point is in the funnel [mg]) now."""
        g = self.scenario.geometry
        z = np.mod(np.asarray(self.sim.get("x"))[:, 2], g.height)
        n = int(np.count_nonzero(z < g.z_f))
        c = self.sim.contacts()
        zc = np.mod(np.asarray(c["position"]).reshape(-1, 3)[:, 2], g.height)
        inside = zc < g.z_f
        nc = int(np.count_nonzero(inside))
        f = float(np.mean(np.asarray(c["fnorm"])[inside])) if nc else 0.0
        return float(n), (2.0 * nc / n if n else 0.0), f

    def _stationary(self) -> bool:
        """The "stationary" criterion (see the module doc): steady, and the funnel's grain count,
        contacts per grain and mean contact force stationary over the same windows."""
        if not self._steady():
            return False
        p = self.scenario.protocol
        w = p.steady_window
        t = self._samples[-1][0]
        arr = np.asarray(self._funnel, dtype=np.float64).reshape(-1, 4)
        for col in (1, 2, 3):
            means, ses = [], []
            for k in range(p.steady_windows):
                lo, hi = t - (k + 1) * w, t - k * w
                vals = arr[(arr[:, 0] > lo + 1e-9) & (arr[:, 0] <= hi + 1e-9), col]
                if len(vals) < 2:
                    return False
                means.append(float(vals.mean()))
                ses.append(float(vals.std(ddof=1)) / math.sqrt(len(vals)))
            mean = sum(means) / len(means)
            if not mean > 0:
                return False
            allowed = max(p.steady_tolerance * mean, 2.0 * math.sqrt(2.0) * max(ses))
            if max(means) - min(means) > allowed:
                return False
        return True

    def _recent_rate(self) -> float | None:
        if len(self._samples) < 2:
            return None
        t = self._samples[-1][0]
        span = min(t, self.scenario.protocol.steady_window)
        if span <= 0:
            return None
        return (self._samples[-1][1] - self._count_at(t - span)[0]) / span

    def flow(self) -> FlowResult:
        """Flow until the criterion (plus ``measure_time``), ``run_time``, or a jam."""
        sc = self.scenario
        p = sc.protocol
        if self.state.phase == "open":
            self.open()
        if self.state.phase != "flow":
            raise _error(f"flow: the run is in phase {self.state.phase!r}")
        assert self.state.open_time is not None
        t_open = self.state.open_time
        n_total = self.n
        stop = ""
        while True:
            dt_chunk = 0.0
            if self.state.pending_end is None:  # else: finish the chunk a checkpoint was written in
                elapsed = self.time - t_open
                # stop conditions checked on the current sample
                last = self.state.last_passage
                since = elapsed - (last if last is not None else 0.0)
                if since >= p.jam_window - 1e-9:
                    stop = "jammed"
                    break
                ct = self.state.criterion_time
                if ct is not None and elapsed >= ct + p.measure_time - 1e-9:
                    stop = "criterion"
                    break
                if elapsed >= p.run_time - 1e-9:
                    stop = "run_time"
                    break
                dt_chunk = min(p.sample_interval, p.run_time - elapsed)
            steps, wall = self._advance(dt_chunk)
            n_through, n_cycled, m_through = self._count()
            t = self.time - t_open
            if n_through > self._samples[-1][1]:
                self.state.last_passage = t
            self._samples.append((t, n_through, n_cycled, m_through))
            self._funnel.append((t, *self._funnel_stats()))
            if not self.state.tracer_tagged and t >= sc.output.tracer_time - 1e-9:
                self._tag_tracers()
            met = False
            ev = self.state.events
            if len(ev) < len(CRITERIA):
                met_c = n_cycled >= n_total
                met_s = self._steady()
                now = {"cycled": met_c, "steady": met_s, "both": met_c and met_s}
                now["stationary"] = met_s and "stationary" not in ev and self._stationary()
                for name in CRITERIA:
                    if now[name] and name not in ev:
                        ev[name] = t
            if self.state.criterion_time is None and p.flow_criterion in ev:
                met = True
                self.state.criterion_time = t
                self._say(f"flow criterion {p.flow_criterion!r} met at {t:.2f} tau after the opening")
            self._report(wall, steps, self._flow_remaining(t, n_through, n_cycled, n_total))
            if self.folder is not None:
                self._write_flow_csv()
            if met:
                self._fire("criterion")
            self._chunk_done()
        res = self._flow_result(stop)
        self.state.flow = {k: v for k, v in asdict(res).items()}
        self._enter("done")
        if self.folder is not None:
            self.checkpoint()
        return res

    def _flow_remaining(self, t: float, n_through: int, n_cycled: int, n_total: int) -> float | None:
        p = self.scenario.protocol
        left = p.run_time - t
        if self.state.criterion_time is not None:
            return max(0.0, min(left, self.state.criterion_time + p.measure_time - t))
        rate = self._recent_rate()
        need = 0.0
        if p.flow_criterion in ("cycled", "both"):
            if rate is None or rate <= 0:
                return left
            # plug-flow estimate (N passages), then the rate at which grains newly cycle
            need = max(need, (n_total - min(n_through, n_total)) / rate)
            span = min(t, p.steady_window)
            k = bisect.bisect_right(self._samples, t - span, key=lambda q: q[0])
            earlier = self._samples[max(0, k - 1)]
            new_rate = (n_cycled - earlier[2]) / max(t - earlier[0], 1e-12)
            if n_through >= n_total and new_rate > 0:
                need = max(need, (n_total - n_cycled) / new_rate)
        if p.flow_criterion in ("steady", "both", "stationary"):
            need = max(need, (p.steady_windows + 1) * p.steady_window - t)
        return max(0.0, min(left, need + p.measure_time))

    def _flow_result(self, stop: str) -> FlowResult:
        p = self.scenario.protocol
        assert self.state.open_time is not None
        t_end = self._samples[-1][0]
        n_through, n_cycled = self._samples[-1][1], self._samples[-1][2]
        ct = self.state.criterion_time
        if stop == "jammed":
            jt = self.state.last_passage if self.state.last_passage is not None else 0.0
            a, b = 0.0, jt
        elif ct is not None and p.measure_time > 0:
            a, b = ct, t_end
        else:
            b = t_end
            a = max(0.0, b - p.steady_windows * p.steady_window)
        if b > a:
            n_a, m_a = self._count_at(a)
            n_b, m_b = self._count_at(b)
            rate, mrate = (n_b - n_a) / (b - a), (m_b - m_a) / (b - a)
        else:
            rate, mrate = 0.0, 0.0
        return FlowResult(
            r_f=float(self.state.r_f if self.state.r_f is not None else self.scenario.geometry.r_f),
            criterion=p.flow_criterion,
            criterion_met=ct is not None,
            criterion_time=ct,
            jammed=stop == "jammed",
            jam_time=(self.state.last_passage or 0.0) if stop == "jammed" else None,
            stop_reason=stop,
            n_through=n_through,
            n_cycled=n_cycled,
            flow_rate=rate,
            mass_flow_rate=mrate,
            rate_interval=(a, b),
            duration=t_end,
            wall_s=self.state.wall_s.get("flow", 0.0),
            events=dict(self.state.events),
            cpu_s=self.state.cpu_s.get("flow", 0.0),
            threads=int(self.sim.threads),
        )

    def _write_flow_csv(self, header_only: bool = False) -> None:
        """Append the newest sample to flow.csv; write it anew with every sample when it is new,
        at the opening (``header_only``: the header and the opening's sample) and at the first
        write of a resumed run (so the rows written after its checkpoint go)."""
        assert self.folder is not None
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / "flow.csv"
        rows = self._samples[-1:]
        with naming(path):
            if header_only or not path.exists() or self._csv_fresh:
                self._csv_fresh = False
                with open(path, "w", newline="") as f:
                    csv.writer(f).writerow(["t_since_open", "n_through", "n_cycled", "mass_through"])
                rows = self._samples
            with open(path, "a", newline="") as f:
                w = csv.writer(f)
                for t, n, c, m in rows:
                    w.writerow([f"{t:.6g}", n, c, f"{m:.6g}"])

    # ---- everything -----------------------------------------------------------------------

    def run(self, phases: Iterable[str] = ("pour", "settle", "open", "flow")) -> RunResult:
        """Run the remaining phases among ``phases`` in order; writes the output folder."""
        try:
            return self._run(list(phases))
        finally:
            self._detach()

    def _run(self, wanted: list[str]) -> RunResult:
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.scenario.write_toml(self.folder / "scenario.toml")
        pr = sr = fr = None
        if self.state.phase == "pour" and "pour" in wanted:
            pr = self.pour()
            self.checkpoint()
        if self.state.phase == "settle" and "settle" in wanted:
            sr = self.settle()
            self.checkpoint()
        if self.state.phase == "open" and "open" in wanted:
            self.open()
        if self.state.phase == "flow" and "flow" in wanted:
            fr = self.flow()
        if pr is None and self.state.pour:
            pr = PourResult(**self.state.pour)
        if sr is None and self.state.settle:
            sr = SettleResult(**self.state.settle)
        if fr is None and self.state.flow:
            fl = dict(self.state.flow)
            fl["rate_interval"] = tuple(fl["rate_interval"])
            fr = FlowResult(**fl)
        result = RunResult(pour=pr, settle=sr, flow=fr, folder=self.folder)
        if self.folder is not None:
            out = {
                "scenario": self.scenario.name,
                "phase": self.state.phase,
                "time": self.time,
                "pour": None if pr is None else asdict(pr),
                "settle": None if sr is None else asdict(sr),
                "flow": None if fr is None else asdict(fr),
                "derived": self.scenario.derived().as_dict(),
            }
            result_path = self.folder / "result.json"
            with naming(result_path):
                result_path.write_text(json.dumps(out, indent=2) + "\n")
        return result


# ---- packings and sweeps ----------------------------------------------------------------------


def prepare_packing(
    scenario: Scenario,
    folder: str | Path,
    *,
    progress: ProgressCallback | None = None,
    threads: int | None = None,
    observers: Iterable[Observer] = (),
    run_folder: str | Path | None = None,
) -> Path:
    """The settled packing of this scenario, poured once: ``folder/packing-<key>.h5`` is reused
    when it exists and is sound (``key`` = :func:`packing_key`), else made (in ``run_folder``,
    default ``folder/packing-run``) and saved."""
    folder = Path(folder)
    path = folder / f"packing-{packing_key(scenario)}.h5"
    if path.exists():
        try:
            load_any(path)
            return path
        except Exception as e:  # a bad cache is remade
            if progress is not None:
                progress(_note("pour", f"remaking {path}: {e}", scenario.grains.n))
    run = HopperRun.new(
        scenario,
        progress=progress,
        folder=folder / "packing-run" if run_folder is None else Path(run_folder),
        threads=threads,
        observers=observers,
    )
    try:
        if run.state.phase == "pour":
            run.pour()
        if run.state.phase == "settle":
            run.settle()
        return run.save_packing(path)
    finally:
        run.close()


def sweep(
    scenario: Scenario,
    r_f_values: Sequence[float],
    *,
    folder: str | Path | None = None,
    progress: ProgressCallback | None = None,
    threads: int | None = None,
    observers: Iterable[Observer] = (),
) -> list[FlowResult]:
    """Flow the same settled packing through each aperture radius in turn (pours once).
    Each run writes to ``folder/r_f-<value>/``; the packing is cached in ``folder``."""
    base = Path(folder if folder is not None else scenario.output.folder)
    observers = list(observers)
    packing = prepare_packing(scenario, base, progress=progress, threads=threads)
    results = []
    for r in r_f_values:
        sc = scenario.updated({"geometry.r_f": float(r)})
        run = HopperRun.from_packing(
            sc, packing, progress=progress, folder=base / f"r_f-{r:g}", threads=threads, observers=observers
        )
        res = run.run()
        assert res.flow is not None
        results.append(res.flow)
    return results
