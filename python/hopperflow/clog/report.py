"""The clogging report: analyse an ensemble folder, write ``figures/*.png``, ``data/*.csv`` and
``report.md``, each result beside the literature's (in the manner of ``hopperflow reproduce``).

Everything is recomputed from the member records (``members/r_f-*/*.json``, and the vibrated
members' ``members/vibrate/r_f-*/*.json`` for the vibration case), so the report can be rewritten at any time,
also from a partial ensemble. Conventions: D = 2 r_f, in grain diameters d; an avalanche is
the grains through the aperture between a restart and the next clog (the first avalanche
after the opening and censored avalanches are left out; avalanches of size 0, restarts that
did not break the clog, are counted and left out); <s> with a bootstrap 95 % interval.
Under the "vibrate" restart, every clog's duration T (the time it survived the vibration
until the flow resumed) is analysed too: its distribution (``figures/clog_durations.png``,
``data/clog_durations.csv``), the tail exponent alpha of p(T) ~ T^-alpha by
:func:`hopperflow.clog.stats.power_tail` with its bootstrap 95 % interval, and whether the
mean duration exists (alpha > 2; Zuriguel et al. 2014). Censored clogs (not broken after
``clog.vibrate_max_time``) are counted and left out of the fit: their T is only a lower bound,
so many of them mean a heavier tail than the fit's.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hopperflow.clog import stats as st
from hopperflow.clog.config import ClogScenario
from hopperflow.clog.ensemble import load_members

__all__ = ["Aperture", "analyse", "write_report"]


@dataclass
class Aperture:
    """What one aperture's members found."""

    r_f: float
    sizes: np.ndarray
    packings: int
    """Packings whose first avalanche ended (the J(D) denominator)."""
    jammed: int
    """Packings whose first avalanche clogged before clog.jam_grains grains."""
    zero: int
    censored: int
    stuck: int
    wall_s: float
    sim_time: float
    arch: dict[str, float] = field(default_factory=dict)
    mean: tuple[float, float, float, float] = (math.nan,) * 4
    tail: st.ExpTail | None = None
    jam: tuple[float, float, float] = (math.nan,) * 3
    durations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """"vibrate": the durations of the clogs broken by the vibration."""
    durations_censored: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """"vibrate": the times vibrated of the clogs not broken (lower bounds)."""
    dtail: st.PowerTail | None = None

    @property
    def D(self) -> float:  # noqa: N802 - the literature's symbol
        return 2.0 * self.r_f

    @property
    def clogs(self) -> int:
        return int(self.sizes.size)


def analyse(members: list[dict[str, Any]], *, seed: int = 0) -> list[Aperture]:
    """Per aperture, the avalanche statistics (module doc)."""
    out = []
    for r in sorted({m["r_f"] for m in members}):
        ms = [m for m in members if m["r_f"] == r]
        av = [a for m in ms for a in m["avalanches"]]
        good = [a for a in av if a["clogged"] and not a["first"] and a["s"] > 0]
        sizes = np.array([a["s"] for a in good], dtype=np.float64)
        arch = {}
        for key in ("arch_n", "arch_span", "arch_height", "arch_max_angle"):
            vals = np.array([a.get(key, math.nan) for a in good if a.get("arch_found")], dtype=np.float64)
            arch[key] = float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan
        found = [a.get("arch_found", False) for a in av if a["clogged"]]
        arch["found_frac"] = float(np.mean(found)) if found else math.nan
        ap = Aperture(
            r_f=r,
            sizes=sizes,
            packings=sum(1 for m in ms if m["jammed"] is not None),
            jammed=sum(1 for m in ms if m["jammed"]),
            zero=sum(1 for a in av if a["clogged"] and not a["first"] and a["s"] == 0),
            censored=sum(1 for a in av if not a["clogged"]),
            stuck=sum(1 for m in ms if m["stuck"]),
            wall_s=float(sum(m["wall_s"] for m in ms)),
            sim_time=float(sum(m["sim_time"] for m in ms)),
            arch=arch,
        )
        if sizes.size:
            ap.mean = st.mean_ci(sizes, seed=seed)
            ap.tail = st.exp_tail(sizes, max(1, round(float(np.median(sizes)))), seed=seed, n_boot=300)
        ap.jam = st.wilson(ap.jammed, ap.packings)
        timed = [a for a in av if a["clogged"] and math.isfinite(a.get("clog_duration", math.nan))]
        ap.durations = np.array([a["clog_duration"] for a in timed if not a["clog_censored"]], dtype=np.float64)
        ap.durations_censored = np.array([a["clog_duration"] for a in timed if a["clog_censored"]], dtype=np.float64)
        if ap.durations.size >= 2:
            ap.dtail = st.power_tail(ap.durations, censored=ap.durations_censored, seed=seed, n_boot=300)
        out.append(ap)
    return out


