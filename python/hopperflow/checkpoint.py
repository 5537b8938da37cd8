"""Checkpoints: the full state of a run in one HDF5 file, checksummed, written atomically.

A checkpoint holds

- ``/snapshot``: every entry of ``Simulation.snapshot()`` (grains, the positions of the last
  neighbor build, the contact records with their tangential history, the wall ids), so that a
  restored run continues bitwise;
- ``/protocol``: the protocol's phase and counters as JSON (attribute ``state``) and its arrays
  (datasets), e.g. the unwrapped heights at the opening that the aperture count starts from;
- the scenario as run (attribute ``scenario``, TOML text) and the hopperflow version;
- attribute ``sha256``: a SHA-256 checksum over every array (name, dtype, shape and bytes, in
  sorted order) and the two texts.

Files are written to a temporary file in the target folder, flushed and fsync'ed, then moved
over the target with :func:`os.replace` (and the folder fsync'ed), so that a crash leaves either
the old file or the new one, never a torn one. The temporary file is read back and its
checksum verified before it replaces anything. A write that fails (a full disk, a folder that
cannot be written, an HDF5 error) raises one :class:`CheckpointWriteError` (an ``OSError``) naming
the file and the cause (``errno`` set when the system gave one), removes its temporary file and leaves every
existing checkpoint as it was. :class:`CheckpointSeries` names files by step and keeps the last
K (older ones are deleted only after the new one is verified), removes temporaries left by
processes that were killed mid-write, and :meth:`CheckpointSeries.latest` verifies the newest
and falls back to the previous one (with a message naming both) when it is corrupt or truncated.

HDF5 through ``h5py``.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hopperflow.scenario import hopperflow_version

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "Checkpoint",
    "CheckpointError",
    "CheckpointSeries",
    "CheckpointWriteError",
    "load",
    "load_any",
    "save",
]

FORMAT = "hopperflow-checkpoint"
FORMAT_VERSION = 1


def _base_error() -> type[Exception]:
    try:
        from hopperflow._core import HopperflowError
    except ImportError:
        return RuntimeError
    return HopperflowError


class CheckpointError(_base_error()):  # type: ignore[misc]
    """A checkpoint file is missing, unreadable, truncated, of another format, or fails its
    checksum (a :class:`hopperflow.HopperflowError`). Writing failures are
    :class:`CheckpointWriteError`."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written: a full disk, no permission, a folder that cannot be
    made, an HDF5 error, or a file that did not read back as written. An ``OSError`` (so that
    the command line reports it as the file-system problem it is, exit status 1) with
    ``errno`` (None when the system gave none), ``strerror`` and ``filename`` (the checkpoint)
    set; ``str()`` is the whole sentence. Nothing else was changed: the checkpoints written
    before are untouched and no temporary file is left."""

    def __init__(self, num: int | None, strerror: str, filename: Path, message: str) -> None:
        super().__init__(num, strerror, str(filename))
        self.message = message

    def __str__(self) -> str:
        return self.message


def _write_error(what: str, target: Path, e: BaseException, snap_bytes: int = 0) -> CheckpointWriteError:
    text, num = _cause(e)
    if num is None and snap_bytes and _nearly_full(target.parent, snap_bytes):
        text, num = f"{os.strerror(errno.ENOSPC)} (ENOSPC, found from the free space; {text})", errno.ENOSPC
    strerror = os.strerror(num) if num is not None else text
    if num == errno.ENOSPC:
        strerror += " (the disk is full: free space, or lower output.checkpoint_keep)"
    return CheckpointWriteError(
        num,
        strerror,
        target,
        f"cannot {what} {target}: {text}; the run stops here, and the checkpoints written before are untouched",
    )


def _h5py() -> Any:
    try:
        import h5py  # type: ignore[import-untyped]
    except ImportError as e:  # pragma: no cover - depends on the install
        raise CheckpointError("checkpoints need the h5py package (pip install h5py)") from e
    return h5py


@dataclass
class Checkpoint:
    """The content of one checkpoint file."""

    snapshot: dict[str, Any]
    """``Simulation.snapshot()`` as saved (numpy arrays; 0-d entries as Python scalars)."""
    scenario_toml: str
    """The scenario as run (``Scenario.to_toml()``)."""
    protocol: dict[str, Any] = field(default_factory=dict)
    """Protocol phase and counters (JSON-able)."""
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    """Protocol arrays."""
    version: str = ""
    """The hopperflow version that wrote it."""
    path: Path | None = None


def _digest(snapshot: Mapping[str, Any], arrays: Mapping[str, Any], texts: list[str]) -> str:
    h = hashlib.sha256()
    for group, items in (("snapshot", snapshot), ("protocol", arrays)):
        for key in sorted(items):
            a = np.ascontiguousarray(np.asarray(items[key]))
            h.update(f"{group}/{key}|{a.dtype.str}|{a.shape}|".encode())
            h.update(a.tobytes())
    for t in texts:
        h.update(b"|text|")
        h.update(t.encode())
    return h.hexdigest()


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - platform without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _cause(e: BaseException) -> tuple[str, int | None]:
    """A short one-line text for an exception from the file system or h5py, and its errno if
    any (looked for along the chain: h5py often reports a failed write as a later error)."""
    detail = " ".join(f"{type(e).__name__}: {e}".split())
    detail = detail if len(detail) <= 140 else detail[:137] + "..."
    err: BaseException | None = e
    while err is not None:
        num = getattr(err, "errno", None)
        if isinstance(num, int) and num > 0:
            return f"{os.strerror(num)} ({errno_name(num)}; {detail})", num
        err = err.__cause__ or err.__context__
    return detail, None


def _nearly_full(folder: Path, need: int) -> bool:
    """Whether the file system of ``folder`` has less than ``need`` bytes (+ 64 KiB) free."""
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):  # pragma: no cover - no statvfs
        return False
    return st.f_bavail * st.f_frsize < need + (64 << 10)


def errno_name(num: int) -> str:
    """``errno.ENOSPC`` -> ``"ENOSPC"`` (the number itself when it has no name)."""
    return errno.errorcode.get(num, str(num))


def _tmp_name(target: Path) -> Path:
    return target.parent / f".{target.name}.tmp-{os.getpid()}"


_TMP = re.compile(r"^\.(?P<name>.+\.h5)\.tmp-(?P<pid>\d+)$")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def _write_h5(
    tmp: Path,
    snap: Mapping[str, np.ndarray],
    arrays: Mapping[str, np.ndarray],
    scenario_toml: str,
    state_json: str,
    digest: str,
) -> None:
    h5py = _h5py()
    # The file is made in memory and written with one plain write: a full disk or another
    # write error is then one OSError here, not HDF5's errors while it frees a half-written
    # file.
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["hopperflow_version"] = hopperflow_version()
        f.attrs["scenario"] = scenario_toml
        f.attrs["sha256"] = digest
        gs = f.create_group("snapshot")
        for k, a in snap.items():
            gs.create_dataset(k, data=a)
        gp = f.create_group("protocol")
        gp.attrs["state"] = state_json
        for k, a in arrays.items():
            gp.create_dataset(k, data=a)
    with open(tmp, "wb") as fh:
        fh.write(image.getbuffer())
        fh.flush()
        os.fsync(fh.fileno())


def save(
    path: str | Path,
    snapshot: Mapping[str, Any],
    scenario_toml: str,
    protocol: Mapping[str, Any] | None = None,
    arrays: Mapping[str, Any] | None = None,
    *,
    verify: bool = True,
) -> Path:
    """Write a checkpoint atomically; returns its path.

    The file is written to a temporary file beside ``path``, fsync'ed, read back and verified
    (with ``verify``), then moved over ``path``. Raises :class:`CheckpointWriteError` (an
    ``OSError`` naming the file and the cause, ``errno`` set) if any of that fails; ``path``, if
    it existed, is then unchanged and no temporary file is left behind."""
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _write_error("create the checkpoint folder for", target, e) from e
    protocol = dict(protocol or {})
    arrays = {k: np.asarray(v) for k, v in (arrays or {}).items()}
    snap = {k: np.asarray(v) for k, v in snapshot.items()}
    state_json = json.dumps(protocol, sort_keys=True)
    digest = _digest(snap, arrays, [scenario_toml, state_json])
    tmp = _tmp_name(target)
    done = False
    try:
        try:
            _write_h5(tmp, snap, arrays, scenario_toml, state_json, digest)
        except Exception as e:
            raise _write_error("write checkpoint", target, e, sum(a.nbytes for a in snap.values())) from e
        if verify:
            try:
                load(tmp)
            except CheckpointError as e:
                err = OSError(errno.EIO, f"it did not read back as written ({e})")
                raise _write_error("verify checkpoint", target, err) from e
        try:
            os.replace(tmp, target)
        except OSError as e:
            raise _write_error("move into place checkpoint", target, e) from e
        done = True
        _fsync_dir(target.parent)
    finally:
        if not done:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:  # the folder went away or cannot be written: nothing more to do
                pass
    return target


def load(path: str | Path) -> Checkpoint:
    """Read and verify one checkpoint; raises :class:`CheckpointError` if it is not sound."""
    h5py = _h5py()
    p = Path(path)
    if not p.is_file():
        what = "is not a file" if p.exists() else "does not exist"
        raise CheckpointError(f"checkpoint {p} {what}")
    try:
        with h5py.File(p, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CheckpointError(f"{p} is not a hopperflow checkpoint")
            fv = int(f.attrs.get("format_version", -1))
            if fv != FORMAT_VERSION:
                raise CheckpointError(
                    f"{p}: checkpoint format version {fv}, this hopperflow reads {FORMAT_VERSION}"
                )
            scenario_toml = str(f.attrs["scenario"])
            digest = str(f.attrs["sha256"])
            version = str(f.attrs.get("hopperflow_version", ""))
            snap = {k: f["snapshot"][k][()] for k in f["snapshot"]}
            state_json = str(f["protocol"].attrs["state"])
            arrays = {k: f["protocol"][k][()] for k in f["protocol"]}
    except CheckpointError:
        raise
    except Exception as e:  # h5py raises many kinds on a damaged file
        raise CheckpointError(
            f"checkpoint {p} cannot be read ({type(e).__name__}: {e}); it may be truncated"
        ) from e
    if _digest(snap, arrays, [scenario_toml, state_json]) != digest:
        raise CheckpointError(f"checkpoint {p} fails its SHA-256 checksum: the file is corrupt")
    try:
        protocol = json.loads(state_json)
    except ValueError as e:
        raise CheckpointError(f"checkpoint {p}: its protocol state is not valid JSON ({e})") from e
    snapshot: dict[str, Any] = {}
    for k, a in snap.items():
        arr = np.asarray(a)
        snapshot[k] = arr.item() if arr.ndim == 0 else arr
    return Checkpoint(
        snapshot=snapshot,
        scenario_toml=scenario_toml,
        protocol=protocol,
        arrays={k: np.asarray(v) for k, v in arrays.items()},
        version=version,
        path=p,
    )


_NAME = re.compile(r"^(?P<prefix>.+)-(?P<step>\d{12})\.h5$")


class CheckpointSeries:
    """Numbered checkpoints ``<prefix>-<step>.h5`` in one folder, the last ``keep`` kept."""

    def __init__(
        self,
        folder: str | Path,
        *,
        keep: int = 3,
        prefix: str = "checkpoint",
        on_message: Callable[[str], None] | None = None,
    ) -> None:
        if keep < 1:
            raise ValueError("keep must be >= 1")
        self.folder = Path(folder)
        self.keep = keep
        self.prefix = prefix
        self.on_message = on_message

    def _say(self, msg: str) -> None:
        if self.on_message is not None:
            self.on_message(msg)
        else:
            warnings.warn(msg, RuntimeWarning, stacklevel=3)

    def files(self) -> list[Path]:
        """Existing checkpoints of this series, oldest first."""
        if not self.folder.is_dir():
            return []
        found = []
        for p in self.folder.iterdir():
            m = _NAME.match(p.name)
            if m and m.group("prefix") == self.prefix:
                found.append((int(m.group("step")), p))
        return [p for _, p in sorted(found)]

    def path_for(self, step: int) -> Path:
        return self.folder / f"{self.prefix}-{step:012d}.h5"

    def write(
        self,
        snapshot: Mapping[str, Any],
        scenario_toml: str,
        protocol: Mapping[str, Any] | None = None,
        arrays: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write the checkpoint of ``snapshot['step']`` and delete the ones beyond ``keep``."""
        step = int(np.asarray(snapshot["step"]))
        self.remove_stale_temporaries()
        p = save(self.path_for(step), snapshot, scenario_toml, protocol, arrays)
        # Older ones go only now that the new one is written and verified.
        for old in self.files()[: -self.keep]:
            try:
                old.unlink()
            except OSError:  # pragma: no cover
                pass
        return p

    def remove_stale_temporaries(self) -> list[Path]:
        """Delete the temporary files of this series left by processes that died while writing
        (killed mid-write); returns them. Temporaries of live processes are left alone."""
        if not self.folder.is_dir():
            return []
        removed = []
        for q in self.folder.iterdir():
            m = _TMP.match(q.name)
            if not m or not (n := _NAME.match(m.group("name"))) or n.group("prefix") != self.prefix:
                continue
            if _pid_alive(int(m.group("pid"))):
                continue
            try:
                q.unlink()
                removed.append(q)
            except OSError:  # pragma: no cover - raced with another cleaner
                pass
        return removed

    def latest(self) -> Checkpoint:
        """The newest sound checkpoint; a corrupt or truncated one is reported and skipped."""
        files = self.files()
        if not files:
            raise CheckpointError(f"no checkpoint {self.prefix}-*.h5 in {self.folder}")
        errors = []
        newest_first = list(reversed(files))
        for k, p in enumerate(newest_first):
            try:
                return load(p)
            except CheckpointError as e:
                errors.append(str(e))
                nxt = newest_first[k + 1].name if k + 1 < len(newest_first) else None
                tail = f" {nxt}" if nxt is not None else " (there is none)"
                self._say(f"{e}; falling back to the previous checkpoint{tail}")
        raise CheckpointError("no sound checkpoint: " + "; ".join(errors))


def load_any(path: str | Path, *, on_message: Callable[[str], None] | None = None) -> Checkpoint:
    """A checkpoint file, or the newest sound checkpoint of a folder (any prefix)."""
    p = Path(path)
    if p.is_dir():
        prefixes = sorted({m.group("prefix") for q in p.iterdir() if (m := _NAME.match(q.name))})
        if not prefixes:
            raise CheckpointError(f"no checkpoint in {p}")
        best: Checkpoint | None = None
        for prefix in prefixes:
            try:
                c = CheckpointSeries(p, prefix=prefix, on_message=on_message).latest()
            except CheckpointError:
                continue
            if best is None or int(c.snapshot["step"]) > int(best.snapshot["step"]):
                best = c
        if best is None:
            raise CheckpointError(f"no sound checkpoint in {p}")
        return best
    return load(p)
