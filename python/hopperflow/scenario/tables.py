"""The scenario's tables, one dataclass per TOML table, the quantities derived from them, and
the field tables of ``docs/scenario.md``."""


from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar, get_type_hints

from hopperflow.scenario.base import (
    _f,
    _range_text,
    _Section,
    _toml_value,
)

#: Random close packing: the densest a random pack of monodisperse spheres gets.
PHI_RCP = 0.64
#: Solid fraction of a poured, settled pile with walls (the shared reference packing of the
#: paper's hopper, N = 40000, has its top at 144.9 d, which this value reproduces to 1 d).
PHI_POURED = 0.59
#: Fewest timesteps per Hertz contact accepted.
MIN_STEPS_PER_CONTACT = 30.0
#: Hertz contact duration of a head-on collision: t_c = 2.9432 delta_max / v.
HERTZ_TC = 2.9432


@dataclass
class Geometry(_Section):
    """The hopper: a cone from the aperture r_f at z = 0 up to R at z = z_f, under a cylinder of
    radius R up to the top of the periodic box at z = height. Grains that leave the aperture
    (z < 0) reappear at the top; grains thrown up through the top are reflected (see `top`)."""

    TABLE: ClassVar[str] = "geometry"

    radius: float = _f(10.0, "d", "cylinder radius R", lo=0.0, lo_open=True)
    z_f: float = _f(
        50.0,
        "d",
        "funnel (cone) height z_f: the cone runs from r_f at z = 0 to R at z = z_f",
        lo=0.0,
        lo_open=True,
    )
    r_f: float = _f(
        3.0,
        "d",
        "aperture radius during flow (the paper varies it; 3 d in its Fig. 1)",
        lo=0.0,
        hi="radius",
        lo_open=True,
    )
    r_f_pour: float = _f(
        1.0,
        "d",
        "aperture radius while pouring and settling (the paper: d); the aperture only widens at the opening",
        lo=0.0,
        hi="r_f",
        lo_open=True,
    )
    height: float = _f(
        160.0,
        "d",
        "total height of the box, periodic in z; the cylinder ends at the top",
        lo=0.0,
        lo_open=True,
    )
    top: str = _f(
        "reflect",
        "-",
        "what the box's top does to grains thrown up through it (splashed off the pile by the"
        " grains raining onto it): \"reflect\", their height is mirrored in the top and their"
        " vertical velocity reversed; \"periodic\", they reappear at the bottom, outside the"
        " cone, where the first wall they touch from behind stops the run. Grains that leave"
        " the aperture reappear at the top either way",
        choices=("reflect", "periodic"),
    )

    @property
    def theta(self) -> float:
        """Funnel angle from the vertical, atan((R - r_f) / z_f) [rad]."""
        return math.atan2(self.radius - self.r_f, self.z_f)

    def volume(self, r_aperture: float, z_top: float) -> float:
        """Volume inside the walls from z = 0 to ``z_top`` [d^3] for aperture ``r_aperture``."""
        R, zf = self.radius, self.z_f
        if z_top <= zf:
            r_top = r_aperture + (R - r_aperture) * z_top / zf
            return math.pi / 3.0 * z_top * (r_aperture**2 + r_aperture * r_top + r_top**2)
        cone = math.pi / 3.0 * zf * (r_aperture**2 + r_aperture * R + R**2)
        return cone + math.pi * R * R * (z_top - zf)

    def height_of_volume(self, r_aperture: float, vol: float) -> float:
        """Inverse of :meth:`volume`: the fill height of ``vol`` [d]."""
        cone = self.volume(r_aperture, self.z_f)
        if vol >= cone:
            return self.z_f + (vol - cone) / (math.pi * self.radius**2)
        lo, hi = 0.0, self.z_f
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self.volume(r_aperture, mid) < vol:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


