"""Fields recorded on the fly during a run, and read back."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.fields.grid import SUM_KEYS, Grid
from hopperflow.fields.sums import Sums, frame_sums
from hopperflow.measure import Measurement, Window
from hopperflow.protocol import RunState


class FieldRecorder(Measurement):
    """Observer: the sums of :func:`frame_sums` every ``interval`` tau over a window of the flow
    phase, one chunk per ``block`` tau (and at each checkpoint and the end), each the sum of its
    frames (``n_frames``, ``t_first``, ``t_last``, absolute times), so that a part of the window
    (e.g. after a jam) can be averaged alone. ``grid``: default r up to the hopper's radius plus
    2 w, z from -2 w to the box height, spacing w / 2. ``at_end_only``: one frame, at the end of
    the flow phase (a jammed hopper is at rest then)."""

    def __init__(
        self,
        interval: float = 0.5,
        window: Window | None = None,
        width: float = 0.5,
        grid: Grid | None = None,
        block: float = 2.5,
        cutoff: float = math.inf,
        name: str = "fields",
        at_end_only: bool = False,
    ) -> None:
        from hopperflow.measure import Region

        super().__init__(name, interval, window, Region(-math.inf, math.inf))
        self.width = float(width)
        self.grid = grid
        self.block = float(block)
        self.cutoff = float(cutoff)
        self.at_end_only = bool(at_end_only)
        self._acc: Sums | None = None
        self._last_step = -1
        self._period: float | None = None

    def _setup(self, state: RunState) -> None:
        super()._setup(state)
        g = state.scenario.geometry
        self._period = float(g.height)
        if self.grid is None:
            self.grid = Grid(float(g.radius) + 2 * self.width, -2 * self.width, float(g.height), self.width / 2)

    def sample(self, sim: Any, state: RunState) -> None:
        assert self.grid is not None
        if self.at_end_only and state.event != "end":
            return
        step = int(state.step)
        if step <= self._last_step or (self.chunks and step <= self.chunks[-1][0]):
            return
        self._last_step = step
        s = frame_sums(self.grid, self.width, sim=sim, period=self._period, cutoff=self.cutoff, time=float(state.time))
        self._acc = s if self._acc is None else self._acc + s
        self._acc_step = step
        if self._acc.t_last - self._acc.t_first >= self.block - 0.5 * self.dt:
            self._emit()

    def _emit(self) -> None:
        acc = self._acc
        if acc is None:
            return
        self.add(
            self._acc_step,
            n_frames=np.array([acc.frames]),
            t_first=np.array([acc.t_first]),
            t_last=np.array([acc.t_last]),
            **{f"sum_{k}": acc.data[k][None].astype(np.float64) for k in SUM_KEYS},
        )
        self._acc = None

    def drain(self, sim: Any, state: RunState) -> None:
        self._emit()

    def settings(self) -> dict[str, Any]:
        assert self.grid is not None
        return {"grid": self.grid.as_array(), "width": self.width, "interval": self.interval, "cutoff": self.cutoff}

    def restore(self, data: dict[str, NDArray[Any]]) -> None:
        if self.chunks:
            self._last_step = self.chunks[-1][0]


def load_fields(
    folder: str | Path, name: str = "fields", t_from: float | None = None, t_to: float | None = None
) -> Sums | None:
    """The sums of a run's :class:`FieldRecorder` (``<folder>/measure/<name>.npz``) over its
    blocks whose frames lie within [t_from, t_to] (absolute times; None: no bound); None when
    there is no file or no block."""
    p = Path(folder)
    f = p / "measure" / f"{name}.npz"
    if not f.exists():
        return None
    with np.load(f, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if "n_frames" not in d or d["n_frames"].size == 0:
        return None
    keep = np.ones(d["n_frames"].size, dtype=bool)
    if t_from is not None:
        keep &= d["t_first"] >= t_from - 1e-9
    if t_to is not None:
        keep &= d["t_last"] <= t_to + 1e-9
    if not keep.any():
        return None
    data = {k: np.sum(d[f"sum_{k}"][keep], axis=0) for k in SUM_KEYS}
    return Sums(
        Grid.from_array(d["grid"]), float(d["width"]), int(np.sum(d["n_frames"][keep])), data,
        float(np.min(d["t_first"][keep])), float(np.max(d["t_last"][keep])), float(d["cutoff"]),
    )


def recorders(which: Iterable[str], window: Window | None = None, interval: float = 0.5) -> list[FieldRecorder]:
    """The field recorders named in ``which`` (the measurement names of
    :mod:`hopperflow.reproduce`): ``fields`` (every ``interval`` over ``window``) and
    ``fields_end`` (one frame at the end of the flow, e.g. of a jammed hopper)."""
    want = set(which)
    out: list[FieldRecorder] = []
    if "fields" in want:
        out.append(FieldRecorder(interval, window))
    if "fields_end" in want:
        out.append(FieldRecorder(interval, Window(at_criterion=False, start_after=0.0), at_end_only=True, name="fields_end"))
    return out


def sums_of_frames(frames: Iterable[Sums]) -> Sums:
    """The sum of frames' sums (e.g. a list of :func:`frame_sums` of snapshot files)."""
    it = iter(frames)
    total = next(it)
    for s in it:
        total = total + s
    return total
