"""Statistics of clogging: pure functions on arrays (no engine), each with a confidence interval.

- :func:`exp_tail` — the exponential tail of the avalanche-size distribution n(s): for the
  sizes s >= s_min the discrete exponential (geometric) law n(s) ∝ exp(-s / s_0), fitted by
  maximum likelihood: with m the mean of s - s_min, q = m / (1 + m) and s_0 = -1 / ln q
  (exact for integer sizes; the continuous estimate s_0 = m is biased by ~1/2 at small s_0).
  CI by bootstrap over the avalanches;
- :func:`mean_ci` — <s> with a bootstrap percentile interval;
- :func:`histogram` and :func:`collapse` — n(s), and n(s) <s> against s / <s>: one curve when
  the distributions differ only in scale (Zuriguel et al. 2005); the collapse's quality is the
  largest two-sample Kolmogorov-Smirnov distance between the rescaled samples;
- :func:`fit_mean_size` — <s>(D) fitted two ways, each by maximum likelihood with the means
  Gaussian about the model (their standard errors from the samples):
  ``power`` <s> = A / (D_c - D)^gamma (To, Lai & Pak 2001; Zuriguel et al. 2005, a
  divergence at D_c), and ``exp3`` <s> = A exp(c (D/d)^3) (Thomas & Durian 2015: the fraction
  of flowing configurations that precede a clog decays as exp(-C D^dim), dim = 3 here, and
  <s> ∝ 1 / F: no sharp transition); compared by AIC = 2k - 2 ln L (and the Akaike weights);
  parameter CIs by a parametric bootstrap of the means;
- :func:`wilson` — J(D), a binomial proportion, with Wilson's score interval;
- :func:`power_tail` — the tail exponent of the clog durations, P(T > t) ∝ t^(1 - alpha), by
  the continuous maximum-likelihood estimator of Clauset, Shalizi & Newman (SIAM Rev. 51, 661,
  2009), alpha = 1 + n / sum ln(t_i / t_min), with t_min chosen to minimise the KS distance;
  the mean duration exists when alpha > 2 (Zuriguel et al. 2014): reported with the bootstrap
  probability that alpha > 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, stats

__all__ = [
    "Collapse",
    "ExpTail",
    "MeanFit",
    "MeanSizeFits",
    "PowerTail",
    "collapse",
    "exp_tail",
    "fit_mean_size",
    "histogram",
    "mean_ci",
    "power_tail",
    "wilson",
]

FloatArray = NDArray[np.float64]


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _percentile_ci(values: FloatArray, level: float) -> tuple[float, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return math.nan, math.nan
    a = (1.0 - level) / 2.0
    return float(np.quantile(v, a)), float(np.quantile(v, 1.0 - a))


# ---- means, n(s), its exponential tail ----------------------------------------------------------


def mean_ci(
    x: ArrayLike, *, level: float = 0.95, n_boot: int = 1000, seed: int | np.random.Generator | None = 0
) -> tuple[float, float, float, float]:
    """(mean, standard error, lo, hi): the bootstrap percentile interval of the mean."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return math.nan, math.nan, math.nan, math.nan
    m = float(a.mean())
    se = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan
    rng = _rng(seed)
    boots = a[rng.integers(0, a.size, size=(n_boot, a.size))].mean(axis=1)
    lo, hi = _percentile_ci(boots, level)
    return m, se, lo, hi


def _geom_s0(s: FloatArray, s_min: float) -> float:
    m = float(np.mean(s - s_min))
    if m <= 0:
        return 0.0
    return -1.0 / math.log(m / (1.0 + m))


@dataclass
class ExpTail:
    """n(s) ∝ exp(-s / s0) for s >= s_min (discrete MLE)."""

    s0: float
    lo: float
    hi: float
    s_min: int
    n: int
    """Avalanches in the tail."""


def exp_tail(
    s: ArrayLike,
    s_min: int | None = None,
    *,
    level: float = 0.95,
    n_boot: int = 1000,
    seed: int | np.random.Generator | None = 0,
) -> ExpTail:
    """The exponential tail's scale s_0 (module doc), with a bootstrap CI. ``s_min`` defaults
    to the median size (the tail: the larger half)."""
    a = np.asarray(s, dtype=np.float64)
    if s_min is None:
        s_min = int(np.median(a)) if a.size else 0
    t = a[a >= s_min]
    if t.size < 2:
        return ExpTail(math.nan, math.nan, math.nan, int(s_min), int(t.size))
    s0 = _geom_s0(t, s_min)
    rng = _rng(seed)
    boots = np.array([_geom_s0(t[rng.integers(0, t.size, t.size)], s_min) for _ in range(n_boot)])
    lo, hi = _percentile_ci(boots, level)
    return ExpTail(s0, lo, hi, int(s_min), int(t.size))


