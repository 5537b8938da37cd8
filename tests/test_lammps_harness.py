"""Tests of tests/lammps_harness.py against docs/contact-model.md, evaluated by hand.

The small reference evaluator below implements the contact law of contact-model.md with the
velocity-Verlet order of LAMMPS' fix nve/sphere (forces use half-step velocities; the force
computation of run's setup does not update the shear history).  Everything is skipped when
the lammps package cannot be loaded.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

try:
    import lammps_harness as lh
except ImportError:  # tests/ imported as a package
    from tests import lammps_harness as lh  # type: ignore[no-redef, import-not-found]

FloatArray = NDArray[np.float64]

KN = 4.0e5
KT = KN * 2.0 / 7.0
GN = 100.0
MU = 0.5
DT = 1.0e-4
RHO_UNIT = 6.0 / np.pi  # density giving m = 1 for d = 1
ZWALL = "fix w all wall/gran hertz/history 4.0e5 NULL 100.0 NULL 0.5 0 zplane 0.0 NULL"
HOPPER_WALLS = [
    "region cone cone z 0 0 3.0 10.0 0 50 open 1 open 2 units box",
    "region cyl cylinder z 0 0 10.0 50 160 open 1 open 2 units box",
    "region hopper union 2 cone cyl",
    "fix walls all wall/gran/region hertz/history 4.0e5 NULL 100.0 NULL 0.5 0 region hopper",
]


@pytest.fixture(scope="module", autouse=True)
def _need_lammps() -> None:
    try:
        lh.load_lammps()
    except lh.LammpsUnavailable as exc:
        pytest.skip(f"LAMMPS unavailable: {exc}")


def shared_reference() -> Path:
    env = os.environ.get("HOPPERFLOW_SHARED")
    base = Path(env) if env else Path(__file__).resolve().parents[2] / "shared"
    return base / "reference"


# ---------------------------------------------------------------------------------------
# reference evaluator (contact-model.md), small N, brute force
# ---------------------------------------------------------------------------------------


def _contact(
    n: FloatArray,
    delta: float,
    vr: FloatArray,
    wsum: FloatArray,
    reff: float,
    meff: float,
    s: FloatArray,
    update: bool,
    lammps_wall_slip: bool = False,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One contact of contact-model.md: returns (F_n vector, F_t vector, s_new) on body i.

    n: unit normal pointing to i; delta: overlap; vr = v_i - v_j; wsum = R_i w_i + R_j w_j;
    reff: R_i R_j / (R_i + R_j) (R_i for a flat wall); meff: effective mass.
    lammps_wall_slip: reproduce LAMMPS 22Jul2025 fix wall/gran hertz/history, which after a
    Coulomb slip stores s = -F_t / K_t (missing the Hertz factor h), instead of the spec's
    s = (mu|F_n|/|F_t|) s (gamma_t = 0), i.e. the next step's wall friction starts from
    h * mu |F_n| instead of mu |F_n|.
    """
    vn = float(vr @ n)
    vt = vr - vn * n
    vtr = vt + np.cross(n, wsum)
    h = np.sqrt(delta * reff)
    fn = h * (KN * delta - meff * GN * vn)
    s = s.copy()
    if update:
        s = s + vtr * DT
    smag = float(np.linalg.norm(s))
    if update:
        s = s - float(s @ n) * n
    ft = -h * (KT * s)  # gamma_t = 0
    fsmag = float(np.linalg.norm(ft))
    if fsmag > MU * abs(fn):
        if smag != 0.0:
            ratio = MU * abs(fn) / fsmag
            ft = ratio * ft
            s = -ft / KT if lammps_wall_slip else ratio * s  # gamma_t = 0
        else:
            ft = np.zeros(3)
    return fn * n, ft, s


