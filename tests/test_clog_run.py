"""Clogs, arches and restarts on the engine: a hopper of 200 grains that clogs at r_f = d."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import hopperflow as hf
from hopperflow.cli import main as cli_main
from hopperflow.clog import config
from hopperflow.clog import restart as rs
from hopperflow.clog.arch import arch_from_sim, rest_from_sim
from hopperflow.clog.member import MemberSpec, pour_packing, run_member

TINY = """
name = "clog_tiny"
[geometry]
radius = 3.0
z_f = 2.0
r_f = 1.0
r_f_pour = 0.5
height = 12.0
[grains]
n = 200
polydispersity = 0.1
[law]
k_n = 2.0e3
[numerics]
dt = 2.0e-3
threads = 1
seed = 3
[protocol]
pour_rate = 200.0
pour_interval = 1.0
pour_band = 8.0
settle_max_time = 20.0
[clog]
apertures = [1.0, 1.1]
clogs = 2
packings = 1
window = 2.0
snapshots = 1
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[config.ClogScenario, Path]:
    cs = config.loads(TINY)
    path = tmp_path_factory.mktemp("clog") / "packing-000.h5"
    pour_packing(cs, 0, path)
    return cs, path


def test_member_clogs_finds_arches_and_conserves_grains(
    tiny: tuple[config.ClogScenario, Path], tmp_path: Path
) -> None:
    cs, packing = tiny
    rec = run_member(cs, MemberSpec(1.0, 0, 3), packing, snapshot_dir=tmp_path)
    assert rec["clogs"] == 3 and not rec["stuck"]
    assert rec["n_grains"] == cs.scenario.grains.n
    av = rec["avalanches"]
    assert av[0]["first"] and all(not a["first"] for a in av[1:])
    clogged = [a for a in av if a["clogged"]]
    assert clogged and all(a["flow_time"] <= a["t_detect"] - a["t_start"] for a in clogged)
    assert all(a["t_detect"] - a["t_last"] >= cs.clog.window - 1e-6 for a in clogged)
    assert all(a["vmax"] < cs.clog.rest_speed for a in clogged)
    assert all(a["t_start"] < a["t_first"] <= a["t_last"] for a in av if a["s"] > 0)
    found = [a for a in clogged if a["arch_found"]]
    assert len(found) >= len(clogged) - 1  # at r_f = d nearly every clog has an arch we identify
    for a in found:
        assert a["arch_n"] >= 2 and a["arch_n_wall"] >= 2 and a["arch_below_empty"]
        assert 0 < a["arch_span"] < 2 * 1.0 + 2.0
        assert a["restart_grains"] == a["arch_n"]  # reinsert moves exactly the arch
    snaps = sorted(tmp_path.glob("*.npz"))
    assert snaps
    z = np.load(snaps[0])
    assert z["arch"].dtype == np.int8 and z["arch"].shape == z["id"].shape
    which = av[int(snaps[0].stem.rsplit("-", 1)[1])]
    assert int(z["arch"].sum()) == which["arch_n"] and int(z["s"]) == which["s"]
    tagged = z["x"][z["arch"] == 1]
    rho = np.hypot(tagged[:, 0], tagged[:, 1])
    assert np.all(rho < 1.0 + 0.6) and np.all(np.mod(tagged[:, 2] + 6.0, 12.0) - 6.0 < cs.clog.arch_height)


def test_member_is_deterministic(tiny: tuple[config.ClogScenario, Path]) -> None:
    cs, packing = tiny
    a = run_member(cs, MemberSpec(1.0, 0, 1), packing)
    b = run_member(cs, MemberSpec(1.0, 0, 1), packing)
    assert [x["s"] for x in a["avalanches"]] == [x["s"] for x in b["avalanches"]]
    assert [x["t_detect"] for x in a["avalanches"]] == [x["t_detect"] for x in b["avalanches"]]


def _clogged(tiny: tuple[config.ClogScenario, Path]) -> tuple[object, object]:
    from hopperflow.clog.member import packing_scenario
    from hopperflow.protocol import HopperRun

    cs, packing = tiny
    sc = packing_scenario(cs, 0).updated({"geometry.r_f": 1.0})
    run = HopperRun.from_packing(sc, packing, write=False, outputs=False, threads=1)
    run.open(1.0)
    for _ in range(200):
        run.sim.run(250)
        ok, _, _ = rest_from_sim(run.sim, 12.0, r_f=1.0, rest_radius=2.0, rest_speed=0.02)
        if ok and run.sim.time > 5:
            break
    return run, sc


