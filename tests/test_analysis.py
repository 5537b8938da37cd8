"""hopperflow.analysis on synthetic data with known answers (no simulation)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hopperflow import analysis as an


def ar1(rng: np.random.Generator, n: int, phi: float, sigma: float = 1.0) -> np.ndarray:
    """AR(1) noise x_k = phi x_{k-1} + e_k with unit stationary variance times sigma."""
    from scipy.signal import lfilter

    e = rng.normal(0.0, sigma * math.sqrt(1 - phi**2), n)
    e[0] = rng.normal(0.0, sigma)
    x: np.ndarray = lfilter([1.0], [1.0, -phi], e)
    return x


def test_block_average_of_correlated_noise_gives_the_right_error() -> None:
    # AR(1): var(mean) = sigma^2 / n (1 + phi) / (1 - phi) for n >> correlation time
    rng = np.random.default_rng(1)
    n, phi = 2**15, 0.9
    true = math.sqrt((1 + phi) / (1 - phi) / n)
    errs = []
    for _ in range(8):
        b = an.block_average(ar1(rng, n, phi))
        assert b.naive_error < 0.4 * true  # the naive error is far too small
        errs.append(b.error)
    assert np.mean(errs) == pytest.approx(true, rel=0.15)
    # and the mean lies within its error often enough: check the spread of means directly
    means = [an.block_average(ar1(rng, n, phi)).mean for _ in range(30)]
    assert np.std(means, ddof=1) == pytest.approx(true, rel=0.35)


def test_block_average_of_white_noise_is_the_naive_error() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(3.0, 2.0, 4096)
    b = an.block_average(x)
    assert b.mean == pytest.approx(3.0, abs=4 * 2 / 64)
    assert b.error == pytest.approx(2.0 / 64, rel=0.2)
    assert b.inefficiency == pytest.approx(1.0, abs=0.5)
    fixed = an.block_average(x, block_size=64)
    assert fixed.n_blocks == 64 and fixed.error == pytest.approx(2.0 / 64, rel=0.3)


def test_flow_rate_of_poisson_counts() -> None:
    rng = np.random.default_rng(3)
    dt, rate, n = 0.5, 20.0, 400
    t = np.arange(n + 1) * dt
    counts = np.concatenate([[0], np.cumsum(rng.poisson(rate * dt, n))])
    fr = an.flow_rate(t, counts, 2.0 * counts, t0=0.0)
    expected_err = math.sqrt(rate / (n * dt))
    assert fr.rate == pytest.approx(rate, abs=4 * expected_err)
    assert fr.error == pytest.approx(expected_err, rel=0.3)
    assert fr.mass_rate == pytest.approx(2 * fr.rate)
    assert fr.mass_error == pytest.approx(2 * fr.error)
    later = an.flow_rate(t, counts, t0=100.0, t1=150.0)
    assert later.t0 == pytest.approx(100.0) and later.t1 == pytest.approx(150.0)


def test_flow_rate_error_grows_with_bursts() -> None:
    # correlated bursts: the block error is larger than the Poisson one
    rng = np.random.default_rng(4)
    n, dt = 4096, 0.5
    lam = 10.0 * np.exp(ar1(rng, n, 0.95, 0.5))
    counts = np.concatenate([[0], np.cumsum(rng.poisson(lam * dt))])
    t = np.arange(n + 1) * dt
    fr = an.flow_rate(t, counts)
    poisson = math.sqrt(fr.rate / (n * dt))
    assert fr.error > 2 * poisson


def test_beverloo_fit_recovers_c_and_w() -> None:
    rng = np.random.default_rng(5)
    r = np.array([1.5, 2.0, 2.5, 3.0, 4.0, 5.0])
    C, w = 6.0, 1.2
    true = C * (r - w) ** 2.5
    pulls_w, pulls_c = [], []
    for _ in range(100):
        err = 0.05 * true
        m = true + rng.normal(0, 1, r.size) * err
        fit = an.fit_beverloo(r, m, err)
        pulls_w.append((fit.w - w) / fit.w_err)
        pulls_c.append((fit.C - C) / fit.C_err)
    assert abs(np.mean(pulls_w)) < 0.35 and 0.7 < np.std(pulls_w) < 1.4
    assert abs(np.mean(pulls_c)) < 0.35 and 0.7 < np.std(pulls_c) < 1.4
    fit = an.fit_beverloo(r, true * (1 + 0.02 * rng.normal(size=r.size)), 0.02 * true)
    assert abs(fit.w - w) < 3 * fit.w_err and abs(fit.C - C) < 3 * fit.C_err
    assert fit.dof == 4 and fit.predict([fit.w])[0] == 0.0


def test_beverloo_fit_skips_jammed_and_works_without_errors() -> None:
    r = np.array([1.0, 1.4, 2.0, 3.0, 5.0])
    m = np.where(r > 1.5, 4.0 * np.clip(r - 1.5, 0, None) ** 2.5, 0.0)
    fit = an.fit_beverloo(r, m * (1 + 1e-3 * np.array([1, -1, 1, -1, 1])))
    assert fit.n_points == 3
    assert fit.w == pytest.approx(1.5, abs=0.01) and fit.C == pytest.approx(4.0, rel=0.02)


def test_exponential_forces_give_p_of_f_exp_minus_f() -> None:
    rng = np.random.default_rng(6)
    F = rng.exponential(7.3, 200_000)
    d = an.distribution(F, bins=40, range_=(0, 6), normalize=True)
    assert d.scale == pytest.approx(7.3, rel=0.01)
    ok = d.count > 20
    pull = (d.p[ok] - np.exp(-d.x[ok]) * (np.sinh(0.075) / 0.075)) / d.err[ok]
    assert np.mean(pull**2) < 2.0  # chi^2 per bin ~ 1
    tf = an.tail_fit(d, x_min=1.0)
    assert tf.exp_rate == pytest.approx(1.0, abs=5 * tf.exp_rate_err + 0.02)
    assert tf.c == pytest.approx(1.0, abs=0.15)
    p, e = an.fraction_below(F, 0.5)
    assert p == pytest.approx(1 - math.exp(-0.5), abs=4 * e)


def test_tail_fit_sees_faster_than_exponential() -> None:
    rng = np.random.default_rng(7)
    x = np.abs(rng.normal(0, 1, 300_000))
    d = an.distribution(x, bins=40, range_=(0, 5), normalize=True)
    tf = an.tail_fit(d, x_min=0.8)
    assert tf.c > 1.6  # half-Gaussian: c = 2


def test_fraction_below_with_groups_has_a_block_error() -> None:
    rng = np.random.default_rng(8)
    frames = np.repeat(np.arange(50), 400)
    F = rng.exponential(1.0, frames.size)
    p, e = an.fraction_below(F, 0.5, frames, n_blocks=10)
    binom = math.sqrt(p * (1 - p) / F.size)
    assert p == pytest.approx(1 - math.exp(-0.5), abs=4 * max(e, binom))
    assert 0.3 * binom < e < 3 * binom  # independent frames: about the binomial error


def test_power_law_mle_recovers_three_halves() -> None:
    rng = np.random.default_rng(9)
    alpha, x_min = 1.5, 2.0
    x = x_min * (1 - rng.random(100_000)) ** (-1 / (alpha - 1))  # Pareto, P ~ x^-1.5
    fit = an.power_law_mle(x, x_min)
    assert fit.alpha == pytest.approx(alpha, abs=4 * fit.alpha_err)
    trunc = an.power_law_mle(x, x_min, 1e3)
    assert trunc.alpha == pytest.approx(alpha, abs=4 * trunc.alpha_err + 0.01)
    ld = an.log_distribution(x, 20, x_min, 1e4)
    sel = ld.count > 50
    slope = np.polyfit(np.log(ld.x[sel]), np.log(ld.p[sel]), 1)[0]
    assert slope == pytest.approx(-alpha, abs=0.05)


def test_pair_correlation_of_uniform_points_is_one() -> None:
    rng = np.random.default_rng(10)
    box = np.array([20.0, 20.0, 20.0])
    pts = rng.random((8000, 3)) * box
    edges = np.linspace(0.5, 5.0, 10)
    g, err = an.pair_correlation(pts, edges, box)
    assert np.all(np.abs(g - 1) < 4 * err + 0.02)


def test_relative_pair_correlation_of_a_random_subset_is_one() -> None:
    rng = np.random.default_rng(11)
    # points in a cone (edges and shape must cancel)
    n = 20000
    z = 10 * rng.random(n) ** (1 / 3)
    rho = z * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    pts = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    sub = pts[rng.choice(n, 2000, replace=False)]
    edges = np.linspace(0.0, 4.0, 9)
    g, err = an.relative_pair_correlation(sub, pts, edges)
    ok = np.isfinite(g) & (err > 0)
    assert np.all(np.abs(g[ok] - 1) < 4 * err[ok] + 0.03)


def test_clustering_test_finds_clusters_and_not_random_subsets() -> None:
    rng = np.random.default_rng(12)
    pts = rng.random((3000, 3)) * 15.0
    rand = rng.choice(3000, 150, replace=False)
    t = an.subset_clustering_test(pts, rand, r_close=1.2, n_random=200, seed=1)
    assert t.p_value > 0.01 and abs(t.z) < 3.5
    # a "collapse string": the 150 grains nearest to a line
    d_line = np.hypot(pts[:, 0] - 7.5, pts[:, 1] - 7.5)
    string = np.argsort(d_line)[:150]
    t2 = an.subset_clustering_test(pts, string, r_close=1.2, n_random=200, seed=1)
    assert t2.p_value < 0.01 and t2.z > 5
    # a subset confined to a region but random inside it: clustered against all points,
    # not against points drawn from the same strata
    low = np.flatnonzero(pts[:, 2] < 3.0)
    sub = rng.choice(low, 150, replace=False)
    strata = an.height_radius_strata(3.0, 100.0)(pts)
    assert an.subset_clustering_test(pts, sub, 1.2, 200, 2).z > 5
    ts = an.subset_clustering_test(pts, sub, 1.2, 200, 2, strata)
    assert abs(ts.z) < 3.5 and ts.p_value > 0.01


def test_profile_bins_and_means() -> None:
    rng = np.random.default_rng(13)
    n = 50_000
    r = 5 * np.sqrt(rng.random(n))
    z = 20 * rng.random(n)
    vz = -(1 + 0.1 * z) * (1 - (r / 5) ** 2) + rng.normal(0, 0.01, n)
    re, ze = np.linspace(0, 5, 6), np.array([4.0, 6.0, 14.0, 16.0])
    s, s2, c = an.bin_profile(r, z, vz, re, ze)
    assert s.shape == (3, 5) and c.sum() == np.count_nonzero((z >= 4) & (z < 16))
    mean, err = an.profile(s, s2, c)
    rc = 0.5 * (re[1:] + re[:-1])
    expected = -(1 + 0.1 * 5) * (1 - (rc / 5) ** 2)
    assert np.allclose(mean[0], expected, atol=0.05)
    assert np.all(err[0] < 0.05)


def test_load_run_reads_flow_and_measurements(tmp_path: Path) -> None:
    with open(tmp_path / "flow.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_since_open", "n_through", "n_cycled", "mass_through"])
        for k in range(11):
            w.writerow([0.5 * k, 3 * k, 3 * k, 3.0 * k])
    (tmp_path / "result.json").write_text(json.dumps({"flow": {"r_f": 2.0}}))
    (tmp_path / "measure").mkdir()
    np.savez(tmp_path / "measure" / "forces.npz", fnorm=np.ones(4), frame=np.arange(4))
    data = an.load_run(tmp_path)
    assert data["result"]["flow"]["r_f"] == 2.0
    fr = an.flow_rate(*an.flow_samples(data["flow"]))
    assert fr.rate == pytest.approx(6.0)
    assert data["forces"]["fnorm"].shape == (4,)
    assert "forces" not in an.load_run(tmp_path, names=["impulses"])


def test_binned_power_law_recovers_three_halves() -> None:
    rng = np.random.default_rng(14)
    x = 3.0 * (1 - rng.random(200_000)) ** (-1 / 0.5)
    edges = np.logspace(0, 9, 181)
    counts, _ = np.histogram(x, bins=edges)
    fit = an.power_law_binned(edges, counts, 10.0, 1e6)
    assert fit.alpha == pytest.approx(1.5, abs=4 * fit.alpha_err + 0.005)
    assert 0 < fit.alpha_err < 0.02


def test_rapid_collider_test_on_random_and_clustered_counts() -> None:
    rng = np.random.default_rng(15)
    n = 2000
    x = rng.random((3, n, 3)) * np.array([12.0, 12.0, 12.0])
    c = np.cumsum(rng.poisson(5.0, (3, n)), axis=0)
    res = an.rapid_collider_test(c, x, lambda p: p[:, 2] < 10.0, n_random=100)
    assert len(res.tests) == 2 and abs(res.z) < 3.5
    ok = np.isfinite(res.g_r) & (res.g_err > 0)
    assert np.all(np.abs(res.g_r[ok] - 1) < 5 * res.g_err[ok] + 0.1)
    # grains near a line collide most: a spatially correlated set
    near = np.hypot(x[2, :, 0] - 6, x[2, :, 1] - 6) < 1.0
    c2 = c.copy()
    c2[2, near] += 100
    res2 = an.rapid_collider_test(c2, x, lambda p: p[:, 2] < 10.0, n_random=100)
    assert res2.tests[-1].z > 5


def test_trend_and_windows() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0])
    slope, err = an.trend(x, 2 * x + 1, np.full(4, 0.1))
    assert slope == pytest.approx(2.0) and err == pytest.approx(0.1 / math.sqrt(5.0))
    w = an.windows_over_time(np.arange(10.0), np.arange(10.0) / 2, [0, 1, 2, 5])
    assert [len(v) for _, _, v in w] == [2, 2, 6]


def _stretched_tail(rng: np.random.Generator, n: int, b: float, c: float, x_min: float) -> np.ndarray:
    """n values of p(x) ~ exp(-b x^c) on [x_min, inf): y = x^c has density ~ y^(1/c - 1)
    exp(-b y), a gamma distribution, truncated to y >= x_min^c."""
    out: list[np.ndarray] = []
    got = 0
    while got < n:
        y = rng.gamma(1.0 / c, 1.0 / b, size=4 * n)
        x = y[y >= x_min**c] ** (1.0 / c)
        out.append(x)
        got += x.size
    return np.concatenate(out)[:n]


@pytest.mark.parametrize(
    ("c", "verdict"), [(1.0, "exponential"), (2.0, "faster"), (1.4, "faster"), (0.6, "slower")]
)
def test_tail_test_tells_faster_from_slower(c: float, verdict: str) -> None:
    rng = np.random.default_rng(int(10 * c))
    x = _stretched_tail(rng, 8000, b=1.3, c=c, x_min=1.0)
    t = an.tail_test(x, x_min=1.0)
    assert t.n == 8000
    assert t.verdict() == verdict
    if verdict != "exponential":
        assert t.p_value < 1e-2
    # the exponential's rate is the maximum-likelihood one: 1 / mean(x - x_min) at c = 1
    if c == 1.0:
        assert t.exp_rate == pytest.approx(1.0 / np.mean(x - 1.0), rel=1e-5)


def test_tail_test_interval_covers_the_true_exponent() -> None:
    """The profile-likelihood 95 % interval of c holds the true c in about 95 % of samples."""
    rng = np.random.default_rng(11)
    for c in (0.6, 1.5):
        hits = 0
        for _ in range(40):
            t = an.tail_test(_stretched_tail(rng, 1500, b=1.3, c=c, x_min=1.0), 1.0)
            hits += t.c_lo <= c <= t.c_hi
        assert hits >= 34, (c, hits)  # binomial(40, 0.95): P(X <= 33) ~ 1 %


def test_tail_test_false_alarms_are_rare() -> None:
    """Under an exponential tail the test rejects at about its level (5 %)."""
    rng = np.random.default_rng(5)
    rejected = sum(an.tail_test(1.0 + rng.exponential(0.7, 400), 1.0).p_value < 0.05 for _ in range(60))
    assert rejected <= 9  # binomial(60, 0.05): P(X >= 10) < 0.3 %


def test_tail_test_needs_enough_values() -> None:
    t = an.tail_test(np.array([1.5, 2.0, 3.0]), 1.0)
    assert t.verdict() == "undetermined" and math.isnan(t.c)