class RefSystem:
    """N spheres, optional flat wall z = 0 (below), optional gravity; history keyed by ids."""

    def __init__(
        self,
        x: FloatArray,
        v: FloatArray,
        w: FloatArray,
        radius: FloatArray,
        mass: FloatArray,
        *,
        zwall: bool,
        gravity: bool,
        lammps_wall_slip: bool = True,
    ) -> None:
        self.lammps_wall_slip = lammps_wall_slip
        self.x, self.v, self.w = x.copy(), v.copy(), w.copy()
        self.r, self.m = radius.copy(), mass.copy()
        self.zwall, self.gravity = zwall, gravity
        self.hist: dict[tuple[int, int], FloatArray] = {}
        self.f = np.zeros_like(x)
        self.t = np.zeros_like(x)
        self.pair_f = np.zeros_like(x)

    def forces(self, update: bool) -> None:
        n_at = len(self.r)
        f = np.zeros((n_at, 3))
        t = np.zeros((n_at, 3))
        alive: set[tuple[int, int]] = set()
        for i in range(n_at):
            for j in range(i + 1, n_at):
                d = self.x[i] - self.x[j]
                rr = float(np.linalg.norm(d))
                delta = self.r[i] + self.r[j] - rr
                if delta <= 0.0:
                    continue
                key = (i, j)
                alive.add(key)
                nrm = d / rr
                reff = self.r[i] * self.r[j] / (self.r[i] + self.r[j])
                meff = self.m[i] * self.m[j] / (self.m[i] + self.m[j])
                wsum = self.r[i] * self.w[i] + self.r[j] * self.w[j]
                s0 = self.hist.get(key, np.zeros(3))
                fnv, ftv, s = _contact(
                    nrm, delta, self.v[i] - self.v[j], wsum, reff, meff, s0, update
                )
                self.hist[key] = s
                f[i] += fnv + ftv
                f[j] -= fnv + ftv
                tq = np.cross(nrm, ftv)
                t[i] -= self.r[i] * tq
                t[j] -= self.r[j] * tq
        self.pair_f = f.copy()
        if self.zwall:
            for i in range(n_at):
                dz = self.x[i, 2]
                delta = self.r[i] - dz
                if delta <= 0.0:
                    continue
                key = (i, -1)
                alive.add(key)
                nrm = np.array([0.0, 0.0, 1.0])
                s0 = self.hist.get(key, np.zeros(3))
                fnv, ftv, s = _contact(
                    nrm,
                    delta,
                    self.v[i],
                    self.r[i] * self.w[i],
                    self.r[i],
                    self.m[i],
                    s0,
                    update,
                    self.lammps_wall_slip,
                )
                self.hist[key] = s
                f[i] += fnv + ftv
                t[i] -= self.r[i] * np.cross(nrm, ftv)
        self.hist = {k: s for k, s in self.hist.items() if k in alive}
        if self.gravity:
            f[:, 2] -= self.m
        self.f, self.t = f, t

    def run(self, nsteps: int) -> None:
        """LAMMPS `run nsteps` with fix nve/sphere: setup forces, then velocity Verlet."""
        dtf = 0.5 * DT
        dtfm = dtf / self.m[:, None]
        dtir = (dtf / 0.4) / (self.r * self.r * self.m)[:, None]
        self.forces(update=False)
        for _ in range(nsteps):
            self.v += dtfm * self.f
            self.x += DT * self.v
            self.w += dtir * self.t
            self.forces(update=True)
            self.v += dtfm * self.f
            self.w += dtir * self.t


def rel_err(a: FloatArray, b: FloatArray) -> float:
    scale = max(float(np.abs(b).max()), 1e-300)
    return float(np.abs(a - b).max()) / scale


def run_both(
    tmp_path: Path,
    x: FloatArray,
    v: FloatArray,
    w: FloatArray,
    diameter: FloatArray,
    nsteps: int,
    *,
    zwall: bool,
    gravity: bool,
    lammps_wall_slip: bool = True,
    box: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-3.0, -3.0, 0.0),
        (3.0, 3.0, 4.0),
    ),
) -> tuple[dict[str, Any], RefSystem]:
    n_at = len(x)
    data = tmp_path / "in.data"
    lh.write_lammps_data(
        data, np.arange(1, n_at + 1), x, v, w, diameter, RHO_UNIT, *box
    )
    out = lh.run_lammps(
        data,
        boundary="f f f",
        walls=[ZWALL] if zwall else [],
        gravity=gravity,
        nsteps=nsteps,
    )
    radius = 0.5 * diameter
    mass = RHO_UNIT * np.pi / 6.0 * diameter**3
    ref = RefSystem(
        x,
        v,
        w,
        radius,
        mass,
        zwall=zwall,
        gravity=gravity,
        lammps_wall_slip=lammps_wall_slip,
    )
    ref.run(nsteps)
    return out, ref


