"""The report's funnel sections: velocity profiles and tracers, P(f) over apertures and over
time, soft against stiff springs."""

from __future__ import annotations

import math

import numpy as np

from hopperflow import analysis as an
from hopperflow import plots
from hopperflow.analysis.tracers import MIN_GRAINS, PLUG_SPREAD
from hopperflow.report.study import (
    BINS,
    THRESHOLD,
    Finding,
    FloatArray,
    ForceResults,
    RunData,
    Study,
    _curve,
    _dist_rows,
    _fmt,
    _forces,
    _write_csv,
    tracer_folder,
)


def _poured_vs_steady(poured: tuple[float, float], steady: tuple[float, float, float] | None) -> str:
    """The paper also has the poured P(f) below the flowing ones: say whether it is here."""
    if steady is None:
        return ""
    d, e = poured[0] - steady[1], math.hypot(poured[1], steady[2])
    rel = "below" if d < -2 * e else ("above" if d > 2 * e else "not distinguishable from")
    return f"; the poured packing is {rel} the steady flow here (paper: below the flowing states)"



def profiles(s: Study) -> None:
    """The vertical velocity profiles in height bands, and the tracers' descent."""
    plan, figs, data, sweep, summary, findings, z_f, radius, height = s.plan, s.figs, s.data, s.sweep, s.summary, s.findings, s.z_f, s.radius, s.height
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
    folder = tracer_folder(s.outp, plan)
    trc = next((r for r in s.runs if r.folder == folder and "tracers" in r.data), None)
    if trc is not None:
        t = trc.data["tracers"]
        frames = [(float(tt), t["x"][k]) for k, tt in enumerate(t["time"])]
        if frames:
            plots.plot_tracers(figs / "tracers.png", t["x_all"], frames, radius=radius, r_f=trc.r_f, z_f=z_f, height=height)
            rows = [[float(tt), int(i), *map(float, x)] for tt, xs in frames for i, x in zip(t["ids"], xs, strict=True)]
            _write_csv(data / "tracers.csv", ["t_since_open", "id", "x", "y", "z"], rows)
            band = an.band_descent(frames, radius=radius, r_f=trc.r_f, z_f=z_f)
            _write_csv(data / "tracers_band.csv",
                       ["t_since_open", "n_through", "n_cylinder", "n_funnel", "median_z", "descent",
                        "descent_spread", "wall_ratio", "funnel_rise", "funnel_rise_err"],
                       [[f.time, f.n_through, f.n_cylinder, f.n_funnel, f.median_z, f.descent, f.descent_spread,
                         f.wall_ratio, f.funnel_rise, f.funnel_rise_err] for f in band.frames])
            summary["tracers"] = {"thickness": band.thickness, "plug": band.plug, "drawn_out": band.drawn_out,
                                  "frames": [vars(f) for f in band.frames]}
            findings.append(Finding("Tracers (Fig. 1)", "a band of grains (120 d < z < 130 d) descends as a plug in the cylinder and is drawn out in the funnel",
                                    _band_found(band, frames[0][1]), _band_verdict(band)))


def _band_verdict(band: an.BandDescent) -> str:
    if band.plug is False or band.drawn_out is False:
        return "not reproduced"
    return "reproduced" if band.plug and band.drawn_out else "partly"


def _band_found(band: an.BandDescent, x0: FloatArray) -> str:
    """What the band did, frame by frame, in words."""
    parts = [f"{x0.shape[0]} tracers tagged at mean z = {float(np.mean(x0[:, 2])):.1f} d (10-90 % thickness {band.thickness:.1f} d)"]
    for f in band.frames[1:]:
        bits = [f"median z {f.median_z:.1f} d"]
        if f.n_funnel:
            bits.append(f"{f.n_cylinder} in the cylinder, {f.n_funnel} in the funnel")
        if math.isfinite(f.descent):
            bits.append(f"the cylinder's interior down {f.descent:.1f} d with an interquartile spread of {f.descent_spread:.2f} d"
                        f" ({100 * f.descent_spread / f.descent:.1f} %)" if f.descent > 0 else f"the cylinder's interior down {f.descent:.1f} d")
        if math.isfinite(f.wall_ratio):
            bits.append(f"the wall layer at {f.wall_ratio:.2f} of it")
        if math.isfinite(f.funnel_rise):
            bits.append(f"in the funnel the band rises {f.funnel_rise:.1f} ± {f.funnel_rise_err:.1f} d from the axis to the cone")
        if f.n_through:
            bits.append(f"{f.n_through} through the aperture")
        parts.append(f"at {f.time:g} tau: " + ", ".join(bits))
    pct = f"{100 * PLUG_SPREAD:g} %"
    plug = {True: f"a plug in the cylinder (spread under {pct} of the descent)", False: f"no plug in the cylinder (spread over {pct} of the descent)",
            None: "not yet far enough down the cylinder to tell a plug"}[band.plug]
    drawn = {True: "drawn out in the funnel (a rise larger than its thickness by over 2 sigma)",
             False: "not drawn out in the funnel (a rise short of its thickness by over 2 sigma)",
             None: _band_undecided(band)}[band.drawn_out]
    return "; ".join(parts) + f". The band: {plug}; {drawn}"


