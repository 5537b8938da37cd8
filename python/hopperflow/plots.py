"""Figures of the reproduction (matplotlib, Agg backend; no display needed).

Every function takes plain arrays (as :mod:`hopperflow.report` computes them), draws one figure
and saves it as PNG; none of them computes anything beyond what it draws. The figure numbers
are the paper's (Landry & Grest 2005): Fig. 1 tracers, Fig. 2 velocity profiles, Fig. 3 P(f),
Fig. 4 P(f) over time, Fig. 5 stiff against soft springs, Fig. 6 P(i).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

__all__ = [
    "Curve",
    "plot_collision_intervals",
    "plot_discharge",
    "plot_distributions",
    "plot_flow_curves",
    "plot_flow_rate",
    "plot_pf_time",
    "plot_rapid_colliders",
    "plot_springs",
    "plot_tracers",
    "plot_velocity_profiles",
]

FloatArray = NDArray[np.float64]
Curve = tuple[FloatArray, FloatArray, FloatArray]
"""(x, p, err) of a distribution."""


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def _colors(n: int) -> list[Any]:
    cmap = plt.get_cmap("viridis")
    return [cmap(k / max(n - 1, 1) * 0.9) for k in range(n)]


def plot_flow_rate(
    path: Path,
    r_f: FloatArray,
    rate: FloatArray,
    err: FloatArray,
    fit: tuple[float, float] | None,
    *,
    soft: tuple[FloatArray, FloatArray, FloatArray] | None = None,
    jammed: Sequence[float] = (),
    title: str = "",
) -> Path:
    """Mass flow rate against aperture radius with the Beverloo fit M = C (r_f - w)^(5/2):
    linear axes, and M^(2/5) against r_f (a straight line crossing zero at w)."""
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    xs = np.linspace(min(1.0, float(np.min(r_f)) if r_f.size else 1.0), float(np.max(r_f)) * 1.05 if r_f.size else 5, 200)
    for a, power in zip(ax, (1.0, 0.4), strict=True):
        y = rate**power
        ye = power * rate ** (power - 1) * err if power != 1.0 else err
        a.errorbar(r_f, y, ye, fmt="o", color="C0", label="stiff (k_n = 2e5)")
        if soft is not None:
            sr, sm, se = soft
            sy = sm**power
            sye = power * sm ** (power - 1) * se if power != 1.0 else se
            a.errorbar(sr, sy, sye, fmt="s", mfc="none", color="C1", label="soft (k_n = 2e3)")
        if fit is not None:
            C, w = fit
            a.plot(xs, (C * np.clip(xs - w, 0, None) ** 2.5) ** power, "-", color="C0", lw=1,
                   label=f"C (r_f - w)^5/2: C = {C:.3g}, w = {w:.3g}")
        for k, r in enumerate(jammed):
            a.plot([r], [0.0], "x", color="C3", ms=9, label="jammed" if k == 0 else None)
        a.set_xlabel("aperture radius r_f [d]")
        a.set_ylabel("flow rate M [grains/tau]" if power == 1.0 else "M^(2/5)")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_flow_curves(
    path: Path, curves: Mapping[str, tuple[FloatArray, FloatArray]], marks: Mapping[str, float] | None = None
) -> Path:
    """Grains through the aperture against time since the opening, per run ((a) all, (b) the
    slow ones: fewer than 300 grains through); jam times (last grain out) dotted."""
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    slow = {k: v for k, v in curves.items() if v[1].size and float(np.max(v[1])) < 300}
    for a, sel in zip(ax, (curves, slow), strict=True):
        for k, (name, (t, n)) in enumerate(curves.items()):
            if name not in sel:
                continue
            a.plot(t, n, label=name, color=f"C{k % 10}")
            if marks and name in marks:
                a.axvline(marks[name], color=f"C{k % 10}", ls=":", lw=1)
        a.set_xlabel("time since the opening [tau]")
        a.set_ylabel("grains through the aperture")
        a.grid(alpha=0.3)
        a.legend(fontsize=7, ncol=2)
    ax[0].set_title("(a) every run", fontsize=9)
    ax[1].set_title("(b) the slow ones (jam times dotted)", fontsize=9)
    return _save(fig, path)


def plot_velocity_profiles(
    path: Path, r: FloatArray, z_levels: FloatArray, vz: FloatArray, err: FloatArray, *, radius: float, z_f: float, title: str = ""
) -> Path:
    """v_z(r) at each height (Fig. 2): one curve per level, the funnel's in warm colours."""
    fig, ax = plt.subplots(figsize=(7, 5))
    cols = _colors(len(z_levels))
    for k, z in enumerate(z_levels):
        ok = np.isfinite(vz[k])
        if not np.any(ok):
            continue
        ax.errorbar(r[ok], vz[k][ok], err[k][ok], color=cols[k], lw=1, marker=".", ms=3,
                    label=f"z = {z:.3g}" + (" (funnel)" if z < z_f else ""))
    ax.axvline(radius - 1.0, color="gray", ls=":", lw=1)
    ax.set_xlabel("distance from the axis r [d]")
    ax.set_ylabel("v_z [sqrt(g d)]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    ax.set_title(title or "velocity profiles v_z(r)")
    return _save(fig, path)


def plot_tracers(
    path: Path,
    x_all: FloatArray,
    tracer_frames: Sequence[tuple[float, FloatArray]],
    *,
    radius: float,
    r_f: float,
    z_f: float,
    height: float,
    slab: float = 1.5,
) -> Path:
    """Fig. 1: (a) a slab |y| < ``slab`` of all grains at tagging, tracers in green; (b)-(d) the
    tracers alone (all of them, projected on the x-z plane) at later times."""
    n = 1 + len(tracer_frames)
    fig, ax = plt.subplots(1, n, figsize=(2.6 * n, 6), sharey=True)
    ax = np.atleast_1d(ax)
    zz = np.array([0.0, z_f, height])
    rr = np.array([r_f, radius, radius])
    for a in ax:
        a.plot(rr, zz, "k-", lw=1)
        a.plot(-rr, zz, "k-", lw=1)
        a.set_xlim(-radius - 1, radius + 1)
        a.set_ylim(-1, height)
        a.set_aspect("equal")
        a.set_xlabel("x [d]")
    sl = np.abs(x_all[:, 1]) < slab
    ax[0].scatter(x_all[sl, 0], x_all[sl, 2], s=6, c="0.7", lw=0)
    if tracer_frames:
        t0, x0 = tracer_frames[0]
        s0 = np.abs(x0[:, 1]) < slab
        ax[0].scatter(x0[s0, 0], x0[s0, 2], s=6, c="tab:green", lw=0)
        ax[0].set_title(f"(a) t = {t0:g} tau, |y| < {slab:g}", fontsize=9)
    ax[0].set_ylabel("z [d]")
    for k, (t, x) in enumerate(tracer_frames):
        a = ax[k + 1]
        a.scatter(x[:, 0], x[:, 2], s=5, c="tab:green", lw=0)
        a.set_title(f"({'bcdefgh'[k % 7]}) tracers, t = {t:g} tau", fontsize=9)
    return _save(fig, path)


def plot_distributions(
    path: Path,
    curves: Mapping[str, Curve],
    *,
    xlabel: str,
    ylabel: str,
    closeup: float = 1.0,
    reference_exp: bool = True,
    title: str = "",
    styles: Mapping[str, dict[str, Any]] | None = None,
) -> Path:
    """A family of distributions (P(f) or P(i)): (a) linear axes, (b) log P (an exponential is
    a straight line; exp(-x) dashed), (c) a close-up of small x."""
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    cols = _colors(len(curves))
    for k, (name, (x, p, e)) in enumerate(curves.items()):
        st: dict[str, Any] = {"color": cols[k], "marker": "o", "ms": 3, "lw": 1}
        if styles and name in styles:
            st.update(styles[name])
        for j, a in enumerate(ax):
            sel = x <= closeup if j == 2 else np.ones(x.size, dtype=bool)
            ok = sel & (p > 0) if j == 1 else sel
            a.errorbar(x[ok], p[ok], e[ok], label=name if j == 0 else None, capsize=0, **st)
    if reference_exp:
        xs = np.linspace(0, 6, 100)
        ax[1].plot(xs, np.exp(-xs), "k--", lw=1, label="exp(-x)")
        ax[1].legend(fontsize=7)
    ax[1].set_yscale("log")
    ax[2].set_xlim(0, closeup)
    titles = ("(a) linear", "(b) log: the tail", f"(c) close-up, {xlabel} < {closeup:g}")
    for a, t in zip(ax, titles, strict=True):
        a.set_xlabel(xlabel)
        a.set_ylabel(ylabel)
        a.set_title(t, fontsize=9)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_pf_time(
    path: Path,
    windows: Sequence[tuple[str, Curve]],
    poured: Curve | None,
    small_t: FloatArray,
    small_f: FloatArray,
    small_err: FloatArray,
    *,
    jam_time: float | None,
    poured_small: tuple[float, float] | None,
    threshold: float,
    closeup: float = 1.0,
    title: str = "",
) -> Path:
    """Fig. 4: P(f) over time for a hopper that flows and then jams ((a) log, (b) close-up;
    later windows darker), the poured packing's P(f) (black, dashed), and (c) the fraction of
    contacts with f below ``threshold`` against time, the jam time marked."""
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    cols = plt.get_cmap("plasma")(np.linspace(0.0, 0.85, max(len(windows), 1)))
    for k, (name, (x, p, e)) in enumerate(windows):
        ok = p > 0
        ax[0].errorbar(x[ok], p[ok], e[ok], color=cols[k], lw=1, marker=".", label=name)
        sel = x <= closeup
        ax[1].errorbar(x[sel], p[sel], e[sel], color=cols[k], lw=1, marker=".")
    if poured is not None:
        x, p, e = poured
        ok = p > 0
        ax[0].errorbar(x[ok], p[ok], e[ok], color="k", ls="--", lw=1.5, label="poured, r_f = d")
        sel = x <= closeup
        ax[1].errorbar(x[sel], p[sel], e[sel], color="k", ls="--", lw=1.5)
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=6)
    ax[1].set_xlim(0, closeup)
    for a in ax[:2]:
        a.set_xlabel("f = F / <F>")
        a.set_ylabel("P(f)")
        a.grid(alpha=0.3)
    ax[0].set_title("(a) P(f) by time window", fontsize=9)
    ax[1].set_title("(b) close-up", fontsize=9)
    ax[2].errorbar(small_t, small_f, small_err, fmt="o-", ms=3, color="C0", label="flowing, then jammed")
    if jam_time is not None:
        ax[2].axvline(jam_time, color="C3", ls="--", label=f"jam (last grain out, t = {jam_time:.2f} tau)")
    if poured_small is not None:
        pv, pe = poured_small
        ax[2].axhspan(pv - pe, pv + pe, color="k", alpha=0.2, label="poured packing")
        ax[2].axhline(pv, color="k", lw=1)
    ax[2].set_xlabel("time since the opening [tau]")
    ax[2].set_ylabel(f"fraction of contacts with f < {threshold:g}")
    ax[2].set_title("(c) weight at small forces over time", fontsize=9)
    ax[2].grid(alpha=0.3)
    ax[2].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_springs(
    path: Path,
    stiff: Mapping[float, Curve],
    soft: Mapping[float, Curve],
    trend: Mapping[str, tuple[FloatArray, FloatArray, FloatArray]],
    *,
    threshold: float,
    closeup: float = 1.0,
) -> Path:
    """Fig. 5: P(f) for stiff (filled) and soft (open) springs per aperture, close-up of small f,
    and the fraction below ``threshold`` against r_f for both."""
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    markers = ["o", "s", "D", "<", ">", "^", "v"]
    keys = sorted(set(stiff) | set(soft))
    for k, r in enumerate(keys):
        m = markers[k % len(markers)]
        for curves, fill, lab in ((stiff, True, "stiff"), (soft, False, "soft")):
            if r not in curves:
                continue
            x, p, e = curves[r]
            st: dict[str, Any] = {"marker": m, "color": f"C{k}", "ms": 4, "lw": 0.8}
            if not fill:
                st["mfc"] = "none"
                st["ls"] = "--"
            ok = p > 0
            ax[0].errorbar(x[ok], p[ok], e[ok], label=f"{lab}, r_f = {r:g}", **st)
            sel = x <= closeup
            ax[1].errorbar(x[sel], p[sel], e[sel], **st)
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=6, ncol=2)
    ax[1].set_xlim(0, closeup)
    for a in ax[:2]:
        a.set_xlabel("f = F / <F>")
        a.set_ylabel("P(f)")
        a.grid(alpha=0.3)
    for k, (name, (tr, tv, te)) in enumerate(trend.items()):
        ax[2].errorbar(tr, tv, te, fmt="o-" if k == 0 else "s--", mfc=None if k == 0 else "none", label=name)
    ax[2].set_xlabel("aperture radius r_f [d]")
    ax[2].set_ylabel(f"fraction of contacts with f < {threshold:g}")
    ax[2].grid(alpha=0.3)
    ax[2].legend(fontsize=7)
    ax[0].set_title("(a) P(f): filled stiff, open soft", fontsize=9)
    ax[1].set_title("(b) close-up", fontsize=9)
    ax[2].set_title("(c) weight at small f against r_f", fontsize=9)
    return _save(fig, path)