# ---------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------


def test_write_data_round_trip(tmp_path: Path) -> None:
    x = np.array(
        [[0.1, 0.2, 0.3 + 1e-16 * 3], [1.0 / 3.0, 2.0 / 3.0, 1.2345678901234567]]
    )
    v = np.array([[np.pi, -np.e, 1e-300], [0.0, 0.1, 0.7]])
    w = np.array([[1.0, 2.0, 3.0], [-1.0 / 7.0, 0.0, 5.0]])
    d = np.array([1.0, 0.8])
    p = tmp_path / "rt.data"
    lh.write_lammps_data(p, [1, 2], x, v, w, d, RHO_UNIT, (-3, -3, -3), (3, 3, 3))
    out = lh.run_lammps(p, boundary="f f f", walls=[], gravity=False, nsteps=0)
    assert np.array_equal(out["x"], x)
    assert np.array_equal(out["v"], v)
    assert np.array_equal(out["omega"], w)
    assert np.array_equal(out["radius"], d / 2)
    assert np.allclose(out["mass"], RHO_UNIT * np.pi / 6 * d**3, rtol=1e-15)


def test_pair_normal_force_is_hertz(tmp_path: Path) -> None:
    """Static overlap, polydisperse: |F| = h K_n delta, h = sqrt(delta R_i R_j/(R_i+R_j))."""
    ri, rj, delta = 0.5, 0.35, 0.013
    nrm = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    x = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    x[1] -= (ri + rj - delta) * nrm
    vi = np.array([0.2, -0.1, 0.05])
    v = np.array(vi[None, :].repeat(2, 0))
    v[1] += 0.3 * nrm  # j approaches i: v_ij . n = -0.3
    out = lh.run_lammps(
        _data(tmp_path, x, v, np.zeros((2, 3)), np.array([2 * ri, 2 * rj])),
        boundary="f f f",
        walls=[],
        gravity=False,
        nsteps=0,
    )
    mi, mj = RHO_UNIT * np.pi / 6 * (2 * ri) ** 3, RHO_UNIT * np.pi / 6 * (2 * rj) ** 3
    h = np.sqrt(delta * ri * rj / (ri + rj))
    fn = h * (KN * delta - mi * mj / (mi + mj) * GN * (-0.3))
    assert list(out["c_i"]) == [1] and list(out["c_j"]) == [2]
    assert rel_err(out["c_fn"][0], fn * nrm) < 1e-9
    assert np.array_equal(out["c_ft"][0], np.zeros(3))  # zero history, gamma_t = 0
    assert rel_err(out["pair_f"][0], fn * nrm) < 1e-9
    assert rel_err(out["pair_f"][1], -fn * nrm) < 1e-9
    assert np.array_equal(out["f"], out["pair_f"])


def _data(
    tmp_path: Path, x: FloatArray, v: FloatArray, w: FloatArray, d: FloatArray
) -> Path:
    p = tmp_path / "case.data"
    lh.write_lammps_data(
        p, np.arange(1, len(x) + 1), x, v, w, d, RHO_UNIT, (-3, -3, 0), (3, 3, 4)
    )
    return p


def test_setup_does_not_update_history(tmp_path: Path) -> None:
    """run 0: no shear increment (F_t = 0); run 1: exactly one increment s = v_tr dt."""
    x = np.array([[0.0, 0.0, 2.0], [0.97, 0.0, 2.0]])
    v = np.array([[0.0, 0.4, 0.1], [0.0, 0.0, 0.0]])
    w = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    d = np.ones(2)
    p = _data(tmp_path, x, v, w, d)
    out0 = lh.run_lammps(p, boundary="f f f", walls=[], gravity=False, nsteps=0)
    assert np.array_equal(out0["c_ft"], np.zeros((1, 3)))
    out1 = lh.run_lammps(p, boundary="f f f", walls=[], gravity=False, nsteps=1)
    xi, xj = out1["x"]
    dd = xi - xj
    rr = np.linalg.norm(dd)
    nrm = dd / rr
    vr = out1["v_half"][0] - out1["v_half"][1]
    vtr = (
        vr
        - (vr @ nrm) * nrm
        + np.cross(nrm, 0.5 * (out1["omega_half"][0] + out1["omega_half"][1]))
    )
    h = np.sqrt((1.0 - rr) * 0.25)
    s = vtr * DT
    s -= (s @ nrm) * nrm
    assert np.linalg.norm(out1["c_ft"][0]) > 0
    assert rel_err(out1["c_ft"][0], -h * KT * s) < 1e-9


