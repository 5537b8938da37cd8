"""Fuzz targets of hopperflow's two input readers, and the hypothesis strategies that feed them.

A target takes one input and returns an :class:`Outcome` (accepted, or rejected with a message
class), or raises :class:`FuzzFailure` when hopperflow misbehaves on it. What counts as
misbehaving (the oracle):

- ``scenario`` (:func:`scenario_target`, TOML text into ``Scenario.loads``): any exception but
  ``hopperflow.ConfigError`` (``ScenarioError``); a rejection whose message does not start with
  the dotted field and its value (``"geometry.r_f = 12 is invalid: ..."``), spans several lines,
  or is longer than :data:`MAX_MESSAGE`; a TOML syntax error that does not name the line. An
  accepted scenario must write itself back (``Scenario.loads(sc.to_toml()) == sc``), have finite
  derived quantities, and be accepted by the engine: a simulation of one grain in its box with
  its law, numerics and hopper wall is built and stepped.
- ``lammps_data`` (:func:`lammps_target`, bytes into ``read_lammps_data``): any exception but
  ``hopperflow.DataFileError``; a message that does not start with the file name, names a line
  that is not in the file or is blank, or spans several lines. Accepted data must be sound
  (unique positive ids, finite positions and velocities, radii, densities and masses > 0 and
  finite), read back unchanged after ``write_lammps_data``, and ``simulation_from_lammps_data``
  must either build a simulation or raise a ``hopperflow.HopperflowError``. (It is not stepped:
  the engine can hang on grains far outside a periodic box, see ``docs/reliability.md``.)

Strategies: :func:`scenario_inputs` and :func:`lammps_inputs` mix structured generation (a
valid scenario or data file with a few fields, tokens or lines changed to boundary, extreme,
mistyped or malformed values) with mutations of the corpus files (``fuzz/corpus/<target>/``).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tempfile
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

__all__ = [
    "CORPUS",
    "MAX_MESSAGE",
    "SUFFIX",
    "TARGETS",
    "FuzzFailure",
    "Outcome",
    "corpus_files",
    "lammps_inputs",
    "lammps_target",
    "run_target",
    "scenario_inputs",
    "scenario_target",
]

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "fuzz" / "corpus"
TARGETS = ("scenario", "lammps_data")
SUFFIX = {"scenario": ".toml", "lammps_data": ".data"}

#: Longest acceptable error message (characters).
MAX_MESSAGE = 600


class FuzzFailure(AssertionError):
    """hopperflow misbehaved on an input: ``target``, the ``data`` and the ``reason``."""

    def __init__(self, target: str, data: bytes, reason: str) -> None:
        self.target = target
        self.data = data
        self.reason = reason
        shown = data[:400].decode("utf-8", "backslashreplace")
        super().__init__(f"[{target}] {reason}\n--- input ({len(data)} bytes) ---\n{shown}")


@dataclass(frozen=True)
class Outcome:
    accepted: bool
    kind: str
    """"accepted", or the rejection's message class (numbers and quoted text blanked)."""
    message: str


