"""``hopperflow run``: one hopper through the paper's protocol, from a scenario file.

Pours the grains (or starts from ``protocol.packing``, or from a cached packing with
``--reuse-packing``), settles them, opens the aperture and lets the hopper flow until the flow
criterion (plus ``protocol.measure_time``), ``protocol.run_time`` or a jam. Everything goes to
the output folder (``--out``, default ``output.folder``; see :mod:`hopperflow.output`).

Ctrl-C (or SIGTERM) stops the run at the next safe point, within about 0.2 s of wall time,
writes a checkpoint and prints how to resume; ``--resume`` continues from the newest sound
checkpoint in the output folder, bitwise as if the run had not stopped. A second Ctrl-C aborts
at once (the last checkpoint written stays usable).

Exit status: 0 when the run has ended (a jam is a result, not an error); 2 for bad input (one
line naming the field and what is allowed) or a failed run; 130 when stopped by Ctrl-C (or
``--stop-at``), with a checkpoint to resume from.
"""

from __future__ import annotations

import argparse
import io
import math
import shutil
import signal
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from hopperflow import mpi
from hopperflow.checkpoint import CheckpointError, CheckpointSeries
from hopperflow.protocol import (
    HopperRun,
    Progress,
    RunInterrupted,
    RunResult,
    prepare_packing,
    tracer_band,
)
from hopperflow.scenario import Scenario, ScenarioError

__all__ = ["EXIT_INTERRUPTED", "ProgressDisplay", "add_parser", "main", "parse_sets", "run_scenario"]

#: Exit status of a run stopped by Ctrl-C, SIGTERM or --stop-at (after its checkpoint).
EXIT_INTERRUPTED = 130

#: Files and folders a run writes in its output folder (what --overwrite removes).
RUN_OUTPUTS = ("checkpoints", "frames", "timeseries.h5", "flow.csv", "result.json", "scenario.toml")


DESCRIPTION = """\
Run one hopper through the paper's protocol from a scenario file: pour the grains (or start
from protocol.packing, or from a packing cached with --reuse-packing), settle them, remove the
plate and widen the aperture to geometry.r_f, and let the hopper flow until the flow criterion
(protocol.flow_criterion, plus protocol.measure_time), protocol.run_time or a jam (no grain
through for protocol.jam_window). A progress bar shows the simulated time, steps/s, the grains
through the aperture and the ETA (off when stderr is not a terminal, or with --quiet).

Ctrl-C (or SIGTERM) stops at the next safe point, within about 0.2 s, writes a checkpoint and
prints the command that resumes; --resume continues from the newest sound checkpoint in the
output folder, bitwise as if the run had not stopped. A second Ctrl-C aborts at once.

Exit status: 0 when the run has ended (a jam is a result, not an error); 2 for bad input (one
line naming the field and what is allowed) or a failed run; 130 when stopped (Ctrl-C, SIGTERM,
--stop-at) after writing the checkpoint to resume from."""