def histogram(
    s: ArrayLike, bins: int | ArrayLike = 20, *, scale: float = 1.0
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(bin centres, density, Poisson error) of ``s / scale``; density integrates to 1."""
    a = np.asarray(s, dtype=np.float64) / scale
    counts, edges = np.histogram(a, bins=bins)
    width = np.diff(edges)
    total = max(a.size, 1)
    dens = counts / (total * width)
    err = np.sqrt(counts) / (total * width)
    return 0.5 * (edges[1:] + edges[:-1]), dens, err


@dataclass
class Collapse:
    """Rescaled avalanche sizes s / <s> per aperture, and how well they fall on one curve."""

    keys: list[float]
    means: list[float]
    ks_max: float
    """Largest two-sample KS distance between two apertures' s / <s>."""
    ks_p_min: float
    """The smallest p-value of those KS tests (no correction for the multiple comparisons)."""
    tail_ratio: list[float]
    """s0 / <s> per aperture (constant under a collapse)."""


def collapse(sizes: dict[float, ArrayLike], s_min_frac: float = 0.5) -> Collapse:
    """Collapse of n(s) by <s> (module doc); ``sizes``: aperture -> avalanche sizes."""
    keys = sorted(sizes)
    scaled, means, ratios = [], [], []
    for k in keys:
        a = np.asarray(sizes[k], dtype=np.float64)
        m = float(a.mean()) if a.size else math.nan
        means.append(m)
        scaled.append(a / m if a.size else a)
        tail = exp_tail(a, max(1, round(s_min_frac * m)) if a.size else 0, n_boot=10)
        ratios.append(tail.s0 / m if m > 0 else math.nan)
    ks_max, p_min = 0.0, 1.0
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            if scaled[i].size > 1 and scaled[j].size > 1:
                r = stats.ks_2samp(scaled[i], scaled[j])
                ks_max = max(ks_max, float(r.statistic))
                p_min = min(p_min, float(r.pvalue))
    return Collapse(keys, means, ks_max, p_min, ratios)


# ---- <s>(D): divergence or exp(c D^3) ------------------------------------------------------------


@dataclass
class MeanFit:
    """One model of <s>(D) (module doc)."""

    model: str
    params: dict[str, float]
    ci: dict[str, tuple[float, float]]
    log_l: float
    aic: float
    weight: float = math.nan
    """Akaike weight among the models compared."""

    def predict(self, d: ArrayLike) -> FloatArray:
        return _model(self.model, self.params, np.asarray(d, dtype=np.float64))


def _model(name: str, p: dict[str, float], d: FloatArray) -> FloatArray:
    if name == "power":
        gap = p["D_c"] - d
        return np.where(gap > 0, p["A"] / np.power(np.maximum(gap, 1e-300), p["gamma"]), np.inf)
    return p["A"] * np.exp(p["c"] * d**3)


def _fit_one(
    name: str, d: FloatArray, m: FloatArray, se: FloatArray, start: NDArray[Any] | None = None
) -> tuple[dict[str, float], float, NDArray[Any]]:
    """Parameters, log-likelihood and the optimiser's variables; ``start``: refine from there
    only (the bootstrap), else a scan of starting points."""
    with np.errstate(all="ignore"):
        return _fit_one_inner(name, d, m, se, start)


def _fit_one_inner(
    name: str, d: FloatArray, m: FloatArray, se: FloatArray, start: NDArray[Any] | None
) -> tuple[dict[str, float], float, NDArray[Any]]:
    w = 1.0 / se

    def logl(pred: FloatArray) -> float:
        return float(-0.5 * np.sum(((m - pred) * w) ** 2) - np.sum(np.log(se * math.sqrt(2 * math.pi))))

    if name == "exp3":
        # log-linear start, then the Gaussian likelihood on <s> itself
        c0, b0 = np.polyfit(d**3, np.log(m), 1, w=m / se)

        def res_e(q: FloatArray) -> FloatArray:
            return (m - np.exp(q[0]) * np.exp(q[1] * d**3)) * w

        r = optimize.least_squares(res_e, [b0, c0] if start is None else start, method="lm", max_nfev=20000)
        p = {"A": float(np.exp(r.x[0])), "c": float(r.x[1])}
        return p, logl(_model(name, p, d)), r.x
    best: tuple[float, NDArray[Any]] | None = None
    dmax, span = float(d.max()), float(d.max() - d.min()) or 1.0

    def res_p(q: FloatArray) -> FloatArray:
        dc_ = dmax + math.exp(min(q[2], 50.0))
        out: FloatArray = (m - np.exp(q[0]) / np.power(dc_ - d, q[1])) * w
        return np.where(np.isfinite(out), out, 1e30)

    starts = []
    if start is not None:
        starts.append(np.asarray(start, dtype=np.float64))
    else:
        for gap in np.geomspace(1e-3 * span, 50 * span, 25):
            g, la = np.polyfit(np.log(dmax + gap - d), np.log(m), 1, w=m / se)
            starts.append(np.array([la, -g, math.log(gap)]))
    for q0 in starts:
        try:
            r = optimize.least_squares(res_p, q0, method="lm", max_nfev=5000)
        except (ValueError, FloatingPointError):
            continue
        cost = float(np.sum(r.fun**2))
        if np.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, r.x)
    if best is None:
        raise ValueError("fit_mean_size: the power-law fit did not converge")
    q = best[1]
    p = {"A": float(np.exp(q[0])), "gamma": float(q[1]), "D_c": float(dmax + math.exp(q[2]))}
    return p, logl(_model(name, p, d)), q