def _kind(text: str) -> str:
    """A message class: quoted text and numbers blanked, "(at line ...)" dropped, cut short."""
    t = text.split(" (at ")[0]
    t = re.sub(r"'[^']*'|\"[^\"]*\"", "'…'", t)
    t = re.sub(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|\binf\b|\bnan\b", "#", t)
    return t[:48]


def _bytes(data: bytes | str) -> bytes:
    return data if isinstance(data, bytes) else data.encode("utf-8", "surrogatepass")


def _escaped(target: str, data: bytes, e: BaseException) -> FuzzFailure:
    tb = "".join(traceback.format_exception(type(e), e, e.__traceback__)[-6:])
    return FuzzFailure(target, data, f"{type(e).__name__} escaped: {e}\n{tb}")


def _check_one_line(target: str, data: bytes, msg: str) -> None:
    if "\n" in msg or "\r" in msg:
        raise FuzzFailure(target, data, f"the message spans several lines: {msg!r}")
    if len(msg) > MAX_MESSAGE:
        raise FuzzFailure(target, data, f"the message is {len(msg)} characters long: {msg[:200]!r}...")
    if "Traceback (most recent call last)" in msg:
        raise FuzzFailure(target, data, f"the message holds a traceback: {msg[:200]!r}")


# ---- the scenario parser ----------------------------------------------------------------------


def scenario_target(data: bytes | str) -> Outcome:
    """Parse a scenario; see the module documentation for the oracle."""
    from hopperflow import ConfigError
    from hopperflow.scenario import Scenario, ScenarioError

    raw = _bytes(data)
    text = raw.decode("utf-8", "replace") if isinstance(data, bytes) else data
    try:
        sc = Scenario.loads(text)
    except ScenarioError as e:
        msg = str(e)
        if not isinstance(e, ConfigError):
            raise FuzzFailure("scenario", raw, "ScenarioError is not a hopperflow.ConfigError") from e
        if not (isinstance(e.field, str) and e.field and msg.startswith(f"{e.field} = ")):
            raise FuzzFailure("scenario", raw, f"the message does not start with the field: {msg!r}") from e
        _check_one_line("scenario", raw, msg)
        if "not valid TOML" in msg and "line" not in msg and "end of document" not in msg:
            raise FuzzFailure("scenario", raw, f"a TOML error that does not name the line: {msg!r}") from e
        return Outcome(False, _kind(f"{e.field}: {e.allowed}"), msg)
    except Exception as e:
        raise _escaped("scenario", raw, e) from e
    try:
        _check_accepted_scenario(sc)
    except FuzzFailure:
        raise
    except Exception as e:
        raise _escaped("scenario", raw, e) from e
    return Outcome(True, "accepted", "")


def _check_accepted_scenario(sc: Any) -> None:
    from hopperflow import HopperflowError
    from hopperflow.scenario import Scenario

    raw = sc.to_toml().encode()
    back = Scenario.loads(sc.to_toml())
    if back != sc:
        diff = [
            f"{s.TABLE}.{k}"
            for s in back.sections()
            for k, v in s.to_dict().items()
            if getattr(getattr(sc, s.TABLE), k) != v
        ]
        raise FuzzFailure("scenario", raw, f"to_toml does not read back equal (differs: {diff})")
    d = sc.derived().as_dict()
    bad = {k: v for k, v in d.items() if not math.isfinite(v)}
    if bad:
        raise FuzzFailure("scenario", raw, f"accepted with non-finite derived quantities {bad}")
    law = sc.engine_law()
    # the numbers of the law (its parts' names are strings, an absent part's numbers None)
    numbers = [v for v in law.values() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if not all(math.isfinite(v) for v in numbers):
        raise FuzzFailure("scenario", raw, f"accepted with a non-finite engine law {law}")
    g, gr, nu = sc.geometry, sc.grains, sc.numerics
    try:
        _one_grain_in(sc)
    except HopperflowError as e:
        raise FuzzFailure(
            "scenario",
            raw,
            f"accepted, but the engine refuses it: {type(e).__name__}: {e}"
            f" (radius {g.radius:g}, height {g.height:g}, d {gr.diameter:g}, skin {nu.skin:g})",
        ) from e


def _one_grain_in(sc: Any) -> None:
    """One grain on the axis, half-way up the box, in the scenario's box, law and hopper; two steps."""
    from hopperflow.protocol import build_simulation

    g, gr, law = sc.geometry, sc.grains, sc.law
    d = gr.diameter
    sim = build_simulation(
        sc,
        np.array([1], dtype=np.uint64),
        np.array([[0.0, 0.0, 0.5 * g.height]]),
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        np.array([0.5 * d]),
        np.array([gr.mass_of(d)]),
        threads=1,
    )
    sim.add_hopper(g.radius, g.r_f_pour, 0.0, g.z_f, g.height, law.mu_wall, law.wall_curvature)
    sim.add_plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], law.mu_wall)
    sim.run(2)


# ---- the LAMMPS data reader -------------------------------------------------------------------


