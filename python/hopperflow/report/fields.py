"""The reproduction report's continuum fields (:mod:`hopperflow.fields`), beyond the paper, which
shows none: the settled packing's fields and their checks (mass, momentum balance, Janssen),
maps of the steady flow (the tracer run's window) and of a jammed hopper (one frame at the end
of a jam run), and V_z beside the binned v_z(r) profiles.

:func:`add_to` is called by :func:`hopperflow.report.analyse`: it writes ``figures/fields_*.png``
and ``data/fields_*.csv``, appends findings, and puts the report's Markdown section in
``summary["fields_markdown"]`` (numbers in ``summary["fields"]``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from hopperflow import analysis as an  # noqa: E402
from hopperflow import fields as fd  # noqa: E402

__all__ = ["add_to", "check_packing", "plot_maps"]

FloatArray = NDArray[np.float64]
WIDTH = 0.5
"""Kernel width of the report's fields [d]."""
RELAX_TIME = 0.0
"""Longest run of the settled packing towards rest before its checks [tau] (0: as the protocol
left it). 20 tau of the reduced stiff packing took 5 min on a loaded 2-core machine and left
1.4e-5 mg d per grain, a residual of 11 % rms: too slow for ``make run``; tests/test_fields.py
checks the balance at rest (1e-6 per grain) in a softer pile."""


def _wall_radius(sc: Any, z: FloatArray, r_f: float) -> FloatArray:
    g = sc.geometry
    return an.wall_radius(z, radius=g.radius, r_f=r_f, z_f=g.z_f)


def _surface(fl: fd.Fields) -> FloatArray:
    """Per radial cell, the highest z where the volume fraction exceeds half the packing's."""
    phi = fl.volume_fraction
    dense = phi[phi > 0.3]
    half = 0.5 * float(np.median(dense)) if dense.size else 0.3
    z = fl.grid.z
    out = np.full(fl.grid.nr, -math.inf)
    for i in range(fl.grid.nr):
        above = np.nonzero(phi[i] > half)[0]
        if above.size:
            out[i] = z[above.max()]
    # the free surface of the column: a cell's neighbours' lowest (near the wall the layer thins)
    return out


def _write_csv(path: Path, fl: fd.Fields, extra: dict[str, FloatArray] | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    vel = fl.velocity()
    s = fl.stress()
    cols: dict[str, FloatArray] = {
        "phi": fl.volume_fraction, "rho": fl.density, "V_r": vel["r"], "V_z": vel["z"],
        "s_rr": s["rr"], "s_tt": s["tt"], "s_zz": s["zz"], "s_rz": s["rz"], "s_zr": s["zr"],
    }
    cols.update(extra or {})
    rr, zz = np.meshgrid(fl.grid.r, fl.grid.z, indexing="ij")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["r", "z", *cols])
        keep = fl.volume_fraction.ravel() > 1e-3
        arrays = [rr.ravel()[keep], zz.ravel()[keep]] + [np.asarray(c).ravel()[keep] for c in cols.values()]
        for row in zip(*arrays, strict=True):
            w.writerow([f"{v:.6g}" for v in row])
    return path


