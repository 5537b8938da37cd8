"""hopperflow.fields: coarse-grained continuum fields checked against what is known.

A settled pile of 500 grains in a cylinder (R = 3 d, a 10x softer law for speed; the floor then
lowered by 0.1 d so that the wall's friction is mobilised, as a piston does in Janssen
experiments) gives: the integral of the density is the total mass; div(sigma) = rho g inside the
packing (and not without the wall contacts' term near the walls); sigma_zz saturates with depth
and the fitted Janssen length is compared with Janssen's formula R / (2 mu K) with the measured K
and wall friction. A tiny hopper in flow gives V_z beside the binned v_z(r) profile, and the
recorder survives a checkpoint and resume. Numbers are printed (``pytest -s``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hopperflow as hf
from hopperflow import analysis as an
from hopperflow import fields as fd
from hopperflow import measure as ms
from hopperflow.demo import initial_pour
from hopperflow.protocol import HopperRun, RunInterrupted, prepare_packing
from hopperflow.scenario import Scenario

R = 3.0
N = 500
DT = 3e-4
WIDTH = 0.5


def _pile(n: int = N, seed: int = 1) -> Any:
    x, v = initial_pour(n, R, fraction=0.4, seed=seed)
    law = hf.law_from_silbert(kn=2e4, gamma_n=50)
    top = float(x[:, 2].max()) + 2.0
    sim = hf.Simulation(
        ids=np.arange(1, n + 1), x=x, v=v, omega=np.zeros((n, 3)), radius=np.full(n, 0.5), mass=np.ones(n),
        box_lo=[-R - 1, -R - 1, -1], box_hi=[R + 1, R + 1, top], periodic=[False, False, False],
        **law, dt=DT, threads=1,
    )
    floor = sim.add_plane(point=[0, 0, 0], normal=[0, 0, 1], mu=0.5)
    sim.add_cylinder(radius=R, z_lo=-1.0, z_hi=top, mu=0.5, curvature="hertz")
    per_tau = round(1.0 / DT)
    for k in range(80):
        sim.run(per_tau)
        if k > 8 and sim.kinetic_energy() / n < 1e-6:
            break
    return sim, floor


@pytest.fixture(scope="module")
def piles() -> tuple[Any, fd.Fields, fd.Fields]:
    """The settled pile's fields, then those after the floor was lowered by 0.1 d and 5 tau
    more (the column sags and the wall's friction holds part of its weight)."""
    sim, floor = _pile()
    print(f"\nsettled: t = {sim.time:.1f} tau, kinetic energy per grain {sim.kinetic_energy() / N:.2e}")
    top = float(np.max(sim.get("x")[:, 2])) + 3.0
    grid = fd.Grid(R + 2.0, -2.0, top, WIDTH / 4)
    settled = fd.frame_sums(grid, WIDTH, sim=sim).fields()
    sim.remove_wall(floor)
    sim.add_plane(point=[0, 0, -0.1], normal=[0, 0, 1], mu=0.5)
    sim.run(round(5.0 / DT))
    print(f"floor lowered: kinetic energy per grain {sim.kinetic_energy() / N:.2e}")
    lowered = fd.frame_sums(grid, WIDTH, sim=sim).fields()
    return sim, settled, lowered


@pytest.fixture(scope="module")
def pile(piles: tuple[Any, fd.Fields, fd.Fields]) -> tuple[Any, fd.Fields]:
    return piles[0], piles[2]


def _surface(fl: fd.Fields) -> float:
    g = fl.grid
    inside = g.r < R
    vol = g.cell_volume()[inside]
    phi = np.sum(fl.volume_fraction[inside] * vol, axis=0) / np.sum(vol, axis=0)
    return float(g.z[phi > 0.5 * np.median(phi[phi > 0.3])].max())


def test_the_density_integrates_to_the_mass(pile: tuple[Any, fd.Fields]) -> None:
    sim, fl = pile
    mass = float(np.sum(sim.get("mass")))
    volume = float(np.sum(4.0 / 3.0 * math.pi * sim.get("radius") ** 3))
    err_m = fl.integral(fl.density) / mass - 1.0
    err_v = fl.integral(fl.volume_fraction) / volume - 1.0
    print(f"\nmass integral: relative error {err_m:.2e}; volume: {err_v:.2e}")
    assert abs(err_m) < 1e-3 and abs(err_v) < 1e-3
    # the bulk of a random packing: 0.55 < phi < 0.66
    g = fl.grid
    bulk = (g.r[:, None] < R - 1.5) & (g.z[None, :] > 2.0) & (g.z[None, :] < _surface(fl) - 2.0)
    phi = float(np.mean(fl.volume_fraction[bulk]))
    print(f"bulk volume fraction {phi:.3f}")
    assert 0.55 < phi < 0.66


def test_momentum_balance_in_the_settled_packing(piles: tuple[Any, fd.Fields, fd.Fields]) -> None:
    _, fl, lowered = piles
    g, w = fl.grid, fl.width
    top = _surface(fl)
    r, z = g.r[:, None], g.z[None, :]
    rho_g = float(np.mean(fl.density[(r < R - 1.5) & (z > 2) & (z < top - 2)]))  # g = 1
    res = fd.momentum_residual(fl)
    interior = (r < R - 3 * w) & (z > 3 * w) & (z < top - 3 * w)
    packing = (r < R) & (z > -0.1) & (z < top - 3 * w)  # up to the walls: with their traction
    out = {}
    for name, m in (("interior", interior), ("to the walls", packing)):
        for c in ("r", "z"):
            e = res[c][m] / rho_g
            out[name, c] = (float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e))))
            print(f"\n{name} ({c}): residual rms {out[name, c][0]:.4f}, max {out[name, c][1]:.4f} of rho g", end="")
    for v in out.values():
        assert v[0] < 0.02 and v[1] < 0.1
    # with the grains' net force (m a) the balance is an identity at every instant: what is left
    # is the numerical error; the lowered pile, still creeping, is balanced only with it
    for label, f in (("settled", fl), ("lowered", lowered)):
        full = fd.momentum_residual(f, inertia=True)
        static = fd.momentum_residual(f)
        e_full = float(np.sqrt(np.mean((full["z"][packing] / rho_g) ** 2)))
        e_static = float(np.sqrt(np.mean((static["z"][packing] / rho_g) ** 2)))
        print(f"\n{label}: z residual rms {e_static:.4f} static, {e_full:.5f} with m a", end="")
        assert e_full < 0.005
    # the stress carries the weight: d sigma_zz / dz = -rho g
    assert np.mean(res["div_z"][interior]) / rho_g == pytest.approx(-1.0, abs=0.02)
    # without the wall contacts' term (stress and traction) the balance fails at the walls
    wall_less = fd.Fields(fl.grid, fl.width, fl.frames, {
        **fl.sums, **{k: np.zeros_like(v) for k, v in fl.sums.items() if k[:2] in ("w_", "t_")}})
    bad = fd.momentum_residual(wall_less)
    near = (r > R - 2 * w) & (r < R) & (z > 1) & (z < top - 3 * w)
    e_bad = float(np.sqrt(np.mean((bad["r"][near] / rho_g) ** 2)))
    print(f"\nwithout the wall term: residual rms {e_bad:.3f} of rho g at the wall")
    assert e_bad > 0.3


