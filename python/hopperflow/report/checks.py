"""Checks of the reproduction itself, for its report: the "stationary" measurement start against
full cycling, the flow criteria's times, and the first estimate of the wall time against what
the runs took.

- :func:`criterion_check`: in the runs that measured twice (``reproduce``'s ``check`` runs: the
  main measurements from the "stationary" criterion, a second set named ``*-cycled`` after every
  grain has been through the aperture), the flow rate, the weight of P(f) below
  ``THRESHOLD``, the mean contact force, the P(f) histogram (chi-squared of the two) and the
  velocity at the centre of the lowest profile level and in the cylinder's plug, each from both
  windows with its error, and their difference in standard errors.
- :func:`criteria_times`: per run, the time from the opening at which each flow criterion
  (``hopperflow.protocol.CRITERIA``) was first met.
- :func:`estimate_check`: per finished run, its first estimate (``<run>/estimate.json``, else
  the study's, ``estimate.json``, written before anything ran) beside its wall time, and the
  total over the finished runs.
- :func:`discharge_section`: the discharge rate of hopperflow beside LAMMPS from the same
  packing (``validation/discharge_lammps.py``'s table and samples), with its figure.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hopperflow import analysis as an

__all__ = ["CheckRow", "EstimateRow", "criteria_times", "criterion_check", "discharge_section", "estimate_check"]

FloatArray = NDArray[np.float64]


@dataclass
class CheckRow:
    """One quantity from the two windows of a run."""

    run: str
    quantity: str
    stationary: float
    stationary_err: float
    cycled: float
    cycled_err: float
    windows: tuple[tuple[float, float], tuple[float, float]] = ((math.nan, math.nan), (math.nan, math.nan))
    """the two windows, (start, end) in tau after the opening"""

    @property
    def z(self) -> float:
        """Difference (cycled - stationary) in combined standard errors."""
        e = math.hypot(self.stationary_err, self.cycled_err)
        return (self.cycled - self.stationary) / e if e > 0 else math.nan

    @property
    def overlap(self) -> bool:
        """Whether the two windows share some time (then they do not test one against the other)."""
        (_, a1), (b0, _) = self.windows
        return a1 > b0 + 1e-6

    def agrees(self, n_sigma: float = 2.0) -> bool:
        return math.isfinite(self.z) and abs(self.z) <= n_sigma


def _window(d: dict[str, Any]) -> tuple[float, float]:
    return float(d["window_start_time"] - d["open_time"]), float(d["window_end_time"] - d["open_time"])


def _force_stats(d: dict[str, Any], threshold: float) -> tuple[float, float, float, float, FloatArray]:
    """(fraction of f below threshold, its error, <F>, its error, F) of a forces file."""
    F = np.asarray(d["fnorm"], dtype=np.float64)
    frame = np.asarray(d["frame"], dtype=np.float64)
    keep = F > 0
    F, frame = F[keep], frame[keep]
    v, e = an.fraction_below(F, threshold, frame)
    # the mean force's error: the spread of the per-frame means over the frames
    _, inv = np.unique(frame, return_inverse=True)
    per = np.bincount(inv, weights=F) / np.bincount(inv)
    blk = an.block_average(per)
    return v, e, float(F.mean()), float(blk.error), F


def _profile_stats(d: dict[str, Any], radius: float, z_f: float) -> list[tuple[str, float, float]]:
    """(quantity, mean, error) of v_z on the axis at the lowest level (r < 1.5 d) and in the
    cylinder's plug (more than 2 d above the funnel, 1.5 d from the wall): the mean over every
    grain of the bins in every frame, its error from the block average of the frames' means,
    which counts the correlation of successive frames."""
    s, count = np.asarray(d["s"], dtype=np.float64), np.asarray(d["count"], dtype=np.float64)
    re = np.asarray(d["r_edges"])
    rc = 0.5 * (re[1:] + re[:-1])
    zl = np.asarray(d["z_levels"])
    low = np.zeros(zl.size, dtype=bool)
    low[int(np.argmin(zl))] = True
    out = []
    for what, zs, rs in ((f"v_z at r < 1.5 d, z = {zl[low][0]:.3g} d", low, rc < 1.5),
                         ("plug v_z in the cylinder", zl > z_f + 2.0, rc < radius - 1.5)):
        if not (zs.any() and rs.any()):
            continue
        n = count[:, zs][:, :, rs].sum(axis=(1, 2))
        v = s[:, zs][:, :, rs].sum(axis=(1, 2))
        ok = n > 0
        if np.count_nonzero(ok) < 2:
            continue
        blk = an.block_average(v[ok] / n[ok])
        out.append((what, float(v[ok].sum() / n[ok].sum()), float(blk.error)))
    return out


def criterion_check(
    runs: list[Any], threshold: float, bins: FloatArray, radius: float, z_f: float
) -> tuple[list[CheckRow], list[tuple[str, float, int]]]:
    """The rows of every run holding ``forces`` and ``forces-cycled`` (``runs``: the report's
    RunData), and per run the chi-squared of the two P(f) histograms with its degrees of freedom.
    Every error counts the correlation of the window's frames: a block average over them (the
    flow rate's over its samples), a jackknife over blocks of them for the fraction below."""
    rows: list[CheckRow] = []
    chis: list[tuple[str, float, int]] = []
    for r in runs:
        a, b = r.data.get("forces"), r.data.get("forces-cycled")
        if a is None or b is None or np.asarray(a["fnorm"]).size == 0 or np.asarray(b["fnorm"]).size == 0:
            continue
        wins = (_window(a), _window(b))
        fl = r.data.get("flow")
        if fl is not None:
            t, n, m = an.flow_samples(fl)
            ra = an.flow_rate(t, n, m, t0=wins[0][0], t1=wins[0][1])
            rb = an.flow_rate(t, n, m, t0=wins[1][0], t1=wins[1][1])
            rows.append(CheckRow(r.key, "flow rate [grains/tau]", ra.rate, ra.error, rb.rate, rb.error, wins))
        va, ea, fa, fea, Fa = _force_stats(a, threshold)
        vb, eb, fb, feb, Fb = _force_stats(b, threshold)
        rows.append(CheckRow(r.key, f"fraction of f below {threshold:g}", va, ea, vb, eb, wins))
        rows.append(CheckRow(r.key, "<F> [mg]", fa, fea, fb, feb, wins))
        ha, _ = np.histogram(Fa / Fa.mean(), bins)
        hb, _ = np.histogram(Fb / Fb.mean(), bins)
        sel = (ha + hb) >= 10
        na, nb = ha.sum(), hb.sum()
        # two-sample chi-squared of binned counts (unequal totals); frames are correlated in
        # time, so this is a guide, not a test at a stated level
        ka, kb = math.sqrt(nb / na), math.sqrt(na / nb)
        chi = float(np.sum((ka * ha[sel] - kb * hb[sel]) ** 2 / (ha[sel] + hb[sel])))
        chis.append((r.key, chi, int(sel.sum()) - 1))
        pa, pb = r.data.get("profile"), r.data.get("profile-cycled")
        if pa is not None and pb is not None:
            sa, sb = _profile_stats(pa, radius, z_f), _profile_stats(pb, radius, z_f)
            for (qa, ma, ea_), (qb, mb, eb_) in zip(sa, sb, strict=False):
                if qa == qb:
                    rows.append(CheckRow(r.key, qa, ma, ea_, mb, eb_, wins))
    return rows, chis


