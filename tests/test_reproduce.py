"""hopperflow reproduce on a tiny plan: every run, figure, CSV and the report; skipping finished
runs; resuming an interrupted one; the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hopperflow import reproduce as rp
from hopperflow.protocol import RunInterrupted, packing_key
from hopperflow.report import FIGURE_DATA


def tiny_plan() -> rp.Plan:
    """A hopper of R = 3 d with 250 grains and a 10x softer law (dt 5e-4 tau): the whole study
    in seconds."""
    base: dict[str, Any] = {
        "name": "reproduce-tiny",
        "geometry.radius": 3.0,
        "geometry.z_f": 4.0,
        "geometry.height": 20.0,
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
        "protocol.flow_criterion": "steady",
        "protocol.steady_window": 1.0,
        "protocol.steady_windows": 2,
        "protocol.steady_tolerance": 1.0,
        "protocol.jam_window": 2.0,
        "protocol.sample_interval": 0.25,
        "protocol.measure_time": 1.5,
        "output.checkpoint_interval": 0.5,
        "output.timeseries_interval": 0.0,
    }
    return rp.Plan(
        scale="tiny",
        base=base,
        soft={"law.k_n": 2e3, "numerics.dt": 5e-4 * rp.SOFT_DT_FACTOR ** 0.5},
        sweep=[1.5, 2.0, 2.5],
        soft_sweep=[2.0, 2.5],
        jam=[1.1],
        poured=1.0,
        measure_time=1.5,
        transient_max=2.0,
        jam_run_time=8.0,
        poured_run_time=1.0,
        tracer_r_f=2.0,
        tracer_times=[0.0, 1.0, 2.0, 4.0],
        tracer_run_time=4.1,
        force_interval=0.25,
        notes=["a tiny test plan"],
        check_r_f=[2.5],
        check_run_time=40.0,
        packings={"pour-8": {"numerics.seed": 8}},
    )


class Lines:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, p: Any) -> None:
        pass

    def say(self, text: str) -> None:
        self.lines.append(text)


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Lines]:
    out = tmp_path_factory.mktemp("study")
    pr = Lines()
    rp.reproduce(out=out, plan=tiny_plan(), timing=False, printer=pr)  # type: ignore[arg-type]
    return out, pr


def test_the_study_writes_figures_data_and_report(study: tuple[Path, Lines]) -> None:
    out, _ = study
    for spec in tiny_plan().runs():
        assert (out / spec.key / "done.json").exists(), spec.key
    figs = {p.stem for p in (out / "figures").glob("*.png")}
    assert {"flow_rate", "flow_curves", "pf", "pi", "pf_time", "pf_springs", "velocity_profiles", "tracers"} <= figs
    report = (out / "report.md").read_text()
    for f in figs:  # each figure links its data
        for name in FIGURE_DATA.get(f, (f,)):
            assert (out / "data" / f"{name}.csv").exists(), f
            assert f"(data/{name}.csv)" in next(ln for ln in report.splitlines() if ln.startswith(f"- [{f}]("))
    assert "- [pf_springs](figures/pf_springs.png) ([pf](data/pf.csv), [pf_small](data/pf_small.csv))" in report
    assert "| Beverloo law" in report and "| Jamming below r_f = 1.5 d" in report
    assert "| P(f) rises at small f" in report and "| P(i) rises at small i" in report
    assert "a tiny test plan" in report
    # the P(i) tail of collisions and of enduring contacts apart
    life = (out / "data" / "pi_tail_life.csv").read_text().splitlines()
    assert life[0].startswith("r_f,kind,split_tau") and {row.split(",")[1] for row in life[1:]} == {"collisions", "enduring"}
    assert "by the contact's life, collisions" in report
    # the check of the "stationary" start against full cycling, from the run that measured twice
    assert '## Measurement start: "stationary" against full cycling' in report
    check = (out / "data" / "criterion_check.csv").read_text().splitlines()
    assert check[0].startswith("run,quantity,stationary") and len(check) >= 4
    assert all(row.startswith("stiff/r_f-2.5,") for row in check[1:])
    done = json.loads((out / "stiff" / "r_f-2.5" / "done.json").read_text())
    ev = done["flow"]["events"]
    assert ev["stationary"] <= ev["both"] and done["flow"]["criterion"] == "both"
    # each window from its own criterion (or the transient's cap, the earlier), as the report says
    head = check[0].split(",")
    first = dict(zip(head, check[1].split(","), strict=True))
    start = min(ev["stationary"], tiny_plan().transient_max)
    assert float(first["stationary_from"]) == pytest.approx(start, abs=0.3)
    assert float(first["cycled_from"]) == pytest.approx(ev["both"], abs=0.3)
    assert f"stiff/r_f-2.5: {float(first['stationary_from']):.1f}-" in report
    assert "## When each flow criterion was met" in report
    summary = json.loads((out / "data" / "summary.json").read_text())
    assert set(summary["runs"]) == {s.key for s in tiny_plan().runs()}


def test_the_report_has_the_fields_and_its_html(study: tuple[Path, Lines]) -> None:
    out, _ = study
    from hopperflow import render

    figs = {p.stem for p in (out / "figures").glob("*.png")}
    assert {"fields_packing", "fields_flow", "fields_jam"} <= figs
    if render.available() is None:
        assert "tracers_ovito" in figs
    report = (out / "report.md").read_text()
    assert "## Continuum fields" in report and "| Continuum fields of the settled packing" in report
    rows = [ln for ln in report.splitlines() if ln.startswith("| Continuum fields")]
    assert rows and all(ln.count("|") == 5 for ln in rows)  # four cells: no stray "|" in the texts
    summary = json.loads((out / "data" / "summary.json").read_text())
    assert abs(summary["fields"]["packing"]["mass_error"]) < 1e-3
    page = (out / "report.html").read_text()
    assert "<table>" in page and page.count("data:image/png;base64,") == len(figs)
    assert "Continuum fields of the settled packing" in page


def test_the_tracers_have_a_flow_of_their_own(study: tuple[Path, Lines]) -> None:
    """The tracer times outlast the sweep's run at the tracer aperture: a flow of their own
    goes on to the run time, records every tracer time, and the report shows it."""
    out, _ = study
    own = out / "stiff" / "tracers-r_f-2"
    done = json.loads((own / "done.json").read_text())
    assert done["group"] == "tracers" and done["flow"]["duration"] >= 4.1 - 1e-9
    assert done["flow"]["stop_reason"] == "run_time", done["flow"]["stop_reason"]
    with np.load(own / "measure" / "tracers.npz") as z:
        assert np.allclose(z["time"], [0.0, 1.0, 2.0, 4.0], atol=1e-6)
        assert z["x"].shape[0] == 4 and z["x"].shape[1] == z["ids"].size > 0
        tagged_own = set(z["ids"].tolist())
    with np.load(out / "stiff" / "r_f-2" / "measure" / "tracers.npz") as z:
        assert set(z["ids"].tolist()) == tagged_own  # the same band, tagged at the opening
        assert z["x"].shape[0] == 3  # the sweep's run ends (3.5 tau) before the last tracer time
    times = {round(float(row.split(",")[0]), 6) for row in (out / "data" / "tracers.csv").read_text().splitlines()[1:]}
    assert times == {0.0, 1.0, 2.0, 4.0}
    report = (out / "report.md").read_text()
    row = next(ln for ln in report.splitlines() if ln.startswith("| Tracers (Fig. 1)"))
    assert "at 4 tau" in row, row
    band = json.loads((out / "data" / "summary.json").read_text())["tracers"]
    assert [round(f["time"], 6) for f in band["frames"]] == [0.0, 1.0, 2.0, 4.0]
    want = ("not reproduced" if False in (band["plug"], band["drawn_out"])
            else "reproduced" if band["plug"] and band["drawn_out"] else "partly")
    assert row.endswith(f"| **{want}** |"), row
    assert len((out / "data" / "tracers_band.csv").read_text().splitlines()) == 1 + 4


def test_the_jams_are_told_by_packing_and_pooled(study: tuple[Path, Lines]) -> None:
    out, _ = study
    plan = tiny_plan()
    jams = [s for s in plan.runs() if s.group == "jam"]
    assert {s.packing for s in jams} == {"", "pour-8"}
    report = (out / "report.md").read_text()
    row = next(ln for ln in report.splitlines() if ln.startswith("| Jamming below"))
    n_jam = sum(json.loads((out / s.key / "done.json").read_text())["flow"]["jammed"] for s in jams)
    assert f"jammed from {n_jam} of {len(jams)} packings" in row and "pour-8" in row
    if n_jam == 0:
        return
    rows = (out / "data" / "pf_jam_runs.csv").read_text().splitlines()
    assert rows[0] == "run,packing,r_f,jam_time,flowing,flowing_err,jammed,jammed_err" and len(rows) == 1 + n_jam
    pf = json.loads((out / "data" / "summary.json").read_text())["pf_time"]
    assert len(pf["runs"]) == n_jam
    for r in rows[1:]:
        key, *_, fb, fb_e, fa, fa_e = r.split(",")
        full = pf["runs"][key]
        assert np.allclose([float(fb), float(fb_e), float(fa), float(fa_e)], [*full["before"], *full["after"]], rtol=1e-5)
    for name in ("before", "after"):
        v, e = (np.array([pf["runs"][k][name][i] for k in pf["runs"]]) for i in (0, 1))
        ok = np.isfinite(v) & np.isfinite(e) & (e > 0)
        if ok.sum() > 1:  # the inverse-variance mean of the jams
            w = 1.0 / e[ok] ** 2
            assert math.isclose(pf[name][0], float((w * v[ok]).sum() / w.sum()), rel_tol=1e-12)
            assert math.isclose(pf[name][1], float(w.sum() ** -0.5), rel_tol=1e-12)
            assert min(v[ok]) <= pf[name][0] <= max(v[ok]) and pf[name][1] < min(e[ok])


def test_a_second_call_skips_finished_runs(study: tuple[Path, Lines]) -> None:
    out, _ = study
    pr = Lines()
    rp.reproduce(out=out, plan=tiny_plan(), timing=False, printer=pr)  # type: ignore[arg-type]
    skipped = [ln for ln in pr.lines if ln.endswith("done before, skipped")]
    assert len(skipped) == len(tiny_plan().runs())


def test_an_interrupted_run_resumes(study: tuple[Path, Lines], tmp_path: Path) -> None:
    out, _ = study
    plan = tiny_plan()
    spec = next(s for s in plan.runs() if s.key == "stiff/r_f-2")
    pr = Lines()
    packing = rp.packing_for(plan, "stiff", out, pr, None)  # cached: not poured again
    assert not any("pouring" in ln for ln in pr.lines)
    from hopperflow.checkpoint import load_any

    step0 = int(load_any(packing).snapshot["step"])
    first, later = rp.estimate(plan, 1e6, "first"), rp.estimate(plan, 2e6, "later")
    with pytest.raises(RunInterrupted):
        rp.run_spec(plan, spec, tmp_path, packing, pr, stop_at_step=step0 + 3000, estimate=first)  # type: ignore[arg-type]
    assert not (tmp_path / spec.key / "done.json").exists()
    rec = rp.run_spec(plan, spec, tmp_path, packing, pr, estimate=later)  # type: ignore[arg-type]
    # the run keeps the estimate of the invocation that started it
    own = json.loads((tmp_path / spec.key / "estimate.json").read_text())
    assert own["timing"] == "first" and own["estimated_s"] == next(r[2] for r in first.rows if r[0] == spec.key)
    assert any("resuming" in ln for ln in pr.lines)
    ref = json.loads((out / spec.key / "done.json").read_text())
    assert rec["flow"]["n_through"] == ref["flow"]["n_through"]
    assert rec["flow"]["duration"] == pytest.approx(ref["flow"]["duration"])


def test_plans_and_estimate() -> None:
    for scale in rp.SCALES:
        plan = rp.make_plan(scale)
        keys = [s.key for s in plan.runs()]
        assert len(keys) == len(set(keys))
        for spec in plan.runs():
            plan.scenario(spec.springs, spec.changes, spec.packing).validate()
        est = rp.estimate(plan, 5e6, "test")
        assert est.total_s > 0 and "total" in est.text()
    reduced = rp.estimate(rp.make_plan("reduced"), 5e6).total_s
    paper = rp.estimate(rp.make_plan("paper"), 5e6).total_s
    assert reduced < 20 * 60 < 86400 < paper
    with pytest.raises(ValueError):
        rp.make_plan("huge")


def test_paper_plan_measures_at_stationarity_and_checks_it() -> None:
    plan = rp.make_plan("paper")
    runs = plan.runs()
    sweep = [s for s in runs if s.group == "sweep"]
    assert [s.r_f for s in sweep] == [5.0, 4.0, 3.0, 2.5, 2.0, 1.5]  # widest first
    base = plan.scenario("stiff")
    assert base.protocol.flow_criterion == "stationary" and base.grains.n == 40000
    for s in sweep:
        sc = plan.scenario(s.springs, s.changes, s.packing)
        names = [m.name for m in rp._observers(s, sc)]
        if s.r_f >= 4.0:  # on to full cycling, measured twice
            assert sc.protocol.flow_criterion == "both" and s.window_event == "stationary"
            assert not s.window().at_criterion and s.window().at_event == "stationary"
            assert {"forces-cycled", "profile-cycled"} <= set(names)
        else:
            assert sc.protocol.flow_criterion == "stationary" and s.window().at_criterion
            assert not any(n.endswith("-cycled") for n in names)
    jams = [s for s in runs if s.group == "jam"]
    assert len(jams) >= 3 and all(s.r_f == 1.4 for s in jams)
    # Fig. 1's tracers (to 680 tau) outlast the sweep's runs: a flow of their own records them
    (tr,) = [s for s in runs if s.group == "tracers"]
    sc = plan.scenario(tr.springs, tr.changes, tr.packing)
    assert tr.r_f == plan.tracer_r_f == 3.0 and tr.measurements == ("tracers",)
    assert sc.protocol.run_time >= max(tr.tracer_times) == 680.0 and sc.protocol.measure_time >= sc.protocol.run_time
    # each from a packing of its own: the cache key of the packing differs
    keys = {packing_key(plan.scenario(s.springs, s.changes, s.packing)) for s in jams}
    assert len(keys) == len(jams)


def test_publish_copies_the_report_small(study: tuple[Path, Lines], tmp_path: Path) -> None:
    out, _ = study
    dest = tmp_path / "docs" / "paper-scale"
    report = rp.publish(out, dest, tiny_plan())
    assert report.read_text() == (out / "report.md").read_text()
    assert {p.name for p in (dest / "figures").glob("*.png")} == {p.name for p in (out / "figures").glob("*.png")}
    assert (dest / "data" / "flow_rate.csv").exists() and (dest / "plan.json").exists()
    for spec in tiny_plan().runs():
        assert (dest / "runs" / spec.key / "scenario.toml").exists(), spec.key
    files = [p for p in dest.rglob("*") if p.is_file()]
    assert not [p for p in files if p.suffix in (".h5", ".npz", ".dump", ".vtu", ".xyz")]
    assert sum(p.stat().st_size for p in files) < 5e6


def test_a_study_goes_on_from_its_published_records(study: tuple[Path, Lines], tmp_path: Path) -> None:
    """On a machine that lost the study's folder, the published runs count by their records: they
    are not run again, the flow rates come from them, and the report says which runs they are; a
    run the record does not hold as finished is run."""
    import csv

    out, _ = study
    pub = tmp_path / "pub"
    rp.publish(out, pub, tiny_plan())
    for key in ("stiff/r_f-2.5", "stiff/jam-r_f-1.1-pour-8"):
        (pub / "runs" / key / "done.json").unlink()
    # the published study's first estimate (the fixture ran without timing); the new folder's own
    # estimate, when there is one, is another machine's and must not stand for a recorded run
    (pub / "estimate.json").write_text(json.dumps({"rows": [["stiff/r_f-2", 1.0, 600.0]]}))
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "estimate.json").write_text(json.dumps({"rows": [["stiff/r_f-2", 1.0, 6.0], ["stiff/r_f-1.5", 1.0, 6.0]]}))
    new, pr = tmp_path / "new", Lines()
    text = rp.reproduce(out=new, plan=tiny_plan(), timing=False, printer=pr, records=pub, only=["sweep", "jam"]).read_text()  # type: ignore[arg-type]
    assert sorted(ln for ln in pr.lines if ln.endswith("done before, skipped")) == [
        "stiff/jam-r_f-1.1: done before, skipped", "stiff/r_f-1.5: done before, skipped",
        "stiff/r_f-2: done before, skipped"]
    # the jam's P(f) from the jam measured here; the recorded one counts among the jams
    rows = {ln.split(" | ")[0].lstrip("| "): ln for ln in text.splitlines() if ln.startswith("| ")}
    assert "pour-8 (jammed at" in rows["P(f) jumps up at small f when the hopper jams (Fig. 4)"]
    assert "jammed from 2 of 2 packings" in rows["Jamming below r_f = 1.5 d"]
    assert rows["stiff/r_f-2 (record)"] and rows["stiff/r_f-2"].startswith("| stiff/r_f-2 | 10.0 min |")
    assert " | 1.0, " in rows["stiff/r_f-2"]  # the simulated time the published estimate counted on
    assert not [ln for ln in text.splitlines() if ln.startswith("| stiff/r_f-1.5 |") and " min |" in ln]  # none known
    assert any(ln.startswith("stiff/r_f-2.5: opening") for ln in pr.lines)
    assert not (new / "stiff" / "r_f-1.5" / "measure").exists() and (new / "stiff" / "r_f-2.5" / "measure").is_dir()
    assert "| stiff/r_f-2 (record) |" in text and "| stiff/r_f-2.5 |" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("Known by their published records only"))
    assert "stiff/r_f-1.5" in line and "stiff/r_f-2.5" not in line

    def rates(folder: Path) -> dict[tuple[str, str], str]:
        with open(folder / "data" / "flow_rate.csv") as f:
            return {(r["springs"], r["r_f"]): r["rate"] for r in csv.DictReader(f)}

    then, now = rates(out), rates(new)
    assert now == then  # the records' rates, and r_f = 2.5 d run again bitwise as before
    with open(new / "data" / "pf.csv") as f:
        measured = {(r["springs"], r["r_f"]) for r in csv.DictReader(f)}
    assert ("stiff", "2.5") in measured and ("stiff", "1.5") not in measured


def test_publish_points_links_of_files_left_out_at_the_note(
    study: tuple[Path, Lines], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import re

    out, _ = study
    csvs = sorted((out / "data").glob("*.csv"))
    linked = [f for f in csvs if f"](data/{f.name})" in (out / "report.md").read_text()]
    assert linked, "the report links none of its CSV files"
    big = max(linked, key=lambda f: f.stat().st_size)
    monkeypatch.setattr(rp, "PUBLISH_MAX_BYTES", big.stat().st_size - 1)
    dest = tmp_path / "pub"
    text = rp.publish(out, dest, tiny_plan()).read_text()
    assert f"data/{big.name}" in (dest / "not-published.txt").read_text()
    assert f"](data/{big.name})" not in text and "](not-published.txt)" in text
    for target in re.findall(r"\]\(([^)#:]+)\)", text):
        assert (dest / target).exists(), f"dead link {target}"


def test_command_line_parses() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    rp.add_parser(sub)
    args = parser.parse_args(["reproduce", "--scale", "paper", "--only", "sweep,jam", "--estimate"])
    assert args.scale == "paper" and args.only == "sweep,jam" and args.estimate and args.func is rp.main


def test_only_selects_groups_and_runs(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """``only`` takes groups and run folders, in the plan's order; an unknown name is refused
    with the groups and runs it could be."""
    import argparse

    ran: list[str] = []
    monkeypatch.setattr(rp, "packing_for", lambda *a, **k: tmp_path / "packing.h5")
    monkeypatch.setattr(rp, "run_spec", lambda plan, spec, *a, **k: ran.append(spec.key))
    plan = rp.make_plan("paper")
    keys = [s.key for s in plan.runs()]
    rp.reproduce("paper", tmp_path / "a", only=["soft/r_f-3", "jam"], timing=False, plan=plan)
    jam = [s.key for s in plan.runs() if s.group == "jam"]
    assert ran == [k for k in keys if k in jam or k == "soft/r_f-3"] and len(jam) >= 3
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    rp.add_parser(sub)
    args = parser.parse_args(["reproduce", "--scale", "paper", "--only", "stiff/r_f-7", "--out", str(tmp_path / "b")])
    with pytest.raises(ValueError, match=r"'stiff/r_f-7' is neither a group .*stiff/r_f-3"):
        rp.main(args)


def test_beverloo_over_every_range_of_apertures() -> None:
    from types import SimpleNamespace

    from hopperflow.report.flow import _beverloo_ranges

    r_f = [1.5, 2.0, 2.5, 3.0, 4.0]
    rates = [SimpleNamespace(mass_rate=6.0 * (r - 1.2) ** 2.5, mass_error=0.01 * 6.0 * (r - 1.2) ** 2.5) for r in r_f]
    ranges = _beverloo_ranges(list(zip(r_f, rates, strict=True)))
    # 3 of 3, 4 of 2, 5 of 1 consecutive apertures
    assert [(lo, hi) for lo, hi, _, _ in ranges] == [
        (1.5, 2.5), (1.5, 3.0), (1.5, 4.0), (2.0, 3.0), (2.0, 4.0), (2.5, 4.0)
    ]
    for *_, f in ranges:
        assert f.w == pytest.approx(1.2, abs=1e-3) and f.C == pytest.approx(6.0, rel=1e-3)


def test_beverloo_w_in_the_form_of_the_orifice_diameter() -> None:
    """(D - k d)^(5/2) with D = 2 r_f is 2^(5/2) (r_f - (k / 2) d)^(5/2): k = 2 w, and the
    experiments' k ~ 1.5 is w ~ 0.75 in the paper's form."""
    from types import SimpleNamespace

    from hopperflow import analysis as an
    from hopperflow.report.flow import _diameter_form

    k = 1.3
    d_orifice = [3.0, 4.0, 5.0, 6.0]
    mass = [2.0 * (dd - k) ** 2.5 for dd in d_orifice]  # a diameter-form law
    fit = an.fit_beverloo([dd / 2 for dd in d_orifice], mass, [0.01 * m for m in mass])
    assert fit.w == pytest.approx(k / 2, abs=1e-4)
    text = _diameter_form([("stiff", fit), ("soft", SimpleNamespace(w=0.6, w_err=0.02))])
    assert "is w ~ 0.75 here" in text and "k = 1.3 ± " in text and "1.2 ± 0.04 (soft)" in text


def test_the_report_sets_the_discharge_beside_lammps(study: tuple[Path, Lines], tmp_path: Path) -> None:
    import shutil

    from hopperflow.report import write_report

    out = tmp_path / "study"
    shutil.copytree(study[0], out)
    src = out / "discharge"
    src.mkdir()
    t = [0.25 * k for k in range(33)]
    samples = [("mu0", "hopperflow", 100.0), ("mu0", "lammps", 98.0),
               ("mu0.5", "hopperflow", 60.0), ("mu0.5", "lammps", 70.0), ("mu0.5", "hopperflow-lammps-slip", 69.0)]
    for case, code, rate in samples:
        if code == "lammps":  # LAMMPS' samples also count the grains outside its walls
            rows = "".join(f"{x:g},{rate * x:.0f},{int(x > 7) * 2}\n" for x in t)
            (src / f"samples-rf5-{case}-{code}.csv").write_text("t_since_open,passages,outside\n" + rows)
            continue
        rows = "".join(f"{x:g},{rate * x:.0f}\n" for x in t)
        (src / f"samples-rf5-{case}-{code}.csv").write_text("t_since_open,passages\n" + rows)
    # (the columns of validation/discharge_lammps.py: the slip run's empty without wall friction)
    (src / "discharge.csv").write_text(
        "r_f,mu_wall,hopperflow,hopperflow_err,lammps,lammps_err,z,lammps_slip,lammps_slip_err,z_slip,t0,t1\n"
        "5,0,100,2,98,2,0.707,,,,4,8\n"
        "5,0.5,60,2,70,2,-3.54,69,2,-0.354,4,8\n")
    text = write_report(out, tiny_plan()).read_text()
    assert "## Discharge rate beside LAMMPS" in text
    assert "| 5 | 0 | 100.0 ± 2.0 | 98.0 ± 2.0 | 1.020 | +0.7 | - | - |" in text
    assert "| 5 | 0.5 | 60.0 ± 2.0 | 70.0 ± 2.0 | 0.857 | -3.5 | 69.0 ± 2.0 | -0.4 |" in text
    assert "over 4-8 tau after the opening" in text
    assert "outside LAMMPS' walls at one sample: r_f = 5 d, mu_wall = 0: 2; r_f = 5 d, mu_wall = 0.5: 2)" in text
    assert "(figures/discharge_lammps.png) ([data](data/discharge_lammps.csv))" in text
    data = (out / "data" / "discharge_lammps.csv").read_text().splitlines()
    assert data[0] == "r_f,mu_wall,code,t_since_open,passages" and len(data) == 1 + len(samples) * len(t)
    assert sum(",hopperflow-lammps-slip," in row for row in data) == len(t)
    dest = tmp_path / "pub"
    rp.publish(out, dest, tiny_plan())
    assert {p.name for p in (dest / "discharge").iterdir()} == {
        "discharge.csv", *(f"samples-rf5-{case}-{code}.csv" for case, code, _ in samples)}
    assert (dest / "figures" / "discharge_lammps.png").exists()


def test_trends_over_apertures_need_two(study: tuple[Path, Lines], tmp_path: Path) -> None:
    """With one aperture of each springs the findings that are slopes against r_f read "not
    measured", not "not reproduced"."""
    import shutil

    from hopperflow.report import write_report

    out = tmp_path / "study"
    shutil.copytree(study[0], out)
    for key in ("stiff/r_f-1.5", "stiff/r_f-2", "soft/r_f-2"):
        shutil.rmtree(out / key)
    text = write_report(out, tiny_plan()).read_text()
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    for finding in ("Soft springs show a weaker trend (Fig. 5)", "P(i) rises at small i towards jamming (Fig. 6)"):
        assert rows[finding].rstrip(" |*").endswith("not measured"), rows[finding]


