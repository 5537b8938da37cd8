"""hopperflow.measure on a tiny hopper: what each observer records, that it leaves the dynamics
alone, and that a run interrupted and resumed measures the same as one that was not."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hopperflow import analysis as an
from hopperflow import measure as ms
from hopperflow.protocol import HopperRun, RunInterrupted, prepare_packing
from hopperflow.scenario import Scenario


def tiny(**changes: Any) -> Scenario:
    """R = 3 d, 250 grains, a 10x softer law (dt 5e-4): pour, settle and flow in seconds."""
    base: dict[str, Any] = {
        "name": "tiny-measure",
        "geometry.radius": 3.0,
        "geometry.z_f": 4.0,
        "geometry.height": 20.0,
        "geometry.r_f": 2.0,
        "geometry.r_f_pour": 1.0,
        "grains.n": 250,
        "law.k_n": 2e4,
        "numerics.dt": 5e-4,
        "numerics.threads": 1,
        "numerics.seed": 7,
        "protocol.pour_band": 8.0,
        "protocol.pour_interval": 1.0,
        "protocol.settle_ke": 1e-3,
        "protocol.settle_interval": 0.5,
        "protocol.flow_criterion": "cycled",
        "protocol.steady_window": 1.0,
        "protocol.steady_windows": 2,
        "protocol.steady_tolerance": 1.0,
        "protocol.jam_window": 3.0,
        "protocol.sample_interval": 0.25,
        "protocol.run_time": 4.0,
        "protocol.measure_time": 0.0,
        "output.checkpoint_interval": 0.0,
        "output.timeseries_interval": 0.0,
        "output.tracer_time": 0.5,
    }
    base.update(changes)
    return Scenario().updated(base)


@pytest.fixture(scope="module")
def packing(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return prepare_packing(tiny(), tmp_path_factory.mktemp("mpacking"))


def observers(sc: Scenario) -> list[ms.Measurement]:
    w = ms.Window(at_criterion=False, start_after=1.0)
    return ms.paper_measurements(sc, window=w, force_interval=0.25, tracer_times=[0.5, 1.5, 3.0], collision_window=0.5)


@pytest.fixture(scope="module")
def measured(packing: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    folder = tmp_path_factory.mktemp("measured")
    sc = tiny()
    run = HopperRun.from_packing(sc, packing, folder=folder, observers=observers(sc))
    run.run()
    return folder, np.asarray(run.sim.get("x"))


def test_every_measurement_writes_its_file(measured: tuple[Path, Any]) -> None:
    folder, _ = measured
    names = {p.stem for p in (folder / "measure").glob("*.npz")}
    assert names == {"forces", "impulses", "collisions", "intervals", "profile", "tracers"}
    assert not list((folder / "measure").glob("*.partial.npz"))
    data = an.load_run(folder)
    f = data["forces"]
    assert f["fnorm"].size > 100 and float(f["window_start_time"] - f["open_time"]) == pytest.approx(1.0)
    assert np.all((f["z"] >= 0) & (f["z"] < 4.0))  # the funnel of this hopper: z_f = 4 d
    # frames every 0.25 tau from t = 1 to the end of the run (4 tau after the opening)
    assert f["chunk_len"].size == 13 and np.all(np.diff(f["chunk_step"]) == 500)
    assert np.median(f["fnorm"]) > 0


def test_impulses_are_complete_contacts_in_the_window(measured: tuple[Path, Any]) -> None:
    folder, _ = measured
    i = ms.load(folder, "impulses")
    assert i["impulse"].size > 100
    assert i["end_step"].shape == i["impulse"].shape
    assert np.all(i["end_step"] >= i["window_start_step"]) and np.all(i["end_step"] <= i["window_end_step"])
    assert np.all(i["start_step"] <= i["end_step"])
    assert np.all((i["z"] >= 0) & (i["z"] < 4.0))
    assert i["is_wall"].any() and (~i["is_wall"]).any()
    pairs = ~i["is_wall"]
    assert np.all(i["impulse"][pairs] > -1e-9)
    # impulse ~ normal force x duration: a consistency check within an order of magnitude
    f = ms.load(folder, "forces")
    dur = (i["end_step"] - i["start_step"])[pairs] * float(i["dt"])
    ratio = i["impulse"][pairs].sum() / dur.sum() / float(np.mean(f["fnorm"]))
    assert 0.1 < ratio < 10


def test_collisions_intervals_profile_and_tracers(measured: tuple[Path, Any]) -> None:
    folder, _ = measured
    c = ms.load(folder, "collisions")
    assert c["collisions"].shape[1] == 250 and c["x"].shape[1:] == (250, 3)
    assert np.all(np.diff(c["collisions"], axis=0) >= 0) and np.diff(c["collisions"], axis=0).sum() > 0
    iv = ms.load(folder, "intervals")
    assert iv["inside"].shape[1] == iv["edges"].size - 1
    assert iv["inside"].sum() > 0 and iv["outside"].sum() > 0
    p = ms.load(folder, "profile")
    mean, _err = an.profile(p["s"].sum(0), p["s2"].sum(0), p["count"].sum(0))
    assert mean.shape == (p["z_levels"].size, p["r_edges"].size - 1)
    assert np.nanmean(mean) < 0  # grains flow down
    t = ms.load(folder, "tracers")
    assert list(t["time"]) == pytest.approx([0.5, 1.5, 3.0])
    assert t["x"].shape == (3, t["ids"].size, 3) and t["ids"].size > 0
    assert t["x_all"].shape == (250, 3)


def test_observers_leave_the_dynamics_alone(packing: Path, measured: tuple[Path, Any], tmp_path: Path) -> None:
    _, x_measured = measured
    run = HopperRun.from_packing(tiny(), packing, folder=tmp_path)
    run.run()
    assert np.array_equal(np.asarray(run.sim.get("x")), x_measured)


def test_a_resumed_run_measures_the_same(packing: Path, measured: tuple[Path, Any], tmp_path: Path) -> None:
    folder, _ = measured
    sc = tiny()
    run = HopperRun.from_packing(sc, packing, folder=tmp_path, observers=observers(sc))
    stop = int(run.sim.step) + 5200  # 2.6 tau after the opening: inside the window
    run.stop_at_step = stop
    with pytest.raises(RunInterrupted):
        run.run()
    assert (tmp_path / "measure" / "forces.partial.npz").exists()
    again = HopperRun.resume(tmp_path / "checkpoints", observers=observers(sc))
    ms.prime(again)  # recording on from the checkpoint's step
    again.run()
    for name in ("forces", "impulses", "collisions", "intervals", "profile", "tracers"):
        a, b = ms.load(folder, name), ms.load(tmp_path, name)
        assert set(a) == set(b), name
        for k in a:
            if name in ("impulses", "intervals") and k in ("chunk_step", "chunk_len", "inside", "outside"):
                # drained at the checkpoint too: other chunks, the same rows; the region of a
                # collision interval is where the grain is at the drain, so only the total agrees
                if k == "inside":
                    ta, tb = (d["inside"].sum(0) + d["outside"].sum(0) for d in (a, b))
                    assert np.array_equal(ta, tb), f"{name}.{k}"
                    assert abs(int(a[k].sum()) - int(b[k].sum())) <= 0.1 * int(a[k].sum())
                continue
            assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), f"{name}.{k}"


def _same(a_folder: Path, b_folder: Path, names: tuple[str, ...]) -> None:
    for name in names:
        a, b = ms.load(a_folder, name), ms.load(b_folder, name)
        assert set(a) == set(b), name
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), f"{name}.{k}"


def test_a_window_that_ended_stays_measured_after_a_resume(packing: Path, tmp_path: Path) -> None:
    """A window that ends before the run does (1-2 tau after the opening) is not taken again by
    a run resumed after it ended, and one resumed from a checkpoint inside it, after it ended,
    goes on from that checkpoint: both measure what the uninterrupted run did."""
    sc = tiny()

    def obs() -> list[ms.Measurement]:
        w = ms.Window(at_criterion=False, start_after=1.0, duration=1.0)
        return [ms.ForceSampler(0.25, w), ms.VelocityProfile(0.25, w)]

    names = ("forces", "profile")
    whole = tmp_path / "whole"
    HopperRun.from_packing(sc, packing, folder=whole, observers=obs()).run()
    f = ms.load(whole, "forces")
    assert float(f["window_end_time"] - f["open_time"]) == pytest.approx(2.0)

    cut = tmp_path / "cut"
    run = HopperRun.from_packing(sc, packing, folder=cut, observers=obs())
    start = int(run.sim.step)
    run.stop_at_step = start + 3000  # 1.5 tau after the opening: inside the window
    with pytest.raises(RunInterrupted):
        run.run()
    inside = sorted((cut / "checkpoints").glob("*.h5"))
    again = HopperRun.resume(cut / "checkpoints", observers=obs())
    again.stop_at_step = start + 5200  # 2.6 tau: the window has ended
    with pytest.raises(RunInterrupted):
        again.run()
    assert (cut / "measure" / "forces.npz").exists() and not (cut / "measure" / "forces.partial.npz").exists()
    ended = sorted(set((cut / "checkpoints").glob("*.h5")) - set(inside))
    HopperRun.resume(cut / "checkpoints", observers=obs()).run()  # from 2.6 tau
    _same(whole, cut, names)
    # killed after the window's end, before a later checkpoint: from the one inside the window
    for ck in ended:
        ck.unlink()
    for ck in sorted((cut / "checkpoints").glob("*.h5")):
        if ck not in inside:
            ck.unlink()
    HopperRun.resume(cut / "checkpoints", observers=obs()).run()  # from 1.5 tau
    _same(whole, cut, names)


def test_window_and_region() -> None:
    r = ms.Region(0.0, 4.0, r_max=1.0)
    x = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 0.0, 21.0], [0.0, 0.0, 5.0]])
    assert list(r.contains(x, 20.0)) == [True, False, True, False]
    levels = ms.profile_levels(Scenario())
    assert levels[0] == pytest.approx(10.0) and levels[1] == pytest.approx(15.0)
    assert levels[-1] == pytest.approx(130.0, abs=1.0)
    e = ms.interval_edges(1e6, 10)
    assert e[0] == 1.0 and e[-1] == pytest.approx(1e6) and e.size == 61
