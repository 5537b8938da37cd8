"""The reproduction's report: analyse every run of a ``hopperflow reproduce`` folder, write each
figure (``figures/*.png``) with its data (``data/*.csv``), and ``report.md``, which sets each
finding of Landry & Grest beside what the runs found, with the numbers and a verdict.

Usable on its own from Python (``write_report(folder, make_plan("reduced"))``) or with
``hopperflow reproduce --report-only``. Everything is recomputed from the run folders, so the
report can be rewritten at any time, also from a partial study (missing runs are reported as
not measured).

Conventions: f = F / <F> over the grain-grain contacts in the funnel (0 <= z < z_f) with a
repulsive normal force F > 0 (F includes the normal damping, as the engine's); i = I / <I>
over the grain-grain contacts that ended in the funnel during the measurement window; "small"
means below ``THRESHOLD`` = 0.5, and the weight at small f is the fraction of contacts below
it (with a jackknife error over blocks of frames). A trend "towards jamming" is the slope of
that fraction against r_f (negative: it rises as r_f decreases), with its error; a finding is
"reproduced" when the sign agrees with the paper at more than 2 standard errors.

The sections live in :mod:`.flow`, :mod:`.funnel` and :mod:`.contacts`, each a function of the
:class:`~hopperflow.report.study.Study` that :mod:`.study` reads; this module runs them in order
and writes ``report.md``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from hopperflow.report import contacts, flow, funnel
from hopperflow.report.study import (
    BINS,
    THRESHOLD,
    Finding,
    RunData,
    Study,
    _fmt,
    _jsonable,
    _write_csv,
    load_study,
)

__all__ = ["FIGURE_DATA", "THRESHOLD", "Finding", "analyse", "write_report"]

#: The CSV files (in ``data/``, without ``.csv``) that hold a figure's data, for the figures
#: drawn from more data than their own, or from others'; every other figure's is the CSV of its own name.
FIGURE_DATA: dict[str, tuple[str, ...]] = {"pf_springs": ("pf", "pf_small"), "tracers": ("tracers", "tracers_band"),
                                             "tracers_ovito": ("tracers", "tracers_band")}


def analyse(out: str | Path, plan: Any) -> tuple[list[Finding], dict[str, Any]]:
    """Compute every figure, CSV and finding of the study in ``out``; returns the findings and a
    dict of the numbers (also written to ``data/summary.json``)."""
    return _sections(load_study(out, plan))


def _sections(s: Study) -> tuple[list[Finding], dict[str, Any]]:
    """Every section of the report, in order, on the study ``s``."""
    flow.flow_rate(s)
    flow.jamming(s)
    funnel.profiles(s)
    s.pf = funnel.force_distribution(s)
    funnel.forces_over_time(s)
    funnel.soft_against_stiff(s)
    contacts.impulses(s)
    contacts.rapid_colliders(s)
    contacts.collision_intervals(s)
    from hopperflow.report import fields as report_fields

    report_fields.add_to(s.outp, s.plan, s.findings, s.summary)

    _write_csv(s.data / "findings.csv", ["finding", "paper", "found", "verdict"], [[f.name, f.paper, f.found, f.verdict] for f in s.findings])
    (s.data / "summary.json").write_text(json.dumps(s.summary, indent=2, default=_jsonable) + "\n")
    return s.findings, s.summary


def _check_lines(outp: Path, runs: list[RunData], plan: Any) -> list[str]:
    """The report's sections on the reproduction itself (:mod:`.checks`)."""
    from hopperflow.report import checks as rc

    sc = plan.scenario("stiff")
    lines: list[str] = []
    rows, chis = rc.criterion_check(runs, THRESHOLD, BINS, sc.geometry.radius, sc.geometry.z_f)
    if rows:
        data = outp / "data"
        _write_csv(data / "criterion_check.csv",
                   ["run", "quantity", "stationary", "stationary_err", "cycled", "cycled_err", "z",
                    "stationary_from", "stationary_to", "cycled_from", "cycled_to"],
                   [[r.run, r.quantity, r.stationary, r.stationary_err, r.cycled, r.cycled_err, r.z,
                     *r.windows[0], *r.windows[1]] for r in rows])
        apart = [r for r in rows if not r.overlap]  # a check needs two windows, not one twice
        n_ok = sum(r.agrees() for r in apart)
        lines += ["", "## Measurement start: \"stationary\" against full cycling", "",
                  "Where full cycling is affordable the runs measured twice: from the \"stationary\" criterion,"
                  " and again after every grain had been through the aperture (and the flow was steady).",
                  f" {n_ok} of {len(apart)} quantities agree within 2 standard errors; each error counts the"
                  " correlation of the window's frames (block averages; a jackknife over blocks of frames for"
                  " the fraction below)."
                  + (" The runs whose two windows overlap are not counted." if len(apart) < len(rows) else ""), "",
                  "| run | quantity | from \"stationary\" | after cycling | difference [sigma] |", "|---|---|---|---|---|"]
        lines += [f"| {r.run} | {r.quantity} | {_fmt(r.stationary, r.stationary_err)} | {_fmt(r.cycled, r.cycled_err)} |"
                  f" {r.z:+.1f} |" for r in rows]
        per_run = {r.run: r for r in rows}.values()
        lines += ["", "The windows [tau after the opening]: " + "; ".join(
            f"{r.run}: {r.windows[0][0]:.1f}-{r.windows[0][1]:.1f} from \"stationary\","
            f" {r.windows[1][0]:.1f}-{r.windows[1][1]:.1f} after cycling" + (" (they overlap)" if r.overlap else "")
            for r in per_run) + "."]
        if chis:
            lines += ["", "P(f) histograms of the two windows: " + "; ".join(
                f"{k}: chi2 = {c:.1f} for {d} dof" for k, c, d in chis) + " (frames are correlated: a guide, not a test)."]
    times = rc.criteria_times(runs)
    if times:
        names = ("steady", "stationary", "cycled", "both")
        lines += ["", "## When each flow criterion was met [tau after the opening]", "",
                  "| run | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        lines += [f"| {k} | " + " | ".join(f"{ev[n]:.1f}" if n in ev else "-" for n in names) + " |" for k, ev in times]
    est = rc.estimate_check(outp, runs)
    if est is not None and est[0]:
        erows, e_tot, w_tot = est
        lines += ["", "## The first estimate against the wall time", "",
                  "| run | estimated | took | took / estimated | processor time / threads | that / estimated"
                  " | simulated: estimated, ran [tau] | took / estimated, per tau |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r.run} | {r.estimated_s / 60:.1f} min | {r.wall_s / 60:.1f} min | {r.wall_s / r.estimated_s:.2f} | "
                  + ("-" if math.isnan(r.thread_s) else f"{r.thread_s / 60:.1f} min") + " | "
                  + ("-" if math.isnan(r.thread_s) else f"{r.thread_s / r.estimated_s:.2f}") + " | "
                  + ("- | -" if math.isnan(r.estimated_tau) or math.isnan(r.tau)
                     else f"{r.estimated_tau:.1f}, {r.tau:.1f} | "
                     f"{(r.wall_s / r.tau) / (r.estimated_s / r.estimated_tau):.2f}") + " |"
                  for r in erows if r.estimated_s > 0]
        lines += ["", f"Finished runs: estimated {e_tot / 3600:.2f} h, took {w_tot / 3600:.2f} h"
                  f" ({w_tot / e_tot:.2f} of the estimate; flow phases only, the packings are not counted)."
                  " The processor time over the threads is what a run had of the machine: it is below"
                  " the wall time where other work shared the machine, or where the engine used fewer"
                  " threads than it was given (it runs systems under 4000 grains per thread on one);"
                  " '-' where a run resumed from a checkpoint older than that record. A run's estimate"
                  " is the one printed by the invocation that started it, with that invocation's threads"
                  " and timing (the run's `estimate.json`), else the study's first; it counts the"
                  " neighbor builds of the flow, one whenever the rain onto the pile has moved half the"
                  " skin. The last column sets the speed apart from the simulated time, which the estimate"
                  " cannot know for a jam run (it counts on a jam at 10 tau) or a run that waits for"
                  " every grain to cycle (at a guessed Beverloo rate)." + _processor_total(erows)]
    return lines


def _processor_total(rows: list[Any]) -> str:
    """The processor time over the threads against the estimate, summed over the runs that record
    it: what the study would have taken with the machine to itself."""
    known = [r for r in rows if r.estimated_s > 0 and math.isfinite(r.thread_s)]
    if not known:
        return ""
    e, t = sum(r.estimated_s for r in known), sum(r.thread_s for r in known)
    return (f" Over the {len(known)} runs that record their processor time: estimated {e / 3600:.2f} h,"
            f" processor time over the threads {t / 3600:.2f} h ({t / e:.2f} of the estimate).")


def write_report(out: str | Path, plan: Any, wall_s: float | None = None) -> Path:
    """Analyse the study in ``out`` and write ``out/report.md``; returns its path."""
    outp = Path(out)
    s = load_study(outp, plan)
    findings, summary = _sections(s)
    runs = s.runs
    from hopperflow.report import checks as rc

    discharge = rc.discharge_section(outp)  # (before the figures are listed: it writes one)
    lines = [
        "# Reproduction of Landry & Grest, \"Jamming in granular hopper flow\"",
        "",
        f"Scale: **{plan.scale}**. Generated by `hopperflow reproduce` from the run folders below.",
        "",
    ]
    if plan.notes:
        lines += ["Differences from the paper at this scale:", ""] + [f"- {n}" for n in plan.notes] + [""]
    lines += ["## Findings", "", "| finding | paper | this run | verdict |", "|---|---|---|---|"]
    for f in findings:
        lines.append(f"| {f.name} | {f.paper} | {f.found} | **{f.verdict}** |")
    missing = [s.key for s in plan.runs() if not (outp / s.key / "done.json").exists()]
    if missing:
        lines += ["", f"Not run (yet): {', '.join(missing)}."]
    known = [r.key for r in runs if r.record_only]
    if known:
        lines += ["", f"Known by their published records only ({', '.join(known)}): they count in what a record"
                  " holds (flow rate, Beverloo, jams, wall time); their funnel measurements, profiles and fields"
                  " stayed with the machine that ran them and are not in these figures."]
    lines += ["", "## Figures (PNG) and their data (CSV)", ""]
    figs = sorted((outp / "figures").glob("*.png"))
    for p in figs:
        csvs = [n for n in FIGURE_DATA.get(p.stem, (p.stem,)) if (outp / "data" / f"{n}.csv").exists()]
        links = ", ".join(f"[{'data' if n == p.stem else n}](data/{n}.csv)" for n in csvs)
        lines.append(f"- [{p.stem}](figures/{p.name})" + (f" ({links})" if links else ""))
    if (outp / "figures" / "flow_rate.png").exists():
        lines += ["", "![flow rate](figures/flow_rate.png)"]
    lines += ["", "## Runs", "", "| run | r_f [d] | springs | stop | duration [tau] | grains/tau | wall |", "|---|---|---|---|---|---|---|"]
    total = 0.0
    for r in runs:
        fl = r.flow
        w = float(r.record.get("wall_s", 0.0))
        total += w
        lines.append(f"| {r.key}{' (record)' if r.record_only else ''} | {r.r_f:g} | {r.springs} | {fl.get('stop_reason', '?')} | {fl.get('duration', 0):.1f} | {fl.get('flow_rate', 0):.2f} | {w:.0f} s |")
    lines += ["", f"Wall time of the runs: {total / 60:.1f} min" + (f"; this invocation: {wall_s / 60:.1f} min." if wall_s is not None else ".")]
    lines += _check_lines(outp, runs, plan)
    lines += discharge
    lines += [
        "",
        "## Method",
        "",
        "- Flow rate: passages one diameter below the aperture (the protocol's count), over the measurement window,",
        "  with the block-averaging error of the per-sample increments; Beverloo fit weighted by those errors.",
        f"- P(f): grain-grain contacts with F > 0 in the funnel, every frame of the window, f = F/<F>; 'small' = f < {THRESHOLD:g},",
        "  its weight with a jackknife error over blocks of frames; trend = weighted slope against r_f.",
        "- P(i): contacts that ended in the funnel during the window (the impulse covers their whole life), pairs only.",
        "- Rapid colliders: per window, the 5 % of funnel grains with most contacts begun, tested against random subsets",
        "  of the funnel's grains (touching pairs) and by their pair correlation relative to all funnel grains.",
        "- P(tau_c): steps between successive contacts begun by a grain, for grains in the funnel when recorded.",
        "",
    ]
    lines += summary.get("fields_markdown", [])
    path = outp / "report.md"
    path.write_text("\n".join(lines) + "\n")
    from hopperflow.report.html import write_html

    write_html(outp, plan, findings, plan.notes)
    return path
