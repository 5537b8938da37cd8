"""Strong-scaling projection of the slab decomposition from measured quantities (docs/mpi.md).

Inputs, each measured on the machine at hand:

- ``--rate``: hopperflow's grain-steps per second on one process of one thread
  (``bench/compare_lammps.py``, the 40000-grain hopper);
- ``--layer-grains``: grains in one layer of neighbor cells of the hopper's cylinder (the
  ghosts of the first slab of the ``slabs`` example, whose lower neighbour layer across the
  periodic boundary is the empty top of the box);
- ``--build-every``: steps between neighbor builds in the flowing hopper;
- ``--contacts-per-grain``: contact records per grain at a build;
- ``--messages``: the output of ``target/release/examples/mpi_messages`` (the ghost
  all-to-all against ghosts a process, the contact records' all-gather against contacts, the
  one-word all-reduce), from which message times are interpolated linearly in bytes.

Model of one step on P processes (N grains, slabs of whole layers, balanced): each process
computes its N/P grains and its ghosts (two layers, one below and one above its slab; a
ghost counted as a grain), exchanges the ghosts (the measured all-to-all), all-reduces
whether to rebuild (the measured all-reduce, times log2 P), and at a build all-gathers the
contact records of every process (the measured all-gather of all the records; it does
not shrink with P). A slab holds at least one layer, so P is at most the occupied layers,
N / layer grains. Efficiency E(P) = T(1) / (P T(P)).
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np


def parse_messages(text: str) -> dict[str, np.ndarray | float]:
    a2a = [(float(b), float(t)) for b, t in re.findall(r"\((\s*\d+) B received\)\s+(\S+)", text)]
    ag = [(float(c), float(t)) for c, t in re.findall(r"records all-gather:\s+(\d+) contacts.*\)\s+(\S+)", text)]
    ar = re.search(r"all-reduce \(one word\):\s+(\S+)", text)
    if not a2a or not ag or ar is None:
        raise SystemExit("--messages: not an mpi_messages output (no all-to-all, all-gather or all-reduce lines)")
    return {
        "a2a": np.array(sorted(a2a)),
        "ag": np.array(sorted(ag)),
        "allreduce": float(ar.group(1)),
    }


def interp(table: np.ndarray, x: float) -> float:
    """Linear in x through the measured points, extrapolated from the last two."""
    xs, ys = table[:, 0], table[:, 1]
    if x <= xs[-1]:
        return float(np.interp(x, xs, ys))
    slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
    return float(ys[-1] + slope * (x - xs[-1]))


def project(
    n: float, layer: float, p: int, c: float, every: float, per_grain: float, m: dict
) -> tuple[float, float] | None:
    """(E(P), share of messages in T(P)), or None where P exceeds the occupied layers."""
    if p > n / layer:
        return None
    t1 = n * c
    if p == 1:
        return 1.0, 0.0
    ghosts = 2.0 * layer
    work = (n / p + ghosts) * c
    msg = interp(m["a2a"], ghosts * 9 * 8) + m["allreduce"] * math.log2(p)
    msg += interp(m["ag"], n * per_grain) / every
    tp = work + msg
    return t1 / (p * tp), msg / tp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, required=True, help="grain-steps/s, one process, one thread")
    ap.add_argument("--layer-grains", type=float, required=True, help="grains in one layer of the cylinder")
    ap.add_argument("--build-every", type=float, required=True, help="steps between neighbor builds")
    ap.add_argument("--contacts-per-grain", type=float, default=2.1, help="contact records per grain")
    ap.add_argument("--messages", type=Path, required=True, help="output of examples/mpi_messages")
    ap.add_argument("--procs", type=int, nargs="+", default=[2, 4, 16, 64, 256])
    args = ap.parse_args()
    m = parse_messages(args.messages.read_text())
    c = 1.0 / args.rate
    g = args.layer_grains
    cases = [
        ("the paper's hopper, N = 40000", 40_000.0, g),
        ("N = 1e6, the paper's hopper scaled by 25^(1/3) in every length", 1e6, g * 25.0 ** (2.0 / 3.0)),
        ("N = 1e6, the paper's cross-section 25 times as tall", 1e6, g),
    ]
    print("| hopper | grains a layer | " + " | ".join(f"P = {p}" for p in args.procs) + " |")
    print("|---|---|" + "---|" * len(args.procs))
    for name, n, layer in cases:
        cells = []
        for p in args.procs:
            r = project(n, layer, p, c, args.build_every, args.contacts_per_grain, m)
            cells.append("too few layers" if r is None else f"{r[0]:.2f} ({100 * r[1]:.0f} % messages)")
        print(f"| {name} | {layer:.0f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
