"""Analysis of hopper measurements: pure functions on numpy arrays (no engine needed).

Everything here works on arrays that :mod:`hopperflow.measure` records (or on synthetic data),
so the measurements of any run folder can be re-analysed from Python::

    from hopperflow import analysis as an
    data = an.load_run("runs/reproduce/stiff/r_f-3")        # arrays of every measurement
    f = data["forces"]["fnorm"]; P = an.distribution(f / f.mean(), bins=40, range_=(0, 5))
    rate = an.flow_rate(*an.flow_samples(data["flow"]), t0=10.0)

Units are the paper's (d, m, tau = sqrt(d/g)). Contents:

- uncertainties: :func:`block_average` (Flyvbjerg-Petersen blocking with the automatic block
  choice of Lee et al. 2011), :func:`jackknife_blocks`;
- flow: :func:`flow_rate` (grains and mass per tau from cumulative counts, with the block
  error), :func:`fit_beverloo` (M = C (r_f - w d)^(5/2), C and w with errors);
- distributions: :func:`distribution` (histogram density with Poisson errors, optionally of
  the values normalised by their mean, as P(f) and P(i)), :func:`log_distribution`,
  :func:`fraction_below` (the weight at small f, with a block error), :func:`tail_fit`
  (log P = a - b x^c on a histogram: c = 1 exponential, c > 1 faster than exponential),
  :func:`tail_test` (the same family by maximum likelihood on the values, the exponential
  tested against it by the likelihood ratio: faster, slower or exponential, with a p-value),
  :func:`power_law_mle` and :func:`power_law_binned` (P(tau_c) ~ tau_c^-alpha),
  :func:`windows_over_time` (P(f) over time), :func:`trend` (a weighted slope with error);
- space: :func:`bin_profile` / :func:`profile` (v_z(r) in height bands),
  :func:`pair_correlation` (periodic box), :func:`relative_pair_correlation` (a subset
  against all points, free of edge effects), :func:`subset_clustering_test` (are the most
  rapidly colliding grains closer to each other than random grains?),
  :func:`rapid_collider_test` (that test on the collision counts of a run);
- run folders: :func:`load_run`, :func:`flow_samples`.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BeverlooFit",
    "BlockResult",
    "ClusteringTest",
    "Distribution",
    "FlowRate",
    "PowerLawFit",
    "RapidColliders",
    "TailFit",
    "TailTest",
    "bin_profile",
    "block_average",
    "distribution",
    "fit_beverloo",
    "flow_rate",
    "flow_samples",
    "fraction_below",
    "height_radius_strata",
    "jackknife_blocks",
    "load_run",
    "log_distribution",
    "pair_correlation",
    "power_law_binned",
    "power_law_mle",
    "profile",
    "rapid_collider_test",
    "relative_pair_correlation",
    "subset_clustering_test",
    "tail_fit",
    "tail_test",
    "trend",
    "windows_over_time",
]

FloatArray = NDArray[np.float64]


# ---- uncertainties ----------------------------------------------------------------------------


@dataclass
class BlockResult:
    """Mean of a correlated series and its standard error from block averaging."""

    mean: float
    error: float
    """Standard error of the mean at the chosen blocking level."""
    block_size: int
    """Samples per block at that level."""
    n_blocks: int
    naive_error: float
    """std / sqrt(n): the error if the samples were independent."""
    levels: list[tuple[int, float, float]]
    """(block size, error estimate, error of that estimate) at every blocking level."""

    @property
    def inefficiency(self) -> float:
        """(error / naive error)^2: about 1 + 2 x (integrated autocorrelation time)."""
        return (self.error / self.naive_error) ** 2 if self.naive_error > 0 else 1.0


def block_average(x: ArrayLike, block_size: int | None = None) -> BlockResult:
    """Mean and standard error of a (possibly correlated) 1-D series by block averaging.

    The series is repeatedly halved by averaging neighbouring pairs (Flyvbjerg & Petersen,
    J. Chem. Phys. 91, 461 (1989)); the error at each level is std(block means) /
    sqrt(n_blocks). Without ``block_size`` the level is chosen automatically as the smallest
    block size B with B^3 > 2 n (s_B / s_1)^4 (Lee, Drummond & Needs, PRB 83, 245107 (2011)),
    falling back to the largest level with at least 4 blocks. With ``block_size`` the series is
    cut into blocks of that many samples (the remainder at the end is dropped).
    """
    a = np.asarray(x, dtype=np.float64).ravel()
    n = a.size
    if n == 0:
        return BlockResult(math.nan, math.nan, 0, 0, math.nan, [])
    mean = float(a.mean())
    if n == 1:
        return BlockResult(mean, math.nan, 1, 1, math.nan, [])
    naive = float(a.std(ddof=1) / math.sqrt(n))
    if block_size is not None:
        b = int(block_size)
        if b < 1:
            raise ValueError(f"block_size = {block_size} must be >= 1")
        nb = n // b
        if nb < 2:
            raise ValueError(f"block_size = {b} leaves {nb} block(s) of a series of {n}; need >= 2")
        blocks = a[: nb * b].reshape(nb, b).mean(axis=1)
        err = float(blocks.std(ddof=1) / math.sqrt(nb))
        return BlockResult(mean, err, b, nb, naive, [(b, err, err / math.sqrt(2 * (nb - 1)))])
    levels: list[tuple[int, float, float]] = []
    cur = a
    size = 1
    while cur.size >= 4:
        nb = cur.size
        err = float(cur.std(ddof=1) / math.sqrt(nb))
        levels.append((size, err, err / math.sqrt(2 * (nb - 1))))
        m = nb // 2
        cur = 0.5 * (cur[0 : 2 * m : 2] + cur[1 : 2 * m : 2])
        size *= 2
    s1 = levels[0][1]
    chosen = len(levels) - 1
    for k, (b, err, _) in enumerate(levels):
        ratio = err / s1 if s1 > 0 else 1.0
        if b**3 > 2 * n * ratio**4:
            chosen = k
            break
    b, err, _ = levels[chosen]
    return BlockResult(mean, err, b, n // b, naive, levels)


def jackknife_blocks(
    numer: ArrayLike, denom: ArrayLike, n_blocks: int = 10
) -> tuple[float, float]:
    """Ratio sum(numer) / sum(denom) and its jackknife error over ``n_blocks`` contiguous
    blocks of the entries (e.g. per-frame counts of frames in time order)."""
    nu = np.asarray(numer, dtype=np.float64).ravel()
    de = np.asarray(denom, dtype=np.float64).ravel()
    if nu.shape != de.shape:
        raise ValueError("numer and denom must have the same length")
    tot_n, tot_d = float(nu.sum()), float(de.sum())
    ratio = tot_n / tot_d if tot_d > 0 else math.nan
    k = min(int(n_blocks), nu.size)
    if k < 2:
        return ratio, math.nan
    bounds = np.linspace(0, nu.size, k + 1).round().astype(int)
    bn = np.array([nu[bounds[i] : bounds[i + 1]].sum() for i in range(k)])
    bd = np.array([de[bounds[i] : bounds[i + 1]].sum() for i in range(k)])
    keep = (tot_d - bd) > 0
    loo = (tot_n - bn[keep]) / (tot_d - bd[keep])
    kk = loo.size
    if kk < 2:
        return ratio, math.nan
    err = math.sqrt((kk - 1) / kk * float(np.sum((loo - loo.mean()) ** 2)))
    return ratio, err


# ---- flow -------------------------------------------------------------------------------------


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


# ---- distributions ----------------------------------------------------------------------------


@dataclass
class Distribution:
    """A probability density estimated by a histogram."""

    x: FloatArray
    """bin centres"""
    edges: FloatArray
    p: FloatArray
    """density: count / (n_total width)"""
    err: FloatArray
    """Poisson error of the density"""
    count: NDArray[np.int64]
    n: int
    """values in the sample (in range or not)"""
    scale: float
    """the values were divided by this (their mean when normalised, else 1)"""

    def as_columns(self) -> dict[str, FloatArray]:
        return {
            "x": self.x,
            "lo": self.edges[:-1],
            "hi": self.edges[1:],
            "p": self.p,
            "err": self.err,
            "count": self.count.astype(np.float64),
        }


def distribution(
    values: ArrayLike,
    bins: int | ArrayLike = 50,
    range_: tuple[float, float] | None = None,
    *,
    normalize: bool = False,
    weights_scale: float | None = None,
) -> Distribution:
    """Histogram density of ``values`` with Poisson errors.

    With ``normalize`` the values are divided by their mean first (f = F / <F>,
    i = I / <I>); ``weights_scale`` divides by a given scale instead. The density is
    count / (n width) with n the number of all values, so the density integrates to the
    fraction inside the range (1 when the range covers every value)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    scale = 1.0
    if weights_scale is not None:
        scale = float(weights_scale)
    elif normalize:
        scale = float(v.mean()) if v.size else 1.0
    if scale != 1.0 and scale > 0:
        v = v / scale
    if isinstance(bins, int):
        lo, hi = range_ if range_ is not None else ((float(v.min()), float(v.max())) if v.size else (0.0, 1.0))
        edges = np.linspace(lo, hi, bins + 1)
    else:
        edges = np.asarray(bins, dtype=np.float64)
    count, _ = np.histogram(v, bins=edges)
    width = np.diff(edges)
    n = max(v.size, 1)
    p = count / (n * width)
    err = np.sqrt(count) / (n * width)
    return Distribution(0.5 * (edges[:-1] + edges[1:]), edges, p, err, count.astype(np.int64), int(v.size), scale)


