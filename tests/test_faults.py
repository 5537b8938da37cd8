"""Faults during a run, through the command line (``hopperflow run``) in subprocesses.

- SIGKILL at a random step, then ``--resume``: the final state, ``flow.csv`` and ``result.json``
  are bitwise those of an uninterrupted run (resumed on another thread count);
- SIGKILL in the middle of writing a checkpoint: the torn temporary file is never taken for a
  checkpoint, the resumed run removes it and ends bitwise the same;
- Ctrl-C (SIGINT): a checkpoint is written, the exit is clean (status 130, no traceback), and
  the run resumes from it bitwise;
- a truncated newest checkpoint and a corrupt second newest are detected (checksum) through
  ``--resume``, which says so and falls back to the one before;
- a full disk (the checkpoint writer failing with ENOSPC half-way through a file; a real small
  tmpfs when it can be mounted; a log file on ``/dev/full``) and an output folder that cannot be
  made stop the run with one line naming the file and the cause (status 1, a file-system
  error), leave the checkpoints already written sound, and the run resumes from them bitwise;
- determinism: 1 and 2 threads (really two: the engine's one-thread fallback for small systems
  is turned off) give bitwise identical outputs.

The scenario is a micro hopper (100 grains, 11000 steps, a checkpoint every tau) so that each
run takes about a second.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py  # type: ignore[import-untyped]
import numpy as np
import pytest

from hopperflow.checkpoint import CheckpointSeries, load

MICRO = """\
name = "micro"
[geometry]
radius = 2.5
z_f = 3.0
height = 14.0
r_f = 1.6
r_f_pour = 1.0
[grains]
n = 100
[law]
k_n = 2e3
[numerics]
dt = 1e-3
threads = 2
seed = 5
[protocol]
pour_band = 6.0
pour_interval = 0.5
pour_rate = 200.0
settle_ke = 1e-2
settle_interval = 0.5
flow_criterion = "cycled"
steady_window = 1.0
jam_window = 2.0
sample_interval = 0.25
run_time = 1.5
[output]
checkpoint_interval = 1.0
checkpoint_keep = 4
"""
#: Steps of the whole micro run (pour 4.5 tau, settle 5.0, flow 1.5, at dt = 1e-3).
TOTAL_STEPS = 11000

#: Result fields that describe the machine's work (times, threads), not the results.
WALL_KEYS = ("wall_s", "cpu_s", "thread_s", "threads")

Runner = Callable[..., subprocess.CompletedProcess[str]]


#: Runs ``hopperflow run`` (``hopperflow.cli.main``) after ``{inject}``, with every simulation
#: really using the threads asked for (the engine runs systems under 4000 grains per thread on
#: one thread unless told otherwise, and the micro hopper has 100 grains).
RUNNER = """
import os, signal, sys
import hopperflow.protocol.run as _protocol
_build = _protocol.build_simulation
def _all_threads(*a, **k):
    sim = _build(*a, **k)
    sim.set_tuning(min_grains_per_thread=0)
    return sim
_protocol.build_simulation = _all_threads
{inject}
from hopperflow.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _cmd(scenario: Path, out: Path, *extra: str, code: str = "") -> list[str]:
    args = ["run", str(scenario), "--out", str(out), "--no-bar", *extra]
    return [sys.executable, "-c", RUNNER.format(inject=code), *args]


def run_cli(
    scenario: Path, out: Path, *extra: str, code: str = "", timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        _cmd(scenario, out, *extra, code=code), capture_output=True, text=True, timeout=timeout
    )


