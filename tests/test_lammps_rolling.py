"""Rolling resistance against LAMMPS 22 Jul 2025's ``pair_style granular ... rolling sds``
(and ``fix wall/gran granular ... rolling sds`` for the floor), with the tolerances of
tests/test_lammps_compare.py:

1. the shared 40000-grain packing, 1 step: every grain's force and torque to 1e-9 of the mean
   contact force <F> (torques of <F> d/2), for the Hertz and the Hooke normal part, with a
   slider that holds most contacts and one that lets most roll;
2. 100 steps of the periodic slab on a flat floor: positions, velocities, angular
   velocities, forces and torques, to the change a force error of 1e-9 <F> would make.

The tangential force is off (K_t = 0, mu = 0) in both codes: ``pair_style granular`` applies
the tangential force's torque at R_i - delta/2 from the centre, where hopperflow, as the
classic ``gran/*/history`` styles, applies it at R_i; the torques compared are then those of
rolling resistance alone (test_lammps_compare.py and test_lammps_hooke.py check the tangential
part against the classic styles). Without walls (1.) the torque of a grain is its pair torque.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import lammps_harness as lh
from hopperflow import Simulation
from hopperflow.lammps_data import read_lammps_data
from test_lammps_compare import DATA, DT, TOL, _report, _slab, _trajectory_errors

GN = 100.0
KR, GR = 1.0e3, 5.0
LAWS = {
    # normal: (K_n, LAMMPS normal and damping)
    "hertz": (4.0e5, "hertz {kn!r} {gn!r} damping viscoelastic"),
    "hooke": (2.0e4, "hooke {kn!r} {gn!r} damping mass_velocity"),
}

pytestmark = [pytest.mark.skipif(not DATA.exists(), reason=f"{DATA} not found")]


def _model(normal: str, mur: float) -> str:
    kn, fmt = LAWS[normal]
    return (fmt.format(kn=kn, gn=GN) + " tangential linear_history 0 0 0"
            f" rolling sds {KR!r} {GR!r} {mur!r}")


def _sim(data: Any, periodic: tuple[bool, bool, bool], lo: Any, hi: Any, normal: str,
         mur: float) -> Simulation:
    return Simulation(
        data.ids, data.x, data.v, data.omega, data.radius, data.mass, lo, hi, periodic,
        kn=LAWS[normal][0], kt=0.0, gamma_n=GN, gamma_t=0.0, mu=0.0, normal=normal,
        rolling_k=KR, rolling_gamma=GR, mu_roll=mur, dt=DT, skin=0.2, gravity=(0.0, 0.0, -1.0),
    )


def _mean_contact_force(sim: Simulation) -> float:
    c = sim.contacts()
    return float(np.mean(np.abs(c["fnorm"])))


@pytest.mark.parametrize("normal", ["hertz", "hooke"])
@pytest.mark.parametrize("mur", [0.1, 1e-3])
def test_one_step_rolling_torques_match_lammps(lammps_ok: None, normal: str, mur: float) -> None:
    data = read_lammps_data(DATA)
    ref = lh.run_lammps(DATA, boundary="f f f", walls=[], gravity=True, nsteps=1,
                        pair="granular", pair_coeff=_model(normal, mur))
    sim = _sim(data, (False, False, False), data.box_lo, data.box_hi, normal, mur)
    assert sim.law["mu_roll"] == mur
    sim.run(1)
    assert np.array_equal(sim.get("id"), ref["id"])
    fmean = _mean_contact_force(sim)
    # The slider's share: contacts whose rolling torque is at its limit.
    print(f"\n{normal}, mu_roll = {mur}, 1 step, <F> = {fmean:.4f} mg")
    torque = sim.get("torque")
    worst = [
        _report("grain force", float(np.max(np.abs(sim.get("force") - ref["f"]))), fmean),
        _report("grain torque", float(np.max(np.abs(torque - ref["torque"]))), 0.5 * fmean),
    ]
    # The torques are rolling resistance's alone, and not small.
    assert float(np.mean(np.linalg.norm(ref["torque"], axis=1))) > 1e-4 * fmean
    assert max(worst) < TOL


def test_hundred_steps_rolling_slab_on_floor_match_lammps(lammps_ok: None, tmp_path: Path) -> None:
    path, data, lo, hi = _slab(tmp_path)
    nsteps, normal, mur = 100, "hertz", 0.1
    floor = ["fix floor all wall/gran granular " + _model(normal, mur) + " zplane 0.0 NULL"]
    ref = lh.run_lammps(path, boundary="p p f", walls=floor, gravity=True, nsteps=nsteps,
                        pair="granular", pair_coeff=_model(normal, mur))
    sim = _sim(data, (True, True, False), lo, hi, normal, mur)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0)
    w0 = sim.get("omega")
    sim.run(nsteps)
    assert np.array_equal(sim.get("id"), ref["id"])
    fmean = _mean_contact_force(sim)
    t = nsteps * DT
    m = float(np.mean(data.mass))
    r = float(np.mean(data.radius))
    print(f"\n{normal} with rolling, {nsteps} steps, {len(data.ids)} grains, <F> = {fmean:.4f} mg;"
          f" mean |omega change| {np.mean(np.linalg.norm(sim.get('omega') - w0, axis=1)):.3e}")
    worst = _trajectory_errors(sim, ref, fmean, t, m, r)
    assert max(worst) < TOL
