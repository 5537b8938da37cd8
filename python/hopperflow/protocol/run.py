"""One hopper driven through the paper's protocol: :class:`HopperRun`."""

from __future__ import annotations

import json
import math
import time as _time
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.checkpoint import Checkpoint, CheckpointSeries, load_any
from hopperflow.errors import naming
from hopperflow.pour import Band, extend, insert_band, random_diameters
from hopperflow.protocol.build import (
    _apply_wall,
    _box,
    _hopper_op,
    _packing_differences,
    _plate_op,
    build_simulation,
)
from hopperflow.protocol.counting import FlowCounting
from hopperflow.protocol.observers import Observer, RunInterrupted, RunState
from hopperflow.protocol.results import (
    CRITERIA,
    FloatArray,
    FlowResult,
    PourResult,
    Progress,
    ProgressCallback,
    RunResult,
    SettleResult,
    _error,
    _note,
    _State,
)
from hopperflow.scenario import Scenario, ScenarioError


class HopperRun(FlowCounting):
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
        if "thread_s" not in saved:  # ... or its share per thread
            saved["thread_s"] = {str(saved.get("phase", "")): None}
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
        spent = _time.process_time() - cpu0
        had = self.state.cpu_s.get(phase, 0.0)
        self.state.cpu_s[phase] = None if had is None else had + spent
        had = self.state.thread_s.get(phase, 0.0)
        self.state.thread_s[phase] = None if had is None else had + spent / max(1, int(self.sim.threads))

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
        # the flow's time is a sum of steps: a limit within half a step counts as reached (else
        # the rounding of a long run's sum adds a chunk of one step and a sample at the same time)
        tol = 0.5 * sc.numerics.dt
        stop = ""
        while True:
            dt_chunk = 0.0
            if self.state.pending_end is None:  # else: finish the chunk a checkpoint was written in
                elapsed = self.time - t_open
                # stop conditions checked on the current sample
                last = self.state.last_passage
                since = elapsed - (last if last is not None else 0.0)
                if since >= p.jam_window - tol:
                    stop = "jammed"
                    break
                ct = self.state.criterion_time
                if ct is not None and elapsed >= ct + p.measure_time - tol:
                    stop = "criterion"
                    break
                if elapsed >= p.run_time - tol:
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