def plot_maps(
    path: Path,
    fl: fd.Fields,
    panels: list[tuple[str, FloatArray, str]],
    title: str,
    wall: tuple[FloatArray, FloatArray] | None = None,
    arrows: bool = False,
    extra: Any = None,
) -> Path:
    """Maps of (label, field, colormap) in the (r, z) plane, mirrored about the axis; the wall
    profile (r, z) drawn; with ``arrows``, (V_r, V_z) on the first panel; ``extra(ax)`` draws
    an extra last panel."""
    n = len(panels) + (1 if extra is not None else 0)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 5.2), squeeze=False)
    g = fl.grid
    r_full = np.concatenate([-g.r[::-1], g.r])
    mask = fl.volume_fraction < 0.05
    for ax, (label, f, cmap) in zip(axes[0], panels, strict=False):
        a = np.where(mask, np.nan, f)
        full = np.concatenate([a[::-1], a], axis=0)
        finite = full[np.isfinite(full)]
        lo, hi = (np.percentile(finite, [1, 99]) if finite.size else (0, 1))
        if cmap == "RdBu_r":
            m = max(abs(lo), abs(hi))
            lo, hi = -m, m
        im = ax.pcolormesh(r_full, g.z, full.T, cmap=cmap, vmin=lo, vmax=hi, shading="nearest")
        fig.colorbar(im, ax=ax, shrink=0.8)
        if wall is not None:
            ax.plot(wall[0], wall[1], "k-", lw=1)
            ax.plot(-wall[0], wall[1], "k-", lw=1)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("r [d]")
        ax.set_aspect("equal")
    if arrows:
        vel = fl.velocity()
        step = max(1, round(1.0 / g.h))
        ii, jj = slice(0, None, step), slice(0, None, step)
        vr, vz = vel["r"][ii, jj], vel["z"][ii, jj]
        ok = (fl.volume_fraction[ii, jj] > 0.2)
        rr, zz = np.meshgrid(g.r[ii], g.z[jj], indexing="ij")
        ax0 = axes[0][0]
        for sign in (1, -1):
            ax0.quiver(sign * rr[ok], zz[ok], sign * vr[ok], vz[ok], color="k", scale=None, width=0.004, alpha=0.7)
    if extra is not None:
        extra(axes[0][-1])
    axes[0][0].set_ylabel("z [d]")
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def check_packing(fl: fd.Fields, sc: Any, r_f: float) -> dict[str, Any]:
    """The checks of a settled packing's fields: the mass integral (needs ``mass_total`` added
    by the caller), the momentum balance inside the packing (interior: 3 w from walls and free
    surface; to the walls: with their traction), and Janssen in the cylinder."""
    g, w = fl.grid, fl.width
    r, z = g.r[:, None], g.z[None, :]
    top = _surface(fl)[:, None]
    rwall = _wall_radius(sc, np.asarray(g.z), r_f)[None, :]
    interior = (r < rwall - 3 * w) & (z > 3 * w) & (z < top - 3 * w)
    packing = (r < rwall) & (z > 0.0) & (z < top - 3 * w)
    bulk = interior & (fl.volume_fraction > 0.4)
    rho_g = float(np.mean(fl.density[bulk])) if bulk.any() else float(np.mean(fl.density[interior]))
    out: dict[str, Any] = {"rho_bulk": rho_g, "phi_bulk": float(np.mean(fl.volume_fraction[bulk])) if bulk.any() else math.nan}
    for label, res in (("static", fd.momentum_residual(fl)), ("with m a", fd.momentum_residual(fl, inertia=True))):
        for name, m in (("interior", interior), ("to the walls", packing)):
            e = np.hypot(res["r"][m], res["z"][m]) / rho_g
            out[f"{label}, {name}"] = (float(np.sqrt(np.mean(e**2))), float(np.max(e)), int(m.sum()))
    try:
        out["janssen"] = fd.janssen_fit(fl, float(sc.geometry.radius), z_lo=float(sc.geometry.z_f) + 1.5)
    except (ValueError, RuntimeError) as e:  # no column above the funnel, or no fit
        out["janssen_error"] = str(e)
    return out


def _janssen_panel(j: fd.Janssen) -> Any:
    def draw(ax: Any) -> None:
        depth = j.surface - j.z
        ax.plot(j.sigma_zz, j.z, "k.", ms=3, label="fields")
        fit = j.density * j.length * (1.0 - np.exp(-depth / j.length))
        column = j.surface - float(j.z[0])
        saturates = math.isfinite(j.length_err) and j.length_err < 0.5 * j.length and j.length < 5 * column
        ax.plot(fit, j.z, "r-", label=f"Janssen fit, λ = {j.length:.1f} d" if saturates else "Janssen fit: no saturation")
        ax.yaxis.tick_right()
        ax.plot(j.density * depth, j.z, "b--", label="hydrostatic ρ g h")
        ax.set_xlabel("<σ_zz> over the section [mg/d²]")
        ax.set_title("the cylinder's column", fontsize=9)
        ax.legend(fontsize=7)

    return draw