def criteria_times(runs: list[Any]) -> list[tuple[str, dict[str, float]]]:
    """(run, {criterion: time from the opening}) for every run that recorded them."""
    out = []
    for r in runs:
        ev = r.flow.get("events") or {}
        if ev:
            out.append((r.key, {k: float(v) for k, v in ev.items()}))
    return out


class EstimateRow(NamedTuple):
    """A finished run's first estimate beside what it took."""

    run: str
    estimated_s: float
    wall_s: float
    thread_s: float
    """processor seconds per thread (NaN where unknown)"""
    estimated_tau: float
    """the simulated time the estimate counted on (NaN where unknown)"""
    tau: float
    """the simulated time of the flow (NaN where unknown)"""


def estimate_check(out: Path, runs: list[Any]) -> tuple[list[EstimateRow], float, float] | None:
    """(rows, estimated total, wall total) over the finished runs; None without estimates. A
    run's estimate is the one printed by the invocation that started it (``<run>/estimate.json``: its timing, threads and the load of
    the machine then), else the study's first (``estimate.json``; for a run known by its record,
    the first of the study that ran it, kept in ``record-only.json``). The processor seconds per
    thread (every thread's processor time over the run's threads; NaN where unknown) are what
    the run would have taken on a machine it had to itself, which the wall time is not on a
    shared one."""
    path = out / "estimate.json"
    est = json.loads(path.read_text()) if path.exists() else {}
    # (estimated seconds, the simulated tau it counted on) per run
    by = {str(k): (float(s), float(t)) for k, t, s in est.get("rows", [])}
    for r in runs:
        own, rec = out / r.key / "estimate.json", out / r.key / "record-only.json"
        mine = json.loads(own.read_text()) if own.exists() else json.loads(rec.read_text()) if rec.exists() else None
        if mine is None:
            continue
        if mine.get("estimated_s") is None:  # a record without the estimate of the study that ran it
            by.pop(r.key, None)
        else:
            t = mine.get("tau")
            by[r.key] = (float(mine["estimated_s"]), math.nan if t is None else float(t))
    if not by:
        return None
    rows = []
    for r in runs:
        if r.key in by and not r.record.get("skipped"):
            # the flow phase's wall time, summed over resumes (done.json's wall_s is the last one's)
            wall = r.flow.get("wall_s") or r.record.get("wall_s", math.nan)
            cpu, threads = r.flow.get("cpu_s"), r.flow.get("threads")
            if "thread_s" in r.flow:  # over the threads of each part, when it resumed with others
                per_thread = math.nan if r.flow["thread_s"] is None else float(r.flow["thread_s"])
            else:  # records written before thread_s
                per_thread = float(cpu) / int(threads) if cpu is not None and threads else math.nan
            ran = r.flow.get("duration")
            e_s, e_tau = by[r.key]
            rows.append(EstimateRow(r.key, e_s, float(wall), per_thread, e_tau, math.nan if ran is None else float(ran)))
    return rows, sum(r.estimated_s for r in rows), sum(r.wall_s for r in rows)