@pytest.mark.parametrize("name", ["reinsert", "kick", "air"])
def test_restarts_conserve_grains_and_do_what_they_say(
    tiny: tuple[config.ClogScenario, Path], name: str
) -> None:
    cs, _ = tiny
    run, sc = _clogged(tiny)
    sim = run.sim
    arch = arch_from_sim(sim, 12.0, run.state.hopper_id, r_f=1.0, arch_height=cs.clog.arch_height)
    ids0 = np.asarray(sim.get("id"), dtype=np.uint64)
    v0 = np.asarray(sim.get("v"))
    rng = np.random.default_rng(0)
    rec = rs.make(name).apply(rs.RestartContext(sim, sc, cs.clog, 1.0, rng, arch))
    rs.check_conserved(sim, ids0, name)
    assert rec.grains > 0
    if name == "reinsert":
        assert arch is not None and rec.grains == arch.n
        x = np.asarray(sim.get("x"))
        moved = np.isin(ids0, arch.ids)
        assert np.all(x[moved, 2] > 12.0 - sc.protocol.pour_band - 1e-9)
        c = sim.contacts()
        assert not np.any(np.isin(c["id_i"], arch.ids) | np.isin(c["id_j"], arch.ids))
        sim.run(500)  # no overlap, no instability
    elif name == "kick":
        dv = np.asarray(sim.get("v")) - v0
        kicked = dv[:, 2] > 0.5
        assert kicked.sum() == rec.grains
        assert np.allclose(dv[kicked, 2], cs.clog.kick_speed) and np.allclose(dv[~kicked], 0.0)
    rs.check_conserved(sim, ids0, name)
    with pytest.raises(RuntimeError, match="changed the grains"):
        rs.check_conserved(sim, ids0[:-1], name)


def test_air_pulse_is_exact_for_a_free_grain() -> None:
    """A free grain in the region: velocity and height after the pulse are those of the
    continuous force (a - g) to round-off (Strang splitting); a one-sided kick would be off by
    a k dt T / 2 = 5e-3 d."""
    cs = config.loads(TINY).updated({"clog.air_force": 2.0, "clog.air_time": 0.5, "clog.air_steps": 5})
    sc = cs.scenario
    sim = hf.Simulation(
        ids=np.array([1]),
        x=np.array([[0.0, 0.0, 1.0]]),
        v=np.zeros((1, 3)),
        omega=np.zeros((1, 3)),
        radius=np.full(1, 0.5),
        mass=np.ones(1),
        box_lo=[-5, -5, -6],
        box_hi=[5, 5, 6],
        periodic=[False, False, False],
        **hf.PAPER_LAW,
        dt=2e-3,
        gravity=[0, 0, -1],
    )
    rec = rs.AirPulse().apply(rs.RestartContext(sim, sc, cs.clog, 1.0, np.random.default_rng(0), None))
    assert rec.steps == 250 and rec.grains == 1
    assert float(sim.get("v")[0, 2]) == pytest.approx((2.0 - 1.0) * 0.5, abs=1e-12)
    assert float(sim.get("x")[0, 2]) == pytest.approx(1.0 + 0.5 * (2.0 - 1.0) * 0.5**2, abs=1e-10)
    dv, dz = rs.air_error_bound(cs.clog, 2e-3)
    assert dv == pytest.approx(1e-2) and dz == pytest.approx(2.5e-5)


def test_move_grains_drops_their_contacts(tiny: tuple[config.ClogScenario, Path]) -> None:
    run, _ = _clogged(tiny)
    sim = run.sim
    c = sim.contacts()
    g = np.uint64(c["id_i"][0])
    rs.move_grains(sim, np.array([g], dtype=np.uint64), np.array([[0.0, 0.0, 11.0]]), np.zeros((1, 3)))
    x = sim.get("x")[np.searchsorted(sim.get("id"), g)]
    assert x.tolist() == [0.0, 0.0, 11.0]
    c2 = sim.contacts()
    assert not np.any((c2["id_i"] == g) | (c2["id_j"] == g))
    assert sim.n == 200