_WORKDIR: Path | None = None


def _workdir() -> Path:
    global _WORKDIR
    if _WORKDIR is None or not _WORKDIR.is_dir():
        _WORKDIR = Path(tempfile.mkdtemp(prefix="hopperflow-fuzz-"))
    return _WORKDIR


def _body(line: str) -> str:
    return line.partition("#")[0].strip()


def lammps_target(data: bytes | str, workdir: Path | None = None) -> Outcome:
    """Read a data file; see the module documentation for the oracle."""
    from hopperflow import DataFileError, HopperflowError
    from hopperflow.lammps_data import read_lammps_data, simulation_from_lammps_data

    raw = _bytes(data)
    folder = workdir if workdir is not None else _workdir()
    path = folder / "input.data"
    path.write_bytes(raw)
    lines = raw.decode("utf-8", "replace").split("\n")
    try:
        got = read_lammps_data(path)
    except DataFileError as e:
        msg = str(e)
        if not msg.startswith(f"{path}"):
            raise FuzzFailure("lammps_data", raw, f"the message does not name the file: {msg!r}") from e
        _check_one_line("lammps_data", raw, msg)
        if e.line is not None:
            if not (1 <= e.line <= len(lines)):
                raise FuzzFailure(
                    "lammps_data",
                    raw,
                    f"the message names line {e.line} of a {len(lines)}-line file: {msg!r}",
                ) from e
            if not _body(lines[e.line - 1]) and "is not UTF-8 text" not in msg:
                raise FuzzFailure(
                    "lammps_data", raw, f"the message names line {e.line}, which is blank: {msg!r}"
                ) from e
        return Outcome(False, _kind(msg[len(str(path)) :]), msg)
    except Exception as e:
        raise _escaped("lammps_data", raw, e) from e
    try:
        _check_accepted_data(got, raw, folder)
        try:
            simulation_from_lammps_data(path, periodic=[False, False, True], threads=1)
        except HopperflowError as e:
            _check_one_line("lammps_data", raw, str(e))
    except FuzzFailure:
        raise
    except Exception as e:
        raise _escaped("lammps_data", raw, e) from e
    return Outcome(True, "accepted", "")


def _check_accepted_data(got: Any, raw: bytes, folder: Path) -> None:
    from hopperflow.lammps_data import read_lammps_data

    def fail(why: str) -> FuzzFailure:
        return FuzzFailure("lammps_data", raw, f"accepted, but {why}")

    n = got.n
    for name in ("types", "radius", "mass", "density"):
        if getattr(got, name).shape != (n,):
            raise fail(f"{name} has shape {getattr(got, name).shape}")
    for name in ("x", "v", "omega", "image"):
        if getattr(got, name).shape != (n, 3):
            raise fail(f"{name} has shape {getattr(got, name).shape}")
    if n and not (np.all(got.ids > 0) and np.all(np.diff(got.ids) > 0)):
        raise fail("the ids are not positive, unique and sorted")
    for name in ("x", "v", "omega", "box_lo", "box_hi"):
        if not np.all(np.isfinite(getattr(got, name))):
            raise fail(f"{name} holds non-finite values")
    for name in ("radius", "mass", "density"):
        a = getattr(got, name)
        if not np.all(np.isfinite(a) & (a > 0)):
            raise fail(
                f"{name} holds values that are not finite and > 0: {a[~(np.isfinite(a) & (a > 0))][:3]}"
            )
    if not np.all(got.box_hi > got.box_lo):
        raise fail("the box is empty")
    again = folder / "again.data"
    got.write(again)
    back = read_lammps_data(again)
    for name in ("ids", "types", "x", "v", "omega", "radius", "density", "image", "box_lo", "box_hi"):
        if not np.array_equal(getattr(back, name), getattr(got, name)):
            raise fail(f"{name} does not read back unchanged after write_lammps_data")
    if not np.allclose(back.mass, got.mass, rtol=1e-12, atol=0.0):
        raise fail("mass does not read back after write_lammps_data")