def _band_undecided(band: an.BandDescent) -> str:
    """Why the band's frames cannot tell whether it is drawn out in the funnel."""
    if any(math.isfinite(f.funnel_rise) for f in band.frames):
        return "its rise in the funnel too uncertain to tell whether it is drawn out"
    if not any(f.n_funnel for f in band.frames):
        return "not yet in the funnel"
    last = band.frames[-1]
    n = last.n_through + last.n_cylinder + last.n_funnel
    return (f"no frame holds {MIN_GRAINS} of its interior grains in the funnel, so whether it is drawn out there"
            f" is not measured (at {last.time:g} tau {last.n_through} of its {n} grains had been through the aperture)")


def force_distribution(s: Study) -> ForceResults:
    """P(f) over the apertures of each springs: the weight at small f, its trend, the tail."""
    figs, data, sweep, soft, summary, findings = s.figs, s.data, s.sweep, s.soft, s.summary, s.findings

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
    return ForceResults(st_pf, st_small, so_pf, so_small, slope_st)


def forces_over_time(s: Study) -> None:
    """P(f) over time in a jam run, against the poured packing and the steady flow."""
    figs, data, jams, poured, summary, findings = s.figs, s.data, s.jams, s.poured, s.summary, s.findings
    assert s.pf is not None
    st_small = s.pf.st_small
    # the forces of each jam run, once (a run known by its record only has none to show)
    measured = {r.key: fo for r in jams if (fo := _forces(r)) is not None}
    jams = [r for r in jams if r.key in measured] or jams
    jam_run = next((r for r in sorted(jams, key=lambda r: -r.r_f) if r.flow.get("jammed")), None)
    show = jam_run or (jams[0] if jams else None)
    poured_fo = _forces(poured) if poured is not None else None
    poured_curve, poured_small = None, None
    if poured_fo is not None:
        F, frame, t = poured_fo
        late = t >= min(1.0, float(t.max()))
        poured_curve = _curve(an.distribution(F[late], BINS, normalize=True))
        poured_small = an.fraction_below(F[late], THRESHOLD, frame[late])
    if show is not None and show.key in measured:
        F, frame, t = measured[show.key]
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
            each = [(r, w) for r in jams if r.key in measured and (w := _jam_fractions(r, measured[r.key])) is not None]
            _write_csv(data / "pf_jam_runs.csv",
                       ["run", "packing", "r_f", "jam_time", "flowing", "flowing_err", "jammed", "jammed_err"],
                       [[r.key, r.packing_name, r.r_f, w[0], *w[1], *w[2]] for r, w in each])
            fb = _pooled([w[1] for _, w in each])
            fa = _pooled([w[2] for _, w in each])
            d_ba = _pooled([(w[2][0] - w[1][0], math.hypot(w[2][1], w[1][1])) for _, w in each])
            summary["pf_time"] = {"r_f": show.r_f, "jam_time": jt, "before": fb, "after": fa, "poured": poured_small,
                                  "runs": {r.key: {"jam_time": w[0], "before": w[1], "after": w[2]} for r, w in each}}
            verdict = "reproduced" if d_ba[0] > 2 * d_ba[1] else ("not reproduced" if d_ba[0] < -2 * d_ba[1] else "not significant")
            steady = min(st_small) if st_small else None  # the narrowest steadily flowing aperture
            steady_txt = "" if steady is None else f"; steady flow at r_f = {steady[0]:g} d: {_fmt(steady[1], steady[2])}"
            per_run = "; ".join(f"{r.packing_name} (jammed at {w[0]:.2f} tau): {_fmt(*w[1])} flowing, {_fmt(*w[2])} jammed"
                                for r, w in each)
            pooled = ""
            if len(each) > 1:
                pooled = (f"; over the {len(each)} jams (weighted by their errors) {_fmt(*fb)} flowing, {_fmt(*fa)} jammed,"
                          f" a change of {_fmt(*d_ba)}")
            findings.append(Finding("P(f) jumps up at small f when the hopper jams (Fig. 4)",
                                    "r_f = 1.4 d: as the jam forms, P(f) abruptly increases at small forces",
                                    f"r_f = {show.r_f:g} d, fraction f < 0.5 while flowing (1 tau after the opening to the jam)"
                                    f" and jammed (from 1 tau after the jam): {per_run}{pooled}" + steady_txt,
                                    verdict))
            if poured_small is not None:
                d_pj = fa[0] - poured_small[0]
                e_pj = math.hypot(fa[1], poured_small[1])
                verdict = "reproduced" if d_pj > 2 * e_pj else ("not reproduced" if d_pj < -2 * e_pj else "not significant")
                jam_what = "jammed" if len(each) == 1 else f"jammed ({len(each)} jams)"
                findings.append(Finding("The poured P(f) is lower at small f than the jammed one (Fig. 4)",
                                        "a packing poured at r_f = d has fewer small forces than the jammed hopper and the flowing states",
                                        f"fraction f < 0.5: poured {_fmt(*poured_small)}, {jam_what} {_fmt(*fa)}, flowing before the jam {_fmt(*fb)}"
                                        + steady_txt + _poured_vs_steady(poured_small, steady),
                                        verdict))
        else:
            findings.append(Finding("P(f) jumps up at small f when the hopper jams (Fig. 4)", "r_f = 1.4 d jams at t ~ 3.6 tau",
                                    f"no jam run jammed within {show.flow.get('duration', 0):.1f} tau", "not reproduced"))


