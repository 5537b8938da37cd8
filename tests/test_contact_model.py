"""The contact model's choices through the binding: the normal part and rolling resistance,
their errors (naming the argument and the allowed values), the law dict, and snapshots that
carry the rolling history so that a restored run continues bitwise."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hopperflow import ConfigError, Simulation


def _pile(**law: Any) -> Simulation:
    """27 grains in a cube, touching, spinning, settling on a floor, with the given law keywords."""
    g = np.arange(3.0)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3) * 0.999
    x[:, 2] += 0.4995
    rng = np.random.default_rng(3)
    n = len(x)
    kw: dict[str, Any] = {"kn": 4e5, "kt": 4e5 * 2 / 7, "gamma_n": 100.0, "gamma_t": 0.0, "mu": 0.5}
    kw.update(law)
    sim = Simulation(
        np.arange(1, n + 1), x, 0.02 * rng.standard_normal((n, 3)), rng.standard_normal((n, 3)),
        np.full(n, 0.5), np.ones(n), (-5.0, -5.0, -1.0), (8.0, 8.0, 8.0), (False, False, False),
        threads=1, **kw,
    )
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.5)
    return sim


@pytest.mark.parametrize(
    ("law", "field", "fragment"),
    [
        ({"normal": "hook"}, "normal", "hertz, hooke"),
        ({"rolling_k": 0.0}, "rolling_k", "> 0"),
        ({"rolling_k": 100.0, "rolling_gamma": -1.0}, "rolling_gamma", ">= 0"),
        ({"rolling_k": 100.0, "mu_roll": float("nan")}, "mu_roll", ">= 0"),
    ],
)
def test_bad_law_raises_config_error_naming_the_field(law: dict[str, Any], field: str, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        _pile(**law)
    assert field in str(info.value) and fragment in str(info.value), str(info.value)


def test_law_dict_reports_the_parts_and_round_trips() -> None:
    sim = _pile(normal="hooke", kn=2e4, kt=2e4 * 2 / 7, rolling_k=300.0, rolling_gamma=2.0, mu_roll=0.1)
    law = sim.law
    assert law["normal"] == "hooke"
    assert (law["rolling_k"], law["rolling_gamma"], law["mu_roll"]) == (300.0, 2.0, 0.1)
    # set_law keeps the parts unless told otherwise
    sim.set_law(2e4, 2e4 * 2 / 7, 50.0, 0.0, 0.4)
    assert sim.law["normal"] == "hooke" and sim.law["rolling_k"] == 300.0
    sim.set_law(4e5, 4e5 * 2 / 7, 50.0, 0.0, 0.4, normal="hertz")
    assert sim.law["normal"] == "hertz"
    with pytest.raises(ConfigError, match="normal"):
        sim.set_law(4e5, 1e5, 50.0, 0.0, 0.4, normal="linear")
    # the dict is the constructor's keywords
    again = _pile(**{k: v for k, v in sim.law.items()})
    assert again.law == sim.law


def test_rolling_history_survives_a_snapshot_and_the_run_continues_bitwise() -> None:
    a = _pile(rolling_k=300.0, rolling_gamma=2.0, mu_roll=0.05)
    a.run(3000)
    snap = a.snapshot()
    assert snap["law_rolling_k"] == 300.0 and snap["law_normal"] == 0
    live = np.linalg.norm(snap["pair_roll"], axis=1) > 0
    assert live.sum() > 5, "the pile's contacts must carry rolling histories"
    assert np.linalg.norm(snap["wall_roll"], axis=1).max() > 0
    a.run(500)
    b = _pile()
    b.restore(snap)
    assert b.law["rolling_k"] == 300.0
    b.run(500)
    for name in ("x", "v", "omega", "torque"):
        assert np.array_equal(a.get(name), b.get(name)), name
    # Without the rolling history the continuation differs (the test can fail).
    snap2 = dict(snap)
    snap2["pair_roll"] = np.zeros_like(snap["pair_roll"])
    c = _pile()
    c.restore(snap2)
    c.run(500)
    assert not np.array_equal(a.get("omega"), c.get("omega"))
    # A snapshot of an older version (no rolling keys) restores as no rolling resistance.
    old = {k: v for k, v in _pile().snapshot().items() if "roll" not in k}
    d = _pile(rolling_k=1.0)
    d.restore(old)
    assert d.law["rolling_k"] is None