def test_the_estimate_counts_the_flows_neighbor_builds() -> None:
    """A flow's estimate adds a neighbor build whenever the rain has moved half the skin; the
    soft springs take their own timing."""
    plan = rp.make_plan("paper")
    base = {k: s for k, _, s in rp.estimate(plan, 1e7).rows}
    built = {k: s for k, _, s in rp.estimate(plan, 1e7, build_s=0.05).rows}
    sc = plan.scenario("stiff", {"geometry.r_f": 3.0})
    v = rp.rain_speed(sc, 3.0)
    assert v == pytest.approx(math.sqrt(2 * (160.0 - sc.derived().pile_height) + 12.0))
    builds = 105.0 * v / (0.5 * sc.numerics.skin)
    assert built["stiff/r_f-3"] - base["stiff/r_f-3"] == pytest.approx(builds * 0.05)
    assert built["stiff/poured-r_f-1"] == base["stiff/poured-r_f-1"]  # no flow there
    soft = rp.Timing(5e6, "soft packing", 0.0, None)
    mixed = {k: s for k, _, s in rp.estimate(plan, 1e7, soft=soft).rows}
    assert mixed["soft/r_f-3"] == pytest.approx(2 * base["soft/r_f-3"])
    assert mixed["stiff/r_f-3"] == base["stiff/r_f-3"]
    assert "soft springs: soft packing: 5.00 M grain-steps/s" in rp.estimate(plan, 1e7, soft=soft).text()