def test_single_sphere_on_zplane(tmp_path: Path) -> None:
    """d = m = 1 at z = 0.49 over zplane 0, v = (0.3,0.1,-0.2), omega = (1,2,3)."""
    x = np.array([[0.0, 0.0, 0.49]])
    v = np.array([[0.3, 0.1, -0.2]])
    w = np.array([[1.0, 2.0, 3.0]])
    for nsteps in (0, 1, 50):
        for gravity in (False, True):
            out, ref = run_both(
                tmp_path, x, v, w, np.ones(1), nsteps, zwall=True, gravity=gravity
            )
            # the wall force alone is h = sqrt(delta R) Hertz, m_eff = m_i
            errs = [
                rel_err(out["f"], ref.f),
                rel_err(out["torque"], ref.t) if nsteps else 0.0,
                rel_err(out["x"], ref.x),
                rel_err(out["v"], ref.v),
                rel_err(out["omega"], ref.w),
            ]
            assert max(errs) < 1e-10, (nsteps, gravity, errs)


def test_wall_slip_history_rule_of_lammps(tmp_path: Path) -> None:
    """A grain sliding on the floor: LAMMPS' wall history after a slip is -F_t/K_t.

    Up to the first slip (step 10) LAMMPS equals the spec; afterwards it equals the
    ``lammps_wall_slip`` variant to round-off and differs from the spec by tens of percent.
    """
    x = np.array([[0.0, 0.0, 0.49]])
    v = np.array([[20.0, 0.0, 0.0]])
    w = np.zeros((1, 3))
    out9, spec9 = run_both(
        tmp_path,
        x,
        v,
        w,
        np.ones(1),
        9,
        zwall=True,
        gravity=True,
        lammps_wall_slip=False,
    )
    assert rel_err(out9["f"], spec9.f) < 1e-12
    for nsteps in (10, 20, 30):
        out, quirk = run_both(
            tmp_path, x, v, w, np.ones(1), nsteps, zwall=True, gravity=True
        )
        _, spec = run_both(
            tmp_path,
            x,
            v,
            w,
            np.ones(1),
            nsteps,
            zwall=True,
            gravity=True,
            lammps_wall_slip=False,
        )
        assert rel_err(out["f"], quirk.f) < 1e-12
        assert rel_err(out["omega"], quirk.w) < 1e-12
        assert rel_err(out["f"], spec.f) > 0.1


def test_engine_wall_slip_lammps_is_lammps(tmp_path: Path) -> None:
    """The engine's ``wall_slip = "lammps"`` follows LAMMPS' wall history after a slip: the
    sliding grain of the test above, step for step to round-off; ``"spec"`` does not."""
    from hopperflow import Simulation

    x = np.array([[0.0, 0.0, 0.49]])
    v = np.array([[20.0, 0.0, 0.0]])
    w = np.zeros((1, 3))
    one = np.ones(1)
    for nsteps in (10, 20, 30):
        out, _ = run_both(tmp_path, x, v, w, one, nsteps, zwall=True, gravity=True)
        got = {}
        for rule in ("lammps", "spec"):
            sim = Simulation(
                np.array([1], dtype=np.uint64), x, v, w, 0.5 * one, one,
                (-3.0, -3.0, -1.0), (3.0, 3.0, 4.0), (False, False, False),
                kn=KN, kt=KT, gamma_n=GN, gamma_t=0.0, mu=MU, wall_slip=rule, dt=DT,
                gravity=(0.0, 0.0, -1.0), threads=1,
            )
            sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), MU)
            sim.run(nsteps)
            assert sim.law["wall_slip"] == rule
            got[rule] = (sim.get("force"), sim.get("omega"), sim.get("v"))
        f, omega, vel = got["lammps"]
        assert rel_err(f, out["f"]) < 1e-12, nsteps
        assert rel_err(omega, out["omega"]) < 1e-12, nsteps
        assert rel_err(vel, out["v"]) < 1e-12, nsteps
        assert rel_err(got["spec"][0], out["f"]) > 0.1, nsteps