def run_target(target: str, data: bytes | str) -> Outcome:
    if target == "scenario":
        return scenario_target(data)
    if target == "lammps_data":
        return lammps_target(data)
    raise ValueError(f"unknown fuzz target {target!r}; known: {', '.join(TARGETS)}")


def corpus_files(target: str) -> list[Path]:
    folder = CORPUS / target
    return sorted(folder.glob(f"*{SUFFIX[target]}")) if folder.is_dir() else []


def corpus_name(data: bytes, prefix: str, target: str) -> str:
    return f"{prefix}-{hashlib.sha256(data).hexdigest()[:10]}{SUFFIX[target]}"


# ---- strategies: building blocks --------------------------------------------------------------

#: Numbers as text, for tokens: boundaries, extremes, spellings Python accepts and LAMMPS does not.
NUMBER_TOKENS = [
    "0", "-0", "1", "-1", "0.5", "2", "1e308", "1e309", "-1e308", "5e-324", "1e-320", "1e-300",
    "nan", "NaN", "inf", "-inf", "Infinity", "1_0", "0x10", "1.5e", "+1", ".5", "5.", "1e3",
    "2147483647", "2147483648", "-2147483649", "9223372036854775807", "9223372036854775808",
    "18446744073709551616", "9" * 40, "1.0.0", "١", "１", "1e12", "1e300", "-1e300", "1,5",
]  # fmt: skip
WORD_TOKENS = ["atoms", "Atoms", "Velocities", "Masses", "xlo", "xhi", "sphere", "#", "x", "é", "\t", "\x00"]
NEWLINES = ["\n", "\n", "\n", "\n", "\r\n", "\r", "\x0c", "\x0b", "\u2028", "\x85", "\x1c"]


def _corpus_texts(target: str) -> list[bytes]:
    return [p.read_bytes() for p in corpus_files(target)]


@st.composite
def _mutated(draw: st.DrawFn, seeds: Sequence[bytes], pool: Sequence[str]) -> bytes:
    """A corpus file with 1-4 line- or character-level mutations."""
    data = draw(st.sampled_from(list(seeds)))
    text = data.decode("utf-8", "replace")
    lines = text.split("\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(
            st.sampled_from(
                ["del", "dup", "swap", "token", "insert", "truncate", "char", "newline", "case", "blank"]
            )
        )
        k = draw(st.integers(0, max(0, len(lines) - 1)))
        if op == "del" and len(lines) > 1:
            del lines[k]
        elif op == "dup":
            lines.insert(k, lines[k])
        elif op == "swap":
            j = draw(st.integers(0, max(0, len(lines) - 1)))
            lines[k], lines[j] = lines[j], lines[k]
        elif op == "token":
            toks = lines[k].split(" ")
            if toks:
                i = draw(st.integers(0, len(toks) - 1))
                toks[i] = draw(st.sampled_from(list(pool)))
                lines[k] = " ".join(toks)
        elif op == "insert":
            lines.insert(k, draw(st.sampled_from(list(pool))))
        elif op == "truncate":
            whole = "\n".join(lines)
            cut = draw(st.integers(0, len(whole)))
            lines = whole[:cut].split("\n")
        elif op == "char":
            s = lines[k]
            i = draw(st.integers(0, len(s)))
            ch = draw(
                st.characters(codec="utf-8") | st.sampled_from(['"', "'", "[", "]", "=", "#", "\\", "."])
            )
            lines[k] = s[:i] + ch + s[i:]
        elif op == "newline":
            s = lines[k]
            i = draw(st.integers(0, len(s)))
            lines[k] = s[:i] + draw(st.sampled_from(NEWLINES)) + s[i:]
        elif op == "case":
            lines[k] = lines[k].upper() if draw(st.booleans()) else lines[k].lower()
        elif op == "blank":
            lines[k] = ""
    return "\n".join(lines).encode("utf-8", "surrogatepass")


# ---- strategies: scenarios --------------------------------------------------------------------


def _toml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_scalar(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_scalar(x)}" for k, x in v.items()) + "}"
    raise TypeError(repr(v))


