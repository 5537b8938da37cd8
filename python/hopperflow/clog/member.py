"""One member of a clogging ensemble: one poured packing opened at one aperture, run through
clog after clog.

:func:`pour_packing` pours and settles packing k (seed ``numerics.seed + k``) with the
scenario's pour protocol (:class:`hopperflow.protocol.HopperRun`, one thread) and saves it
(atomically); every aperture opens the same packings. :func:`run_member` opens packing k at
r_f and repeats, until it has its share of clogs:

1. *avalanche*: run in chunks of ``clog.check_interval``; the grains through the aperture are
   counted as the protocol counts them (one grain diameter below the aperture plane, from the
   unwrapped heights, :func:`hopperflow.protocol.passages`), from the start of the avalanche;
2. *clog*: no grain through for ``clog.window`` and the grains near the aperture at rest
   (:func:`hopperflow.clog.arch.at_rest`); the avalanche size s is the count, its duration the
   time from its start to its last passage. An avalanche still running after
   ``clog.max_avalanche_time`` is ended there and recorded as censored (no clog);
3. *arch*: identified from the contact network (:func:`hopperflow.clog.arch.arch_from_sim`),
   the first ``clog.snapshots`` clogged states written with a per-grain ``arch`` column;
4. *restart* (:mod:`hopperflow.clog.restart`), the grains counted before and after.

Each avalanche records its start (the restart, or the opening), its first and last passage
(``t_first``, ``t_last``, at the resolution of ``clog.check_interval``) and when the clog was
detected; a clog's duration, the time from its last passage to the first passage after its
restart, is set by the protocol (``clog.window`` and the rest test) for "reinsert", "kick"
and "air"; under "vibrate" each clog also records ``clog_duration``, the time it survived
the vibration until the flow resumed (Zuriguel et al. 2014), and ``clog_censored`` when it
had not resumed after ``clog.vibrate_max_time`` (it is then broken as "reinsert" breaks a
clog, so that every clog is timed once).

The first avalanche after the opening is J(D)'s datum: the packing *jams* when it clogs
before ``clog.jam_grains`` grains (default N) have passed, as a hopper of N grains that jams
before it empties (To, Lai & Pak 2001). It is recorded (``first = true``) but left out of
n(s), whose avalanches start from a restart. An avalanche of size 0 (the restart did not
break the clog) is recorded and not counted as a clog; after ``clog.max_restarts`` of them
in a row the member stops, flagged ``stuck``.

Deterministic: everything follows from the packing and the member's seed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hopperflow.clog import restart as rs
from hopperflow.clog.arch import arch_from_sim, rest_from_sim
from hopperflow.clog.config import ClogScenario
from hopperflow.protocol import HopperRun, passages

__all__ = ["MemberSpec", "pour_packing", "run_member"]


@dataclass(frozen=True)
class MemberSpec:
    """One member: packing ``packing`` opened at ``r_f``, until ``clogs`` clogs; ``restart``,
    where given, replaces ``clog.restart`` (the vibrated members of ``clog.vibrated_apertures``)."""

    r_f: float
    packing: int
    clogs: int
    restart: str = ""

    @property
    def key(self) -> str:
        base = f"r_f-{self.r_f:g}/packing-{self.packing:03d}"
        return f"{self.restart}/{base}" if self.restart else base

    @property
    def seed(self) -> int:
        return 1_000_003 * self.packing + round(1000 * self.r_f)


def packing_scenario(cs: ClogScenario, k: int) -> Any:
    sc = cs.scenario
    return sc.updated(
        {"numerics.seed": sc.numerics.seed + k, "numerics.threads": 1, "geometry.r_f": sc.geometry.r_f_pour}
    )


def pour_packing(cs: ClogScenario, k: int, path: Path) -> dict[str, Any]:
    """Pour and settle packing ``k``; save it to ``path`` (atomic). Returns its cost."""
    t0 = time.perf_counter()
    run = HopperRun.new(packing_scenario(cs, k), write=False, outputs=False, threads=1)
    pr = run.pour()
    se = run.settle()
    path.parent.mkdir(parents=True, exist_ok=True)
    run.save_packing(path)
    return {
        "packing": k,
        "wall_s": time.perf_counter() - t0,
        "sim_time": run.time,
        "settled": se.settled,
        "n": pr.n_inserted,
        "steps": int(run.sim.step),
    }


def _snapshot(path: Path, sim: Any, arch_ids: np.ndarray, meta: dict[str, Any]) -> None:
    ids = np.asarray(sim.get("id"))
    tag = np.isin(ids, arch_ids).astype(np.int8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp,
        id=ids,
        x=np.asarray(sim.get("x")),
        v=np.asarray(sim.get("v")),
        radius=np.asarray(sim.get("radius")),
        arch=tag,
        time=float(sim.time),
        step=int(sim.step),
        **{k: np.asarray(v) for k, v in meta.items()},
    )
    tmp.replace(path)


def run_member(
    cs: ClogScenario,
    spec: MemberSpec,
    packing_path: Path,
    *,
    snapshot_dir: Path | None = None,
    max_wall_s: float | None = None,
) -> dict[str, Any]:
    """Run one member (module doc): ``spec.clogs`` clogs after restarts (the first avalanche,
    from the opening, is recorded besides); returns its record: ``avalanches`` (one dict per avalanche),
    ``jammed`` (J(D)), costs. ``max_wall_s`` stops early (flagged ``truncated``)."""
    sc = packing_scenario(cs, spec.packing).updated({"geometry.r_f": spec.r_f})
    c = replace(cs.clog, restart=spec.restart) if spec.restart else cs.clog
    t_wall0 = time.perf_counter()
    run = HopperRun.from_packing(sc, packing_path, write=False, outputs=False, threads=1)
    run.open(spec.r_f)
    sim = run.sim
    hopper = run.state.hopper_id
    h = sc.geometry.height
    d_max = 2.0 * float(np.asarray(sim.get("radius")).max())
    dt = sc.numerics.dt
    chunk = max(1, round(c.check_interval / dt))
    restart = rs.make(c.restart)
    rng = np.random.default_rng(spec.seed)
    ids0 = np.asarray(sim.get("id"), dtype=np.uint64)

    def unwrapped() -> np.ndarray:
        return np.asarray(sim.get("x_unwrapped"))[:, 2].copy()

    avalanches: list[dict[str, Any]] = []
    u_ref = unwrapped()
    t_start = float(sim.time)
    t_last = t_first = t_start
    count = 0
    clogs = 0
    failed_in_row = 0
    first = True
    jammed: bool | None = None
    stuck = truncated = False
    steps0 = int(sim.step)
    wall_mark = time.perf_counter()
    while clogs < spec.clogs:
        if max_wall_s is not None and time.perf_counter() - t_wall0 > max_wall_s:
            truncated = True
            break
        sim.run(chunk)
        now = float(sim.time)
        n = int(passages(u_ref, unwrapped(), -d_max, h).sum())
        if n > count:
            if count == 0:
                t_first = now
            count, t_last = n, now
        censored = now - t_start >= c.max_avalanche_time
        clogged = False
        vmax = math.nan
        if now - t_last >= c.window - 1e-9:
            clogged, vmax, _ = rest_from_sim(
                sim, h, r_f=spec.r_f, rest_radius=c.rest_radius, rest_speed=c.rest_speed
            )
        if not (clogged or censored):
            continue
        rec: dict[str, Any] = {
            "r_f": spec.r_f,
            "packing": spec.packing,
            "index": len(avalanches),
            "first": first,
            "s": count,
            "t_first": t_first if count > 0 else math.nan,
            "clogged": clogged,
            "t_start": t_start,
            "t_last": t_last,
            "t_detect": now,
            "flow_time": t_last - t_start,
            "vmax": vmax,
        }
        if first:
            jammed = clogged and count < cs.jam_grains
        arch = None
        if clogged:
            arch = arch_from_sim(
                sim, h, hopper, r_f=spec.r_f, arch_height=c.arch_height, arch_force=c.arch_force
            )
            if arch is None:
                rec.update(
                    arch_found=False,
                    arch_n=0,
                    arch_span=math.nan,
                    arch_height=math.nan,
                    arch_max_angle=math.nan,
                    arch_n_wall=0,
                    arch_covers=False,
                    arch_below_empty=False,
                )
            else:
                a = arch.record()
                rec.update(
                    arch_found=True, **{f"arch_{k}": v for k, v in a.items() if k != "n"}, arch_n=arch.n
                )
            if snapshot_dir is not None and clogs < c.snapshots and count > 0:
                _snapshot(
                    snapshot_dir / f"{spec.key.replace('/', '-')}-clog-{len(avalanches):04d}.npz",
                    sim,
                    arch.ids if arch is not None else np.zeros(0, np.uint64),
                    {"r_f": spec.r_f, "s": count},
                )
            if count > 0:
                clogs += 0 if first else 1  # the clogs of n(s): after a restart, s > 0
                failed_in_row = 0
            elif not first:
                failed_in_row += 1
        # restart (a censored avalanche flows on: a new one starts here)
        w0 = time.perf_counter()
        r_rec = None
        if clogged:
            ctx = rs.RestartContext(sim, sc, c, spec.r_f, rng, arch)
            if not restart.moves_grains:
                u_ref = unwrapped()
            r_rec = restart.apply(ctx)
            rs.check_conserved(sim, ids0, restart.name)
        rec["restart_grains"] = 0 if r_rec is None else r_rec.grains
        rec["restart_note"] = "" if r_rec is None else r_rec.note
        rec["clog_duration"] = math.nan if r_rec is None else r_rec.duration
        rec["clog_censored"] = False if r_rec is None else r_rec.censored
        now_w = time.perf_counter()
        rec["wall_s"] = now_w - wall_mark
        rec["restart_wall_s"] = now_w - w0
        wall_mark = now_w
        avalanches.append(rec)
        first = False
        if restart.moves_grains or not clogged or (r_rec is not None and r_rec.moved_ids):
            u_ref = unwrapped()
        count = 0
        t_start = t_last = float(sim.time)
        if failed_in_row >= c.max_restarts:
            stuck = True
            break
    return {
        "r_f": spec.r_f,
        "packing": spec.packing,
        "clogs": clogs,
        "jammed": jammed,
        "stuck": stuck,
        "truncated": truncated,
        "avalanches": avalanches,
        "wall_s": time.perf_counter() - t_wall0,
        "steps": int(sim.step) - steps0,
        "sim_time": float(sim.time) - float(run.state.open_time or 0.0),
        "n_grains": int(sim.n),
        "restart": c.restart,
        "vibrated": bool(spec.restart),
    }


def arch_column(sim: Any, arch_ids: np.ndarray) -> np.ndarray:
    """Per grain (id order) 1 for the arch grains, for snapshot writers."""
    return np.isin(np.asarray(sim.get("id")), arch_ids).astype(np.int8)
