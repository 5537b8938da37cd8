"""What a run calls while it runs: triggers, observers and the run state they see."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.protocol.results import PHASES, FloatArray, FlowResult
from hopperflow.scenario import Scenario

if TYPE_CHECKING:  # the run holds its state; the state names the run only in its types
    from hopperflow.protocol.run import HopperRun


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
