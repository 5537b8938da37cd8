"""The clogging estimators recover known parameters from synthetic sequences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hopperflow.clog import stats as cs


def geometric_sizes(rng: np.random.Generator, s0: float, n: int, s_min: int = 0) -> np.ndarray:
    q = math.exp(-1.0 / s0)
    return s_min + rng.geometric(1.0 - q, size=n) - 1


@pytest.mark.parametrize("s0", [0.7, 3.0, 40.0])
def test_exp_tail_recovers_s0(s0: float) -> None:
    rng = np.random.default_rng(1)
    s = geometric_sizes(rng, s0, 20000, s_min=5)
    fit = cs.exp_tail(s, s_min=5, n_boot=200)
    assert fit.lo < s0 < fit.hi
    assert abs(fit.s0 - s0) < 0.03 * s0 + 0.02
    # the continuous estimate (the mean excess) is biased by about 1/2 and leaves the CI
    cont = float(np.mean(s - 5))
    if s0 < 5:
        assert not (fit.lo < cont < fit.hi)


def test_exp_tail_coverage() -> None:
    """The 95 % bootstrap interval holds the true s0 in most of 40 repetitions."""
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(40):
        s = geometric_sizes(rng, 8.0, 500, s_min=3)
        f = cs.exp_tail(s, s_min=3, n_boot=200, seed=rng)
        hits += f.lo < 8.0 < f.hi
    assert hits >= 33


def test_mean_ci() -> None:
    rng = np.random.default_rng(3)
    x = rng.exponential(10.0, 4000)
    _m, se, lo, hi = cs.mean_ci(x, n_boot=300)
    assert lo < 10.0 < hi
    assert abs(se - 10.0 / math.sqrt(4000)) < 0.03


def test_collapse_same_shape_and_different_shape() -> None:
    rng = np.random.default_rng(4)
    same = {
        1.0: rng.exponential(5.0, 3000),
        2.0: rng.exponential(50.0, 3000),
        3.0: rng.exponential(400.0, 3000),
    }
    c = cs.collapse(same)
    assert c.ks_max < 0.05 and c.ks_p_min > 0.001
    other = dict(same)
    other[3.0] = rng.lognormal(math.log(400), 0.3, 3000)  # not the same shape
    assert cs.collapse(other).ks_max > 0.2


def _means(model: str, d: np.ndarray, rel: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if model == "power":
        true = 2.0 / (6.0 - d) ** 4.0
    else:
        true = 0.8 * np.exp(0.12 * d**3)
    se = rel * true
    return true + se * rng.standard_normal(d.size), se


def test_fit_power_recovers_and_is_preferred() -> None:
    rng = np.random.default_rng(5)
    d = np.array([2.0, 2.6, 3.2, 3.8, 4.4, 5.0])
    m, se = _means("power", d, 0.02, rng)
    f = cs.fit_mean_size(d, m, se, n_boot=100)
    p = f.power.params
    assert f.power.ci["D_c"][0] < 6.0 < f.power.ci["D_c"][1]
    assert f.power.ci["gamma"][0] < 4.0 < f.power.ci["gamma"][1]
    assert abs(p["D_c"] - 6.0) < 0.3 and abs(p["gamma"] - 4.0) < 0.8
    assert f.preferred == "power" and f.delta_aic > 10


def test_fit_exp3_recovers_and_is_preferred() -> None:
    rng = np.random.default_rng(6)
    d = np.array([2.0, 2.5, 3.0, 3.5, 4.0, 4.5])
    m, se = _means("exp3", d, 0.02, rng)
    f = cs.fit_mean_size(d, m, se, n_boot=100)
    assert f.exp3.ci["c"][0] < 0.12 < f.exp3.ci["c"][1]
    assert abs(f.exp3.params["c"] - 0.12) < 0.005
    assert f.preferred == "exp3" and f.delta_aic > 2
    assert math.isclose(f.power.weight + f.exp3.weight, 1.0)


def test_fit_mean_size_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="at least 4"):
        cs.fit_mean_size([1, 2, 3], [1, 2, 3], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="positive"):
        cs.fit_mean_size([1, 2, 3, 4], [1, 2, 3, 4], [0.1, 0.0, 0.1, 0.1])


def test_wilson() -> None:
    p, lo, hi = cs.wilson(7, 20)
    assert p == 0.35
    assert lo == pytest.approx(0.1812, abs=1e-3) and hi == pytest.approx(0.5671, abs=1e-3)  # textbook values
    p0, lo0, hi0 = cs.wilson(0, 10)
    assert p0 == 0 and lo0 == 0 and 0.25 < hi0 < 0.35


def test_wilson_coverage() -> None:
    rng = np.random.default_rng(7)
    k = rng.binomial(30, 0.2, size=2000)
    cover = np.mean([lo <= 0.2 <= hi for _, lo, hi in (cs.wilson(int(x), 30) for x in k)])
    assert 0.92 < cover < 0.99


def pareto(rng: np.random.Generator, alpha: float, t_min: float, n: int) -> np.ndarray:
    return t_min * (1.0 - rng.random(n)) ** (-1.0 / (alpha - 1.0))


@pytest.mark.parametrize("alpha", [1.6, 2.5, 3.2])
def test_power_tail_recovers_alpha(alpha: float) -> None:
    rng = np.random.default_rng(8)
    t = pareto(rng, alpha, 2.0, 5000)
    f = cs.power_tail(t, t_min=2.0, n_boot=200)
    assert f.lo < alpha < f.hi
    assert abs(f.alpha - alpha) < 0.1
    assert f.mean_exists is (alpha > 2)


def test_power_tail_chooses_t_min() -> None:
    """A body that is not a power law below t = 5 and a tail alpha = 2.4 above: the KS choice
    of t_min lands near 5 and recovers alpha; taking every point (t_min = min) does not."""
    rng = np.random.default_rng(9)
    body = rng.uniform(0.5, 5.0, 3000)
    tail = pareto(rng, 2.4, 5.0, 3000)
    t = np.concatenate([body, tail])
    f = cs.power_tail(t, n_boot=100)
    assert 3.5 < f.t_min < 7.0
    assert f.lo < 2.4 < f.hi
    naive = cs.power_tail(t, t_min=float(t.min()), n_boot=50)
    assert not (naive.lo < 2.4 < naive.hi)


def test_report_from_synthetic_members(tmp_path) -> None:
    """write_report on synthetic members at five apertures: both fits, J(D), figures, CSV; the
    true model (<s> = A exp(c D^3)) is the one recovered."""
    import json

    from hopperflow.clog.report import write_report

    rng = np.random.default_rng(11)
    for r in (1.0, 1.1, 1.2, 1.3, 1.4):
        mean = 0.8 * math.exp(0.12 * (2 * r) ** 3)
        for k in range(4):
            s = geometric_sizes(rng, 1.0 / math.log(1 + 1 / (mean - 1)), 150, s_min=1)  # <s> = mean
            av = [
                {"first": i == 0, "clogged": True, "s": int(x), "arch_found": True, "arch_n": 5.0}
                for i, x in enumerate(s)
            ]
            rec = {
                "r_f": r,
                "packing": k,
                "jammed": bool(s[0] < 10),
                "stuck": False,
                "wall_s": 1.0,
                "sim_time": 2.0,
                "clogs": len(av) - 1,
                "avalanches": av,
            }
            p = tmp_path / "members" / f"r_f-{r:g}" / f"packing-{k:03d}.json"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(rec))
    text = write_report(tmp_path).read_text()
    assert "exp(c D^3) preferred" in text and "A/(D_c - D)^γ" in text and "J(D)" in text
    for f in ("avalanche_sizes.png", "mean_size.png", "jam_probability.png"):
        assert (tmp_path / "figures" / f).stat().st_size > 1000
    rows = (tmp_path / "data" / "apertures.csv").read_text().splitlines()
    assert len(rows) == 6
    c_line = next(line for line in text.splitlines() if line.startswith("| <s>(D)"))
    c = float(c_line.split("exp(c D^3): c = ")[1].split(" ")[0])
    assert abs(c - 0.12) < 0.02


@pytest.mark.parametrize(("alpha", "verdict"), [(1.6, "no finite mean (α < 2)"), (3.0, "the mean exists (α > 2)")])
def test_report_of_vibrated_clog_durations(tmp_path, alpha: float, verdict: str) -> None:
    """Clog durations with a Pareto tail (p(T) ∝ T^-alpha for T >= 1): the report's
    vibration row recovers alpha, says whether the mean exists, counts the censored ones
    (left out of the fit), and writes the survival figure and CSV."""
    import json

    from hopperflow.clog.report import write_report

    rng = np.random.default_rng(5)
    t = (1.0 - rng.random(600)) ** (-1.0 / (alpha - 1.0))
    cens = t > 200.0
    av = [
        {
            "first": i == 0, "clogged": True, "s": 3, "arch_found": False,
            "clog_duration": float(min(x, 200.0)), "clog_censored": bool(c),
        }
        for i, (x, c) in enumerate(zip(t, cens, strict=True))
    ]
    rec = {"r_f": 1.0, "packing": 0, "jammed": True, "stuck": False, "wall_s": 1.0, "sim_time": 2.0,
           "clogs": len(av) - 1, "avalanches": av}
    p = tmp_path / "members" / "r_f-1" / "packing-000.json"
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps(rec))
    text = write_report(tmp_path).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| vibration"))
    assert f"{int((~cens).sum())} clogs broken, {int(cens.sum())} censored" in row
    got = float(row.split("α = ")[1].split(" ")[0])
    assert abs(got - alpha) < 0.25, row
    assert verdict in row, row
    assert (tmp_path / "figures" / "clog_durations.png").stat().st_size > 1000
    assert len((tmp_path / "data" / "clog_durations.csv").read_text().splitlines()) == 601


def test_power_tail_of_identical_durations_is_not_fitted() -> None:
    """Durations that do not spread (all at t_min, as two clogs timed alike) have no finite
    maximum-likelihood alpha: the fit says so instead of dividing by zero."""
    f = cs.power_tail(np.array([5.25, 5.25]))
    assert math.isnan(f.alpha) and f.n_tail == 2
    g = cs.power_tail(np.array([1.0, 1.0, 1.0, 2.0, 4.0, 9.0]), min_tail=2, n_boot=50)
    assert math.isfinite(g.alpha) and g.alpha > 1


def test_power_tail_counts_censored_durations_as_lower_bounds() -> None:
    """Pareto durations (alpha = 1.8) observed for at most 20: the censored-aware fit recovers
    alpha; leaving the censored out (the naive fit) makes the tail look lighter."""
    rng = np.random.default_rng(3)
    t = (1.0 - rng.random(4000)) ** (-1.0 / 0.8)
    cut = 20.0
    seen, cens = t[t < cut], np.full(int((t >= cut).sum()), cut)
    f = cs.power_tail(seen, t_min=1.0, censored=cens, n_boot=100)
    assert abs(f.alpha - 1.8) < 0.08, f
    assert f.lo < 1.8 < f.hi
    naive = cs.power_tail(seen, t_min=1.0, n_boot=20)
    assert naive.alpha > 1.95
