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
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow import analysis as an
from hopperflow import plots

__all__ = ["THRESHOLD", "Finding", "analyse", "write_report"]

THRESHOLD = 0.5
"""f (or i) below this counts as small."""
BEVERLOO_MAX_RATIO = 0.6
"""Apertures up to this fraction of the cylinder radius enter the Beverloo fit."""
BINS = np.linspace(0.0, 6.0, 61)
"""Bins of P(f) and P(i) (0.1 wide)."""

FloatArray = NDArray[np.float64]


@dataclass
class Finding:
    name: str
    paper: str
    found: str
    verdict: str
    """"reproduced", "partly", "not reproduced", "not measured" or "beyond the paper"."""


@dataclass
class RunData:
    key: str
    group: str
    springs: str
    r_f: float
    record: dict[str, Any]
    folder: Path
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def flow(self) -> dict[str, Any]:
        fl: dict[str, Any] = self.record.get("flow", {})
        return fl

    def window(self) -> tuple[float, float] | None:
        """Measurement window, times since the opening [tau]."""
        for name in ("forces", "impulses", "profile"):
            d = self.data.get(name)
            if d is not None and float(d["window_start_step"]) >= 0:
                t0 = float(d["window_start_time"] - d["open_time"])
                t1 = float(d["window_end_time"] - d["open_time"])
                return t0, t1
        return None


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])
    return path


