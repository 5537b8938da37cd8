"""Clogging ensembles: many small hoppers side by side, one process per core, resumable.

:func:`run_ensemble` takes a :class:`hopperflow.clog.config.ClogScenario` and an output
folder and

1. writes ``scenario.toml`` (the clog scenario as run); a folder that holds one for another
   scenario is refused (a new ``--out``), one for the same scenario is resumed;
2. pours the ``clog.packings`` packings (``packings/packing-<k>.h5``, seed
   ``numerics.seed + k``) that are not there yet, in parallel;
3. runs the members (:mod:`hopperflow.clog.member`): every aperture of ``clog.apertures``
   opens every packing, each member running until its share of ``clog.clogs``
   (ceil(clogs / packings) clogs), and so does each of ``clog.vibrated_apertures`` with the
   "vibrate" restart (the vibration case); each member's record goes to
   ``members/r_f-<r>/packing-<k>.json`` (``members/vibrate/r_f-<r>/...`` for the vibrated ones), written atomically (a temporary file renamed) when the
   member ends, so an interrupted ensemble loses only the members then running, and a resumed
   one skips the finished members (each is deterministic from its packing and seed, so
   rerunning one gives the same record);
4. gathers every avalanche into ``avalanches.csv`` and the members into ``members.csv``.

Members run in worker processes (``multiprocessing``, spawned; ``jobs`` of them, default the
cores), each on one engine thread; progress goes to a callback as lines of text.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from hopperflow.clog import config
from hopperflow.clog.member import MemberSpec, pour_packing, run_member
from hopperflow.scenario import ScenarioError

__all__ = ["AVALANCHE_COLUMNS", "EXTENT_FIELDS", "load_members", "plan", "run_ensemble", "write_tables"]

AVALANCHE_COLUMNS = (
    "r_f",
    "packing",
    "index",
    "first",
    "s",
    "clogged",
    "t_start",
    "t_first",
    "t_last",
    "t_detect",
    "flow_time",
    "vmax",
    "arch_found",
    "arch_n",
    "arch_n_wall",
    "arch_span",
    "arch_height",
    "arch_max_angle",
    "arch_covers",
    "arch_below_empty",
    "restart_grains",
    "restart_note",
    "wall_s",
    "restart_wall_s",
    "restart",
    "clog_duration",
    "clog_censored",
)


def plan(cs: config.ClogScenario) -> list[MemberSpec]:
    """Every member: each aperture with each packing, ceil(clogs / packings) clogs each; then
    the vibrated members, each of ``clog.vibrated_apertures`` with each packing,
    ceil(vibrated_clogs / packings) clogs each."""
    c = cs.clog
    per = math.ceil(c.clogs / c.packings)
    out = [MemberSpec(r, k, per) for r in c.apertures for k in range(c.packings)]
    if c.vibrated_apertures:
        per_v = math.ceil(c.vibrated_clogs / c.packings)
        out += [MemberSpec(r, k, per_v, "vibrate") for r in c.vibrated_apertures for k in range(c.packings)]
    return out


#: Fields that only say how many vibrated members there are: a started ensemble resumed with
#: other values keeps its members and runs (or leaves out) the vibrated ones.
EXTENT_FIELDS = ("vibrated_apertures", "vibrated_clogs")


def packing_path(out: Path, k: int) -> Path:
    return out / "packings" / f"packing-{k:03d}.h5"


def member_path(out: Path, spec: MemberSpec) -> Path:
    return out / "members" / f"{spec.key}.json"


def _atomic_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float) + "\n")
    os.replace(tmp, path)


def _pour_task(args: tuple[str, str, int, str]) -> dict[str, Any]:
    text, source, k, path = args
    cs = config.loads(text, source=Path(source) if source else None)
    return pour_packing(cs, k, Path(path))


def _member_task(args: tuple[str, str, MemberSpec, str]) -> dict[str, Any]:
    text, source, spec, out = args
    cs = config.loads(text, source=Path(source) if source else None)
    o = Path(out)
    try:
        rec = run_member(cs, spec, packing_path(o, spec.packing), snapshot_dir=o / "snapshots")
    except Exception as e:  # any failure: a picklable error that names the member
        raise RuntimeError(f"member {spec.key}: {type(e).__name__}: {e}") from None
    _atomic_json(member_path(o, spec), rec)
    return {k: v for k, v in rec.items() if k != "avalanches"}


def _check_folder(cs: config.ClogScenario, out: Path, resume: bool) -> None:
    stored = out / "scenario.toml"
    if stored.exists():
        old = config.load(stored)
        new_d, old_d = cs.to_dict(), old.to_dict()
        for d in (new_d, old_d):
            for k in EXTENT_FIELDS:
                d["clog"].pop(k, None)
        if old_d != new_d:
            diff = [
                f"{t}.{k}"
                for t in new_d
                if isinstance(new_d[t], dict)
                for k in new_d[t]
                if old_d.get(t, {}).get(k) != new_d[t][k]
            ]
            raise ScenarioError(
                "--out",
                str(out),
                f"holds a clog ensemble of another scenario (differs in {', '.join(diff) or 'name'}); "
                "choose another --out or remove it",
            )
        if not resume and any((out / "members").rglob("*.json")):
            raise ScenarioError(
                "--out", str(out), "holds finished members of this scenario: add --resume to go on"
            )


def run_ensemble(
    cs: config.ClogScenario,
    out: str | Path,
    *,
    jobs: int = 0,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or finish) the ensemble into ``out`` (module doc); returns a summary with costs."""
    o = Path(out)
    say = progress or (lambda _m: None)
    _check_folder(cs, o, resume)
    o.mkdir(parents=True, exist_ok=True)
    text = cs.to_toml()
    (o / "scenario.toml").write_text(text)
    source = str(cs.scenario.source or "")
    jobs = jobs or os.cpu_count() or 1
    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    todo_p = [k for k in range(cs.clog.packings) if not packing_path(o, k).exists()]
    pour_wall = 0.0
    if todo_p:
        say(
            f"pouring {len(todo_p)} packings of {cs.scenario.grains.n} grains on {min(jobs, len(todo_p))} processes"
        )
        with ctx.Pool(min(jobs, len(todo_p))) as pool:
            for r in pool.imap_unordered(
                _pour_task, [(text, source, k, str(packing_path(o, k))) for k in todo_p]
            ):
                pour_wall += r["wall_s"]
                say(
                    f"  packing {r['packing']}: {r['sim_time']:.0f} tau, {r['wall_s']:.1f} s"
                    + ("" if r["settled"] else " (not settled)")
                )
    specs = plan(cs)
    todo = [s for s in specs if not member_path(o, s).exists()]
    done = len(specs) - len(todo)
    if done:
        say(f"{done} of {len(specs)} members already done (skipped)")
    t1 = time.perf_counter()
    member_wall = 0.0
    if todo:
        n_proc = min(jobs, len(todo))
        n_vib = sum(1 for s in todo if s.restart)
        say(
            f"running {len(todo)} members ({len(cs.clog.apertures)} apertures x {cs.clog.packings} packings, "
            f"{specs[0].clogs} clogs each"
            + (f"; {n_vib} of them vibrated, at r_f = {cs.clog.vibrated_apertures}" if n_vib else "")
            + f") on {n_proc} processes"
        )
        with ctx.Pool(n_proc) as pool:
            for k, r in enumerate(
                pool.imap_unordered(_member_task, [(text, source, s, str(o)) for s in todo]), 1
            ):
                member_wall += r["wall_s"]
                el = time.perf_counter() - t1
                eta = el / k * (len(todo) - k)
                say(
                    f"  [{done + k}/{len(specs)}] r_f = {r['r_f']:g} packing {r['packing']}"
                    + (" (vibrated)" if r.get("vibrated") else "")
                    + f": {r['clogs']} clogs in "
                    f"{r['sim_time']:.0f} tau, {r['wall_s']:.0f} s"
                    + (" STUCK" if r["stuck"] else "")
                    + f"; ETA {eta / 60:.1f} min"
                )
    members = load_members(o)
    vibrated = load_members(o, vibrated=True)
    write_tables(o, members + vibrated)
    n_clogs = sum(m["clogs"] for m in members)
    return {
        "members": len(members) + len(vibrated),
        "clogs": n_clogs,
        "vibrated_clogs": sum(m["clogs"] for m in vibrated),
        "wall_s": time.perf_counter() - t0,
        "pour_cpu_s": pour_wall,
        "member_cpu_s": member_wall,
        "jobs": jobs,
    }


