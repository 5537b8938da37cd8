"""How long a study will take on this machine: :func:`time_engine` times the engine on a
packing, :func:`estimate` turns that into the wall time of every run of a plan
(:class:`hopperflow.reproduce.Plan`), the flow's neighbor builds included."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hopperflow.protocol import HopperRun
from hopperflow.scenario import Scenario

if TYPE_CHECKING:
    from hopperflow.reproduce import Plan

__all__ = ["SETTLE_TIME", "WALL_LAG", "Estimate", "Timing", "estimate", "fmt_duration", "pour_time", "rain_speed", "time_engine"]

#: Simulated time from the last batch of a pour until the packing has settled [tau].
SETTLE_TIME = 15.0

#: The wall layer's speed over the plug's in the cylinder (Fig. 2 of the paper: a slower layer
#: at the wall; the velocity profiles measure about 2/3 at both scales). Its grains are the last
#: to leave, so every grain has cycled after N / (flow rate) over this ratio, not N / (flow rate).
WALL_LAG = 2.0 / 3.0


@dataclass
class Timing:
    """What :func:`time_engine` measured on a packing of one springs' kind."""

    rate: float
    """grain-steps per second of the packing at rest, the aperture open"""
    what: str
    """what was timed"""
    build_s: float = 0.0
    """seconds of one neighbor build beyond a step (0: not measured)"""
    top: float | None = None
    """the packing's top (99th percentile of the grains' heights) [d]; None: the plan's
    expected pile height"""


@dataclass
class Estimate:
    rate: float
    """grain-steps per second measured by the timing run"""
    timing: str
    rows: list[tuple[str, float, float]]
    """(run, simulated tau, wall seconds)"""
    build_s: float = 0.0
    """seconds per neighbor build (the flow's builds, see :func:`estimate`)"""
    soft_timing: str = ""
    """the soft springs' timing, where it was measured on their packing"""
    upper: dict[str, float] = field(default_factory=dict)
    """wall seconds of the runs whose length is not known in advance (a jam run: the grains
    that get through before a jam are random), should they run to their ``run_time``"""

    @property
    def total_s(self) -> float:
        return sum(r[2] for r in self.rows)

    @property
    def upper_s(self) -> float:
        """the total, should every run of :attr:`upper` run to its end"""
        return sum(self.upper.get(k, s) for k, _t, s in self.rows)

    def text(self) -> str:
        lines = [f"timing: {self.timing}: {self.rate / 1e6:.2f} M grain-steps/s"
                 + (f", {self.build_s * 1e3:.0f} ms per neighbor build" if self.build_s > 0 else "")]
        if self.soft_timing:
            lines.append(f"soft springs: {self.soft_timing}")
        lines += [f"  {k:24s} {t:9.1f} tau  {fmt_duration(s):>9s}"
                  + (f"  (up to {fmt_duration(self.upper[k])} if it does not jam)" if k in self.upper else "")
                  for k, t, s in self.rows]
        lines.append(f"  {'total':24s} {'':13s} {fmt_duration(self.total_s):>9s}"
                     + (f"  (up to {fmt_duration(self.upper_s)})" if self.upper else ""))
        return "\n".join(lines)


def fmt_duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    if s < 2 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} days"