@dataclass
class Grains(_Section):
    """The grains: N spheres, diameters uniform in d (1 +- polydispersity), mass from density."""

    TABLE: ClassVar[str] = "grains"

    n: int = _f(40000, "grains", "number of grains N", lo=1)
    diameter: float = _f(1.0, "d", "mean grain diameter (the unit of length: keep 1)", lo=0.0, lo_open=True)
    polydispersity: float = _f(
        0.0,
        "1",
        "relative half-width of the uniform diameter distribution: d_i in d (1 +- p); 0 = monodisperse",
        lo=0.0,
        hi=0.5,
        hi_open=True,
    )
    density: float = _f(
        6.0 / math.pi,
        "m/d^3",
        "material density; the default 6/pi gives m = 1 for d = 1 (mass of a grain = density pi d_i^3 / 6)",
        lo=0.0,
        lo_open=True,
    )

    @property
    def d_min(self) -> float:
        """Smallest diameter [d]."""
        return self.diameter * (1.0 - self.polydispersity)

    @property
    def mean_volume(self) -> float:
        """Mean grain volume pi <d^3> / 6 for the uniform distribution [d^3]."""
        a, b = self.diameter * (1 - self.polydispersity), self.diameter * (1 + self.polydispersity)
        mean_d3 = self.diameter**3 if b == a else (b**4 - a**4) / (4.0 * (b - a))
        return math.pi / 6.0 * mean_d3

    def mass_of(self, diameter: float) -> float:
        """Mass of a grain of the given diameter [m]."""
        return self.density * math.pi / 6.0 * diameter**3


@dataclass
class Law(_Section):
    """The contact law (shared/docs/contact-model.md) in the paper's (Silbert's) parameterisation:
    Hertz (the paper's), F_n = sqrt(delta/d) (k_n delta - m_eff gamma_n v_n) for d = 1, or
    Hooke, F_n = k_n delta - m_eff gamma_n v_n. The engine takes LAMMPS' parameterisation:
    for Hertz K_n = 2 k_n / d, K_t = 2 k_t / d, G_n = 2 gamma_n, G_t = 2 gamma_t; for Hooke
    K_n = k_n, K_t = k_t, G_n = gamma_n, G_t = gamma_t (LAMMPS' gran/hooke/history; reported
    by :meth:`Scenario.derived`)."""

    TABLE: ClassVar[str] = "law"

    normal: str = _f(
        "hertz",
        "-",
        'the normal force law: "hertz" (the paper\'s) or "hooke" (a linear spring)',
        choices=("hertz", "hooke"),
    )

    k_n: float = _f(
        2.0e5, "mg/d", "normal stiffness k_n (the paper's soft variant: 2e3)", lo=0.0, lo_open=True
    )
    k_t: float | None = _f(None, "mg/d", "tangential stiffness k_t; omitted (None) means 2/7 k_n", lo=0.0)
    gamma_n: float = _f(50.0, "1/tau", "normal damping rate gamma_n", lo=0.0)
    gamma_t: float = _f(
        0.0, "1/tau", "tangential damping rate gamma_t (0 as in LAMMPS' chute benchmark)", lo=0.0
    )
    mu: float = _f(0.5, "1", "grain-grain friction coefficient", lo=0.0)
    mu_wall: float = _f(0.5, "1", "grain-wall friction coefficient", lo=0.0)
    rolling_k: float | None = _f(
        None,
        "mg/d",
        "rolling resistance (LAMMPS' rolling sds, pairs and walls): spring on the rolling"
        " displacement; omitted (None) means no rolling resistance",
        lo=0.0,
        lo_open=True,
    )
    rolling_gamma: float = _f(0.0, "m/tau", "rolling resistance: dashpot on the rolling velocity", lo=0.0)
    mu_roll: float = _f(0.0, "1", "rolling resistance: slider, the rolling force at most mu_roll |F_n|", lo=0.0)
    wall_curvature: str = _f(
        "hertz",
        "-",
        'how curved walls enter the Hertz factor: "hertz" (local curvature), "flat" (R_eff = R_i),'
        ' "lammps" (fix wall/gran/region)',
        choices=("hertz", "flat", "lammps"),
    )
    wall_slip: str = _f(
        "spec",
        "-",
        'a wall contact\'s tangential history after a Coulomb slip: "spec" (the history gives the'
        ' limited force, as for pairs) or "lammps" (that history times the Hertz factor, as'
        " LAMMPS' fix wall/gran hertz/history: the next step's wall friction starts lower)",
        choices=("spec", "lammps"),
    )

    @property
    def k_t_value(self) -> float:
        """k_t with the 2/7 default applied [mg/d]."""
        return 2.0 / 7.0 * self.k_n if self.k_t is None else self.k_t