@dataclass
class MeanSizeFits:
    """Both fits of <s>(D) and which the AIC prefers."""

    power: MeanFit
    exp3: MeanFit
    preferred: str
    delta_aic: float
    """AIC of the other model minus the preferred one's (> 2: clearly preferred)."""


def fit_mean_size(
    d: ArrayLike,
    mean: ArrayLike,
    se: ArrayLike,
    *,
    n_boot: int = 200,
    level: float = 0.95,
    seed: int | np.random.Generator | None = 0,
) -> MeanSizeFits:
    """Fit <s>(D) = A / (D_c - D)^gamma and A exp(c D^3) (module doc); D in grain diameters."""
    dd = np.asarray(d, dtype=np.float64)
    m = np.asarray(mean, dtype=np.float64)
    e = np.asarray(se, dtype=np.float64)
    if dd.size < 4:
        raise ValueError(
            f"fit_mean_size: {dd.size} apertures; at least 4 are needed for 3 parameters and a test"
        )
    if np.any(~(e > 0)) or np.any(~(m > 0)):
        raise ValueError("fit_mean_size: every mean and standard error must be positive")
    rng = _rng(seed)
    fits = {}
    for name, k in (("power", 3), ("exp3", 2)):
        p, ll, q = _fit_one(name, dd, m, e)
        boots: dict[str, list[float]] = {key: [] for key in p}
        for _ in range(n_boot):
            mb = m + e * rng.standard_normal(m.size)
            if np.any(mb <= 0):
                continue
            try:
                pb, _, _ = _fit_one(name, dd, mb, e, start=q)
            except (ValueError, AssertionError, np.linalg.LinAlgError):
                continue
            for key in p:
                boots[key].append(pb[key])
        ci = {key: _percentile_ci(np.asarray(v), level) for key, v in boots.items()}
        fits[name] = MeanFit(name, p, ci, ll, 2 * k - 2 * ll)
    aics = np.array([fits["power"].aic, fits["exp3"].aic])
    rel = np.exp(-0.5 * (aics - aics.min()))
    fits["power"].weight, fits["exp3"].weight = (rel / rel.sum()).tolist()
    pref = "power" if aics[0] <= aics[1] else "exp3"
    return MeanSizeFits(fits["power"], fits["exp3"], pref, float(abs(aics[0] - aics[1])))


# ---- J(D) ------------------------------------------------------------------------------------------


