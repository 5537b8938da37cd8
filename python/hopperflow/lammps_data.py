"""LAMMPS data files of ``atom_style sphere``: reading, writing, and starting a Simulation.

A file holds a title line, a header (``N atoms``, ``N atom types``, ``lo hi xlo xhi`` and the
same for y and z) and sections: ``Atoms`` (``# sphere`` hint optional) with lines
``id type diameter density x y z [ix iy iz]``, and optionally ``Velocities`` with lines
``id vx vy vz wx wy wz``. ``#`` starts a comment anywhere; blank lines are ignored; a
``Masses`` section is skipped (sphere grains take their mass from diameter and density,
m = density * pi/6 * d^3). Any problem raises :class:`hopperflow.DataFileError` naming the
file and the line. Lines are counted as LAMMPS, ``grep -n`` and editors count them (ended by
``\n``; a ``\r`` before it is ignored). Ids must be in [1, 2^63), types in [1, 2^31), image flags
within +-2^30, positions within :data:`MAX_BOX_LENGTHS` box lengths of the box, and every
grain's mass finite and > 0.

A data file holds no tangential contact history: a run started from one starts every contact
with zero history, as LAMMPS' ``read_data`` does.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._core import Simulation, law_from_silbert
from .errors import DataFileError

__all__ = [
    "MAX_BOX_LENGTHS",
    "LammpsData",
    "check_speeds",
    "read_lammps_data",
    "simulation_from_lammps_data",
    "write_lammps_data",
]

_SPHERE_VOLUME = math.pi / 6.0  # volume of a sphere of unit diameter

#: Farthest a position may lie outside the box, in box lengths (LAMMPS maps periodic
#: coordinates back into the box; a coordinate far outside is a broken file, and the engine
#: wraps a periodic coordinate back one box length at a time).
MAX_BOX_LENGTHS = 1000.0
_ID_MAX = 2**63 - 1
_TYPE_MAX = 2**31 - 1
_IMAGE_MAX = 2**30

_COUNT = re.compile(r"^(\d+)\s+([a-z][a-z ]*[a-z])$")
_BOUNDS = re.compile(r"^(\S+)\s+(\S+)\s+([xyz])lo\s+\3hi$")
_TILT = re.compile(r"^\S+\s+\S+\s+\S+\s+xy\s+xz\s+yz$")
_SECTIONS_SKIPPED = {"Masses"}
_COUNTS = {
    "atoms",
    "atom types",
    *(f"{k}s" for k in ["bond", "angle", "dihedral", "improper"]),
    *(f"{k} types" for k in ["bond", "angle", "dihedral", "improper"]),
    *(f"extra {k} per atom" for k in ["bond", "angle", "dihedral", "improper", "special"]),
    "ellipsoids",
    "lines",
    "triangles",
    "bodies",
}
_SECTIONS_READ = {"Atoms", "Velocities"}

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LammpsData:
    """The grains of a data file, sorted by id.

    Attributes:
        ids: (N,) int64 grain ids.
        types: (N,) int64 atom types.
        x: (N, 3) positions as written in the file (wrapped into the box) [d].
        v: (N, 3) velocities [d/tau] (zero if the file has no Velocities section).
        omega: (N, 3) angular velocities [1/tau].
        radius: (N,) radii, half the diameters [d].
        mass: (N,) masses, density * pi/6 * diameter^3 [m].
        density: (N,) densities as written [m/d^3].
        image: (N, 3) int32 periodic image flags (zero if the file has none).
        box_lo, box_hi: (3,) box corners [d].
        title: the file's first line.
    """

    ids: NDArray[np.int64]
    types: NDArray[np.int64]
    x: FloatArray
    v: FloatArray
    omega: FloatArray
    radius: FloatArray
    mass: FloatArray
    density: FloatArray
    image: NDArray[np.int32]
    box_lo: FloatArray
    box_hi: FloatArray
    title: str = ""
    path: Path | None = field(default=None, compare=False)
    """The file it was read from (None when built otherwise)."""

    @property
    def n(self) -> int:
        """Number of grains."""
        return int(self.ids.shape[0])

    @property
    def diameter(self) -> FloatArray:
        """(N,) diameters [d]."""
        return 2.0 * self.radius

    @property
    def unwrapped(self) -> FloatArray:
        """(N, 3) unwrapped positions, x + image * (box_hi - box_lo) [d]."""
        return self.x + self.image.astype(np.float64) * (self.box_hi - self.box_lo)

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write this data back as a LAMMPS data file (see :func:`write_lammps_data`)."""
        write_lammps_data(
            path,
            ids=self.ids,
            x=self.x,
            v=self.v,
            omega=self.omega,
            radius=self.radius,
            density=self.density,
            image=self.image,
            types=self.types,
            box_lo=self.box_lo,
            box_hi=self.box_hi,
            title=self.title,
        )