def load_members(out: str | Path, *, vibrated: bool = False) -> list[dict[str, Any]]:
    """Every finished member record of an ensemble folder (sorted by aperture and packing):
    the main ensemble's, or with ``vibrated`` those of ``clog.vibrated_apertures``."""
    pattern = "members/vibrate/*/*.json" if vibrated else "members/r_f-*/*.json"
    recs = [json.loads(p.read_text()) for p in sorted(Path(out).glob(pattern))]
    return sorted(recs, key=lambda r: (r["r_f"], r["packing"]))


def write_tables(out: str | Path, members: Iterable[dict[str, Any]]) -> None:
    """``avalanches.csv`` (one row per avalanche) and ``members.csv`` (one per member)."""
    o = Path(out)
    members = list(members)
    tmp = o / ".avalanches.csv.tmp"
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(AVALANCHE_COLUMNS)
        for m in members:
            for a in m["avalanches"]:
                w.writerow([m.get("restart", "") if k == "restart" else a.get(k, "") for k in AVALANCHE_COLUMNS])
    os.replace(tmp, o / "avalanches.csv")
    cols = (
        "r_f",
        "packing",
        "clogs",
        "jammed",
        "stuck",
        "truncated",
        "wall_s",
        "steps",
        "sim_time",
        "n_grains",
        "restart",
        "vibrated",
    )
    tmp = o / ".members.csv.tmp"
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for m in members:
            w.writerow([m.get(k, "") for k in cols])
    os.replace(tmp, o / "members.csv")
