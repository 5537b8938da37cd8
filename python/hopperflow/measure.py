"""Measurements taken on the fly during a hopper run: observers of :mod:`hopperflow.protocol`.

Each measurement is a :class:`hopperflow.protocol.Observer` that samples the engine during the
flow phase, over a measurement :class:`Window` (by default from the moment the flow criterion
is met, the paper's "after the system has cycled particles through at least once and is in a
steady state", to the end of the run), in a :class:`Region` (by default the funnel, the
paper's region of interest), and writes ``<run folder>/measure/<name>.npz``:

==================  =============================================================================
``forces``          :class:`ForceSampler`: every grain-grain contact (normal force ``fnorm``, its
                    position) every ``interval`` tau, for P(f), and P(f) over time
``impulses``        :class:`ImpulseRecorder`: every contact that ends, with its impulse (the time
                    integral of the normal force over its lifetime), start and end step, where it
                    ended, pair or wall, for P(i)
``collisions``      :class:`CollisionRecorder`: per grain, the engine's count of contacts begun and
                    the position, every ``window`` tau, for the most rapidly colliding grains
``intervals``       :class:`IntervalRecorder`: a histogram, on logarithmic bins, of the steps between
                    successive collisions of a grain, for P(tau_c), in and out of the region
``profile``         :class:`VelocityProfile`: sums of v_z, v_z^2 and counts in (z, r) bins per frame,
                    for v_z(r) at heights z (Fig. 2)
``tracers``         :class:`TracerRecorder`: positions of the protocol's tracer grains (the band of
                    ``hopperflow.protocol.tracer_band``) at chosen times after the opening (Fig. 1)
==================  =============================================================================

Data are kept as *chunks*, one per call, each labelled with the step at which it was taken.
After every checkpoint the chunks so far go to ``measure/<name>.partial.npz``, and a window's
end writes them all to ``measure/<name>.npz``; a run resumed from a checkpoint reloads them
from the one or the other and drops those taken after the checkpoint's step (which the resumed
run takes again, bitwise), so a resumed measurement equals an uninterrupted one, whether its
window was still open at the checkpoint or had already ended. The
engine's buffers (ended contacts, collision intervals) are drained at every checkpoint, so that
chunk boundaries fall on checkpoint steps. Observers never change the dynamics: they only
switch the engine's recording on and off and read from it.

Read the files with :func:`load` (or :func:`hopperflow.analysis.load_run`); each holds the
concatenated chunk arrays (named in ``row_keys``), ``chunk_step`` and ``chunk_len`` (rows per
chunk), and scalars:
``window_start_step``, ``window_start_time``, ``window_end_step``, ``window_end_time``
(absolute times), ``open_time``, ``dt``, ``height``, ``region`` (z_lo, z_hi, r_max) and the
measurement's own settings.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.protocol import Observer, RunState, Trigger
from hopperflow.scenario import Scenario

__all__ = [
    "WINDOWED",
    "CollisionRecorder",
    "ForceSampler",
    "ImpulseRecorder",
    "IntervalRecorder",
    "Measurement",
    "Region",
    "TracerRecorder",
    "VelocityProfile",
    "Window",
    "funnel",
    "interval_edges",
    "load",
    "paper_measurements",
    "prime",
    "profile_levels",
]

FloatArray = NDArray[np.float64]
ArrayLikeOrScalar = Any


# ---- where and when ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Region:
    """Heights z_lo <= z < z_hi (wrapped into the periodic box) and, optionally, distances from
    the axis r < r_max [d]."""

    z_lo: float
    z_hi: float
    r_max: float | None = None

    def contains(self, x: FloatArray, height: float) -> NDArray[np.bool_]:
        z = np.mod(x[:, 2], height)
        inside: NDArray[np.bool_] = (z >= self.z_lo) & (z < self.z_hi)
        if self.r_max is not None:
            inside &= np.hypot(x[:, 0], x[:, 1]) < self.r_max
        return inside

    def as_array(self) -> FloatArray:
        return np.array([self.z_lo, self.z_hi, math.inf if self.r_max is None else self.r_max])


def funnel(sc: Scenario) -> Region:
    """The funnel (cone) of the hopper: 0 <= z < z_f."""
    return Region(0.0, float(sc.geometry.z_f))


@dataclass(frozen=True)
class Window:
    """When a measurement runs, within the flow phase.

    It begins at the first call at or after the earliest of: the moment the flow criterion is
    met (``at_criterion``), the moment the flow criterion named ``at_event`` is met (one of
    :data:`hopperflow.protocol.CRITERIA`, whether or not the run uses it), ``start_after`` tau
    after the opening (when given). It lasts ``duration`` tau (None: to the end of the flow
    phase)."""

    at_criterion: bool = True
    start_after: float | None = None
    duration: float | None = None
    at_event: str | None = None

    def start_time(self, state: RunState) -> float | None:
        """Absolute time at which the window begins (None: not known yet)."""
        cands = []
        if self.at_criterion and state.measure_start is not None:
            cands.append(float(state.measure_start))
        if self.at_event is not None and state.open_time is not None:
            t_ev = state.events.get(self.at_event)
            if t_ev is not None:
                cands.append(float(state.open_time) + t_ev)
        if self.start_after is not None and state.open_time is not None:
            cands.append(float(state.open_time) + self.start_after)
        return min(cands) if cands else None


def profile_levels(sc: Scenario) -> FloatArray:
    """Heights of the velocity profiles: the paper's z = 10 d, 15 d, ... 130 d (z_f = 50 d, pile
    top 144.5 d) scaled to the geometry: from z_f / 5 in steps of z_f / 10 up to the same fraction
    (130 / 144.5) of the expected pile top."""
    z_f = sc.geometry.z_f
    top = sc.derived().pile_height
    step = z_f / 10.0
    hi = top * 130.0 / 144.5
    levels: FloatArray = np.arange(z_f / 5.0, hi + 0.01 * step, step)
    return levels


def interval_edges(max_steps: float = 1e9, per_decade: int = 20) -> FloatArray:
    """Edges, in steps, of the logarithmic bins of :class:`IntervalRecorder`: from 1 step."""
    n = round(math.log10(max_steps) * per_decade)
    out: FloatArray = np.logspace(0.0, math.log10(max_steps), n + 1)
    return out


# ---- the base class ---------------------------------------------------------------------------


class Measurement(Observer):
    """An observer that measures over a :class:`Window` of the flow phase, keeps its data as
    chunks labelled by step, and survives checkpoints and resumes (see the module doc).

    Subclasses implement :meth:`sample` (called at ``begin`` and every ``interval``; append with
    :meth:`add`) and optionally :meth:`begin_engine` / :meth:`end_engine` (switch engine
    recording on and off) and :meth:`drain` (empty the engine's buffers into chunks)."""

    def __init__(
        self,
        name: str,
        interval: float,
        window: Window | None = None,
        region: Region | None = None,
    ) -> None:
        super().__init__(
            trigger=Trigger(every_time=interval, phases=("flow",), at_start=True, at_end=True, at_criterion=True),
            name=name,
        )
        self.interval = float(interval)
        self.window = window or Window()
        self.region = region
        self.chunks: list[tuple[int, dict[str, NDArray[Any]]]] = []
        self.begin_step: int | None = None
        self.begin_time: float | None = None
        self.end_step: int | None = None
        self.end_time: float | None = None
        self.open_time: float | None = None
        self.folder: Path | None = None
        self.height = 0.0
        self.dt = 0.0
        self._region_set = region is not None
        self._attached_to: int | None = None

    # -- to override --
    def settings(self) -> dict[str, Any]:
        """Settings stored with the data (scalars or arrays)."""
        return {}

    def sample(self, sim: Any, state: RunState) -> None:
        """Take one sample (append chunks with :meth:`add`)."""

    def begin_engine(self, sim: Any) -> None:
        """Switch engine recording on (at the window's beginning and after a resume inside it)."""

    def end_engine(self, sim: Any) -> None:
        """Switch engine recording off."""

    def drain(self, sim: Any, state: RunState) -> None:
        """Move what the engine buffered into chunks (before each checkpoint and at the end)."""

    def restore(self, data: dict[str, NDArray[Any]]) -> None:
        """After a resume: take back what :meth:`settings` saved besides the chunks."""

    # -- machinery --
    @property
    def active(self) -> bool:
        return self.begin_step is not None and self.end_step is None

    @property
    def finished(self) -> bool:
        return self.end_step is not None

    def add(self, step: int, **arrays: ArrayLikeOrScalar) -> None:
        """Append one chunk of rows (every array has the same first dimension)."""
        self.chunks.append((int(step), {k: np.asarray(v) for k, v in arrays.items()}))

    def _setup(self, state: RunState) -> None:
        sc = state.scenario
        self.height = float(sc.geometry.height)
        self.dt = float(sc.numerics.dt)
        if not self._region_set:
            self.region = funnel(sc)
        if state.folder is not None:
            self.folder = Path(state.folder) / "measure"

    def __call__(self, sim: Any, state: RunState) -> None:
        if self.finished or state.phase != "flow":
            return
        if self.open_time is None:
            self.open_time = state.open_time
        eps = 0.5 * self.dt
        if self.begin_step is None:
            t0 = self.window.start_time(state)
            if t0 is None or state.time < t0 - eps:
                if state.event == "end":
                    self._finish(sim, state)
                return
            self.begin_step, self.begin_time = int(state.step), float(state.time)
            self.begin_engine(sim)
            self.sample(sim, state)
            if state.event != "end":
                return
        assert self.begin_time is not None
        done = state.event == "end" or (
            self.window.duration is not None and state.time >= self.begin_time + self.window.duration - eps
        )
        if state.event in ("step", "end") and int(state.step) > (self.chunks[-1][0] if self.chunks else -1):
            self.sample(sim, state)
        if done:
            self._finish(sim, state)

    def _finish(self, sim: Any, state: RunState) -> None:
        if self.active:
            self.drain(sim, state)
            self.end_engine(sim)
        self.end_step, self.end_time = int(state.step), float(state.time)
        self.write()
        if self.folder is not None:
            part = self.folder / f"{self.name}.partial.npz"
            if part.exists():
                part.unlink()

    def arrays(self) -> dict[str, NDArray[Any]]:
        """Everything as one dict of arrays (what the file holds)."""
        out: dict[str, NDArray[Any]] = {}
        keys: list[str] = []
        for _, c in self.chunks:
            for k in c:
                if k not in keys:
                    keys.append(k)
        for k in keys:
            parts = [c[k] for _, c in self.chunks if k in c]
            out[k] = np.concatenate(parts) if parts else np.zeros(0)
        out["row_keys"] = np.array(keys, dtype=str)
        out["chunk_step"] = np.array([s for s, _ in self.chunks], dtype=np.int64)
        out["chunk_len"] = np.array(
            [len(next(iter(c.values()))) if c else 0 for _, c in self.chunks], dtype=np.int64
        )
        nan = math.nan
        out["window_start_step"] = np.asarray(-1 if self.begin_step is None else self.begin_step, dtype=np.int64)
        out["window_start_time"] = np.asarray(nan if self.begin_time is None else self.begin_time, dtype=np.float64)
        out["window_end_step"] = np.asarray(-1 if self.end_step is None else self.end_step, dtype=np.int64)
        out["window_end_time"] = np.asarray(nan if self.end_time is None else self.end_time, dtype=np.float64)
        out["open_time"] = np.asarray(nan if self.open_time is None else self.open_time, dtype=np.float64)
        out["dt"] = np.asarray(self.dt, dtype=np.float64)
        out["height"] = np.asarray(self.height, dtype=np.float64)
        if self.region is not None:
            out["region"] = self.region.as_array()
        for k, v in self.settings().items():
            out[k] = np.asarray(v)
        return out

    def write(self, partial: bool = False) -> Path | None:
        if self.folder is None:
            return None
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{self.name}{'.partial' if partial else ''}.npz"
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.npz")
        arrays: dict[str, Any] = dict(self.arrays())
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
        return path

    # -- observer hooks --
    def attach(self, state: RunState) -> None:
        key = id(state.run)
        if self._attached_to == key:  # already attached (by :func:`prime`)
            return
        self._attached_to = key
        self._setup(state)
        if self.folder is None:
            return
        # A resumed run: keep what was taken up to the checkpoint's step, from the partial file
        # of a window still open at the last checkpoint, else from the file of one that ended
        # (at or before the checkpoint: it stays finished; after it: it goes on from there).
        part = self.folder / f"{self.name}.partial.npz"
        final = self.folder / f"{self.name}.npz"
        src = part if part.exists() else final
        if not src.exists():
            return
        step = int(state.step)
        with np.load(src, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        begin = int(data["window_start_step"])
        if begin < 0 or begin > step:
            return
        end = int(data["window_end_step"]) if src == final else -1
        self.begin_step, self.begin_time = begin, float(data["window_start_time"])
        ot = float(data["open_time"])
        self.open_time = None if math.isnan(ot) else ot
        lens = data["chunk_len"].astype(np.int64)
        steps = data["chunk_step"].astype(np.int64)
        offs = np.concatenate([[0], np.cumsum(lens)])
        row_keys = [str(k) for k in data["row_keys"]]
        for i, s in enumerate(steps.tolist()):
            if s > step:
                break
            self.chunks.append((s, {k: data[k][offs[i] : offs[i + 1]] for k in row_keys}))
        self.restore(data)
        if 0 <= end <= step:
            self.end_step, self.end_time = end, float(data["window_end_time"])
        elif state.sim is not None and state.phase == "flow":
            self.begin_engine(state.sim)

    def on_checkpoint(self, state: RunState, path: Path | None) -> None:
        if self.active and state.sim is not None:
            self.drain(state.sim, state)
        if self.begin_step is not None and not self.finished:
            self.write(partial=True)

    def detach(self, state: RunState) -> None:
        if self.active and state.sim is not None and state.phase == "done":
            self._finish(state.sim, state)




# ---- the measurements -------------------------------------------------------------------------


class ForceSampler(Measurement):
    """Grain-grain contacts in the region every ``interval``: normal force ``fnorm`` [mg],
    overlap, contact height ``z`` and distance from the axis ``r``, the frame (``frame``, and
    ``frame_time`` per contact, absolute) and per frame the number of contacts (``count`` in
    the chunks of ``frames``)."""

    def __init__(
        self, interval: float = 0.5, window: Window | None = None, region: Region | None = None, name: str = "forces"
    ) -> None:
        super().__init__(name, interval, window, region)
        self._frame = 0

    def sample(self, sim: Any, state: RunState) -> None:
        assert self.region is not None
        c = sim.contacts()
        pos = np.asarray(c["position"], dtype=np.float64).reshape(-1, 3)
        keep = self.region.contains(pos, self.height)
        frame = len(self.chunks)
        n = int(np.count_nonzero(keep))
        self.add(
            int(state.step),
            fnorm=np.asarray(c["fnorm"], dtype=np.float64)[keep].astype(np.float32),
            overlap=np.asarray(c["overlap"], dtype=np.float64)[keep].astype(np.float32),
            z=np.mod(pos[keep, 2], self.height).astype(np.float32),
            r=np.hypot(pos[keep, 0], pos[keep, 1]).astype(np.float32),
            frame=np.full(n, frame, dtype=np.int32),
            frame_time=np.full(n, float(state.time), dtype=np.float64),
        )

    def settings(self) -> dict[str, Any]:
        return {"interval": self.interval}


class ImpulseRecorder(Measurement):
    """Every contact that ends inside the region during the window: ``impulse`` (the time
    integral of its normal force over its whole lifetime [mg tau]), ``start_step`` and
    ``end_step``, where it ended (``z``, ``r``), ``is_wall``, ``id`` and ``partner``. Contacts
    that began before the window are complete (the engine integrates every contact from its
    start); those still open at the end are not included."""

    def __init__(
        self, interval: float = 1.0, window: Window | None = None, region: Region | None = None, name: str = "impulses"
    ) -> None:
        super().__init__(name, interval, window, region)

    def begin_engine(self, sim: Any) -> None:
        sim.set_record_ended(True)
        if self.begin_step is not None and not self.chunks:
            sim.take_ended()  # nothing before the window

    def end_engine(self, sim: Any) -> None:
        sim.set_record_ended(False)

    def sample(self, sim: Any, state: RunState) -> None:
        self.drain(sim, state)

    def drain(self, sim: Any, state: RunState) -> None:
        assert self.region is not None
        e = sim.take_ended()
        pos = np.asarray(e["position"], dtype=np.float64).reshape(-1, 3)
        end = np.asarray(e["end_step"], dtype=np.int64)
        keep = self.region.contains(pos, self.height)
        if self.begin_step is not None:
            keep &= end >= self.begin_step
        self.add(
            int(state.step),
            impulse=np.asarray(e["impulse"], dtype=np.float64)[keep],
            start_step=np.asarray(e["start_step"], dtype=np.int64)[keep],
            end_step=end[keep],
            z=np.mod(pos[keep, 2], self.height).astype(np.float32),
            r=np.hypot(pos[keep, 0], pos[keep, 1]).astype(np.float32),
            is_wall=np.asarray(e["is_wall"], dtype=bool)[keep],
            id=np.asarray(e["id"], dtype=np.int64)[keep],
            partner=np.asarray(e["partner"], dtype=np.int64)[keep],
        )

    def settings(self) -> dict[str, Any]:
        return {"interval": self.interval}


class CollisionRecorder(Measurement):
    """Every ``interval`` tau, per grain (id order): the engine's count of contacts begun so far
    (``collisions``, cumulative; the difference of two frames is the collisions in between) and
    its position ``x``. The most rapidly colliding grains of a frame interval are those with
    the largest difference (see :func:`hopperflow.analysis.subset_clustering_test`)."""

    def __init__(
        self, interval: float = 2.0, window: Window | None = None, region: Region | None = None, name: str = "collisions"
    ) -> None:
        super().__init__(name, interval, window, region)

    def sample(self, sim: Any, state: RunState) -> None:
        self.add(
            int(state.step),
            collisions=np.asarray(sim.get("collisions"), dtype=np.int64)[None, :],
            x=np.asarray(sim.get("x"), dtype=np.float32)[None, :, :],
            time=np.array([float(state.time)]),
        )

    def settings(self) -> dict[str, Any]:
        return {"interval": self.interval}


class IntervalRecorder(Measurement):
    """Steps between successive collisions (contacts begun) of each grain, histogrammed on the
    logarithmic bins of :func:`interval_edges` at every drain: ``inside`` (the grain is in the
    region at the drain, within ``interval`` of the collision) and ``outside``, one row per
    drain; ``edges`` in steps. P(tau_c) is their sum over rows, with tau_c = steps * dt."""

    def __init__(
        self,
        interval: float = 0.5,
        window: Window | None = None,
        region: Region | None = None,
        name: str = "intervals",
        edges: FloatArray | None = None,
    ) -> None:
        super().__init__(name, interval, window, region)
        self.edges = interval_edges() if edges is None else np.asarray(edges, dtype=np.float64)

    def begin_engine(self, sim: Any) -> None:
        sim.set_record_intervals(True)
        if self.begin_step is not None and not self.chunks:
            sim.take_intervals()

    def end_engine(self, sim: Any) -> None:
        sim.set_record_intervals(False)

    def sample(self, sim: Any, state: RunState) -> None:
        self.drain(sim, state)

    def drain(self, sim: Any, state: RunState) -> None:
        assert self.region is not None
        iv = sim.take_intervals()
        ids = np.asarray(iv["id"], dtype=np.int64)
        steps = np.asarray(iv["steps"], dtype=np.float64)
        at = np.asarray(iv["step"], dtype=np.int64)
        if self.begin_step is not None:
            sel = at >= self.begin_step
            ids, steps = ids[sel], steps[sel]
        all_ids = np.asarray(sim.get("id"), dtype=np.int64)
        inside_grain = self.region.contains(np.asarray(sim.get("x"), dtype=np.float64), self.height)
        k = np.searchsorted(all_ids, ids)
        k = np.clip(k, 0, max(all_ids.size - 1, 0))
        inside = inside_grain[k] if all_ids.size else np.zeros(ids.size, dtype=bool)
        h_in, _ = np.histogram(steps[inside], bins=self.edges)
        h_out, _ = np.histogram(steps[~inside], bins=self.edges)
        self.add(int(state.step), inside=h_in[None, :].astype(np.int64), outside=h_out[None, :].astype(np.int64))

    def settings(self) -> dict[str, Any]:
        return {"edges": self.edges, "interval": self.interval}


class VelocityProfile(Measurement):
    """v_z(r) at heights: every ``interval``, sums of v_z, v_z^2 and the number of grains in bins
    of height (``z_levels`` +- ``dz``/2, default :func:`profile_levels` and half their
    spacing) and distance from the axis (``r_edges``, default 0.5 d wide up to R), one row
    (nz, nr) per frame (``s``, ``s2``, ``count``); see :func:`hopperflow.analysis.profile`."""

    def __init__(
        self,
        interval: float = 0.5,
        window: Window | None = None,
        z_levels: Sequence[float] | None = None,
        dz: float | None = None,
        r_edges: Sequence[float] | None = None,
        name: str = "profile",
    ) -> None:
        super().__init__(name, interval, window, Region(-math.inf, math.inf))
        self.z_levels = None if z_levels is None else np.asarray(z_levels, dtype=np.float64)
        self.dz = dz
        self.r_edges = None if r_edges is None else np.asarray(r_edges, dtype=np.float64)

    def _setup(self, state: RunState) -> None:
        super()._setup(state)
        sc = state.scenario
        if self.z_levels is None:
            self.z_levels = profile_levels(sc)
        if self.dz is None:
            self.dz = float(np.min(np.diff(self.z_levels))) if self.z_levels.size > 1 else sc.geometry.z_f / 10
        if self.r_edges is None:
            self.r_edges = np.arange(0.0, sc.geometry.radius + 0.25, 0.5)

    def z_edges(self) -> FloatArray:
        assert self.z_levels is not None and self.dz is not None
        return np.column_stack([self.z_levels - self.dz / 2, self.z_levels + self.dz / 2])

    def sample(self, sim: Any, state: RunState) -> None:
        from hopperflow.analysis import bin_profile

        assert self.z_levels is not None and self.dz is not None and self.r_edges is not None
        x = np.asarray(sim.get("x"), dtype=np.float64)
        v = np.asarray(sim.get("v"), dtype=np.float64)
        z = np.mod(x[:, 2], self.height)
        r = np.hypot(x[:, 0], x[:, 1])
        s = np.zeros((self.z_levels.size, self.r_edges.size - 1))
        s2, c = s.copy(), s.copy()
        for k, (lo, hi) in enumerate(self.z_edges()):
            a, b, n = bin_profile(r, z, v[:, 2], self.r_edges, [lo, hi])
            s[k], s2[k], c[k] = a[0], b[0], n[0]
        self.add(int(state.step), s=s[None], s2=s2[None], count=c[None], time=np.array([float(state.time)]))

    def settings(self) -> dict[str, Any]:
        assert self.z_levels is not None and self.r_edges is not None
        return {"z_levels": self.z_levels, "dz": self.dz, "r_edges": self.r_edges, "interval": self.interval}


class TracerRecorder(Measurement):
    """Positions of the tracer grains (``hopperflow.protocol``'s band, tagged at
    ``output.tracer_time`` after the opening) at the first call at or after each of ``times``
    (tau after the opening): per frame ``time`` (since the opening) and ``x`` (n_tracers, 3);
    ``ids`` of the tracers and, at the first frame, ``x_all`` of every grain."""

    def __init__(self, times: Sequence[float], interval: float = 0.5, name: str = "tracers") -> None:
        ts = sorted(float(t) for t in times)
        super().__init__(name, interval, Window(at_criterion=False, start_after=ts[0] if ts else 0.0), None)
        self.times = np.asarray(ts, dtype=np.float64)
        self.ids: NDArray[np.int64] | None = None
        self.x_all: NDArray[np.float32] | None = None

    def sample(self, sim: Any, state: RunState) -> None:
        t = state.time_since_open
        if t is None:
            return
        done = len(self.chunks)
        if done >= self.times.size or t < self.times[done] - 0.5 * self.dt:
            return
        tracer = np.asarray(state.tracer).astype(bool)
        x = np.asarray(sim.get("x"), dtype=np.float64)
        x[:, 2] = np.mod(x[:, 2], self.height)
        if self.ids is None:
            self.ids = np.asarray(sim.get("id"), dtype=np.int64)[tracer]
            self.x_all = x.astype(np.float32)
        self.add(int(state.step), time=np.array([t]), x=x[tracer][None].astype(np.float32))

    def restore(self, data: dict[str, NDArray[Any]]) -> None:
        if "ids" in data and self.chunks:
            self.ids, self.x_all = data["ids"], data["x_all"]

    def settings(self) -> dict[str, Any]:
        out: dict[str, Any] = {"times": self.times}
        if self.ids is not None and self.x_all is not None:
            out["ids"], out["x_all"] = self.ids, self.x_all
        return out


# ---- sets and files ---------------------------------------------------------------------------


#: The measurements that span the run's measurement window, in the order its bounds are read
#: from them (the report's ``RunData.window``, ``done.json``'s "window").
WINDOWED = ("forces", "impulses", "profile")


def paper_measurements(
    sc: Scenario,
    *,
    window: Window | None = None,
    force_interval: float = 0.5,
    tracer_times: Iterable[float] = (),
    collision_window: float = 2.0,
    which: Iterable[str] = ("forces", "impulses", "collisions", "intervals", "profile", "tracers"),
    suffix: str = "",
) -> list[Measurement]:
    """The paper's measurements of one run, over ``window`` (default: from the flow criterion to
    the end) in the funnel: forces, impulses, collisions, collision intervals, the velocity
    profile and (with ``tracer_times``) tracers. ``suffix`` is appended to every name (a second
    set over another window of the same run; the recorders that drain engine buffers, impulses,
    collisions and intervals, must not have overlapping windows in two sets)."""
    w = window or Window()
    want = set(which)
    out: list[Measurement] = []
    if "forces" in want:
        out.append(ForceSampler(force_interval, w, name=f"forces{suffix}"))
    if "impulses" in want:
        out.append(ImpulseRecorder(1.0, w, name=f"impulses{suffix}"))
    if "collisions" in want:
        out.append(CollisionRecorder(collision_window, w, name=f"collisions{suffix}"))
    if "intervals" in want:
        out.append(IntervalRecorder(0.5, w, name=f"intervals{suffix}"))
    if "profile" in want:
        out.append(VelocityProfile(force_interval, w, name=f"profile{suffix}"))
    times = list(tracer_times)
    if "tracers" in want and times:
        out.append(TracerRecorder(times, interval=min(0.5, force_interval)))
    return out


def prime(run: Any) -> None:
    """Attach the run's measurements now, before its next step (call after
    :meth:`HopperRun.resume`): the protocol attaches observers at their first event, which after
    a resume may come some steps after the checkpoint, while the engine's recording (ended
    contacts, collision intervals) must be on from the checkpoint's step. Harmless otherwise."""
    for obs in run.observers:
        if isinstance(obs, Measurement) and run.sim is not None:
            obs.attach(RunState(run, "attach"))


def load(folder: str | Path, name: str) -> dict[str, NDArray[Any]]:
    """The arrays of ``<folder>/measure/<name>.npz`` (a run folder or its measure folder)."""
    p = Path(folder)
    f = p / "measure" / f"{name}.npz"
    if not f.exists():
        f = p / f"{name}.npz"
    with np.load(f, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