#: The runs of ``validation/discharge_lammps.py`` (its sample files' code names) and their
#: labels in the figure.
DISCHARGE_CODES = {
    "hopperflow": "hopperflow",
    "lammps": "LAMMPS",
    "hopperflow-lammps-slip": "hopperflow, LAMMPS' wall slip",
}


def discharge_section(out: Path) -> list[str]:
    """The report's section on the discharge rate of hopperflow beside LAMMPS, from
    ``out/discharge/`` as ``validation/discharge_lammps.py --out OUT/discharge`` leaves it
    (``discharge.csv`` and the samples of each case and code); writes
    ``figures/discharge_lammps.png`` with ``data/discharge_lammps.csv``. Empty without it."""
    import csv

    from hopperflow import plots

    src = out / "discharge"
    table = src / "discharge.csv"
    if not table.exists():
        return []
    with open(table, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return []
    cases: dict[str, dict[str, tuple[FloatArray, FloatArray]]] = {}
    long: list[list[Any]] = []
    outside: list[str] = []
    for r in rows:
        name = f"r_f = {float(r['r_f']):g} d, mu_wall = {float(r['mu_wall']):g}"
        for code, label in DISCHARGE_CODES.items():
            p = src / f"samples-rf{float(r['r_f']):g}-mu{float(r['mu_wall']):g}-{code}.csv"
            if not p.exists():
                continue
            a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
            t, n = a[:, 0], a[:, 1]
            cases.setdefault(name, {})[label] = (t, n)
            if a.shape[1] > 2 and a[:, 2].max() > 0:  # LAMMPS' grains outside its walls
                outside.append(f"{name}: {a[:, 2].max():.0f}")
            long += [[float(r["r_f"]), float(r["mu_wall"]), code, f"{a:.6g}", f"{b:.0f}"] for a, b in zip(t, n, strict=True)]
    t0, t1 = float(rows[0]["t0"]), float(rows[0]["t1"])
    if cases:
        plots.plot_discharge(out / "figures" / "discharge_lammps.png", cases, (t0, t1))
        data = out / "data"
        data.mkdir(parents=True, exist_ok=True)
        with open(data / "discharge_lammps.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["r_f", "mu_wall", "code", "t_since_open", "passages"])
            w.writerows(long)
    lines = ["", "## Discharge rate beside LAMMPS", "",
             "Both codes from the shared settled packing (`hopper_settled_N40000.data`) with the physics of"
             " `lammps_hopper_flow.in` (LAMMPS `gran/hertz/history` and `wall/gran/region`; hopperflow with"
             " `wall_curvature = \"lammps\"`), side by side, the same passage count one diameter below the"
             f" aperture every sample, the rate over {t0:g}-{t1:g} tau after the opening with its"
             " block-averaging error (`validation/discharge_lammps.py`).", "",
             "| r_f [d] | mu_wall | hopperflow [grains/tau] | LAMMPS [grains/tau] | hopperflow / LAMMPS |"
             " difference [sigma] | hopperflow with LAMMPS' wall slip [grains/tau] | its difference [sigma] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        h, he, lm, le, z = (float(r[k]) for k in ("hopperflow", "hopperflow_err", "lammps", "lammps_err", "z"))
        s, se, zs = (float(r.get(k) or "nan") for k in ("lammps_slip", "lammps_slip_err", "z_slip"))
        slip = "- | -" if math.isnan(s) else f"{s:.1f} ± {se:.1f} | {zs:+.1f}"
        lines.append(f"| {float(r['r_f']):g} | {float(r['mu_wall']):g} | {h:.1f} ± {he:.1f} | {lm:.1f} ± {le:.1f} |"
                     f" {h / lm:.3f} | {z:+.1f} | {slip} |")
    lines += ["", "With frictionless walls the two codes' laws are the same: their rates must agree within"
              " the errors. With frictional walls LAMMPS keeps a wall contact's shear history without the"
              " Hertz factor after a Coulomb slip (`tests/test_lammps_harness.py`), which hopperflow's"
              " default (`wall_slip = \"spec\"`) does not copy: the row shows what that does to the rate."
              " The last columns are hopperflow with LAMMPS' rule (`wall_slip = \"lammps\"`, the same wall"
              " forces as LAMMPS step for step in that test) against LAMMPS: where they agree, the rule"
              " accounts for the difference."]
    lines += ["", "The rain onto the pile throws a grain up through the top of the box now and then."
              " hopperflow's top sends it back down (`reflect_top`, the protocol's `geometry.top ="
              " \"reflect\"`); in LAMMPS it reappears at the bottom, beneath the cone, where the region"
              " wall does not act on it"
              + (" (most grains outside LAMMPS' walls at one sample: " + "; ".join(outside) + ")." if outside
                 else ".")]
    if cases:
        lines += ["", "![discharge beside LAMMPS](figures/discharge_lammps.png)"]
    return lines
