"""Cost per grain-step against N (issue: performance): periodic boxes of the same density.

Grains sit on an FCC lattice with nearest-neighbour distance 0.999 d (packing fraction
0.74, twelve touching neighbours each, like a dense pile), with small random velocities,
in a fully periodic box, no gravity, paper's law and dt. For N from 1e3 to 1e6 (rounded to
whole unit cells) the stepping loop is timed and grain-steps per second printed, so that a
flat cost per grain-step shows the engine scales linearly.

Usage: python bench/scaling.py [--max-n 1000000] [--steps 600] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hopperflow as hf


def fcc(cells: int, nn: float) -> np.ndarray:
    a = nn * np.sqrt(2.0)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    g = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    return ((g + base[None]) * a).reshape(-1, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-n", type=int, default=1_000_000, help="largest grain count")
    ap.add_argument("--steps", type=int, default=600,
                    help="timed steps per size (200 moved by up to 2x on the shared 2-core VM)")
    ap.add_argument("--threads", type=int, default=1, help="engine threads")
    a = ap.parse_args()
    rng = np.random.default_rng(1)
    print(f"{'N':>9s} {'grain-steps/s':>14s} {'ns/grain-step':>14s} {'contacts/grain':>15s}")
    for n_target in (1_000, 10_000, 100_000, 1_000_000):
        if n_target > a.max_n:
            break
        cells = max(3, round((n_target / 4) ** (1 / 3)))
        x = fcc(cells, 0.999)
        n = len(x)
        length = cells * 0.999 * np.sqrt(2.0)
        sim = hf.Simulation(
            np.arange(1, n + 1), x, rng.normal(0.0, 0.01, (n, 3)), np.zeros((n, 3)),
            np.full(n, 0.5), np.ones(n), [0.0] * 3, [length] * 3, [True] * 3,
            **hf.PAPER_LAW, dt=hf.PAPER_DT, gravity=(0.0, 0.0, 0.0), threads=a.threads,
        )
        sim.run(10)
        t0 = time.perf_counter()
        sim.run(a.steps)
        dt = time.perf_counter() - t0
        rate = n * a.steps / dt
        c = len(sim.contacts()["id_i"])
        print(f"{n:9d} {rate:14.4e} {1e9 / rate:14.1f} {2 * c / n:15.2f}", flush=True)


if __name__ == "__main__":
    main()
