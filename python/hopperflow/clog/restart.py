"""Restart protocols: how a clog is broken so that the hopper flows again.

Chosen by ``clog.restart``; each is a :class:`Restart` with ``apply(ctx)`` that changes the
running simulation and returns a :class:`RestartRecord`. Every restart conserves the grains:
the same ids before and after (checked by :func:`check_conserved` after each one).

- ``"reinsert"`` (:class:`Reinsert`): the arch grains are taken out and put back at the top,
  at random non-overlapping positions in a band above every grain present and below the top
  of the box (as the pour's batches, :func:`hopperflow.pour.insert_band`), falling at
  ``protocol.pour_speed``, without spin. The simulation is rebuilt from its snapshot with the
  new positions (the contact memory of the moved grains dropped, a neighbor rebuild forced),
  so the others keep their tangential springs. With no arch identified, the grains of the
  lowest layer over the outlet are moved instead (the record says so).
- ``"kick"`` (:class:`Kick`): the grains within ``r_f + restart_radius`` of the aperture centre
  get ``kick_speed`` upward added to their velocity (``Simulation.set_state``).
- ``"air"`` (:class:`AirPulse`): an upward force ``air_force`` m g on each grain within
  ``r_f + restart_radius`` of the aperture centre, for ``air_time``. The binding has no
  per-grain external force, so it is applied by Strang splitting of the extra force: every
  k = ``air_steps`` steps the grains then in the region get half its impulse, a k dt / 2,
  before the k engine steps and the other half after them. For a constant force this is
  exact at the interval's ends (a free grain's velocity and height after the pulse are those
  of the continuous force, to round-off: tested); inside an interval a pushed grain is ahead
  by at most a k dt / 2 in velocity and a (k dt)^2 / 8 in position (:func:`air_error_bound`;
  for a = 2 g, k = 5, dt = 2e-3 tau: 1e-2 sqrt(gd) and 2.5e-5 d, 400 times below the soft
  contacts' overlaps of ~1e-2 d), so the engine's contact forces, evaluated there, differ by
  that much: second order in k dt overall. A grain that enters or leaves the region does so
  up to k steps late.
- ``"vibrate"`` (:class:`Vibrate`): every wall (after the opening: the hopper) vibrates
  vertically, z_w(t) = A - A cos(omega (t - t_c)) (LAMMPS' ``fix wall/gran ... wiggle``:
  from rest at its place, Gamma = A omega^2 / g, ``Simulation.set_wall_motion``; the
  contact law takes the grains' velocity relative to the wall), from the clog's detection
  t_c until a grain passes the counting level again (checked every ``check_interval`` or a
  quarter period, whichever is shorter) or ``vibrate_max_time`` has passed; the vibration
  then runs on to the end of its period (the walls back at their place, at rest, to within
  A (omega dt)^2 / 2) and stops. The record's ``duration`` is the time vibrated until the
  flow resumed (the time the arch survives the vibration, the T of Zuriguel et al. 2014),
  ``censored`` when it had not resumed by ``vibrate_max_time``.

New protocols subclass :class:`Restart` and register in :data:`PROTOCOLS`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hopperflow.clog.arch import Arch, lowest_layer, wrapped_z
from hopperflow.clog.config import ClogConfig
from hopperflow.pour import Band, insert_band
from hopperflow.protocol import passages
from hopperflow.scenario import Scenario, ScenarioError

__all__ = [
    "PROTOCOLS",
    "AirPulse",
    "Kick",
    "Reinsert",
    "Restart",
    "RestartContext",
    "RestartRecord",
    "Vibrate",
    "make",
    "move_grains",
]

FloatArray = NDArray[np.float64]

#: Snapshot entries of the contact records of grain pairs and of grain-wall contacts.
_PAIR_KEYS = (
    "pair_id_a",
    "pair_id_b",
    "pair_s",
    "pair_impulse",
    "pair_start_step",
    "pair_touching",
    "pair_roll",
)
_WALL_KEYS = (
    "wall_grain",
    "wall_wall",
    "wall_facet",
    "wall_s",
    "wall_impulse",
    "wall_start_step",
    "wall_touching",
    "wall_roll",
)


@dataclass
class RestartContext:
    """What a restart may use: the simulation, the settings, the arch found (or None)."""

    sim: Any
    scenario: Scenario
    clog: ClogConfig
    r_f: float
    rng: np.random.Generator
    arch: Arch | None


@dataclass
class RestartRecord:
    """What a restart did."""

    protocol: str
    grains: int
    """Grains moved, kicked or pushed."""
    steps: int = 0
    """Timesteps the restart itself ran (the air pulse)."""
    note: str = ""
    moved_ids: list[int] = field(default_factory=list)
    duration: float = math.nan
    """"vibrate": the time vibrated until the flow resumed (the clog's duration)."""
    censored: bool = False
    """"vibrate": the flow had not resumed after ``vibrate_max_time`` (``duration`` is a lower bound)."""


class Restart(ABC):
    """A restart protocol (see the module doc)."""

    name: ClassVar[str] = ""
    moves_grains: ClassVar[bool] = False
    """True when grains jump (the passage count restarts from the new positions)."""

    @abstractmethod
    def apply(self, ctx: RestartContext) -> RestartRecord: ...


def _height_z(sim: Any, height: float) -> FloatArray:
    return wrapped_z(np.asarray(sim.get("x_unwrapped"))[:, 2], height)


def _near(sim: Any, height: float, r_f: float, reach: float) -> NDArray[np.bool_]:
    x = np.asarray(sim.get("x_unwrapped"), dtype=np.float64).copy()
    x[:, 2] = wrapped_z(x[:, 2], height)
    r = np.asarray(sim.get("radius"))
    out: NDArray[np.bool_] = (np.linalg.norm(x, axis=1) < r_f + reach) & (x[:, 2] > -r)
    return out


def move_grains(sim: Any, ids: NDArray[np.uint64], x: FloatArray, v: FloatArray) -> None:
    """Put the grains ``ids`` at ``x`` with velocity ``v`` and no spin, through the snapshot:
    their contact records (pairs and walls) dropped, a neighbor rebuild forced; the other
    grains keep theirs. The new positions must not overlap any grain."""
    s = sim.snapshot()
    sid = np.asarray(s["id"], dtype=np.uint64)
    order = {int(g): k for k, g in enumerate(sid.tolist())}
    rows = np.array([order[int(g)] for g in ids.tolist()], dtype=np.int64)
    moved = np.zeros(sid.size, dtype=bool)
    moved[rows] = True
    for key, val in (("x", x), ("v", v)):
        a = np.array(s[key], copy=True)
        a[rows] = val
        s[key] = a
    for key in ("omega", "force", "torque"):
        a = np.array(s[key], copy=True)
        a[rows] = 0.0
        s[key] = a
    f = np.array(s["force"], copy=True)
    g = np.asarray(s["gravity"], dtype=np.float64)
    f[rows] = np.asarray(s["mass"])[rows, None] * g[None, :]
    s["force"] = f
    if np.asarray(s["x_ref"]).shape[0] == sid.size:
        xr = np.array(s["x_ref"], copy=True)
        xr[rows] = x
        s["x_ref"] = xr
    gone = set(map(int, ids.tolist()))
    a, b = np.asarray(s["pair_id_a"]), np.asarray(s["pair_id_b"])
    keep = np.array(
        [not (int(p) in gone or int(q) in gone) for p, q in zip(a.tolist(), b.tolist(), strict=True)],
        dtype=bool,
    ).reshape(-1)
    for key in _PAIR_KEYS:
        if key in s:  # (pair_roll: absent in snapshots of older versions)
            s[key] = np.asarray(s[key])[keep]
    wg = np.asarray(s["wall_grain"])
    keep_w = np.array([int(p) not in gone for p in wg.tolist()], dtype=bool).reshape(-1)
    for key in _WALL_KEYS:
        if key in s:
            s[key] = np.asarray(s[key])[keep_w]
    s["force_rebuild"] = True
    sim.restore(s)


class Reinsert(Restart):
    """The arch grains taken out and put back at the top (module doc)."""

    name = "reinsert"
    moves_grains = True

    def apply(self, ctx: RestartContext) -> RestartRecord:
        sim, sc = ctx.sim, ctx.scenario
        g, p = sc.geometry, sc.protocol
        h = g.height
        ids_all = np.asarray(sim.get("id"), dtype=np.uint64)
        r_all = np.asarray(sim.get("radius"))
        note = ""
        if ctx.arch is not None and ctx.arch.n > 0:
            ids = ctx.arch.ids
        else:
            x = np.asarray(sim.get("x_unwrapped"), dtype=np.float64).copy()
            x[:, 2] = wrapped_z(x[:, 2], h)
            ids = ids_all[lowest_layer(x, r_all, r_f=ctx.r_f, arch_height=ctx.clog.arch_height)]
            note = "no arch identified: the lowest layer over the outlet moved"
        if ids.size == 0:
            return RestartRecord(self.name, 0, note="nothing to move")
        idx = np.searchsorted(ids_all, ids)
        diam = 2.0 * r_all[idx]
        d_max = 2.0 * float(r_all.max())
        xs = np.asarray(sim.get("x_unwrapped"), dtype=np.float64).copy()
        xs[:, 2] = np.mod(xs[:, 2], h)
        others = np.ones(ids_all.size, dtype=bool)
        others[idx] = False
        z_hi = h - 1.0 * sc.grains.diameter - 0.5 * d_max
        speed = np.linalg.norm(np.asarray(sim.get("v")), axis=1)
        resting = others & (speed < 0.5 * max(p.pour_speed, 1.0)) & (xs[:, 2] < h - p.pour_band)
        z_pile = float(xs[resting, 2].max()) if np.any(resting) else 0.0
        z_lo = max(h - p.pour_band, z_pile + d_max + 0.01)
        if z_hi - z_lo < 0.25:
            z_lo = z_hi - 0.25
        near = others & (xs[:, 2] > z_lo - d_max)
        band = Band(g.radius, z_lo, z_hi)
        batch = insert_band(
            ctx.rng, band, diam, obstacles_x=xs[near], obstacles_r=r_all[near], attempts_per_grain=400
        )
        if len(batch) < ids.size:
            raise ScenarioError(
                "protocol.pour_band",
                p.pour_band,
                f'clog restart "reinsert": room for only {len(batch)} of the {ids.size} arch grains in the band '
                f"z in [{z_lo:.2f}, {z_hi:.2f}] d above the pile; make the box taller (geometry.height) or the band deeper",
            )
        # insert_band places the largest first: match each placed grain to one of that diameter.
        pos = np.empty((ids.size, 3))
        free = list(range(ids.size))
        for xk, dk in zip(batch.x, batch.diameter, strict=True):
            j = min(free, key=lambda m: abs(diam[m] - dk))
            free.remove(j)
            pos[j] = xk
        v = np.zeros((ids.size, 3))
        v[:, 2] = -p.pour_speed
        move_grains(sim, ids, pos, v)
        return RestartRecord(self.name, int(ids.size), note=note, moved_ids=[int(i) for i in ids.tolist()])


class Kick(Restart):
    """An upward velocity to the grains near the aperture (module doc)."""

    name = "kick"

    def apply(self, ctx: RestartContext) -> RestartRecord:
        sim = ctx.sim
        near = _near(sim, ctx.scenario.geometry.height, ctx.r_f, ctx.clog.restart_radius)
        v = np.array(sim.get("v"), dtype=np.float64)
        v[near, 2] += ctx.clog.kick_speed
        sim.set_state(v=v)
        return RestartRecord(self.name, int(near.sum()))


class AirPulse(Restart):
    """An upward body force near the outlet for a while, as velocity changes (module doc)."""

    name = "air"

    def apply(self, ctx: RestartContext) -> RestartRecord:
        sim, c = ctx.sim, ctx.clog
        dt = float(sim.dt)
        total = max(1, round(c.air_time / dt))
        h = ctx.scenario.geometry.height
        done = 0
        touched = np.zeros(int(sim.n), dtype=bool)
        while done < total:
            k = min(c.air_steps, total - done)
            near = _near(sim, h, ctx.r_f, c.restart_radius)
            touched |= near
            half = 0.5 * c.air_force * k * dt
            v = np.array(sim.get("v"), dtype=np.float64)
            v[near, 2] += half  # Strang splitting: half the impulse before the k steps ...
            sim.set_state(v=v)
            sim.run(k)
            v = np.array(sim.get("v"), dtype=np.float64)
            v[near, 2] += half  # ... and half after, to the same grains
            sim.set_state(v=v)
            done += k
        return RestartRecord(self.name, int(touched.sum()), steps=total)


class Vibrate(Restart):
    """The walls vibrated vertically until the flow resumes (module doc)."""

    name = "vibrate"

    def apply(self, ctx: RestartContext) -> RestartRecord:
        sim, c = ctx.sim, ctx.clog
        h = ctx.scenario.geometry.height
        dt = float(sim.dt)
        period = 1.0 / c.vibrate_frequency
        d_max = 2.0 * float(np.asarray(sim.get("radius")).max())
        touching = int(np.unique(np.asarray(sim.wall_contacts()["id"])).size)
        t0 = float(sim.time)
        sim.set_wall_motion(
            None, c.vibration_amplitude, period, direction=(0.0, 0.0, 1.0), start=t0, waveform="one_minus_cos"
        )
        u0 = np.asarray(sim.get("x_unwrapped"))[:, 2].copy()
        chunk = max(1, round(min(c.check_interval, 0.25 * period) / dt))
        steps = 0
        resumed = False
        while True:
            sim.run(chunk)
            steps += chunk
            now = float(sim.time)
            u = np.asarray(sim.get("x_unwrapped"))[:, 2]
            if passages(u0, u, -d_max, h).sum() > 0:
                resumed = True
                break
            if now - t0 >= c.vibrate_max_time - 1e-9:
                break
        duration = now - t0
        # On to the end of the period: the walls stop at their place, at rest.
        t_end = t0 + math.ceil(duration / period - 1e-9) * period
        rest = max(0, round((t_end - now) / dt))
        if rest:
            sim.run(rest)
            steps += rest
        sim.clear_wall_motion(None)
        note = (
            f"A = {c.vibration_amplitude:.4g} d, f = {c.vibrate_frequency:.4g}/tau, "
            f"Gamma = {c.vibration_gamma:.3g}"
        )
        if resumed:
            return RestartRecord(self.name, touching, steps=steps, note=note, duration=duration)
        # Censored: the clog is recorded once, its duration a lower bound, and broken as
        # "reinsert" breaks one, so that it is not vibrated again and counted as another clog.
        moved = Reinsert().apply(ctx)
        return RestartRecord(
            self.name,
            moved.grains,
            steps=steps,
            note=note
            + f"; censored: not broken after clog.vibrate_max_time, then broken by reinserting its {moved.grains} "
            "arch grains"
            + (f" ({moved.note})" if moved.note else ""),
            moved_ids=moved.moved_ids,
            duration=duration,
            censored=True,
        )


#: Restart protocols by ``clog.restart``.
PROTOCOLS: dict[str, type[Restart]] = {"reinsert": Reinsert, "kick": Kick, "air": AirPulse, "vibrate": Vibrate}


def make(name: str) -> Restart:
    """The restart protocol ``name``; anything unknown is a ConfigError."""
    if name not in PROTOCOLS:
        raise ScenarioError("clog.restart", name, "must be one of " + ", ".join(f'"{k}"' for k in PROTOCOLS))
    return PROTOCOLS[name]()


def check_conserved(sim: Any, ids_before: NDArray[np.uint64], protocol: str) -> None:
    """Raise when a restart changed the set of grains (it must conserve them)."""
    ids = np.asarray(sim.get("id"), dtype=np.uint64)
    if ids.shape != ids_before.shape or not np.array_equal(ids, ids_before):
        raise RuntimeError(
            f"clog restart {protocol!r} changed the grains: {ids_before.size} before, {ids.size} after"
        )


def air_error_bound(clog: ClogConfig, dt: float) -> tuple[float, float]:
    """(velocity, position) by which a pushed grain is ahead of the continuous force's inside
    one interval of k = ``air_steps`` steps: a k dt / 2 and a (k dt)^2 / 8; none at the
    interval's ends, for a grain whose other forces do not change (Strang splitting)."""
    step = clog.air_steps * dt
    return 0.5 * clog.air_force * step, 0.125 * clog.air_force * step * step if math.isfinite(
        step
    ) else math.inf