def to_toml(data: Mapping[str, Any]) -> str:
    """Nested dicts (tables of scalars, lists and inline tables) as TOML text."""
    out = [f"{json.dumps(k)} = {_toml_scalar(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            out.append(f"[{json.dumps(k)}]")
            out += [f"{json.dumps(kk)} = {_toml_scalar(vv)}" for kk, vv in v.items()]
    return "\n".join(out) + "\n"


def _schema() -> list[tuple[str, Any, Mapping[str, Any], Any]]:
    """(dotted path, type hint, metadata, default) of every scenario field."""
    from typing import get_type_hints

    from hopperflow.scenario import SECTIONS

    out: list[tuple[str, Any, Mapping[str, Any], Any]] = []
    for s in SECTIONS:
        hints = get_type_hints(s)
        inst = s()
        for f in s.fields():
            out.append((f"{s.TABLE}.{f.name}", hints[f.name], f.metadata, getattr(inst, f.name)))
    return out


_WRONG = st.sampled_from(["x", "", True, False, [], [1.0], {}, {"a": 1}, "1.0", [["a"]], "nan"])
_EXTREME_FLOATS = [
    0.0,
    -0.0,
    1e308,
    -1e308,
    5e-324,
    1e-300,
    1e300,
    math.inf,
    -math.inf,
    math.nan,
    1e-12,
    1e12,
]
_EXTREME_INTS = [0, -1, 1, 2**31, 2**63 - 1, 2**63, 2**64, -(2**63) - 1, 10**40, 10**400]


def _value_for(hint: Any, meta: Mapping[str, Any], default: Any) -> st.SearchStrategy[Any]:
    text = str(hint)
    bounds: list[Any] = []
    for b in (meta.get("lo"), meta.get("hi")):
        if isinstance(b, (int, float)) and not isinstance(b, bool):
            bounds += [b, b * (1 + 1e-12) + 1e-300, b * (1 - 1e-12) - 1e-300, b + 1, b - 1]
    if isinstance(default, (int, float)) and not isinstance(default, bool) and default:
        bounds += [default * k for k in (0.5, 2.0, 10.0, 1e-3, 1e3, -1.0)]
    if "float" in text:
        typed: st.SearchStrategy[Any] = st.one_of(
            st.sampled_from(bounds + _EXTREME_FLOATS) if bounds else st.sampled_from(_EXTREME_FLOATS),
            st.floats(allow_nan=True, allow_infinity=True),
            st.integers(-(10**6), 10**6),
            st.sampled_from(_EXTREME_INTS),
        )
    elif "int" in text:
        typed = st.one_of(
            st.sampled_from([int(b) for b in bounds if math.isfinite(b)] + _EXTREME_INTS),
            st.integers(-(10**7), 10**7),
            st.floats(-10.0, 10.0),
        )
    elif "list" in text:
        choices = list(meta.get("choices") or ["npz"])
        item = st.sampled_from(choices) | st.text(max_size=6) | st.sampled_from([c.upper() for c in choices])
        typed = st.lists(item, max_size=4)
    else:  # str
        choices = list(meta.get("choices") or [])
        typed = st.text(max_size=12)
        if choices:
            typed = st.sampled_from(choices) | st.sampled_from([c + "x" for c in choices]) | typed
    return st.one_of(typed, typed, typed, _WRONG)


def _scenario_bases() -> list[dict[str, Any]]:
    """The defaults and every corpus scenario that parses as TOML, as dicts."""
    import tomllib

    bases: list[dict[str, Any]] = [{}]
    for p in corpus_files("scenario"):
        try:
            d = tomllib.loads(p.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError):  # TOMLDecodeError, or > 4300-digit integers
            continue
        if d.get("hopperflow_version") is None:
            bases.append(json.loads(json.dumps(d, default=str)))
    return bases


@st.composite
def _structured_scenario(
    draw: st.DrawFn,
    bases: Sequence[dict[str, Any]],
    schema: Sequence[tuple[str, Any, Mapping[str, Any], Any]],
) -> bytes:
    """A valid scenario (a corpus file that parses, or the defaults) with 1-3 fields changed, an
    unknown key, a wrong table shape or a top-level field."""
    data = json.loads(json.dumps(draw(st.sampled_from(list(bases)))))
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["field"] * 8 + ["unknown", "table", "top"]))
        if kind == "field":
            path, hint, meta, default = draw(st.sampled_from(schema))
            table, key = path.split(".")
            value = draw(_value_for(hint, meta, default))
            sec = data.setdefault(table, {})
            if isinstance(sec, dict):
                sec[key] = value
        elif kind == "unknown":
            table = draw(st.sampled_from(["geometry", "grains", "law", "numerics", "protocol", "output", ""]))
            key = draw(st.sampled_from(["rf", "R", "k_N", "dt_", "foo", "radius ", "n.n", ""]))
            if table:
                sec = data.setdefault(table, {})
                if isinstance(sec, dict):
                    sec[key] = 1.0
            else:
                data[key] = 1.0
        elif kind == "table":
            table = draw(st.sampled_from(["geometry", "grains", "law", "numerics", "protocol", "output"]))
            data[table] = draw(st.sampled_from([1.0, "x", [1, 2], {"sub": {"a": 1}}]))
        else:
            key = draw(st.sampled_from(["name", "description", "hopperflow_version"]))
            data[key] = draw(st.text(max_size=8) | _WRONG)
    # Values the TOML writer cannot express (None) are left out.
    data = {
        k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
        for k, v in data.items()
    }
    try:
        text = to_toml(data)
    except TypeError:
        text = "[geometry]\n"
    return text.encode("utf-8", "surrogatepass")