def wilson(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """(k / n, lo, hi): Wilson's score interval of a binomial proportion."""
    if n <= 0:
        return math.nan, math.nan, math.nan
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, max(0.0, centre - half), min(1.0, centre + half)


# ---- durations: power-law tail ---------------------------------------------------------------------


@dataclass
class PowerTail:
    """p(t) ∝ t^-alpha for t >= t_min (continuous MLE, Clauset et al. 2009)."""

    alpha: float
    lo: float
    hi: float
    t_min: float
    n_tail: int
    ks: float
    p_mean_exists: float
    """Bootstrap fraction of alpha > 2 (the mean of the durations exists)."""

    @property
    def mean_exists(self) -> bool | None:
        """True / False when the CI lies above / below 2; None when it straddles 2."""
        if self.lo > 2:
            return True
        if self.hi < 2:
            return False
        return None


def _alpha(t: FloatArray, t_min: float) -> float:
    s = float(np.sum(np.log(t / t_min)))
    # Every duration at t_min: the likelihood grows without bound in alpha.
    return 1.0 + t.size / s if s > 0 else math.inf


def _alpha_censored(t: FloatArray, c: FloatArray, t_min: float) -> float:
    """The MLE of alpha with right-censored durations ``c`` (see :func:`power_tail`)."""
    if c.size == 0:
        return _alpha(t, t_min)
    s = float(np.sum(np.log(t / t_min)) + np.sum(np.log(c / t_min)))
    return 1.0 + t.size / s if s > 0 else math.inf


def _ks_power(t: FloatArray, t_min: float, alpha: float) -> float:
    ts = np.sort(t)
    n = ts.size
    model = 1.0 - (ts / t_min) ** (1.0 - alpha)
    emp_hi = np.arange(1, n + 1) / n
    emp_lo = np.arange(0, n) / n
    return float(max(np.max(np.abs(emp_hi - model)), np.max(np.abs(emp_lo - model))))


def power_tail(
    t: ArrayLike,
    t_min: float | None = None,
    *,
    censored: ArrayLike | None = None,
    min_tail: int = 50,
    level: float = 0.95,
    n_boot: int = 500,
    seed: int | np.random.Generator | None = 0,
) -> PowerTail:
    """The tail exponent alpha of positive durations (module doc). ``t_min`` None: the value
    among the data (leaving at least ``min_tail`` in the tail) that minimises the KS distance.
    The CI and P(alpha > 2) come from bootstrapping the tail at that t_min.

    ``censored``: lower bounds (durations still running when the observation stopped). They
    enter the likelihood by their survival, (c / t_min)^(1 - alpha): alpha - 1 = k / sum of
    ln(t / t_min) over the tail, censored values included, k the uncensored in the tail
    (leaving them out would make the tail look lighter); t_min is chosen on the uncensored."""
    a = np.asarray(t, dtype=np.float64)
    a = a[np.isfinite(a) & (a > 0)]
    cens = np.zeros(0) if censored is None else np.asarray(censored, dtype=np.float64)
    cens = cens[np.isfinite(cens) & (cens > 0)]
    if a.size < 2:
        return PowerTail(math.nan, math.nan, math.nan, math.nan, int(a.size), math.nan, math.nan)
    if t_min is None:
        cands = np.unique(np.sort(a)[: max(1, a.size - min_tail)])
        if cands.size > 200:
            cands = np.unique(np.quantile(a[a <= cands.max()], np.linspace(0, 1, 200)))
        best = (math.inf, float(a.min()))
        for tm in cands:
            tail = a[a >= tm]
            if tail.size < min(min_tail, a.size) or tail.size < 2:
                continue
            al = _alpha(tail, float(tm))
            if not math.isfinite(al):
                continue
            ks = _ks_power(tail, float(tm), al)
            if ks < best[0]:
                best = (ks, float(tm))
        t_min = best[1]
    tail = a[a >= t_min]
    c_tail = cens[cens >= t_min]
    al = _alpha_censored(tail, c_tail, t_min)
    if not math.isfinite(al):  # no spread above t_min: nothing to fit
        return PowerTail(math.nan, math.nan, math.nan, float(t_min), int(tail.size), math.nan, math.nan)
    ks = _ks_power(tail, t_min, _alpha(tail, t_min))
    rng = _rng(seed)
    both = np.concatenate([tail, c_tail])
    is_c = np.concatenate([np.zeros(tail.size, bool), np.ones(c_tail.size, bool)])

    def boot() -> float:
        k = rng.integers(0, both.size, both.size)
        return _alpha_censored(both[k][~is_c[k]], both[k][is_c[k]], t_min)

    boots = np.array([boot() for _ in range(n_boot)])
    lo, hi = _percentile_ci(boots, level)
    return PowerTail(al, lo, hi, float(t_min), int(tail.size), ks, float(np.mean(boots > 2.0)))