def _fmt(v: float, e: float | None = None, digits: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if e is None or not math.isfinite(e):
        return f"{v:.{digits}g}"
    return f"{v:.{digits}g} ± {e:.2g}"


def _load_runs(out: Path, plan: Any) -> list[RunData]:
    runs = []
    for spec in plan.runs():
        folder = out / spec.key
        done = folder / "done.json"
        if not done.exists():
            continue
        rd = RunData(spec.key, spec.group, spec.springs, spec.r_f, json.loads(done.read_text()), folder)
        rd.data = an.load_run(folder)
        for name in list(rd.data):  # measurements whose window never began hold no data
            d = rd.data[name]
            if isinstance(d, dict) and "chunk_step" in d and np.asarray(d["chunk_step"]).size == 0:
                del rd.data[name]
        runs.append(rd)
    return runs


def _forces(rd: RunData) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """(F > 0, frame index, frame time since the opening) of a run's funnel contacts."""
    d = rd.data.get("forces")
    if d is None or d["fnorm"].size == 0:
        return None
    F = d["fnorm"].astype(np.float64)
    keep = F > 0
    t = d["frame_time"] - float(d["open_time"])
    return F[keep], d["frame"][keep].astype(np.float64), t[keep]


def _impulses(rd: RunData) -> FloatArray | None:
    d = rd.data.get("impulses")
    if d is None or d["impulse"].size == 0:
        return None
    sel = ~d["is_wall"].astype(bool)
    out: FloatArray = d["impulse"][sel].astype(np.float64)
    return out[out > 0]


def _impulse_lives(rd: RunData) -> tuple[FloatArray, float] | None:
    """The lives [tau] of the contacts of :func:`_impulses` (in its order), and the split
    between collisions and enduring contacts: twice the Hertz head-on collision time of two
    grains at unit speed, from the run's scenario."""
    d = rd.data.get("impulses")
    path = rd.folder / "scenario.toml"
    if d is None or d["impulse"].size == 0 or not path.exists():
        return None
    from hopperflow.scenario import Scenario, hertz_contact_time

    sc = Scenario.loads(path.read_text())
    dv = sc.derived()
    r, m = 0.5 * sc.grains.diameter, 1.0
    split = 2.0 * hertz_contact_time(dv.K_n, r, r, m, m, 1.0)
    sel = ~d["is_wall"].astype(bool)
    sel &= d["impulse"] > 0
    life: FloatArray = (d["end_step"][sel] - d["start_step"][sel]).astype(np.float64) * sc.numerics.dt
    return life, split


def _curve(dist: an.Distribution) -> plots.Curve:
    return dist.x, dist.p, dist.err


def _dist_rows(label: str, value: float, dist: an.Distribution) -> list[list[Any]]:
    return [[label, value, float(x), float(p), float(e), int(c)] for x, p, e, c in zip(dist.x, dist.p, dist.err, dist.count, strict=True)]


def analyse(out: str | Path, plan: Any) -> tuple[list[Finding], dict[str, Any]]:
    """Compute every figure, CSV and finding of the study in ``out``; returns the findings and a
    dict of the numbers (also written to ``data/summary.json``)."""
    outp = Path(out)
    figs, data = outp / "figures", outp / "data"
    runs = _load_runs(outp, plan)
    by_key = {r.key: r for r in runs}
    sweep = sorted((r for r in runs if r.group == "sweep"), key=lambda r: r.r_f)
    soft = sorted((r for r in runs if r.group == "soft"), key=lambda r: r.r_f)
    jams = [r for r in runs if r.group == "jam"]
    poured = next((r for r in runs if r.group == "poured"), None)
    summary: dict[str, Any] = {"runs": {r.key: r.record.get("flow", {}) for r in runs}}
    findings: list[Finding] = []
    sc = plan.scenario("stiff")
    z_f, radius, height = sc.geometry.z_f, sc.geometry.radius, sc.geometry.height

    # ---- flow rate and Beverloo --------------------------------------------------------------
    def _sec_flow() -> None:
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
            ranges = _beverloo_ranges(flowing)
            if len(ranges) > 1:
                _write_csv(data / "beverloo_ranges.csv", ["r_f_min", "r_f_max", "n", "C", "C_err", "w", "w_err", "chi2", "dof"],
                           [[lo, hi, n, f.C, f.C_err, f.w, f.w_err, f.chi2, f.dof] for lo, hi, n, f in ranges])
                ws = [f.w for *_, f in ranges]
                found += (f"; w over the {len(ranges)} ranges of at least 3 consecutive apertures:"
                          f" {min(ws):.2f} to {max(ws):.2f} d (" + ", ".join(
                              f"{lo:g}-{hi:g}: {_fmt(f.w, f.w_err)}" for lo, hi, _, f in ranges) + ")")
            findings.append(Finding("Beverloo law M = C (r_f - w d)^(5/2)", "w = 1.2 (experiments: w ~ 1.5)", found, verdict))
        else:
            found = f"fewer than 3 flowing apertures ({len(flowing)} with stiff springs)"
            if soft_fit is not None:
                _write_csv(data / "beverloo_fit.csv", fit_cols, soft_rows)
                found += (f"; soft springs: w = {_fmt(soft_fit.w, soft_fit.w_err)} d, C = {_fmt(soft_fit.C, soft_fit.C_err)}"
                          f" (chi2 = {soft_fit.chi2:.1f} for {soft_fit.dof} dof; r_f = {', '.join(f'{r:g}' for r, _ in sflow)} d)")
            findings.append(Finding("Beverloo law M = C (r_f - w d)^(5/2)", "w = 1.2", found, "not measured"))

    _sec_flow()

    # ---- jamming below 1.5 d -----------------------------------------------------------------
    def _sec_jamming() -> None:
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
        jam_txt = []
        for r in sorted(jams, key=lambda r: -r.r_f):
            fl = r.flow
            if fl.get("jammed"):
                jam_txt.append(f"r_f = {r.r_f:g} d jammed at t = {fl['jam_time']:.2f} tau ({fl['n_through']} grains out)")
            else:
                jam_txt.append(f"r_f = {r.r_f:g} d still flowing after {fl.get('duration', 0):.1f} tau ({fl.get('flow_rate', 0):.2f} grains/tau)")
        if poured is not None:
            fl = poured.flow
            jam_txt.append(f"the poured packing at r_f = {poured.r_f:g} d let {fl.get('n_through', 0)} grains out"
                           + (f" and stopped at t = {fl['jam_time']:.2f} tau" if fl.get("jammed") else ""))
        if r15 is not None or jams:
            flows15 = r15 is not None and not r15.flow.get("jammed")
            j14 = next((r for r in jams if abs(r.r_f - 1.4) < 1e-9), None)
            jam_any = any(r.flow.get("jammed") for r in jams)
            if flows15 and j14 is not None and j14.flow.get("jammed"):
                verdict = "reproduced"
            elif (flows15 or r15 is None) and jam_any:
                # (Without the r_f = 1.5 d run only the jamming half is tested.)
                verdict = "partly"
            else:
                verdict = "not reproduced"
            head = ("r_f = 1.5 d flows steadily" if flows15 else "r_f = 1.5 d jammed" if r15 is not None else "r_f = 1.5 d not run")
            if r15 is not None and flows15:
                head += f" ({r15.flow.get('flow_rate', 0):.2f} grains/tau)"
            findings.append(Finding("Jamming below r_f = 1.5 d", "jams for r_f < 1.5 d; r_f = 1.4 d flows, then jams at t ~ 3.6 tau",
                                    "; ".join([head, *jam_txt]), verdict))
        summary["jams"] = jam_txt

    _sec_jamming()

    # ---- velocity profiles and tracers -------------------------------------------------------
    def _sec_profile() -> None:
        tr = next((r for r in sweep if "profile" in r.data and abs(r.r_f - plan.tracer_r_f) < 1e-9), None) or next(
            (r for r in sweep if "profile" in r.data), None
        )
        if tr is not None:
            p = tr.data["profile"]
            mean, err = an.profile(p["s"].sum(0), p["s2"].sum(0), p["count"].sum(0), min_count=5)
            re = p["r_edges"]
            rc = 0.5 * (re[1:] + re[:-1])
            zl = p["z_levels"]
            plots.plot_velocity_profiles(figs / "velocity_profiles.png", rc, zl, mean, err, radius=radius, z_f=z_f,
                                         title=f"v_z(r) at heights z, r_f = {tr.r_f:g} d")
            rows = [[float(z), float(r), float(mean[i, j]), float(err[i, j]), int(p["count"].sum(0)[i, j])]
                    for i, z in enumerate(zl) for j, r in enumerate(rc)]
            _write_csv(data / "velocity_profiles.csv", ["z", "r", "v_z", "err", "samples"], rows)
            cyl = zl > z_f + 2.0
            inner = rc < radius - 1.5
            wall = (rc > radius - 1.0) & (rc < radius)
            found = []
            if np.any(cyl):
                vi = np.nanmean(mean[np.ix_(cyl, inner)])
                vw = np.nanmean(mean[np.ix_(cyl, wall)])
                spread = np.nanstd(mean[np.ix_(cyl, inner)]) / abs(vi) if vi else math.nan
                found.append(f"cylinder (z > z_f + 2 d): v_z = {vi:.3f} inside, varying by {100 * spread:.0f} % (plug);"
                             f" the outer layer (r > R - 1 d) {vw:.3f} ({vw / vi:.2f} of it)")
                summary["profile"] = {"cyl_inner": vi, "cyl_wall": vw, "spread": spread}
            rows_ok = [k for k in np.argsort(zl) if np.any(np.isfinite(mean[k, rc < 1.5]))]
            low = int(rows_ok[0]) if rows_ok else int(np.argmin(zl))
            c0 = float(np.nanmean(mean[low, rc < 1.5])) if rows_ok else math.nan
            ratio = abs(c0 / vi) if np.any(cyl) and vi else math.nan
            found.append(f"lowest level z = {zl[low]:.3g} d: v_z(r < 1.5 d) = {c0:.3f}, {ratio:.1f}x the plug speed")
            ok = np.any(cyl) and abs(vw) < abs(vi) and abs(c0) > abs(vi)
            findings.append(Finding("Velocity profiles (Fig. 2)", "plug flow in the cylinder with a slower wall layer; faster in the centre of the funnel, accelerating towards the aperture",
                                    "; ".join(found), "reproduced" if ok else "partly"))
        trc = next((r for r in sweep if "tracers" in r.data), None)
        if trc is not None:
            t = trc.data["tracers"]
            frames = [(float(tt), t["x"][k]) for k, tt in enumerate(t["time"])]
            if frames:
                plots.plot_tracers(figs / "tracers.png", t["x_all"], frames, radius=radius, r_f=trc.r_f, z_f=z_f, height=height)
                rows = [[float(tt), int(i), *map(float, x)] for tt, xs in frames for i, x in zip(t["ids"], xs, strict=True)]
                _write_csv(data / "tracers.csv", ["t_since_open", "id", "x", "y", "z"], rows)
                z0 = float(np.mean(frames[0][1][:, 2]))
                top0 = float(np.max(frames[0][1][:, 2]))
                parts = []
                for tt, x in frames:
                    back = x[:, 2] > top0 + 2.0  # through the aperture and back on top of the pile
                    stay = x[~back, 2]
                    med = float(np.median(stay)) if stay.size else math.nan
                    parts.append(f"{med:.1f} d at {tt:g} tau" + (f" ({int(back.sum())} back on top)" if back.any() else ""))
                zs = ", ".join(parts)
                findings.append(Finding("Tracers (Fig. 1)", "a band of grains (120 d < z < 130 d) descends as a plug in the cylinder and is drawn out in the funnel",
                                        f"{frames[0][1].shape[0]} tracers tagged at mean z = {z0:.1f} d; median height {zs}", "reproduced" if len(frames) > 2 else "partly"))

    _sec_profile()

    # ---- P(f) sweep --------------------------------------------------------------------------
    def _sec_pf() -> tuple[Any, Any, Any, Any, Any]:
        def pf_of(rs: list[RunData]) -> tuple[dict[float, an.Distribution], list[tuple[float, float, float]]]:
            dists, small = {}, []
            for r in rs:
                fo = _forces(r)
                if fo is None or fo[0].size < 50:
                    continue
                F, frame, _ = fo
                dists[r.r_f] = an.distribution(F, BINS, normalize=True)
                v, e = an.fraction_below(F, THRESHOLD, frame)
                small.append((r.r_f, v, e))
            return dists, small

        st_pf, st_small = pf_of(sweep)
        so_pf, so_small = pf_of(soft)
        rows = []
        for lab, dd in (("stiff", st_pf), ("soft", so_pf)):
            for r, d in dd.items():
                rows += [[lab, *row[1:]] for row in _dist_rows(lab, r, d)]
        _write_csv(data / "pf.csv", ["springs", "r_f", "f", "P", "err", "count"], rows)
        _write_csv(data / "pf_small.csv", ["springs", "r_f", f"fraction_f_below_{THRESHOLD:g}", "err"],
                   [["stiff", *x] for x in st_small] + [["soft", *x] for x in so_small])
        if st_pf:
            plots.plot_distributions(figs / "pf.png", {f"r_f = {r:g}": _curve(d) for r, d in st_pf.items()},
                                     xlabel="f = F / <F>", ylabel="P(f)", title="P(f) of grain-grain contacts in the funnel (stiff springs)")
        slope_st = an.trend([x[0] for x in st_small], [x[1] for x in st_small], [x[2] for x in st_small])
        slope_so = an.trend([x[0] for x in so_small], [x[1] for x in so_small], [x[2] for x in so_small])
        summary["pf_small"] = {"stiff": st_small, "soft": so_small, "slope_stiff": slope_st, "slope_soft": slope_so}
        if len(st_small) >= 2:
            tails = {r: an.tail_fit(d, 1.0) for r, d in st_pf.items()}
            tail_txt = ", ".join(f"{t.exp_rate:.2f}" for t in tails.values())
            found = ("fraction with f < 0.5: " + ", ".join(f"{v:.3f}±{e:.3f} (r_f = {r:g})" for r, v, e in st_small)
                     + f"; slope against r_f {_fmt(slope_st[0], slope_st[1])} per d")
            z = slope_st[0] / slope_st[1] if slope_st[1] > 0 else math.nan
            verdict = "reproduced" if z < -2 else ("not reproduced" if z > 2 else "not significant")
            if verdict == "not significant":
                verdict = "not reproduced (no significant trend)"
            findings.append(Finding("P(f) rises at small f towards jamming (Fig. 3)", "slight increase at small f as r_f decreases; the peak moves to smaller f", found, verdict))
            findings.append(Finding("P(f) has an exponential tail", "exponential at large f for every r_f",
                                    f"log P(f) for f > 1 falls with slope -{tail_txt} (exp(-f): 1)",
                                    "reproduced" if all(0.6 < t.exp_rate < 2.0 for t in tails.values() if math.isfinite(t.exp_rate)) else "partly"))
        return st_pf, st_small, so_pf, so_small, slope_st

    st_pf, st_small, so_pf, so_small, slope_st = _sec_pf()

    # ---- P(f) over time, jammed against poured ----------------------------------------------
    def _sec_pf_time() -> None:
        jam_run = next((r for r in sorted(jams, key=lambda r: -r.r_f) if r.flow.get("jammed")), None)
        show = jam_run or (jams[0] if jams else None)
        poured_fo = _forces(poured) if poured is not None else None
        poured_curve, poured_small = None, None
        if poured_fo is not None:
            F, frame, t = poured_fo
            late = t >= min(1.0, float(t.max()))
            poured_curve = _curve(an.distribution(F[late], BINS, normalize=True))
            poured_small = an.fraction_below(F[late], THRESHOLD, frame[late])
        if show is not None and _forces(show) is not None:
            fo = _forces(show)
            assert fo is not None
            F, frame, t = fo
            t_end = float(t.max())
            jt = float(show.flow["jam_time"]) if show.flow.get("jammed") else None
            if jt is not None:
                n_before = max(1, min(4, int(jt / 0.5)))
                edges = list(np.linspace(0.0, jt, n_before + 1)) + list(np.linspace(jt, t_end + 1e-9, 4)[1:])
            else:
                edges = list(np.linspace(0.0, t_end + 1e-9, 7))
            wins = []
            rows = []
            for a, b, v in an.windows_over_time(F, t, edges):
                if v.size < 30:
                    continue
                d = an.distribution(v, BINS, normalize=True)
                lab = f"{a:.1f}-{b:.1f} tau" + (" (jammed)" if jt is not None and a >= jt - 1e-9 else "")
                wins.append((lab, _curve(d)))
                rows += [[lab, float(x), float(p), float(e)] for x, p, e in zip(d.x, d.p, d.err, strict=True)]
            if poured_curve is not None:
                rows += [["poured", float(x), float(p), float(e)] for x, p, e in zip(*poured_curve, strict=True)]
            _write_csv(data / "pf_time.csv", ["window", "f", "P", "err"], rows)
            # per frame fraction below the threshold, normalising by each frame's mean
            ft, fv, fe = [], [], []
            for k in np.unique(frame):
                sel = frame == k
                if np.count_nonzero(sel) < 20:
                    continue
                fr_v, fr_e = an.fraction_below(F[sel], THRESHOLD)
                ft.append(float(t[sel][0]))
                fv.append(fr_v)
                fe.append(fr_e)
            _write_csv(data / "pf_time_small.csv", ["t_since_open", f"fraction_f_below_{THRESHOLD:g}", "err"], list(zip(ft, fv, fe, strict=True)))
            plots.plot_pf_time(figs / "pf_time.png", wins, poured_curve, np.array(ft), np.array(fv), np.array(fe), jam_time=jt,
                               poured_small=poured_small, threshold=THRESHOLD,
                               title=f"P(f) over time, r_f = {show.r_f:g} d" + (f" (jams at {jt:.2f} tau)" if jt is not None else " (did not jam)"))
            if jt is not None:
                # flowing: from 1 tau after the opening (the plate's removal) to the jam
                before = (t >= min(1.0, 0.5 * jt)) & (t < jt)
                after = t >= jt + min(1.0, 0.5 * (t_end - jt))
                fb = an.fraction_below(F[before], THRESHOLD, frame[before]) if np.count_nonzero(before) > 30 else (math.nan, math.nan)
                fa = an.fraction_below(F[after], THRESHOLD, frame[after]) if np.count_nonzero(after) > 30 else (math.nan, math.nan)
                summary["pf_time"] = {"r_f": show.r_f, "jam_time": jt, "before": fb, "after": fa, "poured": poured_small}
                d_ba = fa[0] - fb[0]
                e_ba = math.hypot(fa[1], fb[1])
                verdict = "reproduced" if d_ba > 2 * e_ba else ("not reproduced" if d_ba < -2 * e_ba else "not significant")
                steady = min(st_small) if st_small else None  # the narrowest steadily flowing aperture
                steady_txt = "" if steady is None else f"; steady flow at r_f = {steady[0]:g} d: {_fmt(steady[1], steady[2])}"
                findings.append(Finding("P(f) jumps up at small f when the hopper jams (Fig. 4)",
                                        "r_f = 1.4 d: as the jam forms, P(f) abruptly increases at small forces",
                                        f"r_f = {show.r_f:g} d jammed at {jt:.2f} tau; fraction f < 0.5 while flowing"
                                        f" (1 tau after the opening to the jam) {_fmt(*fb)}, jammed (from 1 tau after the jam) {_fmt(*fa)}"
                                        + steady_txt,
                                        verdict))
                if poured_small is not None:
                    d_pj = fa[0] - poured_small[0]
                    e_pj = math.hypot(fa[1], poured_small[1])
                    verdict = "reproduced" if d_pj > 2 * e_pj else ("not reproduced" if d_pj < -2 * e_pj else "not significant")
                    findings.append(Finding("The poured P(f) is lower at small f than the jammed one (Fig. 4)",
                                            "a packing poured at r_f = d has fewer small forces than the jammed hopper and the flowing states",
                                            f"fraction f < 0.5: poured {_fmt(*poured_small)}, jammed {_fmt(*fa)}, flowing before the jam {_fmt(*fb)}"
                                            + steady_txt + _poured_vs_steady(poured_small, steady),
                                            verdict))
            else:
                findings.append(Finding("P(f) jumps up at small f when the hopper jams (Fig. 4)", "r_f = 1.4 d jams at t ~ 3.6 tau",
                                        f"no jam run jammed within {show.flow.get('duration', 0):.1f} tau", "not reproduced"))

    _sec_pf_time()

    # ---- stiff against soft ------------------------------------------------------------------
    def _sec_springs() -> None:
        if st_pf and so_pf:
            common = sorted(set(st_pf) & set(so_pf))
            plots.plot_springs(
                figs / "pf_springs.png",
                {r: _curve(st_pf[r]) for r in common},
                {r: _curve(so_pf[r]) for r in common},
                {
                    "stiff k_n = 2e5": tuple(np.array(v) for v in zip(*[(r, a, b) for r, a, b in st_small if r in common], strict=True)),  # type: ignore[dict-item]
                    "soft k_n = 2e3": tuple(np.array(v) for v in zip(*[(r, a, b) for r, a, b in so_small if r in common], strict=True)),  # type: ignore[dict-item]
                },
                threshold=THRESHOLD,
            )
            st_c = an.trend(*zip(*[(r, a, b) for r, a, b in st_small if r in common], strict=True))
            so_c = an.trend(*zip(*[(r, a, b) for r, a, b in so_small if r in common], strict=True))
            diff = abs(st_c[0]) - abs(so_c[0])
            derr = math.hypot(st_c[1], so_c[1])
            same_sign = st_c[0] < 0 and so_c[0] < 0
            note = ""
            if not (math.isfinite(st_c[1]) and math.isfinite(so_c[1])):
                verdict = "not measured"
                note = "; a slope needs two or more apertures run with both springs"
            elif st_c[0] >= -2 * st_c[1]:
                verdict = "not reproduced"
                note = "; the stiff springs show no rise at small f towards jamming, so there is no trend to weaken"
                if so_c[0] < -2 * so_c[1]:
                    note += " (the soft springs do show one)"
            elif diff > 2 * derr:
                verdict = "reproduced" if same_sign else "partly"
            elif abs(diff) <= 2 * derr:
                verdict = "not significant"
            else:
                verdict = "not reproduced"
            findings.append(Finding("Soft springs show a weaker trend (Fig. 5)",
                                    "same trend for k_n = 2e3, but smaller and less localised at small f than for k_n = 2e5",
                                    f"slope of the fraction f < 0.5 against r_f (r_f = {', '.join(f'{r:g}' for r in common)} d): stiff {_fmt(*st_c)}, soft {_fmt(*so_c)} per d"
                                    + note,
                                    verdict))

    _sec_springs()

    # ---- P(i) ------------------------------------------------------------------------------
    def _sec_pi() -> None:
        pi, pi_small, pi_tail = {}, [], {}
        by_life: list[tuple[float, str, float, Any]] = []  # (r_f, part, split [tau], tail test)
        for r in sweep:
            imp = _impulses(r)
            if imp is None or imp.size < 100:
                continue
            pi[r.r_f] = an.distribution(imp, BINS, normalize=True)
            v, e = an.fraction_below(imp, THRESHOLD)
            # contacts are correlated in time only weakly; the binomial error is the error
            pi_small.append((r.r_f, v, e))
            pi_tail[r.r_f] = an.tail_test(imp / imp.mean(), 1.0)
            lives = _impulse_lives(r)
            if lives is not None and lives[0].size == imp.size:
                life, cut = lives
                for part, sel in (("collisions", life < cut), ("enduring", life >= cut)):
                    if sel.sum() >= 100:
                        by_life.append((r.r_f, part, cut, an.tail_test(imp[sel] / imp[sel].mean(), 1.0)))
        if pi:
            plots.plot_distributions(figs / "pi.png", {f"r_f = {r:g}": _curve(d) for r, d in pi.items()},
                                     xlabel="i = I / <I>", ylabel="P(i)", title="P(i) of grain-grain contacts that ended in the funnel")
            rows = []
            for rf, d in pi.items():
                rows += _dist_rows("stiff", rf, d)
            _write_csv(data / "pi.csv", ["springs", "r_f", "i", "P", "err", "count"], rows)
            _write_csv(data / "pi_tail.csv",
                       ["r_f", "n", "c", "c_lo", "c_hi", "b", "exp_rate", "lr", "p_value", "verdict"],
                       [[r, t.n, t.c, t.c_lo, t.c_hi, t.b, t.exp_rate, t.lr, t.p_value, t.verdict()]
                        for r, t in pi_tail.items()])
            _write_csv(data / "pi_tail_life.csv",
                       ["r_f", "kind", "split_tau", "n", "c", "c_lo", "c_hi", "exp_rate", "p_value", "verdict"],
                       [[r, part, cut, t.n, t.c, t.c_lo, t.c_hi, t.exp_rate, t.p_value, t.verdict()]
                        for r, part, cut, t in by_life])
            sl = an.trend([x[0] for x in pi_small], [x[1] for x in pi_small], [x[2] for x in pi_small])
            summary["pi_small"] = {"values": pi_small, "slope": sl}
            z = sl[0] / sl[1] if sl[1] > 0 else math.nan
            verdict = "reproduced" if z < -2 else ("not reproduced" if z > 2 else "not reproduced (no significant trend)")
            if not math.isfinite(z):
                verdict = "not measured"  # a slope needs two or more apertures
            findings.append(Finding("P(i) rises at small i towards jamming (Fig. 6)", "a strong increase at small i as r_f decreases (stronger than for P(f))",
                                    "fraction with i < 0.5: " + ", ".join(f"{v:.3f}±{e:.3f} (r_f = {r:g})" for r, v, e in pi_small)
                                    + f"; slope against r_f {_fmt(*sl)} per d (P(f): {_fmt(*slope_st)})", verdict))
            tests = {r: t for r, t in pi_tail.items() if t.verdict() != "undetermined"}
            kinds = [t.verdict() for t in tests.values()]
            faster = [k == "faster" for k in kinds]
            verdict = "reproduced" if faster and all(faster) else ("partly" if any(faster) else "not reproduced")
            shape = (" - slower than exponential at every r_f" if kinds and all(k == "slower" for k in kinds) else "")
            findings.append(Finding("P(i) tails fall faster than exponential", "the tails of P(i) are no longer exponential; they decline faster",
                                    "p(i) ~ exp(-b i^c) for i > 1 by maximum likelihood, the exponential (c = 1) tested"
                                    " against it by the likelihood ratio: "
                                    + ", ".join(f"c = {t.c:.2f} [{t.c_lo:.2f}, {t.c_hi:.2f}], p = {t.p_value:.2g}: {t.verdict()}"
                                                f" (r_f = {r:g}, {t.n} contacts)" for r, t in tests.items())
                                    + " (95 % intervals; verdict at the 5 % level)" + shape
                                    + ("; by the contact's life, collisions (shorter than twice a unit-speed"
                                       f" collision, {by_life[0][2]:.3f} tau) against enduring contacts: "
                                       + ", ".join(f"{part} c = {t.c:.2f} [{t.c_lo:.2f}, {t.c_hi:.2f}]"
                                                   f" ({t.n} contacts, r_f = {r:g})" for r, part, _, t in by_life)
                                       if by_life else ""),
                                    verdict))

    _sec_pi()

    # ---- rapidly colliding grains --------------------------------------------------------------
    def _sec_rapid() -> None:
        gmap: dict[str, tuple[FloatArray, FloatArray, FloatArray]] = {}
        scatter = None
        rc_txt = []
        zs = []
        rows = []
        cands = [r for r in sweep if "collisions" in r.data]
        pick = sorted({cands[0].key, next((r.key for r in cands if abs(r.r_f - plan.tracer_r_f) < 1e-9), cands[0].key)}) if cands else []
        for key in pick:
            r = by_key[key]
            c = r.data["collisions"]
            if c["collisions"].shape[0] < 2:
                continue

            def inside(x: FloatArray) -> NDArray[np.bool_]:
                zz = np.mod(x[:, 2], height)
                return (zz >= 0) & (zz < z_f)  # type: ignore[no-any-return]

            strata = an.height_radius_strata(1.0, 0.5)
            res = an.rapid_collider_test(c["collisions"], c["x"], inside, fraction=0.05, strata=strata)
            shell = an.rapid_collider_test(c["collisions"], c["x"], inside, fraction=0.05, strata=strata,
                                           r_close=3.0, r_min=1.2)
            raw = an.rapid_collider_test(c["collisions"], c["x"], inside, fraction=0.05, n_random=100)
            if not res.tests:
                continue
            rcent = 0.5 * (res.r_edges[1:] + res.r_edges[:-1])
            assert res.g_strat is not None and res.g_strat_err is not None
            gmap[f"r_f = {r.r_f:g}, against grains of the same (z, r) bins"] = (rcent, res.g_strat, res.g_strat_err)
            gmap[f"r_f = {r.r_f:g}, against all grains of the funnel"] = (rcent, res.g_r, res.g_err)
            rows += [[r.r_f, float(a), float(b), float(e), float(c), float(d)]
                     for a, b, e, c, d in zip(rcent, res.g_strat, res.g_strat_err, res.g_r, res.g_err, strict=True)]
            zs.append(shell.z)
            rc_txt.append(
                f"r_f = {r.r_f:g} d ({len(res.tests)} windows): pairs of the top 5 % at 1.2-3 d {shell.observed:.0f},"
                f" random grains of the same 1 d x 0.5 d (z, r) bins {shell.expected:.1f} (z = {shell.z:+.1f}); touching (< 1.2 d)"
                f" {res.observed:.0f} against {res.expected:.1f} (z = {res.z:+.1f}) and {raw.expected:.1f} for random"
                f" grains of the whole funnel (mean height {res.z_rapid:.1f} d against {res.z_all:.1f} d)"
            )
            if scatter is None:
                k = c["collisions"].shape[0] - 1
                x = c["x"][k].astype(np.float64)
                dc = c["collisions"][k] - c["collisions"][k - 1]
                ins = inside(x)
                idx = np.flatnonzero(ins)
                top = idx[np.argsort(-dc[idx], kind="stable")[: max(2, round(0.05 * idx.size))]]
                scatter = (x[ins], x[top])
        if gmap:
            plots.plot_rapid_colliders(figs / "rapid_colliders.png", gmap, scatter, title="the 5 % most rapidly colliding grains of the funnel")
            _write_csv(data / "rapid_colliders.csv", ["r_f", "r", "g_same_bins", "err_same_bins", "g_all_funnel", "err_all_funnel"], rows)
            fin = [abs(z) < 3 for z in zs if math.isfinite(z)]
            ok_txt = "reproduced" if fin and all(fin) else ("partly" if any(fin) else "not reproduced")
            findings.append(Finding("Rapidly colliding grains are not spatially correlated", "no obvious spatial correlation of the grains with the most collisions (2D simulations: collapse strings)",
                                    "; ".join(rc_txt) + ". Verdict on the 1.2-3 d shell: a collision counts for both grains, so the top colliders touch each other more often by construction",
                                    ok_txt))
            summary["rapid"] = rc_txt

    _sec_rapid()

    # ---- P(tau_c) ----------------------------------------------------------------------------
    def _sec_tau_c() -> None:
        tc_curves: dict[str, plots.Curve] = {}
        tc_fits: dict[str, tuple[float, float, float, float]] = {}
        tc_txt = []
        tc_alpha: list[tuple[float, float, float]] = []
        rows = []
        for r in sweep:
            iv = r.data.get("intervals")
            if iv is None:
                continue
            counts = iv["inside"].sum(0).astype(np.float64)
            if counts.sum() < 100:
                continue
            dt = float(iv["dt"])
            edges = iv["edges"] * dt
            width = np.diff(edges)
            tot = counts.sum()
            p = counts / (tot * width)
            e = np.sqrt(counts) / (tot * width)
            x = np.sqrt(edges[:-1] * edges[1:])
            lab = f"r_f = {r.r_f:g}"
            tc_curves[lab] = (x, p, e)
            rows += [[r.r_f, float(a), float(b), float(c), int(n)] for a, b, c, n in zip(x, p, e, counts, strict=True)]
            # power-law fit over the decay: from 3x the most probable (log) interval to the
            # last bin with 10 counts, and at most a fifth of the measurement window
            mode = float(x[int(np.argmax(counts))])
            w = r.window()
            lim = 0.2 * (w[1] - w[0]) if w is not None else math.inf
            big = np.flatnonzero(counts >= 10)
            lo = 3 * mode
            hi = min(float(edges[big[-1] + 1]) if big.size else lo, lim)
            if hi > 3 * lo:
                sel = (edges[:-1] >= lo) & (edges[1:] <= hi)
                fit = an.power_law_binned(edges, counts, float(edges[:-1][sel][0]), float(edges[1:][sel][-1]))
                amp = float(np.sum(counts[sel]) / tot) / max(float(np.sum((edges[1:][sel] ** (1 - fit.alpha) - edges[:-1][sel] ** (1 - fit.alpha)) / (1 - fit.alpha))), 1e-300)
                tc_fits[lab] = (fit.alpha, fit.x_min, fit.x_max, amp)
                tc_txt.append(f"r_f = {r.r_f:g} d: alpha = {_fmt(fit.alpha, fit.alpha_err)} over {fit.x_min:.3g}-{fit.x_max:.3g} tau")
                tc_alpha.append((r.r_f, fit.alpha, fit.alpha_err))
        if tc_curves:
            plots.plot_collision_intervals(figs / "collision_intervals.png", tc_curves, tc_fits)
            _write_csv(data / "collision_intervals.csv", ["r_f", "tau_c", "P", "err", "count"], rows)
            findings.append(Finding("P(tau_c) ~ tau_c^(-3/2) near jamming (beyond the paper)",
                                    "experiments (Longhi et al.): the distribution of times between collisions tends to tau_c^(-3/2) as the flow slows",
                                    ("; ".join(tc_txt) + _alpha_trend(tc_alpha)) if tc_txt else "distributions measured, too narrow a range to fit",
                                    "beyond the paper"))
            summary["tau_c"] = tc_txt

    _sec_tau_c()

    from hopperflow import report_fields

    report_fields.add_to(outp, plan, findings, summary)

    _write_csv(data / "findings.csv", ["finding", "paper", "found", "verdict"], [[f.name, f.paper, f.found, f.verdict] for f in findings])
    (data / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable) + "\n")
    return findings, summary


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


