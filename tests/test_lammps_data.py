"""LAMMPS data files: round trip, robustness, clear errors, and the shared reference packing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hopperflow as hf
from hopperflow.lammps_data import (
    LammpsData,
    read_lammps_data,
    simulation_from_lammps_data,
    write_lammps_data,
)

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "hopper_settled_N40000.data"


def random_data(n: int = 25, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "ids": rng.permutation(np.arange(1, 3 * n + 1))[:n],
        "x": rng.uniform(-5, 5, (n, 3)),
        "v": rng.normal(size=(n, 3)),
        "omega": rng.normal(size=(n, 3)),
        "radius": rng.uniform(0.4, 0.6, n),
        "mass": rng.uniform(0.5, 2.0, n),
        "image": rng.integers(-3, 4, (n, 3)),
        "box_lo": np.array([-5.0, -5.0, -5.0]),
        "box_hi": np.array([5.0, 5.0, 5.0]),
    }


def test_round_trip(tmp_path: Path) -> None:
    d = random_data()
    path = tmp_path / "grains.data"
    write_lammps_data(path, **d)
    got = read_lammps_data(path)
    assert isinstance(got, LammpsData)
    order = np.argsort(d["ids"])
    np.testing.assert_array_equal(got.ids, d["ids"][order])
    for k in ["x", "v", "omega", "radius", "image"]:
        np.testing.assert_array_equal(getattr(got, k), d[k][order], err_msg=k)
    np.testing.assert_allclose(got.mass, d["mass"][order], rtol=1e-14)
    np.testing.assert_array_equal(got.box_lo, d["box_lo"])
    np.testing.assert_array_equal(got.box_hi, d["box_hi"])
    np.testing.assert_array_equal(got.unwrapped, got.x + 10.0 * got.image)
    assert got.n == 25 and got.types.tolist() == [1] * 25
    assert got.image.dtype == np.int32 and got.ids.dtype == np.int64
    # Writing what was read and reading it again changes nothing.
    again = tmp_path / "again.data"
    got.write(again)
    back = read_lammps_data(again)
    for k in ["ids", "types", "x", "v", "omega", "radius", "mass", "density", "image", "box_lo", "box_hi"]:
        np.testing.assert_array_equal(getattr(back, k), getattr(got, k), err_msg=k)
    assert back.title == got.title
    assert not list(tmp_path.glob("*.tmp")), "atomic write leaves no temporary file"


def test_write_checks_arguments(tmp_path: Path) -> None:
    d = random_data(4)
    with pytest.raises(ValueError, match="`x`"):
        write_lammps_data(tmp_path / "a", **dict(d, x=d["x"][:3]))
    with pytest.raises(ValueError, match="exactly one of `mass` and `density`"):
        write_lammps_data(tmp_path / "a", **dict(d, density=np.ones(4)))


HANDWRITTEN = """\
LAMMPS data file with everything optional   # a title may hold a hash

# a comment line
   3 atoms
1 atom types

0.0 10.0 xlo xhi
0 10 ylo yhi   # trailing comment
-1e1   1E1  zlo zhi
Masses

1 1.0

Atoms # sphere

3 1 1.0 1.9098593171027440 5.0 5.0 5.0
1 1 2.0 0.5 1.0 2.0 3.0

