"""Run folders read back as arrays."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hopperflow.analysis.uncertainty import FloatArray


def _read_csv(path: Path) -> dict[str, FloatArray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    head, body = rows[0], rows[1:]
    cols: dict[str, FloatArray] = {}
    for j, name in enumerate(head):
        vals = []
        for r in body:
            try:
                vals.append(float(r[j]))
            except (ValueError, IndexError):
                vals.append(math.nan)
        cols[name] = np.asarray(vals, dtype=np.float64)
    return cols


def load_run(folder: str | Path, names: Sequence[str] | None = None) -> dict[str, Any]:
    """Everything measured in a run folder: ``flow`` (the columns of ``flow.csv``),
    ``result`` (``result.json``), and one dict of arrays per ``measure/<name>.npz`` written by
    :mod:`hopperflow.measure` (``forces``, ``impulses``, ``collisions``, ``intervals``,
    ``profile``, ``tracers``; only those asked for with ``names``)."""
    p = Path(folder)
    out: dict[str, Any] = {}
    if (p / "flow.csv").exists():
        out["flow"] = _read_csv(p / "flow.csv")
    if (p / "result.json").exists():
        out["result"] = json.loads((p / "result.json").read_text())
    mdir = p / "measure"
    if mdir.is_dir():
        for f in sorted(mdir.glob("*.npz")):
            if names is not None and f.stem not in names:
                continue
            with np.load(f, allow_pickle=False) as z:
                out[f.stem] = {k: z[k] for k in z.files}
    return out