def _csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _g(x: float, p: int = 3) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{p}g}"


def _figures(
    folder: Path, aps: list[Aperture], fits: st.MeanSizeFits | None, timed: list[Aperture]
) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = folder / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    made = []
    have = [a for a in aps if a.clogs >= 1]
    # n(s)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    rows = []
    for a in have:
        hi = float(a.sizes.max())
        bins = np.linspace(0.5, hi + 0.5, min(30, int(hi) + 1) + 1)
        x, y, e = st.histogram(a.sizes, bins)
        ok = y > 0
        ax1.errorbar(x[ok], y[ok], e[ok], fmt="o-", ms=3, label=f"D = {a.D:g} d")
        xs, ys, es = st.histogram(a.sizes, 20, scale=float(a.mean[0]))
        ok2 = ys > 0
        ax2.errorbar(xs[ok2], ys[ok2], es[ok2], fmt="o", ms=3, label=f"D = {a.D:g} d")
        rows += [[a.D, float(xi), float(yi), float(ei)] for xi, yi, ei in zip(x, y, e, strict=True)]
    xx = np.linspace(0, 6, 100)
    ax2.plot(xx, np.exp(-xx), "k--", label="exp(-s/<s>)")
    ax1.set(yscale="log", xlabel="avalanche size s [grains]", ylabel="n(s)", title="avalanche sizes")
    ax2.set(yscale="log", xlabel="s / <s>", ylabel="<s> n(s)", title="collapsed by <s>")
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(figs / "avalanche_sizes.png", dpi=120)
    plt.close(fig)
    _csv(folder / "data" / "avalanche_sizes.csv", ["D", "s", "n_s", "err"], rows)
    made.append("avalanche_sizes.png")
    # <s>(D)
    fig, ax = plt.subplots(figsize=(5, 4))
    d = np.array([a.D for a in have])
    m = np.array([a.mean[0] for a in have])
    lo = np.array([a.mean[2] for a in have])
    hi = np.array([a.mean[3] for a in have])
    if d.size:
        ax.errorbar(d, m, [m - lo, hi - m], fmt="ko", label="hopperflow")
    if fits is not None and d.size:
        dd = np.linspace(d.min() * 0.95, d.max() * 1.02, 200)
        p, e = fits.power, fits.exp3
        ax.plot(
            dd,
            p.predict(dd),
            "-",
            label=f"A/(D_c - D)^γ: D_c = {_g(p.params['D_c'])}, γ = {_g(p.params['gamma'])}, AIC {p.aic:.1f}",
        )
        ax.plot(dd, e.predict(dd), "--", label=f"A exp(c D³): c = {_g(e.params['c'])}, AIC {e.aic:.1f}")
    ax.set(yscale="log", xlabel="D / d", ylabel="<s>", title="mean avalanche size")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(figs / "mean_size.png", dpi=120)
    plt.close(fig)
    made.append("mean_size.png")
    # J(D)
    fig, ax = plt.subplots(figsize=(5, 4))
    dj = np.array([a.D for a in aps])
    j = np.array([a.jam[0] for a in aps])
    ax.errorbar(
        dj, j, [j - np.array([a.jam[1] for a in aps]), np.array([a.jam[2] for a in aps]) - j], fmt="ks-"
    )
    ax.set(xlabel="D / d", ylabel="J(D)", ylim=(-0.05, 1.05), title="probability that a fresh packing jams")
    fig.tight_layout()
    fig.savefig(figs / "jam_probability.png", dpi=120)
    plt.close(fig)
    made.append("jam_probability.png")
    # clog durations under vibration: P(T > t)
    if timed:
        fig, ax = plt.subplots(figsize=(5, 4))
        rows = []
        for a in timed:
            t = np.sort(np.concatenate([a.durations, a.durations_censored]))
            cens = np.isin(t, a.durations_censored)
            surv = 1.0 - np.arange(t.size) / t.size
            ax.step(t, surv, where="post", label=f"D = {a.D:g} d ({a.durations_censored.size} censored)")
            if a.dtail is not None and math.isfinite(a.dtail.alpha):
                frac = float(np.mean(a.durations >= a.dtail.t_min)) * a.durations.size / t.size
                tt = np.geomspace(a.dtail.t_min, float(t.max()), 50)
                ax.plot(tt, frac * (tt / a.dtail.t_min) ** (1.0 - a.dtail.alpha), "k--", lw=0.8)
            rows += [[a.D, float(ti), int(ci), float(si)] for ti, ci, si in zip(t, cens, surv, strict=True)]
        ax.set(
            xscale="log", yscale="log", xlabel="clog duration T [tau]", ylabel="P(T > t)",
            title="clog durations under vibration",
        )
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(figs / "clog_durations.png", dpi=120)
        plt.close(fig)
        _csv(folder / "data" / "clog_durations.csv", ["D", "T", "censored", "survival"], rows)
        made.append("clog_durations.png")
    return made


