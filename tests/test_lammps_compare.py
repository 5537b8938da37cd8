"""Side-by-side with LAMMPS 22 Jul 2025 on the same input (issue: the engine).

1. The shared 40000-grain hopper packing, 1 step: every grain-grain contact's force and every
   grain's pair force and torque.
2. 100 steps of a system whose walls both codes treat alike (grains from the packing in a box
   periodic in x and y, with contacts across the periodic boundaries, on a flat frictional
   floor): positions, velocities, angular velocities, forces and torques of every grain.
3. The hopper's cone and cylinder walls against ``fix wall/gran/region``: the difference,
   explained by the curvature convention (see crates/dem/src/walls.rs).

Tolerances are relative to the scale of each quantity: forces to the mean contact force
<F>; torques to <F> d/2; and over a run of duration T the velocities, angular velocities and
positions to the change a force error of 1e-9 <F> would make in that time
(1e-9 <F> T / m, 1e-9 <F> (d/2) T / I, 1e-9 <F> T^2 / m).  The largest differences are
printed (``pytest -s`` shows them).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import lammps_harness as lh
from hopperflow import Simulation
from hopperflow.lammps_data import read_lammps_data

TOL = 1e-9
KN, GN, MU = 4.0e5, 100.0, 0.5
KT = 2.0 / 7.0 * KN
DT = 1e-4


def _shared() -> Path:
    return Path(__file__).resolve().parents[2] / "shared" / "reference"


DATA = _shared() / "hopper_settled_N40000.data"

pytestmark = [
    pytest.mark.skipif(not DATA.exists(), reason=f"{DATA} not found"),
]


def _sim(data: Any, periodic: tuple[bool, bool, bool], box_lo: Any, box_hi: Any, threads: int = 0) -> Simulation:
    return Simulation(
        data.ids, data.x, data.v, data.omega, data.radius, data.mass,
        box_lo, box_hi, periodic,
        kn=KN, kt=KT, gamma_n=GN, gamma_t=0.0, mu=MU, dt=DT, skin=0.2,
        gravity=(0.0, 0.0, -1.0), threads=threads,
    )


def _contact_table(c: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Contacts as (keys (M,2) with id_i < id_j, total force on the smaller id (M,3))."""
    i, j = c["id_i"].astype(np.int64), c["id_j"].astype(np.int64)
    f = c["normal"] * c["fnorm"][:, None] + c["ft"]
    flip = i > j
    f[flip] *= -1.0
    keys = np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    return keys[order], f[order]


def _report(name: str, diff: float, scale: float) -> float:
    rel = diff / scale
    print(f"  {name:<28s} max |diff| = {diff:.3e}   relative to scale {scale:.3e}: {rel:.3e}")
    return rel


def _trajectory_errors(sim: Any, ref: dict[str, Any], fmean: float, t: float, m: float, r: float) -> list[float]:
    """The largest differences of positions, velocities, spins, forces and torques from LAMMPS'
    ``ref`` after a time ``t``, each relative to its scale from the mean contact force
    ``fmean`` (grains of mass ``m`` and radius ``r``)."""
    inertia = 0.4 * m * r * r
    return [
        _report("position (unwrapped)", float(np.max(np.abs(sim.get("x_unwrapped") - ref["x_unwrapped"]))),
                fmean * t * t / m),
        _report("velocity", float(np.max(np.abs(sim.get("v") - ref["v"]))), fmean * t / m),
        _report("angular velocity", float(np.max(np.abs(sim.get("omega") - ref["omega"]))),
                fmean * r * t / inertia),
        _report("force", float(np.max(np.abs(sim.get("force") - ref["f"]))), fmean),
        _report("torque", float(np.max(np.abs(sim.get("torque") - ref["torque"]))), fmean * r),
    ]