@dataclass
class Numerics(_Section):
    """Time stepping and parallelism."""

    TABLE: ClassVar[str] = "numerics"

    dt: float = _f(
        1.0e-4,
        "tau",
        "timestep; at least 30 steps per Hertz contact at the expected impact speed are required",
        lo=0.0,
        lo_open=True,
    )
    skin: float = _f(
        0.2, "d", "Verlet skin added to R_i + R_j for the neighbor cutoff", lo=0.0, hi=2.0, lo_open=True
    )
    max_overlap: float = _f(
        0.25,
        "1",
        "largest overlap, as a fraction of the smaller diameter, before a run stops as unstable",
        lo=0.0,
        hi=1.0,
        lo_open=True,
    )
    threads: int = _f(0, "threads", "worker threads (0: all cores); results do not depend on it", lo=0)
    seed: int = _f(12345, "-", "seed of the pour's random insertion positions and diameters", lo=0)


@dataclass
class Protocol(_Section):
    """The paper's preparation and flow protocol (see :mod:`hopperflow.protocol`)."""

    TABLE: ClassVar[str] = "protocol"

    packing: str = _f(
        "",
        "path",
        "settled packing to start from instead of pouring: a hopperflow checkpoint (.h5) or a LAMMPS"
        ' data file (.data); "" = pour. Relative to the scenario file',
        choices=None,
    )
    pour_rate: float = _f(1000.0, "grains/tau", "most grains inserted per unit time", lo=0.0, lo_open=True)
    pour_interval: float = _f(2.0, "tau", "time between insertion batches", lo=0.0, lo_open=True)
    pour_band: float = _f(
        15.0,
        "d",
        "depth of the insertion band below the top (grains go in z in [height - pour_band,"
        " height - 1.5], above the resting pile)",
        lo=2.0,
    )
    pour_fill: float = _f(
        0.25,
        "1",
        "solid fraction of a batch in its band (random insertion without overlaps)",
        lo=0.0,
        hi=0.4,
        lo_open=True,
    )
    pour_speed: float = _f(1.0, "sqrt(gd)", "downward speed of inserted grains", lo=0.0)
    settle_ke: float = _f(
        5.0e-4,
        "mgd",
        "settled when the kinetic energy per grain (translational + rotational) drops below this; the"
        " shared reference packing has 2.6e-4 + 2.0e-4",
        lo=0.0,
        lo_open=True,
    )
    settle_max_time: float = _f(
        200.0,
        "tau",
        "give up settling after this time (the run goes on, flagged unsettled)",
        lo=0.0,
        lo_open=True,
    )
    settle_interval: float = _f(
        1.0, "tau", "time between kinetic-energy checks while settling", lo=0.0, lo_open=True
    )
    flow_criterion: str = _f(
        "cycled",
        "-",
        '"cycled": every grain has left through the aperture once; "steady": the flow rate is steady'
        ' (see steady_*); "both": both, as in the paper; "stationary": the flow rate is steady and the'
        " funnel's grain count, contacts per grain and mean contact force are stationary over the same"
        " windows (see hopperflow.protocol)",
        choices=("cycled", "steady", "both", "stationary"),
    )
    steady_window: float = _f(
        10.0, "tau", "length of the windows over which flow rates are compared", lo=0.0, lo_open=True
    )
    steady_windows: int = _f(3, "windows", "number of consecutive windows whose rates must agree", lo=2)
    steady_tolerance: float = _f(
        0.1,
        "1",
        "allowed relative deviation of each window's rate from their mean (raised to 2/sqrt(count)"
        " for Poisson noise)",
        lo=0.0,
        hi=1.0,
        lo_open=True,
    )
    jam_window: float = _f(
        20.0, "tau", "jammed when no grain leaves the aperture for this long", lo=0.0, lo_open=True
    )
    sample_interval: float = _f(
        0.5,
        "tau",
        "time between counts of grains through the aperture (and progress reports)",
        lo=0.0,
        lo_open=True,
    )
    run_time: float = _f(2000.0, "tau", "longest flow phase, from the opening", lo=0.0, lo_open=True)
    measure_time: float = _f(
        0.0, "tau", "flow time after the criterion is met (measurements), then stop", lo=0.0
    )