LITERATURE = {
    "ns": "To, Lai & Pak (2001, 2D) and Zuriguel et al. (2005, 3D silo): n(s) has an exponential tail, "
    "and the distributions for different D collapse when s is scaled by <s>",
    "mean": "Zuriguel et al. (2005, 3D): <s> = A / (D_c - D)^γ, reported D_c ≈ 4.94 d and γ ≈ 6.9 for a "
    "flat-bottomed silo; Thomas & Durian (2015): <s> grows as exp(C D^3), no finite D_c",
    "jam": "To, Lai & Pak (2001, 2D hopper): J(D) falls from 1 to 0 over a narrow range of D",
    "arch": "Garcimartín et al. (2010), To et al. (2001), 2D: more grains in the arch at larger D; "
    "the largest angle between neighbouring arch grains stays below 180° except at defects",
    "vib": "Zuriguel et al. (2014): under vibration the clog durations have a power-law tail "
    "p(T) ~ T^-α; for α <= 2 the mean duration does not exist",
}


def _vibrated_section(o: Path, vaps: list[Aperture], cs: ClogScenario | None) -> list[str]:
    """The vibration case's table (and ``data/vibrated.csv``): per aperture of
    ``clog.vibrated_apertures``, the clogs timed and their durations' tail."""
    head = [
        "D", "r_f", "clogs", "mean_s", "broken", "censored", "mean_T", "median_T", "alpha", "alpha_lo",
        "alpha_hi", "t_min", "n_tail", "ks", "p_mean_exists", "wall_s", "sim_time",
    ]  # fmt: skip
    rows: list[list[Any]] = []
    for a in vaps:
        t = a.dtail
        fit = [t.alpha, t.lo, t.hi, t.t_min, t.n_tail, t.ks, t.p_mean_exists] if t else [math.nan] * 7
        d = a.durations
        rows.append([
            a.D, a.r_f, a.clogs, a.mean[0], d.size, a.durations_censored.size,
            float(d.mean()) if d.size else math.nan, float(np.median(d)) if d.size else math.nan,
            *fit, a.wall_s, a.sim_time,
        ])  # fmt: skip
    _csv(o / "data" / "vibrated.csv", head, rows)
    L = ["## The vibration case", ""]
    if cs is not None:
        c = cs.clog
        L += [
            f"Members opening the same packings at D = {', '.join(f'{a.D:g}' for a in vaps)} d, every clog "
            f"broken by vibrating the hopper walls vertically (A = {c.vibration_amplitude:.3g} d, f = "
            f"{c.vibrate_frequency:g}/tau, Γ = {c.vibration_gamma:.3g}; at most {c.vibrate_max_time:g} tau, "
            "then censored); the duration T of a clog is the time it survived the vibration.",
            "",
        ]
    L += [
        "| D/d | clogs | <s> | broken | censored | mean T [tau] | median T [tau] | α (95 % CI) | T_min [tau] | tail | P(α > 2) | process-s / clog |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a, r in zip(vaps, rows, strict=True):
        L.append(
            f"| {a.D:g} | {a.clogs} | {_g(a.mean[0])} | {r[4]} | {r[5]} | {_g(r[6])} | {_g(r[7])} | "
            f"{_g(r[8])} ({_g(r[9])}-{_g(r[10])}) | {_g(r[11])} | {r[12] if a.dtail else 'n/a'} | "
            f"{_g(r[14], 2)} | {_g(a.wall_s / max(a.clogs, 1), 3)} |"
        )
    return [*L, ""]


def write_report(
    folder: str | Path, cs: ClogScenario | None = None, *, cost: dict[str, Any] | None = None
) -> Path:
    """Analyse the ensemble in ``folder``; write figures, data and ``report.md``; return its path."""
    o = Path(folder)
    members = load_members(o)
    aps = analyse(members)
    vaps = analyse(load_members(o, vibrated=True))
    timed = [a for a in aps + vaps if a.durations.size + a.durations_censored.size > 0]
    rows = [
        [
            a.D,
            a.r_f,
            a.clogs,
            *a.mean,
            *((a.tail.s0, a.tail.lo, a.tail.hi, a.tail.s_min) if a.tail else [math.nan] * 4),
            a.zero,
            a.censored,
            a.packings,
            a.jammed,
            *a.jam,
            a.arch.get("arch_n"),
            a.arch.get("arch_span"),
            a.arch.get("arch_height"),
            a.arch.get("arch_max_angle"),
            a.arch.get("found_frac"),
            a.wall_s,
            a.sim_time,
        ]
        for a in aps
    ]
    _csv(
        o / "data" / "apertures.csv",
        [
            "D",
            "r_f",
            "clogs",
            "mean_s",
            "se",
            "lo",
            "hi",
            "s0",
            "s0_lo",
            "s0_hi",
            "s_min",
            "zero_s",
            "censored",
            "packings",
            "jammed",
            "J",
            "J_lo",
            "J_hi",
            "arch_n",
            "arch_span",
            "arch_height",
            "arch_max_angle",
            "arch_found_frac",
            "wall_s",
            "sim_time",
        ],
        rows,
    )
    have = [a for a in aps if a.clogs > 1 and a.mean[1] > 0]
    fits = None
    fit_note = ""
    if len(have) >= 4:
        try:
            fits = st.fit_mean_size([a.D for a in have], [a.mean[0] for a in have], [a.mean[1] for a in have])
        except ValueError as e:
            fit_note = str(e)
    else:
        fit_note = f"{len(have)} apertures with clogs; the fits need at least 4"
    col = st.collapse({a.D: a.sizes for a in have}) if len(have) >= 2 else None
    figs = _figures(o, aps, fits, timed)
    L: list[str] = ["# Clogging report", ""]
    if cs is not None:
        g, gr = cs.scenario.geometry, cs.scenario.grains
        L += [
            f"Hopper R = {g.radius:g} d, z_f = {g.z_f:g} d (funnel angle {math.degrees(g.theta):.1f}° from the "
            f"vertical), height {g.height:g} d, N = {gr.n} grains (polydispersity {gr.polydispersity:g}), "
            f"k_n = {cs.scenario.law.k_n:g} mg/d, dt = {cs.scenario.numerics.dt:g} tau; restart "
            f'"{cs.clog.restart}"; J(D) horizon {cs.jam_grains} grains.',
            "",
        ]
    L += [
        "## Per aperture",
        "",
        "| D/d | clogs | <s> (95 % CI) | s0 of the tail (95 % CI, s >= s_min) | s0/<s> | s=0 | censored | J(D) (Wilson 95 %) | arch grains | span [d] | height [d] | largest angle [°] | arch found | process-s / clog |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a in aps:
        t = a.tail
        L.append(
            f"| {a.D:g} | {a.clogs} | {_g(a.mean[0])} ({_g(a.mean[2])}-{_g(a.mean[3])}) | "
            + (
                f"{_g(t.s0)} ({_g(t.lo)}-{_g(t.hi)}, s >= {t.s_min}) | {_g(t.s0 / a.mean[0], 2)} | "
                if t
                else "n/a | n/a | "
            )
            + f"{a.zero} | {a.censored} | {a.jammed}/{a.packings} = {_g(a.jam[0], 2)} ({_g(a.jam[1], 2)}-{_g(a.jam[2], 2)}) | "
            f"{_g(a.arch.get('arch_n', math.nan), 3)} | {_g(a.arch.get('arch_span', math.nan))} | "
            f"{_g(a.arch.get('arch_height', math.nan))} | {_g(a.arch.get('arch_max_angle', math.nan))} | "
            f"{_g(a.arch.get('found_frac', math.nan), 2)} | {_g(a.wall_s / max(a.clogs, 1), 3)} |"
        )
    L += [
        "",
        "## Findings beside the literature",
        "",
        "| finding | literature | here | verdict |",
        "|---|---|---|---|",
    ]
    if col is not None:
        few = min(a.clogs for a in have) < 30
        verdict = (
            "too few avalanches to judge (fewer than 30 at an aperture)"
            if few
            else "consistent"
            if col.ks_p_min > 0.01
            else "not collapsed (KS p < 0.01)"
        )
        L.append(
            f"| n(s): exponential tail, collapse by <s> | {LITERATURE['ns']} | tail s0/<s> = "
            + ", ".join(_g(x, 2) for x in col.tail_ratio)
            + f"; largest KS distance of s/<s> between apertures "
            f"{col.ks_max:.3f} (smallest p = {col.ks_p_min:.2g}) | {verdict} |"
        )
    else:
        L.append(f"| n(s) | {LITERATURE['ns']} | not measured (fewer than 2 apertures with clogs) | - |")
    if fits is not None:
        p, e = fits.power, fits.exp3
        d_max = max(a.D for a in have)
        L.append(
            f"| <s>(D) | {LITERATURE['mean']} | A/(D_c - D)^γ: D_c = {_g(p.params['D_c'])} "
            f"({_g(p.ci['D_c'][0])}-{_g(p.ci['D_c'][1])}) d, γ = {_g(p.params['gamma'])} ({_g(p.ci['gamma'][0])}-"
            f"{_g(p.ci['gamma'][1])}), AIC {p.aic:.1f}; A exp(c D^3): c = {_g(e.params['c'])} "
            f"({_g(e.ci['c'][0])}-{_g(e.ci['c'][1])}), AIC {e.aic:.1f}; Akaike weights {p.weight:.2f} / "
            f"{e.weight:.2f} | {'power-law divergence' if fits.preferred == 'power' else 'exp(c D^3)'} preferred "
            f"(ΔAIC = {fits.delta_aic:.1f}{'' if fits.delta_aic > 2 else ': not decisive'})"
            + (
                f"; the fitted D_c lies beyond twice the largest D ({2 * d_max:g} d): no divergence"
                " within the range measured"
                if p.params["D_c"] > 2 * d_max
                else ""
            )
            + " |"
        )
    else:
        L.append(f"| <s>(D) | {LITERATURE['mean']} | not fitted: {fit_note} | - |")
    js = [a.jam[0] for a in aps if math.isfinite(a.jam[0])]
    mono = all(x >= y - 1e-12 for x, y in itertools.pairwise(js))
    L.append(
        f"| J(D) | {LITERATURE['jam']} | "
        + ", ".join(f"D = {a.D:g}: {_g(a.jam[0], 2)}" for a in aps)
        + f" | {'non-increasing in D' if mono else 'not monotonic within the intervals shown'} |"
    )
    ns = [a.arch.get("arch_n", math.nan) for a in aps]
    L.append(
        f"| arches | {LITERATURE['arch']} | mean arch grains "
        + ", ".join(_g(x, 3) for x in ns)
        + " (D increasing) | see the table |"
    )
    if timed:
        parts, verdicts = [], []
        for a in timed:
            t = a.dtail
            head = f"D = {a.D:g}: {a.durations.size} clogs broken, {a.durations_censored.size} censored"
            if t is None or not math.isfinite(t.alpha):
                parts.append(head + ", too few to fit")
                verdicts.append(f"D = {a.D:g}: not fitted")
                continue
            parts.append(
                head + f", mean T {_g(float(a.durations.mean()))} tau; α = {_g(t.alpha)} ({_g(t.lo)}-{_g(t.hi)}, "
                f"T >= {_g(t.t_min)} tau, {t.n_tail} in the tail, KS {t.ks:.3f}), P(α > 2) = {t.p_mean_exists:.2f}"
            )
            ex = t.mean_exists
            verdicts.append(
                f"D = {a.D:g}: "
                + (
                    "the mean exists (α > 2)"
                    if ex
                    else "no finite mean (α < 2)"
                    if ex is False
                    else "undecided (the interval straddles 2)"
                )
                + (" (fewer than 50 durations: indicative)" if a.durations.size < 50 else "")
            )
        vib = "the vibrated members (clog.vibrated_apertures): " if vaps else ""
        if cs is not None:
            c = cs.clog
            vib += f"Γ = {c.vibration_gamma:.3g}, f = {c.vibrate_frequency:g}/tau: "
        L.append(f"| vibration | {LITERATURE['vib']} | {vib}" + "; ".join(parts) + " | " + "; ".join(verdicts) + " |")
    else:
        L.append(
            f'| vibration | {LITERATURE["vib"]} | not measured: no clog durations (they are measured under '
            'clog.restart = "vibrate" or at clog.vibrated_apertures) | not measured |'
        )
    L += [""]
    if vaps:
        L += _vibrated_section(o, vaps, cs)
    if cost:
        L += (
            ["## Cost", "", "| quantity | value |", "|---|---|"]
            + [f"| {k} | {_g(v, 4) if isinstance(v, float) else v} |" for k, v in cost.items()]
            + [""]
        )
    if figs:
        L += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs] + [""]
    path = o / "report.md"
    path.write_text("\n".join(L) + "\n")
    return path