def test_one_step_pair_forces_match_lammps(lammps_ok: None) -> None:
    """The full packing with its pour plate at z = 0, 1 step: pair forces contact by contact.

    LAMMPS allows a flat wall only along a non-periodic axis, so z is not periodic here (the
    pile top is at 145 d: no contact crosses the z boundary either way)."""
    data = read_lammps_data(DATA)
    plate = ["fix plate all wall/gran hertz/history 4.0e5 NULL 100.0 NULL 0.5 0 zplane 0.0 NULL"]
    ref = lh.run_lammps(DATA, boundary="f f f", walls=plate, gravity=True, nsteps=1)
    sim = _sim(data, (False, False, False), data.box_lo, data.box_hi)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), MU)
    sim.run(1)

    keys, f = _contact_table(sim.contacts())
    ref_keys = np.stack([ref["c_i"], ref["c_j"]], axis=1).astype(np.int64)
    assert keys.shape == ref_keys.shape, (keys.shape, ref_keys.shape)
    assert np.array_equal(keys, ref_keys), "the two codes find different contacts"
    fmean = float(np.mean(np.linalg.norm(ref["c_fn"], axis=1)))
    print(f"\n1 step, {len(keys)} contacts, <F> = {fmean:.4f} mg")
    worst = [
        _report("contact force", float(np.max(np.abs(f - ref["c_f"]))), fmean),
    ]
    pf, pt = sim.pair_forces()
    assert np.array_equal(sim.get("id"), ref["id"])
    worst.append(_report("grain pair force", float(np.max(np.abs(pf - ref["pair_f"]))), fmean))
    worst.append(_report("grain pair torque", float(np.max(np.abs(pt - ref["pair_torque"]))), 0.5 * fmean))
    worst.append(_report("grain total force", float(np.max(np.abs(sim.get("force") - ref["f"]))), fmean))
    assert max(worst) < TOL


def _slab(tmp_path: Path) -> tuple[Path, Any, np.ndarray, np.ndarray]:
    """Grains of the packing with 55 < z < 95 (the cylinder part), moved down onto a floor at
    z = 0, in a box periodic in x and y of width 19.99 d: grains at opposite sides of the
    cylinder (centres within 9.5 d of the axis) then touch across the periodic boundary."""
    data = read_lammps_data(DATA)
    keep = (data.x[:, 2] > 55.0) & (data.x[:, 2] < 95.0)
    x = data.x[keep].copy()
    zmin = float(np.min(x[:, 2] - data.radius[keep]))
    x[:, 2] -= zmin - 1e-3  # the lowest grains press on the floor by 1e-3 d
    lo = np.array([-9.995, -9.995, -1.0])
    hi = np.array([9.995, 9.995, 60.0])
    path = tmp_path / "slab.data"
    density = data.mass[keep] / (math.pi / 6.0 * (2.0 * data.radius[keep]) ** 3)
    lh.write_lammps_data(path, data.ids[keep], x, data.v[keep], data.omega[keep],
                         2.0 * data.radius[keep], density, lo, hi)
    return path, read_lammps_data(path), lo, hi


def test_hundred_steps_periodic_slab_on_floor_match_lammps(lammps_ok: None, tmp_path: Path) -> None:
    path, data, lo, hi = _slab(tmp_path)
    nsteps = 100
    floor = ["fix floor all wall/gran hertz/history 4.0e5 NULL 100.0 NULL 0.5 0 zplane 0.0 NULL"]
    ref = lh.run_lammps(path, boundary="p p f", walls=floor, gravity=True, nsteps=nsteps)
    sim = _sim(data, (True, True, False), lo, hi)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), MU)
    sim.run(nsteps)
    assert np.array_equal(sim.get("id"), ref["id"])

    keys, _ = _contact_table(sim.contacts())
    xa = data.x[np.searchsorted(data.ids, keys[:, 0])]
    xb = data.x[np.searchsorted(data.ids, keys[:, 1])]
    across = np.abs(xa[:, :2] - xb[:, :2]).max(axis=1) > 10.0
    fmean = float(np.mean(np.linalg.norm(ref["c_fn"], axis=1)))
    t = nsteps * DT
    m = float(np.mean(data.mass))
    r = float(np.mean(data.radius))
    print(f"\n{nsteps} steps, {len(data.ids)} grains, {len(keys)} contacts "
          f"({int(across.sum())} across the periodic x boundary), <F> = {fmean:.4f} mg")
    assert across.sum() > 0, "the test should exercise contacts across the periodic boundary"
    worst = _trajectory_errors(sim, ref, fmean, t, m, r)
    ckeys, cf = _contact_table(sim.contacts())
    ref_keys = np.stack([ref["c_i"], ref["c_j"]], axis=1).astype(np.int64)
    assert np.array_equal(ckeys, ref_keys), "the two codes find different contacts"
    worst.append(_report("contact force", float(np.max(np.abs(cf - ref["c_f"]))), fmean))
    assert max(worst) < TOL


