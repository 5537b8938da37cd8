"""The sums of one frame: grains and contacts (pairs and walls) smeared over the grid, from a\nsimulation or a checkpoint."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.fields.continuum import Fields
from hopperflow.fields.grid import SUM_KEYS, FloatArray, Grid, _basis, _gauss_legendre, _splat, _tensor_coef


@dataclass
class Sums:
    """Summed fields (:data:`SUM_KEYS`, each (nr, nz)) over ``frames`` frames, with the grid
    and kernel they were made with. Add two with ``+``; :meth:`fields` averages."""

    grid: Grid
    width: float
    frames: int
    data: dict[str, FloatArray]
    t_first: float = math.nan
    t_last: float = math.nan
    cutoff: float = math.inf

    def __add__(self, other: Sums) -> Sums:
        if self.grid != other.grid or self.width != other.width:
            raise ValueError("sums made on different grids or kernels cannot be added")
        return Sums(
            self.grid, self.width, self.frames + other.frames,
            {k: self.data[k] + other.data[k] for k in SUM_KEYS},
            float(np.nanmin([self.t_first, other.t_first])), float(np.nanmax([self.t_last, other.t_last])),
            self.cutoff,
        )

    def fields(self) -> Fields:
        """Time averages (the sums over the number of frames)."""
        if self.frames < 1:
            raise ValueError("no frames summed")
        avg = {k: v / self.frames for k, v in self.data.items()}
        return Fields(self.grid, self.width, self.frames, avg, self.t_first, self.t_last)


def wall_contact_points(sim: Any, x_by_id: FloatArray, ids: NDArray[Any]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The grain-wall contacts of the last force evaluation: (grain centre, contact point on
    the wall, force on the grain), each (M, 3). The contact point is the foot of the grain
    centre on the facet (planes), or on the facet's profile segment clamped to its ends
    (revolution walls: rims at the ends), as the engine finds it (``crates/dem/src/walls.rs``)."""
    wc = sim.wall_contacts()
    gid = np.asarray(wc["id"], dtype=np.int64)
    f = np.asarray(wc["f"], dtype=np.float64).reshape(-1, 3)
    n = gid.size
    xi = x_by_id[np.searchsorted(ids, gid)] if n else np.zeros((0, 3))
    xc = np.empty((n, 3))
    walls = {int(w["id"]): w for w in sim.walls()}
    wall = np.asarray(wc["wall"], dtype=np.int64)
    facet = np.asarray(wc["facet"], dtype=np.int64)
    for wid in np.unique(wall):
        sel = wall == wid
        w = walls[int(wid)]
        p = xi[sel]
        if w["kind"] == "plane":
            nrm = np.asarray(w["normal"], dtype=np.float64)
            nrm = nrm / np.linalg.norm(nrm)
            dist = (p - np.asarray(w["point"], dtype=np.float64)) @ nrm
            xc[sel] = p - dist[:, None] * nrm[None, :]
        else:
            axis = np.asarray(w["axis"], dtype=np.float64)
            prof = np.asarray(w["profile"], dtype=np.float64)
            k = facet[sel]
            a, bb = prof[k], prof[k + 1]
            dx, dy = p[:, 0] - axis[0], p[:, 1] - axis[1]
            rho = np.hypot(dx, dy)
            seg = bb - a
            t = ((rho - a[:, 0]) * seg[:, 0] + (p[:, 2] - a[:, 1]) * seg[:, 1]) / np.sum(seg * seg, axis=1)
            t = np.clip(t, 0.0, 1.0)
            rc, zc = a[:, 0] + t * seg[:, 0], a[:, 1] + t * seg[:, 1]
            safe = np.where(rho > 0, rho, 1.0)
            cx = np.where(rho > 0, dx / safe, 1.0)
            cy = np.where(rho > 0, dy / safe, 0.0)
            xc[sel] = np.column_stack([axis[0] + rc * cx, axis[1] + rc * cy, zc])
    return xi, xc, f