def test_janssen_saturation_in_the_cylinder(pile: tuple[Any, fd.Fields]) -> None:
    _, fl = pile
    j = fd.janssen_fit(fl, R, z_lo=1.5)
    print(
        f"\nJanssen: fitted lambda = {j.length:.2f} ± {j.length_err:.2f} d (surface {j.surface:.1f} d, rho {j.density:.3f});"
        f" R / (2 mu K) with the measured K = {j.k_wall:.3f} and mu = {j.mu_mobilised:.3f}: {j.length_measured_k:.2f} d;"
        f" with Rankine's K and mu_w = 0.5: {j.length_rankine:.2f} d; bottom: {j.hydrostatic_ratio:.2f} of hydrostatic;"
        f" misfit {j.rms_misfit:.3f}"
    )
    assert j.hydrostatic_ratio < 0.8  # the wall carries part of the weight: sigma_zz saturates
    assert j.rms_misfit < 0.05
    assert 0 < j.mu_mobilised <= 0.5 + 1e-9  # Coulomb: the wall's friction is within mu_w
    assert j.length == pytest.approx(j.length_measured_k, rel=0.25)


def test_velocity_of_a_known_motion() -> None:
    """Grains of a random packing given a rigid rotation about the axis plus a shear v_z(r):
    V_theta = Omega r and V_z = v_z(r) where the grains are dense, V_r = 0."""
    rng = np.random.default_rng(3)
    n = 6000
    rad = 4.0 * np.sqrt(rng.uniform(size=n))
    ang = rng.uniform(0, 2 * math.pi, size=n)
    x = np.column_stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(0, 10, size=n)])
    omega = 0.3
    vz = -1.0 + 0.05 * rad**2
    v = np.column_stack([-omega * x[:, 1], omega * x[:, 0], vz])
    grid = fd.Grid(5.0, -2.0, 12.0, 0.25)
    fl = fd.frame_sums(grid, 0.5, x=x, v=v, radius=np.full(n, 0.5), mass=np.ones(n)).fields()
    vel = fl.velocity()
    r = grid.r[:, None]
    m = (r < 3.0) & (grid.z[None, :] > 2) & (grid.z[None, :] < 8)
    vt_exp = np.broadcast_to(omega * r, vel["t"].shape)[m]
    vz_exp = np.broadcast_to(-1.0 + 0.05 * r**2 + 0.05 * 2 * 0.25, vel["z"].shape)[m]  # smoothing adds 2 w^2 to rho^2
    assert np.max(np.abs(vel["t"][m] - vt_exp)) < 0.05 * omega * 3
    assert np.max(np.abs(vel["r"][m])) < 0.02
    assert np.max(np.abs(vel["z"][m] - vz_exp)) < 0.03
    # the kinetic stress of a deterministic motion is only the smoothing's spread: small
    ks = fl.kinetic_stress()
    assert np.max(np.abs(ks["zz"][m])) < 0.05 * np.max(fl.density[m])


