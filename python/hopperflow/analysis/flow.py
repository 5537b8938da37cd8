"""The flow: rates from cumulative aperture counts, and Beverloo fits over apertures."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from hopperflow.analysis.uncertainty import FloatArray, block_average


@dataclass
class FlowRate:
    """Grains and mass through the aperture per tau over [t0, t1], with block errors."""

    rate: float
    """grains / tau"""
    error: float
    mass_rate: float
    """m / tau"""
    mass_error: float
    t0: float
    t1: float
    n_samples: int
    block_size: int


def flow_samples(rows: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(t, passages, mass) from the columns of a run's ``flow.csv`` (see :func:`load_run`)."""
    return rows["t_since_open"], rows["n_through"], rows["mass_through"]


def flow_rate(
    t: ArrayLike,
    count: ArrayLike,
    mass: ArrayLike | None = None,
    *,
    t0: float = 0.0,
    t1: float | None = None,
    block_size: int | None = None,
) -> FlowRate:
    """Flow rate from cumulative passages ``count(t)`` (and mass) sampled at increasing ``t``.

    The rate is (count(t1) - count(t0)) / (t1 - t0) over the samples within [t0, t1]; its
    error is the block-averaging error (:func:`block_average`) of the per-sample increments,
    which accounts for the correlation of the flow in time (bursts, intermittent arches).
    Samples need not be equally spaced: increments are divided by their intervals and
    weighted by them."""
    ta = np.asarray(t, dtype=np.float64)
    ca = np.asarray(count, dtype=np.float64)
    ma = ca if mass is None else np.asarray(mass, dtype=np.float64)
    hi = ta[-1] if t1 is None else t1
    sel = (ta >= t0 - 1e-9) & (ta <= hi + 1e-9)
    ts, cs, ms = ta[sel], ca[sel], ma[sel]
    if ts.size < 2:
        return FlowRate(math.nan, math.nan, math.nan, math.nan, t0, float(hi), int(ts.size), 0)
    span = float(ts[-1] - ts[0])
    rate = float(cs[-1] - cs[0]) / span
    mrate = float(ms[-1] - ms[0]) / span
    dt = np.diff(ts)
    # rate per sample, weighted by its interval: block-average dN and dt together
    mean_dt = float(dt.mean())
    dn = np.diff(cs) / mean_dt
    dm = np.diff(ms) / mean_dt
    if dn.size >= 4:
        bn = block_average(dn - rate * dt / mean_dt, block_size)
        bm = block_average(dm - mrate * dt / mean_dt, block_size)
        err, merr, bs = bn.error, bm.error, bn.block_size
    elif dn.size >= 2:
        err = float(np.std(dn, ddof=1) / math.sqrt(dn.size))
        merr = float(np.std(dm, ddof=1) / math.sqrt(dm.size))
        bs = 1
    else:
        err = merr = math.nan
        bs = 1
    return FlowRate(rate, err, mrate, merr, float(ts[0]), float(ts[-1]), int(ts.size), bs)


@dataclass
class BeverlooFit:
    """M = C (r_f - w d)^(5/2) fitted to flow rates against aperture radius."""

    C: float
    C_err: float
    w: float
    w_err: float
    cov: FloatArray
    chi2: float
    dof: int
    exponent: float
    n_points: int

    def predict(self, r_f: ArrayLike, d: float = 1.0) -> FloatArray:
        r = np.asarray(r_f, dtype=np.float64)
        out: FloatArray = self.C * np.clip(r - self.w * d, 0.0, None) ** self.exponent
        return out


def fit_beverloo(
    r_f: ArrayLike,
    M: ArrayLike,
    M_err: ArrayLike | None = None,
    *,
    d: float = 1.0,
    exponent: float = 2.5,
) -> BeverlooFit:
    """Weighted least-squares fit of M = C (r_f - w d)^exponent (Beverloo with the aperture
    radius; the paper finds w = 1.2, Nedderman's experiments w ~ 1.5).

    Points with M <= 0 (jammed) are left out. With errors, they weight the fit and the
    parameter errors are absolute (chi^2 is reported); without, the errors come from the
    scatter. The start values are those of the straight line M^(1/exponent) against r_f."""
    from scipy.optimize import curve_fit

    r = np.asarray(r_f, dtype=np.float64)
    m = np.asarray(M, dtype=np.float64)
    e = None if M_err is None else np.asarray(M_err, dtype=np.float64)
    keep = np.isfinite(m) & (m > 0)
    if e is not None:
        keep &= np.isfinite(e) & (e > 0)
    r, m = r[keep], m[keep]
    e = None if e is None else e[keep]
    if r.size < 2:
        raise ValueError(f"fit_beverloo needs at least 2 flowing apertures, got {r.size}")
    y = m ** (1.0 / exponent)
    slope, icpt = np.polyfit(r, y, 1)
    c0 = max(float(slope), 1e-12) ** exponent
    w0 = -float(icpt) / max(float(slope), 1e-12) / d

    def model(x: FloatArray, C: float, w: float) -> FloatArray:
        out: FloatArray = C * np.clip(x - w * d, 1e-12, None) ** exponent
        return out

    if r.size == 2:
        # exactly determined: the straight line through the two points
        cov = np.full((2, 2), math.nan)
        return BeverlooFit(c0, math.nan, w0, math.nan, cov, 0.0, 0, exponent, 2)
    popt, pcov = curve_fit(
        model,
        r,
        m,
        p0=[c0, min(w0, float(r.min()) / d - 1e-3)],
        sigma=e,
        absolute_sigma=e is not None,
        maxfev=20000,
    )
    resid = (m - model(r, *popt)) / (e if e is not None else 1.0)
    chi2 = float(np.sum(resid**2))
    perr = np.sqrt(np.diag(pcov))
    return BeverlooFit(
        float(popt[0]), float(perr[0]), float(popt[1]), float(perr[1]), pcov, chi2, int(r.size - 2), exponent, int(r.size)
    )
