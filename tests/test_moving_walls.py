"""Moving walls through the binding: ``Simulation.set_wall_motion`` and friends, their errors,
and a checkpoint (HDF5, :mod:`hopperflow.checkpoint`) of a vibrating run that resumes bitwise."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hopperflow import ConfigError, checkpoint
from test_binding import make_pile


def _state(sim: object) -> list[np.ndarray]:
    order = np.argsort(sim.get("id"))  # type: ignore[attr-defined]
    return [np.asarray(sim.get(k))[order] for k in ("x", "v", "omega", "force", "torque")]  # type: ignore[attr-defined]


def test_set_wall_motion_and_errors() -> None:
    sim, _ = make_pile(20)
    (wid,) = sim.wall_ids
    with pytest.raises(ConfigError, match=r"amplitude.*>= 0"):
        sim.set_wall_motion(wid, -0.1, 1.0)
    with pytest.raises(ConfigError, match=r"period.*> 0"):
        sim.set_wall_motion(wid, 0.1, 0.0)
    with pytest.raises(ConfigError, match="period"):
        sim.set_wall_motion(wid, 0.1, math.inf)
    with pytest.raises(ConfigError, match="direction"):
        sim.set_wall_motion(wid, 0.1, 1.0, direction=(0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="waveform"):
        sim.set_wall_motion(wid, 0.1, 1.0, waveform="square")
    with pytest.raises(ConfigError, match="not a wall id"):
        sim.set_wall_motion(wid + 5, 0.1, 1.0)
    assert sim.wall_motions() == []
    sim.set_wall_motion(None, 0.1, 0.5, direction=(0.0, 0.0, 2.0), waveform="lammps")
    (m,) = sim.wall_motions()
    assert m["wall"] == wid and m["waveform"] == "one_minus_cos" and m["start"] == sim.time
    assert np.allclose(m["direction"], [0.0, 0.0, 1.0])
    sim.run(1250)  # a quarter period: the floor at A, moving up at A omega
    walls, vel = sim.walls_now()
    assert walls[0]["point"][2] == pytest.approx(0.1, abs=1e-12)
    assert vel[0, 2] == pytest.approx(0.1 * 2 * math.pi / 0.5, rel=1e-9)
    assert sim.walls()[0]["point"][2] == 0.0  # the base position
    sim.clear_wall_motion()
    assert sim.wall_motions() == []
    assert sim.walls_now()[0][0]["point"][2] == 0.0


def test_checkpoint_of_a_vibrating_run_resumes_bitwise(tmp_path: Path) -> None:
    sim, _ = make_pile(60)
    sim.run(2000)
    sim.set_wall_motion(sim.wall_ids[0], 0.15, 0.4, waveform="sin")
    sim.run(1777)
    path = checkpoint.save(tmp_path / "vib.h5", sim.snapshot(), "")
    sim.run(3000)
    fresh, _ = make_pile(60)
    fresh.restore(checkpoint.load(path).snapshot)
    (ma,), (mb,) = fresh.wall_motions(), sim.wall_motions()
    assert {k: v for k, v in ma.items() if k != "direction"} == {k: v for k, v in mb.items() if k != "direction"}
    assert np.array_equal(ma["direction"], mb["direction"])
    fresh.run(3000)
    for a, b in zip(_state(sim), _state(fresh), strict=True):
        assert np.array_equal(a, b)
    # A snapshot without the motion keys (written before walls moved) restores with none.
    old = {k: v for k, v in sim.snapshot().items() if not k.startswith("wallmotion") and k != "wall_build_time"}
    fresh.restore(old)
    assert fresh.wall_motions() == []
    bad = dict(sim.snapshot())
    bad["wallmotion_params"] = np.asarray(bad["wallmotion_params"])[:-1]
    with pytest.raises(Exception, match="wallmotion_params"):
        fresh.restore(bad)
