"""Distributions: histograms with errors, weights at small values, tail fits and tests, power laws."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hopperflow.analysis.uncertainty import FloatArray, jackknife_blocks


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