_SCENARIO_POOL = [
    "[geometry]", "[law]", "[[grains]]", "radius = 1e308", "n = 0", "dt = nan", "r_f = -1",
    'formats = ["npz", "npz"]', "k_t = 0", "skin = 2", "skin = 1e-300", "height = 4.0001",
    'wall_curvature = "Hertz"', 'name = """', "x = {a = 1}", "geometry.r_f = 2.0", "= 1",
    "polydispersity = 0.49999999", "density = 1e300", "diameter = 1e-200", "seed = -1",
]  # fmt: skip


def scenario_inputs() -> st.SearchStrategy[bytes]:
    """Scenario texts: structured changes of valid scenarios, corpus mutations, raw text."""
    seeds = _corpus_texts("scenario") or [b"[geometry]\nradius = 5.0\n"]
    raw = st.text(max_size=80).map(lambda s: s.encode("utf-8", "surrogatepass"))
    bases, schema = _scenario_bases(), _schema()
    return st.one_of(
        _structured_scenario(bases, schema),
        _structured_scenario(bases, schema),
        _mutated(seeds, _SCENARIO_POOL + NUMBER_TOKENS),
        raw,
    )


# ---- strategies: LAMMPS data files ------------------------------------------------------------


def _num(draw: st.DrawFn, good: st.SearchStrategy[float], bad_rate: int = 12) -> str:
    if draw(st.integers(0, bad_rate)) == 0:
        return draw(st.sampled_from(NUMBER_TOKENS + WORD_TOKENS))
    return repr(draw(good))