def test_the_estimate_bounds_the_jam_runs() -> None:
    """A jam run is counted as jamming early; its upper bound, flowing to its run time with its
    lists rebuilt all along, is printed beside it and in the total."""
    plan = rp.make_plan("paper")
    est = rp.estimate(plan, 1e7, build_s=0.05)
    rows = {k: (t, s) for k, t, s in est.rows}
    jams = [s.key for s in plan.runs() if s.group == "jam"]
    assert set(est.upper) == set(jams)
    sc = plan.scenario("stiff", {"geometry.r_f": 1.4})
    for k in jams:
        t, s = rows[k]
        assert t == 10.0 + plan.scenario("stiff").protocol.jam_window < plan.jam_run_time
        assert est.upper[k] > s * plan.jam_run_time / t  # also rebuilds past the first 10 tau
    per_build = rp.rain_speed(sc, 1.4) / (0.5 * sc.numerics.skin) * 0.05
    k = jams[0]
    steps = plan.jam_run_time / sc.numerics.dt * sc.grains.n
    assert est.upper[k] == pytest.approx(steps / 1e7 + plan.jam_run_time * per_build)
    assert est.upper_s - est.total_s == pytest.approx(sum(est.upper[k] - rows[k][1] for k in jams))
    text = est.text()
    assert text.count("if it does not jam") == len(jams) and "(up to" in text.splitlines()[-1]
    assert rp.estimate(rp.make_plan("paper"), 1e7).upper_s > 0


