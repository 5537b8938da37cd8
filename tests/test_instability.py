"""A run that becomes unphysical stops with a diagnosis and keeps its last good checkpoint.

Three ways to go wrong, each through the Python API (``hopperflow.Simulation``) and through the
run path (``hopperflow run`` / ``HopperRun``):

- a timestep too large for the stiffness at the speeds that occur (grains poured at 80 sqrt(gd)
  into the micro hopper; a grain dropped at 10 sqrt(gd) with dt = 0.05): a grain sinks into a
  wall or another grain by more than ``max_overlap`` in a step;
- grains that overlap by more than the set fraction of d (``numerics.max_overlap``);
- a non-finite force (a law so stiff that a deep overlap overflows).

The message names the step, the grain id, what happened (the partner grain or wall and the
overlap, or the non-finite force), where the grain is and how fast it moves, and what to change
(dt, the initial state, max_overlap). Scenario validation already refuses a dt that resolves a
collision at the expected impact speed in fewer than 30 steps (tested here through the CLI).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hopperflow as hf
from hopperflow.checkpoint import CheckpointSeries, load, save
from hopperflow.protocol import HopperRun
from hopperflow.scenario import Scenario

MESSAGE = re.compile(
    r"^instability at step (\d+): grain id (\d+): (.+) \(at x = \[.+\], v = \[.+\]\)\. Reduce dt"
)


def pair(
    gap: float, v: float, *, dt: float = 1e-4, kn: float | None = None, max_overlap: float = 0.25
) -> hf.Simulation:
    """Grains 7 and 9 on the x axis, surfaces ``gap`` apart (negative: overlapping), closing at ``v``."""
    law: dict[str, Any] = dict(hf.PAPER_LAW)
    if kn is not None:
        law["kn"] = kn
    return hf.Simulation(
        ids=np.array([7, 9]),
        x=np.array([[0.0, 0.0, 5.0], [1.0 + gap, 0.0, 5.0]]),
        v=np.array([[v / 2, 0.0, 0.0], [-v / 2, 0.0, 0.0]]),
        omega=np.zeros((2, 3)),
        radius=np.full(2, 0.5),
        mass=np.ones(2),
        box_lo=[-5, -5, 0],
        box_hi=[5, 5, 10],
        periodic=[False, False, True],
        **law,
        dt=dt,
        gravity=[0.0, 0.0, 0.0],
        max_overlap=max_overlap,
        threads=1,
    )


def diagnosis(e: BaseException) -> tuple[int, int, str, str]:
    msg = str(e)
    assert (
        isinstance(e, hf.UnstableError) and isinstance(e, RuntimeError) and isinstance(e, hf.HopperflowError)
    )
    m = MESSAGE.match(msg)
    assert m, msg
    assert "max_overlap" in msg and "\n" not in msg
    return int(m.group(1)), int(m.group(2)), m.group(3), msg


# ---- the Python API ---------------------------------------------------------------------------


def test_api_timestep_too_large_for_the_stiffness() -> None:
    """A grain falling at 10 sqrt(gd) onto a plane with dt = 0.05 tau sinks 0.5 d in one step;
    a unit-speed collision lasts 1.8e-2 tau, i.e. less than one step."""
    sim = hf.Simulation(
        ids=np.array([3]),
        x=np.array([[0.0, 0.0, 0.6]]),
        v=np.array([[0.0, 0.0, -10.0]]),
        omega=np.zeros((1, 3)),
        radius=np.array([0.5]),
        mass=np.array([1.0]),
        box_lo=[-5, -5, 0],
        box_hi=[5, 5, 10],
        periodic=[False, False, False],
        **hf.PAPER_LAW,
        dt=0.05,
    )
    wall = sim.add_plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.5)
    with pytest.raises(hf.UnstableError) as info:
        sim.run(10)
    step, gid, what, msg = diagnosis(info.value)
    # The engine diagnoses the collision's contact time at its impact speed (fewer steps
    # than it needs) or, failing that, the overlap the too-long steps produce.
    assert (step, gid) == (0, 3)
    assert f"collision with wall {wall} at" in what or f"overlaps wall {wall} by" in what
    assert "Reduce dt (now 0.05;" in msg and "i.e. 0 steps" in msg


def test_api_overlap_beyond_the_set_fraction() -> None:
    with pytest.raises(hf.UnstableError) as info:
        pair(-0.3, 0.0).run(5)
    step, gid, what, msg = diagnosis(info.value)
    assert (step, gid) == (0, 7) and what == "overlaps grain id 9 by 0.300 of the smaller diameter"
    assert "check the initial state for overlapping grains" in msg and "max_overlap (now 0.25)" in msg
    # the same grains are allowed with a larger max_overlap: they push apart
    sim = pair(-0.3, 0.0, max_overlap=0.5)
    sim.run(200)
    assert np.diff(sim.get("x")[:, 0])[0] > 1.0
    # a collision that overshoots during the run: caught at the step it happens
    with pytest.raises(hf.UnstableError) as info:
        pair(0.01, 40.0, max_overlap=0.05).run(1000)
    step, gid, what, _ = diagnosis(info.value)
    assert 0 < step < 1000 and gid == 7 and what.startswith("overlaps grain id 9 by 0.05")


def test_api_non_finite_force() -> None:
    with pytest.raises(hf.UnstableError) as info:
        pair(-0.9, 0.0, kn=1e308, max_overlap=1.0).run(1)
    step, gid, what, _ = diagnosis(info.value)
    assert (step, gid) == (0, 7) and what == "its force or torque is not finite"
    # non-finite input never gets in
    sim = pair(0.5, 0.0)
    with pytest.raises(hf.ConfigError, match="non-finite entry in row 0"):
        sim.set_state(v=np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    snap = sim.snapshot()
    snap["x"] = np.array(snap["x"], copy=True)
    snap["x"][1, 2] = np.inf
    with pytest.raises(hf.SnapshotError, match="non-finite"):
        sim.restore(snap)


def test_api_grain_beyond_a_wall() -> None:
    sim = pair(0.5, 0.0)
    wall = sim.add_plane([0.0, 0.0, 5.2], [0.0, 0.0, 1.0], 0.5)
    with pytest.raises(hf.UnstableError) as info:
        sim.run(1)
    _, gid, what, _ = diagnosis(info.value)
    assert gid in (7, 9) and what == f"its centre is beyond wall {wall} (facet 0)"


def test_api_state_after_the_error_is_the_last_good_step() -> None:
    sim = pair(0.02, 30.0, max_overlap=0.05)
    sim.run(1)
    before = sim.snapshot()
    with pytest.raises(hf.UnstableError):
        for _ in range(1000):
            before = sim.snapshot()
            sim.run(1)
    after = sim.snapshot()
    assert after["step"] == before["step"]
    assert np.array_equal(after["x"], before["x"]) and np.array_equal(after["v"], before["v"])


# ---- the run path -----------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parent


def micro(**changes: Any) -> Scenario:
    """The micro hopper of test_faults (100 grains, a checkpoint every tau)."""
    sys.path.insert(0, str(ROOT))
    try:
        from test_faults import MICRO
    finally:
        sys.path.remove(str(ROOT))
    return Scenario.loads(MICRO).updated(changes)


def cli(scenario: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hopperflow", "run", str(scenario), "--out", str(out), "--no-bar", *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )


def error_line(r: subprocess.CompletedProcess[str]) -> str:
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, r.stderr
    return lines[0].split("error: ", 1)[1]


def kept_checkpoints(out: Path, failed_at: int) -> list[Path]:
    """Every checkpoint left is sound and from before the failure; none was written after."""
    files = CheckpointSeries(out / "checkpoints").files()
    steps = [int(load(p).snapshot["step"]) for p in files]
    assert all(s < failed_at for s in steps), (steps, failed_at)
    if (out / "checkpoints").is_dir():
        assert not [q for q in (out / "checkpoints").iterdir() if ".tmp-" in q.name]
    return files


@pytest.mark.parametrize(
    ("changes", "what", "advice"),
    [
        ({"numerics.max_overlap": 0.05}, "overlaps grain id", "raise max_overlap (now 0.05)"),
        ({"protocol.pour_speed": 80.0}, "overlaps wall 0 by", "Reduce dt (now 0.001;"),
    ],
    ids=["overlap-limit", "dt-too-large-for-the-speed"],
)
def test_run_path_stops_with_a_diagnosis(
    tmp_path: Path, changes: dict[str, Any], what: str, advice: str
) -> None:
    sc = micro(**changes)
    # the Python API of the protocol
    run = HopperRun(sc, folder=tmp_path / "api")
    with pytest.raises(hf.UnstableError) as info:
        run.run()
    step, _, text, msg = diagnosis(info.value)
    assert what in text and advice in msg
    api_ckpts = kept_checkpoints(tmp_path / "api", step)
    # the command line: one line, status 2, the same failure
    path = tmp_path / "s.toml"
    sc.write_toml(path)
    line = error_line(cli(path, tmp_path / "cli"))
    step2, _, text2, _ = diagnosis(hf.UnstableError(line))
    assert (step2, text2) == (step, text)
    assert [p.name for p in kept_checkpoints(tmp_path / "cli", step2)] == [p.name for p in api_ckpts]


def test_run_path_timestep_refused_before_the_run(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    micro().write_toml(path)
    line = error_line(cli(path, tmp_path / "out", "--set", "numerics.dt=0.01"))
    assert line.startswith("numerics.dt = 0.01 is invalid: must be in (0, ") and "steps; at least 30" in line
    assert not (tmp_path / "out" / "checkpoints").exists()


def test_run_path_non_finite_force_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    """A checkpoint (sound, checksummed) whose state overflows the force: the resumed run stops
    at once with the diagnosis, and the checkpoints before it stay as they were."""
    sc = micro()
    path = tmp_path / "s.toml"
    sc.write_toml(path)
    out = tmp_path / "out"
    r = cli(path, out, "--stop-at", "3.0")
    assert r.returncode == 130, r.stderr
    files = CheckpointSeries(out / "checkpoints").files()
    good = load(files[-1])
    snap = dict(good.snapshot)
    x, xr = np.array(snap["x"]), np.array(snap["x_ref"])
    x[1] = x[0] + [0.1, 0.0, 0.0]  # two grains 0.1 d apart: 0.9 d of overlap
    xr[1] = x[1]
    snap.update(
        x=x, x_ref=xr, law_kn=1e308, max_overlap=1.0, force_rebuild=True, step=good.snapshot["step"] + 1
    )
    bad = save(
        out / "checkpoints" / f"checkpoint-{snap['step']:012d}.h5",
        snap,
        good.scenario_toml,
        good.protocol,
        good.arrays,
    )
    before = {p.name: p.read_bytes() for p in CheckpointSeries(out / "checkpoints").files()}
    shutil.copy(bad, tmp_path / "bad.h5")
    line = error_line(cli(path, out, "--resume"))
    step, gid, text, _ = diagnosis(hf.UnstableError(line))
    assert text == "its force or torque is not finite" and step == snap["step"]
    assert gid in (int(snap["id"][0]), int(snap["id"][1]))
    after = {p.name: p.read_bytes() for p in CheckpointSeries(out / "checkpoints").files()}
    assert after == before  # nothing written, nothing removed