def plot_rapid_colliders(
    path: Path,
    g: Mapping[str, tuple[FloatArray, FloatArray, FloatArray]],
    scatter: tuple[FloatArray, FloatArray] | None,
    *,
    title: str = "",
) -> Path:
    """(a) pair correlation of the most rapidly colliding grains relative to reference grains
    (1: no correlation; curves named "..., against all ..." dashed); (b) where they are in one
    window (x-z projection)."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    for k, (name, (r, gr, ge)) in enumerate(g.items()):
        ok = np.isfinite(gr)
        ls = "--" if "against all" in name else "-"
        ax[0].errorbar(r[ok], gr[ok], ge[ok], fmt="o", ls=ls, ms=3, color=f"C{k // 2}", label=name)
    ax[0].axhline(1.0, color="k", lw=1, ls="--")
    ax[0].set_xlabel("r [d]")
    ax[0].set_ylabel("pairs of rapid colliders / pairs of reference grains")
    ax[0].grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[0].set_title("(a) relative pair correlation (1: none)", fontsize=9)
    if scatter is not None:
        all_x, rapid_x = scatter
        ax[1].scatter(all_x[:, 0], all_x[:, 2], s=4, c="0.75", lw=0, label="grains in the funnel")
        ax[1].scatter(rapid_x[:, 0], rapid_x[:, 2], s=12, c="C3", lw=0, label="most rapidly colliding")
        ax[1].set_aspect("equal")
        ax[1].legend(fontsize=7)
    ax[1].set_xlabel("x [d]")
    ax[1].set_ylabel("z [d]")
    ax[1].set_title("(b) one window", fontsize=9)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_collision_intervals(
    path: Path,
    curves: Mapping[str, Curve],
    fits: Mapping[str, tuple[float, float, float, float]] | None = None,
) -> Path:
    """P(tau_c), times between successive collisions of a grain, on log-log axes, with the
    fitted power laws (thick, over their ranges) and tau_c^(-3/2) for reference."""
    fig, ax = plt.subplots(figsize=(7, 5))
    cols = _colors(len(curves))
    ymax, xlo, xhi = 0.0, np.inf, 0.0
    for k, (name, (x, p, e)) in enumerate(curves.items()):
        ok = (p > 0) & (e < p)  # bins with at least two entries
        ax.errorbar(x[ok], p[ok], e[ok], color=cols[k], marker=".", lw=1, label=name)
        if np.any(ok):
            ymax = max(ymax, float(np.max(p[ok])))
            xlo, xhi = min(xlo, float(np.min(x[ok]))), max(xhi, float(np.max(x[ok])))
        if fits and name in fits:
            a, lo, hi, amp = fits[name]
            xs = np.geomspace(lo, hi, 20)
            ax.plot(xs, amp * xs ** (-a), color=cols[k], lw=3, alpha=0.4)
    if ymax > 0:
        xs = np.geomspace(xlo, xhi, 50)
        ax.plot(xs, 0.1 * ymax * (xs / xs[0]) ** -1.5, "k--", lw=1, label="tau_c^(-3/2)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tau_c [tau]")
    ax.set_ylabel("P(tau_c) [1/tau]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_discharge(
    path: Path,
    cases: Mapping[str, Mapping[str, tuple[FloatArray, FloatArray]]],
    window: tuple[float, float],
) -> Path:
    """Grains through one diameter below the aperture against time since the opening, per
    case (a panel each), hopperflow and LAMMPS from the same packing; the rate window shaded."""
    n = max(len(cases), 1)
    fig, ax = plt.subplots(1, n, figsize=(4.2 * n, 3.8), squeeze=False)
    for a, (name, codes) in zip(ax[0], cases.items(), strict=False):
        for k, (code, (t, c)) in enumerate(codes.items()):
            a.plot(t, c, ls="-" if k == 0 else "--", color=f"C{k}", label=code)
        a.axvspan(window[0], window[1], color="0.9", zorder=0)
        a.set_title(name, fontsize=9)
        a.set_xlabel("time since the opening [tau]")
        a.grid(alpha=0.3)
    ax[0][0].set_ylabel("grains through (z = -1 d)")
    ax[0][0].legend(fontsize=8)
    return _save(fig, path)