def test_the_pour_time_follows_the_insertion_band() -> None:
    """The estimate's pour time (the band's room over what earlier batches still hold there)
    against a pour: 1000 grains into a tall narrow hopper, 31 batches of 1 tau."""
    from hopperflow.estimate import pour_time
    from hopperflow.protocol import HopperRun

    sc = tiny_plan().scenario("stiff", {"grains.n": 1000, "geometry.height": 60.0})
    run = HopperRun.new(sc, write=False, outputs=False, threads=1)
    try:
        res = run.pour()
    finally:
        run.close()
    model = pour_time(sc)
    assert res.n_inserted == 1000
    assert abs(model - res.duration) < 0.15 * res.duration, (model, res.duration)
    # far from the pour rate alone, which would be 1 tau here
    assert 1000 / sc.protocol.pour_rate < 0.1 * res.duration


def test_a_runs_own_estimate_comes_first(tmp_path: Path) -> None:
    """The estimate check takes a run's own estimate (written when it started) over the
    study's first."""
    from types import SimpleNamespace

    from hopperflow.report import checks as rc

    (tmp_path / "estimate.json").write_text(json.dumps({"rows": [["a", 10.0, 600.0], ["b", 10.0, 600.0]]}))
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "estimate.json").write_text(json.dumps({"estimated_s": 1200.0}))
    runs = [SimpleNamespace(key=k, record={}, flow={"wall_s": 900.0, "cpu_s": 900.0, "threads": 1}) for k in "ab"]
    got = rc.estimate_check(tmp_path, runs)
    assert got is not None
    rows, est, wall = got
    assert [(r.run, r.estimated_s) for r in rows] == [("a", 600.0), ("b", 1200.0)] and est == 1800.0 and wall == 1800.0
    (tmp_path / "estimate.json").unlink()
    got = rc.estimate_check(tmp_path, runs)
    assert got is not None and [r[0] for r in got[0]] == ["b"]
    # a run that resumed with more threads: its processor time over each part's threads
    runs[1].flow.update(cpu_s=1500.0, threads=2, thread_s=1200.0)
    got = rc.estimate_check(tmp_path, runs)
    assert got is not None and got[0][0][3] == 1200.0
    # the simulated time it counted on beside the flow's: a run's own, or its record's
    assert math.isnan(got[0][0].estimated_tau) and math.isnan(got[0][0].tau)
    (tmp_path / "b" / "estimate.json").write_text(json.dumps({"estimated_s": 1200.0, "tau": 30.0}))
    runs[1].flow["duration"] = 90.0
    (row,) = rc.estimate_check(tmp_path, runs)[0]  # type: ignore[index]
    assert (row.run, row.estimated_tau, row.tau) == ("b", 30.0, 90.0)
    (tmp_path / "b" / "estimate.json").unlink()
    (tmp_path / "b" / "record-only.json").write_text(json.dumps({"estimated_s": 600.0, "tau": 20.0}))
    (row,) = rc.estimate_check(tmp_path, runs)[0]  # type: ignore[index]
    assert (row.estimated_s, row.estimated_tau, row.tau) == (600.0, 20.0, 90.0)


