"""``hopperflow run`` on a tiny hopper: the output folder, its formats, resume, Ctrl-C, bad input."""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from hopperflow import cli
from hopperflow.checkpoint import load_any
from hopperflow.output import COLUMNS, read_timeseries
from hopperflow.protocol import PHASES, Progress, tracer_band
from hopperflow.run_cmd import ProgressDisplay, parse_sets
from hopperflow.scenario import Scenario
from snapshot_readers import read_dump, read_extxyz, read_pvd, read_vtu

TINY = {
    "name": "tiny-cli",
    "geometry.radius": 3.0,
    "geometry.z_f": 4.0,
    "geometry.height": 20.0,
    "geometry.r_f": 2.0,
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
    "protocol.run_time": 3.0,
    "output.checkpoint_interval": 2.0,
    "output.snapshot_interval": 1.0,
    "output.formats": ["lammps-dump", "xyz", "vtk", "npz"],
}


def write_tiny(folder: Path, **changes: Any) -> Path:
    sc = Scenario().updated({**TINY, **changes})
    return sc.write_toml(folder / "tiny.toml")


def run_parser() -> argparse.ArgumentParser:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser: argparse.ArgumentParser = sub.choices["run"]
    return parser


def hf_run(*args: str | Path) -> int:
    return cli.main(["run", *map(str, args)])


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny scenario run uninterrupted."""
    d = tmp_path_factory.mktemp("cli")
    toml = write_tiny(d)
    assert hf_run(toml, "--out", d / "out", "-q") == 0
    return d


def test_output_folder(whole: Path) -> None:
    out = whole / "out"
    names = {p.name for p in out.iterdir()}
    assert names == {"scenario.toml", "result.json", "flow.csv", "timeseries.h5", "checkpoints", "frames"}
    text = (out / "scenario.toml").read_text()
    assert "hopperflow_version = " in text
    assert Scenario.from_toml(out / "scenario.toml") == Scenario.from_toml(whole / "tiny.toml")
    result = json.loads((out / "result.json").read_text())
    assert result["phase"] == "done" and result["flow"]["stop_reason"] == "run_time"
    ck = sorted((out / "checkpoints").iterdir())
    assert ck and all(p.suffix == ".h5" for p in ck)
    assert load_any(out / "checkpoints").protocol["state"]["phase"] == "done"


def test_timeseries_is_monotone_and_matches_the_result(whole: Path) -> None:
    ts = read_timeseries(whole / "out" / "timeseries.h5")
    assert set(ts) == {c[0] for c in COLUMNS}
    n = ts["time"].size
    assert n > 20 and all(a.size == n for a in ts.values())
    assert np.all(np.diff(ts["time"]) > 0) and np.all(np.diff(ts["step"]) > 0)
    assert np.all(np.diff(ts["phase"]) >= 0)
    phases = {PHASES[k] for k in ts["phase"]}
    assert phases == {"pour", "settle", "flow"}
    flow = ts["phase"] == PHASES.index("flow")
    assert np.all(ts["n_through"][~flow] == 0) and np.all(np.isnan(ts["time_since_open"][~flow]))
    assert np.all(np.diff(ts["n_through"]) >= 0)
    result = json.loads((whole / "out" / "result.json").read_text())
    assert ts["n_through"][-1] == result["flow"]["n_through"]
    assert ts["time_since_open"][flow][0] == 0.0  # a row at the opening
    assert ts["n_grains"][-1] == 250 and np.all(ts["contacts"][flow] > 0)
    assert np.all(np.isfinite(ts["mean_normal_force"][flow])) and np.all(ts["kinetic_energy"] > 0)
    with h5py.File(whole / "out" / "timeseries.h5") as f:
        assert all(f[name].maxshape == (None,) for name, *_ in COLUMNS)


def test_snapshots_parse_back(whole: Path) -> None:
    frames = whole / "out" / "frames"
    sc = Scenario.from_toml(whole / "tiny.toml")
    steps = sorted({int(p.stem.split("-")[1]) for p in frames.glob("frame-*.dump")})
    assert len(steps) == 4 and np.all(np.diff(steps) == 2000)  # every 1 tau of flow, from the opening
    for ext in ("xyz", "vtu", "npz"):
        assert sorted(int(p.stem.split("-")[1]) for p in frames.glob(f"frame-*.{ext}")) == steps
    lo, hi = tracer_band(sc)
    for s in steps:
        z = np.load(frames / f"frame-{s:012d}.npz")
        d = read_dump(frames / f"frame-{s:012d}.dump")
        x = read_extxyz(frames / f"frame-{s:012d}.xyz")
        v = read_vtu(frames / f"frame-{s:012d}.vtu")
        assert d["step"] == s == int(x["info"]["Step"]) == int(z["step"]) == v["arrays"]["STEP"][0]
        pos = np.column_stack([d["cols"]["x"], d["cols"]["y"], d["cols"]["z"]])
        assert np.array_equal(pos, z["x"]) and np.array_equal(x["cols"]["pos"].astype(float), z["x"])
        assert np.array_equal(v["arrays"]["points"], z["x"])
        assert np.all((pos[:, 2] >= 0) & (pos[:, 2] < sc.geometry.height))
        assert np.array_equal(d["cols"]["id"], np.arange(1, 251))
        for tr in (d["cols"]["tracer"], x["cols"]["tracer"], v["arrays"]["tracer"]):
            assert np.array_equal(tr, z["tracer"])
    first = np.load(frames / f"frame-{steps[0]:012d}.npz")  # at the opening: the tagging
    in_band = (first["x"][:, 2] >= lo) & (first["x"][:, 2] < hi)
    assert first["tracer"].sum() > 0 and np.array_equal(first["tracer"].astype(bool), in_band)
    pvd = read_pvd(frames / "frames.pvd")
    assert [f for _, f in pvd] == [f"frame-{s:012d}.vtu" for s in steps]
    assert np.all(np.diff([t for t, _ in pvd]) > 0)


def _same_folder(a: Path, b: Path) -> None:
    ca, cb = load_any(a / "checkpoints"), load_any(b / "checkpoints")
    assert ca.snapshot["step"] == cb.snapshot["step"]
    for k in ca.snapshot:
        x, y = np.asarray(ca.snapshot[k]), np.asarray(cb.snapshot[k])
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), k
    for k in ca.arrays:
        assert np.array_equal(ca.arrays[k], cb.arrays[k]), k
    ta, tb = read_timeseries(a / "timeseries.h5"), read_timeseries(b / "timeseries.h5")
    for k in ta:
        assert np.array_equal(ta[k], tb[k], equal_nan=ta[k].dtype.kind == "f"), k
    assert (a / "flow.csv").read_text() == (b / "flow.csv").read_text()
    fa = sorted(p.name for p in (a / "frames").iterdir())
    assert fa == sorted(p.name for p in (b / "frames").iterdir())
    for name in fa:
        assert (a / "frames" / name).read_bytes() == (b / "frames" / name).read_bytes(), name
    ra, rb = json.loads((a / "result.json").read_text()), json.loads((b / "result.json").read_text())
    for r in (ra, rb):
        for ph in ("pour", "settle", "flow"):
            r[ph].pop("wall_s")
        r["flow"].pop("cpu_s")
        r["flow"].pop("thread_s")
    assert ra == rb


def test_resume_after_stops_is_bitwise(whole: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml, out = whole / "tiny.toml", whole / "cut"
    # stop in the pour and in the flow, both inside a chunk (pour chunks 2000 steps, samples 500)
    assert hf_run(toml, "--out", out, "-q", "--stop-at", "3.3") == 130
    err = capsys.readouterr().err
    assert "checkpoint" in err and f"resume with: hopperflow run {toml} --out {out} --resume" in err
    assert load_any(out / "checkpoints").snapshot["step"] == 6600
    assert hf_run(toml, "--out", out, "-q", "--resume", "--stop-at", "15.77") == 130
    assert load_any(out / "checkpoints").protocol["state"]["pending_end"] is not None
    # a crash after the checkpoint leaves rows and frames beyond it: --resume drops them
    step = int(load_any(out / "checkpoints").snapshot["step"])
    with h5py.File(out / "timeseries.h5", "a") as f:
        for name, *_ in COLUMNS:
            f[name].resize((f[name].shape[0] + 1,))
        f["step"][-1] = step + 1
    (out / "frames" / f"frame-{step + 1:012d}.dump").write_text("torn")
    assert hf_run(toml, "--out", out, "-q", "--resume") == 0
    _same_folder(whole / "out", out)
    assert hf_run(toml, "--out", out, "-q") == 2  # a run is there: --resume or --overwrite
    assert "--overwrite" in capsys.readouterr().err


def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = write_tiny(tmp_path)
    cases = {
        ("--set", "geometry.r_f=12"): "geometry.r_f = 12 is invalid: must be in (0, geometry.radius = 3] d",
        ("--set", "geometry.rf=2"): 'did you mean "r_f"',
        ("--set", "grains.n=many"): 'grains.n = "many" is invalid: wrong type str: must be an integer',
        ("--set", "numerics.dt=0.01"): "numerics.dt = 0.01 is invalid: must be in (0,",
        ("--set", "output.formats=['pdb']"): 'output.formats = "pdb" is invalid: must be one of',
        ("--set", "r_f"): '--set = "r_f" is invalid: must be KEY=VALUE',
        ("--threads", "-2"): "--threads = -2 is invalid: must be in [0, inf)",
        ("--stop-at", "0"): "--stop-at = 0 is invalid",
        ("--resume",): "no checkpoint in",
    }
    for args, fragment in cases.items():
        assert hf_run(toml, "--out", tmp_path / "never", *args) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith("hopperflow run: error: ") and fragment in err, (args, err)
    assert hf_run(tmp_path / "missing.toml") == 2
    assert "missing.toml" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text("[geometry]\nr_f = \n")
    assert hf_run(tmp_path / "bad.toml") == 2
    assert "is not valid TOML" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_help_explains_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    top = capsys.readouterr().out
    assert "run " in top and "demo" in top
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = capsys.readouterr().out
    for action in run_parser()._actions:
        for opt in action.option_strings:
            assert opt in text
        assert action.help, action
    for word in ("--resume", "Ctrl-C", "timeseries.h5", "frames.pvd", "Exit status"):
        assert word in text


def test_parse_sets() -> None:
    assert parse_sets(["a.b=2", "a.c=2.5", "a.d=true", 'a.e=["x", "y"]', "a.f=runs/x", "a.g= word "]) == {
        "a.b": 2,
        "a.c": 2.5,
        "a.d": True,
        "a.e": ["x", "y"],
        "a.f": "runs/x",
        "a.g": "word",
    }


def _report(**kw: Any) -> Progress:
    base: dict[str, Any] = {
        "phase": "flow",
        "time": 12.5,
        "phase_time": 2.0,
        "step": 1000,
        "steps_per_s": 4321.0,
        "grain_steps_per_s": 1e6,
        "n_grains": 250,
        "n_target": 250,
        "n_through": 17,
        "flow_rate": 8.5,
        "eta_s": 30.0,
    }
    base.update(kw)
    return Progress(**base)


def test_progress_display() -> None:
    s = io.StringIO()
    bar = ProgressDisplay(stream=s, bar=True)
    bar(_report())
    bar(_report(time=13.0, eta_s=None, tick=True))
    bar.close()
    text = s.getvalue()
    assert "flow" in text and "t = 13.00 tau" in text and "4321 steps/s" in text
    assert "through 17" in text and "ETA 30 s" in text and "|" in text
    s = io.StringIO()  # not a terminal: lines, no bar
    lines = ProgressDisplay(stream=s)
    lines(_report())
    lines(_report(phase="flow", message="flow criterion met", steps_per_s=0.0))
    assert "|" not in s.getvalue() and "[flow] flow criterion met" in s.getvalue()
    s = io.StringIO()
    quiet = ProgressDisplay(stream=s, quiet=True)
    quiet(_report())
    quiet.message("x")
    assert s.getvalue() == ""


def test_ctrl_c_writes_a_checkpoint_and_says_how_to_resume(tmp_path: Path) -> None:
    # A long measurement window after the flow criterion, so that the run is still flowing
    # when the signal comes, however fast the machine.
    toml = write_tiny(
        tmp_path,
        **{"protocol.run_time": 200.0, "protocol.jam_window": 50.0, "protocol.measure_time": 150.0},
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "hopperflow", "run", str(toml), "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert p.stderr is not None
    t0 = time.monotonic()
    for line in p.stderr:  # wait for the flow
        if "[flow] phase began" in line:
            break
        assert time.monotonic() - t0 < 60
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    err = p.stderr.read()
    assert p.wait(timeout=30) == 130, err
    assert "Traceback" not in err
    assert "stopped (Ctrl-C)" in err and f"--out {tmp_path / 'out'} --resume" in err
    ck = load_any(tmp_path / "out" / "checkpoints")
    assert ck.protocol["state"]["phase"] == "flow"