def log_distribution(
    values: ArrayLike, n_bins: int = 30, x_min: float | None = None, x_max: float | None = None
) -> Distribution:
    """Histogram density on logarithmic bins (for P(tau_c) and other broad distributions);
    x is the geometric centre of each bin. Values <= 0 are left out of the bins but counted
    in n."""
    v = np.asarray(values, dtype=np.float64).ravel()
    pos = v[v > 0]
    lo = x_min if x_min is not None else (float(pos.min()) if pos.size else 1.0)
    hi = x_max if x_max is not None else (float(pos.max()) if pos.size else 10.0)
    if hi <= lo:
        hi = lo * 10.0
    edges = np.geomspace(lo, hi * (1 + 1e-12), n_bins + 1)
    d = distribution(v, edges)
    d.x = np.sqrt(edges[:-1] * edges[1:])
    return d


def fraction_below(
    values: ArrayLike,
    threshold: float,
    groups: ArrayLike | None = None,
    *,
    normalize: bool = True,
    n_blocks: int = 10,
) -> tuple[float, float]:
    """Fraction of the values (divided by their mean with ``normalize``) below ``threshold``:
    the weight of P(f) at small f, a single number to compare between runs.

    The error is a jackknife over ``n_blocks`` contiguous blocks of ``groups`` (e.g. the
    frame index of each contact, so that contacts of one frame, which are correlated, stay
    together); without groups, the binomial error sqrt(p (1 - p) / n)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return math.nan, math.nan
    if normalize:
        v = v / v.mean()
    below = v < threshold
    if groups is None:
        p = float(below.mean())
        return p, math.sqrt(p * (1 - p) / v.size)
    g = np.asarray(groups).ravel()
    uniq, inv = np.unique(g, return_inverse=True)
    nb = np.bincount(inv, weights=below.astype(np.float64), minlength=uniq.size)
    nt = np.bincount(inv, minlength=uniq.size).astype(np.float64)
    return jackknife_blocks(nb, nt, n_blocks)


@dataclass
class TailFit:
    """log P(x) = a - b x^c fitted for x >= x_min: c = 1 is an exponential tail, c > 1 falls
    faster than exponential (a Gaussian has c = 2)."""

    a: float
    b: float
    c: float
    c_err: float
    x_min: float
    n_bins: int
    exp_rate: float
    """b of the pure exponential fit (c fixed at 1)"""
    exp_rate_err: float


def tail_fit(dist: Distribution, x_min: float = 1.0, min_count: int = 5) -> TailFit:
    """Fit the tail of a distribution (bins with x >= x_min and at least ``min_count``
    entries), weighting log P by its Poisson error 1/sqrt(count)."""
    from scipy.optimize import curve_fit

    sel = (dist.x >= x_min) & (dist.count >= min_count)
    x, p, cnt = dist.x[sel], dist.p[sel], dist.count[sel]
    if x.size < 4:
        return TailFit(math.nan, math.nan, math.nan, math.nan, x_min, int(x.size), math.nan, math.nan)
    y = np.log(p)
    s = 1.0 / np.sqrt(cnt)
    (b_lin, a_lin), cov_lin = np.polyfit(x, y, 1, w=1 / s, cov="unscaled")
    exp_rate, exp_err = -float(b_lin), float(math.sqrt(cov_lin[0, 0]))

    def model(xx: FloatArray, a: float, b: float, c: float) -> FloatArray:
        out: FloatArray = a - b * xx**c
        return out

    try:
        popt, pcov = curve_fit(model, x, y, p0=[float(a_lin), max(exp_rate, 1e-3), 1.0], sigma=s, maxfev=20000)
        c_err = float(np.sqrt(pcov[2, 2])) if np.all(np.isfinite(pcov)) else math.nan
        return TailFit(float(popt[0]), float(popt[1]), float(popt[2]), c_err, x_min, int(x.size), exp_rate, exp_err)
    except (RuntimeError, ValueError):
        return TailFit(float(a_lin), exp_rate, math.nan, math.nan, x_min, int(x.size), exp_rate, exp_err)


@dataclass
class TailTest:
    """The tail x >= x_min of a sample against the nested family p(x) ~ exp(-b x^c) (the
    paper's log P = a - b x^c, normalised on [x_min, inf)), fitted by maximum likelihood on the
    values themselves, not on a histogram: c = 1 is an exponential tail, c > 1 falls faster and
    c < 1 slower. The exponential (c fixed at 1) is tested against the free c by the likelihood
    ratio ``lr`` = 2 (logL_c - logL_exp), chi-squared with one degree of freedom under the
    exponential (Wilks); ``c_lo``..``c_hi`` is the profile-likelihood 95 % interval of c."""

    n: int
    x_min: float
    c: float
    c_lo: float
    c_hi: float
    b: float
    exp_rate: float
    """The exponential's rate (c = 1): b for the tail p ~ exp(-b x)."""
    lr: float
    p_value: float
    """Probability of a likelihood ratio at least ``lr`` were the tail exponential."""

    def verdict(self, level: float = 0.05) -> str:
        """"faster", "slower" (than exponential, at significance ``level``), "exponential"
        (not distinguishable from it) or "undetermined" (too few values)."""
        if not math.isfinite(self.p_value):
            return "undetermined"
        if self.p_value >= level:
            return "exponential"
        return "faster" if self.c > 1 else "slower"


def _tail_loglik(x: FloatArray, x_min: float, b: float, c: float) -> float:
    """log-likelihood of p(x) = exp(-b x^c) / Z on [x_min, inf), Z = Gamma(1/c, b x_min^c) /
    (c b^(1/c)) (upper incomplete gamma)."""
    from scipy.special import gammaincc, gammaln

    if not (b > 0 and c > 0):
        return -math.inf
    s = 1.0 / c
    q = float(gammaincc(s, b * x_min**c))
    if not q > 0:
        return -math.inf
    log_z = gammaln(s) + math.log(q) - math.log(c) - s * math.log(b)
    return float(-b * np.sum(x**c) - x.size * log_z)


def tail_test(values: ArrayLike, x_min: float = 1.0, min_n: int = 30) -> TailTest:
    """:class:`TailTest` of the values >= ``x_min`` (``min_n`` of them at least, else NaN)."""
    from scipy.optimize import brentq, minimize_scalar
    from scipy.stats import chi2

    v = np.asarray(values, dtype=np.float64).ravel()
    x = v[np.isfinite(v) & (v >= x_min)]
    nan = math.nan
    if x.size < min_n or x_min <= 0:
        return TailTest(int(x.size), x_min, nan, nan, nan, nan, nan, nan, nan)

    def best_b(c: float) -> tuple[float, float]:
        """(b, logL) maximising the likelihood at fixed c (b on a log scale)."""
        # the moment estimate of b for a start: mean of x^c - x_min^c ~ 1/b for c near 1
        scale = float(np.mean(x**c - x_min**c)) or 1e-12
        lo, hi = math.log(1e-3 / scale), math.log(1e3 / scale)
        r = minimize_scalar(lambda lb: -_tail_loglik(x, x_min, math.exp(lb), c), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-10})
        return math.exp(float(r.x)), -float(r.fun)

    b_exp, l_exp = best_b(1.0)
    rc = minimize_scalar(lambda lc: -best_b(math.exp(lc))[1], bounds=(math.log(0.05), math.log(20.0)),
                         method="bounded", options={"xatol": 1e-8})
    c_hat = math.exp(float(rc.x))
    b_hat, l_hat = best_b(c_hat)
    if l_exp > l_hat:  # the optimiser stopped short of c = 1
        c_hat, b_hat, l_hat = 1.0, b_exp, l_exp
    lr = max(0.0, 2.0 * (l_hat - l_exp))
    cut = 0.5 * float(chi2.ppf(0.95, 1))

    def gap(lc: float) -> float:
        return l_hat - best_b(math.exp(lc))[1] - cut

    lc_hat = math.log(c_hat)
    lo_end, hi_end = math.log(0.05), math.log(20.0)
    c_lo = math.exp(brentq(gap, lo_end, lc_hat)) if gap(lo_end) > 0 else 0.05
    c_hi = math.exp(brentq(gap, lc_hat, hi_end)) if gap(hi_end) > 0 else 20.0
    return TailTest(int(x.size), x_min, c_hat, c_lo, c_hi, b_hat, b_exp, lr, float(chi2.sf(lr, 1)))