def test_the_processor_time_is_summed_over_the_runs_that_record_it() -> None:
    from hopperflow.report import _processor_total
    from hopperflow.report.checks import EstimateRow

    nan = math.nan
    rows = [EstimateRow("a", 3600.0, 7200.0, 3960.0, nan, nan), EstimateRow("b", 1800.0, 1800.0, nan, nan, nan),
            EstimateRow("c", 3600.0, 3600.0, 3600.0, nan, nan)]
    assert _processor_total(rows) == (" Over the 2 runs that record their processor time: estimated 2.00 h,"
                                      " processor time over the threads 2.10 h (1.05 of the estimate).")
    assert _processor_total(rows[1:2]) == ""


@pytest.mark.skipif(not rp.REFERENCE_PACKING.exists(), reason="the shared reference packing is not there")
def test_timing_on_the_reference_packing_for_any_plan() -> None:
    """Without a cached packing the timing runs the shared 40000-grain reference packing in
    its own box, whatever the plan's (the reduced and tiny plans' boxes are smaller)."""
    tm = rp.time_engine(tiny_plan(), None, threads=1, steps=20, reference=rp.REFERENCE_PACKING)
    assert tm.rate > 0 and tm.build_s >= 0 and "reference packing" in tm.what
    assert tm.top is not None and 140.0 < tm.top < 146.0