OUTPUT_FORMATS = ("npz", "lammps-dump", "xyz", "vtk")
SNAPSHOT_PHASES = ("pour", "settle", "flow")


@dataclass
class Output(_Section):
    """Where and what a run writes."""

    TABLE: ClassVar[str] = "output"

    folder: str = _f("runs/hopper", "path", "output folder (relative to the working directory)")
    checkpoint_interval: float = _f(
        50.0, "tau", "time between checkpoints (0: only at the end of each phase)", lo=0.0
    )
    checkpoint_keep: int = _f(3, "files", "checkpoints kept (older ones are deleted)", lo=1)
    snapshot_interval: float = _f(
        0.0, "tau", "time between snapshots of the grains (0: none), from the start of each phase", lo=0.0
    )
    snapshot_phases: list[str] = _f(
        ["flow"], "-", "phases in which snapshots are written", choices=SNAPSHOT_PHASES
    )
    formats: list[str] = _f(
        ["npz"],
        "-",
        'snapshot formats: "lammps-dump" (frames/*.dump), "xyz" (extended XYZ), "vtk" (frames/*.vtu and'
        ' frames/frames.pvd for ParaView), "npz" (numpy)',
        choices=OUTPUT_FORMATS,
    )  # noqa: RUF009
    timeseries_interval: float = _f(
        0.5,
        "tau",
        "time between rows of timeseries.h5 (time, step, passages, energy, contacts, phase; 0: none)",
        lo=0.0,
    )
    tracer_z_lo: float | None = _f(
        None,
        "d",
        "bottom of the tracer band; omitted: the paper's 120 d < z < 130 d scaled to the geometry"
        " (the same fractions of the pile's cylinder part, z_f to the expected pile top)",
        lo=0.0,
    )
    tracer_z_hi: float | None = _f(None, "d", "top of the tracer band (with tracer_z_lo)", lo=0.0)
    tracer_time: float = _f(
        0.0, "tau", "time after the opening at which the grains in the tracer band are tagged", lo=0.0
    )


SECTIONS: tuple[type[_Section], ...] = (Geometry, Grains, Law, Numerics, Protocol, Output)
TOP_KEYS = ("name", "description", "hopperflow_version")