HOPPER_RF = 3.0


def _lammps_hopper_walls(rf: float) -> list[str]:
    return [
        f"region cone cone z 0 0 {rf} 10.0 0 50 open 1 open 2 units box",
        "region cyl cylinder z 0 0 10.0 50 160 open 1 open 2 units box",
        "region hopper union 2 cone cyl",
        "fix walls all wall/gran/region hertz/history 4.0e5 NULL 100.0 NULL 0.5 0 region hopper",
    ]


@pytest.mark.parametrize("curvature", ["lammps", "hertz", "flat"])
def test_hopper_walls_against_wall_gran_region(lammps_ok: None, curvature: str) -> None:
    """Wall force on every grain at the setup evaluation (0 steps), hopper r_f = 3 d.

    With curvature = "lammps" the two agree to round-off for every grain except those that
    LAMMPS' region union gives a second contact (near the cone-cylinder junction at z = 50,
    where each open region also reports its rim) or that touch the aperture rim (LAMMPS gives
    the rim a concave curvature -2 r_f; hopperflow treats a rim as flat). With "hertz" and
    "flat" every side contact differs by the ratio of the Hertz factors, sqrt(R_eff / R_eff'),
    which the test checks.
    """
    data = read_lammps_data(DATA)
    ref = lh.run_lammps(DATA, boundary="f f p", walls=_lammps_hopper_walls(HOPPER_RF), gravity=True, nsteps=0)
    sim = _sim(data, (False, False, True), data.box_lo, data.box_hi)
    sim.add_hopper(10.0, HOPPER_RF, 0.0, 50.0, 160.0, MU, curvature=curvature)
    sim.run(0)
    pf, _ = sim.pair_forces()
    mine = sim.get("force") - pf - np.array([0.0, 0.0, -1.0]) * sim.get("mass")[:, None]
    theirs = ref["wall_f"]
    # f - pair_f - m g leaves round-off (~1e-14) where there is no wall contact; grains
    # touching the wall carry forces of order m g or more.
    ids = sim.get("id")
    mine_touch = np.isin(ids, sim.wall_contacts()["id"])
    touching = mine_touch | (np.linalg.norm(theirs, axis=1) > 1e-9)
    z = data.x[:, 2]
    special = (np.abs(z - 50.0) < 1.0) | (z < 1.0)
    fmean = float(np.mean(np.linalg.norm(theirs[touching], axis=1)))
    diff = np.linalg.norm(mine - theirs, axis=1)
    print(f"\ncurvature={curvature}: {int(touching.sum())} grains touch the hopper wall, "
          f"<F_wall> = {fmean:.4f}; {int((touching & special).sum())} near the junction or rim")
    _report("wall force, ordinary grains", float(diff[touching & ~special].max(initial=0.0)), fmean)
    _report("wall force, junction/rim", float(diff[touching & special].max(initial=0.0)), fmean)
    reldiff = diff[touching & ~special] / np.maximum(np.linalg.norm(theirs[touching & ~special], axis=1), 1e-300)
    print(f"  relative difference per grain, ordinary: median {np.median(reldiff):.3e}, max {reldiff.max():.3e}")
    if curvature == "lammps":
        assert float(diff[touching & ~special].max(initial=0.0)) < TOL * fmean
    else:
        # Side contact: R_eff(lammps) = R 20/19.5 on the cylinder; Hertz factor ratio is
        # sqrt(R_eff/R_eff_lammps); so the relative force difference is at most ~1.3 %.
        reff_l = 0.5 * 20.0 / 19.5
        reff_m = 0.5 * math.sqrt(10.0 / 9.5) if curvature == "hertz" else 0.5
        expect = abs(math.sqrt(reff_m / reff_l) - 1.0)
        cyl = touching & ~special & (z > 51.0)
        rel_cyl = diff[cyl] / np.linalg.norm(theirs[cyl], axis=1)
        print(f"  cylinder grains: relative difference median {np.median(rel_cyl):.4e}, expected {expect:.4e}")
        assert abs(float(np.median(rel_cyl)) - expect) < 0.05 * expect + 1e-12
