"""The report's contact sections: P(i), the rapid colliders and the intervals between
collisions."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow import analysis as an
from hopperflow import plots
from hopperflow.report.study import (
    BINS,
    THRESHOLD,
    Finding,
    FloatArray,
    Study,
    _curve,
    _dist_rows,
    _fmt,
    _impulse_lives,
    _impulses,
    _write_csv,
)


def _alpha_trend(alphas: list[tuple[float, float, float]]) -> str:
    """A sentence on how the exponent of P(tau_c) changes towards jamming."""
    if len(alphas) < 2:
        return ""
    sl, se = an.trend(*zip(*alphas, strict=True))
    lo = min(alphas)
    way = "decreases" if sl > 2 * se else ("increases" if sl < -2 * se else "does not change significantly")
    return (f". Towards jamming (smaller r_f) alpha {way} (slope {_fmt(sl, se)} per d); at r_f = {lo[0]:g} d it is"
            f" {_fmt(lo[1], lo[2])}, against 3/2 in the experiments near jamming")



def impulses(s: Study) -> None:
    """P(i) over the apertures: its rise at small i, and its tail (by likelihood and by contact life)."""
    figs, data, sweep, summary, findings = s.figs, s.data, s.sweep, s.summary, s.findings
    assert s.pf is not None
    slope_st = s.pf.slope_st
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


def rapid_colliders(s: Study) -> None:
    """Whether the most rapidly colliding grains cluster, against random grains."""
    plan, figs, data, by_key, sweep, summary, findings, z_f, height = s.plan, s.figs, s.data, s.by_key, s.sweep, s.summary, s.findings, s.z_f, s.height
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


def collision_intervals(s: Study) -> None:
    """P(tau_c), the intervals between collisions: the power law and its exponent."""
    figs, data, sweep, summary, findings = s.figs, s.data, s.sweep, s.summary, s.findings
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