# ---- on the fly, in a tiny hopper ----------------------------------------------------------------


def tiny(**changes: Any) -> Scenario:
    """As tests/test_measure.py: R = 3 d, 250 grains, a 10x softer law (dt 5e-4)."""
    base: dict[str, Any] = {
        "name": "tiny-fields", "geometry.radius": 3.0, "geometry.z_f": 4.0, "geometry.height": 20.0,
        "geometry.r_f": 2.0, "geometry.r_f_pour": 1.0, "grains.n": 250, "law.k_n": 2e4,
        "numerics.dt": 5e-4, "numerics.threads": 1, "numerics.seed": 7, "protocol.pour_band": 8.0,
        "protocol.pour_interval": 1.0, "protocol.settle_ke": 1e-3, "protocol.settle_interval": 0.5,
        "protocol.flow_criterion": "cycled", "protocol.steady_window": 1.0, "protocol.steady_windows": 2,
        "protocol.steady_tolerance": 1.0, "protocol.jam_window": 3.0, "protocol.sample_interval": 0.25,
        "protocol.run_time": 4.0, "protocol.measure_time": 0.0, "output.checkpoint_interval": 0.0,
        "output.timeseries_interval": 0.0,
    }
    base.update(changes)
    return Scenario().updated(base)


def _observers() -> list[ms.Measurement]:
    w = ms.Window(at_criterion=False, start_after=1.0)
    # bins of several grain layers: the binned mean's noise is then below the comparison's tolerance
    profile = ms.VelocityProfile(0.25, w, z_levels=[2.0, 4.0, 6.0, 8.0], dz=2.0, r_edges=np.arange(0.0, 3.01, 1.0))
    return [
        profile,
        fd.FieldRecorder(0.25, w, width=0.5, block=1.0),
        fd.FieldRecorder(0.25, w, width=0.25, block=1.0, name="fields_fine"),
    ]


