"""Building the simulation of a scenario: the box, the hopper and plate walls, the packing's
cache key, and the aperture count's passages and tracer band."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from hopperflow.protocol.results import FloatArray, _core
from hopperflow.scenario import Scenario


def _box(sc: Scenario) -> tuple[list[float], list[float]]:
    g, gr = sc.geometry, sc.grains
    half = g.radius + 0.5 * gr.diameter * (1 + gr.polydispersity)  # the reference: R + 0.5 for d = 1
    return [-half, -half, 0.0], [half, half, g.height]


def build_simulation(
    sc: Scenario,
    ids: Any,
    x: Any,
    v: Any,
    omega: Any,
    radius: Any,
    mass: Any,
    *,
    threads: int | None = None,
) -> Any:
    """A ``hopperflow._core.Simulation`` of these grains in the scenario's box and law, no walls.

    The box is periodic in z over [0, height] (the aperture at z = 0), closed in x and y; its
    top reflects the grains thrown up through it unless ``geometry.top = "periodic"``.
    Under ``mpirun`` with :func:`hopperflow.mpi.enable`, split across the processes."""
    lo, hi = _box(sc)
    n = sc.numerics
    sim = _core().Simulation(
        np.asarray(ids, dtype=np.uint64),
        np.asarray(x, dtype=np.float64),
        np.asarray(v, dtype=np.float64),
        np.asarray(omega, dtype=np.float64),
        np.asarray(radius, dtype=np.float64),
        np.asarray(mass, dtype=np.float64),
        lo,
        hi,
        [False, False, True],
        **sc.engine_law(),
        dt=n.dt,
        skin=n.skin,
        gravity=[0.0, 0.0, -1.0],
        max_overlap=n.max_overlap,
        threads=n.threads if threads is None else threads,
        reflect_top=sc.geometry.top == "reflect",
    )
    # Under mpirun (hopperflow.mpi.enable): split across the processes.
    from hopperflow import mpi

    mpi.split(sim)
    return sim


def _hopper_op(sc: Scenario, r_f: float) -> dict[str, Any]:
    g = sc.geometry
    return {
        "op": "hopper",
        "radius": g.radius,
        "r_f": r_f,
        "z0": 0.0,
        "z_f": g.z_f,
        "z_top": g.height,
        "mu": sc.law.mu_wall,
        "curvature": sc.law.wall_curvature,
    }


def _plate_op(sc: Scenario) -> dict[str, Any]:
    return {"op": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "mu": sc.law.mu_wall}


def _apply_wall(sim: Any, op: dict[str, Any]) -> int | None:
    kind = op["op"]
    if kind == "hopper":
        return int(
            sim.add_hopper(
                op["radius"], op["r_f"], op["z0"], op["z_f"], op["z_top"], op["mu"], op["curvature"]
            )
        )
    if kind == "plane":
        return int(sim.add_plane(op["point"], op["normal"], op["mu"]))
    if kind == "remove":
        sim.remove_wall(op["id"])
        return None
    raise ValueError(f"unknown wall operation {kind!r}")


def packing_key(sc: Scenario) -> str:
    """A short hash of everything that shapes the settled packing (all but the flow aperture,
    the flow protocol, threads and output), naming the cached packing of :func:`prepare_packing`."""
    d = sc.key_dict()
    d["geometry"].pop("r_f", None)
    d["numerics"].pop("threads", None)
    d.pop("output", None)
    d.pop("name", None)
    d.pop("description", None)
    d["protocol"] = {k: v for k, v in d["protocol"].items() if k.startswith(("pour_", "settle_"))}
    text = json.dumps(d, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def packing_path(folder: Path, sc: Scenario) -> Path:
    """Where :func:`prepare_packing` keeps the settled packing of ``sc`` in ``folder``."""
    return folder / f"packing-{packing_key(sc)}.h5"


def _packing_differences(a: Scenario, b: Scenario) -> list[str]:
    """Dotted fields that differ between two scenarios and shape the packing."""
    out = []
    for table in ("geometry", "grains", "law", "numerics"):
        sa, sb = getattr(a, table).to_dict(), getattr(b, table).to_dict()
        for k in sa:
            if (table, k) in (("geometry", "r_f"), ("numerics", "threads")):
                continue
            if sa[k] != sb[k]:
                out.append(f"{table}.{k} ({sa[k]!r} there, {sb[k]!r} here)")
    return out


def passages(u0: FloatArray, u: FloatArray, z_count: float, period: float) -> FloatArray:
    """Per grain, how many times it went down through the counting level since ``u0``.

    ``u0``, ``u``: unwrapped heights then and now [d]; the counting level is ``z_count`` and
    its periodic copies ``z_count + k period``. A grain counts once per copy it has crossed
    downward; net upward crossings are not counted (never negative)."""
    n: FloatArray = np.floor((u0 - z_count) / period) - np.floor((u - z_count) / period)
    return np.maximum(n, 0.0)


# ---- tracers ---------------------------------------------------------------------------------

#: The paper's tracer band (Fig. 1: grains with 120 d < z < 130 d), its funnel height and the
#: top of its settled pile (``Scenario().derived().pile_height``, 144.5 d).
PAPER_TRACER_BAND = (120.0, 130.0)
PAPER_Z_F = 50.0
PAPER_PILE_TOP = 144.5


def tracer_band(sc: Scenario) -> tuple[float, float]:
    """The tracer band [d]: ``output.tracer_z_lo`` .. ``tracer_z_hi`` when given, else the
    paper's 120 d < z < 130 d scaled to the geometry: the same fractions of the cylinder part of
    the pile, from z_f to the expected pile top (for the paper's scenario, 120 .. 130 d)."""
    o = sc.output
    if o.tracer_z_lo is not None and o.tracer_z_hi is not None:
        return float(o.tracer_z_lo), float(o.tracer_z_hi)
    z_f, top = sc.geometry.z_f, sc.derived().pile_height
    span = PAPER_PILE_TOP - PAPER_Z_F
    lo = z_f + (PAPER_TRACER_BAND[0] - PAPER_Z_F) / span * (top - z_f)
    hi = z_f + (PAPER_TRACER_BAND[1] - PAPER_Z_F) / span * (top - z_f)
    return lo, hi