def test_pair_slip_follows_spec(tmp_path: Path) -> None:
    """Two grains sliding past each other beyond the Coulomb limit: the pair obeys the spec."""
    x = np.array([[0.0, 0.0, 2.0], [0.97, 0.0, 2.0]])
    v = np.array([[0.0, 2.0, 0.0], [0.0, -2.0, 0.0]])
    w = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 0.0]])
    for nsteps in (5, 20, 40):
        out, ref = run_both(
            tmp_path, x, v, w, np.array([1.0, 0.97]), nsteps, zwall=False, gravity=False
        )
        assert rel_err(out["f"], ref.f) < 1e-11
        assert rel_err(out["torque"], ref.t) < 1e-11
        assert rel_err(out["omega"], ref.w) < 1e-11
        if nsteps == 40:
            ft = out["c_ft"][0]
            fn = out["c_fn"][0]
            assert abs(
                np.linalg.norm(ft) - MU * np.linalg.norm(fn)
            ) < 1e-9 * np.linalg.norm(fn)


def test_pair_and_wall_trajectory(tmp_path: Path) -> None:
    """Three grains (sticking and sliding pair contacts) on a floor, gravity, 300 steps."""
    x = np.array([[0.0, 0.0, 0.485], [0.98, 0.05, 0.475], [0.45, 0.3, 1.32]])
    v = np.array([[0.3, 0.0, 0.0], [-0.2, 0.1, 0.0], [0.0, -0.1, -0.3]])
    w = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 0.0], [0.0, 3.0, -1.0]])
    d = np.array([1.0, 0.98, 1.02])
    out, ref = run_both(tmp_path, x, v, w, d, 300, zwall=True, gravity=True)
    assert rel_err(out["f"], ref.f) < 1e-8
    assert rel_err(out["torque"], ref.t) < 1e-8
    assert rel_err(out["pair_f"], ref.pair_f) < 1e-8
    assert rel_err(out["x"], ref.x) < 1e-12
    assert rel_err(out["v"], ref.v) < 1e-9
    assert rel_err(out["omega"], ref.w) < 1e-9
    assert len(out["c_i"]) == sum(1 for k in ref.hist if k[1] >= 0)