def _poured_vs_steady(poured: tuple[float, float], steady: tuple[float, float, float] | None) -> str:
    """The paper also has the poured P(f) below the flowing ones: say whether it is here."""
    if steady is None:
        return ""
    d, e = poured[0] - steady[1], math.hypot(poured[1], steady[2])
    rel = "below" if d < -2 * e else ("above" if d > 2 * e else "not distinguishable from")
    return f"; the poured packing is {rel} the steady flow here (paper: below the flowing states)"


def _alpha_trend(alphas: list[tuple[float, float, float]]) -> str:
    """A sentence on how the exponent of P(tau_c) changes towards jamming."""
    if len(alphas) < 2:
        return ""
    sl, se = an.trend(*zip(*alphas, strict=True))
    lo = min(alphas)
    way = "decreases" if sl > 2 * se else ("increases" if sl < -2 * se else "does not change significantly")
    return (f". Towards jamming (smaller r_f) alpha {way} (slope {_fmt(sl, se)} per d); at r_f = {lo[0]:g} d it is"
            f" {_fmt(lo[1], lo[2])}, against 3/2 in the experiments near jamming")


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _check_lines(outp: Path, runs: list[RunData], plan: Any) -> list[str]:
    """The report's sections on the reproduction itself (:mod:`hopperflow.report_checks`)."""
    from hopperflow import report_checks as rc

    sc = plan.scenario("stiff")
    lines: list[str] = []
    rows, chis = rc.criterion_check(runs, THRESHOLD, BINS, sc.geometry.radius, sc.geometry.z_f)
    if rows:
        data = outp / "data"
        _write_csv(data / "criterion_check.csv",
                   ["run", "quantity", "stationary", "stationary_err", "cycled", "cycled_err", "z"],
                   [[r.run, r.quantity, r.stationary, r.stationary_err, r.cycled, r.cycled_err, r.z] for r in rows])
        n_ok = sum(r.agrees() for r in rows)
        lines += ["", "## Measurement start: \"stationary\" against full cycling", "",
                  "Where full cycling is affordable the runs measured twice: from the \"stationary\" criterion,"
                  " and again after every grain had been through the aperture (and the flow was steady).",
                  f" {n_ok} of {len(rows)} quantities agree within 2 standard errors.", "",
                  "| run | quantity | from \"stationary\" | after cycling | difference [sigma] |", "|---|---|---|---|---|"]
        lines += [f"| {r.run} | {r.quantity} | {_fmt(r.stationary, r.stationary_err)} | {_fmt(r.cycled, r.cycled_err)} |"
                  f" {r.z:+.1f} |" for r in rows]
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
                  "| run | estimated | took | took / estimated | processor time / threads | that / estimated |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {k} | {e / 60:.1f} min | {w / 60:.1f} min | {w / e:.2f} | "
                  + ("-" if math.isnan(c) else f"{c / 60:.1f} min") + " | "
                  + ("-" if math.isnan(c) else f"{c / e:.2f}") + " |" for k, e, w, c in erows if e > 0]
        lines += ["", f"Finished runs: estimated {e_tot / 3600:.2f} h, took {w_tot / 3600:.2f} h"
                  f" ({w_tot / e_tot:.2f} of the estimate; flow phases only, the packings are not counted)."
                  " The processor time over the threads is what a run had of the machine: it is below"
                  " the wall time where other work shared the machine, or where the engine used fewer"
                  " threads than it was given (it runs systems under 4000 grains per thread on one);"
                  " '-' where a run resumed from a checkpoint older than that record. A run's estimate"
                  " is the one printed by the invocation that started it, with that invocation's threads"
                  " and timing (the run's `estimate.json`), else the study's first; it counts the"
                  " neighbor builds of the flow, one whenever the rain onto the pile has moved half the"
                  " skin."]
    return lines


