"""The scenario: everything a hopper run needs, typed, documented, validated, defaulted to the paper.

Landry & Grest, "Jamming in granular hopper flow", Simulation Method: a cylinder of radius
R = 10 d over a cone from R down to the aperture r_f over z_f = 50 d, total height 160 d, periodic
in z; N = 40000 monodisperse grains of diameter d poured with the aperture at r_f = d and a plate
at the bottom; Hertz-history law with k_n = 2e5 mg/d, k_t = 2/7 k_n, gamma_n = 50/tau,
gamma_t = 0, mu = mu_wall = 0.5, dt = 1e-4 tau.

Units are the paper's dimensionless ones: lengths in grain diameters d, masses in the mass m of a
grain of diameter d, time in tau = sqrt(d/g), forces in m g (g = 1 along -z).

A scenario is a tree of dataclasses, one per TOML table::

    [geometry]  [grains]  [law]  [numerics]  [protocol]  [output]

Load one with :meth:`Scenario.from_toml` (or :meth:`Scenario.loads`, :meth:`Scenario.from_dict`),
build or change one from Python (``Scenario()``, ``sc.updated({"geometry.r_f": 2.0})``, or set
attributes and call :meth:`Scenario.validate`), and write it back as run with
:meth:`Scenario.to_toml`. Every problem (unknown key, wrong type, value out of range, a
combination that cannot work) raises one :class:`hopperflow.ConfigError` naming the dotted field,
the value and what is allowed. :meth:`Scenario.derived` reports the quantities that follow from
the fields (funnel angle, contact time, steps per contact, LAMMPS parameters, pile height).

The field tables of ``docs/scenario.md`` are generated from this module's field metadata
(:func:`schema_markdown`).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import math
import re
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, get_type_hints

__all__ = [
    "ConfigError",
    "Derived",
    "Geometry",
    "Grains",
    "Law",
    "Numerics",
    "Output",
    "Protocol",
    "Scenario",
    "ScenarioError",
    "hopperflow_version",
    "schema_markdown",
]


def _base_config_error() -> type[Exception]:
    """``hopperflow.ConfigError`` from the binding, or a stand-in while it is not built."""
    try:
        from hopperflow._core import ConfigError as core_error
    except ImportError:

        class ConfigError(ValueError):
            """Stand-in for ``hopperflow.ConfigError`` (the compiled binding is not available)."""

        return ConfigError
    return core_error


ConfigError = _base_config_error()


#: Fields added to the scenario after the keys of cached results were fixed, with their
#: defaults: :meth:`Scenario.key_dict` leaves them out while they hold these values. A new
#: field joins this table when it is added.
KEY_LATER_FIELDS: dict[tuple[str, str], Any] = {
    ("law", "normal"): "hertz",
    ("law", "rolling_gamma"): 0.0,
    ("law", "mu_roll"): 0.0,
    ("law", "wall_slip"): "spec",
    ("geometry", "top"): "reflect",
}


class ScenarioError(ConfigError):  # type: ignore[misc, valid-type]
    """A scenario problem: a :class:`hopperflow.ConfigError` that also carries, as attributes,
    the dotted ``field`` (``"geometry.r_f"``), the offending ``value`` and the ``allowed`` range.
    """

    def __init__(self, fieldpath: str, value: Any, allowed: str) -> None:
        self.field = fieldpath
        self.value = value
        self.allowed = allowed
        super().__init__(f"{fieldpath} = {_show(value)} is invalid: {allowed}")


def _show(value: Any) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        digits = int(abs(value).bit_length() * math.log10(2)) + 1
        return f"{'-' if value < 0 else ''}<an integer of about {digits} digits>"
    if isinstance(value, str):
        text = json.dumps(value)
    elif isinstance(value, float):
        text = f"{value:g}"
    else:
        text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


def hopperflow_version() -> str:
    """The installed hopperflow version (``"0+unknown"`` when run from a bare source tree)."""
    try:
        import hopperflow

        v = getattr(hopperflow, "__version__", None)
        if isinstance(v, str):
            return v
    except ImportError:
        pass
    try:
        from importlib.metadata import version

        return version("hopperflow")
    except Exception:  # any metadata failure means "unknown"
        return "0+unknown"


# ---- field metadata ---------------------------------------------------------------------------


def _f(
    default: Any,
    unit: str,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | str | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field with its documentation, dimension and allowed range."""
    meta = {
        "unit": unit,
        "doc": doc,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "choices": choices,
    }
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any], sibling: Any = None) -> str:
    """The allowed range as text; a bound naming a sibling field shows its current value."""
    if meta["choices"]:
        return "one of " + ", ".join(json.dumps(c) for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    if lo is None and hi is None:
        return "any"
    left = "(" if meta["lo_open"] else "["
    right = ")" if meta["hi_open"] or hi is None else "]"
    if isinstance(hi, str):
        hi_text = hi if sibling is None else f"{sibling.TABLE}.{hi} = {getattr(sibling, hi):g}"
    else:
        hi_text = "inf" if hi is None else f"{hi:g}"
    return f"{left}{'-inf' if lo is None else f'{lo:g}'}, {hi_text}{right}"


class _Section:
    """Common behaviour of the scenario's tables."""

    TABLE: ClassVar[str] = ""

    @classmethod
    def fields(cls) -> tuple[dataclasses.Field[Any], ...]:
        return dataclasses.fields(cls)  # type: ignore[arg-type]

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Any:
        names = [f.name for f in cls.fields()]
        hints = get_type_hints(cls)
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            path = f"{cls.TABLE}.{_key_text(key)}"
            if key not in names:
                raise ScenarioError(path, value, _unknown_key_text(key, names, cls.TABLE))
            kwargs[key] = _coerce(path, value, hints[key])
        return cls(**kwargs)

    def check_fields(self) -> None:
        """Types and ranges of every field, from the field metadata."""
        hints = get_type_hints(type(self))
        for f in self.fields():
            path = f"{self.TABLE}.{f.name}"
            value = getattr(self, f.name)
            value = _coerce(path, value, hints[f.name])
            setattr(self, f.name, value)
            meta = f.metadata
            if value is None:
                continue
            if meta["choices"]:
                items = value if isinstance(value, list) else [value]
                for item in items:
                    if item not in meta["choices"]:
                        raise ScenarioError(
                            path, item, f"must be {_range_text(meta)}" + _did_you_mean(item, meta["choices"])
                        )
                continue
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                if isinstance(value, float) and not math.isfinite(value):
                    raise ScenarioError(path, value, f"must be finite, in {_range_text(meta)}")
                lo, hi = meta["lo"], meta["hi"]
                if isinstance(hi, str):
                    hi = getattr(self, hi)
                bad_lo = lo is not None and (value <= lo if meta["lo_open"] else value < lo)
                bad_hi = hi is not None and (value >= hi if meta["hi_open"] else value > hi)
                if bad_lo or bad_hi:
                    raise ScenarioError(
                        path, value, f"must be in {_range_text(meta, self)} {meta['unit']}".rstrip()
                    )

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in self.fields()}


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key_text(key: str) -> str:
    """A key as TOML writes it: bare when it can be, else quoted (so that "" shows as "")."""
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _did_you_mean(word: str, options: Any) -> str:
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1, cutoff=0.5)
    return f" (did you mean {json.dumps(close[0])}?)" if close else ""


