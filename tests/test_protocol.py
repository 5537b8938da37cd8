"""The paper's protocol end to end on a tiny hopper: pour, settle, open, flow, jam, reuse."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hopperflow
from hopperflow.lammps_data import write_lammps_data
from hopperflow.protocol import (
    STEADY_MIN_COUNT,
    HopperRun,
    Progress,
    packing_key,
    passages,
    prepare_packing,
    sweep,
)
from hopperflow.scenario import Scenario


def tiny(**changes: Any) -> Scenario:
    """A hopper of R = 3 d with 250 grains and a 10x softer law (dt 5e-4, 64 steps per contact):
    the whole protocol in a few seconds."""
    base = {
        "name": "tiny",
        "geometry.radius": 3.0,
        "geometry.z_f": 4.0,
        "geometry.height": 20.0,
        "geometry.r_f": 2.0,
        "geometry.r_f_pour": 1.0,
        "grains.n": 250,
        "law.k_n": 2e4,
        "numerics.dt": 5e-4,
        "numerics.threads": 2,
        "numerics.seed": 7,
        "protocol.pour_band": 8.0,
        "protocol.pour_interval": 1.0,
        "protocol.settle_ke": 1e-3,
        "protocol.settle_interval": 0.5,
        "protocol.flow_criterion": "steady",
        "protocol.steady_window": 1.0,
        "protocol.jam_window": 2.0,
        "protocol.sample_interval": 0.25,
        "protocol.run_time": 6.0,
        "output.checkpoint_interval": 0.0,
    }
    base.update(changes)
    return Scenario().updated(base)


@pytest.fixture(scope="module")
def packing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("packing")
    reports: list[Progress] = []
    path = prepare_packing(tiny(), folder, progress=reports.append)
    phases = {r.phase for r in reports}
    assert {"pour", "settle"} <= phases
    assert all(r.n_target == 250 for r in reports)
    assert any(r.steps_per_s > 0 and r.eta_s is not None for r in reports)
    return path


def _inside(run: HopperRun) -> None:
    x = np.asarray(run.sim.get("x"))
    r = np.asarray(run.sim.get("radius"))
    rho = np.hypot(x[:, 0], x[:, 1])
    assert np.all(rho + r < run.scenario.geometry.radius + 0.1)


def test_pour_and_settle_make_a_packing(packing: Path) -> None:
    run = HopperRun.from_packing(tiny(), packing, write=False)
    assert run.state.phase == "open"
    assert run.n == 250
    assert run.state.pour is not None and run.state.pour["n_inserted"] == 250
    assert run.state.settle is not None and run.state.settle["settled"]
    assert run.ke_per_grain() < 1e-3
    ids = np.asarray(run.sim.get("id"))
    assert np.array_equal(ids, np.arange(1, 251))
    x = np.asarray(run.sim.get("x"))
    assert x[:, 2].min() > 0.4  # on the plate, none through the closed aperture
    assert x[:, 2].max() < tiny().derived().pile_height + 3.0
    _inside(run)


def test_wide_aperture_flows(packing: Path, tmp_path: Path) -> None:
    reports: list[Progress] = []
    run = HopperRun.from_packing(tiny(), packing, folder=tmp_path / "wide", progress=reports.append)
    res = run.run()
    f = res.flow
    assert f is not None
    assert not f.jammed and f.n_through > 20
    assert f.criterion_met and f.stop_reason == "criterion"
    assert f.flow_rate > 1.0 and f.mass_flow_rate == pytest.approx(f.flow_rate)
    assert run.n == 250  # grains conserved
    _inside(run)
    assert any(r.phase == "flow" and r.n_through > 0 for r in reports)
    rows = (tmp_path / "wide" / "flow.csv").read_text().splitlines()
    assert rows[0].startswith("t_since_open") and len(rows) > 5
    out = json.loads((tmp_path / "wide" / "result.json").read_text())
    assert out["flow"]["n_through"] == f.n_through and out["phase"] == "done"
    assert Scenario.from_toml(tmp_path / "wide" / "scenario.toml") == tiny()
    assert (tmp_path / "wide" / "checkpoints").is_dir()
    # the processor time of every thread, at most the wall time times the threads (and some)
    assert f.threads == run.sim.threads >= 1 and f.cpu_s is not None
    assert 0.0 < f.cpu_s <= 1.2 * f.wall_s * f.threads + 0.5
    assert out["flow"]["cpu_s"] == f.cpu_s
    # one thread count throughout: the share per thread is the processor time over it
    assert f.thread_s == pytest.approx(f.cpu_s / f.threads)


def test_processor_time_unknown_stays_unknown(packing: Path) -> None:
    # as after a resume from a checkpoint written before the processor time was kept
    run = HopperRun.from_packing(tiny(), packing, write=False)
    run.state.cpu_s["flow"] = None
    run.state.thread_s["flow"] = None
    f = run.run().flow
    assert f is not None and f.cpu_s is None and f.thread_s is None and f.wall_s > 0


def test_narrow_aperture_jams(packing: Path) -> None:
    run = HopperRun.from_packing(tiny(**{"geometry.r_f": 1.0}), packing, write=False)
    f = run.run().flow
    assert f is not None
    assert f.jammed and f.stop_reason == "jammed" and not f.criterion_met
    assert f.jam_time is not None and f.jam_time <= f.duration - 2.0 + 1e-9
    assert f.duration < 6.0


def test_open_widens_only(packing: Path) -> None:
    run = HopperRun.from_packing(tiny(), packing, write=False)
    with pytest.raises(hopperflow.ConfigError, match=r"geometry\.r_f = 0\.5"):
        run.open(0.5)
    run.open(1.5)
    assert run.scenario.geometry.r_f == 1.5
    walls = run.sim.walls()
    assert len(walls) == 1  # the plate is gone; one hopper wall
    with pytest.raises(hopperflow.HopperflowError, match="phase 'flow'"):
        run.settle()


def test_packing_is_reused_and_checked(packing: Path) -> None:
    mtime = packing.stat().st_mtime_ns
    again = prepare_packing(tiny(**{"geometry.r_f": 1.5}), packing.parent)
    assert again == packing and packing.stat().st_mtime_ns == mtime
    assert packing.name == f"packing-{packing_key(tiny())}.h5"
    assert packing_key(tiny(**{"geometry.r_f": 1.5})) == packing_key(tiny())
    assert packing_key(tiny(**{"grains.n": 240})) != packing_key(tiny())
    with pytest.raises(hopperflow.ConfigError, match=r"grains.n .*differs from the checkpoint"):
        HopperRun.from_packing(tiny(**{"grains.n": 240}), packing, write=False)


def test_sweep_pours_once(packing: Path, tmp_path: Path) -> None:
    import shutil

    shutil.copy(packing, tmp_path / packing.name)
    res = sweep(tiny(**{"protocol.run_time": 1.5}), [1.5, 2.0], folder=tmp_path)
    assert [r.r_f for r in res] == [1.5, 2.0]
    assert not (tmp_path / "packing-run").exists()  # the cached packing was used
    assert (tmp_path / "r_f-1.5" / "result.json").exists() and (tmp_path / "r_f-2" / "flow.csv").exists()


def test_start_from_lammps_data(packing: Path, tmp_path: Path) -> None:
    settled = HopperRun.from_packing(tiny(), packing, write=False)
    sim = settled.sim
    lo, hi = sim.box_lo, sim.box_hi
    data = tmp_path / "settled.data"
    write_lammps_data(
        data,
        ids=sim.get("id"),
        x=sim.get("x"),
        v=sim.get("v"),
        omega=sim.get("omega"),
        radius=sim.get("radius"),
        mass=sim.get("mass"),
        box_lo=lo,
        box_hi=hi,
    )
    sc = tiny(**{"protocol.packing": str(data), "protocol.run_time": 2.0})
    run = HopperRun.new(sc, write=False)
    assert run.state.phase == "settle"
    res = run.run()
    assert res.settle is not None and res.settle.settled
    assert res.flow is not None and res.flow.n_through > 0
    with pytest.raises(hopperflow.ConfigError, match=r"grains.n = 200 is invalid: must be 250"):
        HopperRun.from_lammps_data(tiny(**{"grains.n": 200}), data, write=False)
    with pytest.raises(hopperflow.ConfigError, match=r"geometry.height"):
        HopperRun.from_lammps_data(tiny(**{"geometry.height": 24.0}), data, write=False)


def test_a_flow_stops_at_its_run_time_despite_the_rounding_of_its_clock(packing: Path, tmp_path: Path) -> None:
    """The flow's clock is a sum of steps. A long run's sum ends a little short of its
    run_time; that shortfall (here made by shifting the opening time by 0.3 of a step) must not
    add a chunk of one step and a second sample at the same time."""
    sc = tiny(**{"protocol.run_time": 1.0})
    dt = sc.numerics.dt
    run = HopperRun.from_packing(sc, packing, folder=tmp_path / "f")
    run.open()
    assert run.state.open_time is not None
    run.state.open_time += 0.3 * dt
    step0 = int(run.sim.step)
    f = run.run().flow
    assert f is not None and f.stop_reason == "run_time"
    assert int(run.sim.step) - step0 == round(1.0 / dt)
    times = [ln.split(",")[0] for ln in (tmp_path / "f" / "flow.csv").read_text().splitlines()[1:]]
    assert len(times) == len(set(times)) == 1 + round(1.0 / sc.protocol.sample_interval)


def test_passages_count_periodic_crossings() -> None:
    L, zc = 20.0, -1.0
    u0 = np.array([5.0, 0.2, 15.0, 0.5, -0.5])
    u = np.array([5.0, -1.5, -30.0, -21.5, 0.3])
    # still; once through; twice (-1 and -21 crossed); twice; below the level and back up
    assert passages(u0, u, zc, L).tolist() == [0, 1, 2, 2, 0]


def test_steady_criterion_on_synthetic_counts() -> None:
    sc = tiny(
        **{"protocol.steady_window": 2.0, "protocol.steady_windows": 3, "protocol.steady_tolerance": 0.1}
    )
    run = HopperRun(sc, write=False)
    ts = np.arange(0.0, 8.01, 0.25)
    run._samples = [(float(t), int(50 * t), 0, 50.0 * t) for t in ts]
    assert run._steady()
    run._samples = [(float(t), int(50 * t**1.5), 0, 0.0) for t in ts]
    assert not run._steady()  # accelerating
    run._samples = [(float(t), int(50 * t), 0, 0.0) for t in ts[ts <= 7.5]]
    assert not run._steady()  # the first window (transient) would be needed
    slow = (STEADY_MIN_COUNT - 1) / 2.0
    run._samples = [(float(t), int(slow * t), 0, 0.0) for t in ts]
    assert not run._steady()  # too few grains per window to tell


def test_stationary_criterion_on_synthetic_funnel() -> None:
    sc = tiny(
        **{"protocol.steady_window": 2.0, "protocol.steady_windows": 3, "protocol.steady_tolerance": 0.05}
    )
    run = HopperRun(sc, write=False)
    ts = np.arange(0.0, 8.01, 0.25)
    run._samples = [(float(t), int(50 * t), 0, 50.0 * t) for t in ts]
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.01, size=(len(ts), 3))
    base = np.array([100.0, 5.0, 2.0])
    run._funnel = [(float(t), *(base * (1 + e))) for t, e in zip(ts, noise, strict=True)]
    assert run._stationary()
    # the mean force still relaxing: 3 % per window over the last three windows
    run._funnel = [(float(t), 100.0, 5.0, 2.0 * (1 + 0.015 * t)) for t in ts]
    assert run._steady() and not run._stationary()
    # the funnel emptying while the outflow looks steady
    run._funnel = [(float(t), 100.0 - 3.0 * t, 5.0, 2.0) for t in ts]
    assert not run._stationary()
    # a steady funnel does not make an unsteady outflow stationary
    run._funnel = [(float(t), 100.0, 5.0, 2.0) for t in ts]
    run._samples = [(float(t), int(50 * t**1.5), 0, 0.0) for t in ts]
    assert not run._stationary()


def test_every_criterion_time_is_recorded(packing: Path) -> None:
    sc = tiny(**{"protocol.flow_criterion": "stationary", "protocol.steady_tolerance": 0.3,
                 "protocol.measure_time": 1.0, "protocol.run_time": 8.0})
    run = HopperRun.from_packing(sc, packing, write=False)
    f = run.run().flow
    assert f is not None and not f.jammed
    ev = f.events
    assert "steady" in ev and "stationary" in ev
    assert ev["stationary"] >= ev["steady"]
    assert f.criterion == "stationary" and f.criterion_time == ev["stationary"]
    assert f.stop_reason == "criterion"
    funnel = np.asarray(run._funnel)
    assert len(funnel) == len(run._samples) and funnel[:, 1].max() > 0 and funnel[:, 3].max() > 0


REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "hopper_settled_N40000.data"


@pytest.mark.skipif(not REFERENCE.is_file(), reason="shared/reference packing not present")
def test_paper_scenario_starts_from_the_shared_packing() -> None:
    root = Path(__file__).resolve().parents[1]
    sc = Scenario.from_toml(root / "examples" / "hopper_paper.toml").updated(
        {"protocol.packing": str(REFERENCE)}
    )
    run = HopperRun.new(sc, write=False)
    assert run.state.phase == "settle" and run.n == 40000
    run.sim.run(5)
    wc = run.sim.wall_contacts()
    assert len(wc["overlap"]) > 1000 and float(np.max(wc["overlap"])) < 0.05  # resting on the walls
    assert float(np.max(run.sim.contacts()["overlap"])) < 0.05
    assert np.asarray(run.sim.get("x"))[:, 2].max() < sc.derived().pile_height + 1.5