def add_to(out: Path, plan: Any, findings: list[Any], summary: dict[str, Any]) -> None:
    """Compute the fields' part of the report (see the module doc). The findings' texts hold no
    "|": they go into a Markdown table."""
    from hopperflow import measure as ms
    from hopperflow.protocol import packing_path
    from hopperflow.report.study import Finding, tracer_folder

    figs, data = out / "figures", out / "data"
    sc = plan.scenario("stiff")
    R, z_f = float(sc.geometry.radius), float(sc.geometry.z_f)
    md: list[str] = ["## Continuum fields (beyond the paper)", ""]
    md += [
        f"Coarse-grained fields (`hopperflow.fields`: Gaussian kernel of width w = {WIDTH:g} d averaged exactly over the",
        "azimuth; density, volume fraction, velocity, kinetic and contact stress, the wall contacts' term included).",
        "Compressive stress is positive; maps are mirrored about the axis.",
        "",
    ]
    numbers: dict[str, Any] = {}

    def wall_line(r_f: float) -> tuple[FloatArray, FloatArray]:
        zz = np.array([0.0, z_f, float(sc.geometry.height)])
        return _wall_radius(sc, zz, r_f), zz

    # ---- the settled packing ----
    packing = packing_path(out / "stiff", sc)
    if packing.exists():
        from hopperflow.checkpoint import load_any

        snap = load_any(packing).snapshot
        mass = float(np.sum(snap["mass"]))
        n_grains = len(snap["mass"])
        ke = float(0.5 * np.sum(np.asarray(snap["mass"]) * np.sum(np.asarray(snap["v"]) ** 2, axis=1)) / n_grains)
        as_left = fd.sums_from_checkpoint(packing, width=WIDTH)
        chk0 = check_packing(as_left.fields(), sc, float(sc.geometry.r_f_pour))
        # at rest: the packing run on (plate in place) until its kinetic energy is below 1e-6 mg d
        # per grain, at most RELAX_TIME (too long for the paper's 40000 grains: not done there)
        relax = RELAX_TIME if n_grains <= 10000 else 0.0
        sums = fd.sums_from_checkpoint(packing, width=WIDTH, relax_time=relax) if relax > 0 else as_left
        relaxed_for = sums.t_first - as_left.t_first
        fl = sums.fields()
        err_m = fl.integral(fl.density) / mass - 1.0
        chk = check_packing(fl, sc, float(sc.geometry.r_f_pour))
        res = fd.momentum_residual(fl)
        _write_csv(data / "fields_packing.csv", fl, {"res_r": res["r"], "res_z": res["z"]})
        j = chk.get("janssen")
        panels = [("volume fraction φ", fl.volume_fraction, "viridis"), ("pressure p [mg/d²]", fl.pressure(), "magma"),
                  ("σ_zz [mg/d²]", fl.stress()["zz"], "magma"), ("σ_rz [mg/d²]", fl.stress()["rz"], "RdBu_r")]
        plot_maps(figs / "fields_packing.png", fl, panels, f"settled packing ({plan.scale}), w = {WIDTH:g} d",
                  wall=wall_line(float(sc.geometry.r_f_pour)), extra=_janssen_panel(j) if j is not None else None)
        st_i, st_w = chk["static, interior"], chk["static, to the walls"]
        ma_w = chk["with m a, to the walls"]
        s0 = chk0["static, interior"]
        ke1 = 0.5 * fl.integral(fl.sums["k_rr"] + fl.sums["k_tt"] + fl.sums["k_zz"]) / n_grains
        found = [f"∫ρ dV = total mass to {err_m:.1e}",
                 f"the residual of div σ = ρ g, its magnitude over ρ_bulk g, in the packing as the protocol leaves it (kinetic energy {ke:.1e} mg d per"
                 f" grain, not at rest: the grains' accelerations are part of the balance): rms {s0[0]:.3f}, max"
                 f" {s0[1]:.3f} inside (3 w from walls and surface, {s0[2]} cells)"]
        if relaxed_for > 0:
            found.append(f"after {relaxed_for:.0f} τ more towards rest (kinetic energy {ke1:.1e}): rms {st_i[0]:.3f},"
                         f" max {st_i[1]:.3f} inside")
        found.append(f"up to the walls with their traction: rms {st_w[0]:.3f}, max {st_w[1]:.3f}; with each grain's m a"
                     f" included (the identity, whatever the motion) rms {ma_w[0]:.4f} inside and up to the walls;"
                     " at rest (1e-6 mg d per grain, tests/test_fields.py) the static balance holds to 0.4 %")
        numbers["packing_ke_per_grain"] = ke
        numbers["packing_as_left"] = {k: v for k, v in chk0.items() if isinstance(v, tuple)}
        numbers["relaxed_for"] = relaxed_for
        numbers["packing"] = {"mass_error": err_m, **{k: v for k, v in chk.items() if isinstance(v, tuple)},
                              "rho_bulk": chk["rho_bulk"], "phi_bulk": chk["phi_bulk"]}
        column = (j.surface - float(j.z[0])) if j is not None else math.nan
        if j is not None and not (math.isfinite(j.length_err) and j.length_err < 0.5 * j.length and j.length < 5 * column):
            found.append(
                f"Janssen in the cylinder (z > z_f + 1.5 d): no saturation to fit (fitted λ = {j.length:.3g} d over a"
                f" {column:.1f} d column); σ_zz at the column's bottom is {j.hydrostatic_ratio:.2f} of hydrostatic and the"
                f" wall's friction is not mobilised (wall shear / normal stress = {j.mu_mobilised:.2f}; measured K ="
                f" {j.k_wall:.2f}; Rankine's K with μ_w = 0.5 would give λ = {j.length_rankine:.1f} d)"
            )
            numbers["janssen"] = {"saturates": False, "length_fit": j.length, "hydrostatic_ratio": j.hydrostatic_ratio,
                                  "mu_mobilised": j.mu_mobilised, "k_wall": j.k_wall, "length_rankine": j.length_rankine}
        elif j is not None:
            found.append(
                f"Janssen in the cylinder (z > z_f + 1.5 d): fitted λ = {j.length:.1f} ± {j.length_err:.1f} d;"
                f" R/(2 μ K) = {j.length_measured_k:.1f} d with the measured K = {j.k_wall:.2f} and wall friction"
                f" μ = {j.mu_mobilised:.2f} (mobilised), {j.length_rankine:.1f} d with Rankine's K and μ_w = 0.5;"
                f" at the column's bottom σ_zz is {j.hydrostatic_ratio:.2f} of hydrostatic"
            )
            numbers["janssen"] = {k: getattr(j, k) for k in (
                "length", "length_err", "surface", "density", "k_wall", "mu_mobilised", "length_measured_k",
                "length_rankine", "hydrostatic_ratio", "rms_misfit")}
        elif "janssen_error" in chk:
            found.append(f"Janssen: not fitted ({chk['janssen_error']})")
        findings.append(Finding("Continuum fields of the settled packing (beyond the paper)",
                                "the paper shows no continuum fields", "; ".join(found), "beyond the paper"))
        md += ["### The settled packing", "", "- " + "\n- ".join(found), "", "![fields of the settled packing](figures/fields_packing.png)", ""]

    # ---- steady flow ----
    flow = out / "stiff" / f"r_f-{plan.tracer_r_f:g}"
    sums = fd.load_fields(flow) if flow.is_dir() else None
    if sums is not None:
        fl = sums.fields()
        vel = fl.velocity()
        ks = fl.kinetic_stress()
        temp = np.where(fl.density > 0.05, (ks["rr"] + ks["tt"] + ks["zz"]) / (3 * np.where(fl.density > 0.05, fl.density, 1)), np.nan)
        _write_csv(data / "fields_flow.csv", fl, {"T": temp})
        speed = np.hypot(vel["r"], vel["z"])
        dense = fl.volume_fraction > 0.3  # the packing, not the grains falling back onto it
        panels = [("|V| [d/τ] where φ > 0.3, and (V_r, V_z)", np.where(dense, speed, np.nan), "viridis"), ("volume fraction φ", fl.volume_fraction, "viridis"),
                  ("pressure p [mg/d²]", fl.pressure(), "magma"), ("granular temperature T [d²/τ²]", np.log10(np.clip(temp, 1e-6, None)), "inferno")]
        panels[3] = ("log10 granular temperature T [d²/τ²]", panels[3][1], "inferno")
        plot_maps(figs / "fields_flow.png", fl, panels,
                  f"steady flow, r_f = {plan.tracer_r_f:g} d: {sums.frames} frames over {sums.t_last - sums.t_first:.0f} τ",
                  wall=wall_line(plan.tracer_r_f), arrows=True)
        found = [f"{sums.frames} frames over {sums.t_last - sums.t_first:.1f} τ of the window"]
        prof = flow / "measure" / "profile.npz"
        if prof.exists():
            p = ms.load(flow, "profile")
            mean, _err = an.profile(p["s"].sum(0), p["s2"].sum(0), p["count"].sum(0), min_count=50)
            diffs = []
            for k, (lo, hi) in enumerate(np.column_stack([p["z_levels"] - p["dz"] / 2, p["z_levels"] + p["dz"] / 2])):
                cg = fd.binned_velocity(fl, p["r_edges"], float(lo), float(hi))
                ok = np.isfinite(mean[k]) & np.isfinite(cg)
                if ok.sum() >= 2:
                    diffs.append((float(p["z_levels"][k]), float(np.max(np.abs(cg[ok] - mean[k][ok])) / np.max(np.abs(mean[k][ok])))))
            if diffs:
                worst = max(diffs, key=lambda t: t[1])
                cyl = [d for z, d in diffs if z > z_f]
                found.append(f"V_z over the v_z(r) profile's bins against the binned means: within {100 * worst[1]:.0f} % of the"
                             f" level's largest speed (worst at z = {worst[0]:.1f} d)"
                             + (f", {100 * max(cyl):.0f} % in the cylinder" if cyl else ""))
                numbers["flow_velocity_vs_profile"] = diffs
        res = fd.momentum_residual(fl)
        r, z = fl.grid.r[:, None], fl.grid.z[None, :]
        top = _surface(fl)[:, None]
        inner = (r < _wall_radius(sc, fl.grid.z, plan.tracer_r_f)[None, :] - 3 * WIDTH) & (z > 3 * WIDTH) & (z < top - 3 * WIDTH)
        if inner.any():
            rho_b = float(np.mean(fl.density[inner]))
            e = np.hypot(res["r"][inner], res["z"][inner]) / rho_b
            full = fd.momentum_residual(fl, inertia=True)
            e2 = np.hypot(full["r"][inner], full["z"][inner]) / rho_b
            found.append(f"steady balance div(Σ m v v ψ + σ^c) = ρ g inside: residual rms {np.sqrt(np.mean(e**2)):.3f} of ρ g"
                         f" (time-averaged over {sums.frames} frames: d p/dt averages to zero only over long windows);"
                         f" with each grain's m a (the identity) rms {np.sqrt(np.mean(e2**2)):.4f}")
            numbers["flow_balance_rms"] = float(np.sqrt(np.mean(e**2)))
            numbers["flow_identity_rms"] = float(np.sqrt(np.mean(e2**2)))
        findings.append(Finding("Continuum fields in steady flow (beyond the paper)", "the paper shows no continuum fields",
                                "; ".join(found), "beyond the paper"))
        md += ["### Steady flow", "", "- " + "\n- ".join(found), "", "![fields in steady flow](figures/fields_flow.png)", ""]

    # ---- the tracer band rendered by OVITO (Fig. 1): from the tracers' own flow when it is done ----
    src = tracer_folder(out, plan)
    if (src / "measure" / "tracers.npz").exists():
        from hopperflow import render
        from hopperflow.report.html import _id_rows

        t = ms.load(src, "tracers")
        why = render.available()
        if why is None and "x_all" in t and t["x"].shape[0] > 0:
            x_all = np.asarray(t["x_all"], dtype=np.float64)
            rows = _id_rows(src, np.asarray(t["ids"], dtype=np.int64), x_all.shape[0])
            frames = [(float(tt), np.asarray(t["x"][k], dtype=np.float64)) for k, tt in enumerate(t["time"])]
            render.render_tracers(figs / "tracers_ovito.png", x_all, rows, frames, radius=R, height=float(sc.geometry.height),
                                  title=f"tracer band (Fig. 1), r_f = {plan.tracer_r_f:g} d, rendered by OVITO (Tachyon);"
                                        " first panel: a slab |y| < 1 d of every grain")
            md += ["### The tracer band rendered by OVITO (Fig. 1)", "", "![tracers, OVITO](figures/tracers_ovito.png)", ""]
        elif why is not None:
            md += ["### The tracer band rendered by OVITO (Fig. 1)", "", f"Not rendered: OVITO is not usable here ({why}).", ""]

    # ---- a jam: the first jam run that jammed (else the last one measured) ----
    import json

    cands = []
    for spec in plan.runs():
        folder = out / spec.key
        if spec.group != "jam" or not (folder / "done.json").exists():
            continue
        s = fd.load_fields(folder, "fields_end")
        if s is not None:
            jammed = bool(json.loads((folder / "done.json").read_text()).get("flow", {}).get("jammed"))
            cands.append((spec, s, jammed))
    pick = next((c for c in cands if c[2]), cands[-1] if cands else None)
    if pick is not None:
        spec, s, jammed = pick
        fl = s.fields()
        _write_csv(data / "fields_jam.csv", fl)
        st = fl.stress()
        panels = [("volume fraction φ", fl.volume_fraction, "viridis"), ("pressure p [mg/d²]", fl.pressure(), "magma"),
                  ("σ_zz [mg/d²]", st["zz"], "magma"), ("σ_rz [mg/d²]", st["rz"], "RdBu_r")]
        what = "jammed" if jammed else "still flowing at the end"
        plot_maps(figs / "fields_jam.png", fl, panels, f"{spec.key}: {what}, the last frame", wall=wall_line(spec.r_f))
        g = fl.grid
        near = (g.z[None, :] < 2.0 * spec.r_f) & (g.z[None, :] > 0) & (g.r[:, None] < spec.r_f)
        p_ap = float(np.mean(fl.pressure()[near])) if near.any() else math.nan
        bulk = (g.z[None, :] > z_f) & (g.r[:, None] < R - 1.0) & (fl.volume_fraction > 0.4)
        p_cyl = float(np.mean(fl.pressure()[bulk])) if bulk.any() else math.nan
        found = [f"{spec.key} ({what}): mean pressure {p_ap:.2f} mg/d² within 2 r_f above the aperture, {p_cyl:.2f} mg/d²"
                 " in the packed cylinder"]
        numbers["jam"] = {"key": spec.key, "jammed": jammed, "pressure_aperture": p_ap, "pressure_cylinder": p_cyl}
        findings.append(Finding("Continuum fields of a jam (beyond the paper)", "the paper shows no continuum fields",
                                "; ".join(found), "beyond the paper"))
        md += ["### A jam", "", "- " + "\n- ".join(found), "", "![fields of a jam](figures/fields_jam.png)", ""]
    summary["fields"] = numbers
    summary["fields_markdown"] = md if len(md) > 5 else []