def test_cli_clog_runs_resumes_and_refuses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scen = tmp_path / "tiny.toml"
    scen.write_text(TINY)
    out = tmp_path / "ens"
    assert cli_main(["clog", str(scen), "--out", str(out), "--jobs", "2", "--clogs", "1", "-q"]) == 0
    members = sorted(out.glob("members/*/*.json"))
    assert len(members) == 2
    rec = json.loads(members[0].read_text())
    assert rec["clogs"] == 1
    for name in ("avalanches.csv", "members.csv", "report.md", "data/apertures.csv", "figures/mean_size.png"):
        assert (out / name).exists(), name
    report = (out / "report.md").read_text()
    assert "J(D)" in report and "not fitted" in report and "vibration" in report
    stamp = members[0].stat().st_mtime_ns
    assert cli_main(["clog", str(scen), "--out", str(out), "--clogs", "1"]) == 2  # needs --resume
    assert "--resume" in capsys.readouterr().err
    assert cli_main(["clog", str(scen), "--out", str(out), "--clogs", "1", "--resume", "-q"]) == 0
    assert members[0].stat().st_mtime_ns == stamp  # skipped, not rerun
    assert cli_main(["clog", str(scen), "--out", str(out), "--clogs", "3", "-q"]) == 2  # another scenario
    assert math.isfinite(float((out / "data" / "apertures.csv").read_text().splitlines()[1].split(",")[3]))
    # The vibration case extends the started ensemble: only the vibrated members run.
    vib = ["--set", "clog.vibrated_apertures=[1.0]", "--set", "clog.vibrated_clogs=1"]
    assert cli_main(["clog", str(scen), "--out", str(out), "--clogs", "1", *vib, "-q"]) == 2  # needs --resume
    assert cli_main(["clog", str(scen), "--out", str(out), "--clogs", "1", "--resume", *vib, "-q"]) == 0
    assert members[0].stat().st_mtime_ns == stamp
    vrec = json.loads((out / "members" / "vibrate" / "r_f-1" / "packing-000.json").read_text())
    assert vrec["restart"] == "vibrate" and vrec["vibrated"] and vrec["n_grains"] == 200
    assert sorted(out.glob("members/*/*.json")) == members  # the main ensemble's records only
    report = (out / "report.md").read_text()
    assert "## The vibration case" in report and "Γ = 1.97" in report, report
    assert "the vibrated members" in next(line for line in report.splitlines() if line.startswith("| vibration"))
    rows = (out / "data" / "vibrated.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("2.0,1.0,1,")
    with (out / "avalanches.csv").open() as f:
        restarts = {row["restart"] for row in csv.DictReader(f)}
    assert restarts == {"reinsert", "vibrate"}


def test_vibrated_clogs_break_conserve_grains_and_record_durations(
    tiny: tuple[config.ClogScenario, Path],
) -> None:
    cs, packing = tiny
    vib = cs.updated(
        {"clog.restart": "vibrate", "clog.vibrate_gamma": 3.0, "clog.vibrate_frequency": 1.0, "clog.vibrate_max_time": 40.0}
    )
    rec = run_member(vib, MemberSpec(1.0, 0, 2), packing)
    assert rec["n_grains"] == cs.scenario.grains.n and rec["restart"] == "vibrate"
    clogged = [a for a in rec["avalanches"] if a["clogged"]]
    assert clogged
    for a in clogged:
        assert 0 < a["clog_duration"] <= vib.clog.vibrate_max_time + vib.clog.check_interval + 1e-9
        assert "Gamma = 3" in a["restart_note"]
    broken = [a for a in clogged if not a["clog_censored"]]
    assert broken, "a vibrated clog must break (Gamma = 3)"
    # After a broken clog the hopper flows: the next avalanche has grains through.
    idx = [a["index"] for a in broken]
    assert all(rec["avalanches"][k + 1]["s"] > 0 for k in idx if k + 1 < len(rec["avalanches"]))
    print("\nvibrated clogs: " + ", ".join(f"{a['clog_duration']:.2f} tau" + (" (censored)" if a["clog_censored"] else "") for a in clogged)
          + f"; member wall time {rec['wall_s']:.1f} s, {sum(a['restart_wall_s'] for a in clogged):.1f} s vibrating")


def test_a_censored_vibrated_clog_is_timed_once_then_broken(
    tiny: tuple[config.ClogScenario, Path],
) -> None:
    """Vibration too weak to break a clog (Gamma = 0.3) for at most 1 tau: every clog is
    recorded censored once and broken by reinserting its arch, so the next avalanche flows
    (it is not the same clog vibrated again and counted as another)."""
    cs, packing = tiny
    vib = cs.updated(
        {"clog.restart": "vibrate", "clog.vibrate_gamma": 0.3, "clog.vibrate_max_time": 1.0, "clog.max_restarts": 3}
    )
    rec = run_member(vib, MemberSpec(1.0, 0, 3), packing)
    assert rec["n_grains"] == cs.scenario.grains.n and not rec["stuck"]
    clogged = [a for a in rec["avalanches"] if a["clogged"]]
    assert len(clogged) >= 3
    for a in clogged:
        assert a["clog_censored"], a
        assert 1.0 - 1e-9 <= a["clog_duration"] <= 1.0 + vib.clog.check_interval + 1e-9
        assert "then broken by reinserting its" in a["restart_note"] and a["restart_grains"] > 0
    # After each censored clog the reinsert broke it: the avalanches after restarts flow.
    assert all(a["s"] > 0 for a in rec["avalanches"][1:])