class _Parser:
    """Line-by-line reader with error messages that name the file and the line."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, message: str, line: int | None = None) -> DataFileError:
        return DataFileError(self.path, message, line)

    def ints(
        self, tokens: Sequence[str], lineno: int, what: str, lo: int | None = None, hi: int | None = None
    ) -> list[int]:
        try:
            vals = [int(t) for t in tokens]
        except ValueError:
            raise self.fail(f"{what} must be integers, got {_short(' '.join(tokens))!r}", lineno) from None
        if (lo is not None and min(vals) < lo) or (hi is not None and max(vals) > hi):
            raise self.fail(f"{what} must be integers in [{lo}, {hi}], got {_short(' '.join(tokens))!r}", lineno)
        return vals

    def floats(self, tokens: Sequence[str], lineno: int, what: str) -> list[float]:
        try:
            vals = [float(t) for t in tokens]
        except ValueError:
            raise self.fail(f"{what} must be numbers, got {_short(' '.join(tokens))!r}", lineno) from None
        if not all(math.isfinite(v) for v in vals):
            raise self.fail(f"{what} must be finite, got {_short(' '.join(tokens))!r}", lineno)
        return vals


def _short(text: str, n: int = 120) -> str:
    """A token list for a message, cut to ``n`` characters."""
    return text if len(text) <= n else text[: n - 3] + "..."


def _read_lines(p: Path, parser: _Parser) -> Iterator[tuple[int, str]]:
    """The file's lines with their numbers, read one at a time (the whole text is never held
    in memory: the 40000-grain reference file reads in a few tens of MB).

    "\\n" ends a line, as for LAMMPS (fgets), grep -n and editors (str.splitlines() would also
    split at form feeds, \\x1c-\\x1e, \\x85, U+2028, ..., and the line numbers would not match).
    """
    try:
        f = p.open("rb")
    except FileNotFoundError:
        raise parser.fail("no such file") from None
    except OSError as e:
        raise parser.fail(f"cannot read: {e.strerror or e}") from None
    with f:
        lineno = 0
        try:
            for lineno, raw in enumerate(f, start=1):
                try:
                    line = raw.decode("utf-8")
                except UnicodeDecodeError as e:
                    raise parser.fail(
                        f"is not UTF-8 text: byte {raw[e.start]:#04x} at column {e.start + 1} ({e.reason})",
                        lineno,
                    ) from None
                if lineno == 1 and not line.endswith("\n") and "\r" in line:
                    raise parser.fail(
                        "the file has carriage returns but no newlines (old Mac line endings); convert it to \\n"
                    )
                yield lineno, line
        except OSError as e:
            raise parser.fail(f"cannot read after line {lineno}: {e.strerror or e}") from None


def read_lammps_data(path: str | os.PathLike[str]) -> LammpsData:
    """Read an ``atom_style sphere`` LAMMPS data file; grains are returned sorted by id.

    Raises:
        DataFileError: the file is missing or unreadable, or a line is malformed (the message
            names the file and the line number).
    """
    p = Path(path)
    parser = _Parser(p)
    lines = _read_lines(p, parser)
    first = next(lines, None)
    if first is None:
        raise parser.fail("the file is empty")
    title = first[1].strip()
    nonblank = bool(title)

    n_atoms: int | None = None
    lo = [math.nan] * 3
    hi = [math.nan] * 3
    # Section rows are parsed as they are read, into arrays sized from the header, so that the
    # peak memory is the arrays and one line, not the file's text (a Python string per line
    # of the 40000-grain reference file came to more than the simulation itself). A row that
    # fails is kept as the section's first error and raised after the checks that, reading
    # the whole file first, would have come before it: the header's, then the row counts.
    sections: dict[str, tuple[int, str]] = {}
    counts: dict[str, int] = {}
    atoms: _AtomRows | None = None
    vels: _VelocityRows | None = None
    current: str | None = None
    for lineno, raw in lines:
        body, _, comment = raw.partition("#")
        body = body.strip()
        if not body:
            continue
        if body[0].isalpha():
            # A section keyword.
            name = " ".join(body.split())
            if name not in _SECTIONS_READ | _SECTIONS_SKIPPED:
                raise parser.fail(
                    f"section {_short(name)!r} is not supported for atom_style sphere "
                    "(expected Atoms, Velocities or Masses)",
                    lineno,
                )
            if name in sections:
                raise parser.fail(f"section {name!r} appears twice", lineno)
            hint = comment.strip()
            if name == "Atoms" and hint and hint.split()[0] != "sphere":
                raise parser.fail(
                    f"Atoms section is atom_style {_short(hint.split()[0])!r}, expected 'sphere'",
                    lineno,
                )
            sections[name] = (lineno, hint)
            counts[name] = 0
            current = name
            # Rows are parsed only under a complete header (else its error comes first).
            header_ok = n_atoms is not None and not any(math.isnan(v) for v in lo + hi)
            if name == "Atoms" and header_ok and n_atoms is not None:
                atoms = _AtomRows(parser, n_atoms, lo, hi)
            elif name == "Velocities" and header_ok and n_atoms is not None:
                vels = _VelocityRows(parser, n_atoms)
            continue
        if current is not None:
            k = counts[current]
            counts[current] = k + 1
            if current == "Atoms" and atoms is not None:
                atoms.add(k, lineno, body)
            elif current == "Velocities" and vels is not None:
                vels.add(k, lineno, body)
            continue
        # Header.
        low = " ".join(body.split())
        if m := _BOUNDS.match(low):
            axis = "xyz".index(m.group(3))
            a, b = parser.floats([m.group(1), m.group(2)], lineno, f"{m.group(3)}lo {m.group(3)}hi")
            if not b > a:
                raise parser.fail(f"box {m.group(3)}hi = {b} must exceed {m.group(3)}lo = {a}", lineno)
            lo[axis], hi[axis] = a, b
        elif _TILT.match(low):
            raise parser.fail("triclinic boxes (xy xz yz) are not supported", lineno)
        elif (m := _COUNT.match(low)) and m.group(2) in _COUNTS:
            if m.group(2) == "atoms":
                n_atoms = int(m.group(1))
            # Other counts (atom types, bonds, ...) are irrelevant for spheres.
        else:
            raise parser.fail(f"unrecognised header line {_short(body)!r}", lineno)

    if not nonblank and not sections and n_atoms is None and all(math.isnan(v) for v in lo):
        raise parser.fail("the file is empty")
    if n_atoms is None:
        raise parser.fail("the header has no 'N atoms' line")
    for axis, name in enumerate("xyz"):
        if math.isnan(lo[axis]):
            raise parser.fail(f"the header has no '{name}lo {name}hi' line")
    if "Atoms" not in sections or atoms is None:
        raise parser.fail("the file has no Atoms section")

    head = sections["Atoms"][0]
    if counts["Atoms"] != n_atoms:
        raise parser.fail(
            f"the header says {n_atoms} atoms but the Atoms section has {counts['Atoms']} lines", head
        )
    if atoms.error is not None:
        raise atoms.error
    ids, types, diam, dens, x, image = atoms.ids, atoms.types, atoms.diam, atoms.dens, atoms.x, atoms.image
    row_of_id = atoms.row_of_id

    v = np.zeros((n_atoms, 3))
    omega = np.zeros((n_atoms, 3))
    if "Velocities" in sections and vels is not None:
        vhead = sections["Velocities"][0]
        if counts["Velocities"] != n_atoms:
            raise parser.fail(
                f"the header says {n_atoms} atoms but the Velocities section has {counts['Velocities']} lines",
                vhead,
            )
        seen = np.zeros(n_atoms, dtype=bool)
        for k in range(vels.n_ok):
            i, lineno = vels.id(k), int(vels.lines[k])
            row = row_of_id.get(i)
            if row is None:
                raise parser.fail(f"velocity for atom id {i}, which is not in the Atoms section", lineno)
            if seen[row]:
                raise parser.fail(f"velocity for atom id {i} given twice", lineno)
            seen[row] = True
            v[row] = vels.vals[k, :3]
            omega[row] = vels.vals[k, 3:]
        if vels.error is not None:
            raise vels.error

    order = np.argsort(ids, kind="stable")
    return LammpsData(
        ids=ids[order],
        types=types[order],
        x=x[order],
        v=v[order],
        omega=omega[order],
        radius=0.5 * diam[order],
        mass=dens[order] * _SPHERE_VOLUME * diam[order] ** 3,
        density=dens[order],
        image=image[order],
        box_lo=np.array(lo),
        box_hi=np.array(hi),
        title=title,
        path=p,
    )


def _grown(a: NDArray[Any], m: int) -> NDArray[Any]:
    """``a`` with room for ``m`` rows (the new rows zero)."""
    out = np.zeros((m, *a.shape[1:]), dtype=a.dtype)
    out[: len(a)] = a
    return out


class _AtomRows:
    """The Atoms section parsed row by row into arrays (see ``read_lammps_data``): the first
    row that fails is kept in ``error`` and the rows after it are not parsed."""

    def __init__(self, parser: _Parser, n: int, lo: list[float], hi: list[float]) -> None:
        self.parser, self.n, self.lo, self.hi = parser, n, list(lo), list(hi)
        # Sized as rows come, up to the header's count (which may be wrong, or absurd).
        m = min(n, 1024)
        self.ids = np.empty(m, dtype=np.int64)
        self.types = np.empty(m, dtype=np.int64)
        self.diam = np.empty(m)
        self.dens = np.empty(m)
        self.x = np.empty((m, 3))
        self.image = np.zeros((m, 3), dtype=np.int32)
        self.lines = np.empty(m, dtype=np.int64)
        self.row_of_id: dict[int, int] = {}
        self.error: DataFileError | None = None

    def add(self, k: int, lineno: int, body: str) -> None:
        if self.error is not None or k >= self.n:
            return
        if k >= len(self.ids):
            m = min(self.n, 2 * len(self.ids))
            for name in ("ids", "types", "diam", "dens", "x", "image", "lines"):
                setattr(self, name, _grown(getattr(self, name), m))
        try:
            self._parse(k, lineno, body)
        except DataFileError as e:
            self.error = e

    def _parse(self, k: int, lineno: int, body: str) -> None:
        parser, lo, hi = self.parser, self.lo, self.hi
        tok = body.split()
        if len(tok) not in (7, 10):
            raise parser.fail(
                "an Atoms line of atom_style sphere has 7 or 10 columns "
                f"(id type diameter density x y z [ix iy iz]), got {len(tok)}: {_short(' '.join(tok))!r}",
                lineno,
            )
        (i,) = parser.ints(tok[:1], lineno, "atom id")
        (t,) = parser.ints(tok[1:2], lineno, "atom type")
        d, rho, *xyz = parser.floats(tok[2:7], lineno, "diameter, density and x y z")
        if not 0 < i <= _ID_MAX:
            raise parser.fail(f"atom id must be in [1, 2^63 - 1], got {i}", lineno)
        if not 0 < t <= _TYPE_MAX:
            raise parser.fail(f"atom type must be in [1, 2^31 - 1], got {t}", lineno)
        if i in self.row_of_id:
            first = int(self.lines[self.row_of_id[i]])
            raise parser.fail(f"atom id {i} appears twice (first on line {first})", lineno)
        if not d > 0:
            raise parser.fail(f"diameter must be > 0 (point particles are not supported), got {d}", lineno)
        if not rho > 0:
            raise parser.fail(f"density must be > 0, got {rho}", lineno)
        mass = rho * _SPHERE_VOLUME * d**3 if d < 1e100 else math.inf
        if not (0.5 * d > 0 and math.isfinite(mass) and mass > 0):
            raise parser.fail(
                f"diameter {d} and density {rho} give a radius {0.5 * d} and a mass {mass}, which must be"
                " finite and > 0 in floating point",
                lineno,
            )
        for a, name in enumerate("xyz"):
            length = hi[a] - lo[a]
            if not (lo[a] - MAX_BOX_LENGTHS * length <= xyz[a] <= hi[a] + MAX_BOX_LENGTHS * length):
                raise parser.fail(
                    f"{name} = {xyz[a]} lies more than {MAX_BOX_LENGTHS:g} box lengths outside the box"
                    f" [{lo[a]}, {hi[a]}] ({name}lo {name}hi)",
                    lineno,
                )
        self.row_of_id[i] = k
        self.lines[k] = lineno
        self.ids[k], self.types[k], self.diam[k], self.dens[k] = i, t, d, rho
        self.x[k] = xyz
        if len(tok) == 10:
            self.image[k] = parser.ints(tok[7:10], lineno, "image flags", -_IMAGE_MAX, _IMAGE_MAX)


class _VelocityRows:
    """The Velocities section parsed row by row (format only: ids are matched to atoms once
    the whole file is read). ``n_ok`` rows parsed; the first that fails is kept in ``error``."""

    def __init__(self, parser: _Parser, n: int) -> None:
        self.parser, self.n = parser, n
        m = min(n, 1024)
        self.ids = np.empty(m, dtype=np.int64)
        self.vals = np.empty((m, 6))
        self.lines = np.empty(m, dtype=np.int64)
        self.n_ok = 0
        self.error: DataFileError | None = None
        # Ids that do not fit an int64 (no atom has one: said at the end), by row.
        self.big: dict[int, int] = {}

    def id(self, k: int) -> int:
        return self.big.get(k, int(self.ids[k]))

    def add(self, k: int, lineno: int, body: str) -> None:
        if self.error is not None or k >= self.n:
            return
        if k >= len(self.ids):
            m = min(self.n, 2 * len(self.ids))
            self.ids, self.vals, self.lines = (_grown(a, m) for a in (self.ids, self.vals, self.lines))
        parser = self.parser
        try:
            tok = body.split()
            if len(tok) != 7:
                raise parser.fail(
                    "a Velocities line of atom_style sphere has 7 columns "
                    f"(id vx vy vz wx wy wz), got {len(tok)}: {_short(' '.join(tok))!r}",
                    lineno,
                )
            (i,) = parser.ints(tok[:1], lineno, "atom id")
            vals = parser.floats(tok[1:], lineno, "vx vy vz wx wy wz")
        except DataFileError as e:
            self.error = e
            return
        if not -(2**63) <= i < 2**63:
            self.big[k] = i
            i = 0
        self.ids[k], self.lines[k] = i, lineno
        self.vals[k] = vals
        self.n_ok = k + 1


def _col(a: ArrayLike | None, n: int, cols: int, name: str, dtype: type = np.float64) -> NDArray[Any]:
    if a is None:
        return np.zeros((n, cols) if cols else (n,), dtype=dtype)
    arr: NDArray[Any] = np.asarray(a, dtype=dtype)
    shape = (n, cols) if cols else (n,)
    if arr.shape != shape:
        raise ValueError(f"argument `{name}` must have shape {shape}, got {arr.shape}")
    return arr


def write_lammps_data(
    path: str | os.PathLike[str],
    *,
    ids: ArrayLike,
    x: ArrayLike,
    radius: ArrayLike,
    box_lo: ArrayLike,
    box_hi: ArrayLike,
    mass: ArrayLike | None = None,
    density: ArrayLike | None = None,
    v: ArrayLike | None = None,
    omega: ArrayLike | None = None,
    image: ArrayLike | None = None,
    types: ArrayLike | None = None,
    title: str = "LAMMPS data file written by hopperflow",
) -> None:
    """Write an ``atom_style sphere`` data file with a Velocities section, atomically.

    Give either ``mass`` (then density = mass / (pi/6 d^3)) or ``density``. Numbers are written
    with 17 significant digits, so positions and velocities read back bit for bit (masses to
    round-off, through the density). Missing ``v``, ``omega``, ``image`` are zero; missing
    ``types`` are 1.

    Raises:
        ValueError: an array has the wrong shape, or neither/both of mass and density given.
    """
    id_arr = np.asarray(ids, dtype=np.int64)
    if id_arr.ndim != 1:
        raise ValueError(f"argument `ids` must have shape (N,), got {id_arr.shape}")
    n = id_arr.shape[0]
    xa = _col(x, n, 3, "x")
    ra = _col(radius, n, 0, "radius")
    va = _col(v, n, 3, "v")
    wa = _col(omega, n, 3, "omega")
    im = _col(image, n, 3, "image", np.int64)
    ty = _col(types, n, 0, "types", np.int64) if types is not None else np.ones(n, dtype=np.int64)
    if (mass is None) == (density is None):
        raise ValueError("give exactly one of `mass` and `density`")
    d = 2.0 * ra
    rho = (
        _col(density, n, 0, "density")
        if density is not None
        else _col(mass, n, 0, "mass") / (_SPHERE_VOLUME * d**3)
    )
    lo = _col(box_lo, 3, 0, "box_lo")
    hi = _col(box_hi, 3, 0, "box_hi")
    n_types = int(ty.max()) if n else 1

    def g(val: float) -> str:
        return repr(float(val))

    out: list[str] = [title.replace("\n", " "), "", f"{n} atoms", f"{n_types} atom types", ""]
    for a, name in enumerate("xyz"):
        out.append(f"{g(lo[a])} {g(hi[a])} {name}lo {name}hi")
    out += ["", "Atoms # sphere", ""]
    for k in range(n):
        out.append(
            f"{id_arr[k]} {ty[k]} {g(d[k])} {g(rho[k])} {g(xa[k, 0])} {g(xa[k, 1])} {g(xa[k, 2])} "
            f"{im[k, 0]} {im[k, 1]} {im[k, 2]}"
        )
    out += ["", "Velocities", ""]
    for k in range(n):
        out.append(
            f"{id_arr[k]} {g(va[k, 0])} {g(va[k, 1])} {g(va[k, 2])} {g(wa[k, 0])} {g(wa[k, 1])} {g(wa[k, 2])}"
        )
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write("\n".join(out) + "\n")
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_speeds(data: LammpsData, dt: float) -> None:
    """Refuse grains that would cross the whole box along an axis in one step of ``dt``: such a
    velocity is a broken file (and the engine would carry the grain far outside the box).

    Raises:
        DataFileError: naming the file and the first such grain's id.
    """
    if data.n == 0 or not (math.isfinite(dt) and dt > 0):
        return
    with np.errstate(over="ignore"):  # a box of +-1e308 has an infinite length: nothing is fast
        length = data.box_hi - data.box_lo
        fast = np.abs(data.v) * dt > length
    if np.any(fast):
        k, a = (int(q) for q in np.argwhere(fast)[0])
        raise DataFileError(
            data.path if data.path is not None else "<data>",
            f"atom id {int(data.ids[k])}: v{'xyz'[a]} = {float(data.v[k, a])!r} moves it {abs(data.v[k, a]) * dt:.3g} d"
            f" in one step of dt = {dt:g}, more than the box length {length[a]:g} d",
        )


def simulation_from_lammps_data(
    path: str | os.PathLike[str],
    *,
    periodic: Sequence[bool],
    kn: float | None = None,
    kt: float | None = None,
    gamma_n: float | None = None,
    gamma_t: float | None = None,
    mu: float | None = None,
    dt: float = 1e-4,
    skin: float = 0.2,
    gravity: Sequence[float] = (0.0, 0.0, -1.0),
    max_overlap: float = 0.25,
    threads: int = 0,
    keep_image: bool = True,
) -> Simulation:
    """A Simulation of the grains of a data file, in the file's box, with no walls.

    Law parameters left out take the paper's values in LAMMPS' parameterisation
    (``hopperflow.PAPER_LAW``: K_n = 4e5, G_n = 100, G_t = 0, mu = 0.5); ``kt`` left out is
    2/7 K_n, as LAMMPS' NULL.
    With ``keep_image`` the file's image flags are carried into the engine, so that
    ``get("x_unwrapped")`` continues the file's unwrapped positions.

    Raises:
        DataFileError: the file cannot be read (see :func:`read_lammps_data`).
        ConfigError: the grains or parameters are invalid for the engine.
    """
    data = read_lammps_data(path)
    check_speeds(data, dt)
    paper = law_from_silbert()
    k_n = paper["kn"] if kn is None else float(kn)
    sim = Simulation(
        data.ids,
        data.x,
        data.v,
        data.omega,
        data.radius,
        data.mass,
        data.box_lo,
        data.box_hi,
        list(periodic),
        kn=k_n,
        kt=2.0 / 7.0 * k_n if kt is None else float(kt),  # LAMMPS' NULL: K_t = 2/7 K_n
        gamma_n=paper["gamma_n"] if gamma_n is None else float(gamma_n),
        gamma_t=paper["gamma_t"] if gamma_t is None else float(gamma_t),
        mu=paper["mu"] if mu is None else float(mu),
        dt=dt,
        skin=skin,
        gravity=list(gravity),
        max_overlap=max_overlap,
        threads=threads,
    )
    if keep_image and data.n and np.any(data.image):
        sim.set_state(image=data.image)
    return sim
