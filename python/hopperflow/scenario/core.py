"""The scenario: the tree of tables, read from and written to TOML, validated and changed."""


from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hopperflow.scenario.base import (
    KEY_LATER_FIELDS,
    ScenarioError,
    _coerce,
    _key_text,
    _Section,
    _toml_value,
    _unknown_key_text,
    hopperflow_version,
)
from hopperflow.scenario.tables import (
    MIN_STEPS_PER_CONTACT,
    PHI_POURED,
    PHI_RCP,
    SECTIONS,
    TOP_KEYS,
    Derived,
    Geometry,
    Grains,
    Law,
    Numerics,
    Output,
    Protocol,
    hertz_contact_time,
    hooke_contact_time,
)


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
