"""The fields from the summed densities (density, velocity, stresses), the momentum balance, Janssen's\nsaturation, and the comparison with binned profiles."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow.fields.grid import FloatArray, Grid

# ---- the fields -------------------------------------------------------------------------------


def _d(f: FloatArray, h: float, axis: int, parity: int | None = None) -> FloatArray:
    """Fourth-order central derivative along ``axis``; along r (axis 0) with ghost cells
    mirrored about the axis with ``parity`` (+1 even, -1 odd), else second order at the ends."""
    g = np.moveaxis(f, axis, 0)
    n = g.shape[0]
    if parity is not None:
        pad = np.concatenate([parity * g[1::-1], g], axis=0)
        lo = 2
    else:
        pad = g
        lo = 0
    out = np.empty_like(g)
    p = pad
    if n >= 5:
        i = np.arange(n) + lo
        inner = (i - 2 >= 0) & (i + 2 < p.shape[0])
        ii = i[inner]
        out[inner] = (-p[ii + 2] + 8 * p[ii + 1] - 8 * p[ii - 1] + p[ii - 2]) / (12 * h)
        rest = ~inner
        if rest.any():
            out[rest] = np.gradient(g, h, axis=0)[rest]
    else:
        out = np.gradient(g, h, axis=0) if n > 1 else np.zeros_like(g)
    return np.moveaxis(out, 0, axis)


@dataclass
class Fields:
    """Time-averaged fields on a :class:`Grid` (each array (nr, nz)): see the module doc."""

    grid: Grid
    width: float
    frames: int
    sums: dict[str, FloatArray]
    t_first: float = math.nan
    t_last: float = math.nan
    min_density: float = 1e-3
    _cache: dict[str, FloatArray] = field(default_factory=dict, repr=False)

    @property
    def density(self) -> FloatArray:
        return self.sums["mass"]

    @property
    def volume_fraction(self) -> FloatArray:
        return self.sums["volume"]

    def velocity(self) -> dict[str, FloatArray]:
        """V_r, V_t, V_z = p / rho (NaN where rho < ``min_density``)."""
        rho = self.density
        ok = rho > self.min_density
        return {c: np.where(ok, self.sums[f"p_{c}"] / np.where(ok, rho, 1.0), np.nan) for c in ("r", "t", "z")}

    def kinetic_stress(self) -> dict[str, FloatArray]:
        """sum m v v psi - rho V V: rr, tt, zz, rz (= zr)."""
        vel = {k: np.nan_to_num(a) for k, a in self.velocity().items()}
        rho = self.density
        out = {
            "rr": self.sums["k_rr"] - rho * vel["r"] ** 2,
            "tt": self.sums["k_tt"] - rho * vel["t"] ** 2,
            "zz": self.sums["k_zz"] - rho * vel["z"] ** 2,
            "rz": self.sums["k_rz"] - rho * vel["r"] * vel["z"],
        }
        out["zr"] = out["rz"]
        return out

    def contact_stress(self, walls: bool = True) -> dict[str, FloatArray]:
        """Pairs' contact stress, plus the wall contacts' term (``walls``): rr, tt, zz, rz, zr."""
        return {
            c: self.sums[f"c_{c}"] + (self.sums[f"w_{c}"] if walls else 0.0) for c in ("rr", "tt", "zz", "rz", "zr")
        }

    def stress(self) -> dict[str, FloatArray]:
        """Total stress sigma^k + sigma^c (walls' term included)."""
        k, c = self.kinetic_stress(), self.contact_stress()
        return {a: k[a] + c[a] for a in c}

    def pressure(self) -> FloatArray:
        s = self.stress()
        p: FloatArray = (s["rr"] + s["tt"] + s["zz"]) / 3.0
        return p

    def integral(self, f: FloatArray) -> float:
        """int f dV over the grid (2 pi r dr dz)."""
        return float(np.sum(f * self.grid.cell_volume()))

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        arrays: dict[str, Any] = {f"sum_{k}": v for k, v in self.sums.items()}
        np.savez_compressed(
            p, grid=self.grid.as_array(), width=self.width, frames=self.frames,
            t_first=self.t_first, t_last=self.t_last, **arrays,
        )
        return p


def momentum_residual(
    fl: Fields, g: Sequence[float] = (0.0, 0.0, -1.0), traction: bool = True, inertia: bool = False
) -> dict[str, FloatArray]:
    """The momentum balance's residual, components r and z, on the grid:

    - default: div(sum m v v psi + sigma^c) - rho g - t, the balance of a static packing or of
      steady flow (d p / dt neglected: zero at rest, and on average in steady flow);
    - ``inertia=True``: div(sigma^c) - rho g - t + sum F_i psi (F_i the net force on grain i,
      m_i a_i), which holds at every instant whatever the motion: what is left is the
      numerical error (quadrature, finite differences, kernel cut-off).

    ``traction=False`` leaves out the walls' traction t (then it holds only away from the
    walls). Also returns the divergences ``div_r``, ``div_z``."""
    c = fl.contact_stress()
    if inertia:
        tot = c
    else:
        k = {a: fl.sums[f"k_{a}"] if a != "zr" else fl.sums["k_rz"] for a in ("rr", "tt", "zz", "rz", "zr")}
        tot = {a: k[a] + c[a] for a in k}
    h = fl.grid.h
    r = fl.grid.r[:, None]
    div_r = _d(tot["rr"], h, 0, +1) + _d(tot["rz"], h, 1) + (tot["rr"] - tot["tt"]) / r
    div_z = _d(tot["zr"], h, 0, -1) + _d(tot["zz"], h, 1) + tot["zr"] / r
    rho = fl.density
    gz = float(g[2])  # an axisymmetric field has no horizontal gravity
    res_r = div_r - (fl.sums["t_r"] if traction else 0.0)
    res_z = div_z - rho * gz - (fl.sums["t_z"] if traction else 0.0)
    if inertia:
        res_r = res_r + fl.sums["f_r"]
        res_z = res_z + fl.sums["f_z"]
    return {"r": res_r, "z": res_z, "div_r": div_r, "div_z": div_z}


# ---- Janssen ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Janssen:
    """sigma_zz averaged over the cross-section of the cylinder against depth below the free
    surface, fitted with Janssen's rho g lambda (1 - exp(-(z_s - z) / lambda))."""

    length: float
    """Fitted Janssen length lambda [d]."""
    length_err: float
    surface: float
    """Fitted z_s [d] (where the saturating curve starts)."""
    density: float
    """Mean density of the column [m/d^3] (measured, fixed in the fit)."""
    k_wall: float
    """Janssen's K measured: the walls' normal stress over the cross-section's mean sigma_zz."""
    mu_mobilised: float
    """Wall shear over wall normal stress in the column (the friction the wall uses)."""
    length_measured_k: float
    """R / (2 mu_mobilised K_wall): Janssen's formula with the measured K and friction."""
    length_rankine: float
    """R / (2 mu_w (1 - sin(atan mu))): the formula with Rankine's K and full wall friction."""
    hydrostatic_ratio: float
    """Mean sigma_zz at the bottom of the fitted range over rho g times its depth (1: no wall support)."""
    rms_misfit: float
    """RMS of (fit - data) over the data's largest value."""
    z: FloatArray
    sigma_zz: FloatArray


def janssen_fit(
    fl: Fields,
    radius: float,
    z_lo: float,
    z_hi: float | None = None,
    mu_wall: float = 0.5,
    g: float = 1.0,
    surface_margin: float | None = None,
) -> Janssen:
    """Fit Janssen's law to the column of a cylinder of ``radius`` between ``z_lo`` and the free
    surface (found as where the cross-section's volume fraction falls below half of its value in
    the column; ``surface_margin``, default 3 w, below it); K and the mobilised friction from
    the wall contacts' stress at the wall: sigma^w_rr and sigma^w_zr summed over the last
    cells inside the wall."""
    from scipy.optimize import curve_fit

    gr = fl.grid
    inside = gr.r < radius
    vol = gr.cell_volume()[inside]
    area = np.sum(vol, axis=0)
    sig = fl.contact_stress()
    szz = np.sum(sig["zz"][inside] * vol, axis=0) / area
    rho = np.sum(fl.density[inside] * vol, axis=0) / area
    phi = np.sum(fl.volume_fraction[inside] * vol, axis=0) / area
    z = gr.z
    col = (z > z_lo) & (phi > 0.3)
    if not col.any():
        raise ValueError("no packed column above z_lo")
    phi_col = float(np.median(phi[col]))
    top = z[(z > z_lo) & (phi > 0.5 * phi_col)].max()
    margin = 3.0 * fl.width if surface_margin is None else surface_margin
    hi = top - margin if z_hi is None else min(z_hi, top - margin)
    sel = (z >= z_lo) & (z <= hi)
    zs, ss = z[sel], szz[sel]
    rho_c = float(np.mean(rho[sel]))

    def model(zz: FloatArray, lam: float, z0: float) -> FloatArray:
        out: FloatArray = rho_c * g * lam * (1.0 - np.exp(-(z0 - zz) / lam))
        return out

    p, cov = curve_fit(model, zs, ss, p0=(radius, top), maxfev=20000)
    lam, z0 = float(p[0]), float(p[1])
    lam_err = float(math.sqrt(cov[0, 0])) if np.all(np.isfinite(cov)) else math.nan
    misfit = float(np.sqrt(np.mean((model(zs, lam, z0) - ss) ** 2)) / np.max(np.abs(ss)))
    k_wall, mu_mob = _wall_ratios(fl, radius, sel, szz)
    length_k = radius / (2.0 * mu_mob * k_wall) if mu_mob > 0 and k_wall > 0 else math.nan
    rankine = radius / (2.0 * mu_wall * (1.0 - math.sin(math.atan(mu_wall))))
    depth = z0 - zs[0]
    hyd = float(ss[0] / (rho_c * g * depth)) if depth > 0 else math.nan
    return Janssen(lam, lam_err, z0, rho_c, k_wall, mu_mob, length_k, rankine, hyd, misfit, zs, ss)


def vol_r(gr: Grid) -> FloatArray:
    """2 pi r h per radial cell (the cell's area in a horizontal plane over h)."""
    out: FloatArray = 2.0 * math.pi * gr.r * gr.h
    return out


def _wall_ratios(fl: Fields, radius: float, sel: NDArray[np.bool_], szz: FloatArray) -> tuple[float, float]:
    """K = (wall normal stress) / (mean sigma_zz) and mu = (wall shear) / (wall normal stress)
    over the heights ``sel``, from the walls' traction density t (the force the walls exert
    per volume, smeared over w about the contact points): integrated across the wall it is
    the force per wall area."""
    gr = fl.grid
    band = gr.r > radius - 3.0 * fl.width
    a = vol_r(gr)[band, None]
    # per unit height: sum over r of t * 2 pi r h (force per height); over 2 pi R: per area
    tn = -np.sum(fl.sums["t_r"][band] * a, axis=0) / (2.0 * math.pi * radius)
    ts = np.sum(fl.sums["t_z"][band] * a, axis=0) / (2.0 * math.pi * radius)
    n = float(np.sum(tn[sel]))
    s = float(np.sum(ts[sel]))
    k = n / float(np.sum(szz[sel])) if np.sum(szz[sel]) > 0 else math.nan
    mu = s / n if n > 0 else math.nan
    return k, mu


# ---- comparison with binned profiles -------------------------------------------------------------


def binned_velocity(fl: Fields, r_edges: Sequence[float], z_lo: float, z_hi: float) -> FloatArray:
    """The mass-weighted mean V_z of the cells in radial bins ``r_edges`` between heights z_lo
    and z_hi: int p_z dV / int rho dV over each bin (comparable with
    :class:`hopperflow.measure.VelocityProfile`'s bins)."""
    gr = fl.grid
    vol = gr.cell_volume()
    zsel = (gr.z >= z_lo) & (gr.z < z_hi)
    out = np.full(len(r_edges) - 1, np.nan)
    for k in range(len(r_edges) - 1):
        rs = (gr.r >= r_edges[k]) & (gr.r < r_edges[k + 1])
        m = np.sum((fl.density * vol)[np.ix_(rs, zsel)])
        if m > 0:
            out[k] = np.sum((fl.sums["p_z"] * vol)[np.ix_(rs, zsel)]) / m
    return out