2 1 1.0 1.9098593171027440 4.0 4.0 4.0 # a comment after the numbers
"""


def test_reads_a_handwritten_file_without_velocities_or_images(tmp_path: Path) -> None:
    p = tmp_path / "hand.data"
    p.write_text(HANDWRITTEN)
    d = read_lammps_data(p)
    assert d.ids.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(d.radius, [1.0, 0.5, 0.5])
    np.testing.assert_allclose(d.mass, [0.5 * np.pi / 6 * 8, 1.0, 1.0], rtol=1e-12)
    np.testing.assert_array_equal(d.x[0], [1.0, 2.0, 3.0])
    assert not d.v.any() and not d.omega.any() and not d.image.any()
    np.testing.assert_array_equal(d.box_lo, [0.0, 0.0, -10.0])
    assert d.title.startswith("LAMMPS data file with everything optional")


def test_velocities_section_and_plain_atoms_header(tmp_path: Path) -> None:
    p = tmp_path / "v.data"
    p.write_text(
        "title\n2 atoms\n0 4 xlo xhi\n0 4 ylo yhi\n0 4 zlo zhi\n\nAtoms\n\n"
        "2 1 1 1 1 1 1 0 0 -2\n1 1 1 1 2 2 2 1 0 0\n\nVelocities\n\n"
        "1 0.1 0.2 0.3 0.4 0.5 0.6\n2 -1 -2 -3 -4 -5 -6\n"
    )
    d = read_lammps_data(p)
    np.testing.assert_array_equal(d.v, [[0.1, 0.2, 0.3], [-1, -2, -3]])
    np.testing.assert_array_equal(d.omega, [[0.4, 0.5, 0.6], [-4, -5, -6]])
    np.testing.assert_array_equal(d.image, [[1, 0, 0], [0, 0, -2]])
    np.testing.assert_array_equal(d.unwrapped, [[6.0, 2, 2], [1, 1, -7]])


GOOD_HEAD = "title\n2 atoms\n0 4 xlo xhi\n0 4 ylo yhi\n0 4 zlo zhi\n\nAtoms # sphere\n\n"
GOOD_ATOMS = "1 1 1 1 1 1 1\n2 1 1 1 2 2 2\n"


@pytest.mark.parametrize(
    ("text", "line", "expect"),
    [
        (GOOD_HEAD + "1 1 1 1 1 1\n2 1 1 1 2 2 2\n", 9, "7 or 10 columns"),
        (GOOD_HEAD + "1 1 1 1 1 1 x\n2 1 1 1 2 2 2\n", 9, "must be numbers"),
        (GOOD_HEAD + "1 1 1 1 1 1 nan\n2 1 1 1 2 2 2\n", 9, "must be finite"),
        (GOOD_HEAD + "1.5 1 1 1 1 1 1\n2 1 1 1 2 2 2\n", 9, "must be integers"),
        (GOOD_HEAD + "1 1 1 1 1 1 1\n1 1 1 1 2 2 2\n", 10, "atom id 1 appears twice"),
        (GOOD_HEAD + "1 1 0 1 1 1 1\n2 1 1 1 2 2 2\n", 9, "diameter must be > 0"),
        (GOOD_HEAD + "1 1 1 -1 1 1 1\n2 1 1 1 2 2 2\n", 9, "density must be > 0"),
        (GOOD_HEAD + "1 1 1 1 1 1 1 0 0\n2 1 1 1 2 2 2\n", 9, "7 or 10 columns"),
        (GOOD_HEAD + "1 1 1 1 1 1 1 0 0 0.5\n2 1 1 1 2 2 2\n", 9, "image flags must be integers"),
        (GOOD_HEAD + "1 1 1 1 1 1 1\n", 7, "header says 2 atoms but the Atoms section has 1"),
        (GOOD_HEAD + GOOD_ATOMS + "\nVelocities\n\n1 0 0 0 0 0 0\n", 12, "Velocities section has 1"),
        (GOOD_HEAD + GOOD_ATOMS + "\nVelocities\n\n1 0 0 0 0 0\n2 0 0 0 0 0 0\n", 14, "7 columns"),
        (GOOD_HEAD + GOOD_ATOMS + "\nVelocities\n\n1 0 0 0 0 0 0\n7 0 0 0 0 0 0\n", 15, "atom id 7"),
        (GOOD_HEAD + GOOD_ATOMS + "\nVelocities\n\n1 0 0 0 0 0 0\n1 0 0 0 0 0 0\n", 15, "given twice"),
        (GOOD_HEAD + GOOD_ATOMS + "\nBonds\n\n1 1 1 2\n", 12, "section 'Bonds' is not supported"),
        (GOOD_HEAD.replace("# sphere", "# atomic") + GOOD_ATOMS, 7, "atom_style 'atomic'"),
        (GOOD_HEAD.replace("0 4 ylo", "4 0 ylo") + GOOD_ATOMS, 4, "yhi = 0.0 must exceed ylo = 4.0"),
        (GOOD_HEAD.replace("2 atoms", "2 atoms extra") + GOOD_ATOMS, 2, "unrecognised header line"),
        (GOOD_HEAD.replace("0 4 zlo zhi", "0 4 zlo zhi\n0 0 0 xy xz yz") + GOOD_ATOMS, 6, "triclinic"),
        (GOOD_HEAD + GOOD_ATOMS + "\nAtoms\n\n" + GOOD_ATOMS, 12, "appears twice"),
        (GOOD_HEAD.replace("2 atoms\n", "") + GOOD_ATOMS, None, "no 'N atoms' line"),
        (GOOD_HEAD.replace("0 4 zlo zhi\n", "") + GOOD_ATOMS, None, "no 'zlo zhi' line"),
        ("title\n2 atoms\n0 4 xlo xhi\n0 4 ylo yhi\n0 4 zlo zhi\n", None, "no Atoms section"),
        ("", None, "empty"),
    ],
)
def test_malformed_files_name_file_and_line(tmp_path: Path, text: str, line: int | None, expect: str) -> None:
    p = tmp_path / "bad.data"
    p.write_text(text)
    with pytest.raises(hf.DataFileError) as e:
        read_lammps_data(p)
    msg = str(e.value)
    where = f"{p}:{line}: " if line is not None else f"{p}: "
    assert msg.startswith(where), msg
    assert expect in msg
    assert e.value.line == line and e.value.path == p
    assert isinstance(e.value, ValueError) and isinstance(e.value, hf.HopperflowError)


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "nope.data"
    with pytest.raises(hf.DataFileError, match=f"^{p}: no such file$"):
        read_lammps_data(p)
    with pytest.raises(hf.DataFileError, match="cannot read"):
        read_lammps_data(tmp_path)  # a directory


def test_simulation_from_lammps_data(tmp_path: Path) -> None:
    d = random_data(8)
    # Spread the grains out so that they do not overlap.
    d["x"] = np.column_stack([np.arange(8) * 1.2 - 4.5, np.zeros(8), np.zeros(8)])
    d["radius"] = np.full(8, 0.5)
    p = tmp_path / "g.data"
    write_lammps_data(p, **d)
    data = read_lammps_data(p)
    sim = simulation_from_lammps_data(p, periodic=[False, False, True], kn=2e5, gravity=(0, 0, 0), threads=1)
    assert sim.n == 8 and sim.periodic == (False, False, True)
    assert sim.law["kn"] == 2e5 and sim.law["kt"] == pytest.approx(2e5 * 2 / 7)
    assert sim.law["gamma_n"] == hf.PAPER_LAW["gamma_n"]
    np.testing.assert_array_equal(sim.get("id"), data.ids)
    np.testing.assert_array_equal(sim.get("x"), data.x)
    np.testing.assert_array_equal(sim.get("image"), data.image)
    np.testing.assert_array_equal(sim.get("x_unwrapped"), data.unwrapped)
    np.testing.assert_allclose(sim.get("mass"), data.mass)
    with pytest.raises(hf.DataFileError):
        simulation_from_lammps_data(tmp_path / "missing.data", periodic=[False] * 3)


@pytest.mark.skipif(not REFERENCE.exists(), reason=f"{REFERENCE} not present")
def test_reference_packing() -> None:
    d = read_lammps_data(REFERENCE)
    assert d.n == 40000
    np.testing.assert_array_equal(d.ids, np.arange(1, 40001))
    np.testing.assert_allclose(d.mass, 1.0, atol=1e-6)
    np.testing.assert_array_equal(d.radius, 0.5)
    np.testing.assert_array_equal(d.box_lo, [-10.5, -10.5, 0.0])
    np.testing.assert_array_equal(d.box_hi, [10.5, 10.5, 160.0])
    # Settled: inside the hopper, below the pile top given in the reference README.
    assert np.hypot(d.x[:, 0], d.x[:, 1]).max() < 10.0
    assert 0.0 < d.x[:, 2].min() and d.x[:, 2].max() + 0.5 < 145.5
    # The README: "the kinetic energy left is 2.6e-4 mg d per grain" (translational).
    ke = 0.5 * (d.mass * (d.v**2).sum(axis=1)).sum()
    assert ke / d.n == pytest.approx(2.6e-4, rel=0.02)


def test_reading_keeps_no_copy_of_the_text(tmp_path: Path) -> None:
    # Rows are parsed as they are read: the peak memory of reading a file is the arrays, not
    # a string per line. Measured through tracemalloc's peak for a 20000-grain file.
    import tracemalloc

    n = 20000
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 10.0, (n, 3))
    p = tmp_path / "big.data"
    write_lammps_data(
        p, ids=np.arange(1, n + 1), x=x, radius=np.full(n, 0.5), density=np.ones(n),
        box_lo=(0, 0, 0), box_hi=(10, 10, 10),
    )
    size = p.stat().st_size
    tracemalloc.start()
    d = read_lammps_data(p)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert d.n == n
    # The arrays and an index of ids come to about 500 bytes per grain; keeping each line's
    # text as well (as this reader once did) came to 850.
    assert peak < 650 * n, (peak / n, size / n)
    print(f"peak {peak / n:.0f} B per grain")

