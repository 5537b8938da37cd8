"""Clog detection and arch identification on hand-built configurations; the [clog] table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hopperflow.clog import arch as ar
from hopperflow.clog import config
from hopperflow.clog import restart as rs
from hopperflow.scenario import ScenarioError

ROOT = Path(__file__).resolve().parents[1]


def three_grain_arch(extra: list[tuple[float, float, float]] = ()) -> tuple[np.ndarray, ...]:
    """Grains 1-3 an arch over the aperture in the x-z plane (1 and 3 on the wall), 4 on top
    of 2, 5 hanging on 2 by one contact; ``extra`` grains after them (ids 6, ...)."""
    x = np.array([[-0.95, 0, 0.35], [0, 0, 0.6], [0.95, 0, 0.35], [0, 0, 1.55], [0.3, 0.9, 0.45], *extra])
    ids = np.arange(1, x.shape[0] + 1, dtype=np.uint64)
    r = np.full(x.shape[0], 0.5)
    contacts = {
        "id_i": np.array([1, 2, 2, 2], dtype=np.uint64),
        "id_j": np.array([2, 3, 4, 5], dtype=np.uint64),
        "fnorm": np.array([3.0, 3.0, 1.0, 0.5]),
    }
    return ids, x, r, contacts


def test_arch_found_with_its_geometry() -> None:
    ids, x, r, c = three_grain_arch()
    a = ar.find_arch(ids, x, r, c, np.array([1, 3]), r_f=1.2, arch_height=3.0)
    assert a is not None
    assert a.ids.tolist() == [1, 2, 3]  # not 4 (above 2), not 5 (one contact: dangling)
    assert a.wall_ids.tolist() == [1, 3]
    assert a.n == 3
    assert a.span == pytest.approx(1.9)
    assert a.height == pytest.approx(0.25)
    assert a.max_angle == pytest.approx(180 - 2 * math.degrees(math.atan2(0.25, 0.95)))
    assert a.below_empty and a.covers


def test_arch_needs_two_wall_feet_and_load() -> None:
    ids, x, r, c = three_grain_arch()
    assert ar.find_arch(ids, x, r, c, np.array([1]), r_f=1.2, arch_height=3.0) is None
    # the contact 2-3 carries no load above the threshold: no chain from wall to wall
    c2 = dict(c)
    c2["fnorm"] = np.array([3.0, 0.1, 1.0, 0.5])
    assert ar.find_arch(ids, x, r, c2, np.array([1, 3]), r_f=1.2, arch_height=3.0, arch_force=0.2) is None
    assert (
        ar.find_arch(ids, x, r, c2, np.array([1, 3]), r_f=1.2, arch_height=3.0, arch_force=0.05) is not None
    )


def test_arch_flags_a_grain_below_and_a_gap() -> None:
    ids, x, r, c = three_grain_arch([(0.1, 0.0, -0.8)])
    a = ar.find_arch(ids, x, r, c, np.array([1, 3]), r_f=1.2, arch_height=3.0)
    assert a is not None and not a.below_empty
    ids, x, r, c = three_grain_arch()
    wide = ar.find_arch(ids, x, r, c, np.array([1, 3]), r_f=2.0, arch_height=3.0)
    assert wide is not None and not wide.covers  # a line of three grains leaves room beside it


def test_lowest_layer_shadow() -> None:
    x = np.array([[0, 0, 0.5], [0.3, 0, 1.4], [0.8, 0, 1.4]])
    r = np.full(3, 0.5)
    assert ar.lowest_layer(x, r, r_f=1.5, arch_height=3.0).tolist() == [True, False, True]


def test_at_rest() -> None:
    x = np.array([[0, 0, 0.5], [0, 0, 8.0]])
    v = np.array([[0, 0, 0.001], [0, 0, -3.0]])  # the second is far from the aperture
    r = np.full(2, 0.5)
    ok, vmax, n = ar.at_rest(x, v, r, r_f=1.0, rest_radius=2.0, rest_speed=0.01)
    assert ok and n == 1 and vmax == pytest.approx(0.001)
    v[0, 2] = 0.05
    assert not ar.at_rest(x, v, r, r_f=1.0, rest_radius=2.0, rest_speed=0.01)[0]


def test_wrapped_z() -> None:
    assert ar.wrapped_z(np.array([19.5, 0.5, -0.3]), 20.0).tolist() == pytest.approx([-0.5, 0.5, -0.3])


# ---- the [clog] table --------------------------------------------------------------------------------


def example() -> config.ClogScenario:
    return config.load(ROOT / "examples" / "clog_small.toml")


def test_example_loads_and_round_trips() -> None:
    cs = example()
    again = config.loads(cs.to_toml())
    assert again.to_dict() == cs.to_dict()
    assert cs.jam_grains == 100
    assert cs.updated({"clog.jam_grains": 0}).jam_grains == cs.scenario.grains.n


@pytest.mark.parametrize(
    ("change", "field", "text"),
    [
        ({"clog.window": -1.0}, "clog.window", "(0, inf) tau"),
        ({"clog.apertures": [0.2]}, "clog.apertures", "[geometry.r_f_pour = 0.5, geometry.radius = 4) d"),
        ({"clog.apertures": []}, "clog.apertures", "non-empty"),
        ({"clog.apertures": [1.0, 1.0]}, "clog.apertures", "repeat"),
        ({"clog.check_interval": 5.0}, "clog.check_interval", "at most clog.window"),
        ({"clog.packings": 900}, "clog.packings", "at most clog.clogs"),
        ({"clog.restart": "shake"}, "clog.restart", 'one of "reinsert", "kick", "air", "vibrate"'),
        (
            {"clog.restart": "vibrate", "clog.vibrated_apertures": [], "clog.vibrate_amplitude": 9.0},
            "clog.vibrate_amplitude",
            "below half",
        ),
        ({"clog.vibrate_amplitude": 9.0}, "clog.vibrate_amplitude", "below half"),  # the vibrated members
        ({"clog.restart": "vibrate"}, "clog.vibrated_apertures", "must be empty"),
        ({"clog.vibrated_clogs": 3}, "clog.vibrated_clogs", "at least clog.packings = 20"),
        ({"clog.vibrated_apertures": [4.5]}, "clog.vibrated_apertures", "geometry.radius = 4) d"),
        ({"clog.vibrated_apertures": "1.2"}, "clog.vibrated_apertures", "list of numbers"),
        ({"clog.vibrate_frequency": 0.0}, "clog.vibrate_frequency", "(0, inf) 1/tau"),
        ({"clog.vibrate_gamma": -1.0}, "clog.vibrate_gamma", "[0, inf)"),
        ({"clog.air_steps": 0}, "clog.air_steps", "[1, 100]"),
        ({"clog.nope": 1}, "clog.nope", "unknown key in table [clog]"),
    ],
)
def test_bad_fields_are_named(change: dict, field: str, text: str) -> None:
    with pytest.raises(ScenarioError) as e:
        example().updated(change)
    assert e.value.field == field
    assert text in str(e.value)


def test_protocol_factory_and_vibration_amplitude() -> None:
    assert isinstance(rs.make("vibrate"), rs.Vibrate)
    assert isinstance(rs.make("reinsert"), rs.Reinsert)
    with pytest.raises(ScenarioError, match="must be one of"):
        rs.make("shake")
    c = example().updated({"clog.vibrate_gamma": 2.0, "clog.vibrate_frequency": 0.5}).clog
    assert c.vibration_gamma == pytest.approx(2.0)
    assert c.vibration_amplitude == pytest.approx(2.0 / (2 * math.pi * 0.5) ** 2)
    c = example().updated({"clog.vibrate_amplitude": 0.1}).clog
    assert c.vibration_gamma == pytest.approx(0.1 * (2 * math.pi) ** 2)


def test_docs_field_table_is_current() -> None:
    text = (ROOT / "docs" / "clogging.md").read_text()
    assert config.schema_markdown() in text


def test_a_failing_member_names_itself(tmp_path: Path) -> None:
    """Errors in a worker come back as one picklable RuntimeError naming the member."""
    import pickle

    from hopperflow.clog.ensemble import _member_task
    from hopperflow.clog.member import MemberSpec

    cs = example()
    with pytest.raises(RuntimeError, match=r"member r_f-1/packing-000: .*Error") as e:
        _member_task((cs.to_toml(), "", MemberSpec(1.0, 0, 1), str(tmp_path)))  # no packing there
    assert "member r_f-1/packing-000" in str(pickle.loads(pickle.dumps(e.value)))