def _lammps_region_contacts(
    p: FloatArray, rad: float
) -> list[tuple[FloatArray, float]]:
    """Wall contacts LAMMPS 22Jul2025 finds for the reference hopper union (see report).

    Returns (vector from contact point to the centre, wall 'radius' Rc) pairs.  Both open
    sub-regions are evaluated from inside and outside; the cone side is the segment
    (3, 0)-(10, 50) in the meridian plane (nearest point, clamped to the rims), Rc = -2 x
    cone radius at the contact point; cylinder inside: radial, Rc = -20; cylinder outside
    (rim at z = 50 seen from the cone): nearest point on its side segment, Rc = 0 (flat).
    """
    r = float(np.hypot(p[0], p[1]))
    u = np.array([p[0] / r, p[1] / r, 0.0])
    out: list[tuple[FloatArray, float]] = []
    a, b, c = np.array([3.0, 0.0]), np.array([10.0, 50.0]), np.array([r, p[2]])
    t = float(np.clip((c - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
    q = a + t * (b - a)
    inside_cone = 0.0 <= p[2] <= 50.0 and r <= 3.0 + 7.0 * p[2] / 50.0
    near_cone = not (r >= 10.0 + rad or p[2] <= -rad or p[2] >= 50.0 + rad)
    if inside_cone or near_cone:
        dq = c - q
        if np.hypot(*dq) < rad:
            out.append((dq[0] * u + np.array([0.0, 0.0, dq[1]]), -2.0 * q[0]))
    if 50.0 <= p[2] <= 160.0 and r <= 10.0:
        if 10.0 - r < rad:
            out.append(((r - 10.0) * u, -20.0))
    elif not (r >= 10.0 + rad or p[2] <= 50.0 - rad or p[2] >= 160.0 + rad):
        zc = min(max(p[2], 50.0), 160.0)
        dv = (r - 10.0) * u + np.array([0.0, 0.0, p[2] - zc])
        if np.linalg.norm(dv) < rad:
            out.append((dv, 0.0))
    return out


@pytest.mark.parametrize(
    "pos",
    [
        (6.05, 0.0, 25.0),  # cone side
        (0.0, 9.6, 100.0),  # cylinder side
        (
            2.8,
            0.0,
            0.2,
        ),  # inside the cone next to the aperture rim (clamped: rim contact)
        (2.8, 0.0, -0.2),  # below the aperture: outside contact with the rim
        (9.75, 0.0, 49.8),  # cone side + cylinder's rim seen from outside
        (6.9, 6.9, 50.2),  # cylinder side + cone's rim seen from outside
    ],
)
def test_hopper_region_wall_conventions(
    tmp_path: Path, pos: tuple[float, float, float]
) -> None:
    p = np.array([pos])
    data = tmp_path / "one.data"
    lh.write_lammps_data(
        data,
        [1],
        p,
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        1.0,
        RHO_UNIT,
        (-10.5, -10.5, -5.0),
        (10.5, 10.5, 160.0),
    )
    out = lh.run_lammps(
        data, boundary="f f p", walls=HOPPER_WALLS, gravity=False, nsteps=0
    )
    expect = np.zeros(3)
    for dv, rc in _lammps_region_contacts(p[0], 0.5):
        dist = float(np.linalg.norm(dv))
        delta = 0.5 - dist
        reff = 0.5 if rc == 0.0 else 0.5 * rc / (0.5 + rc)
        expect += KN * np.sqrt(delta * reff) * delta * dv / dist
    assert np.linalg.norm(expect) > 0
    assert rel_err(out["wall_f"][0], expect) < 1e-10


def test_shared_hopper_packing(tmp_path: Path) -> None:
    """The 40000-grain packing: contact list of a 1-step run vs the formula, per contact."""
    data = shared_reference() / "hopper_settled_N40000.data"
    if not data.is_file():
        pytest.skip(f"{data} not found")
    out = lh.run_lammps(
        data, boundary="f f p", walls=HOPPER_WALLS, gravity=True, nsteps=1
    )
    assert len(out["id"]) == 40000
    m = len(out["c_i"])
    assert m > 50000
    idx_i = np.searchsorted(out["id"], out["c_i"])
    idx_j = np.searchsorted(out["id"], out["c_j"])
    # contact sums reproduce the per-atom pair force
    acc = np.zeros_like(out["pair_f"])
    np.add.at(acc, idx_i, out["c_f"])
    np.add.at(acc, idx_j, -out["c_f"])
    scale = float(np.abs(out["pair_f"]).max())
    assert float(np.abs(acc - out["pair_f"]).max()) < 1e-12 * scale * 10
    # every contact: first step after setup, s = v_tr dt (projected), Coulomb-capped
    box_z = 160.0
    dx = out["x"][idx_i] - out["x"][idx_j]
    dx[:, 2] -= box_z * np.round(dx[:, 2] / box_z)
    rr = np.linalg.norm(dx, axis=1)
    nrm = dx / rr[:, None]
    ri, rj = out["radius"][idx_i], out["radius"][idx_j]
    mi, mj = out["mass"][idx_i], out["mass"][idx_j]
    delta = ri + rj - rr
    h = np.sqrt(delta * ri * rj / (ri + rj))
    vr = out["v_half"][idx_i] - out["v_half"][idx_j]
    vn = np.einsum("ij,ij->i", vr, nrm)
    wsum = (
        ri[:, None] * out["omega_half"][idx_i] + rj[:, None] * out["omega_half"][idx_j]
    )
    vtr = vr - vn[:, None] * nrm + np.cross(nrm, wsum)
    fn = h * (KN * delta - mi * mj / (mi + mj) * GN * vn)
    s = vtr * DT
    s -= np.einsum("ij,ij->i", s, nrm)[:, None] * nrm
    ft = -h[:, None] * KT * s
    ftm = np.linalg.norm(ft, axis=1)
    cap = ftm > MU * np.abs(fn)
    ft[cap] *= (MU * np.abs(fn[cap]) / ftm[cap])[:, None]
    fscale = float(np.abs(fn).max())
    assert float(np.abs(out["c_fn"] - fn[:, None] * nrm).max()) < 1e-10 * fscale
    assert float(np.abs(out["c_ft"] - ft).max()) < 1e-10 * fscale
    assert np.all(delta > 0)
    # grains touching the hopper wall
    assert int((np.abs(out["wall_f"]).max(axis=1) > 1e-6).sum()) > 1000
