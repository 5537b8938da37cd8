"""The scenario model: paper defaults, validation messages, derived quantities, TOML round trip."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest

import hopperflow
from hopperflow.scenario import (
    PHI_RCP,
    SECTIONS,
    Geometry,
    Scenario,
    ScenarioError,
    hertz_contact_time,
    schema_markdown,
)

ROOT = Path(__file__).resolve().parents[1]


def test_defaults_are_the_paper() -> None:
    sc = Scenario()
    g, gr, law, num = sc.geometry, sc.grains, sc.law, sc.numerics
    assert (g.radius, g.z_f, g.r_f_pour, g.height) == (10.0, 50.0, 1.0, 160.0)
    assert gr.n == 40000 and gr.diameter == 1.0 and gr.polydispersity == 0.0
    assert gr.mass_of(1.0) == pytest.approx(1.0, rel=1e-15)
    assert (law.k_n, law.k_t, law.gamma_n, law.gamma_t) == (2e5, None, 50.0, 0.0)
    assert law.k_t_value == pytest.approx(2 / 7 * 2e5)
    assert (law.mu, law.mu_wall, law.wall_curvature) == (0.5, 0.5, "hertz")
    assert num.dt == 1e-4
    assert sc.protocol.flow_criterion in ("cycled", "steady", "both")


def test_engine_law_is_lammps_parameterisation() -> None:
    law = Scenario().engine_law()
    assert law.pop("normal") == "hertz"
    paper = hopperflow.law_from_silbert()
    assert paper["normal"] == "hertz" and paper["rolling_k"] is None
    keys = ("kn", "kt", "gamma_n", "gamma_t", "mu")
    assert {k: law[k] for k in keys} == pytest.approx({k: paper[k] for k in keys})
    assert (law["rolling_k"], law["rolling_gamma"], law["mu_roll"]) == (None, 0.0, 0.0)
    assert law["kn"] == 4e5 and law["gamma_n"] == 100.0


def test_rolling_resistance_reaches_the_engine_as_given() -> None:
    sc = Scenario().updated({"law.rolling_k": 300.0, "law.rolling_gamma": 2.0, "law.mu_roll": 0.1})
    law = sc.engine_law()
    assert (law["rolling_k"], law["rolling_gamma"], law["mu_roll"]) == (300.0, 2.0, 0.1)
    assert Scenario().engine_law()["rolling_k"] is None


def test_hooke_law_is_gran_hooke_history_parameterisation() -> None:
    sc = Scenario().updated({"law.normal": "hooke", "law.k_n": 2e4, "law.gamma_n": 80.0})
    law = sc.engine_law()
    assert law["normal"] == "hooke"
    # F_n = k_n delta - m_eff gamma_n v_n is LAMMPS' form already: no factor 2.
    assert law["kn"] == 2e4 and law["kt"] == pytest.approx(2e4 * 2 / 7) and law["gamma_n"] == 80.0
    d = sc.derived()
    m = sc.grains.mass_of(sc.grains.d_min)
    assert d.contact_time == pytest.approx(math.pi * math.sqrt(0.5 * m / 2e4))
    # A dt the Hooke contact resolves in too few steps names the law in its message.
    with pytest.raises(hopperflow.ConfigError, match=r"numerics.dt = .*Hooke, k_n = 20000"):
        sc.updated({"numerics.dt": 1e-3})


def _err(changes: dict[str, Any]) -> ScenarioError:
    with pytest.raises(hopperflow.ConfigError) as info:
        Scenario().updated(changes)
    e = info.value
    assert isinstance(e, ScenarioError)
    return e


BAD = [
    # (changes, field, fragments of the message)
    ({"geometry.radius": -1.0}, "geometry.radius", ["-1", "(0, inf)"]),
    ({"geometry.r_f": 12.0}, "geometry.r_f", ["12", "(0, geometry.radius = 10]"]),
    ({"geometry.r_f": 0.0}, "geometry.r_f", ["= 0 ", "(0, geometry.radius = 10]"]),
    ({"geometry.r_f": -2.0}, "geometry.r_f", ["-2", "(0, geometry.radius = 10]"]),
    ({"geometry.r_f_pour": 4.0}, "geometry.r_f_pour", ["4", "geometry.r_f = 3"]),
    ({"geometry.z_f": 0.0}, "geometry.z_f", ["(0, inf)"]),
    ({"geometry.height": 55.0}, "geometry.height", ["55", "room to pour"]),
    (
        {"geometry.radius": 0.8, "geometry.r_f": 0.5, "geometry.r_f_pour": 0.5},
        "geometry.radius",
        ["diameter"],
    ),
    ({"grains.n": 0}, "grains.n", ["[1, inf)"]),
    ({"grains.n": 60000}, "grains.n", ["60000", "random close packing", str(PHI_RCP)]),
    ({"grains.n": 2.5}, "grains.n", ["wrong type float", "integer"]),
    ({"grains.n": True}, "grains.n", ["wrong type bool"]),
    ({"grains.diameter": 0.0}, "grains.diameter", ["(0, inf)"]),
    ({"grains.polydispersity": 0.6}, "grains.polydispersity", ["[0, 0.5)"]),
    ({"grains.density": -1.0}, "grains.density", ["(0, inf)"]),
    ({"law.k_n": 0.0}, "law.k_n", ["(0, inf)"]),
    ({"law.k_t": -1.0}, "law.k_t", ["[0, inf)"]),
    ({"law.gamma_n": -5.0}, "law.gamma_n", ["[0, inf)"]),
    ({"law.mu": "half"}, "law.mu", ["wrong type str", "number"]),
    ({"law.mu_wall": -0.1}, "law.mu_wall", ["[0, inf)"]),
    (
        {"law.wall_curvature": "herz"},
        "law.wall_curvature",
        ['"hertz", "flat", "lammps"', 'did you mean "hertz"'],
    ),
    ({"numerics.dt": 1e-3}, "numerics.dt", ["0.001", "steps", "(0, 0.000346] tau"]),
    ({"numerics.dt": -1e-4}, "numerics.dt", ["(0, inf)"]),
    ({"numerics.dt": math.nan}, "numerics.dt", ["finite"]),
    ({"numerics.skin": 0.0}, "numerics.skin", ["(0, 2]"]),
    ({"numerics.threads": -1}, "numerics.threads", ["[0, inf)"]),
    ({"protocol.flow_criterion": "cycle"}, "protocol.flow_criterion", ['did you mean "cycled"']),
    ({"protocol.settle_ke": 0.0}, "protocol.settle_ke", ["(0, inf)"]),
    ({"protocol.jam_window": 0.1}, "protocol.sample_interval", ["jam_window"]),
    ({"protocol.steady_windows": 1}, "protocol.steady_windows", ["[2, inf)"]),
    ({"protocol.pour_fill": 0.7}, "protocol.pour_fill", ["(0, 0.4]"]),
    ({"output.formats": ["npz", "pdb"]}, "output.formats", ['"pdb"', "lammps-dump"]),
    ({"output.checkpoint_keep": 0}, "output.checkpoint_keep", ["[1, inf)"]),
    ({"geometry.rf": 2.0}, "geometry.rf", ['did you mean "r_f"', "known keys"]),
    ({"law.normal": "hook"}, "law.normal", ['"hook"', "hertz", "hooke"]),
    ({"law.normal": 3}, "law.normal", ["3"]),
    ({"law.rolling_k": 0.0}, "law.rolling_k", ["(0, inf)"]),
    ({"law.rolling_k": -5.0}, "law.rolling_k", ["-5", "(0, inf)"]),
    ({"law.rolling_gamma": -1.0}, "law.rolling_gamma", ["[0, inf)"]),
    ({"law.mu_roll": -0.1}, "law.mu_roll", ["[0, inf)"]),
    ({"law.mu_roll": 0.2}, "law.rolling_k", ["must be given", "(0, inf)"]),
]


@pytest.mark.parametrize(
    ("changes", "fieldpath", "fragments"), BAD, ids=[b[1] + str(i) for i, b in enumerate(BAD)]
)
def test_bad_field_raises_one_config_error(
    changes: dict[str, Any], fieldpath: str, fragments: list[str]
) -> None:
    e = _err(changes)
    msg = str(e)
    assert e.field == fieldpath
    assert msg.startswith(fieldpath + " = "), msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_dt_message_says_what_dt_would_do() -> None:
    msg = str(_err({"numerics.dt": 1e-3}))
    assert "10.4 steps" in msg and "at least 30" in msg and "sqrt(2 g height)" in msg
    # the soft variant of the paper allows a larger dt
    Scenario().updated({"law.k_n": 2e3, "numerics.dt": 1e-3})


def test_toml_unknown_key_table_and_syntax() -> None:
    with pytest.raises(
        hopperflow.ConfigError, match=r"grains.diamter = 1 is invalid: .*did you mean \"diameter\""
    ):
        Scenario.loads("[grains]\ndiamter = 1.0\n")
    with pytest.raises(hopperflow.ConfigError, match=r'geometri = .*did you mean "geometry"'):
        Scenario.loads("[geometri]\nradius = 3.0\n")
    with pytest.raises(hopperflow.ConfigError, match="not valid TOML"):
        Scenario.loads("[geometry\nradius = 3\n")
    with pytest.raises(hopperflow.ConfigError, match=r"geometry = 3 is invalid: must be a table"):
        Scenario.loads("geometry = 3\n")
    with pytest.raises(hopperflow.ConfigError, match="cannot be read"):
        Scenario.from_toml("/nonexistent/scenario.toml")


def test_int_accepted_for_float() -> None:
    sc = Scenario.loads("[geometry]\nr_f = 2\n")
    assert isinstance(sc.geometry.r_f, float) and sc.geometry.r_f == 2.0


def test_validate_after_attribute_change() -> None:
    sc = Scenario()
    sc.geometry.r_f = 20.0
    with pytest.raises(hopperflow.ConfigError, match=r"geometry.r_f = 20"):
        sc.validate()
    assert Scenario(geometry=Geometry(r_f=2.0)).geometry.r_f == 2.0


def test_derived_quantities() -> None:
    sc = Scenario()
    d = sc.derived()
    assert d.theta == pytest.approx(math.atan(7.0 / 50.0))
    assert d.theta_deg == pytest.approx(math.degrees(math.atan(0.14)))
    assert (d.K_n, d.G_n, d.G_t) == (4e5, 100.0, 0.0)
    assert d.K_t == pytest.approx(2 / 7 * 4e5)
    v = math.sqrt(2 * 160.0)
    assert d.impact_speed == pytest.approx(v)
    # Hertz: delta_max = (5 m_eff v^2 / (4 K_n sqrt(R_eff)))^(2/5), t_c = 2.9432 delta_max / v
    dmax = (5 * 0.5 * v * v / (4 * 4e5 * math.sqrt(0.25))) ** 0.4
    assert d.contact_time == pytest.approx(2.9432 * dmax / v, rel=1e-12)
    assert d.contact_time == pytest.approx(hertz_contact_time(4e5, 0.5, 0.5, 1.0, 1.0, v))
    assert d.steps_per_contact == pytest.approx(d.contact_time / 1e-4)
    assert 90 < d.steps_per_contact < 120
    assert d.dt_max == pytest.approx(d.contact_time / 30)
    # contact time scales as k_n^(-2/5)
    soft = sc.updated({"law.k_n": 2e3}).derived()
    assert soft.contact_time / d.contact_time == pytest.approx(100**0.4, rel=1e-9)
    # the shared reference packing of this scenario has its top at 144.9 d
    assert d.pile_height == pytest.approx(144.9, abs=1.5)
    assert d.freefall_height == pytest.approx(160.0 - d.pile_height)
    cone = math.pi / 3 * 50 * (1 + 10 + 100)
    assert d.hopper_volume == pytest.approx(cone + math.pi * 100 * (160 - 50 - 1.5))
    assert d.max_grains == int(PHI_RCP * d.hopper_volume / (math.pi / 6))
    assert "theta" in d.report() and set(d.as_dict()) >= {"theta", "contact_time", "K_n", "pile_height"}


def test_geometry_volume_inverse() -> None:
    g = Geometry()
    for z in (3.0, 25.0, 50.0, 120.0):
        assert g.height_of_volume(1.0, g.volume(1.0, z)) == pytest.approx(z, rel=1e-9)


def test_toml_round_trip_and_version() -> None:
    sc = Scenario().updated(
        {
            "name": 'odd "name"',
            "geometry.r_f": 2.25,
            "law.k_t": 5e4,
            "grains.polydispersity": 0.1,
            "output.formats": ["npz", "xyz"],
            "protocol.flow_criterion": "both",
        }
    )
    text = sc.to_toml()
    assert f'hopperflow_version = "{hopperflow.__version__}"' in text
    back = Scenario.loads(text)
    assert back == sc
    assert Scenario.loads(Scenario().to_toml()) == Scenario()
    assert Scenario.loads(Scenario().to_toml()).law.k_t is None


@pytest.mark.parametrize("name", ["hopper_reduced.toml", "hopper_paper.toml"])
def test_examples_load(name: str) -> None:
    sc = Scenario.from_toml(ROOT / "examples" / name)
    assert sc.source is not None and sc.source.name == name
    assert Scenario.loads(sc.to_toml()) == sc


def test_paper_example_is_the_paper() -> None:
    sc = Scenario.from_toml(ROOT / "examples" / "hopper_paper.toml")
    ref = Scenario()
    for table in ("geometry", "grains", "law", "numerics"):
        a, b = getattr(sc, table).to_dict(), getattr(ref, table).to_dict()
        a.pop("threads", None), b.pop("threads", None), a.pop("seed", None), b.pop("seed", None)
        a.pop("r_f", None), b.pop("r_f", None)
        assert a == b, table


def test_docs_cover_every_field() -> None:
    text = (ROOT / "docs" / "scenario.md").read_text()
    for s in SECTIONS:
        assert f"[{s.TABLE}]" in text
        for f in s.fields():
            assert re.search(rf"`{f.name}`", text), f"{s.TABLE}.{f.name} missing from docs/scenario.md"
    assert schema_markdown() in text, "docs/scenario.md field tables are stale: paste schema_markdown()"


def test_cache_keys_leave_out_later_fields_at_their_default() -> None:
    """The keys of cached packings and runs do not change when a field is added at its
    default (caches made before it existed are still found), and do change when it is set."""
    from hopperflow.protocol import packing_key
    from hopperflow.scenario import KEY_LATER_FIELDS

    sc = Scenario()
    key = sc.key_dict()
    before = sc.to_dict()
    for table, name in KEY_LATER_FIELDS:
        assert name in before[table] and name not in key[table]
        del before[table][name]
    assert key == before
    hooke = sc.updated({"law.normal": "hooke"})
    assert hooke.key_dict()["law"]["normal"] == "hooke"
    assert packing_key(hooke) != packing_key(sc)
    assert packing_key(sc.updated({"law.mu_roll": 0.1, "law.rolling_k": 1e3})) != packing_key(sc)
