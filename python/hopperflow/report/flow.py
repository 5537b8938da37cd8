"""The report's flow sections: the flow rate and Beverloo's law, and jamming."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hopperflow import analysis as an
from hopperflow import plots
from hopperflow.report.study import BEVERLOO_MAX_RATIO, Finding, FloatArray, RunData, Study, _fmt, _write_csv


def _beverloo_ranges(flowing: list[tuple[float, Any]]) -> list[tuple[float, float, int, Any]]:
    """The Beverloo fit over every range of at least 3 consecutive apertures of ``flowing``
    ((r_f, FlowRate) sorted by r_f): how w depends on the apertures the fit uses."""
    pts = sorted(flowing, key=lambda p: p[0])
    out = []
    for i in range(len(pts)):
        for j in range(i + 3, len(pts) + 1):
            sub = pts[i:j]
            try:
                f = an.fit_beverloo([r for r, _ in sub], [fr.mass_rate for _, fr in sub],
                                    [max(fr.mass_error, 1e-9) for _, fr in sub])
            except (RuntimeError, ValueError):
                continue
            out.append((sub[0][0], sub[-1][0], len(sub), f))
    return out



#: What the paper compares its w = 1.2 with: "the experimental measurement of w ~ 1.5"
#: (Nedderman et al. 1982), which is Beverloo's k of the orifice diameter D in (D - k d)^(5/2).
#: With D = 2 r_f that is 2^(5/2) (r_f - (k / 2) d)^(5/2): w = k / 2 in the paper's form.
EXPERIMENT_K = 1.5


def _ranges_text(ranges: list[tuple[float, float, int, Any]]) -> str:
    ws = [f.w for *_, f in ranges]
    return (f"w over the {len(ranges)} ranges of at least 3 consecutive apertures: {min(ws):.2f} to {max(ws):.2f} d ("
            + ", ".join(f"{lo:g}-{hi:g}: {_fmt(f.w, f.w_err)}" for lo, hi, _, f in ranges) + ")")


def _diameter_form(fits: list[tuple[str, Any]]) -> str:
    """The fitted w in Beverloo's form for the orifice diameter, where the experiments' k ~ 1.5
    belongs."""
    return (f"in Beverloo's form for the orifice diameter, (D - k d)^(5/2) with D = 2 r_f, w = k / 2: the experiments'"
            f" k ~ {EXPERIMENT_K:g} (the paper's 'w ~ 1.5') is w ~ {EXPERIMENT_K / 2:g} here, and the fits give k = "
            + ", ".join(f"{_fmt(2 * f.w, 2 * f.w_err)} ({lab})" for lab, f in fits))


def flow_rate(s: Study) -> None:
    """The flow rate of every flowing run, and Beverloo's law fitted over the apertures."""
    figs, data, sweep, soft, jams, summary, findings, radius = s.figs, s.data, s.sweep, s.soft, s.jams, s.summary, s.findings, s.radius

    def rates(rs: list[RunData]) -> list[tuple[float, an.FlowRate, bool]]:
        res = []
        for r in rs:
            fl = r.data.get("flow")
            if fl is None or fl.get("t_since_open") is None or fl["t_since_open"].size < 3:
                continue
            w = r.window()
            t0, t1 = w if w is not None else tuple(r.flow.get("rate_interval", (0.0, None)))
            fr = an.flow_rate(*an.flow_samples(fl), t0=float(t0), t1=None if t1 is None else float(t1))
            res.append((r.r_f, fr, bool(r.flow.get("jammed"))))
        return res

    st_rates, so_rates = rates(sweep), rates(soft)
    rows = [["stiff", r, fr.rate, fr.error, fr.mass_rate, fr.mass_error, fr.t0, fr.t1, int(j)] for r, fr, j in st_rates]
    rows += [["soft", r, fr.rate, fr.error, fr.mass_rate, fr.mass_error, fr.t0, fr.t1, int(j)] for r, fr, j in so_rates]
    _write_csv(data / "flow_rate.csv", ["springs", "r_f", "rate", "rate_err", "mass_rate", "mass_rate_err", "t0", "t1", "jammed"], rows)
    fit = None
    # Beverloo's law holds for apertures well inside the container: r_f <= BEVERLOO_MAX_RATIO R
    r_max = BEVERLOO_MAX_RATIO * radius
    flowing = [(r, fr) for r, fr, j in st_rates if not j and fr.rate > 0 and r <= r_max + 1e-9]
    wide = [r for r, fr, j in st_rates if r > r_max + 1e-9]
    if len(flowing) >= 3:
        rr = np.array([r for r, _ in flowing])
        mm = np.array([fr.mass_rate for _, fr in flowing])
        ee = np.array([max(fr.mass_error, 1e-9) for _, fr in flowing])
        try:
            fit = an.fit_beverloo(rr, mm, ee)
        except (RuntimeError, ValueError):
            fit = None
    soft_fit = None
    sflow = [(r, fr) for r, fr, j in so_rates if not j and fr.rate > 0 and r <= r_max + 1e-9]
    if len(sflow) >= 3:
        try:
            soft_fit = an.fit_beverloo(
                [r for r, _ in sflow], [fr.mass_rate for _, fr in sflow], [max(fr.mass_error, 1e-9) for _, fr in sflow]
            )
        except (RuntimeError, ValueError):
            soft_fit = None
    if st_rates:
        jam_r = [r.r_f for r in jams if r.flow.get("jammed")]
        plots.plot_flow_rate(
            figs / "flow_rate.png",
            np.array([r for r, _, _ in st_rates]),
            np.array([fr.mass_rate for _, fr, _ in st_rates]),
            np.array([fr.mass_error for _, fr, _ in st_rates]),
            None if fit is None else (fit.C, fit.w),
            soft=None if not so_rates else (
                np.array([r for r, _, _ in so_rates]),
                np.array([fr.mass_rate for _, fr, _ in so_rates]),
                np.array([fr.mass_error for _, fr, _ in so_rates]),
            ),
            jammed=jam_r,
            title="mass flow rate through the aperture (block-averaging errors)",
        )
    stiff_ranges = _beverloo_ranges(flowing) if fit is not None else []
    soft_ranges = _beverloo_ranges(sflow) if soft_fit is not None else []
    ranges_all = [("stiff", x) for x in stiff_ranges] + [("soft", x) for x in soft_ranges]
    if ranges_all:
        _write_csv(data / "beverloo_ranges.csv", ["springs", "r_f_min", "r_f_max", "n", "C", "C_err", "w", "w_err", "chi2", "dof"],
                   [[lab, lo, hi, n, f.C, f.C_err, f.w, f.w_err, f.chi2, f.dof] for lab, (lo, hi, n, f) in ranges_all])
    fit_cols = ["springs", "C", "C_err", "w", "w_err", "chi2", "dof"]
    soft_rows = [["soft", soft_fit.C, soft_fit.C_err, soft_fit.w, soft_fit.w_err, soft_fit.chi2, soft_fit.dof]] if soft_fit else []
    if fit is not None:
        summary["beverloo"] = {"C": fit.C, "C_err": fit.C_err, "w": fit.w, "w_err": fit.w_err, "chi2": fit.chi2, "dof": fit.dof}
        _write_csv(data / "beverloo_fit.csv", fit_cols,
                   [["stiff", fit.C, fit.C_err, fit.w, fit.w_err, fit.chi2, fit.dof]] + soft_rows)
        dev = (fit.w - 1.2) / fit.w_err if fit.w_err > 0 else math.inf
        verdict = "reproduced" if abs(dev) <= 2 else ("partly" if abs(fit.w - 1.2) < 0.3 else "not reproduced")
        found = (
            f"w = {_fmt(fit.w, fit.w_err)} d, C = {_fmt(fit.C, fit.C_err)} m tau^-1 d^-5/2 (chi2 = {fit.chi2:.1f} for "
            f"{fit.dof} dof; r_f = {', '.join(f'{r:g}' for r, _ in flowing)} d); {dev:+.1f} sigma from 1.2"
        )
        if soft_fit is not None:
            found += f"; soft springs: w = {_fmt(soft_fit.w, soft_fit.w_err)} d"
        if wide:
            found += (f"; r_f = {', '.join(f'{r:g}' for r in wide)} d left out of the fit (wider than"
                      f" {BEVERLOO_MAX_RATIO:g} R, where the container's wall limits the flow)")
        if len(stiff_ranges) > 1:
            found += "; " + _ranges_text(stiff_ranges)
        if len(soft_ranges) > 1:
            found += "; soft springs' " + _ranges_text(soft_ranges)
        found += "; " + _diameter_form([("stiff", fit), *([("soft", soft_fit)] if soft_fit is not None else [])])
        findings.append(Finding("Beverloo law M = C (r_f - w d)^(5/2)", "w = 1.2 (experiments: w ~ 1.5)", found, verdict))
    else:
        found = f"fewer than 3 flowing apertures ({len(flowing)} with stiff springs)"
        if soft_fit is not None:
            _write_csv(data / "beverloo_fit.csv", fit_cols, soft_rows)
            found += (f"; soft springs: w = {_fmt(soft_fit.w, soft_fit.w_err)} d, C = {_fmt(soft_fit.C, soft_fit.C_err)}"
                      f" (chi2 = {soft_fit.chi2:.1f} for {soft_fit.dof} dof; r_f = {', '.join(f'{r:g}' for r, _ in sflow)} d)")
            if len(soft_ranges) > 1:
                found += "; soft springs' " + _ranges_text(soft_ranges)
            found += "; " + _diameter_form([("soft", soft_fit)])
        findings.append(Finding("Beverloo law M = C (r_f - w d)^(5/2)", "w = 1.2", found, "not measured"))