@dataclass
class PowerLawFit:
    """P(x) ~ x^-alpha for x_min <= x <= x_max (maximum likelihood)."""

    alpha: float
    alpha_err: float
    x_min: float
    x_max: float
    n: int


def power_law_mle(values: ArrayLike, x_min: float, x_max: float | None = None) -> PowerLawFit:
    """Maximum-likelihood exponent of a power law P(x) ~ x^-alpha on [x_min, x_max]
    (Clauset, Shalizi & Newman 2009 for x_max = inf; the truncated likelihood, solved
    numerically, for a finite x_max). The error is the Fisher-information one."""
    v = np.asarray(values, dtype=np.float64).ravel()
    hi = math.inf if x_max is None else float(x_max)
    v = v[(v >= x_min) & (v <= hi)]
    n = int(v.size)
    if n < 2:
        return PowerLawFit(math.nan, math.nan, x_min, hi, n)
    mean_log = float(np.mean(np.log(v / x_min)))
    if not math.isfinite(hi):
        alpha = 1.0 + 1.0 / mean_log
        return PowerLawFit(alpha, (alpha - 1.0) / math.sqrt(n), x_min, hi, n)
    from scipy.optimize import brentq

    L = math.log(hi / x_min)

    def dlogl(alpha: float) -> float:
        # d/d alpha of the mean log-likelihood of the truncated power law
        s = alpha - 1.0
        if abs(s) < 1e-9:
            return -mean_log + L / 2.0
        return 1.0 / s - L * math.exp(-s * L) / (1.0 - math.exp(-s * L)) - mean_log

    try:
        alpha = brentq(dlogl, -10.0, 20.0)
    except ValueError:
        return PowerLawFit(math.nan, math.nan, x_min, hi, n)
    s = alpha - 1.0
    # Fisher information per sample: 1/s^2 - L^2 e^{-sL} / (1 - e^{-sL})^2
    q = math.exp(-s * L)
    info = (1.0 / s**2 - L**2 * q / (1 - q) ** 2) if abs(s) > 1e-6 else L**2 / 12.0
    err = 1.0 / math.sqrt(n * info) if info > 0 else math.nan
    return PowerLawFit(float(alpha), err, x_min, hi, n)