def test_a_check_needs_two_windows_apart() -> None:
    """Two windows that share some time do not check one against the other."""
    from hopperflow.report.checks import CheckRow

    apart = CheckRow("r", "q", 1.0, 0.1, 1.1, 0.1, ((80.0, 105.0), (215.0, 240.0)))
    shared = CheckRow("r", "q", 1.0, 0.1, 1.1, 0.1, ((196.0, 221.0), (215.0, 240.0)))
    touching = CheckRow("r", "q", 1.0, 0.1, 1.1, 0.1, ((190.0, 215.0), (215.0, 240.0)))
    assert not apart.overlap and shared.overlap and not touching.overlap
    assert apart.agrees() and apart.z == pytest.approx(0.1 / math.hypot(0.1, 0.1))


def test_the_estimate_waits_for_the_wall_layer_to_cycle() -> None:
    """A run that waits for every grain to leave takes N / (flow rate) over the wall layer's
    lag: its grains, slower than the plug, leave last."""
    from hopperflow.estimate import WALL_LAG

    plan = rp.make_plan("paper")
    C, w = plan.beverloo_guess
    tau = {k: t for k, t, _ in rp.estimate(plan, 1e7).rows}
    for spec in plan.runs():
        sc = plan.scenario(spec.springs, spec.changes, spec.packing)
        if spec.group == "sweep" and sc.protocol.flow_criterion == "both":
            m = C * (spec.r_f - w) ** 2.5
            want = min(sc.protocol.run_time, sc.grains.n / m / WALL_LAG + sc.protocol.measure_time)
            assert tau[spec.key] == pytest.approx(want), spec.key
    assert 0.5 < WALL_LAG < 1.0


def test_the_flow_progress_tells_the_time_from_the_opening() -> None:
    import io

    from hopperflow.protocol import Progress

    out = io.StringIO()
    pr = rp._Printer(every=0.0, stream=out)
    pr(Progress(phase="flow", time=683.9, phase_time=681.0, step=1, steps_per_s=1000.0,
                grain_steps_per_s=4e7, n_grains=40000, n_target=40000, n_through=40592))
    pr(Progress(phase="settle", time=12.5, phase_time=2.5, step=1, steps_per_s=1000.0,
                grain_steps_per_s=4e7, n_grains=40000, n_target=40000))
    assert out.getvalue().splitlines() == ["[flow] t = 681.0 tau after the opening, 40.00 M grain-steps/s, through 40592",
                                           "[settle] t = 12.5 tau, 40.00 M grain-steps/s, N = 40000/40000"]