# ---- --set -------------------------------------------------------------------------------------


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``["geometry.r_f=2.5", "output.formats=['xyz']"]`` -> dotted changes. Values are TOML
    (numbers, true/false, "strings", [lists]); a value that is not TOML is taken as a string."""
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError("--set", item, "must be KEY=VALUE with a dotted key, e.g. geometry.r_f=2.5")
        text = text.strip()
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        changes[key] = value
    return changes


# ---- progress ---------------------------------------------------------------------------------


def _fmt_s(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    s = max(0.0, s)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class ProgressDisplay:
    """Shows :class:`Progress` reports: a tqdm bar per phase on a terminal (simulated time,
    steps/s, grains through the aperture, ETA), else a line now and then; messages always;
    nothing but errors with ``quiet``."""

    def __init__(self, *, quiet: bool = False, stream: TextIO | None = None, bar: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        isatty = getattr(self.stream, "isatty", None)
        self.use_bar = (not quiet) and (bar if bar is not None else bool(isatty and isatty()))
        self._bar: Any = None
        self._phase = ""
        self._eta: float | None = None
        self._last_line = 0.0
        self._wall0 = time.perf_counter()
        self.line_every = 30.0

    def message(self, text: str) -> None:
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __call__(self, p: Progress) -> None:
        if self.quiet:
            return
        if p.message and p.steps_per_s == 0 and not p.tick:  # an announcement
            self.message(f"[{p.phase}] {p.message}")
            return
        if p.phase != self._phase:
            self.close()
            self._phase = p.phase
            self._eta = None
            self._wall0 = time.perf_counter()
            if self.use_bar:
                from tqdm import tqdm

                self._bar = tqdm(
                    total=1000,
                    file=self.stream,
                    bar_format=f"{p.phase:6s} {{percentage:3.0f}}%|{{bar:20}}| {{desc}}",
                    dynamic_ncols=True,
                    leave=True,
                )
            else:
                self.message(f"[{p.phase}] phase began at t = {p.time - p.phase_time:.2f} tau")
        if p.eta_s is not None and not p.tick:
            self._eta = p.eta_s
        text = self._postfix(p)
        if self._bar is not None:
            elapsed = time.perf_counter() - self._wall0
            if self._eta is not None and elapsed + self._eta > 0:
                self._bar.n = min(1000, round(1000 * elapsed / (elapsed + self._eta)))
            self._bar.set_description_str(text, refresh=False)
            self._bar.refresh()
        elif not p.tick and time.perf_counter() - self._last_line >= self.line_every:
            self._last_line = time.perf_counter()
            self.message(f"[{p.phase}] {text}")

    def _postfix(self, p: Progress) -> str:
        parts = [f"t = {p.time:.2f} tau", f"{p.steps_per_s:.0f} steps/s"]
        if p.phase == "pour":
            parts.append(f"N = {p.n_grains}/{p.n_target}")
        elif p.phase == "settle":
            parts.append(f"KE/N = {p.ke_per_grain:.2e}")
        elif p.phase == "flow":
            rate = "" if p.flow_rate is None else f", {p.flow_rate:.1f}/tau"
            parts.append(f"through {p.n_through}{rate} (cycled {p.n_cycled}/{p.n_grains})")
        parts.append(f"ETA {_fmt_s(self._eta)}")
        return ", ".join(parts)


# ---- signals ----------------------------------------------------------------------------------


@contextmanager
def stop_on_signals(run: HopperRun, display: ProgressDisplay) -> Iterator[None]:
    """While inside: the first Ctrl-C (or SIGTERM) asks the run to stop at a safe point and
    checkpoint; a second Ctrl-C aborts (KeyboardInterrupt)."""
    count = 0

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal count
        count += 1
        if count > 1 and signum == signal.SIGINT:
            raise KeyboardInterrupt
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        run.request_stop(name)
        display.message(
            f"{name}: stopping at the next safe point to write a checkpoint (Ctrl-C again to abort)"
        )

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for s in old:
            signal.signal(s, handler)
    except ValueError:  # not the main thread: leave the handlers alone
        old = {}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# ---- the run ----------------------------------------------------------------------------------


def _summary(res: RunResult, run: HopperRun, wall: float) -> str:
    st = run.state
    lines = [f"hopperflow run: {run.scenario.name} -> {run.folder}"]
    if res.pour is not None:
        lines.append(
            f"  pour:   {res.pour.n_inserted} grains in {res.pour.batches} batches,"
            f" {res.pour.duration:.1f} tau ({_fmt_s(res.pour.wall_s)})"
        )
    if res.settle is not None:
        lines.append(
            f"  settle: {'settled' if res.settle.settled else 'NOT settled'} after {res.settle.duration:.1f} tau,"
            f" KE/N = {res.settle.ke_per_grain:.2e} ({_fmt_s(res.settle.wall_s)})"
        )
    f = res.flow
    if f is not None:
        crit = (
            f"criterion {f.criterion!r} met at {f.criterion_time:.1f} tau"
            if f.criterion_time is not None
            else f"criterion {f.criterion!r} not met"
        )
        lines.append(
            f"  flow:   r_f = {f.r_f:g} d, opened at t = {st.open_time:.1f} tau, {f.duration:.1f} tau"
            f" ({_fmt_s(f.wall_s)}); {crit}; stopped: {f.stop_reason}"
        )
        if f.jammed:
            lines.append(f"  JAMMED: last grain through at {f.jam_time:.2f} tau after the opening")
        a, b = f.rate_interval
        lines.append(
            f"  flow rate: {f.flow_rate:.3f} grains/tau ({f.mass_flow_rate:.3f} m/tau) over"
            f" [{a:.1f}, {b:.1f}] tau after the opening; {f.n_through} passages, {f.n_cycled} grains cycled"
        )
    lines.append(f"  wall time {_fmt_s(wall)}; phase now {st.phase!r}; simulated t = {run.time:.2f} tau")
    return "\n".join(lines)


def _load(args: argparse.Namespace) -> Scenario:
    sc = Scenario.from_toml(args.scenario)
    changes = parse_sets(args.set or [])
    if changes:
        sc = sc.updated(changes)
    return sc


def run_scenario(args: argparse.Namespace, *, stream: TextIO | None = None) -> int:
    """Run ``hopperflow run`` with parsed arguments; returns the exit status."""
    out_stream = stream if stream is not None else sys.stdout
    sc = _load(args)
    if args.threads is not None and args.threads < 0:
        raise ScenarioError("--threads", args.threads, "must be in [0, inf) threads (0: all cores)")
    folder = Path(args.out if args.out is not None else sc.output.folder)
    # Under mpirun: every process runs the protocol on the split simulation; only process 0
    # writes into the output folder, the others into a scratch folder of their own.
    launch = mpi.launched()
    if args.mpi or launch is not None:
        mpi.enable()
    if launch is not None and launch[0] > 0 and not getattr(args, "rank_scratch", False):
        scratch = Path(tempfile.mkdtemp(prefix=f"hopperflow-rank{launch[0]}-"))
        try:
            if args.resume and (folder / "checkpoints").is_dir():
                shutil.copytree(folder / "checkpoints", scratch / "checkpoints")
            quiet = argparse.Namespace(**{**vars(args), "out": str(scratch), "quiet": True})
            quiet.rank_scratch = True
            if args.reuse_packing is not None:
                quiet.reuse_packing = str(scratch / "packings")
            return run_scenario(quiet, stream=io.StringIO())
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    display = ProgressDisplay(quiet=args.quiet, bar=None if not args.no_bar else False)
    ckpts = CheckpointSeries(folder / "checkpoints")
    existing = ckpts.files()
    stop_at = None
    if args.stop_at is not None:
        if not (args.stop_at > 0 and math.isfinite(args.stop_at)):
            raise ScenarioError("--stop-at", args.stop_at, "must be a simulated time > 0 tau")
        stop_at = round(args.stop_at / sc.numerics.dt)
    kw: dict[str, Any] = {"progress": display, "folder": folder, "threads": args.threads}
    if args.resume:
        if not existing:
            raise CheckpointError(
                f"--resume: no checkpoint in {folder / 'checkpoints'}; run without --resume to start"
            )
        run = HopperRun.resume(folder / "checkpoints", sc, **kw)
        display.message(
            f"resuming {folder} from step {run.sim.step} (t = {run.time:.2f} tau, phase {run.state.phase})"
        )
    else:
        if existing:
            if not args.overwrite:
                raise ScenarioError(
                    "--out",
                    str(folder),
                    f"already holds a run ({len(existing)} checkpoints in {folder / 'checkpoints'});"
                    " continue it with --resume, or start again with --overwrite, or choose another --out",
                )
        if args.overwrite:
            for name in RUN_OUTPUTS:
                p = folder / name
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
        if args.reuse_packing is not None:
            if sc.protocol.packing:
                raise ScenarioError(
                    "protocol.packing", sc.protocol.packing, "must be empty with --reuse-packing"
                )
            packing = prepare_packing(sc, args.reuse_packing, progress=display, threads=args.threads)
            display.close()
            display.message(f"packing {packing}")
            run = HopperRun.from_packing(sc, packing, **kw)
        else:
            run = HopperRun.new(sc, **kw)
    if stop_at is not None:
        if run.sim is not None and stop_at <= int(run.sim.step):
            raise ScenarioError(
                "--stop-at", args.stop_at, f"must be after the current time t = {run.time:.4g} tau"
            )
        run.stop_at_step = stop_at
    if run.state.phase == "done":
        display.message(f"{folder}: the run has already ended")
    lo, hi = tracer_band(run.scenario)
    display.message(f"tracer band {lo:.2f} d < z < {hi:.2f} d")
    t0 = time.perf_counter()
    try:
        with stop_on_signals(run, display):
            res = run.run()
    except RunInterrupted as e:
        display.close()
        hint = f"hopperflow run {args.scenario} --out {folder} --resume"
        if args.set:
            hint += "".join(f" --set {s}" for s in args.set)
        print(
            f"hopperflow run: stopped ({e.reason}) at t = {e.time:.3f} tau (step {e.step});"
            f" checkpoint {e.checkpoint}\n  resume with: {hint}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    finally:
        display.close()
    if not args.quiet:
        print(_summary(res, run, time.perf_counter() - t0), file=out_stream, flush=True)
    return 0


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run",
        help="run a scenario: pour, settle, open the aperture, flow, detect jams; write an output folder",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "output folder:\n"
            "  scenario.toml  the scenario as run (with --set applied), with the hopperflow version\n"
            "  result.json    the phases' results (flow rate, jam, criterion time, ...)\n"
            "  flow.csv       aperture samples: time since opening, passages, grains cycled, mass\n"
            "  timeseries.h5  every output.timeseries_interval: time, step, phase, passages,\n"
            "                 kinetic energy, contacts, wall contacts, mean normal force\n"
            "  checkpoints/   checkpoint-<step>.h5, atomic and checksummed (--resume reads them)\n"
            "  frames/        every output.snapshot_interval, in output.formats: frame-<step>.dump\n"
            "                 (LAMMPS), .xyz (extended XYZ), .vtu + frames.pvd (ParaView), .npz\n"
            "examples:\n"
            "  hopperflow run examples/hopper_reduced.toml --out runs/reduced\n"
            "  hopperflow run examples/hopper_reduced.toml --set geometry.r_f=1.5 --set protocol.run_time=200\n"
            "  hopperflow run examples/hopper_reduced.toml --out runs/reduced --resume\n"
            "Fields and their ranges: docs/scenario.md."
        ),
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="the scenario file (TOML; docs/scenario.md)")
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="output folder (default: the scenario's output.folder, relative to the working directory)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its newest sound checkpoint (bitwise as if uninterrupted);"
        " the scenario given must agree with it in every field that shapes the packing",
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        default=None,
        help="worker threads, 0 for all cores (default: numerics.threads); results do not depend on it",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help="change a scenario field, e.g. --set geometry.r_f=2.5 --set 'output.formats=[\"xyz\"]'"
        " (VALUE is TOML; bare words are strings); repeatable",
    )
    p.add_argument(
        "--reuse-packing",
        metavar="DIR",
        default=None,
        help="pour and settle once per packing into DIR/packing-<key>.h5 (key: a hash of every field"
        " that shapes the packing) and start from it; a later run with the same fields reuses it",
    )
    p.add_argument(
        "--stop-at",
        type=float,
        metavar="TIME",
        default=None,
        help="stop as Ctrl-C does (checkpoint, exit status 130) when the simulated time reaches TIME tau",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in an output folder that holds a run (removes its checkpoints, frames and series)",
    )
    p.add_argument(
        "--mpi",
        action="store_true",
        help="split the simulation across the MPI processes of this job (the default when"
        " started by mpirun with several processes: mpirun.mpich -np N hopperflow run ...);"
        " only process 0 writes outputs",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress, messages or summary")
    p.add_argument(
        "--no-bar", action="store_true", help="progress as occasional lines even on a terminal (no bar)"
    )
    p.set_defaults(func=run_scenario)


def main(argv: Sequence[str] | None = None) -> int:
    """``hopperflow run ...`` (the same as ``hopperflow.cli.main(["run", ...])``)."""
    from hopperflow import cli

    return cli.main(["run", *(argv or [])])