def jamming(s: Study) -> None:
    """The flow curves, and which apertures jam and when (the jam runs and the poured packing)."""
    figs, data, sweep, jams, poured, summary, findings = s.figs, s.data, s.sweep, s.jams, s.poured, s.summary, s.findings
    curves: dict[str, tuple[FloatArray, FloatArray]] = {}
    marks: dict[str, float] = {}
    for r in [*sweep, *jams, *([poured] if poured else [])]:
        fl = r.data.get("flow")
        if fl is None:
            continue
        curves[r.key] = (fl["t_since_open"], fl["n_through"])
        if r.flow.get("jammed") and r.flow.get("jam_time") is not None:
            marks[r.key] = float(r.flow["jam_time"])
    if curves:
        plots.plot_flow_curves(figs / "flow_curves.png", curves, marks)
        rows = []
        for k, (t, n) in curves.items():
            rows += [[k, float(a), float(b)] for a, b in zip(t, n, strict=True)]
        _write_csv(data / "flow_curves.csv", ["run", "t_since_open", "n_through"], rows)
    r15 = next((r for r in sweep if abs(r.r_f - 1.5) < 1e-9), None)
    jam_txt = [_jams_at(r_f, [r for r in jams if r.r_f == r_f]) for r_f in sorted({r.r_f for r in jams}, reverse=True)]
    if poured is not None:
        fl = poured.flow
        jam_txt.append(f"the poured packing at r_f = {poured.r_f:g} d let {fl.get('n_through', 0)} grains out in"
                       f" {fl.get('duration', 0):.1f} tau" + (" (jammed)" if fl.get("jammed") else ""))
    if r15 is not None or jams:
        flows15 = r15 is not None and not r15.flow.get("jammed")
        jammed = [bool(r.flow.get("jammed")) for r in jams]
        if flows15 and jammed and all(jammed):
            verdict = "reproduced"
        elif (flows15 or r15 is None) and any(jammed):
            # (Without the r_f = 1.5 d run only the jamming half is tested; or not every packing jammed.)
            verdict = "partly"
        else:
            verdict = "not reproduced"
        head = ("r_f = 1.5 d flows steadily" if flows15 else "r_f = 1.5 d jammed" if r15 is not None else "r_f = 1.5 d not run")
        if r15 is not None and flows15:
            head += f" ({r15.flow.get('flow_rate', 0):.2f} grains/tau)"
        findings.append(Finding("Jamming below r_f = 1.5 d", "jams for r_f < 1.5 d; r_f = 1.4 d flows, then jams at t ~ 3.6 tau",
                                "; ".join([head, *jam_txt]), verdict))
    summary["jams"] = jam_txt


def _jams_at(r_f: float, runs: list[RunData]) -> str:
    """How many of the jam runs at one aperture jammed, and when, from which packing."""
    each = []
    for r in runs:
        fl = r.flow
        if fl.get("jammed"):
            each.append(f"{r.packing_name} at t = {fl['jam_time']:.2f} tau ({fl['n_through']} grains out)")
        else:
            each.append(f"{r.packing_name} still flowing after {fl.get('duration', 0):.1f} tau"
                        f" ({fl.get('n_through', 0)} grains out)")
    if len(runs) == 1:
        verb = "jammed from" if runs[0].flow.get("jammed") else "from"
        return f"r_f = {r_f:g} d {verb} {each[0]}"
    n_jam = sum(bool(r.flow.get("jammed")) for r in runs)
    return f"r_f = {r_f:g} d jammed from {n_jam} of {len(runs)} packings: " + ", ".join(each)