def frame_sums(
    grid: Grid,
    width: float = 0.5,
    *,
    sim: Any = None,
    x: FloatArray | None = None,
    v: FloatArray | None = None,
    radius: FloatArray | None = None,
    mass: FloatArray | None = None,
    period: float | None = None,
    cutoff: float = math.inf,
    time: float = math.nan,
) -> Sums:
    """The sums of one frame: from a ``Simulation`` (grains, and the contacts of its last force
    evaluation, walls included) or from arrays of a snapshot file (grains only: the contact
    stress and traction are then zero). ``period``: the box's period along z (heights are
    wrapped into [grid.z_lo, grid.z_lo + period))."""
    contacts = None
    walls = None
    force = None
    if sim is not None:
        force = np.asarray(sim.get("force"), dtype=np.float64)
        x = np.asarray(sim.get("x"), dtype=np.float64)
        v = np.asarray(sim.get("v"), dtype=np.float64)
        radius = np.asarray(sim.get("radius"), dtype=np.float64)
        mass = np.asarray(sim.get("mass"), dtype=np.float64)
        ids = np.asarray(sim.get("id"), dtype=np.int64)
        contacts = sim.contacts()
        walls = wall_contact_points(sim, x, ids)
        if period is None and bool(sim.periodic[2]):
            period = float(sim.box_hi[2] - sim.box_lo[2])
    if x is None or v is None or radius is None or mass is None:
        raise ValueError("frame_sums needs sim= or x=, v=, radius= and mass=")
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    mass = np.asarray(mass, dtype=np.float64)
    vol = 4.0 / 3.0 * math.pi * np.asarray(radius, dtype=np.float64) ** 3
    out = {k: np.zeros(grid.shape) for k in SUM_KEYS}

    def put(keys: Sequence[str], pts: FloatArray, coef: FloatArray) -> None:
        res = _splat(grid, width, cutoff, pts, coef, period)
        for n, k in enumerate(keys):
            out[k] += res[n]

    # grains: mass, volume, momentum, m v v
    er, et = _basis(x)
    vr, vt, vz = np.sum(v * er, axis=1), np.sum(v * et, axis=1), v[:, 2]
    coef = np.zeros((3, x.shape[0], 9))
    coef[0, :, 0] = mass
    coef[0, :, 1] = vol
    coef[1, :, 2] = mass * vr
    coef[1, :, 3] = mass * vt
    coef[0, :, 4] = mass * vz
    kk = _tensor_coef(mass[:, None] * v, v, er, et)
    coef[:, :, 5:9] = kk[:, :, 0:4]  # m v v is symmetric: rr, tt, zz, rz
    put(("mass", "volume", "p_r", "p_t", "p_z", "k_rr", "k_tt", "k_zz", "k_rz"), x, coef)
    if force is not None:
        coef = np.zeros((3, x.shape[0], 2))
        coef[1, :, 0] = np.sum(force * er, axis=1)
        coef[0, :, 1] = force[:, 2]
        put(("f_r", "f_z"), x, coef)

    def branch_terms(keys: Sequence[str], xi: FloatArray, b: FloatArray, f: FloatArray) -> None:
        if xi.shape[0] == 0:
            return
        length = float(np.max(np.linalg.norm(b, axis=1)))
        q = max(2, math.ceil(1.5 * length / width) + 1)
        s, wq = _gauss_legendre(q)
        pts = (xi[None, :, :] - s[:, None, None] * b[None, :, :]).reshape(-1, 3)
        fr = np.broadcast_to(f[None], (q, *f.shape)).reshape(-1, 3)
        br = np.broadcast_to(b[None], (q, *b.shape)).reshape(-1, 3)
        wr = np.repeat(wq, xi.shape[0])
        e_r, e_t = _basis(pts)
        put(keys, pts, _tensor_coef(fr * wr[:, None], br, e_r, e_t))

    if contacts is not None:
        ids = np.asarray(sim.get("id"), dtype=np.int64)
        xi_c = x[np.searchsorted(ids, np.asarray(contacts["id_i"], dtype=np.int64))]
        nrm = np.asarray(contacts["normal"], dtype=np.float64).reshape(-1, 3)  # from j to i
        ri = radius[np.searchsorted(ids, np.asarray(contacts["id_i"], dtype=np.int64))]
        rj = radius[np.searchsorted(ids, np.asarray(contacts["id_j"], dtype=np.int64))]
        dist = ri + rj - np.asarray(contacts["overlap"], dtype=np.float64)
        b = nrm * dist[:, None]  # r_i - r_j, whatever the periodic images
        f = np.asarray(contacts["fnorm"], dtype=np.float64)[:, None] * nrm + np.asarray(
            contacts["ft"], dtype=np.float64
        ).reshape(-1, 3)
        branch_terms(("c_rr", "c_tt", "c_zz", "c_rz", "c_zr"), xi_c, b, f)
    if walls is not None:
        xi_w, xc, fw = walls
        branch_terms(("w_rr", "w_tt", "w_zz", "w_rz", "w_zr"), xi_w, xi_w - xc, fw)
        if xc.shape[0]:
            e_r, _ = _basis(xc)
            coef = np.zeros((3, xc.shape[0], 2))
            coef[1, :, 0] = np.sum(fw * e_r, axis=1)
            coef[0, :, 1] = fw[:, 2]
            put(("t_r", "t_z"), xc, coef)
    return Sums(grid, float(width), 1, out, float(time), float(time), float(cutoff))


def grid_for(sim: Any, width: float = 0.5, h: float | None = None) -> Grid:
    """A grid over every grain of ``sim`` with 2 w to spare (spacing ``h``, default w / 4)."""
    x = np.asarray(sim.get("x"), dtype=np.float64)
    a = float(np.max(sim.get("radius"))) if x.size else 0.5
    r_max = float(np.max(np.hypot(x[:, 0], x[:, 1]))) + a + 2 * width
    return Grid(r_max, float(np.min(x[:, 2])) - a - 2 * width, float(np.max(x[:, 2])) + a + 2 * width,
                width / 4 if h is None else h)


def sums_from_checkpoint(
    path: str | Path,
    grid: Grid | None = None,
    width: float = 0.5,
    cutoff: float = math.inf,
    relax_time: float = 0.0,
    relax_ke: float = 1e-6,
) -> Sums:
    """The sums of the state in a checkpoint or packing file (:mod:`hopperflow.checkpoint`):
    the simulation is restored and one force evaluation (``run(0)``) gives its contacts.
    ``grid``: default :func:`grid_for` the state. ``relax_time`` > 0: first run it on, 1 tau at
    a time, until the kinetic energy per grain is below ``relax_ke`` or that long has passed
    (the sums' ``t_first`` - the checkpoint's time is how long it ran)."""
    from hopperflow.checkpoint import load_any
    from hopperflow.protocol import HopperRun
    from hopperflow.scenario import Scenario

    ck = load_any(Path(path))
    run = HopperRun._from_checkpoint(ck, Scenario.loads(ck.scenario_toml), write=False, outputs=False)
    try:
        sim = run.sim
        sim.run(0)
        per_tau = max(1, round(1.0 / float(sim.dt)))
        t0 = float(sim.time)
        while float(sim.time) - t0 < relax_time - 1e-9 and sim.kinetic_energy() / max(int(sim.n), 1) >= relax_ke:
            sim.run(per_tau)
        g = grid if grid is not None else grid_for(sim, width)
        return frame_sums(g, width, sim=sim, cutoff=cutoff, time=float(sim.time))
    finally:
        run.close()
