"""The Hooke normal part against LAMMPS 22 Jul 2025 (``pair_style gran/hooke/history``, which
in LAMMPS is ``granular hooke ... damping mass_velocity tangential linear_history_classic``),
on the inputs of tests/test_lammps_compare.py and with its tolerances:

1. the shared 40000-grain packing on its pour plate, 1 step: every contact's force and every
   grain's pair force, pair torque and total force, to 1e-9 of the mean contact force <F>
   (torques of <F> d/2), without and with tangential damping;
2. 100 steps of the periodic slab on a flat frictional floor (``fix wall/gran
   hooke/history``): positions, velocities, angular velocities, forces, torques and contact
   forces, to the change a force error of 1e-9 <F> would make in that time.

The walls are ``fix wall/gran granular hooke K_n G_n tangential linear_history K_t G_t/G_n mu
damping mass_velocity``: LAMMPS 22 Jul 2025's classic ``fix wall/gran hooke/history`` scales
its tangential force by sqrt(delta R) (``linear_history_classic`` with a contact radius), unlike
``pair_style gran/hooke/history``; hopperflow's walls follow the pair style (checked here on
one grain, where the two LAMMPS wall styles differ by that factor).

K_n = 2e4 mg/d gives forces at the packing's (Hertz-settled) overlaps like the Hertz law's
with K_n = 4e5; the contact then lasts pi sqrt(m_eff / K_n) = 157 steps of 1e-4.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import lammps_harness as lh
from hopperflow import Simulation
from hopperflow.lammps_data import read_lammps_data
from test_lammps_compare import DATA, DT, TOL, _contact_table, _report, _slab, _trajectory_errors

KN, GN, MU = 2.0e4, 100.0, 0.5
KT = 2.0 / 7.0 * KN

pytestmark = [pytest.mark.skipif(not DATA.exists(), reason=f"{DATA} not found")]


def _classic(gt: float) -> str:
    """The classic style's arguments: K_n K_t G_n G_t mu dampflag."""
    return f"{KN!r} {KT!r} {GN!r} {gt!r} {MU!r} {1 if gt > 0 else 0}"


def _wall(name: str, gt: float) -> str:
    """A flat floor at z = 0 with the pair law (see the module documentation)."""
    return (f"fix {name} all wall/gran granular hooke {KN!r} {GN!r} tangential linear_history "
            f"{KT!r} {gt / GN!r} {MU!r} damping mass_velocity zplane 0.0 NULL")


def _sim(data: Any, periodic: tuple[bool, bool, bool], lo: Any, hi: Any, gt: float) -> Simulation:
    return Simulation(
        data.ids, data.x, data.v, data.omega, data.radius, data.mass, lo, hi, periodic,
        kn=KN, kt=KT, gamma_n=GN, gamma_t=gt, mu=MU, normal="hooke", dt=DT, skin=0.2,
        gravity=(0.0, 0.0, -1.0),
    )


@pytest.mark.parametrize("gt", [0.0, 50.0])
def test_one_step_hooke_pair_forces_match_lammps(lammps_ok: None, gt: float) -> None:
    data = read_lammps_data(DATA)
    plate = [_wall("plate", gt)]
    ref = lh.run_lammps(DATA, boundary="f f f", walls=plate, gravity=True, nsteps=1,
                        pair=f"gran/hooke/history {_classic(gt)}")
    sim = _sim(data, (False, False, False), data.box_lo, data.box_hi, gt)
    assert sim.law["normal"] == "hooke"
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), MU)
    sim.run(1)

    keys, f = _contact_table(sim.contacts())
    ref_keys = np.stack([ref["c_i"], ref["c_j"]], axis=1).astype(np.int64)
    assert np.array_equal(keys, ref_keys), "the two codes find different contacts"
    fmean = float(np.mean(np.linalg.norm(ref["c_fn"], axis=1)))
    print(f"\nHooke, G_t = {gt}, 1 step, {len(keys)} contacts, <F> = {fmean:.4f} mg")
    pf, pt = sim.pair_forces()
    assert np.array_equal(sim.get("id"), ref["id"])
    worst = [
        _report("contact force", float(np.max(np.abs(f - ref["c_f"]))), fmean),
        _report("grain pair force", float(np.max(np.abs(pf - ref["pair_f"]))), fmean),
        _report("grain pair torque", float(np.max(np.abs(pt - ref["pair_torque"]))), 0.5 * fmean),
        _report("grain total force", float(np.max(np.abs(sim.get("force") - ref["f"]))), fmean),
    ]
    # The law is not Hertz's: at these overlaps the two differ by far more than the tolerance.
    hertz = Simulation(
        data.ids, data.x, data.v, data.omega, data.radius, data.mass, data.box_lo, data.box_hi,
        (False, False, False), kn=4.0e5, kt=4.0e5 * 2 / 7, gamma_n=GN, gamma_t=gt, mu=MU,
        dt=DT, skin=0.2, gravity=(0.0, 0.0, -1.0),
    )
    hertz.run(1)
    _, fh = _contact_table(hertz.contacts())
    assert float(np.max(np.abs(fh - ref["c_f"]))) > 1e-3 * fmean
    assert max(worst) < TOL


def test_hundred_steps_hooke_slab_on_floor_match_lammps(lammps_ok: None, tmp_path: Path) -> None:
    path, data, lo, hi = _slab(tmp_path)
    nsteps, gt = 100, 50.0
    floor = [_wall("floor", gt)]
    ref = lh.run_lammps(path, boundary="p p f", walls=floor, gravity=True, nsteps=nsteps,
                        pair=f"gran/hooke/history {_classic(gt)}")
    sim = _sim(data, (True, True, False), lo, hi, gt)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), MU)
    sim.run(nsteps)
    assert np.array_equal(sim.get("id"), ref["id"])

    fmean = float(np.mean(np.linalg.norm(ref["c_fn"], axis=1)))
    t = nsteps * DT
    m = float(np.mean(data.mass))
    r = float(np.mean(data.radius))
    ckeys, cf = _contact_table(sim.contacts())
    print(f"\nHooke, {nsteps} steps, {len(data.ids)} grains, {len(ckeys)} contacts, "
          f"<F> = {fmean:.4f} mg")
    worst = _trajectory_errors(sim, ref, fmean, t, m, r)
    ref_keys = np.stack([ref["c_i"], ref["c_j"]], axis=1).astype(np.int64)
    assert np.array_equal(ckeys, ref_keys), "the two codes find different contacts"
    worst.append(_report("contact force", float(np.max(np.abs(cf - ref["c_f"]))), fmean))
    assert max(worst) < TOL