@pytest.fixture(scope="module")
def flowing(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    packing = prepare_packing(tiny(), tmp_path_factory.mktemp("fpacking"))
    folder = tmp_path_factory.mktemp("fflow")
    run = HopperRun.from_packing(tiny(), packing, folder=folder, observers=_observers())
    run.run()
    return packing, folder


def test_velocity_field_agrees_with_the_binned_profile(flowing: tuple[Path, Path]) -> None:
    """V_z averaged over the bins of the v_z(r) profile (mass-weighted, int p_z / int rho) is
    the bins' mean up to the kernel's smearing of grains across the bins' edges, which grows
    with w times the velocity gradient: within 10 % of the level's largest |v_z| with w = d/4,
    and closer than with w = d/2 where the gradient is steep (the funnel)."""
    _, folder = flowing
    p = ms.load(folder, "profile")
    mean, _err = an.profile(p["s"].sum(0), p["s2"].sum(0), p["count"].sum(0), min_count=50)
    worst: dict[str, list[float]] = {}
    for name in ("fields", "fields_fine"):
        sums = fd.load_fields(folder, name)
        assert sums is not None and sums.frames == 13  # every 0.25 tau from 1 to 4 tau after the opening
        fl = sums.fields()
        assert np.nanmean(fl.velocity()["z"][fl.density > 0.3]) < 0  # down
        worst[name] = []
        for k, (lo, hi) in enumerate(np.column_stack([p["z_levels"] - p["dz"] / 2, p["z_levels"] + p["dz"] / 2])):
            cg = fd.binned_velocity(fl, p["r_edges"], float(lo), float(hi))
            ok = np.isfinite(mean[k]) & np.isfinite(cg)
            assert ok.sum() >= 2
            diff = float(np.max(np.abs(cg[ok] - mean[k][ok]))) / float(np.max(np.abs(mean[k][ok])))
            worst[name].append(diff)
            print(f"\nw = {sums.width}, z = {p['z_levels'][k]:.1f}: binned {np.round(mean[k][ok], 3)},"
                  f" fields {np.round(cg[ok], 3)} ({diff:.3f})", end="")
    print()
    assert max(worst["fields_fine"]) < 0.1
    assert worst["fields_fine"][0] < worst["fields"][0]  # the lowest level, in the funnel
    assert max(worst["fields"][1:]) < 0.1  # in the cylinder's plug flow the gradient is small


def test_the_recorder_resumes_to_the_same_sums(flowing: tuple[Path, Path], tmp_path: Path) -> None:
    packing, folder = flowing
    sc = tiny()
    run = HopperRun.from_packing(sc, packing, folder=tmp_path, observers=_observers())
    run.stop_at_step = int(run.sim.step) + 4700  # 2.35 tau after the opening: inside the window
    with pytest.raises(RunInterrupted):
        run.run()
    again = HopperRun.resume(tmp_path / "checkpoints", observers=_observers())
    ms.prime(again)
    again.run()
    for name in ("fields", "fields_fine"):
        a, b = fd.load_fields(folder, name), fd.load_fields(tmp_path, name)
        assert a is not None and b is not None and a.frames == b.frames
        for k in fd.SUM_KEYS:
            np.testing.assert_allclose(a.data[k], b.data[k], rtol=1e-12, atol=1e-12, err_msg=k)


def test_snapshot_files_give_the_kinetic_fields(pile: tuple[Any, fd.Fields], tmp_path: Path) -> None:
    """From a snapshot's arrays (no contacts) the grains' fields equal those of the engine state."""
    sim, fl = pile
    grid = fl.grid
    s = fd.frame_sums(grid, WIDTH, x=sim.get("x"), v=sim.get("v"), radius=sim.get("radius"), mass=sim.get("mass"))
    for k in ("mass", "volume", "p_z", "k_zz"):
        np.testing.assert_allclose(s.data[k], fl.sums[k], rtol=1e-12, atol=1e-14)
    assert not np.any(s.data["c_zz"])