def time_engine(
    plan: Plan,
    out: Path | None = None,
    threads: int | None = None,
    steps: int | None = None,
    springs: str = "stiff",
    reference: Path | None = None,
) -> Timing:
    """Grain-steps per second of this machine, from a short run with the aperture open: on the
    plan's cached packing of these springs when ``out`` holds it, else on the 40000-grain
    ``reference`` packing (a LAMMPS data file), else on a loose stack of the plan's grains in its cylinder. ``steps``:
    default about 3e6 grain-steps (300 to 3000 steps). Then the cost of a neighbor build: a
    step after the grains' arrays were set (which rebuilds the lists and evaluates the forces
    once more) less two steps, the least of three tries; and the packing's top."""
    import numpy as np

    from hopperflow.protocol import build_simulation

    sc = plan.scenario(springs, {"output.checkpoint_interval": 0.0})
    cached = None if out is None else plan.packing_path(springs, out)
    sim: Any
    if cached is not None and cached.exists():
        run = HopperRun.from_packing(sc, cached, write=False, threads=threads)
        run.open(3.0 if sc.geometry.radius > 3.0 else None)
        sim, what = run.sim, f"300 steps of this plan's {run.n}-grain packing, open"
    elif reference is not None and reference.exists():
        # (the default scenario: its box is the reference's; the plan's may not be)
        ref = Scenario().updated({"protocol.packing": "", "output.checkpoint_interval": 0.0})
        run = HopperRun.from_lammps_data(ref, reference, write=False, threads=threads)
        run.state.phase = "open"
        run.open(3.0)
        sim, what = run.sim, f"300 steps of the {run.n}-grain reference packing, open"
    else:
        from hopperflow.pour import Band, insert_band

        g = sc.geometry
        n = sc.grains.n
        band = Band(g.radius, g.z_f + 0.6, g.height - 1.0)
        b = insert_band(np.random.default_rng(0), band, np.ones(n), attempts_per_grain=100)
        sim = build_simulation(
            sc, np.arange(1, len(b) + 1), b.x, np.zeros_like(b.x), np.zeros_like(b.x), 0.5 * b.diameter,
            np.ones(len(b)), threads=threads,
        )
        sim.add_hopper(g.radius, g.r_f_pour, 0.0, g.z_f, g.height, 0.5, "hertz")
        what = f"300 steps of {len(b)} loose grains in the plan's hopper (a rough figure)"
    sim.run(20)
    n_steps = steps if steps is not None else max(300, min(3000, int(3e6 / max(int(sim.n), 1))))
    what = what.replace("300 steps", f"{n_steps} steps")
    t0 = time.perf_counter()
    sim.run(n_steps)
    wall = time.perf_counter() - t0
    tries = []
    for _ in range(3):
        sim.set_state(v=sim.get("v"))
        t0 = time.perf_counter()
        sim.run(1)
        tries.append(time.perf_counter() - t0)
    build_s = max(min(tries) - 2.0 * wall / n_steps, 0.0)
    top = float(np.percentile(np.asarray(sim.get("x"))[:, 2], 99.0)) if int(sim.n) else None
    return Timing(n_steps * int(sim.n) / wall, what, build_s, top)


def rain_speed(sc: Scenario, r_f: float, top: float | None = None) -> float:
    """The speed of the fastest grains of the flow [sqrt(gd)], which sets how often the lists
    are rebuilt: the rain onto the pile, grains that left the aperture at about the free fall
    from an arch of the aperture's diameter (sqrt(4 g r_f)) and fell from the top of the box
    onto the pile (``top``; default the plan's expected pile height)."""
    top = sc.derived().pile_height if top is None else top
    return math.sqrt(max(2.0 * (sc.geometry.height - top), 0.0) + 4.0 * r_f)


def pour_time(sc: Scenario) -> float:
    """Simulated time of the pour's insertion [tau]. Every ``pour_interval`` a batch fills the
    insertion band (``pour_band`` deep, below the top) to ``pour_fill``, less what earlier
    batches still hold there: they go in evenly over the band at ``pour_speed`` and fall under
    gravity, so k intervals later a fraction ``(depth + d_max - fall(k dt)) / depth`` of one is
    still counted. In the steady state a batch is the band's room over the sum of those
    fractions, and at most ``pour_rate * pour_interval``."""
    g, gr, p = sc.geometry, sc.grains, sc.protocol
    d_max = gr.diameter * (1 + gr.polydispersity)
    depth = (g.height - gr.diameter - 0.5 * d_max) - (g.height - p.pour_band)
    room = p.pour_fill * math.pi * g.radius**2 * depth / gr.mean_volume
    held, k = 1.0, 1
    while True:
        t = k * p.pour_interval
        part = min(1.0, (depth + d_max - (p.pour_speed * t + 0.5 * t * t)) / depth)
        if part <= 0.0:
            break
        held, k = held + part, k + 1
    batch = max(1.0, min(p.pour_rate * p.pour_interval, room / held))
    return gr.n / batch * p.pour_interval


