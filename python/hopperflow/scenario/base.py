"""What every table of the scenario is built from: its errors, its field metadata and
coercion, and the writing of TOML values."""


from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import field
from typing import Any, ClassVar, get_type_hints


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