@dataclass(frozen=True)
class Derived:
    """Quantities that follow from a scenario; reported, never asked for."""

    theta: float
    """Funnel angle from the vertical, atan((R - r_f)/z_f) [rad]."""
    theta_deg: float
    """The same [degrees]."""
    grain_mass: float
    """Mass of a grain of the mean diameter [m]."""
    impact_speed: float
    """Expected impact speed sqrt(2 g height) [sqrt(gd)]."""
    contact_time: float
    """Undamped contact time (law.normal's) of two of the smallest grains at impact_speed [tau]."""
    steps_per_contact: float
    """contact_time / dt."""
    dt_max: float
    """Largest dt that keeps 30 steps per contact [tau]."""
    K_n: float
    """LAMMPS normal stiffness (Hertz: 2 k_n / d; Hooke: k_n)."""
    K_t: float
    """LAMMPS tangential stiffness (Hertz: 2 k_t / d; Hooke: k_t)."""
    G_n: float
    """LAMMPS normal damping (Hertz: 2 gamma_n; Hooke: gamma_n) [1/tau]."""
    G_t: float
    """LAMMPS tangential damping (Hertz: 2 gamma_t; Hooke: gamma_t) [1/tau]."""
    hopper_volume: float
    """Volume inside the walls (pour aperture) up to 1.5 d below the top [d^3]."""
    max_grains: int
    """Most grains that fit in hopper_volume at random close packing (0.64)."""
    pile_height: float
    """Expected top of the settled pile at a poured solid fraction of 0.59 [d]."""
    freefall_height: float
    """height - pile_height: the fall of a recycled grain onto the pile [d]."""

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in dataclasses.asdict(self).items()}

    def report(self) -> str:
        """A short human-readable summary."""
        return "\n".join(
            [
                f"funnel angle theta = {self.theta_deg:.2f} deg ({self.theta:.4f} rad)",
                f"contact time at v = {self.impact_speed:.3g}: t_c = {self.contact_time:.3e} tau"
                f" = {self.steps_per_contact:.0f} steps (dt <= {self.dt_max:.2e} for 30)",
                f"LAMMPS law: K_n = {self.K_n:g}, K_t = {self.K_t:g}, G_n = {self.G_n:g}, G_t = {self.G_t:g}",
                f"hopper holds at most {self.max_grains} grains at phi = {PHI_RCP};"
                f" expected pile top z = {self.pile_height:.1f} d (free fall {self.freefall_height:.1f} d)",
            ]
        )


def hooke_contact_time(K_n: float, m_i: float, m_j: float) -> float:
    """Undamped Hooke contact time pi sqrt(m_eff / K_n), whatever the speed [tau]."""
    return math.pi * math.sqrt(m_i * m_j / (m_i + m_j) / K_n)


def hertz_contact_time(K_n: float, r_i: float, r_j: float, m_i: float, m_j: float, v: float) -> float:
    """Undamped Hertz contact time of a head-on collision at speed ``v`` (LAMMPS K_n):
    t_c = 2.9432 delta_max / v, delta_max = (5 m_eff v^2 / (4 K_n sqrt(R_eff)))^(2/5) [tau]."""
    reff = r_i * r_j / (r_i + r_j)
    meff = m_i * m_j / (m_i + m_j)
    k = K_n * math.sqrt(reff)
    dmax: float = (5.0 * meff * v * v / (4.0 * k)) ** 0.4
    return HERTZ_TC * dmax / v




def schema_markdown() -> str:
    """The field tables of docs/scenario.md: key, type, default, unit, allowed, meaning."""
    out: list[str] = []
    for s in SECTIONS:
        out += [f"### [{s.TABLE}]", "", (s.__doc__ or "").strip().replace("\n", " "), ""]
        out += ["| key | type | default | unit | allowed | meaning |", "|---|---|---|---|---|---|"]
        hints = get_type_hints(s)
        inst = s()
        for f in s.fields():
            typ = str(hints[f.name]).replace("<class '", "").replace("'>", "").replace("|", "or")
            default = getattr(inst, f.name)
            if default is None:
                shown = "(2/7 k_n)" if f.name == "k_t" else "(omitted)"
            else:
                shown = _toml_value(default)
            allowed = _range_text(f.metadata).replace("|", "or")
            out.append(
                f"| `{f.name}` | {typ} | `{shown}` | {f.metadata['unit']} | {allowed} | {f.metadata['doc']} |"
            )
        out.append("")
    return "\n".join(out)