# ---- space ------------------------------------------------------------------------------------


def bin_profile(
    r: ArrayLike, z: ArrayLike, value: ArrayLike, r_edges: ArrayLike, z_edges: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Sums of ``value``, of its square, and counts in (z, r) bins: three (nz, nr) arrays,
    to be added up over frames and turned into a profile by :func:`profile`."""
    re = np.asarray(r_edges, dtype=np.float64)
    ze = np.asarray(z_edges, dtype=np.float64)
    zz, rr, vv = (np.asarray(a, dtype=np.float64).ravel() for a in (z, r, value))
    s, _, _ = np.histogram2d(zz, rr, bins=(ze, re), weights=vv)
    s2, _, _ = np.histogram2d(zz, rr, bins=(ze, re), weights=vv * vv)
    c, _, _ = np.histogram2d(zz, rr, bins=(ze, re))
    return s, s2, c


def profile(s: ArrayLike, s2: ArrayLike, c: ArrayLike, min_count: int = 1) -> tuple[FloatArray, FloatArray]:
    """Mean and standard error (of the samples, as if independent) per bin from
    :func:`bin_profile` sums; NaN where fewer than ``min_count`` samples."""
    sa, s2a, ca = (np.asarray(a, dtype=np.float64) for a in (s, s2, c))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sa / ca
        var = s2a / ca - mean**2
        err = np.sqrt(np.clip(var, 0, None) / np.maximum(ca - 1, 1))
    bad = ca < min_count
    mean[bad] = np.nan
    err[bad] = np.nan
    return mean, err


def _pair_histogram(points: FloatArray, r_edges: FloatArray, box: FloatArray | None = None) -> FloatArray:
    """Unordered pairs of points with distance in each [r_edges[k], r_edges[k+1]) (minimum
    image in a periodic ``box``), by cumulative neighbour counts of a k-d tree."""
    from scipy.spatial import cKDTree

    n = points.shape[0]
    if n < 2:
        return np.zeros(r_edges.size - 1)
    if box is not None:
        tree = cKDTree(np.mod(points, box), boxsize=box)
    else:
        tree = cKDTree(points)
    # ordered pairs within r (each point with itself included), strictly below r
    radii = np.nextafter(r_edges, -np.inf)
    cum = tree.count_neighbors(tree, np.clip(radii, 0.0, None), cumulative=True).astype(np.float64)
    pairs_within = 0.5 * (cum - n)
    pairs_within[r_edges <= 0] = 0.0
    out: FloatArray = np.diff(pairs_within)
    return out


def pair_correlation(points: ArrayLike, r_edges: ArrayLike, box: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """g(r) of points in a periodic box of side lengths ``box`` (each at least 2 r_max):
    1 for uniform random points. Returns (g, Poisson error)."""
    p = np.asarray(points, dtype=np.float64)
    b = np.asarray(box, dtype=np.float64)
    re = np.asarray(r_edges, dtype=np.float64)
    n = p.shape[0]
    h = _pair_histogram(p, re, b)
    shell = 4.0 / 3.0 * math.pi * (re[1:] ** 3 - re[:-1] ** 3)
    expected = 0.5 * n * (n - 1) / float(np.prod(b)) * shell
    g = h / expected
    return g, np.sqrt(h) / expected


def relative_pair_correlation(
    subset: ArrayLike, all_points: ArrayLike, r_edges: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Pair correlation of a subset of points relative to all of them: the histogram of
    subset pair distances per subset pair, divided by that of all pairs per pair. Walls, the
    hopper's shape and the packing's own structure cancel: a subset chosen at random has 1 at
    every r (within the returned Poisson error); > 1 at small r means the subset clusters."""
    s = np.asarray(subset, dtype=np.float64)
    a = np.asarray(all_points, dtype=np.float64)
    re = np.asarray(r_edges, dtype=np.float64)
    ns, na = s.shape[0], a.shape[0]
    hs = _pair_histogram(s, re)
    ha = _pair_histogram(a, re)
    ps = 0.5 * ns * (ns - 1)
    pa = 0.5 * na * (na - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        base = ha / pa
        g = (hs / ps) / base
        err = np.sqrt(hs) / ps / base
    return g, err


@dataclass
class ClusteringTest:
    """Are the points of a subset closer to each other than random subsets of the same size?"""

    statistic: float
    """pairs of subset points within r_close of each other"""
    null_mean: float
    null_std: float
    z: float
    p_value: float
    """fraction of random subsets with at least as many close pairs (one-sided)"""
    n_subset: int
    n_all: int
    r_close: float
    n_random: int


def subset_clustering_test(
    all_points: ArrayLike,
    subset_index: ArrayLike,
    r_close: float = 1.2,
    n_random: int = 200,
    seed: int = 0,
    strata: ArrayLike | None = None,
    r_min: float = 0.0,
) -> ClusteringTest:
    """Permutation test of spatial correlation: the number of pairs of subset points (e.g.
    the most rapidly colliding grains) within ``r_close`` (1.2 d: touching neighbours),
    against the same number for ``n_random`` random subsets of equal size drawn from all the
    points (e.g. every grain in the funnel). The paper reports no obvious correlation.

    With ``strata`` (a label per point, e.g. a bin of height and radius), each random subset
    has as many points in every stratum as the subset itself: the test then asks whether the
    subset's points touch each other more often than the large-scale variation of their
    density (rapid colliders gather near the aperture) explains.

    With ``r_min`` > 0 the pairs counted are those at r_min <= r < r_close (a shell beyond
    contact: every collision counts for both grains, so grains that collide often touch each
    other more often than others by construction; strings or clusters show beyond it)."""
    from scipy.spatial import cKDTree

    a = np.asarray(all_points, dtype=np.float64)
    idx = np.asarray(subset_index)
    if idx.dtype == bool:
        idx = np.flatnonzero(idx)
    k = int(idx.size)
    tree = cKDTree(a)
    pairs = tree.query_pairs(r_close, output_type="ndarray")
    if r_min > 0 and pairs.size:
        dist = np.linalg.norm(a[pairs[:, 0]] - a[pairs[:, 1]], axis=1)
        pairs = pairs[dist >= r_min]
    mark = np.zeros(a.shape[0], dtype=bool)

    def close_pairs(sel: NDArray[Any]) -> int:
        mark[:] = False
        mark[sel] = True
        return int(np.count_nonzero(mark[pairs[:, 0]] & mark[pairs[:, 1]])) if pairs.size else 0

    obs = close_pairs(idx)
    rng = np.random.default_rng(seed)
    if strata is None:
        draws = [rng.choice(a.shape[0], size=k, replace=False) for _ in range(n_random)]
    else:
        lab = np.asarray(strata).ravel()
        groups = {g: np.flatnonzero(lab == g) for g in np.unique(lab[idx])}
        want = {g: int(np.count_nonzero(lab[idx] == g)) for g in groups}
        draws = [
            np.concatenate([rng.choice(groups[g], size=want[g], replace=False) for g in groups])
            for _ in range(n_random)
        ]
    null = np.array([close_pairs(d) for d in draws])
    mu, sd = float(null.mean()), float(null.std(ddof=1)) if n_random > 1 else math.nan
    z = (obs - mu) / sd if sd > 0 else math.nan
    p = float((np.count_nonzero(null >= obs) + 1) / (n_random + 1))
    return ClusteringTest(float(obs), mu, sd, z, p, k, int(a.shape[0]), r_close, n_random)


def power_law_binned(
    edges: ArrayLike, counts: ArrayLike, x_min: float, x_max: float | None = None
) -> PowerLawFit:
    """Maximum-likelihood exponent of P(x) ~ x^-alpha from a histogram (``counts`` in bins with
    ``edges``), using the bins inside [x_min, x_max]: the multinomial likelihood of the counts
    with bin probabilities proportional to the integral of x^-alpha over each bin. For the
    on-the-fly histograms of collision intervals (:class:`hopperflow.measure.IntervalRecorder`)."""
    from scipy.optimize import minimize_scalar

    e = np.asarray(edges, dtype=np.float64)
    c = np.asarray(counts, dtype=np.float64)
    hi = math.inf if x_max is None else float(x_max)
    sel = (e[:-1] >= x_min * (1 - 1e-9)) & (e[1:] <= hi * (1 + 1e-9))
    lo_e, hi_e, n = e[:-1][sel], e[1:][sel], c[sel]
    total = float(n.sum())
    if total < 2 or lo_e.size < 2:
        return PowerLawFit(math.nan, math.nan, x_min, hi, int(total))

    def neg_logl(alpha: float) -> float:
        s = 1.0 - alpha
        if abs(s) < 1e-9:
            w = np.log(hi_e / lo_e)
        else:
            w = (hi_e**s - lo_e**s) / s
        w = np.clip(w, 1e-300, None)
        return -float(np.sum(n * np.log(w / w.sum())))

    res = minimize_scalar(neg_logl, bounds=(-5.0, 10.0), method="bounded", options={"xatol": 1e-6})
    a = float(res.x)
    h = 1e-4
    curv = (neg_logl(a + h) - 2 * neg_logl(a) + neg_logl(a - h)) / h**2
    err = 1.0 / math.sqrt(curv) if curv > 0 else math.nan
    return PowerLawFit(a, err, float(lo_e[0]), float(hi_e[-1]), int(total))


@dataclass
class RapidColliders:
    """The most rapidly colliding grains of each time window against all grains of the region."""

    tests: list[ClusteringTest]
    """one permutation test per window"""
    z: float
    """combined z: sum(observed - null mean) / sqrt(sum null variance)"""
    observed: float
    expected: float
    g_r: FloatArray
    """relative pair correlation of the rapid colliders (pooled over windows)"""
    g_err: FloatArray
    r_edges: FloatArray
    counts: FloatArray
    """collisions of every selected grain in its window (all windows pooled)"""
    rapid_counts: FloatArray
    g_strat: FloatArray | None = None
    """with ``strata``: the rapid colliders' pair histogram relative to that of random grains of
    the same strata (1 at every r: no correlation beyond the strata's density variation)"""
    g_strat_err: FloatArray | None = None
    z_rapid: float = math.nan
    """mean height of the rapid colliders (pooled)"""
    z_all: float = math.nan
    """mean height of all grains inside (pooled)"""


def rapid_collider_test(
    collisions: ArrayLike,
    x: ArrayLike,
    inside: Any,
    *,
    fraction: float = 0.05,
    r_close: float = 1.2,
    r_edges: ArrayLike | None = None,
    n_random: int = 200,
    seed: int = 0,
    strata: Any | None = None,
    r_min: float = 0.0,
) -> RapidColliders:
    """Are the most rapidly colliding grains spatially correlated? For each pair of consecutive
    frames of cumulative per-grain collision counts ``collisions`` (F, N) with positions ``x``
    (F, N, 3), the grains inside the region (``inside(x_frame) -> bool mask``, at the end of
    the window) with the top ``fraction`` of collisions in between are tested against random
    subsets of the grains inside (:func:`subset_clustering_test`), and their pair correlation
    relative to all grains inside is pooled over windows (:func:`relative_pair_correlation`).
    ``strata(x_inside) -> labels`` makes the random subsets keep the subset's count per label
    (see :func:`subset_clustering_test`), e.g. :func:`height_radius_strata`."""
    c = np.asarray(collisions, dtype=np.float64)
    xs = np.asarray(x, dtype=np.float64)
    re = np.linspace(0.0, 5.0, 11) if r_edges is None else np.asarray(r_edges, dtype=np.float64)
    tests: list[ClusteringTest] = []
    hs = np.zeros(re.size - 1)
    ha = np.zeros(re.size - 1)
    ps = pa = 0.0
    all_counts: list[FloatArray] = []
    rapid: list[FloatArray] = []
    z_r: list[FloatArray] = []
    z_a: list[FloatArray] = []
    hn = np.zeros(re.size - 1)
    rng = np.random.default_rng(seed)
    for k in range(1, c.shape[0]):
        dc = c[k] - c[k - 1]
        mask = np.asarray(inside(xs[k]), dtype=bool) & (dc >= 0)
        idx = np.flatnonzero(mask)
        if idx.size < 20:
            continue
        m = max(2, round(fraction * idx.size))
        order = np.argsort(-dc[idx], kind="stable")
        top = idx[order[:m]]
        pts = xs[k][idx]
        pos_in_sub = np.searchsorted(idx, top)
        lab = None if strata is None else strata(pts)
        tests.append(subset_clustering_test(pts, pos_in_sub, r_close, n_random, seed + k, lab, r_min))
        if lab is not None:
            # pair histogram of random grains of the same strata, averaged over draws
            groups = {g: np.flatnonzero(lab == g) for g in np.unique(lab[pos_in_sub])}
            want = {g: int(np.count_nonzero(lab[pos_in_sub] == g)) for g in groups}
            n_g = 20
            for _ in range(n_g):
                d = np.concatenate([rng.choice(groups[g], size=want[g], replace=False) for g in groups])
                hn += _pair_histogram(pts[d], re) / n_g
        hs += _pair_histogram(xs[k][top], re)
        ha += _pair_histogram(pts, re)
        ps += 0.5 * m * (m - 1)
        pa += 0.5 * idx.size * (idx.size - 1)
        all_counts.append(dc[idx])
        rapid.append(dc[top])
        z_r.append(xs[k][top, 2])
        z_a.append(pts[:, 2])
    obs = float(sum(t.statistic for t in tests))
    exp = float(sum(t.null_mean for t in tests))
    var = float(sum(t.null_std**2 for t in tests if math.isfinite(t.null_std)))
    z = (obs - exp) / math.sqrt(var) if var > 0 else math.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        base = ha / pa if pa > 0 else np.full(re.size - 1, math.nan)
        g = (hs / ps) / base if ps > 0 else np.full(re.size - 1, math.nan)
        ge = np.sqrt(hs) / ps / base if ps > 0 else np.full(re.size - 1, math.nan)
    cat = np.concatenate(all_counts) if all_counts else np.zeros(0)
    rap = np.concatenate(rapid) if rapid else np.zeros(0)
    zr = float(np.mean(np.concatenate(z_r))) if z_r else math.nan
    za = float(np.mean(np.concatenate(z_a))) if z_a else math.nan
    gs = gse = None
    if strata is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            gs = hs / hn
            gse = np.sqrt(hs) / hn
    return RapidColliders(tests, z, obs, exp, g, ge, re, cat, rap, gs, gse, zr, za)


def height_radius_strata(dz: float = 2.0, dr: float = 1.0) -> Any:
    """A ``strata`` function for :func:`rapid_collider_test`: labels of bins dz high and dr
    wide in (z, distance from the axis)."""

    def labels(x: FloatArray) -> NDArray[np.int64]:
        iz = np.floor(x[:, 2] / dz).astype(np.int64)
        ir = np.floor(np.hypot(x[:, 0], x[:, 1]) / dr).astype(np.int64)
        out: NDArray[np.int64] = iz * 1000 + ir
        return out

    return labels


def windows_over_time(
    values: ArrayLike, times: ArrayLike, edges: ArrayLike
) -> list[tuple[float, float, FloatArray]]:
    """Split ``values`` by ``times`` into the windows [edges[k], edges[k+1]): a list of
    (start, end, values in it), e.g. for P(f) over time of a hopper that jams."""
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    e = np.asarray(edges, dtype=np.float64)
    return [(float(a), float(b), v[(t >= a) & (t < b)]) for a, b in itertools.pairwise(e.tolist())]


def trend(x: ArrayLike, y: ArrayLike, y_err: ArrayLike) -> tuple[float, float]:
    """Slope of a weighted straight-line fit of y against x and its error (inverse-variance
    weights; the error is scaled up by sqrt(chi^2/dof) when the scatter exceeds the errors)."""
    xa, ya, ea = (np.asarray(a, dtype=np.float64) for a in (x, y, y_err))
    ok = np.isfinite(xa) & np.isfinite(ya) & np.isfinite(ea) & (ea > 0)
    xa, ya, ea = xa[ok], ya[ok], ea[ok]
    if xa.size < 2:
        return math.nan, math.nan
    w = 1.0 / ea**2
    xm = float(np.sum(w * xa) / w.sum())
    ym = float(np.sum(w * ya) / w.sum())
    sxx = float(np.sum(w * (xa - xm) ** 2))
    if sxx <= 0:
        return math.nan, math.nan
    slope = float(np.sum(w * (xa - xm) * (ya - ym)) / sxx)
    err = 1.0 / math.sqrt(sxx)
    if xa.size > 2:
        chi2 = float(np.sum(w * (ya - ym - slope * (xa - xm)) ** 2)) / (xa.size - 2)
        err *= math.sqrt(max(1.0, chi2))
    return slope, err


# ---- run folders ------------------------------------------------------------------------------


def _read_csv(path: Path) -> dict[str, FloatArray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    head, body = rows[0], rows[1:]
    cols: dict[str, FloatArray] = {}
    for j, name in enumerate(head):
        vals = []
        for r in body:
            try:
                vals.append(float(r[j]))
            except (ValueError, IndexError):
                vals.append(math.nan)
        cols[name] = np.asarray(vals, dtype=np.float64)
    return cols


def load_run(folder: str | Path, names: Sequence[str] | None = None) -> dict[str, Any]:
    """Everything measured in a run folder: ``flow`` (the columns of ``flow.csv``),
    ``result`` (``result.json``), and one dict of arrays per ``measure/<name>.npz`` written by
    :mod:`hopperflow.measure` (``forces``, ``impulses``, ``collisions``, ``intervals``,
    ``profile``, ``tracers``; only those asked for with ``names``)."""
    p = Path(folder)
    out: dict[str, Any] = {}
    if (p / "flow.csv").exists():
        out["flow"] = _read_csv(p / "flow.csv")
    if (p / "result.json").exists():
        out["result"] = json.loads((p / "result.json").read_text())
    mdir = p / "measure"
    if mdir.is_dir():
        for f in sorted(mdir.glob("*.npz")):
            if names is not None and f.stem not in names:
                continue
            with np.load(f, allow_pickle=False) as z:
                out[f.stem] = {k: z[k] for k in z.files}
    return out