def start_cli(scenario: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        _cmd(scenario, out, *extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def newest_step(out: Path) -> int:
    files = CheckpointSeries(out / "checkpoints").files()
    return int(files[-1].name.split("-")[-1].split(".")[0]) if files else -1


def wait_for_step(proc: subprocess.Popen[str], out: Path, step: int, timeout: float = 60) -> None:
    t0 = time.monotonic()
    while newest_step(out) < step:
        assert proc.poll() is None, f"the run ended (status {proc.returncode}) before step {step}"
        assert time.monotonic() - t0 < timeout, f"no checkpoint at step >= {step} after {timeout} s"
        time.sleep(0.005)


def _drop_wall(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_wall(v) for k, v in d.items() if k not in WALL_KEYS}
    if isinstance(d, list):
        return [_drop_wall(v) for v in d]
    return d


def final_state(out: Path) -> dict[str, Any]:
    """What a finished run leaves: its last checkpoint (grains, contacts, protocol counters
    and arrays), flow.csv and result.json (wall-clock times left out)."""
    ck = load(CheckpointSeries(out / "checkpoints").files()[-1])
    state = _drop_wall(dict(ck.protocol["state"]))
    state.pop("last_ckpt_time", None)  # the checkpoint schedule moves after a Ctrl-C
    return {
        "snapshot": ck.snapshot,
        "state": state,
        "arrays": ck.arrays,
        "flow.csv": (out / "flow.csv").read_bytes(),
        "result": _drop_wall(json.loads((out / "result.json").read_text())),
    }


def _bitwise(a: Any, b: Any) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_same_run(ref: Path, out: Path) -> None:
    a, b = final_state(ref), final_state(out)
    assert a["state"]["phase"] == "done" and b["state"]["phase"] == "done"
    assert sorted(a["snapshot"]) == sorted(b["snapshot"])
    diff = [k for k in a["snapshot"] if not _bitwise(a["snapshot"][k], b["snapshot"][k])]
    assert not diff, f"snapshot entries differ: {diff}"
    assert a["snapshot"]["step"] == TOTAL_STEPS
    diff = [k for k in a["arrays"] if not _bitwise(a["arrays"][k], b["arrays"][k])]
    assert not diff and sorted(a["arrays"]) == sorted(b["arrays"]), f"protocol arrays differ: {diff}"
    assert a["state"] == b["state"]
    assert a["flow.csv"] == b["flow.csv"]
    assert a["result"] == b["result"]


def assert_sound_checkpoints(out: Path, at_least: int = 1, torn_ok: bool = False) -> list[Path]:
    """Every checkpoint loads (checksum verified); no temporary file is left, unless a kill
    during a write may have left one (``torn_ok``): never taken for a checkpoint."""
    files = CheckpointSeries(out / "checkpoints").files()
    assert len(files) >= at_least, files
    for p in files:
        load(p)  # raises CheckpointError if not sound
    leftovers = [q.name for q in (out / "checkpoints").iterdir() if ".tmp-" in q.name]
    assert len(leftovers) <= (1 if torn_ok else 0), leftovers
    return files


def one_error_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("scenario") / "micro.toml"
    p.write_text(MICRO)
    return p


@pytest.fixture(scope="module")
def reference(scenario: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted run, on one thread."""
    out = tmp_path_factory.mktemp("ref") / "out"
    r = run_cli(scenario, out, "--threads", "1")
    assert r.returncode == 0, r.stderr
    return out


def test_one_and_two_threads_are_bitwise_identical(scenario: Path, reference: Path, tmp_path: Path) -> None:
    r = run_cli(scenario, tmp_path / "t2", "--threads", "2")
    assert r.returncode == 0, r.stderr
    assert_same_run(reference, tmp_path / "t2")


@pytest.mark.parametrize("trial", [0, 1])
def test_sigkill_at_a_random_step_then_resume(
    scenario: Path, reference: Path, tmp_path: Path, trial: int
) -> None:
    rng = np.random.default_rng(1000 + trial)
    after = int(rng.integers(1000, TOTAL_STEPS - 5000))  # pour or settle
    delay = float(rng.uniform(0.0, 0.05))  # then a few hundred steps more: between checkpoints
    out = tmp_path / "out"
    proc = start_cli(scenario, out, "--threads", "2")
    wait_for_step(proc, out, after)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL, f"the run was not killed (status {proc.returncode})"
    killed_at = newest_step(out)
    assert killed_at < TOTAL_STEPS
    assert_sound_checkpoints(out, torn_ok=True)
    r = run_cli(scenario, out, "--resume", "--threads", "1")
    assert r.returncode == 0, r.stderr
    assert f"from step {killed_at}" in r.stderr
    assert_sound_checkpoints(out)
    assert_same_run(reference, out)


KILL_MID_WRITE = """
import hopperflow.checkpoint as ck
real, calls = ck._write_h5, [0]
def write(tmp, *a, **k):
    calls[0] += 1
    if calls[0] == 4:  # half a file on disk, then the power goes
        real(tmp, *a, **k)
        data = tmp.read_bytes()
        tmp.write_bytes(data[: len(data) // 2])
        os.kill(os.getpid(), signal.SIGKILL)
    return real(tmp, *a, **k)
ck._write_h5 = write
"""


def test_sigkill_while_writing_a_checkpoint(scenario: Path, reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = run_cli(scenario, out, code=KILL_MID_WRITE)
    assert r.returncode == -signal.SIGKILL, r.stderr
    names = sorted(q.name for q in (out / "checkpoints").iterdir())
    torn = [n for n in names if ".tmp-" in n]
    assert len(torn) == 1 and len(names) == 4, names  # three checkpoints and the torn fourth
    assert len(CheckpointSeries(out / "checkpoints").files()) == 3
    r = run_cli(scenario, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert not (out / "checkpoints" / torn[0]).exists()  # removed: its writer is dead
    assert_sound_checkpoints(out)
    assert_same_run(reference, out)


def test_ctrl_c_checkpoints_and_exits_cleanly_then_corrupt_checkpoints_fall_back(
    scenario: Path, reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    proc = start_cli(scenario, out, "--threads", "2")
    wait_for_step(proc, out, 3000)  # during the pour: the random generator's state must resume too
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "stopped (Ctrl-C)" in err and "resume with:" in err, err
    files = assert_sound_checkpoints(out, at_least=3)
    stop = load(files[-1])
    assert str(files[-1]) in err and stop.protocol["state"]["phase"] != "done"
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)

    r = run_cli(scenario, out, "--resume", "--threads", "1")
    assert r.returncode == 0, r.stderr
    assert_same_run(reference, out)

    # the newest checkpoint truncated, the one before it with a changed array (checksum)
    ckdir = copy / "checkpoints"
    files = CheckpointSeries(ckdir).files()
    data = files[-1].read_bytes()
    files[-1].write_bytes(data[: len(data) // 3])
    with h5py.File(files[-2], "r+") as f:
        f["snapshot/v"][0, 0] += 1e-15
    r = run_cli(scenario, copy, "--resume")
    assert r.returncode == 0, r.stderr
    assert f"{files[-1]} cannot be read" in r.stderr and "truncated" in r.stderr, r.stderr
    assert f"{files[-2]} fails its SHA-256 checksum" in r.stderr, r.stderr
    assert f"falling back to the previous checkpoint {files[-3].name}" in r.stderr, r.stderr
    assert_same_run(reference, copy)


ENOSPC_MID_WRITE = """
import errno
import hopperflow.checkpoint as ck
real, calls = ck._write_h5, [0]
def write(tmp, *a, **k):
    calls[0] += 1
    if calls[0] == int(os.environ["FAIL_AT"]):
        real(tmp, *a, **k)
        data = tmp.read_bytes()
        tmp.write_bytes(data[: len(data) // 2])
        code = getattr(errno, os.environ["ERRNO"])
        raise OSError(code, os.strerror(code), str(tmp))
    return real(tmp, *a, **k)
ck._write_h5 = write
"""


@pytest.mark.parametrize(
    ("name", "words"), [("ENOSPC", "No space left on device"), ("EACCES", "Permission denied")]
)
def test_checkpoint_write_failure_stops_cleanly(
    scenario: Path, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, words: str
) -> None:
    out = tmp_path / "out"
    monkeypatch.setenv("FAIL_AT", "5")
    monkeypatch.setenv("ERRNO", name)
    r = run_cli(scenario, out, code=ENOSPC_MID_WRITE)
    assert r.returncode == 1, r.stderr  # a file-system error
    line = one_error_line(r.stderr)
    assert f"cannot write or read {out / 'checkpoints' / 'checkpoint-'}" in line and words in line, line
    assert "checkpoints already written are intact" in line
    files = assert_sound_checkpoints(out, at_least=4)
    assert len(files) == 4  # the fifth never replaced anything and left no temporary
    if name == "ENOSPC":
        r = run_cli(scenario, out, "--resume")
        assert r.returncode == 0, r.stderr
        assert_same_run(reference, out)


def _mount_small_tmpfs(where: Path, size: str) -> bool:
    where.mkdir(parents=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True
    )
    return r.returncode == 0


def test_really_full_disk(scenario: Path, reference: Path, tmp_path: Path) -> None:
    """A 300 KiB tmpfs fills during the pour (timeseries.h5 takes ~120 KB, each checkpoint ~50 KB)."""
    small = tmp_path / "small"
    if not _mount_small_tmpfs(small, "300k"):
        pytest.skip("cannot mount a small tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        r = run_cli(scenario, small / "out")
        assert r.returncode == 1, r.stderr
        line = one_error_line(r.stderr)
        assert "No space left on device" in line and "checkpoints already written are intact" in line, line
        assert_sound_checkpoints(small / "out")
        shutil.copytree(small / "out", tmp_path / "out")
    finally:
        subprocess.run(["umount", str(small)], check=False)
    r = run_cli(scenario, tmp_path / "out", "--resume")
    assert r.returncode == 0, r.stderr
    assert_same_run(reference, tmp_path / "out")


def test_full_disk_for_the_flow_log(scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = run_cli(scenario, out, "--stop-at", "10.0")  # just after the opening (9.5 tau)
    assert r.returncode == 130, r.stderr
    before = [p.read_bytes() for p in assert_sound_checkpoints(out)]
    (out / "flow.csv").unlink()
    (out / "flow.csv").symlink_to("/dev/full")  # every write fails with ENOSPC
    r = run_cli(scenario, out, "--resume")
    files = assert_sound_checkpoints(out)
    assert [p.read_bytes() for p in files[: len(before)]] == before
    assert r.returncode == 1, r.stderr
    line = one_error_line(r.stderr)
    assert "No space left on device" in line and "checkpoints already written are intact" in line, line
    # The OSError from the file's close names no file: the writer gives it the name.
    assert f"{out / 'flow.csv'}:" in line, line


def test_naming_gives_an_unnamed_oserror_its_file(tmp_path: Path) -> None:
    from hopperflow.errors import naming

    target = tmp_path / "log.csv"
    target.symlink_to("/dev/full")
    with pytest.raises(OSError) as info, naming(target):
        with open(target, "a") as f:
            f.write("a row\n")  # buffered: ENOSPC comes at the close, with no file name
    e = info.value
    assert e.errno == errno.ENOSPC and e.filename == str(target), e
    # an error that names its file keeps its own name, and other errors pass as they are
    with pytest.raises(FileNotFoundError) as nf, naming(target):
        open(tmp_path / "missing" / "x", "w")
    assert nf.value.filename == str(tmp_path / "missing" / "x")
    with pytest.raises(ValueError, match="not an OSError"), naming(target):
        raise ValueError("not an OSError")


def test_output_folder_that_cannot_be_made(scenario: Path, tmp_path: Path) -> None:
    (tmp_path / "a_file").write_text("not a folder\n")
    r = run_cli(scenario, tmp_path / "a_file" / "out")
    assert r.returncode == 1, r.stderr
    line = one_error_line(r.stderr)
    assert "a_file" in line and "Not a directory" in line, line


def test_checkpoint_save_reports_a_real_enospc(tmp_path: Path) -> None:
    """The temporary file is a link to /dev/full: HDF5 gets ENOSPC from the kernel."""
    from hopperflow.checkpoint import CheckpointWriteError, save

    target = tmp_path / "c.h5"
    good = save(target, {"x": np.arange(3.0), "step": 1}, "name = 'a'\n")
    before = good.read_bytes()
    tmp = target.parent / f".{target.name}.tmp-{os.getpid()}"
    tmp.symlink_to("/dev/full")
    with pytest.raises(CheckpointWriteError) as info:
        save(target, {"x": np.zeros(100_000), "step": 2}, "name = 'b'\n")
    e = info.value
    assert isinstance(e, OSError) and e.errno == errno.ENOSPC and e.filename == str(target)
    assert "No space left on device" in str(e) and "\n" not in str(e), str(e)
    assert target.read_bytes() == before and not tmp.exists() and not tmp.is_symlink()
    assert load(target).snapshot["step"] == 1
