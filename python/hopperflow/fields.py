"""Coarse-grained continuum fields in axisymmetric (r, z) coordinates (Goldhirsch, Granular
Matter 12, 239, 2010; Weinhart et al., Granular Matter 14, 289, 2012; what MercuryCG computes
with its ``RZ`` coordinates and a Gaussian kernel).

Each grain i (mass m_i, centre r_i, velocity v_i) and each contact c (force f_c on grain i,
branch vector b_c: from grain j to grain i for a pair, b = r_i - r_j; from the contact point
on the wall to the grain centre for a wall contact) is smeared with a 3-D Gaussian of width w,

    psi(x) = (2 pi w^2)^(-3/2) exp(-|x|^2 / (2 w^2))     (optionally cut off at ``cutoff`` w),

and the fields are averaged over the azimuth theta about the hopper axis, exactly: with
kappa = r rho_i / w^2 (rho_i the grain's distance from the axis, r the field point's),
(1/2pi) int psi dtheta = (2 pi w^2)^(-3/2) exp(-((r - rho_i)^2 + (z - z_i)^2) / 2w^2) I0e(kappa),
and the cylindrical components of vectors and tensors, whose basis turns with theta, bring in
I1e and I2e (scipy's exponentially scaled Bessel functions). The fields, at the grid's cell
centres (r, z), in units of d, m, g, tau:

- density rho = sum m_i psi, volume fraction phi = sum V_i psi (V_i the grain's volume);
- momentum density p = sum m_i v_i psi, velocity V = p / rho (components r, theta, z);
- kinetic stress sigma^k = sum m_i v_i v_i psi - rho V V (over a time window: the sums
  averaged, then V from the averaged p and rho, so that the fluctuations include the
  temporal ones about the mean flow);
- contact stress sigma^c = sum_c f_c (x) b_c int_0^1 psi(x - r_i + s b_c) ds, the pairs' and
  the wall contacts' terms kept apart (``sigma_pair``, ``sigma_wall``); compressive is
  positive; the line integral by Gauss-Legendre quadrature along the branch;
- the walls' traction density t = sum_walls f_c psi(x - x_c), x_c the contact point on the
  wall (the force the walls exert, smeared where they exert it).

With these definitions the momentum balance is an identity of the coarse graining:

    d(p)/dt + div(sum m v v psi) + div(sigma^c) = rho g + t,

so in a static packing div(sigma) = rho g wherever the walls are farther than a few w, and
in steady flow div(rho V V + sigma^k + sigma^c) = rho g + t. :func:`momentum_residual`
evaluates it on the grid (fourth-order differences, in cylindrical coordinates with the hoop
terms). Components kept: rr, tt (theta theta), zz, rz and zr (the contact stress is not
symmetric with friction); in a flow without swirl the others vanish on average.

Where the data come from: :func:`frame_sums` takes one engine state (a ``Simulation``, e.g.
restored from a checkpoint: :func:`sums_from_checkpoint`) or arrays from snapshot files
(:func:`frame_sums` with ``x``, ``v``, ``radius``, ``mass``; snapshot files hold no contacts,
so from them only rho, phi, V and sigma^k); :class:`FieldRecorder` is an observer of
:mod:`hopperflow.protocol` that sums frames during a run (a :class:`hopperflow.measure.Measurement`:
a window, chunks that survive checkpoints and resumes), written to ``measure/fields.npz``;
:func:`load_fields` reads it back and :meth:`Sums.fields` turns sums into :class:`Fields`.

Checks of what is known (``tests/test_fields.py``, and the report on the reproduction's settled
packing): the integral of rho over the grid is the total mass; in a settled packing
div(sigma) = rho g away from the free surface; sigma_zz saturates with depth in the cylinder
(:func:`janssen_fit`); V_z agrees with the binned v_z(r) profiles (:func:`binned_velocity`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import special

from hopperflow.measure import Measurement, Window
from hopperflow.protocol import RunState

__all__ = [
    "SUM_KEYS",
    "FieldRecorder",
    "Fields",
    "Grid",
    "Janssen",
    "Sums",
    "binned_velocity",
    "frame_sums",
    "grid_for",
    "janssen_fit",
    "load_fields",
    "momentum_residual",
    "recorders",
    "sums_from_checkpoint",
    "wall_contact_points",
]

FloatArray = NDArray[np.float64]

SUM_KEYS = (
    "mass", "volume",
    "p_r", "p_t", "p_z",
    "k_rr", "k_tt", "k_zz", "k_rz",
    "c_rr", "c_tt", "c_zz", "c_rz", "c_zr",
    "w_rr", "w_tt", "w_zz", "w_rz", "w_zr",
    "t_r", "t_z",
    "f_r", "f_z",
)
"""The summed quantities per cell: mass and volume densities, momentum density p, sum m v v psi
(k), the pairs' contact stress (c), the wall contacts' (w), the walls' traction density (t), the
density of the net force on the grains, gravity included (f: m a; zero in a static packing)."""


# ---- the grid ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """Cell centres of a regular (r, z) grid: r = (i + 1/2) h for i < nr, z = z_lo + (j + 1/2) h."""

    r_max: float
    z_lo: float
    z_hi: float
    h: float

    @property
    def nr(self) -> int:
        return max(1, math.ceil(self.r_max / self.h - 1e-9))

    @property
    def nz(self) -> int:
        return max(1, math.ceil((self.z_hi - self.z_lo) / self.h - 1e-9))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.nr, self.nz)

    @property
    def r(self) -> FloatArray:
        return (np.arange(self.nr) + 0.5) * self.h

    @property
    def z(self) -> FloatArray:
        return self.z_lo + (np.arange(self.nz) + 0.5) * self.h

    def cell_volume(self) -> FloatArray:
        """2 pi r h^2 per cell, (nr, nz)."""
        return np.broadcast_to((2.0 * math.pi * self.r * self.h * self.h)[:, None], self.shape).copy()

    def as_array(self) -> FloatArray:
        return np.array([self.r_max, self.z_lo, self.z_hi, self.h])

    @classmethod
    def from_array(cls, a: Any) -> Grid:
        v = np.asarray(a, dtype=np.float64)
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]))


# ---- the kernel ---------------------------------------------------------------------------------


def _gauss_legendre(q: int) -> tuple[FloatArray, FloatArray]:
    s, wq = np.polynomial.legendre.leggauss(q)
    return 0.5 * (s + 1.0), 0.5 * wq


_BESSEL_U = np.linspace(0.0, 40.0, 80001)
"""sqrt(kappa) of the tabulated exponentially scaled Bessel functions (kappa up to 1600)."""
_BESSEL_TABLE = np.stack([special.ive(n, _BESSEL_U**2) for n in range(3)])
_BESSEL_INV_DU = 1.0 / (_BESSEL_U[1] - _BESSEL_U[0])


def _bessel(n: int, kappa: FloatArray) -> FloatArray:
    """exp(-kappa) I_n(kappa), n = 0, 1, 2: linear interpolation in sqrt(kappa) of a table
    (relative error below 1e-8; scipy's functions are 50x slower), scipy beyond it."""
    x = np.sqrt(kappa) * _BESSEL_INV_DU
    i = np.minimum(x.astype(np.int64), _BESSEL_U.size - 2)
    t = x - i
    tab = _BESSEL_TABLE[n]
    out: FloatArray = tab[i] * (1.0 - t) + tab[i + 1] * t
    far = x > _BESSEL_U.size - 1
    if far.any():
        out[far] = special.ive(n, kappa[far])
    return out


def _splat(
    grid: Grid,
    width: float,
    cutoff: float,
    xs: FloatArray,
    coef: FloatArray,
    period: float | None,
    chunk: int = 2048,
) -> FloatArray:
    """Sum over source points s of the azimuth-averaged kernel times coefficients.

    ``xs``: (S, 3) source points; ``coef``: (3, S, C): for output component c the source adds
    base * (coef[0] I0e + coef[1] I1e + coef[2] I2e)(kappa) to every cell, base = (2 pi
    w^2)^(-3/2) exp(-((r - rho_s)^2 + (z - z_s)^2) / 2 w^2), zero beyond ``cutoff`` widths in
    r or z (``math.inf``: the whole Gaussian). The kernel is a product of a function of r and
    one of z, so the sum is a matrix product per Bessel factor. Returns (C, nr, nz)."""
    nr, nz = grid.shape
    ncomp = coef.shape[2]
    out = np.zeros((nz, nr * ncomp))
    rho = np.hypot(xs[:, 0], xs[:, 1])
    z = xs[:, 2].astype(np.float64)
    if period is not None:
        z = grid.z_lo + np.mod(z - grid.z_lo, period)
    w2 = width * width
    norm = (2.0 * math.pi * w2) ** -1.5
    rc, zc = grid.r, grid.z
    for a in range(0, xs.shape[0], chunk):
        b = min(a + chunk, xs.shape[0])
        dr = rc[None, :] - rho[a:b, None]
        dz = zc[None, :] - z[a:b, None]
        gr = norm * np.exp(-(dr * dr) / (2 * w2))  # (S, nr)
        gz = np.exp(-(dz * dz) / (2 * w2))  # (S, nz)
        if math.isfinite(cutoff):
            gr[np.abs(dr) > cutoff * width] = 0.0
            gz[np.abs(dz) > cutoff * width] = 0.0
        kappa = rc[None, :] * rho[a:b, None] / w2
        for j in range(3):
            c = coef[j, a:b]  # (S, C)
            if not np.any(c):
                continue
            fac = gr * _bessel(j, kappa)  # (S, nr)
            wgt = (fac[:, :, None] * c[:, None, :]).reshape(b - a, nr * ncomp)
            out += gz.T @ wgt  # (nz, S) @ (S, nr C): this way round BLAS is fastest
    return np.transpose(out.reshape(nz, nr, ncomp), (2, 1, 0))


def _basis(xs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """e_r and e_theta at the points' azimuths (on the axis: the x and y axes)."""
    phi = np.arctan2(xs[:, 1], xs[:, 0])
    c, s = np.cos(phi), np.sin(phi)
    zero = np.zeros_like(c)
    return np.column_stack([c, s, zero]), np.column_stack([-s, c, zero])


def _tensor_coef(f: FloatArray, b: FloatArray, er: FloatArray, et: FloatArray) -> FloatArray:
    """Coefficients (3, S, 5) of the rr, tt, zz, rz, zr components of f (x) b, for
    :func:`_splat`: theta-averaging cos^2 -> (I0 + I2)/2, sin^2 -> (I0 - I2)/2, cos -> I1."""
    fr, ft, fz = np.sum(f * er, axis=1), np.sum(f * et, axis=1), f[:, 2]
    br, bt, bz = np.sum(b * er, axis=1), np.sum(b * et, axis=1), b[:, 2]
    trr, ttt = fr * br, ft * bt
    coef = np.zeros((3, f.shape[0], 5))
    coef[0, :, 0] = coef[0, :, 1] = 0.5 * (trr + ttt)
    coef[2, :, 0] = 0.5 * (trr - ttt)
    coef[2, :, 1] = -0.5 * (trr - ttt)
    coef[0, :, 2] = fz * bz
    coef[1, :, 3] = fr * bz
    coef[1, :, 4] = fz * br
    return coef


# ---- the sums of one frame ----------------------------------------------------------------------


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


# ---- the fields -------------------------------------------------------------------------------


def _d(f: FloatArray, h: float, axis: int, parity: int | None = None) -> FloatArray:
    """Fourth-order central derivative along ``axis``; along r (axis 0) with ghost cells
    mirrored about the axis with ``parity`` (+1 even, -1 odd), else second order at the ends."""
    g = np.moveaxis(f, axis, 0)
    n = g.shape[0]
    if parity is not None:
        pad = np.concatenate([parity * g[1::-1], g], axis=0)
        lo = 2
    else:
        pad = g
        lo = 0
    out = np.empty_like(g)
    p = pad
    if n >= 5:
        i = np.arange(n) + lo
        inner = (i - 2 >= 0) & (i + 2 < p.shape[0])
        ii = i[inner]
        out[inner] = (-p[ii + 2] + 8 * p[ii + 1] - 8 * p[ii - 1] + p[ii - 2]) / (12 * h)
        rest = ~inner
        if rest.any():
            out[rest] = np.gradient(g, h, axis=0)[rest]
    else:
        out = np.gradient(g, h, axis=0) if n > 1 else np.zeros_like(g)
    return np.moveaxis(out, 0, axis)


@dataclass
class Fields:
    """Time-averaged fields on a :class:`Grid` (each array (nr, nz)): see the module doc."""

    grid: Grid
    width: float
    frames: int
    sums: dict[str, FloatArray]
    t_first: float = math.nan
    t_last: float = math.nan
    min_density: float = 1e-3
    _cache: dict[str, FloatArray] = field(default_factory=dict, repr=False)

    @property
    def density(self) -> FloatArray:
        return self.sums["mass"]

    @property
    def volume_fraction(self) -> FloatArray:
        return self.sums["volume"]

    def velocity(self) -> dict[str, FloatArray]:
        """V_r, V_t, V_z = p / rho (NaN where rho < ``min_density``)."""
        rho = self.density
        ok = rho > self.min_density
        return {c: np.where(ok, self.sums[f"p_{c}"] / np.where(ok, rho, 1.0), np.nan) for c in ("r", "t", "z")}

    def kinetic_stress(self) -> dict[str, FloatArray]:
        """sum m v v psi - rho V V: rr, tt, zz, rz (= zr)."""
        vel = {k: np.nan_to_num(a) for k, a in self.velocity().items()}
        rho = self.density
        out = {
            "rr": self.sums["k_rr"] - rho * vel["r"] ** 2,
            "tt": self.sums["k_tt"] - rho * vel["t"] ** 2,
            "zz": self.sums["k_zz"] - rho * vel["z"] ** 2,
            "rz": self.sums["k_rz"] - rho * vel["r"] * vel["z"],
        }
        out["zr"] = out["rz"]
        return out

    def contact_stress(self, walls: bool = True) -> dict[str, FloatArray]:
        """Pairs' contact stress, plus the wall contacts' term (``walls``): rr, tt, zz, rz, zr."""
        return {
            c: self.sums[f"c_{c}"] + (self.sums[f"w_{c}"] if walls else 0.0) for c in ("rr", "tt", "zz", "rz", "zr")
        }

    def stress(self) -> dict[str, FloatArray]:
        """Total stress sigma^k + sigma^c (walls' term included)."""
        k, c = self.kinetic_stress(), self.contact_stress()
        return {a: k[a] + c[a] for a in c}

    def pressure(self) -> FloatArray:
        s = self.stress()
        p: FloatArray = (s["rr"] + s["tt"] + s["zz"]) / 3.0
        return p

    def integral(self, f: FloatArray) -> float:
        """int f dV over the grid (2 pi r dr dz)."""
        return float(np.sum(f * self.grid.cell_volume()))

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        arrays: dict[str, Any] = {f"sum_{k}": v for k, v in self.sums.items()}
        np.savez_compressed(
            p, grid=self.grid.as_array(), width=self.width, frames=self.frames,
            t_first=self.t_first, t_last=self.t_last, **arrays,
        )
        return p


def momentum_residual(
    fl: Fields, g: Sequence[float] = (0.0, 0.0, -1.0), traction: bool = True, inertia: bool = False
) -> dict[str, FloatArray]:
    """The momentum balance's residual, components r and z, on the grid:

    - default: div(sum m v v psi + sigma^c) - rho g - t, the balance of a static packing or of
      steady flow (d p / dt neglected: zero at rest, and on average in steady flow);
    - ``inertia=True``: div(sigma^c) - rho g - t + sum F_i psi (F_i the net force on grain i,
      m_i a_i), which holds at every instant whatever the motion: what is left is the
      numerical error (quadrature, finite differences, kernel cut-off).

    ``traction=False`` leaves out the walls' traction t (then it holds only away from the
    walls). Also returns the divergences ``div_r``, ``div_z``."""
    c = fl.contact_stress()
    if inertia:
        tot = c
    else:
        k = {a: fl.sums[f"k_{a}"] if a != "zr" else fl.sums["k_rz"] for a in ("rr", "tt", "zz", "rz", "zr")}
        tot = {a: k[a] + c[a] for a in k}
    h = fl.grid.h
    r = fl.grid.r[:, None]
    div_r = _d(tot["rr"], h, 0, +1) + _d(tot["rz"], h, 1) + (tot["rr"] - tot["tt"]) / r
    div_z = _d(tot["zr"], h, 0, -1) + _d(tot["zz"], h, 1) + tot["zr"] / r
    rho = fl.density
    gz = float(g[2])  # an axisymmetric field has no horizontal gravity
    res_r = div_r - (fl.sums["t_r"] if traction else 0.0)
    res_z = div_z - rho * gz - (fl.sums["t_z"] if traction else 0.0)
    if inertia:
        res_r = res_r + fl.sums["f_r"]
        res_z = res_z + fl.sums["f_z"]
    return {"r": res_r, "z": res_z, "div_r": div_r, "div_z": div_z}


# ---- Janssen ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Janssen:
    """sigma_zz averaged over the cross-section of the cylinder against depth below the free
    surface, fitted with Janssen's rho g lambda (1 - exp(-(z_s - z) / lambda))."""

    length: float
    """Fitted Janssen length lambda [d]."""
    length_err: float
    surface: float
    """Fitted z_s [d] (where the saturating curve starts)."""
    density: float
    """Mean density of the column [m/d^3] (measured, fixed in the fit)."""
    k_wall: float
    """Janssen's K measured: the walls' normal stress over the cross-section's mean sigma_zz."""
    mu_mobilised: float
    """Wall shear over wall normal stress in the column (the friction the wall uses)."""
    length_measured_k: float
    """R / (2 mu_mobilised K_wall): Janssen's formula with the measured K and friction."""
    length_rankine: float
    """R / (2 mu_w (1 - sin(atan mu))): the formula with Rankine's K and full wall friction."""
    hydrostatic_ratio: float
    """Mean sigma_zz at the bottom of the fitted range over rho g times its depth (1: no wall support)."""
    rms_misfit: float
    """RMS of (fit - data) over the data's largest value."""
    z: FloatArray
    sigma_zz: FloatArray


def janssen_fit(
    fl: Fields,
    radius: float,
    z_lo: float,
    z_hi: float | None = None,
    mu_wall: float = 0.5,
    g: float = 1.0,
    surface_margin: float | None = None,
) -> Janssen:
    """Fit Janssen's law to the column of a cylinder of ``radius`` between ``z_lo`` and the free
    surface (found as where the cross-section's volume fraction falls below half of its value in
    the column; ``surface_margin``, default 3 w, below it); K and the mobilised friction from
    the wall contacts' stress at the wall: sigma^w_rr and sigma^w_zr summed over the last
    cells inside the wall."""
    from scipy.optimize import curve_fit

    gr = fl.grid
    inside = gr.r < radius
    vol = gr.cell_volume()[inside]
    area = np.sum(vol, axis=0)
    sig = fl.contact_stress()
    szz = np.sum(sig["zz"][inside] * vol, axis=0) / area
    rho = np.sum(fl.density[inside] * vol, axis=0) / area
    phi = np.sum(fl.volume_fraction[inside] * vol, axis=0) / area
    z = gr.z
    col = (z > z_lo) & (phi > 0.3)
    if not col.any():
        raise ValueError("no packed column above z_lo")
    phi_col = float(np.median(phi[col]))
    top = z[(z > z_lo) & (phi > 0.5 * phi_col)].max()
    margin = 3.0 * fl.width if surface_margin is None else surface_margin
    hi = top - margin if z_hi is None else min(z_hi, top - margin)
    sel = (z >= z_lo) & (z <= hi)
    zs, ss = z[sel], szz[sel]
    rho_c = float(np.mean(rho[sel]))

    def model(zz: FloatArray, lam: float, z0: float) -> FloatArray:
        out: FloatArray = rho_c * g * lam * (1.0 - np.exp(-(z0 - zz) / lam))
        return out

    p, cov = curve_fit(model, zs, ss, p0=(radius, top), maxfev=20000)
    lam, z0 = float(p[0]), float(p[1])
    lam_err = float(math.sqrt(cov[0, 0])) if np.all(np.isfinite(cov)) else math.nan
    misfit = float(np.sqrt(np.mean((model(zs, lam, z0) - ss) ** 2)) / np.max(np.abs(ss)))
    k_wall, mu_mob = _wall_ratios(fl, radius, sel, szz)
    length_k = radius / (2.0 * mu_mob * k_wall) if mu_mob > 0 and k_wall > 0 else math.nan
    rankine = radius / (2.0 * mu_wall * (1.0 - math.sin(math.atan(mu_wall))))
    depth = z0 - zs[0]
    hyd = float(ss[0] / (rho_c * g * depth)) if depth > 0 else math.nan
    return Janssen(lam, lam_err, z0, rho_c, k_wall, mu_mob, length_k, rankine, hyd, misfit, zs, ss)


def vol_r(gr: Grid) -> FloatArray:
    """2 pi r h per radial cell (the cell's area in a horizontal plane over h)."""
    out: FloatArray = 2.0 * math.pi * gr.r * gr.h
    return out


def _wall_ratios(fl: Fields, radius: float, sel: NDArray[np.bool_], szz: FloatArray) -> tuple[float, float]:
    """K = (wall normal stress) / (mean sigma_zz) and mu = (wall shear) / (wall normal stress)
    over the heights ``sel``, from the walls' traction density t (the force the walls exert
    per volume, smeared over w about the contact points): integrated across the wall it is
    the force per wall area."""
    gr = fl.grid
    band = gr.r > radius - 3.0 * fl.width
    a = vol_r(gr)[band, None]
    # per unit height: sum over r of t * 2 pi r h (force per height); over 2 pi R: per area
    tn = -np.sum(fl.sums["t_r"][band] * a, axis=0) / (2.0 * math.pi * radius)
    ts = np.sum(fl.sums["t_z"][band] * a, axis=0) / (2.0 * math.pi * radius)
    n = float(np.sum(tn[sel]))
    s = float(np.sum(ts[sel]))
    k = n / float(np.sum(szz[sel])) if np.sum(szz[sel]) > 0 else math.nan
    mu = s / n if n > 0 else math.nan
    return k, mu


# ---- comparison with binned profiles -------------------------------------------------------------


def binned_velocity(fl: Fields, r_edges: Sequence[float], z_lo: float, z_hi: float) -> FloatArray:
    """The mass-weighted mean V_z of the cells in radial bins ``r_edges`` between heights z_lo
    and z_hi: int p_z dV / int rho dV over each bin (comparable with
    :class:`hopperflow.measure.VelocityProfile`'s bins)."""
    gr = fl.grid
    vol = gr.cell_volume()
    zsel = (gr.z >= z_lo) & (gr.z < z_hi)
    out = np.full(len(r_edges) - 1, np.nan)
    for k in range(len(r_edges) - 1):
        rs = (gr.r >= r_edges[k]) & (gr.r < r_edges[k + 1])
        m = np.sum((fl.density * vol)[np.ix_(rs, zsel)])
        if m > 0:
            out[k] = np.sum((fl.sums["p_z"] * vol)[np.ix_(rs, zsel)]) / m
    return out


# ---- on the fly ---------------------------------------------------------------------------------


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
