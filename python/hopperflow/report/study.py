"""What the report's sections share: the runs of a study read back, their measurements, and
the helpers that write the data files."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hopperflow import analysis as an
from hopperflow import plots
from hopperflow.measure import WINDOWED

THRESHOLD = 0.5
"""f (or i) below this counts as small."""
BEVERLOO_MAX_RATIO = 0.6
"""Apertures up to this fraction of the cylinder radius enter the Beverloo fit."""
BINS = np.linspace(0.0, 6.0, 61)
"""Bins of P(f) and P(i) (0.1 wide)."""

FloatArray = NDArray[np.float64]



@dataclass
class Finding:
    name: str
    paper: str
    found: str
    verdict: str
    """"reproduced", "partly", "not reproduced", "not measured" or "beyond the paper"."""


@dataclass
class RunData:
    key: str
    group: str
    springs: str
    r_f: float
    record: dict[str, Any]
    folder: Path
    data: dict[str, Any] = field(default_factory=dict)
    packing: str = ""
    """The starting packing (one of ``Plan.packings``; "" for the study's own)."""

    @property
    def record_only(self) -> bool:
        """Known by its published record only (``reproduce.import_records``): no measurements."""
        return (self.folder / "record-only.json").exists()

    @property
    def packing_name(self) -> str:
        return self.packing or "the study's packing"

    @property
    def flow(self) -> dict[str, Any]:
        fl: dict[str, Any] = self.record.get("flow", {})
        return fl

    def window(self) -> tuple[float, float] | None:
        """Measurement window, times since the opening [tau]."""
        for name in WINDOWED:
            d = self.data.get(name)
            if d is not None and float(d["window_start_step"]) >= 0:
                t0 = float(d["window_start_time"] - d["open_time"])
                t1 = float(d["window_end_time"] - d["open_time"])
                return t0, t1
        if self.record_only and self.record.get("window") is not None:
            t0, t1 = self.record["window"]
            return float(t0), float(t1)
        return None


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])
    return path


def _fmt(v: float, e: float | None = None, digits: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if e is None or not math.isfinite(e):
        return f"{v:.{digits}g}"
    return f"{v:.{digits}g} ± {e:.2g}"


def tracer_folder(out: Path, plan: Any) -> Path:
    """The run whose tracers the report shows: the tracers' own flow (``stiff/tracers-r_f-<r>``)
    once it is done, else the sweep's run at ``plan.tracer_r_f``."""
    own = out / "stiff" / f"tracers-r_f-{plan.tracer_r_f:g}"
    if (own / "done.json").exists() and (own / "measure" / "tracers.npz").exists():
        return own
    return out / "stiff" / f"r_f-{plan.tracer_r_f:g}"


def _load_runs(out: Path, plan: Any) -> list[RunData]:
    runs = []
    for spec in plan.runs():
        folder = out / spec.key
        done = folder / "done.json"
        if not done.exists():
            continue
        rd = RunData(spec.key, spec.group, spec.springs, spec.r_f, json.loads(done.read_text()), folder, packing=spec.packing)
        rd.data = an.load_run(folder)
        for name in list(rd.data):  # measurements whose window never began hold no data
            d = rd.data[name]
            if isinstance(d, dict) and "chunk_step" in d and np.asarray(d["chunk_step"]).size == 0:
                del rd.data[name]
        runs.append(rd)
    return runs


def _forces(rd: RunData) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """(F > 0, frame index, frame time since the opening) of a run's funnel contacts."""
    d = rd.data.get("forces")
    if d is None or d["fnorm"].size == 0:
        return None
    F = d["fnorm"].astype(np.float64)
    keep = F > 0
    t = d["frame_time"] - float(d["open_time"])
    return F[keep], d["frame"][keep].astype(np.float64), t[keep]


def _impulses(rd: RunData) -> FloatArray | None:
    d = rd.data.get("impulses")
    if d is None or d["impulse"].size == 0:
        return None
    sel = ~d["is_wall"].astype(bool)
    out: FloatArray = d["impulse"][sel].astype(np.float64)
    return out[out > 0]


def _impulse_lives(rd: RunData) -> tuple[FloatArray, float] | None:
    """The lives [tau] of the contacts of :func:`_impulses` (in its order), and the split
    between collisions and enduring contacts: twice the Hertz head-on collision time of two
    grains at unit speed, from the run's scenario."""
    d = rd.data.get("impulses")
    path = rd.folder / "scenario.toml"
    if d is None or d["impulse"].size == 0 or not path.exists():
        return None
    from hopperflow.scenario import Scenario, hertz_contact_time

    sc = Scenario.loads(path.read_text())
    dv = sc.derived()
    r, m = 0.5 * sc.grains.diameter, 1.0
    split = 2.0 * hertz_contact_time(dv.K_n, r, r, m, m, 1.0)
    sel = ~d["is_wall"].astype(bool)
    sel &= d["impulse"] > 0
    life: FloatArray = (d["end_step"][sel] - d["start_step"][sel]).astype(np.float64) * sc.numerics.dt
    return life, split


def _curve(dist: an.Distribution) -> plots.Curve:
    return dist.x, dist.p, dist.err


def _dist_rows(label: str, value: float, dist: an.Distribution) -> list[list[Any]]:
    return [[label, value, float(x), float(p), float(e), int(c)] for x, p, e, c in zip(dist.x, dist.p, dist.err, dist.count, strict=True)]


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)



@dataclass
class ForceResults:
    """What the P(f) section found, for the sections after it: P(f) and the weight at small f
    per aperture for each springs, and the slope of that weight against r_f (stiff)."""

    st_pf: dict[float, an.Distribution]
    st_small: list[tuple[float, float, float]]
    so_pf: dict[float, an.Distribution]
    so_small: list[tuple[float, float, float]]
    slope_st: tuple[float, float]


@dataclass
class Study:
    """What every section of the report reads (the study's folders and runs by group) and
    writes (its findings and the numbers of ``data/summary.json``)."""

    outp: Path
    plan: Any
    figs: Path
    data: Path
    runs: list[RunData]
    by_key: dict[str, RunData]
    sweep: list[RunData]
    soft: list[RunData]
    jams: list[RunData]
    poured: RunData | None
    summary: dict[str, Any]
    findings: list[Finding]
    sc: Any
    z_f: float
    radius: float
    height: float
    pf: ForceResults | None = None


def load_study(out: str | Path, plan: Any) -> Study:
    """The runs of the study in ``out``, sorted into their groups."""
    outp = Path(out)
    runs = _load_runs(outp, plan)
    sc = plan.scenario("stiff")
    return Study(
        outp=outp,
        plan=plan,
        figs=outp / "figures",
        data=outp / "data",
        runs=runs,
        by_key={r.key: r for r in runs},
        sweep=sorted((r for r in runs if r.group == "sweep"), key=lambda r: r.r_f),
        soft=sorted((r for r in runs if r.group == "soft"), key=lambda r: r.r_f),
        jams=[r for r in runs if r.group == "jam"],
        poured=next((r for r in runs if r.group == "poured"), None),
        summary={"runs": {r.key: r.record.get("flow", {}) for r in runs}},
        findings=[],
        sc=sc,
        z_f=sc.geometry.z_f,
        radius=sc.geometry.radius,
        height=sc.geometry.height,
    )
