"""``hopperflow reproduce``: the study of Landry & Grest, "Jamming in granular hopper flow".

Runs every simulation the paper's figures need, measures on the fly (:mod:`hopperflow.measure`),
then analyses (:mod:`hopperflow.analysis`), plots (:mod:`hopperflow.plots`) and writes a report
that sets each finding of the paper beside what the run found (:mod:`hopperflow.report`):

- ``stiff/``: one poured, settled packing (k_n = 2e5 mg/d), reused for every aperture:
  ``r_f-<r>/`` the sweep of aperture radii (flow rate, Beverloo fit, P(f), P(i), collisions,
  P(tau_c), the velocity profile, tracers at r_f = 3 d); ``jam-r_f-<r>/`` hoppers that flow and
  then jam (P(f) over time from the opening); ``poured-r_f-<r>/`` the packing opened at
  r_f = d, which does not flow (the poured P(f));
- ``soft/``: the same with soft springs (k_n = 2e3 mg/d, a packing of their own, a timestep
  larger by 100^(2/5), as the contact time scales as k_n^(-2/5));
- ``figures/`` (PNG), ``data/`` (CSV of every figure), ``report.md``, ``plan.json``.

Scales (``--scale``): ``reduced`` (default; a hopper of R = 5 d, z_f = 12 d, 2000 grains, dt
= 2e-4 tau, measurements over 25 tau: about 3 minutes on 2 idle cores) and ``paper`` (R = 10 d,
z_f = 50 d, 160 d, 40000 grains, dt = 1e-4 tau, the paper's protocol with the "stationary"
measurement start, checked against full cycling at r_f = 4 and 5 d: about 24 hours at 1e7
grain-steps/s; an estimate from a short timing run is printed before anything starts,
``--estimate`` prints it and stops). ``--publish DIR`` copies the report, figures, CSV and the
scenarios as run into ``DIR`` (:func:`publish`).

Resumable: a run whose folder holds ``done.json`` (and the same plan) is skipped; an
unfinished run continues from its newest checkpoint; the packings are cached. Ctrl-C stops
the current run at a safe point after a checkpoint (run the same command again to go on).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from hopperflow import measure as ms
from hopperflow.estimate import Estimate, Timing, estimate, fmt_duration, rain_speed, time_engine
from hopperflow.protocol import HopperRun, Progress, RunInterrupted, packing_path, prepare_packing
from hopperflow.scenario import Scenario

__all__ = [
    "SCALES",
    "Estimate",
    "Plan",
    "RunSpec",
    "Timing",
    "add_parser",
    "estimate",
    "main",
    "make_plan",
    "rain_speed",
    "reproduce",
    "run_spec",
    "time_engine",
]

#: Shared settled packing of the paper's hopper (a LAMMPS pour of 40000 grains).
REFERENCE_PACKING = Path(__file__).resolve().parents[2].parent / "shared" / "reference" / "hopper_settled_N40000.data"

#: Instability guard of the paper-scale soft runs (``numerics.max_overlap``).
SOFT_MAX_OVERLAP = 0.5

#: Contact time ratio soft / stiff: t_c ~ k_n^(-2/5), k_n 2e5 -> 2e3.
SOFT_DT_FACTOR = 100.0 ** 0.4

SCALES = ("reduced", "paper")


# ---- the plan ---------------------------------------------------------------------------------


@dataclass
class RunSpec:
    """One simulation of the study."""

    key: str
    """Folder under the output folder, e.g. ``stiff/r_f-3``."""
    group: str
    """"sweep", "jam", "poured", "soft" or "tracers"."""
    springs: str
    """"stiff" or "soft"."""
    r_f: float
    changes: dict[str, Any]
    """Scenario changes of this run (on top of the springs' scenario)."""
    window_start: float | None
    """Measurements start at the flow criterion or this long after the opening (None: only at
    the criterion)."""
    window_at_criterion: bool
    window_duration: float | None
    measurements: tuple[str, ...]
    force_interval: float
    tracer_times: tuple[float, ...] = ()
    window_event: str | None = None
    """Measurements (also) start when this flow criterion is met (see ``Window.at_event``)."""
    check: tuple[str, ...] = ()
    """A second set of these measurements (names ending in ``-cycled``) from the run's own flow
    criterion on, for ``window_duration``: the check of ``window_event`` against it."""
    packing: str = ""
    """Which packing of the springs' scenario the run starts from: "" (the plan's) or a key of
    ``Plan.packings``."""

    def window(self) -> ms.Window:
        return ms.Window(self.window_at_criterion, self.window_start, self.window_duration, self.window_event)

    def digest(self, scenario: Scenario) -> str:
        d = asdict(self)
        d["scenario"] = scenario.key_dict()
        d["scenario"].get("numerics", {}).pop("threads", None)
        d["scenario"].pop("output", None)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass
class Plan:
    """Everything ``reproduce`` runs at one scale."""

    scale: str
    base: dict[str, Any]
    """Scenario changes from the defaults (the paper's) for the stiff runs."""
    soft: dict[str, Any]
    """Further changes for the soft-spring runs."""
    sweep: list[float]
    soft_sweep: list[float]
    jam: list[float]
    poured: float
    measure_time: float
    """Length of the measurement window [tau] (the paper's P(i) window: 25 tau)."""
    transient_max: float
    """Measurements start at the flow criterion, or at the latest this long after the opening."""
    jam_run_time: float
    poured_run_time: float
    tracer_r_f: float
    tracer_times: list[float]
    force_interval: float = 0.5
    jam_force_interval: float = 0.25
    beverloo_guess: tuple[float, float] = (6.4, 0.6)
    """(C, w) used to estimate flow durations (grains/tau/d^2.5, d): the reduced reproduction's fit."""
    notes: list[str] = field(default_factory=list)
    check_r_f: list[float] = field(default_factory=list)
    """Apertures at which the runs go on to full cycling: their measurements from the "stationary"
    criterion are checked against a second set taken after every grain has cycled."""
    check_run_time: float | None = None
    """Longest flow of those runs (default: ``transient_max + measure_time``, as the others)."""
    packings: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Further starting packings of the stiff springs (scenario changes: another pour seed), for
    the jam runs; each jam aperture runs from the plan's packing and from each of these."""
    tracer_run_time: float | None = None
    """When the tracer times outlast the sweep's runs: the length of a flow of its own at
    ``tracer_r_f`` (``stiff/tracers-r_f-<r>``, group "tracers") that records only the tracers."""

    def scenario(self, springs: str, changes: dict[str, Any] | None = None, packing: str = "") -> Scenario:
        d = dict(self.base)
        if springs == "soft":
            d.update(self.soft)
        if packing:
            d.update(self.packings[packing])
        d.update(changes or {})
        return Scenario().updated(d)

    def packing_path(self, springs: str, out: Path, packing: str = "") -> Path:
        """Where the settled packing of the springs' scenario (``packing``: one of
        ``self.packings``) is cached under the study's folder ``out``."""
        return packing_path(out / springs, self.scenario(springs, packing=packing))

    def runs(self) -> list[RunSpec]:
        every = ("forces", "impulses", "collisions", "intervals", "profile")
        out: list[RunSpec] = []
        flow_changes = {"protocol.run_time": self.transient_max + self.measure_time}
        if self.scale == "reduced":
            order = sorted(self.sweep, key=lambda r: (r != self.tracer_r_f, r))
        else:  # widest first: the quickest results first
            order = sorted(self.sweep, reverse=True)
        for r in order:
            tracers = tuple(self.tracer_times) if r == self.tracer_r_f else ()
            changes: dict[str, Any] = {**flow_changes, "geometry.r_f": r}
            event: str | None = None
            check: tuple[str, ...] = ()
            if r in self.check_r_f:
                # the run goes on until every grain has cycled (and the flow is steady); its main
                # measurements still start at the "stationary" criterion
                changes["protocol.flow_criterion"] = "both"
                if self.check_run_time is not None:
                    changes["protocol.run_time"] = self.check_run_time
                event, check = "stationary", ("forces", "profile")
            out.append(
                RunSpec(
                    f"stiff/r_f-{r:g}", "sweep", "stiff", r, changes,
                    self.transient_max, event is None, self.measure_time,
                    (*every, "tracers", "fields") if tracers else every, self.force_interval, tracers,
                    window_event=event, check=check,
                )
            )
        jam_changes = {
            "protocol.run_time": self.jam_run_time,
            "protocol.flow_criterion": "cycled",
            "protocol.measure_time": 0.0,
        }
        for r in self.jam:
            for packing in ("", *self.packings):
                out.append(
                    RunSpec(
                        f"stiff/jam-r_f-{r:g}{'-' + packing if packing else ''}", "jam", "stiff", r,
                        {**jam_changes, "geometry.r_f": r},
                        0.0, False, None, ("forces", "impulses", "fields_end"), self.jam_force_interval,
                        packing=packing,
                    )
                )
        poured_changes = {**jam_changes, "protocol.run_time": self.poured_run_time}
        out.append(
            RunSpec(
                f"stiff/poured-r_f-{self.poured:g}", "poured", "stiff", self.poured,
                {**poured_changes, "geometry.r_f": self.poured},
                0.0, False, None, ("forces",), self.jam_force_interval,
            )
        )
        for r in self.soft_sweep if self.scale == "reduced" else sorted(self.soft_sweep, reverse=True):
            out.append(
                RunSpec(
                    f"soft/r_f-{r:g}", "soft", "soft", r, {**flow_changes, "geometry.r_f": r},
                    self.transient_max, True, self.measure_time, ("forces", "impulses"), self.force_interval,
                )
            )
        if self.tracer_run_time is not None:
            # the flow goes on to the run time: the criterion ("steady") comes long before the
            # end of a measurement as long as the run
            r, t = self.tracer_r_f, self.tracer_run_time
            out.append(
                RunSpec(
                    f"stiff/tracers-r_f-{r:g}", "tracers", "stiff", r,
                    {"geometry.r_f": r, "protocol.run_time": t, "protocol.flow_criterion": "steady",
                     "protocol.measure_time": t},
                    0.0, False, None, ("tracers",), self.force_interval, tuple(self.tracer_times),
                )
            )
        return out


def make_plan(scale: str = "reduced") -> Plan:
    """The study at ``scale`` ("reduced" or "paper")."""
    if scale == "reduced":
        base: dict[str, Any] = {
            "name": "reproduce-reduced",
            "geometry.radius": 5.0,
            "geometry.z_f": 12.0,
            "geometry.height": 45.0,
            "geometry.r_f_pour": 1.0,
            "grains.n": 2000,
            "numerics.dt": 2e-4,
            "numerics.seed": 2024,
            "protocol.pour_rate": 400.0,
            "protocol.pour_interval": 2.0,
            "protocol.settle_max_time": 100.0,
            "protocol.flow_criterion": "steady",
            "protocol.steady_window": 3.0,
            "protocol.steady_windows": 3,
            "protocol.steady_tolerance": 0.1,
            "protocol.jam_window": 5.0,
            "protocol.sample_interval": 0.5,
            "protocol.measure_time": 25.0,
            "output.checkpoint_interval": 10.0,
            "output.timeseries_interval": 0.5,
        }
        return Plan(
            scale="reduced",
            base=base,
            soft={"law.k_n": 2e3, "numerics.dt": 2e-4 * SOFT_DT_FACTOR},
            sweep=[1.5, 2.0, 2.5, 3.0, 4.0],
            soft_sweep=[1.5, 2.0, 3.0, 4.0],
            jam=[1.4, 1.3, 1.2],
            poured=1.0,
            measure_time=25.0,
            transient_max=15.0,
            jam_run_time=20.0,
            poured_run_time=5.0,
            tracer_r_f=3.0,
            tracer_times=[0.0, 8.0, 16.0, 24.0],
            notes=[
                "hopper of R = 5 d (paper 10 d), z_f = 12 d (50 d), height 45 d (160 d), 2000 grains (40000)",
                "dt = 2e-4 tau (paper 1e-4): 59 steps per contact at the impact speed (at least 30 are required)",
                "measurements start when three 3-tau windows of flow agree within 10 % (or 15 tau after the"
                " opening), not after every grain has cycled once (33 tau at r_f = 3 d, longer below); they last"
                " 25 tau, as the paper's",
                "largest aperture 4 d (paper 5 d: r_f = R would leave no funnel)",
                "jam runs: r_f = 1.4 d (the paper's), 1.3 d and 1.2 d, 20 tau at most; jammed = no grain out"
                " for 5 tau (paper scale: 20 tau)",
            ],
        )
    if scale == "paper":
        base = {
            "name": "reproduce-paper",
            "protocol.flow_criterion": "stationary",
            "protocol.steady_window": 20.0,
            "protocol.steady_windows": 3,
            "protocol.steady_tolerance": 0.05,
            "protocol.jam_window": 20.0,
            "protocol.sample_interval": 1.0,
            "protocol.measure_time": 25.0,
            "output.checkpoint_interval": 5.0,
            "output.timeseries_interval": 1.0,
        }
        notes = [
            "the paper's scenario (hopperflow.scenario defaults); measurements start at the"
            ' "stationary" criterion (steady outflow and a stationary funnel over three 20-tau windows),'
            " and last 25 tau, as the paper's",
            "at r_f = 4 d and 5 d the runs go on until every grain has cycled once (the paper's"
            " criterion) and measure P(f), the velocity profiles and the flow rate again for 25 tau:"
            ' the check of "stationary" against full cycling',
            "jam runs at r_f = 1.4 d from three packings: the stiff packing and two hopperflow pours"
            " (seeds 1 and 2)",
            "the tracers of Fig. 1 (at 0, 300, 580 and 680 tau) come from a flow of their own at r_f = 3 d,"
            " to 681 tau, which records only them",
        ]
        if REFERENCE_PACKING.exists():
            base["protocol.packing"] = str(REFERENCE_PACKING)
            notes.append(f"the stiff packing is the shared LAMMPS pour {REFERENCE_PACKING.name}, settled again")
        # Soft springs under the 40000-grain column overlap by a sizeable fraction of d (the
        # paper's "significant overlap"): for unit grains the Hertz overlap is (F / k_n)^(2/3),
        # 0.14 d at F = 100 mg and k_n = 2e3 mg/d, and while the packing settles it exceeds the
        # stiff springs' instability guard of 0.25 d.
        soft: dict[str, Any] = {
            "law.k_n": 2e3,
            "numerics.dt": 1e-4 * SOFT_DT_FACTOR,
            "numerics.max_overlap": SOFT_MAX_OVERLAP,
        }
        notes.append(
            f"soft springs stop as unstable only at an overlap of {SOFT_MAX_OVERLAP:g} of the smaller"
            " diameter (stiff: 0.25)"
        )
        if REFERENCE_PACKING.exists():
            notes.append("the soft packing is the same pour settled again with soft springs")
        return Plan(
            scale="paper",
            base=base,
            soft=soft,
            sweep=[1.5, 2.0, 2.5, 3.0, 4.0, 5.0],
            soft_sweep=[1.5, 2.0, 3.0, 5.0],
            jam=[1.4],
            check_r_f=[4.0, 5.0],
            packings={
                "pour-1": {"protocol.packing": "", "numerics.seed": 1},
                "pour-2": {"protocol.packing": "", "numerics.seed": 2},
            },
            poured=1.0,
            measure_time=25.0,
            transient_max=3000.0,
            jam_run_time=200.0,
            poured_run_time=20.0,
            tracer_r_f=3.0,
            tracer_times=[0.0, 300.0, 580.0, 680.0],
            tracer_run_time=681.0,
            force_interval=1.0,
            jam_force_interval=0.25,
            notes=notes,
        )
    raise ValueError(f"--scale {scale!r} is not one of {', '.join(SCALES)}")


# ---- running -----------------------------------------------------------------------------------


class _Printer:
    """Progress lines: messages always, one status line every ``every`` seconds."""

    def __init__(self, prefix: str = "", every: float = 20.0, stream: Any = None) -> None:
        self.prefix = prefix
        self.every = every
        self.stream = stream if stream is not None else sys.stderr
        self._last = 0.0

    def say(self, text: str) -> None:
        print(f"{self.prefix}{text}", file=self.stream, flush=True)

    def __call__(self, p: Progress) -> None:
        if p.message and p.steps_per_s == 0 and not p.tick:
            self.say(f"[{p.phase}] {p.message}")
            return
        now = time.perf_counter()
        if now - self._last >= self.every:
            self._last = now
            # a flow's time is told from its opening, as its criteria, run time and records are
            when = f"{p.phase_time:.1f} tau after the opening" if p.phase == "flow" else f"{p.time:.1f} tau"
            extra = f", through {p.n_through}" if p.phase == "flow" else f", N = {p.n_grains}/{p.n_target}"
            self.say(f"[{p.phase}] t = {when}, {p.grain_steps_per_s / 1e6:.2f} M grain-steps/s{extra}")


@contextmanager
def _stop_on_sigint(run: HopperRun) -> Iterator[None]:
    """The first Ctrl-C asks the run to stop at a safe point (after a checkpoint); a second
    aborts at once."""
    count = 0

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal count
        count += 1
        if count > 1:
            raise KeyboardInterrupt
        run.request_stop("Ctrl-C")

    try:
        old = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def measured_estimate(plan: Plan, out: Path, threads: int | None) -> Estimate:
    """The plan's estimate from this machine's speed: the stiff springs timed on the study's
    packing (or the reference packing before it exists), the soft springs on theirs once it
    exists (:func:`hopperflow.estimate.time_engine`)."""
    tm = time_engine(plan, out, threads, reference=REFERENCE_PACKING)
    soft = None
    if plan.packing_path("soft", out).exists():
        soft = time_engine(plan, out, threads, springs="soft", reference=REFERENCE_PACKING)
    return estimate(plan, tm.rate, tm.what, build_s=tm.build_s, top=tm.top, soft=soft)


def packing_for(
    plan: Plan, springs: str, out: Path, printer: _Printer, threads: int | None, packing: str = ""
) -> Path:
    """The settled packing of the springs' scenario (``packing``: one of ``plan.packings``),
    cached in ``out/<springs>/`` (an unfinished pour resumes from its checkpoints)."""
    sc = plan.scenario(springs, packing=packing)
    folder = out / springs
    path = packing_path(folder, sc)
    if path.exists():
        return path
    run_folder = folder / (f"packing-{packing}-run" if packing else "packing-run")
    ck = run_folder / "checkpoints"
    if ck.is_dir() and any(ck.glob("*.h5")):
        try:
            run = HopperRun.resume(ck, scenario=sc, progress=printer, folder=run_folder, threads=threads)
            printer.say(f"{springs} packing: resuming the pour at t = {run.time:.1f} tau")
            with _stop_on_sigint(run):
                if run.state.phase == "pour":
                    run.pour()
                    run.checkpoint()
                if run.state.phase == "settle":
                    run.settle()
                saved = run.save_packing(path)
            run.close()
            return saved
        except RunInterrupted:
            raise
        except Exception as e:  # a stale or broken pour is made again
            printer.say(f"{springs} packing: cannot resume ({e}); pouring again")
    start = (f"settling {Path(sc.protocol.packing).name} again" if sc.protocol.packing
             else f"pouring {sc.grains.n} grains")
    printer.say(f"{springs} packing{' ' + packing if packing else ''}: {start}")
    return prepare_packing(sc, folder, progress=printer, threads=threads, run_folder=run_folder)


def _observers(spec: RunSpec, sc: Scenario) -> list[ms.Measurement]:
    from hopperflow import fields

    out = ms.paper_measurements(
        sc,
        window=spec.window(),
        force_interval=spec.force_interval,
        tracer_times=spec.tracer_times,
        collision_window=2.0 if sc.geometry.z_f < 30 else 5.0,
        which=spec.measurements,
    )
    if spec.check:
        out += ms.paper_measurements(
            sc,
            window=ms.Window(True, None, spec.window_duration),
            force_interval=spec.force_interval,
            which=spec.check,
            suffix="-cycled",
        )
    out += fields.recorders(spec.measurements, spec.window(), interval=1.0)
    return out


def _measured_window(run: HopperRun) -> list[float] | None:
    """The funnel measurements' window, times since the opening [tau], as the report reads it
    from their arrays (``RunData.window``): kept in ``done.json`` for a run known by its record."""
    open_time = run.state.open_time
    for name in ms.WINDOWED:
        for obs in run.observers:
            if isinstance(obs, ms.Measurement) and obs.name == name and obs.begin_time is not None:
                if open_time is None or obs.end_time is None:
                    return None
                return [float(obs.begin_time - open_time), float(obs.end_time - open_time)]
    return None


def run_spec(
    plan: Plan,
    spec: RunSpec,
    out: Path,
    packing: Path,
    printer: _Printer,
    threads: int | None = None,
    stop_at_step: int | None = None,
    estimate: Estimate | None = None,
) -> dict[str, Any]:
    """Run one simulation of the plan into ``out/<spec.key>`` (skipped when done, resumed
    when a checkpoint is there); returns its ``done.json`` record. ``stop_at_step``: stop
    there after a checkpoint (:class:`RunInterrupted`), as Ctrl-C does. ``estimate``: the
    invocation's, of which a run that starts keeps its row (``estimate.json`` in its folder)."""
    folder = out / spec.key
    changes = dict(spec.changes)
    if spec.tracer_times:
        changes["output.tracer_time"] = float(min(spec.tracer_times))
    sc = plan.scenario(spec.springs, changes, spec.packing)
    digest = spec.digest(sc)
    done = folder / "done.json"
    if done.exists():
        rec: dict[str, Any] = json.loads(done.read_text())
        if rec.get("digest") == digest:
            printer.say(f"{spec.key}: done before, skipped")
            rec["skipped"] = True
            return rec
    run: HopperRun | None = None
    ck = folder / "checkpoints"
    spec_file = folder / "spec.json"
    same = spec_file.exists() and json.loads(spec_file.read_text()).get("digest") == digest
    if same and ck.is_dir() and any(ck.glob("*.h5")):
        try:
            run = HopperRun.resume(
                ck, scenario=sc, progress=printer, folder=folder, threads=threads, observers=_observers(spec, sc)
            )
            if run.state.phase not in ("flow",):
                run.close()
                run = None
            else:
                ms.prime(run)
                printer.say(f"{spec.key}: resuming at t = {run.time - (run.state.open_time or 0):.1f} tau after the opening")
        except Exception as e:
            printer.say(f"{spec.key}: cannot resume ({e}); starting again")
            run = None
    if run is None:
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        spec_file.write_text(json.dumps({"digest": digest, "spec": asdict(spec)}, indent=2, default=str) + "\n")
        row = next((r for r in estimate.rows if r[0] == spec.key), None) if estimate is not None else None
        if row is not None and estimate is not None:
            (folder / "estimate.json").write_text(json.dumps(
                {"estimated_s": row[2], "tau": row[1], "rate": estimate.rate, "build_s": estimate.build_s,
                 "timing": estimate.timing, "threads": threads}, indent=2) + "\n")
        run = HopperRun.from_packing(
            sc, packing, progress=printer, folder=folder, threads=threads, observers=_observers(spec, sc)
        )
        printer.say(f"{spec.key}: opening to r_f = {spec.r_f:g} d ({spec.springs} springs)")
    if stop_at_step is not None:
        run.stop_at_step = stop_at_step
    t0 = time.perf_counter()
    with _stop_on_sigint(run):
        res = run.run()
    wall = time.perf_counter() - t0
    fl = res.flow
    assert fl is not None
    window = _measured_window(run)
    rec = {
        "digest": digest,
        "key": spec.key,
        "group": spec.group,
        "springs": spec.springs,
        "r_f": spec.r_f,
        "wall_s": wall,
        "flow": asdict(fl),
        "window": window,
        "n": sc.grains.n,
        "dt": sc.numerics.dt,
    }
    done.write_text(json.dumps(rec, indent=2) + "\n")
    why = "jammed" if fl.jammed else fl.stop_reason
    printer.say(
        f"{spec.key}: {why} after {fl.duration:.1f} tau, {fl.flow_rate:.2f} grains/tau, wall {fmt_duration(wall)}"
    )
    return rec


#: The files of a run's record, as :func:`publish` copies them and :func:`import_records` reads them.
RECORD_FILES = ("scenario.toml", "done.json", "flow.csv", "result.json", "estimate.json")
#: Written into a run folder that :func:`import_records` filled: the run is known by its record only.
RECORD_ONLY = "record-only.json"


def import_records(out: str | Path, records: str | Path, plan: Plan) -> list[str]:
    """Take the finished runs of a published study (``records``, a folder that :func:`publish`
    wrote) into ``out`` where ``out`` has none of that run: its record (``done.json``, ``flow.csv``,
    ``result.json``, the scenario and estimate) is copied, with ``record-only.json`` beside it.
    Such a run counts as finished when its ``done.json`` has the plan's digest (else it is run
    again), and the report takes from it what a record holds (flow rate, jam, wall time), not the
    measurements of its ``measure/`` arrays, which stayed with the machine that ran it; a run
    without its own estimate keeps the published study's first one. Returns the keys taken."""
    src, dst = Path(records), Path(out)
    study_est = json.loads((src / "estimate.json").read_text()) if (src / "estimate.json").exists() else {}
    first = {str(k): (float(t), float(sec)) for k, t, sec in study_est.get("rows", [])}
    taken = []
    for spec in plan.runs():
        rec, own = src / "runs" / spec.key, dst / spec.key
        if not (rec / "done.json").exists() or (own / "done.json").exists() or (own / "checkpoints").is_dir():
            continue
        own.mkdir(parents=True, exist_ok=True)
        for name in RECORD_FILES:
            if (rec / name).exists():
                shutil.copy2(rec / name, own / name)
        # the published study's first estimate of the run, for one without its own estimate.json
        tau, sec = first.get(spec.key, (None, None))
        (own / RECORD_ONLY).write_text(
            json.dumps({"from": str(src), "estimated_s": sec, "tau": tau}, indent=2) + "\n")
        taken.append(spec.key)
    return taken


def reproduce(
    scale: str = "reduced",
    out: str | Path = "runs/reproduce",
    *,
    threads: int | None = None,
    only: Sequence[str] | None = None,
    report_only: bool = False,
    timing: bool = True,
    printer: _Printer | None = None,
    plan: Plan | None = None,
    records: str | Path | None = None,
) -> Path:
    """Run (or resume) the study and write figures, data and the report; returns the report's
    path. ``only``: groups ("sweep", "jam", "poured", "soft", "tracers") or runs (their folders, e.g.
    ``stiff/r_f-3``) to run, in the plan's order; the report covers what exists. ``records``: a
    published study whose finished runs count by their records (:func:`import_records`)."""
    plan = plan or make_plan(scale)
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    pr = printer or _Printer()
    t_start = time.perf_counter()
    if records is not None:
        taken = import_records(outp, records, plan)
        if taken:
            pr.say(f"known by their records in {records}: {', '.join(taken)}")
    specs = [s for s in plan.runs() if only is None or s.group in only or s.key in only]
    (outp / "plan.json").write_text(json.dumps(asdict(plan), indent=2, default=str) + "\n")
    if not report_only:
        est = None
        if timing:
            est = measured_estimate(plan, outp, threads)
            pr.say(f"hopperflow reproduce --scale {plan.scale}: estimated wall time on this machine\n{est.text()}")
            (outp / "estimate.txt").write_text(est.text() + "\n")
            if not (outp / "estimate.json").exists():  # the first estimate, before anything ran
                (outp / "estimate.json").write_text(json.dumps(asdict(est), indent=2) + "\n")
        packings: dict[tuple[str, str], Path] = {}
        for spec in specs:
            which = (spec.springs, spec.packing)
            if which not in packings:
                packings[which] = packing_for(plan, spec.springs, outp, pr, threads, spec.packing)
            run_spec(plan, spec, outp, packings[which], pr, threads, estimate=est)
    elapsed = time.perf_counter() - t_start
    from hopperflow.report import write_report

    path = write_report(outp, plan, wall_s=None if report_only else elapsed)
    pr.say(f"report: {path}  (figures in {outp / 'figures'}, data in {outp / 'data'})")
    return path


#: Largest file :func:`publish` copies [bytes]; larger ones are listed in ``not-published.txt``.
PUBLISH_MAX_BYTES = 2 * 2**20


def publish(out: str | Path, dest: str | Path, plan: Plan) -> Path:
    """Copy what a study's report is made of, small, into ``dest`` (e.g. ``docs/paper-scale``):
    ``report.md``, ``figures/*.png``, ``data/*.csv`` and ``summary.json``, the plan and the
    estimates, the discharge comparison with LAMMPS (``discharge/``), and per run its scenario as run, ``done.json`` and ``flow.csv`` (under
    ``runs/<key>/``). No checkpoints, frames or measurement arrays, and no file over
    ``PUBLISH_MAX_BYTES`` (e.g. a field map's full grid: those are named with their size in
    ``dest/not-published.txt``, and the report's links to them point there). Returns the copied
    report."""
    src, dst = Path(out), Path(dest)
    dst.mkdir(parents=True, exist_ok=True)
    left: list[tuple[str, int]] = []  # (path in the study's folder, bytes)
    for sub, pattern in (("figures", "*.png"), ("data", "*.csv"), ("data", "summary.json")):
        (dst / sub).mkdir(exist_ok=True)
        for f in sorted((src / sub).glob(pattern)):
            if f.stat().st_size > PUBLISH_MAX_BYTES:
                left.append((f"{sub}/{f.name}", f.stat().st_size))
                (dst / sub / f.name).unlink(missing_ok=True)
                continue
            shutil.copy2(f, dst / sub / f.name)
    note = dst / "not-published.txt"
    if left:
        note.write_text("Too large for the repository, kept in the study's output folder:\n"
                        + "".join(f"{rel} ({size / 2**20:.1f} MiB)\n" for rel, size in left))
    else:
        note.unlink(missing_ok=True)
    for name in ("plan.json", "estimate.txt", "estimate.json"):
        if (src / name).exists():
            shutil.copy2(src / name, dst / name)
    # The discharge rate beside LAMMPS (validation/discharge_lammps.py --out OUT/discharge).
    if (src / "discharge" / "discharge.csv").exists():
        (dst / "discharge").mkdir(exist_ok=True)
        for f in [*sorted((src / "discharge").glob("*.csv")), src / "discharge" / "discharge.md"]:
            if f.exists() and f.stat().st_size <= PUBLISH_MAX_BYTES:
                shutil.copy2(f, dst / "discharge" / f.name)
    if (src / "report.md").exists():
        text = (src / "report.md").read_text()
        for rel, _ in left:
            # a link to a file left out would be dead in the published copy
            text = text.replace(f"]({rel})", "](not-published.txt)")
        (dst / "report.md").write_text(text)
    for spec in plan.runs():
        folder = src / spec.key
        if not (folder / "scenario.toml").exists():
            continue
        target = dst / "runs" / spec.key
        target.mkdir(parents=True, exist_ok=True)
        for name in RECORD_FILES:
            if (folder / name).exists():
                shutil.copy2(folder / name, target / name)
    return dst / "report.md"


# ---- command line ------------------------------------------------------------------------------

DESCRIPTION = """\
Reproduce Landry & Grest, "Jamming in granular hopper flow": pour one packing and flow it
through a sweep of apertures (flow rate and Beverloo fit, velocity profiles, tracers, P(f),
P(i), rapidly colliding grains, P(tau_c)), let narrow hoppers jam (P(f) over time), open the
poured packing at r_f = d (the poured P(f)), and repeat with soft springs; then write every
figure (PNG) with its data (CSV) and a report (Markdown) that compares each finding of the
paper with what the run found.

--scale reduced (default) takes a few minutes on 2 cores; --scale paper runs the paper's
40000-grain hopper and takes about 24 hours at 1e7 grain-steps/s: the estimate from a short
timing run is printed first (--estimate prints it and stops). Runs already finished in the output folder are skipped and
an interrupted run resumes from its checkpoint: run the same command again."""


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's study (reduced scale by default) and write figures and a report",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scale", choices=SCALES, default="reduced", help="reduced (minutes) or paper (hours)")
    p.add_argument("--out", default=None, help="output folder (default runs/reproduce, or runs/reproduce-paper)")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument(
        "--only",
        default=None,
        help="comma-separated groups (sweep, jam, poured, soft, tracers) or runs (e.g. stiff/r_f-3) to run"
        " (default: all)",
    )
    p.add_argument("--report-only", action="store_true", help="only analyse what the output folder holds")
    p.add_argument("--estimate", action="store_true", help="print the time estimate and stop")
    p.add_argument(
        "--publish",
        default=None,
        metavar="DIR",
        help="after the report, copy it with its figures, CSV and the scenarios as run into DIR"
        " (e.g. docs/paper-scale); no checkpoints or frames",
    )
    p.add_argument(
        "--records",
        default=None,
        metavar="DIR",
        help="a published study (e.g. docs/paper-scale): its finished runs missing from the output folder"
        " count as done, by their records (flow rate, jams), without their measurement arrays",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    out = args.out or ("runs/reproduce" if args.scale == "reduced" else "runs/reproduce-paper")
    only = None if not args.only else [s.strip() for s in args.only.split(",") if s.strip()]
    plan = make_plan(args.scale)
    groups = ("sweep", "jam", "poured", "soft", "tracers")
    keys = [s.key for s in plan.runs()]
    for g in only or ():
        if g not in groups and g not in keys:
            raise ValueError(
                f"--only: {g!r} is neither a group ({', '.join(groups)}) nor a run of the"
                f" {args.scale} plan ({', '.join(keys)})"
            )
    pr = _Printer()
    if args.estimate:
        pr.say(measured_estimate(plan, Path(out), args.threads).text())
        return 0
    try:
        if args.records is not None and not (Path(args.records) / "runs").is_dir():
            raise ValueError(f"--records: {args.records!r} holds no runs/ folder of a published study")
        reproduce(args.scale, out, threads=args.threads, only=only, report_only=args.report_only, printer=pr,
                  records=args.records)
    except RunInterrupted as e:
        pr.say(f"stopped: {e}\nrun the same command again to continue")
        if args.publish:  # what has finished, reported
            from hopperflow.report import write_report

            write_report(Path(out), plan)
            pr.say(f"published: {publish(out, args.publish, plan)}")
        return 130
    if args.publish:
        pr.say(f"published: {publish(out, args.publish, plan)}")
    return 0

