"""Checkpoints: round trip, checksum, atomic write, keep-K, corrupt-file fallback, and
bitwise continuation of a run resumed from one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py  # type: ignore[import-untyped]
import numpy as np
import pytest

import hopperflow
from hopperflow.checkpoint import CheckpointError, CheckpointSeries, load, load_any, save
from hopperflow.protocol import HopperRun
from hopperflow.scenario import Scenario


def tiny(**changes: Any) -> Scenario:
    """The tiny hopper of test_protocol (250 grains, softer law), flowing through r_f = 2 d."""
    base = {
        "geometry.radius": 3.0,
        "geometry.z_f": 4.0,
        "geometry.height": 20.0,
        "geometry.r_f": 2.0,
        "grains.n": 250,
        "law.k_n": 2e4,
        "numerics.dt": 5e-4,
        "numerics.threads": 2,
        "numerics.seed": 11,
        "protocol.pour_band": 8.0,
        "protocol.pour_interval": 1.0,
        "protocol.settle_ke": 1e-3,
        "protocol.settle_interval": 0.5,
        "protocol.flow_criterion": "cycled",
        "protocol.jam_window": 2.0,
        "protocol.sample_interval": 0.25,
        "protocol.steady_window": 1.0,
        "protocol.run_time": 2.0,
        "output.checkpoint_interval": 0.5,
        "output.checkpoint_keep": 3,
    }
    base.update(changes)
    return Scenario().updated(base)


def _snapshot(seed: int = 0, n: int = 5) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "version": 1,
        "step": 10 + seed,
        "time": 0.5,
        "needs_setup": False,
        "force_rebuild": True,
        "id": np.arange(1, n + 1, dtype=np.uint64),
        "x": rng.random((n, 3)),
        "image": rng.integers(-2, 2, (n, 3)).astype(np.int32),
        "pair_touching": np.array([True, False]),
        "pair_s": np.zeros((0, 3)),
    }


def test_round_trip(tmp_path: Path) -> None:
    snap = _snapshot()
    p = save(tmp_path / "a.h5", snap, "name = 'x'\n", {"phase": "flow", "count": 3}, {"u0": np.arange(4.0)})
    ck = load(p)
    assert ck.scenario_toml == "name = 'x'\n" and ck.protocol == {"phase": "flow", "count": 3}
    assert ck.version == hopperflow.__version__
    assert ck.snapshot["step"] == 10 and isinstance(ck.snapshot["needs_setup"], bool)
    for k, a in snap.items():
        b = ck.snapshot[k]
        if isinstance(a, np.ndarray):
            assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b), k
        else:
            assert b == a, k
    assert np.array_equal(ck.arrays["u0"], np.arange(4.0))
    assert [q.name for q in tmp_path.iterdir()] == ["a.h5"]  # no temporary left behind


def test_checksum_detects_a_changed_array(tmp_path: Path) -> None:
    p = save(tmp_path / "a.h5", _snapshot(), "", {}, {})
    with h5py.File(p, "r+") as f:
        f["snapshot/x"][0, 0] += 1e-12
    with pytest.raises(CheckpointError, match="checksum"):
        load(p)
    assert isinstance(CheckpointError("x"), hopperflow.HopperflowError)


def test_keeps_last_k_and_falls_back(tmp_path: Path) -> None:
    msgs: list[str] = []
    series = CheckpointSeries(tmp_path, keep=3, on_message=msgs.append)
    for seed in range(5):
        series.write(_snapshot(seed), f"# {seed}\n")
    files = series.files()
    assert [f.name for f in files] == [f"checkpoint-{10 + s:012d}.h5" for s in (2, 3, 4)]
    assert series.latest().scenario_toml == "# 4\n"
    # truncate the newest: fall back to the previous one, with a message
    data = files[-1].read_bytes()
    files[-1].write_bytes(data[: len(data) // 2])
    ck = series.latest()
    assert ck.scenario_toml == "# 3\n" and ck.path == files[-2]
    assert msgs and "truncated" in msgs[-1] and "falling back" in msgs[-1]
    # corrupt the next one in place (flip bytes of its x array): fall back again
    with h5py.File(files[-2], "r+") as f:
        f["snapshot/x"][...] = 0.0
    assert series.latest().scenario_toml == "# 2\n"
    assert "checksum" in msgs[-1]
    with pytest.warns(RuntimeWarning, match="falling back"):
        assert load_any(tmp_path).scenario_toml == "# 2\n"
    for f in files:
        f.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="no sound checkpoint"):
        series.latest()


def test_not_a_checkpoint(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "something else"
    with pytest.raises(CheckpointError, match="not a hopperflow checkpoint"):
        load(tmp_path / "other.h5")
    with pytest.raises(CheckpointError, match="does not exist"):
        load(tmp_path / "missing.h5")


def test_bitwise_continuation_after_resume(tmp_path: Path) -> None:
    """A run resumed from a mid-flow checkpoint ends bitwise where the uninterrupted run ends."""
    sc = tiny()
    run = HopperRun(sc, folder=tmp_path / "a")
    full = run.run()
    assert full.flow is not None and full.flow.n_through > 0
    series = CheckpointSeries(tmp_path / "a" / "checkpoints", keep=3)
    files = series.files()
    assert len(files) == 3  # checkpoints every 0.5 tau, last 3 kept
    # the oldest kept one is mid-flow
    ck = load(files[0])
    assert ck.protocol["state"]["phase"] == "flow"
    resumed = HopperRun.resume(files[0], folder=tmp_path / "b")
    assert resumed.state.phase == "flow" and resumed.sim.step == ck.snapshot["step"]
    again = resumed.run()
    assert again.flow is not None
    for name in ("x", "v", "omega", "force", "torque", "image"):
        a, b = np.asarray(run.sim.get(name)), np.asarray(resumed.sim.get(name))
        assert np.array_equal(a, b), name
    assert run.sim.step == resumed.sim.step
    assert again.flow.n_through == full.flow.n_through
    assert again.flow.stop_reason == full.flow.stop_reason


def test_resume_pour_midway(tmp_path: Path) -> None:
    """Checkpoints during the pour carry the random generator: the resumed pour inserts the
    same grains."""
    sc = tiny(**{"output.checkpoint_interval": 1.0, "output.checkpoint_keep": 50})
    run = HopperRun(sc, folder=tmp_path / "a")
    run.pour()
    ckpts = CheckpointSeries(tmp_path / "a" / "checkpoints").files()
    mid = next(p for p in ckpts if 0 < load(p).protocol["state"]["n_inserted"] < sc.grains.n)
    resumed = HopperRun.resume(mid, folder=tmp_path / "b")
    resumed.pour()
    assert resumed.sim.step == run.sim.step
    assert np.array_equal(np.asarray(run.sim.get("x")), np.asarray(resumed.sim.get("x")))


@pytest.mark.parametrize("top", ["reflect", "periodic"])
def test_resume_sets_the_top_of_checkpoints_without_it(tmp_path: Path, top: str) -> None:
    """The scenario's ``geometry.top`` reaches the engine, and a checkpoint written before
    snapshots held ``reflect_top`` resumes with the scenario's (one written after keeps its
    own)."""
    sc = tiny(**{"geometry.top": top, "protocol.run_time": 0.5})
    run = HopperRun(sc, folder=tmp_path / "a")
    run.run()
    assert run.sim.reflect_top is (top == "reflect")
    ck = load(CheckpointSeries(tmp_path / "a" / "checkpoints").files()[-1])
    assert ck.snapshot["reflect_top"] is (top == "reflect")
    old = {k: v for k, v in ck.snapshot.items() if k != "reflect_top"}
    p = save(tmp_path / "old.h5", old, ck.scenario_toml, ck.protocol, ck.arrays)
    assert HopperRun.resume(p, folder=tmp_path / "b").sim.reflect_top is (top == "reflect")
    flipped = {**ck.snapshot, "reflect_top": top != "reflect"}
    p = save(tmp_path / "new.h5", flipped, ck.scenario_toml, ck.protocol, ck.arrays)
    assert HopperRun.resume(p, folder=tmp_path / "c").sim.reflect_top is (top != "reflect")
