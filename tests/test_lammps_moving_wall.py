"""A vibrating floor side by side with LAMMPS 22 Jul 2025's ``fix wall/gran hertz/history ...
zplane ... wiggle z A period``.

LAMMPS moves the wall as z_w = lo + A - A cos(omega (step - step_0) dt) with velocity
A omega sin(..) and takes the grain's velocity relative to it (``vwall``) in the normal
damping and the tangential history; hopperflow's moving plane with
``waveform="one_minus_cos"`` is the same motion and the same law.

1. A layer of grains resting on a floor vibrating vertically at Gamma = 0.5: every grain's
   force and torque after 1 step and after 200 steps (a quarter period: the floor at its
   peak speed), with positions and velocities.
2. The same layer bouncing on a floor of amplitude above half the skin (so that the floor's
   travel, not the grains', calls for hopperflow's neighbor rebuilds): 3000 steps.
3. The layer rolling on a floor shaken sideways (``wiggle x``): the tangential history.

Tolerances as test_lammps_compare.py's: each difference relative to the scale of its
quantity (forces to m g; over a run of duration T velocities to T g, positions to T^2 g,
angular velocities to T g / (0.1 d)) below 1e-9.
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
from test_lammps_compare import DATA, DT, MU, TOL, _report, _sim

pytestmark = [pytest.mark.skipif(not DATA.exists(), reason=f"{DATA} not found")]


def _wiggle(dim: str, amp: float, period: float) -> list[str]:
    return [
        "fix floor all wall/gran hertz/history 4.0e5 NULL 100.0 NULL 0.5 0 zplane 0.0 NULL "
        f"wiggle {dim} {amp!r} {period!r}"
    ]


def _moving_floor(sim: Simulation, dim: str, amp: float, period: float) -> None:
    wid = sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), MU)
    e = {"x": (1.0, 0.0, 0.0), "z": (0.0, 0.0, 1.0)}[dim]
    sim.set_wall_motion(wid, amp, period, direction=e, start=0.0, waveform="one_minus_cos")


def _layer(
    tmp_path: Path, seed: int, *, spin: bool, overlap: float, vz: float = 0.01
) -> tuple[Path, Any, np.ndarray, np.ndarray]:
    """A 6 x 6 layer of unit grains (d = 1, m = 1) 1.5 d apart on the floor (none touch
    another), each overlapping it by up to ``overlap`` (at least the resting overlap), with
    vertical velocities of about ``vz``, and (``spin``) horizontal velocities and spins."""
    rng = np.random.default_rng(seed)
    ids, xs = [], []
    rest = (1.0 / (4.0e5 * math.sqrt(0.5))) ** (2.0 / 3.0)
    for i in range(6):
        for j in range(6):
            ids.append(len(ids) + 1)
            xs.append([1.5 * i - 4.0 + 0.1 * rng.random(), 1.5 * j - 4.0 + 0.1 * rng.random(),
                       0.5 - rest - overlap * rng.random()])
    n = len(ids)
    v = np.zeros((n, 3))
    v[:, 2] = vz * rng.standard_normal(n)
    w = np.zeros((n, 3))
    if spin:
        v[:, :2] = 0.02 * rng.standard_normal((n, 2))
        w = 0.05 * rng.standard_normal((n, 3))
    lo, hi = np.array([-4.5, -4.5, -1.0]), np.array([4.5, 4.5, 8.0])
    path = tmp_path / f"layer-{seed}.data"
    lh.write_lammps_data(path, ids, np.array(xs), v, w, np.ones(n), 6.0 / math.pi, lo, hi)
    return path, read_lammps_data(path), lo, hi


def _check(sim: Simulation, ref: dict[str, Any], nsteps: int) -> float:
    """The largest difference relative to its scale (module doc), with the weight m g = 1
    as the force scale."""
    assert np.array_equal(sim.get("id"), ref["id"])
    t = nsteps * DT
    return max(
        _report("force", float(np.max(np.abs(sim.get("force") - ref["f"]))), 1.0),
        _report("torque", float(np.max(np.abs(sim.get("torque") - ref["torque"]))), 0.5),
        _report("position (unwrapped)", float(np.max(np.abs(sim.get("x_unwrapped") - ref["x_unwrapped"]))), t * t),
        _report("velocity", float(np.max(np.abs(sim.get("v") - ref["v"]))), t),
        _report("angular velocity", float(np.max(np.abs(sim.get("omega") - ref["omega"]))), t / 0.1),
    )


@pytest.mark.parametrize("nsteps", [1, 200])
def test_layer_on_floor_vibrating_gently_matches_lammps_wiggle(lammps_ok: None, tmp_path: Path, nsteps: int) -> None:
    """Gamma = 0.5: the grains stay on the floor; at 200 steps (a quarter period) the floor
    moves at its peak speed A omega = 6.4e-3 sqrt(gd), whose damping term h m G_n A omega
    (h = sqrt(delta R) = 0.011: about 7e-3 m g) a law that left out the wall's velocity
    would miss, 1e7 times the tolerance."""
    path, data, lo, hi = _layer(tmp_path, 1, spin=False, overlap=1e-4, vz=1e-3)
    period = 0.08
    amp = 0.5 / (2.0 * math.pi / period) ** 2
    ref = lh.run_lammps(path, boundary="p p f", walls=_wiggle("z", amp, period), gravity=True, nsteps=nsteps)
    sim = _sim(data, (True, True, False), lo, hi)
    _moving_floor(sim, "z", amp, period)
    sim.run(nsteps)
    touching = int(np.sum(np.linalg.norm(ref["wall_f"], axis=1) > 1e-9))
    print(f"\n{nsteps} steps, {touching} of {len(data.ids)} grains on the floor, A = {amp:.3g} d")
    assert touching == len(data.ids)
    assert _check(sim, ref, nsteps) < TOL


def test_bouncing_layer_on_floor_moving_past_the_skin_matches_lammps(lammps_ok: None, tmp_path: Path) -> None:
    """Gamma = 13, the floor's travel 2 A = 0.24 d beyond half the skin (0.1 d): the grains
    fly and land again; hopperflow rebuilds its lists for the floor's travel."""
    path, data, lo, hi = _layer(tmp_path, 2, spin=False, overlap=3e-3)
    nsteps = 3000
    period, amp = 0.6, 0.12
    ref = lh.run_lammps(path, boundary="p p f", walls=_wiggle("z", amp, period), gravity=True, nsteps=nsteps)
    sim = _sim(data, (True, True, False), lo, hi)
    _moving_floor(sim, "z", amp, period)
    builds0 = sim.n_builds
    sim.run(nsteps)
    zmin = float(np.min(sim.get("x")[:, 2] - sim.get("radius")))
    print(f"\n{nsteps} steps, floor at {amp - amp * math.cos(2 * math.pi * nsteps * DT / period):.3g} d, "
          f"lowest grain bottom {zmin:.3g} d, {sim.n_builds - builds0} neighbor builds")
    assert zmin > 0.1  # lifted off the floor's base position
    assert sim.n_builds - builds0 >= 2
    assert _check(sim, ref, nsteps) < TOL


def test_layer_on_floor_shaken_sideways_matches_lammps_wiggle(lammps_ok: None, tmp_path: Path) -> None:
    """``zplane ... wiggle x``: the floor moves in its own plane (its place unchanged, its
    velocity A omega sin(..) along x); the grains roll on it without slipping (the friction
    needed, 2/7 m a, stays below mu m g), so the tangential history with the wall's
    velocity in it is compared over a whole period (LAMMPS stores a wall's history
    differently after a slip: see lammps_harness)."""
    path, data, lo, hi = _layer(tmp_path, 3, spin=False, overlap=0.0, vz=0.0)
    nsteps = 2000
    period = 0.2
    amp = 0.3 / (2.0 * math.pi / period) ** 2
    ref = lh.run_lammps(path, boundary="p p f", walls=_wiggle("x", amp, period), gravity=True, nsteps=nsteps)
    sim = _sim(data, (True, True, False), lo, hi)
    _moving_floor(sim, "x", amp, period)
    sim.run(nsteps)
    ft = np.abs(ref["wall_f"][:, 0])
    print(f"\n{nsteps} steps, largest sideways wall force {ft.max():.3g} m g")
    assert ft.max() > 1e-3
    assert _check(sim, ref, nsteps) < TOL
