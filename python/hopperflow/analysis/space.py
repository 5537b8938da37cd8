"""Space: the hopper's wall radius, profiles, pair correlations, the clustering of rapid colliders,
windows and trends."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hopperflow.analysis.distributions import PowerLawFit
from hopperflow.analysis.uncertainty import FloatArray


def wall_radius(z: ArrayLike, *, radius: float, r_f: float, z_f: float) -> FloatArray:
    """The hopper's wall radius at heights ``z`` [d]: the cone from ``r_f`` at z = 0 (and below)
    to ``radius`` at ``z_f``, the cylinder above."""
    zz = np.asarray(z, dtype=np.float64)
    out: FloatArray = np.where(zz < z_f, r_f + (radius - r_f) * np.clip(zz, 0.0, None) / z_f, radius)
    return out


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
