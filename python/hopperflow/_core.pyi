"""Typed stub of the compiled module ``hopperflow._core`` (thin PyO3 bindings of the engine).

Units are the paper's: grain diameter d = 1, mass m = 1, gravity g = 1, time tau = sqrt(d/g).
Every per-grain array returned is a new numpy array ordered by grain id, except in
``Simulation.snapshot()``, which keeps the engine's memory order.
"""

from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

__version__: str
SNAPSHOT_VERSION: int

Curvature = Literal["flat", "hertz", "lammps"]
GetName = Literal[
    "id", "x", "v", "omega", "force", "torque", "radius", "mass", "image", "x_unwrapped",
    "passes", "collisions", "last_collision",
]

class LawParams(TypedDict):
    """The contact law in LAMMPS' parameterisation (type-checking only; a plain dict at run time)."""

    kn: float
    kt: float
    gamma_n: float
    gamma_t: float
    mu: float
    normal: str
    rolling_k: float | None
    rolling_gamma: float | None
    mu_roll: float | None
    wall_slip: str

class HopperflowError(Exception):
    """Base class of every error raised by hopperflow."""

class ConfigError(HopperflowError, ValueError):
    """A parameter, an array shape or length, a grain id or a wall id is invalid."""

class UnstableError(HopperflowError, RuntimeError):
    """The run became unphysical and stopped; the message says where and what to change."""

class SnapshotError(HopperflowError, ValueError):
    """A snapshot given to ``Simulation.restore`` is incomplete or inconsistent."""

def law_from_silbert(
    kn: float = 2.0e5,
    kt: float | None = None,
    gamma_n: float = 50.0,
    gamma_t: float = 0.0,
    mu: float = 0.5,
    d: float = 1.0,
) -> LawParams:
    """LAMMPS-parameterised Hertz law (kn, kt, gamma_n, gamma_t, mu; normal "hertz", no
    rolling resistance) from Silbert's parameters.

    K_n = 2 k_n / d, K_t = 2 k_t / d (k_t = 2/7 k_n if ``kt`` is None), G_n = 2 gamma_n,
    G_t = 2 gamma_t. The defaults are the paper's values.
    """

