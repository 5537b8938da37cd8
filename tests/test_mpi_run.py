"""``hopperflow run`` under ``mpirun``: the simulation split across processes gives the run of
one process (the same result.json, the same final checkpoint), only process 0 writes, and a
build without MPI says so. Skipped where the extension has no MPI or no launcher is found."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from hopperflow import _core, cli
from hopperflow.mpi import launched
from test_cli_run import write_tiny

MPIRUN = os.environ.get("HOPPERFLOW_MPIRUN") or shutil.which("mpirun.mpich")
needs_mpi = pytest.mark.skipif(
    not getattr(_core, "MPI_BUILT", False) or MPIRUN is None,
    reason="the extension has no MPI (make setup builds it where MPI is installed) or no mpirun.mpich",
)


def _env() -> dict[str, str]:
    # Debian's MPICH, which the extension links, not the venv's mpich wheel (LAMMPS').
    env = dict(os.environ)
    env.pop("LD_LIBRARY_PATH", None)
    return env


def _hf(*args: str | Path, np_: int = 1) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "hopperflow", "run", *map(str, args)]
    if np_ > 1:
        assert MPIRUN is not None
        cmd = [MPIRUN, "-np", str(np_), *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=900)


def _last_checkpoint(folder: Path) -> dict[str, np.ndarray]:
    files = sorted((folder / "checkpoints").glob("*.h5"))
    assert files, f"no checkpoint in {folder}"
    out: dict[str, np.ndarray] = {}
    with h5py.File(files[-1], "r") as f:
        f["snapshot"].visititems(
            lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None
        )
    return out


def _untimed(x: object) -> object:
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in ("wall_s", "cpu_s", "thread_s")}
    return x


def test_launch_is_read_from_the_launchers_variables() -> None:
    assert launched({}) is None
    assert launched({"PMI_RANK": "1", "PMI_SIZE": "3"}) == (1, 3)
    assert launched({"PMI_RANK": "0", "PMI_SIZE": "1"}) is None
    assert launched({"OMPI_COMM_WORLD_RANK": "2", "OMPI_COMM_WORLD_SIZE": "4"}) == (2, 4)


@pytest.mark.skipif(getattr(_core, "MPI_BUILT", False), reason="this build has MPI")
def test_a_build_without_mpi_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = write_tiny(tmp_path)
    assert cli.main(["run", str(toml), "--out", str(tmp_path / "out"), "--mpi", "-q"]) != 0
    assert "this build has no MPI" in capsys.readouterr().err


@needs_mpi
def test_two_processes_give_the_one_process_run(tmp_path: Path) -> None:
    toml = write_tiny(tmp_path, **{"numerics.threads": 1})
    one = _hf(toml, "--out", tmp_path / "A", "-q")
    assert one.returncode == 0, one.stderr
    two = _hf(toml, "--out", tmp_path / "B", "-q", np_=2)
    assert two.returncode == 0, two.stdout + two.stderr
    a = json.loads((tmp_path / "A" / "result.json").read_text())
    b = json.loads((tmp_path / "B" / "result.json").read_text())
    # Everything but the phases' wall-clock and processor times.
    assert _untimed(b) == _untimed(a)
    assert a["flow"]["n_through"] > 0, "grains went through the aperture"
    ca, cb = _last_checkpoint(tmp_path / "A"), _last_checkpoint(tmp_path / "B")
    assert ca.keys() == cb.keys()
    for k in ca:
        assert np.array_equal(ca[k], cb[k], equal_nan=True), k
    # The diagnostics between runs (the contacts' forces of each run's last step among them)
    # are those of one process too.
    ts = [h5py.File(tmp_path / d / "timeseries.h5", "r") for d in ("A", "B")]
    with ts[0] as fa, ts[1] as fb:
        assert fa.keys() == fb.keys()
        for k in fa:
            x, y = fa[k][()], fb[k][()]
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), k
    # Only process 0 wrote: the same files in both folders.
    names = lambda d: sorted(str(p.relative_to(d)) for p in d.rglob("*"))  # noqa: E731
    assert names(tmp_path / "B") == names(tmp_path / "A")


_CONTACTS_SCRIPT = """
import sys
import numpy as np
from hopperflow import mpi
from hopperflow.protocol import HopperRun

one = HopperRun.resume(sys.argv[1])
mpi.enable()
two = HopperRun.resume(sys.argv[1])
bad = []
for steps in (300, 1, 250):
    one.sim.run(steps)
    two.sim.run(steps)
    for what in ("contacts", "wall_contacts"):
        a, b = getattr(one.sim, what)(), getattr(two.sim, what)()
        bad += [f"{what}[{k!r}] after {steps}" for k in a if not np.array_equal(a[k], b[k])]
    bad += [f"{k} after {steps}" for k in ("x", "v", "omega") if not np.array_equal(one.sim.get(k), two.sim.get(k))]
    if one.sim.kinetic_energy() != two.sim.kinetic_energy():
        bad.append(f"kinetic_energy after {steps}")
n_pairs = len(one.sim.contacts()["fnorm"])
n_walls = len(one.sim.wall_contacts()["fnorm"])
print(f"pairs {n_pairs} walls {n_walls}", "; ".join(bad) or "equal")
sys.exit(1 if bad or n_pairs == 0 or n_walls == 0 else 0)
"""


@needs_mpi
def test_a_split_run_reads_the_contacts_of_one_process(tmp_path: Path) -> None:
    # After each run of a split simulation every process reads the contacts' forces of the
    # run's last step as one process does (not re-evaluated at the final velocities).
    toml = write_tiny(tmp_path, **{"numerics.threads": 1})
    one = _hf(toml, "--out", tmp_path / "A", "-q")
    assert one.returncode == 0, one.stderr
    script = tmp_path / "contacts.py"
    script.write_text(_CONTACTS_SCRIPT)
    assert MPIRUN is not None
    got = subprocess.run([MPIRUN, "-np", "2", sys.executable, str(script), str(tmp_path / "A" / "checkpoints")],
                         capture_output=True, text=True, env=_env(), timeout=600)
    assert got.returncode == 0, got.stdout + got.stderr