def _unknown_key_text(key: str, names: list[str], table: str) -> str:
    where = f"table [{table}]" if table else "the top level"
    return f"unknown key in {where}{_did_you_mean(key, names)}; known keys: {', '.join(names)}"


_TYPE_NAMES = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}


def _coerce(path: str, value: Any, hint: Any) -> Any:
    """Check ``value`` against the annotation ``hint`` (float, int, str, bool, optional or list
    of str); ints are accepted for floats. Returns the value converted (int -> float)."""
    text = str(hint)
    if isinstance(value, int) and not isinstance(value, bool) and not -(2**63) <= value < 2**63:
        # TOML integers are 64-bit: "if an integer cannot be represented losslessly, an error must
        # be thrown" (tomllib itself accepts any size).
        raise ScenarioError(path, value, "is outside the 64-bit integer range of TOML [-2^63, 2^63 - 1]")
    if value is None:
        if "None" in text or "Optional" in text:
            return None
        raise ScenarioError(path, value, "must be given (no null in a scenario)")
    if hint is float or text in ("float | None", "typing.Optional[float]"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(path, value, f"wrong type {type(value).__name__}: must be a number")
        try:
            return float(value)
        except OverflowError:
            raise ScenarioError(path, value, "is too large for a floating-point number") from None
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(path, value, f"wrong type {type(value).__name__}: must be an integer")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(path, value, f"wrong type {type(value).__name__}: must be a string")
        if any(0xD800 <= ord(c) <= 0xDFFF for c in value):
            raise ScenarioError(path, value, "must be Unicode text (it holds a lone surrogate)")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(path, value, f"wrong type {type(value).__name__}: must be true or false")
        return value
    if text in ("list[str]", "typing.List[str]"):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ScenarioError(path, value, "wrong type: must be a list of strings")
        return list(value)
    raise AssertionError(f"unhandled annotation {hint!r} for {path}")  # pragma: no cover


# ---- the tables -------------------------------------------------------------------------------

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


@dataclass
class Scenario:
    """A complete hopper scenario. Tables as attributes; see the module documentation."""

    name: str = "hopper"
    description: str = ""
    geometry: Geometry = field(default_factory=Geometry)
    grains: Grains = field(default_factory=Grains)
    law: Law = field(default_factory=Law)
    numerics: Numerics = field(default_factory=Numerics)
    protocol: Protocol = field(default_factory=Protocol)
    output: Output = field(default_factory=Output)
    source: Path | None = field(default=None, compare=False, repr=False)
    """The file it was loaded from (relative paths in it are resolved against its folder)."""

    def __post_init__(self) -> None:
        self.validate()

    # ---- loading --------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: Path | None = None) -> Scenario:
        """Build from nested mappings as parsed from TOML; unknown keys are errors."""
        tables = {s.TABLE: s for s in SECTIONS}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in tables:
                if not isinstance(value, Mapping):
                    raise ScenarioError(key, value, f"must be a table [{key}]")
                kwargs[key] = tables[key].from_mapping(value)
            elif key in ("name", "description"):
                kwargs[key] = _coerce(key, value, str)
            elif key == "hopperflow_version":
                _coerce(key, value, str)  # informational: the version that wrote the file
            else:
                raise ScenarioError(_key_text(key), value, _unknown_key_text(key, [*tables, *TOP_KEYS], ""))
        return cls(source=source, **kwargs)

    @classmethod
    def loads(cls, text: str, *, source: Path | None = None) -> Scenario:
        """Parse TOML text."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ScenarioError(str(source or "<scenario>"), "...", f"is not valid TOML: {e}") from None
        except ValueError as e:  # e.g. an integer of more than sys.get_int_max_str_digits() digits
            m = re.search(r"\d{1000,}", text)
            where = f" (at line {text.count(chr(10), 0, m.start()) + 1})" if m else ""
            raise ScenarioError(
                str(source or "<scenario>"), "...", f"is not valid TOML: {str(e).split(';')[0]}{where}"
            ) from None
        return cls.from_dict(data, source=source)

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Load a scenario file."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise ScenarioError("scenario file", str(p), f"cannot be read: {e.strerror}") from None
        return cls.loads(text, source=p.resolve())

    # ---- changing -------------------------------------------------------------------------

    def updated(self, changes: Mapping[str, Any]) -> Scenario:
        """A validated copy with dotted-path changes, e.g. ``{"geometry.r_f": 2.0}``."""
        data = self.to_dict()
        for path, value in changes.items():
            parts = path.split(".")
            if len(parts) == 1:
                data[parts[0]] = value
                continue
            table, key = parts[0], ".".join(parts[1:])
            if table not in data or not isinstance(data[table], dict):
                raise ScenarioError(path, value, _unknown_key_text(table, [s.TABLE for s in SECTIONS], ""))
            data[table][key] = value
        return Scenario.from_dict(data, source=self.source)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (as TOML would parse it); k_t is left out when None."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for s in SECTIONS:
            sec = getattr(self, s.TABLE).to_dict()
            out[s.TABLE] = {k: v for k, v in sec.items() if v is not None}
        return out

    def key_dict(self) -> dict[str, Any]:
        """:meth:`to_dict` for the keys of cached results (packings, runs): the fields added
        after those keys were fixed (:data:`KEY_LATER_FIELDS`) are left out while they hold
        their default, so a cache made before they existed is still found."""
        out = self.to_dict()
        for (table, key), default in KEY_LATER_FIELDS.items():
            sec = out.get(table, {})
            if key in sec and sec[key] == default:
                del sec[key]
        return out

    def sections(self) -> Iterator[_Section]:
        for s in SECTIONS:
            yield getattr(self, s.TABLE)

    # ---- validation -----------------------------------------------------------------------

    def validate(self) -> Scenario:
        """Check every field and the combinations; raises one ConfigError. Returns self."""
        for key in ("name", "description"):
            setattr(self, key, _coerce(key, getattr(self, key), str))
        for s in SECTIONS:
            sec = getattr(self, s.TABLE)
            if not isinstance(sec, s):
                raise ScenarioError(s.TABLE, sec, f"must be a {s.__name__} table")
            sec.check_fields()
        g, gr, p, o = self.geometry, self.grains, self.protocol, self.output
        d_max = gr.diameter * (1 + gr.polydispersity)
        if g.radius < d_max:
            raise ScenarioError(
                "geometry.radius", g.radius, f"must be at least the largest grain diameter {d_max:g} d"
            )
        min_height = g.z_f + max(p.pour_band, 4.0 * d_max)
        if g.height < min_height:
            raise ScenarioError(
                "geometry.height",
                g.height,
                f"must be at least z_f + max(protocol.pour_band, 4 d) = {min_height:g} d"
                " to leave room to pour",
            )
        min_box = 2.0 * (d_max + self.numerics.skin)
        if g.height < min_box:
            raise ScenarioError(
                "geometry.height",
                g.height,
                f"must be at least 2 (d_max + numerics.skin) = {min_box:g} d: the box is periodic in z"
                " and must span twice the neighbor cutoff",
            )
        if p.pour_band > g.height - g.z_f:
            raise ScenarioError(
                "protocol.pour_band", p.pour_band, f"must be in [2, height - z_f = {g.height - g.z_f:g}] d"
            )
        if p.sample_interval > p.jam_window:
            raise ScenarioError(
                "protocol.sample_interval",
                p.sample_interval,
                f"must be at most protocol.jam_window = {p.jam_window:g} tau",
            )
        if p.sample_interval > p.steady_window:
            raise ScenarioError(
                "protocol.sample_interval",
                p.sample_interval,
                f"must be at most protocol.steady_window = {p.steady_window:g} tau",
            )
        if len(set(o.formats)) != len(o.formats):
            raise ScenarioError("output.formats", o.formats, "must not repeat a format")
        if (o.tracer_z_lo is None) != (o.tracer_z_hi is None):
            given = "output.tracer_z_lo" if o.tracer_z_lo is not None else "output.tracer_z_hi"
            raise ScenarioError(
                given,
                o.tracer_z_lo if o.tracer_z_lo is not None else o.tracer_z_hi,
                "must be given together with the other of output.tracer_z_lo, output.tracer_z_hi",
            )
        if (
            o.tracer_z_lo is not None
            and o.tracer_z_hi is not None
            and not (o.tracer_z_lo < o.tracer_z_hi <= g.height)
        ):
            raise ScenarioError(
                "output.tracer_z_hi",
                o.tracer_z_hi,
                f"must be in (output.tracer_z_lo = {o.tracer_z_lo:g}, geometry.height = {g.height:g}] d",
            )
        law = self.law
        if law.rolling_k is None and (law.rolling_gamma != 0.0 or law.mu_roll != 0.0):
            raise ScenarioError(
                "law.rolling_k",
                None,
                "must be given, in (0, inf) mg/d, with law.rolling_gamma or law.mu_roll"
                " (rolling resistance needs its spring)",
            )
        d = self._checked_derive()
        if gr.n > d.max_grains:
            raise ScenarioError(
                "grains.n",
                gr.n,
                f"must be in [1, {d.max_grains}]: the hopper (volume {d.hopper_volume:.0f} d^3"
                f" up to 1.5 d below the top, aperture r_f_pour) holds at most {d.max_grains} grains"
                f" at random close packing ({PHI_RCP})",
            )
        if d.steps_per_contact < MIN_STEPS_PER_CONTACT:
            raise ScenarioError(
                "numerics.dt",
                self.numerics.dt,
                f"must be in (0, {d.dt_max:.3g}] tau: a collision at the expected impact speed"
                f" sqrt(2 g height) = {d.impact_speed:.3g} sqrt(gd) lasts t_c = {d.contact_time:.3g} tau"
                f" ({self.law.normal.capitalize()}, k_n = {self.law.k_n:g}), which this dt resolves in only"
                f" {d.steps_per_contact:.1f} steps; at least {MIN_STEPS_PER_CONTACT:.0f} are needed",
            )
        return self

    # ---- derived quantities ---------------------------------------------------------------

    def _derive_ok(self) -> tuple[Derived | None, list[str]]:
        """The derived quantities, and what went wrong computing them (overflow, division by
        zero, a non-finite result)."""
        try:
            d = self._derive()
        except (OverflowError, ZeroDivisionError, ValueError) as e:
            return None, [f"{type(e).__name__}: {e}"]
        return d, [f"{k} = {v:g}" for k, v in d.as_dict().items() if not math.isfinite(v)]

    def _checked_derive(self) -> Derived:
        """:meth:`_derive`, or one ScenarioError naming the field whose magnitude makes the
        derived quantities overflow (the first field that, reset to its default, cures it)."""
        d, bad = self._derive_ok()
        if d is not None and not bad:
            return d
        culprit: tuple[str, Any] | None = None
        for sec in self.sections():
            for f in sec.fields():
                value = getattr(sec, f.name)
                if not isinstance(value, (int, float)) or isinstance(value, bool) or value == f.default:
                    continue
                trial = copy.copy(self)
                setattr(trial, sec.TABLE, dataclasses.replace(sec, **{f.name: f.default}))  # type: ignore[type-var]
                d2, bad2 = trial._derive_ok()
                if d2 is not None and not bad2:
                    culprit = (f"{sec.TABLE}.{f.name}", value)
                    break
            if culprit is not None:
                break
        path, value = culprit if culprit is not None else ("geometry", self.geometry)
        raise ScenarioError(
            path,
            value,
            f"is out of any workable magnitude: the quantities that follow from the scenario"
            f" overflow or vanish ({'; '.join(bad)[:160]}); use a value of ordinary size",
        )

    def _derive(self) -> Derived:
        g, gr, law = self.geometry, self.grains, self.law
        dmin = gr.d_min
        v = math.sqrt(2.0 * g.height)
        # Hertz's factor sqrt(delta R_eff) is sqrt(delta/d) d/2: the Silbert constants double.
        conv = 2.0 / gr.diameter if law.normal == "hertz" else 1.0
        gconv = 2.0 if law.normal == "hertz" else 1.0
        K_n = conv * law.k_n
        mmin = gr.mass_of(dmin)
        if law.normal == "hertz":
            tc = hertz_contact_time(K_n, dmin / 2, dmin / 2, mmin, mmin, v)
        else:
            tc = hooke_contact_time(K_n, mmin, mmin)
        vol = g.volume(g.r_f_pour, g.height - 1.5 * gr.diameter)
        vg = gr.mean_volume
        pile = g.height_of_volume(g.r_f_pour, gr.n * vg / PHI_POURED)
        theta = g.theta
        return Derived(
            theta=theta,
            theta_deg=math.degrees(theta),
            grain_mass=gr.mass_of(gr.diameter),
            impact_speed=v,
            contact_time=tc,
            steps_per_contact=tc / self.numerics.dt,
            dt_max=tc / MIN_STEPS_PER_CONTACT,
            K_n=K_n,
            K_t=conv * law.k_t_value,
            G_n=gconv * law.gamma_n,
            G_t=gconv * law.gamma_t,
            hopper_volume=vol,
            max_grains=int(PHI_RCP * vol / vg),
            pile_height=pile,
            freefall_height=g.height - pile,
        )

    def derived(self) -> Derived:
        """Quantities that follow from the fields (see :class:`Derived`)."""
        return self._derive()

    def engine_law(self) -> dict[str, Any]:
        """Keyword arguments of the law for ``hopperflow._core.Simulation`` (LAMMPS form)."""
        d = self._derive()
        return {
            "kn": d.K_n,
            "kt": d.K_t,
            "gamma_n": d.G_n,
            "gamma_t": d.G_t,
            "mu": self.law.mu,
            "normal": self.law.normal,
            "rolling_k": self.law.rolling_k,
            "rolling_gamma": self.law.rolling_gamma,
            "mu_roll": self.law.mu_roll,
            "wall_slip": self.law.wall_slip,
        }

    def resolve(self, path: str) -> Path:
        """A path from the scenario, relative to the scenario file's folder."""
        p = Path(path)
        if p.is_absolute() or self.source is None:
            return p
        return (self.source.parent / p).resolve()

    # ---- writing --------------------------------------------------------------------------

    def to_toml(self, *, derived: bool = True) -> str:
        """The scenario as TOML, with the hopperflow version (and the derived quantities as
        comments). ``Scenario.loads(sc.to_toml()) == sc``."""
        lines = [
            "# hopperflow scenario, as run",
            f'hopperflow_version = "{hopperflow_version()}"',
            f"name = {_toml_value(self.name)}",
            f"description = {_toml_value(self.description)}",
        ]
        if derived:
            lines.append("# derived (not read back):")
            lines += ["#   " + line for line in self.derived().report().splitlines()]
        for s in SECTIONS:
            sec = getattr(self, s.TABLE)
            lines += ["", f"[{s.TABLE}]"]
            for f in s.fields():
                value = getattr(sec, f.name)
                comment = f"  # [{f.metadata['unit']}] {f.metadata['doc']}"
                if value is None:
                    lines.append(f"# {f.name} =" + comment)
                else:
                    lines.append(f"{f.name} = {_toml_value(value)}" + comment)
        return "\n".join(lines) + "\n"

    def write_toml(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(self.to_toml(), encoding="utf-8")
        return p


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_string(value: str) -> str:
    """A TOML basic string: characters beyond the BMP written as they are (``json.dumps``
    writes them as surrogate pairs, ``"\\ud83d\\ude00"``, which TOML rejects), control
    characters and DEL escaped."""
    out = ['"']
    for ch in value:
        o = ord(ch)
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif o < 0x20 or o == 0x7F:
            out.append(f"\\u{o:04x}")
        elif 0xD800 <= o <= 0xDFFF:
            raise ValueError(f"cannot write the lone surrogate U+{o:04X} as TOML")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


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