def estimate(
    plan: Plan,
    rate: float,
    timing: str = "",
    fits: tuple[float, float] | None = None,
    *,
    build_s: float = 0.0,
    top: float | None = None,
    soft: Timing | None = None,
) -> Estimate:
    """Wall time of every run of the plan at ``rate`` grain-steps/s: pour (:func:`pour_time`,
    with the hopper filling up evenly) and ``SETTLE_TIME`` to settle, or 20 tau of settling for a
    packing read from a file; then each flow until its
    criterion (cycling N grains at the Beverloo rate C (r_f - w)^(5/2), slowed by the wall
    layer's lag :data:`WALL_LAG`, when the criterion needs it; at least the steady windows),
    plus the measurement, capped at the run time.

    A flow also rebuilds its lists whenever its fastest grain has moved half the skin: every
    ``skin / (2 v dt)`` steps at the rain's speed v (:func:`rain_speed`, onto a pile whose top
    is ``top``), each costing ``build_s``. A jam run is taken to jam at 10 tau and stop
    ``jam_window`` later; since when it jams is random, :attr:`Estimate.upper` also gives its time
    should it flow to its ``run_time``. ``soft``: the timing of the soft springs' packing
    (default: the stiff one's figures)."""
    C, w = fits or plan.beverloo_guess
    per = {"stiff": (rate, build_s, top)}
    per["soft"] = (soft.rate, soft.build_s, soft.top) if soft is not None else per["stiff"]
    rows: list[tuple[str, float, float]] = []
    upper: dict[str, float] = {}
    for springs, packing in (("stiff", ""), ("soft", ""), *(("stiff", k) for k in plan.packings)):
        sc = plan.scenario(springs, packing=packing)
        n, dt = sc.grains.n, sc.numerics.dt
        name = f"{springs} packing{' ' + packing if packing else ''}"
        if sc.protocol.packing:
            t_pack = 20.0
            label = f"{name} (settle)"
            steps = t_pack / dt * n
        else:
            t_pour = pour_time(sc)
            t_pack = t_pour + SETTLE_TIME
            label = f"{name} (pour)"
            steps = (0.5 * t_pour + SETTLE_TIME) / dt * n  # the hopper fills up evenly, then settles
        rows.append((label, t_pack, steps / per[springs][0]))
    for spec in plan.runs():
        sc = plan.scenario(spec.springs, spec.changes, spec.packing)
        p, n, dt = sc.protocol, sc.grains.n, sc.numerics.dt
        r, b_s, b_top = per[spec.springs]
        m = C * max(spec.r_f - w, 0.0) ** 2.5
        if spec.group in ("jam", "poured"):
            t = p.run_time if spec.group == "poured" else min(p.run_time, 10.0 + p.jam_window)
            t_flow = 0.0 if spec.group == "poured" else min(t, 10.0)
        else:
            need = (p.steady_windows + 1) * p.steady_window
            if p.flow_criterion in ("cycled", "both"):
                need = max(need, n / m / WALL_LAG if m > 0 else math.inf)
            t = t_flow = min(p.run_time, need + p.measure_time)
        per_build = rain_speed(sc, spec.r_f, b_top) / (0.5 * sc.numerics.skin) * b_s
        rows.append((spec.key, t, t / dt * n / r + t_flow * per_build))
        if spec.group == "jam" and p.run_time > t:  # flowing to its end, rebuilding all along
            upper[spec.key] = p.run_time / dt * n / r + p.run_time * per_build
    soft_txt = "" if soft is None else (f"{soft.what}: {soft.rate / 1e6:.2f} M grain-steps/s, "
                                        f"{soft.build_s * 1e3:.0f} ms per neighbor build")
    return Estimate(rate, timing, rows, build_s, soft_txt, upper)