@st.composite
def _structured_lammps(draw: st.DrawFn) -> bytes:
    """A data file built line by line: mostly valid header, Atoms and Velocities, with
    occasional bad tokens, wrong column counts, counts that disagree, reordered or repeated
    sections, comments, odd line endings and sections of other atom styles."""
    n = draw(st.integers(0, 6))
    half = draw(st.sampled_from([5.0, 0.5, 1e6, 20.0]))
    coord = st.floats(-half * 1.2, half * 1.2, allow_nan=False)
    lines: list[str] = [draw(st.sampled_from(["LAMMPS data file", "", "# title", "Atoms"]))]
    header = [f"{n if draw(st.integers(0, 8)) else draw(st.integers(-1, 9))} atoms", "1 atom types"]
    for a in "xyz":
        lo, hi = -half, half
        if draw(st.integers(0, 15)) == 0:
            lo, hi = hi, lo
        header.append(f"{_num(draw, st.just(lo))} {_num(draw, st.just(hi))} {a}lo {a}hi")
    extra = draw(
        st.lists(
            st.sampled_from(
                [
                    "0.0 0.0 0.0 xy xz yz",
                    "3 bonds",
                    "2 bond types",
                    "0 ellipsoids",
                    "4 widgets",
                    "atoms",
                    "12 atoms",
                ]
            ),
            max_size=1,
        )
    )
    header += extra
    if draw(st.booleans()):
        header = draw(st.permutations(header))
    lines += [""] + list(header) + [""]
    ids = list(range(1, n + 1))
    if n and draw(st.integers(0, 6)) == 0:
        ids[-1] = ids[0]
    if draw(st.booleans()):
        ids = draw(st.permutations(ids))
    hint = draw(
        st.sampled_from(
            ["Atoms # sphere", "Atoms", "Atoms # atomic", "Atoms  #sphere", "Atoms # sphere extra"]
        )
    )
    atoms = [hint, ""]
    cols = draw(st.sampled_from([7, 10, 10, 7, 6, 8, 11]))
    for i in ids:
        row = [str(i), "1", _num(draw, st.sampled_from([1.0, 0.9, 1.1])), _num(draw, st.just(1.9098593))]
        row += [_num(draw, coord) for _ in range(3)]
        if cols >= 10:
            row += [str(draw(st.integers(-3, 3))) for _ in range(3)]
        row = (row + ["0"] * 11)[:cols]
        comment = draw(st.sampled_from(["", "", "", " # c", "#"]))
        atoms.append(" ".join(row) + comment)
    sections = [atoms]
    if draw(st.booleans()):
        vel = ["Velocities", ""]
        vids = list(ids) if draw(st.integers(0, 6)) else list(ids)[:-1] + [n + 7]
        for i in vids:
            vals = [_num(draw, st.floats(-10, 10)) for _ in range(6)]
            vel.append(" ".join([str(i), *vals][: draw(st.sampled_from([7, 7, 7, 6]))]))
        sections.append(vel)
    if draw(st.integers(0, 3)) == 0:
        sections.append(["Masses", "", "1 1.0"])
    if draw(st.integers(0, 8)) == 0:
        sections.append(
            [draw(st.sampled_from(["Bonds", "Ellipsoids", "PairIJ Coeffs", "atoms"])), "", "1 1 1 2"]
        )
    if draw(st.integers(0, 8)) == 0:
        sections.append(list(atoms))
    if draw(st.booleans()):
        sections = draw(st.permutations(sections))
    for sec in sections:
        lines += [*sec, ""]
    nl = draw(st.sampled_from(NEWLINES))
    return nl.join(lines).encode("utf-8", "surrogatepass")


def _small_data_file() -> bytes:
    return (
        b"LAMMPS data file\n\n2 atoms\n1 atom types\n\n-5 5 xlo xhi\n-5 5 ylo yhi\n0 10 zlo zhi\n\n"
        b"Atoms # sphere\n\n1 1 1 1.9098593 0 0 0.5 0 0 0\n2 1 1 1.9098593 0 0 1.6 0 0 0\n\n"
        b"Velocities\n\n1 0 0 0 0 0 0\n2 0 0 -1 0 0 0\n"
    )


def lammps_inputs() -> st.SearchStrategy[bytes]:
    """Data files: structured, corpus mutations, raw bytes."""
    seeds = _corpus_texts("lammps_data") or [_small_data_file()]
    return st.one_of(
        _structured_lammps(),
        _structured_lammps(),
        _mutated(seeds, NUMBER_TOKENS + WORD_TOKENS + ["Atoms # sphere", "Velocities", "Masses", "5 atoms"]),
        st.binary(max_size=64),
    )


STRATEGIES: dict[str, Callable[[], st.SearchStrategy[bytes]]] = {
    "scenario": scenario_inputs,
    "lammps_data": lammps_inputs,
}