class Simulation:
    """Frictional Hertz-history spheres under gravity, with walls and periodic axes.

    Args:
        ids: (N,) int64 or uint64 unique grain ids.
        x, v, omega: (N, 3) float64 positions [d], velocities [d/tau], angular
            velocities [1/tau].
        radius, mass: (N,) float64 [d], [m].
        box_lo, box_hi: (3,) box corners [d]; only periodic axes use them.
        periodic: three booleans.
        kn, kt: K_n, K_t of LAMMPS' gran/hertz/history [mg/d^(3/2)] (with ``normal =
            "hooke"``: of gran/hooke/history [mg/d]).
        gamma_n, gamma_t: G_n, G_t damping rates [1/tau].
        mu: grain-grain friction coefficient.
        normal: the normal force law, "hertz" (F = sqrt(delta R_eff) (K_n delta - m_eff G_n
            v_n)) or "hooke" (F = K_n delta - m_eff G_n v_n).
        rolling_k, rolling_gamma, mu_roll: rolling resistance as LAMMPS' ``rolling sds``
            (spring [mg/d], dashpot [m/tau], slider); ``rolling_k`` None: none.
        wall_slip: a wall contact's history after a Coulomb slip, "spec" (it gives the
            limited force) or "lammps" (times the Hertz factor, as LAMMPS' fix wall/gran
            hertz/history).
        dt: timestep [tau].
        skin: Verlet skin [d].
        gravity: (3,) acceleration [g].
        max_overlap: largest overlap allowed, as a fraction of the smaller diameter.
        threads: worker threads (0: all cores). Results do not depend on it.
        reflect_top: the box's top reflects the grains that reach it moving up (their
            height mirrored in the top, their vertical velocity reversed, after each step's
            drift) instead of letting them wrap to the bottom; grains falling out of the
            bottom of a box periodic in z still come back at the top. Kept in snapshots.

    Raises:
        ConfigError: an argument is out of range or has the wrong shape (the message names
            the argument and the expected shape).
    """

    def __init__(
        self,
        ids: ArrayLike,
        x: ArrayLike,
        v: ArrayLike,
        omega: ArrayLike,
        radius: ArrayLike,
        mass: ArrayLike,
        box_lo: ArrayLike,
        box_hi: ArrayLike,
        periodic: Sequence[bool] | ArrayLike,
        *,
        kn: float,
        kt: float,
        gamma_n: float,
        gamma_t: float,
        mu: float,
        normal: str = "hertz",
        rolling_k: float | None = None,
        rolling_gamma: float | None = None,
        mu_roll: float | None = None,
        wall_slip: str = "spec",
        dt: float = 1e-4,
        skin: float = 0.2,
        gravity: ArrayLike | None = None,
        max_overlap: float = 0.25,
        threads: int = 0,
        reflect_top: bool = False,
    ) -> None: ...

    # walls
    def add_plane(self, point: ArrayLike, normal: ArrayLike, mu: float) -> int:
        """Infinite plane through ``point``; grains live on the side ``normal`` points to."""
    def add_cylinder(
        self,
        radius: float,
        z_lo: float,
        z_hi: float,
        mu: float,
        curvature: Curvature = "hertz",
        axis: ArrayLike | None = None,
    ) -> int:
        """Inside of a vertical cylinder about ``axis`` (x, y), open ends. Returns its id."""
    def add_cone(
        self,
        r_lo: float,
        r_hi: float,
        z_lo: float,
        z_hi: float,
        mu: float,
        curvature: Curvature = "hertz",
        axis: ArrayLike | None = None,
    ) -> int:
        """Inside of a vertical cone, ``r_lo`` at ``z_lo`` to ``r_hi`` at ``z_hi``."""
    def add_hopper(
        self,
        radius: float,
        r_f: float,
        z0: float,
        z_f: float,
        z_top: float,
        mu: float,
        curvature: Curvature = "hertz",
        axis: ArrayLike | None = None,
    ) -> int:
        """The paper's hopper: cone r_f at z0 to radius at z0 + z_f, cylinder to z_top."""
    def add_revolution(
        self,
        profile: ArrayLike,
        mu: float,
        curvature: Curvature = "hertz",
        axis: ArrayLike | None = None,
    ) -> int:
        """Surface of revolution with a (K, 2) profile of (r, z) points, z increasing."""
    def remove_wall(self, id: int) -> None:
        """Remove a wall by id; ConfigError if there is none."""
    def walls(self) -> list[dict[str, Any]]:
        """The walls: id, kind ('plane'/'revolution'), mu, curvature, point/normal or axis/profile."""
    @property
    def wall_ids(self) -> list[int]: ...
    def set_wall_motion(
        self,
        wall: int | Sequence[int] | None,
        amplitude: float,
        period: float,
        direction: ArrayLike | None = None,
        start: float | None = None,
        waveform: str = "sin",
    ) -> None:
        """Move walls (an id, ids, or None for all): a sinusoidal translation along
        ``direction`` (default +z), ``waveform`` "sin" (A sin(omega (t - start))) or
        "one_minus_cos" / "lammps" (A - A cos(..), LAMMPS' fix wall/gran wiggle), from
        ``start`` (default now); the contact law takes the grains' velocity relative to the
        wall. ConfigError naming a bad parameter or an unknown wall id."""
    def clear_wall_motion(self, wall: int | Sequence[int] | None = None) -> None:
        """Stop walls (an id, ids, or None for all): back at their base position."""
    def wall_motions(self) -> list[dict[str, Any]]:
        """The motions: wall, direction, amplitude, period, start, waveform."""
    def walls_now(self) -> tuple[list[dict[str, Any]], NDArray[np.float64]]:
        """The walls where they stand now (as ``walls()``) and their velocities (W, 3)."""

    # running
    def run(self, nsteps: int) -> None:
        """Advance ``nsteps`` steps with the GIL released; Ctrl-C is honoured every 1000 steps.

        Raises:
            UnstableError: the state became unphysical (the run stops at the failing step).
        """
    @property
    def step(self) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @dt.setter
    def dt(self, value: float) -> None: ...
    @property
    def n(self) -> int: ...
    @property
    def n_builds(self) -> int:
        """Neighbor-list builds so far."""
    @property
    def timings(self) -> dict[str, Any]:
        """Seconds per part of the step since construction (integrate, neighbor, pairs,
        gather, walls, force_idle: idle thread-seconds in the force phase, keep_start: keeping
        each run's starting state to go back to after a failed step), the counts
        steps, builds, candidate_builds, the CPU path running (cpu_path: "avx512", "avx2"
        or "scalar") and the trial's quickest force phase per path tried (cpu_trial, a dict
        of seconds; empty until the trial of the first steps ends)."""
    @property
    def threads(self) -> int: ...
    @property
    def skin(self) -> float: ...
    @property
    def max_overlap(self) -> float: ...
    @property
    def reflect_top(self) -> bool: ...
    def set_reflect_top(self, on: bool) -> None: ...
    @property
    def gravity(self) -> tuple[float, float, float]: ...
    def set_gravity(self, g: ArrayLike) -> None: ...
    @property
    def box_lo(self) -> tuple[float, float, float]: ...
    @property
    def box_hi(self) -> tuple[float, float, float]: ...
    @property
    def periodic(self) -> tuple[bool, bool, bool]: ...
    @property
    def law(self) -> LawParams:
        """kn, kt, gamma_n, gamma_t, mu (LAMMPS' parameterisation)."""
    def set_law(
        self,
        kn: float,
        kt: float,
        gamma_n: float,
        gamma_t: float,
        mu: float,
        normal: str | None = None,
    ) -> None:
        """Replace the law; ``normal`` None keeps the normal part, rolling resistance stays."""

    # state
    def get(self, name: GetName) -> NDArray[Any]:
        """A new array ordered by grain id: (N,) for id/radius/mass, (N, 3) otherwise.

        ``id`` is uint64, ``image`` int32, the rest float64.
        """
    def set_state(
        self,
        x: ArrayLike | None = None,
        v: ArrayLike | None = None,
        omega: ArrayLike | None = None,
        image: ArrayLike | None = None,
    ) -> None:
        """Overwrite (N, 3) per-grain arrays given in id order; forces are recomputed next run."""

    # diagnostics
    def pair_forces(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pair-only (force, torque) per grain, (N, 3) each, ordered by id."""
    def contacts(self) -> dict[str, NDArray[Any]]:
        """Grain-grain contacts: id_i, id_j, normal (M,3), overlap, fnorm, ft (M,3), position (M,3)."""
    def wall_contacts(self) -> dict[str, NDArray[Any]]:
        """Grain-wall contacts: id, wall, facet, overlap, fnorm, f (M,3)."""
    def kinetic_energy(self) -> float: ...
    def elastic_energy(self) -> float: ...
    @property
    def tuning(self) -> dict[str, Any]:
        """The knobs for tests and tuning: vector_overlap, candidate_margin, block_grains,
        fused_combine, sort_grains, min_grains_per_thread, cpu_path (None: timed)."""
    def set_tuning(
        self,
        *,
        vector_overlap: bool | None = None,
        candidate_margin: float | None = None,
        block_grains: int | None = None,
        fused_combine: bool | None = None,
        sort_grains: bool | None = None,
        min_grains_per_thread: int | None = None,
        cpu_path: Literal["auto", "avx512", "avx2", "scalar"] | None = None,
    ) -> None:
        """Change knobs for tests and tuning (those not given keep their values). Results do
        not depend on them (block_grains and sort_grains: only in the last bits, never on the
        thread count). sort_grains: re-order grains by cell at each neighbor build (default
        on); min_grains_per_thread: below this many grains per thread `run` uses one thread
        (default 4000; 0: always all); cpu_path: run that vector path, or "auto" (the
        default) to time the paths the CPU has on the first steps and keep the fastest."""
    def set_flow_plane(self, z: float | None = None) -> None:
        """Count grains crossing the plane z = `z` downwards (None: off)."""
    @property
    def flow_plane(self) -> float | None: ...
    @property
    def n_passed(self) -> int:
        """Downward crossings of the flow plane since the start of the run."""
    def reset_collision_counters(self) -> None:
        """Zero every grain's collision count and forget the last collision times."""
    def set_record_intervals(self, on: bool) -> None:
        """Record the time between successive collisions of each grain."""
    def take_intervals(self) -> dict[str, NDArray[Any]]:
        """Collision intervals since the last call: id, steps, step."""
    def set_record_ended(self, on: bool) -> None: ...
    def take_ended(self) -> dict[str, NDArray[Any]]:
        """Contacts ended since the last call: id, partner, is_wall, impulse, start_step,
        end_step, position (M,3)."""

    # checkpoints
    def snapshot(self) -> dict[str, Any]:
        """Everything needed to continue exactly (grains in memory order, contact memory).

        Keys: version, step, time, needs_setup, force_rebuild, id, x, v, omega, force, torque,
        radius, mass, image, x_ref, pair_id_a, pair_id_b, pair_s, pair_impulse,
        pair_start_step, pair_touching, wall_grain, wall_wall, wall_facet, wall_s,
        wall_impulse, wall_start_step, wall_touching, wall_ids. Settings, law, box and
        walls are not included.
        """
    def restore(self, snapshot: Mapping[str, Any]) -> None:
        """Continue exactly from a snapshot dict; the walls must have the ids they had.

        Raises:
            SnapshotError: a key is missing, an array has the wrong shape, or the walls differ.
        """