def soft_against_stiff(s: Study) -> None:
    """P(f) with soft against stiff springs at the apertures both ran."""
    figs, findings = s.figs, s.findings
    assert s.pf is not None
    st_pf, st_small, so_pf, so_small = s.pf.st_pf, s.pf.st_small, s.pf.so_pf, s.pf.so_small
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
        elif st_c[0] > 2 * st_c[1]:
            verdict = "not reproduced"
            note = "; the stiff springs' small forces fall towards jamming, the opposite of the paper's trend"
            if so_c[0] < -2 * so_c[1]:
                note += " (the soft springs' rise)"
        elif st_c[0] >= -2 * st_c[1]:
            verdict = "not significant"
            note = ("; the stiff springs' rise at small f towards jamming is within two standard errors of none,"
                    " so a weaker one cannot be told from it")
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


def _jam_fractions(
    rd: RunData, fo: tuple[FloatArray, FloatArray, FloatArray]
) -> tuple[float, tuple[float, float], tuple[float, float]] | None:
    """(jam time, fraction f < THRESHOLD while flowing, the same jammed) of a jam run that jammed,
    from its forces ``fo`` (:func:`_forces`): flowing from 1 tau after the opening (the plate's
    removal) to the jam, jammed from 1 tau after it (NaN for a window of 30 contacts or fewer);
    ``None`` if it did not jam."""
    if not rd.flow.get("jammed"):
        return None
    F, frame, t = fo
    jt, t_end = float(rd.flow["jam_time"]), float(t.max())
    before = (t >= min(1.0, 0.5 * jt)) & (t < jt)
    after = t >= jt + min(1.0, 0.5 * (t_end - jt))
    nan = (math.nan, math.nan)
    fb = an.fraction_below(F[before], THRESHOLD, frame[before]) if np.count_nonzero(before) > 30 else nan
    fa = an.fraction_below(F[after], THRESHOLD, frame[after]) if np.count_nonzero(after) > 30 else nan
    return jt, fb, fa


def _pooled(values: list[tuple[float, float]]) -> tuple[float, float]:
    """Inverse-variance weighted mean of (value, error) pairs and its error; a lone pair as it is."""
    ok = [(v, e) for v, e in values if math.isfinite(v) and math.isfinite(e) and e > 0]
    if not ok:
        return values[0] if len(values) == 1 else (math.nan, math.nan)
    w = np.array([1.0 / e**2 for _, e in ok])
    v = np.array([v for v, _ in ok])
    return float((w * v).sum() / w.sum()), float(1.0 / math.sqrt(w.sum()))
