"""The PyO3 binding: argument checking, id ordering, snapshots, diagnostics, exceptions."""

from __future__ import annotations

import os
import signal
import threading
import time
from typing import Any

import numpy as np
import pytest

import hopperflow as hf
from hopperflow import ConfigError, HopperflowError, Simulation, SnapshotError, UnstableError

LAW = hf.PAPER_LAW
#: The paper's law with strong normal damping, so that a small pile settles in a few tau.
PILE_LAW = dict(hf.PAPER_LAW, gamma_n=5000.0)


def lattice(n: int, width: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n grain centres on a loose lattice in [0, width)^2 x [0.6, ...), and small velocities."""
    rng = np.random.default_rng(seed)
    per_row = round(width / 1.1)
    k = np.arange(n)
    layer = k // per_row**2
    shift = (layer % 2) * 0.55  # alternate layers sit over the holes of the one below
    x = np.column_stack(
        [
            (k % per_row) * 1.1 + 0.55 + shift,
            ((k // per_row) % per_row) * 1.1 + 0.55 + shift,
            layer * 1.1 + 0.6,
        ]
    )
    x[:, :2] += rng.uniform(-0.03, 0.03, size=(n, 2))
    return x, rng.normal(scale=0.1, size=(n, 3))


def make_pile(n: int = 120, seed: int = 0, shuffle: bool = True, **kw: Any) -> tuple[Simulation, np.ndarray]:
    """A periodic-in-x,y box with a frictional floor; ids shuffled with respect to memory."""
    width = 6.6
    x, v = lattice(n, width, seed)
    rng = np.random.default_rng(seed + 1)
    ids = rng.permutation(n) * 3 + 7 if shuffle else np.arange(n)
    radius = rng.uniform(0.45, 0.5, n)
    mass = radius**3 / 0.125
    sim = Simulation(
        ids,
        x,
        v,
        np.zeros((n, 3)),
        radius,
        mass,
        [0.0, 0.0, -1.0],
        [width, width, 30.0],
        [True, True, False],
        **PILE_LAW,
        **kw,
    )
    sim.add_plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.5)
    return sim, ids


@pytest.fixture(scope="module")
def settled() -> Simulation:
    sim, _ = make_pile()
    sim.run(30000)
    return sim


def base_args(n: int = 4) -> dict[str, Any]:
    x = np.column_stack([np.arange(n) * 2.0, np.zeros(n), np.ones(n)])
    return dict(
        ids=np.arange(1, n + 1),
        x=x,
        v=np.zeros((n, 3)),
        omega=np.zeros((n, 3)),
        radius=np.full(n, 0.5),
        mass=np.ones(n),
        box_lo=[-10.0, -10.0, -10.0],
        box_hi=[10.0, 10.0, 10.0],
        periodic=[False, False, False],
    )


def construct(**over: Any) -> Simulation:
    a = base_args()
    law = dict(LAW)
    for k, val in over.items():
        if k in law:
            law[k] = val
        else:
            a[k] = val
    pos = [a.pop(k) for k in ["ids", "x", "v", "omega", "radius", "mass", "box_lo", "box_hi", "periodic"]]
    return Simulation(*pos, **law, **a)


# ---- construction ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "bad", "expect"),
    [
        ("x", np.zeros((4, 2)), "(N, 3)"),
        ("x", np.zeros((3, 3)), "(N, 3)"),
        ("v", np.zeros(12), "(N, 3)"),
        ("omega", np.zeros((4, 3, 1)), "(N, 3)"),
        ("radius", np.full((4, 1), 0.5), "(N,)"),
        ("mass", np.ones(5), "(N,)"),
        ("box_lo", [0.0, 0.0], "(3,)"),
        ("box_hi", np.zeros((3, 1)), "(3,)"),
        ("periodic", [True, False], "(N,) with N = 3"),
        ("ids", np.arange(4.0), "integer"),
        ("ids", np.array([1, 2, -3, 4]), "non-negative"),
        ("ids", np.arange(8).reshape(4, 2), "(M,)"),
        ("gravity", [0.0, -1.0], "(3,)"),
        ("x", [["a", "b", "c"]] * 4, "float64"),
    ],
)
def test_bad_arrays_name_the_argument(name: str, bad: Any, expect: str) -> None:
    with pytest.raises(ConfigError) as e:
        construct(**{name: bad})
    msg = str(e.value)
    assert f"`{name}`" in msg
    assert expect in msg


def test_lists_and_other_dtypes_are_accepted() -> None:
    a = base_args()
    sim = construct(
        ids=a["ids"].astype(np.uint64),
        x=a["x"].tolist(),
        radius=np.full(4, 0.5, dtype=np.float32),
        periodic=np.array([False, False, False]),
        gravity=(0, 0, -2),
    )
    assert sim.n == 4
    assert sim.gravity == (0.0, 0.0, -2.0)


@pytest.mark.parametrize(
    ("over", "expect"),
    [
        (dict(ids=np.array([1, 2, 2, 4])), "grain id 2 appears more than once"),
        (dict(radius=np.array([0.5, -0.5, 0.5, 0.5])), "radius of grain id 2"),
        (dict(mass=np.array([1.0, 1.0, 0.0, 1.0])), "mass of grain id 3"),
        (dict(kn=-1.0), "kn"),
        (dict(mu=float("nan")), "mu"),
        (dict(dt=0.0), "dt"),
        (dict(skin=-0.1), "skin"),
        (dict(max_overlap=2.0), "max_overlap"),
        (dict(box_lo=[0, 0, 0], box_hi=[2, 10, 10], periodic=[True, False, False]), "periodic box length"),
        (dict(box_lo=[0, 0, 0], box_hi=[0, 10, 10]), "box axis 0"),
    ],
)
def test_engine_config_errors(over: dict[str, Any], expect: str) -> None:
    with pytest.raises(ConfigError, match=expect) as e:
        construct(**over)
    assert isinstance(e.value, ValueError)
    assert isinstance(e.value, HopperflowError)


def test_walls_and_their_errors() -> None:
    sim = construct()
    assert sim.add_plane([0, 0, 0], [0, 0, 2], 0.5) == 0
    assert sim.add_cylinder(5.0, 0.0, 10.0, 0.5) == 1
    assert sim.add_cone(1.0, 5.0, 0.0, 5.0, 0.5, curvature="lammps", axis=(1.0, 0.0)) == 2
    assert sim.add_hopper(5.0, 1.0, 0.0, 5.0, 20.0, 0.5, curvature="flat") == 3
    assert sim.add_revolution([[2.0, 0.0], [3.0, 1.0], [3.0, 4.0]], 0.3) == 4
    assert sim.wall_ids == [0, 1, 2, 3, 4]
    walls = sim.walls()
    assert walls[0]["kind"] == "plane"
    np.testing.assert_array_equal(walls[0]["normal"], [0.0, 0.0, 1.0])
    assert walls[2]["curvature"] == "lammps"
    np.testing.assert_array_equal(walls[2]["axis"], [1.0, 0.0])
    np.testing.assert_array_equal(walls[3]["profile"], [[1.0, 0.0], [5.0, 5.0], [5.0, 20.0]])
    sim.remove_wall(1)
    assert sim.wall_ids == [0, 2, 3, 4]
    with pytest.raises(ConfigError, match="no wall with id 1"):
        sim.remove_wall(1)
    with pytest.raises(ValueError, match="curvature") as e:
        sim.add_cylinder(5.0, 0.0, 10.0, 0.5, curvature="round")
    assert "'flat', 'hertz', 'lammps'" in str(e.value)
    with pytest.raises(ConfigError, match="plane normal"):
        sim.add_plane([0, 0, 0], [0, 0, 0], 0.5)
    with pytest.raises(ConfigError, match="wall mu"):
        sim.add_cylinder(5.0, 0.0, 10.0, -1.0)
    with pytest.raises(ConfigError, match="strictly"):
        sim.add_cone(1.0, 2.0, 5.0, 5.0, 0.5)
    with pytest.raises(ConfigError, match="`axis`"):
        sim.add_cylinder(5.0, 0.0, 10.0, 0.5, axis=(0.0, 0.0, 0.0))


def test_properties_and_setters() -> None:
    sim = construct(threads=1, dt=2e-4, skin=0.3)
    assert (sim.n, sim.step, sim.time, sim.threads) == (4, 0, 0.0, 1)
    assert sim.dt == 2e-4 and sim.skin == 0.3 and sim.max_overlap == 0.25
    assert sim.box_lo == (-10.0, -10.0, -10.0) and sim.periodic == (False, False, False)
    sim.dt = 1e-4
    assert sim.dt == 1e-4
    with pytest.raises(ConfigError, match="dt"):
        sim.dt = -1.0
    sim.set_gravity([0.0, 0.0, -2.0])
    assert sim.gravity == (0.0, 0.0, -2.0)
    sim.set_law(kn=1e5, kt=2e4, gamma_n=10.0, gamma_t=1.0, mu=0.3)
    assert sim.law == {
        "kn": 1e5, "kt": 2e4, "gamma_n": 10.0, "gamma_t": 1.0, "mu": 0.3,
        "normal": "hertz", "rolling_k": None, "rolling_gamma": None, "mu_roll": None,
        "wall_slip": "spec",
    }
    with pytest.raises(ConfigError, match="gamma_n"):
        sim.set_law(1e5, 2e4, -1.0, 0.0, 0.3)
    sim.run(10)
    assert sim.step == 10
    assert sim.time == pytest.approx(1e-3)
    assert sim.n_builds >= 1
    with pytest.raises(ConfigError, match="unknown quantity"):
        sim.get("velocity")  # type: ignore[arg-type]


def test_law_from_silbert_is_the_paper_law() -> None:
    law = dict(hf.PAPER_LAW)
    assert (law.pop("normal"), law.pop("rolling_k"), law.pop("rolling_gamma"), law.pop("mu_roll"),
            law.pop("wall_slip")) == ("hertz", None, None, None, "spec")
    assert law == pytest.approx(
        {"kn": 4e5, "kt": 4e5 * 2 / 7, "gamma_n": 100.0, "gamma_t": 0.0, "mu": 0.5}
    )
    assert hf.law_from_silbert(kn=2e3, d=2.0)["kn"] == 2e3


# ---- id order ----------------------------------------------------------------------------


def test_get_is_ordered_by_id_and_returns_copies() -> None:
    n = 30
    sim, ids = make_pile(n)
    x0, _ = lattice(n, 6.6)
    order = np.argsort(ids)
    got = sim.get("id")
    assert got.dtype == np.uint64
    np.testing.assert_array_equal(got, np.sort(ids))
    np.testing.assert_array_equal(sim.get("x"), x0[order])
    r = sim.get("radius")
    assert r.shape == (n,)
    for name in ["v", "omega", "force", "torque", "x_unwrapped"]:
        a = sim.get(name)  # type: ignore[arg-type]
        assert a.shape == (n, 3) and a.dtype == np.float64
    assert sim.get("image").dtype == np.int32
    a = sim.get("x")
    a[:] = 0.0
    assert not np.all(sim.get("x") == 0.0), "get() must return a copy"


def test_set_state_takes_arrays_in_id_order() -> None:
    sim, _ = make_pile(20)
    x = sim.get("x")
    v = np.arange(60.0).reshape(20, 3) * 1e-3
    sim.set_state(v=v)
    np.testing.assert_array_equal(sim.get("v"), v)
    np.testing.assert_array_equal(sim.get("x"), x)
    x2 = x + [0.0, 0.0, 0.5]
    sim.set_state(x=x2, omega=-v, image=np.ones((20, 3), dtype=np.int64))
    np.testing.assert_array_equal(sim.get("x"), x2)
    np.testing.assert_array_equal(sim.get("omega"), -v)
    np.testing.assert_array_equal(sim.get("x_unwrapped"), x2 + [6.6, 6.6, 31.0])
    with pytest.raises(ConfigError, match=r"`v`.*N = sim\.n = 20"):
        sim.set_state(v=np.zeros((19, 3)))
    with pytest.raises(ConfigError, match="non-finite"):
        sim.set_state(x=np.full((20, 3), np.nan))


def test_periodic_wrap_keeps_unwrapped_positions() -> None:
    sim, _ = make_pile(30)
    v = np.zeros((30, 3))
    v[:, 0] = 20.0  # everyone drifts along periodic x
    sim.set_gravity([0.0, 0.0, 0.0])
    sim.set_state(v=v)
    x0 = sim.get("x_unwrapped")
    sim.run(2000)
    assert sim.get("image")[:, 0].max() >= 1
    x = sim.get("x")
    assert x[:, 0].min() >= 0.0 - 0.2 and x[:, 0].max() < 6.6 + 0.2
    np.testing.assert_allclose(sim.get("x_unwrapped")[:, 0] - x0[:, 0], 4.0, atol=0.5)


# ---- running and snapshots ---------------------------------------------------------------


def all_state(sim: Simulation) -> dict[str, np.ndarray]:
    return {k: sim.get(k) for k in ["x", "v", "omega", "force", "torque", "image"]}  # type: ignore[misc]


def assert_bitwise(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k, strict=True)


def test_chunked_run_equals_one_run() -> None:
    a, _ = make_pile(60)
    b, _ = make_pile(60)
    a.run(2500)
    for _ in range(25):
        b.run(100)
    assert a.step == b.step == 2500
    assert_bitwise(all_state(a), all_state(b))


def test_snapshot_holds_everything(settled: Simulation) -> None:
    s = settled.snapshot()
    n = settled.n
    assert s["version"] == hf.SNAPSHOT_VERSION
    assert s["step"] == settled.step and s["time"] == settled.time
    for k in ["x", "v", "omega", "force", "torque", "x_ref"]:
        assert s[k].shape == (n, 3)
    assert s["image"].dtype == np.int32
    k = len(s["pair_id_a"])
    assert k > n, "a settled pile has more contacts than grains"
    assert np.all(s["pair_id_a"] < s["pair_id_b"])
    assert s["pair_s"].shape == (k, 3) and np.any(s["pair_s"] != 0.0)
    assert s["pair_touching"].dtype == np.bool_ and s["pair_touching"].all()
    assert len(s["wall_grain"]) > 0 and np.all(s["wall_wall"] == 0)
    np.testing.assert_array_equal(s["wall_ids"], [0])
    assert sorted(s["id"].tolist()) == settled.get("id").tolist()


def test_snapshot_restore_continues_bitwise() -> None:
    ref, _ = make_pile()
    ref.set_record_ended(True)
    ref.run(6000)
    ref.take_ended()
    snap = ref.snapshot()
    ref.run(3000)
    expect = all_state(ref)
    expect_snap = ref.snapshot()
    ended = ref.take_ended()
    assert len(ended["id"]) > 0

    # Into the same object...
    ref.restore(snap)
    assert ref.step == 6000
    ref.run(3000)
    assert_bitwise(all_state(ref), expect)
    assert_bitwise(ref.take_ended(), ended)

    # ... and into a fresh one built from other initial data, through plain copies.
    fresh, _ = make_pile(seed=0)
    fresh.set_record_ended(True)
    copied = {k: (np.array(v) if isinstance(v, np.ndarray) else v) for k, v in snap.items()}
    fresh.restore(copied)
    np.testing.assert_array_equal(fresh.get("force"), make_force(snap, fresh))
    fresh.run(3000)
    assert_bitwise(all_state(fresh), expect)
    assert_bitwise(fresh.snapshot(), expect_snap)
    assert_bitwise(fresh.take_ended(), ended)


def make_force(snap: dict[str, Any], sim: Simulation) -> np.ndarray:
    """The snapshot's forces in id order."""
    order = np.argsort(snap["id"])
    return snap["force"][order]


def test_restore_errors() -> None:
    sim, _ = make_pile(30)
    sim.run(100)
    snap = sim.snapshot()
    bad = dict(snap)
    del bad["pair_s"]
    with pytest.raises(SnapshotError, match="pair_s"):
        sim.restore(bad)
    bad = dict(snap, x=snap["x"][:-1])
    with pytest.raises(SnapshotError, match="`x`"):
        sim.restore(bad)
    bad = dict(snap, version=99)
    with pytest.raises(SnapshotError, match="version 99"):
        sim.restore(bad)
    bad = dict(snap, walldef_kind=np.full_like(snap["walldef_kind"], 7))
    with pytest.raises(SnapshotError, match="wall definition 0") as e:
        sim.restore(bad)
    assert isinstance(e.value, ValueError) and isinstance(e.value, HopperflowError)
    # A snapshot carries its walls: restoring into a simulation without any brings them.
    other = construct()
    other.restore(snap)
    assert other.wall_ids == sim.wall_ids
    sim.run(50)
    other.run(50)
    assert np.array_equal(other.get("x"), sim.get("x"))
    with pytest.raises(SnapshotError, match="mapping"):
        sim.restore(42)  # type: ignore[arg-type]


# ---- diagnostics -------------------------------------------------------------------------


def test_contacts_sum_to_pair_forces(settled: Simulation) -> None:
    ids = settled.get("id")
    radius = settled.get("radius")
    c = settled.contacts()
    m = len(c["id_i"])
    assert m > 0
    for k in ["normal", "ft", "position"]:
        assert c[k].shape == (m, 3)
    np.testing.assert_allclose(np.linalg.norm(c["normal"], axis=1), 1.0, rtol=1e-12)
    assert np.all(c["overlap"] > 0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", c["ft"], c["normal"]), 0.0, atol=1e-9)
    i = np.searchsorted(ids, c["id_i"])
    j = np.searchsorted(ids, c["id_j"])
    fi = c["fnorm"][:, None] * c["normal"] + c["ft"]
    f = np.zeros((len(ids), 3))
    np.add.at(f, i, fi)
    np.add.at(f, j, -fi)
    nxft = np.cross(c["normal"], c["ft"])
    t = np.zeros((len(ids), 3))
    np.add.at(t, i, -radius[i, None] * nxft)
    np.add.at(t, j, -radius[j, None] * nxft)
    pf, pt = settled.pair_forces()
    scale = np.abs(pf).max()
    np.testing.assert_allclose(f, pf, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(t, pt, rtol=0, atol=1e-10 * scale)
    # Total force = pair forces + gravity + walls.
    w = settled.wall_contacts()
    fw = np.zeros((len(ids), 3))
    np.add.at(fw, np.searchsorted(ids, w["id"]), w["f"])
    grav = settled.get("mass")[:, None] * np.array(settled.gravity)
    np.testing.assert_allclose(settled.get("force"), pf + grav + fw, rtol=0, atol=1e-10 * scale)


def test_wall_contacts_carry_the_weight(settled: Simulation) -> None:
    w = settled.wall_contacts()
    assert set(w) == {"id", "wall", "facet", "overlap", "fnorm", "f"}
    weight = settled.get("mass").sum()
    # Settled for 3 tau from a loose lattice: the floor carries the weight within 5 %.
    assert w["fnorm"].sum() == pytest.approx(weight, rel=0.05)
    assert np.all(w["overlap"] > 0)
    assert settled.kinetic_energy() < 0.01 * settled.n
    assert settled.elastic_energy() > 0


def test_ended_contacts_are_recorded() -> None:
    sim, _ = make_pile(60)
    sim.set_record_ended(True)
    sim.run(10000)
    e = sim.take_ended()
    assert set(e) == {"id", "partner", "is_wall", "impulse", "start_step", "end_step", "position"}
    assert len(e["id"]) > 0
    assert np.all(e["end_step"] >= e["start_step"])
    assert e["is_wall"].dtype == np.bool_
    assert len(sim.take_ended()["id"]) == 0, "take_ended drains"


# ---- exceptions --------------------------------------------------------------------------


def test_exception_hierarchy() -> None:
    assert issubclass(ConfigError, HopperflowError) and issubclass(ConfigError, ValueError)
    assert issubclass(SnapshotError, HopperflowError) and issubclass(SnapshotError, ValueError)
    assert issubclass(UnstableError, HopperflowError) and issubclass(UnstableError, RuntimeError)
    assert issubclass(hf.DataFileError, HopperflowError) and issubclass(hf.DataFileError, ValueError)
    assert ConfigError.__module__ == "hopperflow"


def test_one_grain_rests_on_the_floor_with_its_weight() -> None:
    a = base_args(1)
    # Start at the resting overlap of Hertz on a flat wall, F = K_n sqrt(R) delta^(3/2) = mg.
    delta = (1.0 / (LAW["kn"] * np.sqrt(0.5))) ** (2 / 3)
    a["x"] = np.array([[0.0, 0.0, 0.5 - delta]])
    sim = Simulation(*a.values(), **LAW)
    sim.add_plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.5)
    sim.run(20000)
    w = sim.wall_contacts()
    assert w["id"].tolist() == [1] and w["wall"].tolist() == [0] and w["facet"].tolist() == [0]
    assert w["fnorm"][0] == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(w["f"][0], [0.0, 0.0, 1.0], atol=1e-6)
    assert w["overlap"][0] == pytest.approx(delta, rel=1e-6)
    np.testing.assert_allclose(sim.get("force"), 0.0, atol=1e-6)


def test_unstable_error_passes_the_engine_message() -> None:
    sim = construct(x=np.array([[0.0, 0, 0], [0.4, 0, 0], [5, 0, 0], [8, 0, 0]]))
    with pytest.raises(UnstableError) as e:
        sim.run(10)
    msg = str(e.value)
    assert msg.startswith("instability at step 0: grain id 1: overlaps grain id 2")
    assert "Reduce dt" in msg
    assert isinstance(e.value, RuntimeError)


def test_timings_break_the_runs_down_by_phase() -> None:
    sim, _ = make_pile(80, threads=2)
    sim.set_tuning(min_grains_per_thread=0)
    t0 = time.perf_counter()
    sim.run(50)
    sim.run(30)
    wall = time.perf_counter() - t0
    t = sim.timings
    assert t["steps"] == 80
    assert 0 <= t["builds"] < sim.n_builds  # (the builds of steps; n_builds counts setup too)
    phases = ["integrate", "neighbor", "pairs", "gather", "walls"]
    assert all(t[k] >= 0.0 for k in phases + ["force_idle"])
    assert 0.0 < sum(t[k] for k in phases) <= wall
    # Idle thread-seconds of 2 threads cannot exceed the force phase's thread-seconds.
    assert t["force_idle"] <= 2.0 * (t["pairs"] + t["gather"] + t["walls"]) + 1e-9


def test_the_cpu_path_is_timed_or_chosen_and_never_changes_results() -> None:
    runs = []
    for path in [None, "scalar"]:
        sim, _ = make_pile(80, threads=1)
        if path is not None:
            sim.set_tuning(cpu_path=path)
        sim.run(300)
        t = sim.timings
        assert t["cpu_path"] in ("avx512", "avx2", "scalar")
        assert set(t["cpu_trial"]) <= {"avx512", "avx2", "scalar"}
        if path is not None:
            assert t["cpu_path"] == path and sim.tuning["cpu_path"] == path
        runs.append(all_state(sim))
    assert_bitwise(runs[0], runs[1])
    with pytest.raises(hf.ConfigError, match="cpu_path"):
        sim.set_tuning(cpu_path="neon")


def test_ctrl_c_interrupts_a_long_run() -> None:
    sim = construct()
    sim.set_gravity([0.0, 0.0, 0.0])
    # Python's own SIGINT handler for the test: a process started in the background by a
    # non-interactive shell ignores SIGINT, and the run below would then never end.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            sim.run(10**10)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert 0 < sim.step < 10**10
    assert sim.step % 1000 == 0, "interrupted between chunks, at a step boundary"


def test_results_do_not_depend_on_threads_and_sorting_is_deterministic() -> None:
    runs = []
    for threads, sort in [(1, True), (2, True), (1, False), (2, False)]:
        sim, _ = make_pile(80, threads=threads)
        sim.set_tuning(sort_grains=sort, min_grains_per_thread=0)  # both threads even for 80 grains
        sim.run(3000)
        runs.append(all_state(sim))
    assert_bitwise(runs[0], runs[1])
    assert_bitwise(runs[2], runs[3])


def test_reflect_top_is_a_setting_snapshots_keep() -> None:
    """``reflect_top``: off unless asked; a grain thrown up through the top comes back down
    at the top with it and wraps to the bottom without; snapshots carry it (absent: off)."""

    def thrown(**kw: Any) -> Simulation:
        x = np.array([[0.0, 0.0, 9.0], [3.0, 0.0, 2.0]])
        v = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0]])
        return Simulation(np.array([1, 2], dtype=np.uint64), x, v, np.zeros((2, 3)), np.full(2, 0.5),
                          np.ones(2), [-5.0, -5.0, 0.0], [5.0, 5.0, 10.0], [False, False, True],
                          kn=4e5, kt=4e5 * 2 / 7, gamma_n=100.0, gamma_t=0.0, mu=0.5,
                          dt=1e-3, gravity=[0.0, 0.0, -1.0], threads=1, **kw)

    off, on = thrown(), thrown(reflect_top=True)
    assert not off.reflect_top and on.reflect_top
    off.run(1000)
    on.run(1000)
    z_off, z_on = off.get("x_unwrapped")[0, 2], on.get("x_unwrapped")[0, 2]
    assert z_off == pytest.approx(10.5, abs=1e-2), "unwrapped: it rose through the top"
    assert z_on < 10.0 and on.get("v")[0, 2] < 0.0, (z_on, on.get("v")[0])
    s = on.snapshot()
    assert s["reflect_top"] is True
    off.restore(s)
    assert off.reflect_top
    s.pop("reflect_top")
    on.restore(s)
    assert not on.reflect_top
    on.set_reflect_top(True)
    assert on.reflect_top