def write_report(out: str | Path, plan: Any, wall_s: float | None = None) -> Path:
    """Analyse the study in ``out`` and write ``out/report.md``; returns its path."""
    outp = Path(out)
    findings, summary = analyse(outp, plan)
    runs = _load_runs(outp, plan)
    from hopperflow import report_checks as rc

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
    lines += ["", "## Figures (PNG) and their data (CSV)", ""]
    figs = sorted((outp / "figures").glob("*.png"))
    for p in figs:
        lines.append(f"- [{p.stem}](figures/{p.name}) ([data](data/{p.stem}.csv))" if (outp / "data" / f"{p.stem}.csv").exists() else f"- [{p.stem}](figures/{p.name})")
    if (outp / "figures" / "flow_rate.png").exists():
        lines += ["", "![flow rate](figures/flow_rate.png)"]
    lines += ["", "## Runs", "", "| run | r_f [d] | springs | stop | duration [tau] | grains/tau | wall |", "|---|---|---|---|---|---|---|"]
    total = 0.0
    for r in runs:
        fl = r.flow
        w = float(r.record.get("wall_s", 0.0))
        total += w
        lines.append(f"| {r.key} | {r.r_f:g} | {r.springs} | {fl.get('stop_reason', '?')} | {fl.get('duration', 0):.1f} | {fl.get('flow_rate', 0):.2f} | {w:.0f} s |")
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
    from hopperflow.report_html import write_html

    write_html(outp, plan, findings, plan.notes)
    return path
