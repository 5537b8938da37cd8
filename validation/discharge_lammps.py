"""The discharge rate of the paper's hopper in hopperflow and in LAMMPS, side by side.

Both codes start from the shared settled packing (../shared/reference/hopper_settled_N40000.data)
with the physics of ../shared/reference/lammps_hopper_flow.in (plate removed, aperture r_f,
K_n = 4e5, G_n = 100, K_t = 2/7 K_n, mu = 0.5, dt = 1e-4, periodic in z): LAMMPS with
``pair_style gran/hertz/history`` and ``fix wall/gran/region hertz/history`` on the union of a
cone and a cylinder, hopperflow with ``add_hopper(..., curvature="lammps")``, the wall friction
``mu_wall`` of both set by ``--mu-wall``. Every ``--sample`` tau each code's unwrapped heights
are read and the passages one diameter below the aperture counted the same way
(``hopperflow.protocol.passages``); the rate over ``[--transient, --time]`` after the opening
and its block-averaging error come from ``hopperflow.analysis.flow_rate``, the same estimator
for both codes. The two codes of a case run side by side, one process each; a case whose samples
are already in ``--out`` (as long and as fine) is read back instead of run again (``--rerun``
forces it), so an interrupted study continues where it stopped.

With frictionless walls (mu_wall = 0) the two codes' laws are the same, so their rates must
agree within their errors. With frictional walls LAMMPS 22 Jul 2025's wall history after a
Coulomb slip (stored without the Hertz factor, see tests/test_lammps_harness.py) makes its
wall friction differ from hopperflow's; the table shows what that does to the rate, and a
third run, hopperflow with LAMMPS' rule (``wall_slip = "lammps"``, code
``hopperflow-lammps-slip``), tests whether that rule is the whole difference.

The rain onto the pile throws a few grains up through the top of the box now and then. In
LAMMPS they reappear at the bottom, beneath the cone, where the region wall does not act on
them; the LAMMPS samples count them (``outside``). hopperflow's top reflects them
(``reflect_top``, the protocol's ``geometry.top = "reflect"``): without it the first wall they
reached from behind would stop the run.

Writes ``OUT/discharge.csv`` (a row per case: each code's rate and error, the window),
``OUT/samples-<case>-<code>.csv`` (time, passages; of LAMMPS also the grains outside its
walls) and ``OUT/discharge.md`` (the table), and prints
the table. Usage::

    python validation/discharge_lammps.py --rf 3 5 --mu-wall 0 0.5 --time 12 --transient 4 \
        --out docs/paper-scale/discharge
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HOPPERFLOW_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "reference" / "hopper_settled_N40000.data"

# The hopper is lammps_hopper_flow.in's: R = 10 d, z_f = 50 d, height 160 d, the aperture at
# z = 0; the children count passages below z = -1 d (one diameter below the aperture, the
# protocol's level) in the period 160 d.

HOPPERFLOW_CHILD = r"""
import json, sys
import numpy as np
from hopperflow import Simulation
from hopperflow.lammps_data import read_lammps_data
data_file, rf, mu_wall, t_end, sample, threads = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), \
    float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
wall_slip = sys.argv[7] if len(sys.argv) > 7 else "spec"
d = read_lammps_data(data_file)
sim = Simulation(d.ids, d.x, d.v, d.omega, d.radius, d.mass, d.box_lo, d.box_hi,
                 (False, False, True), kn=4.0e5, kt=4.0e5 * 2 / 7, gamma_n=100.0,
                 gamma_t=0.0, mu=0.5, wall_slip=wall_slip, dt=1e-4, skin=0.2,
                 gravity=(0.0, 0.0, -1.0), threads=threads, reflect_top=True)
sim.add_hopper(10.0, rf, 0.0, 50.0, 160.0, mu_wall, curvature="lammps")
from hopperflow.protocol import passages
every = round(sample / 1e-4)
u0 = np.asarray(sim.get("x_unwrapped"))[:, 2].copy()
rows = [(0.0, 0.0)]
for k in range(1, round(t_end / sample) + 1):
    sim.run(every)
    u = np.asarray(sim.get("x_unwrapped"))[:, 2]
    rows.append((k * every * 1e-4, float(passages(u0, u, -1.0, 160.0).sum())))
print(json.dumps({"rows": rows}))
"""

LAMMPS_CHILD = r"""
import ctypes, glob, json, os, sys
import numpy as np
for p in glob.glob(os.path.join(sys.prefix, "lib", "libmpi.so.12")):
    ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL)
from lammps import lammps, LMP_STYLE_ATOM, LMP_TYPE_VECTOR
data_file, rf, mu_wall, t_end, sample, threads, log = sys.argv[1], float(sys.argv[2]), sys.argv[3], \
    float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6]), sys.argv[7]
args = ["-log", log, "-screen", "none", "-nocite"]
if threads > 1:
    args += ["-sf", "omp", "-pk", "omp", str(threads)]
lmp = lammps(cmdargs=args)
lmp.commands_string(f'''
units lj
atom_style sphere
boundary f f p
newton off
comm_modify vel yes
read_data {data_file}
region cone cone z 0 0 {rf} 10.0 0 50 open 1 open 2 units box
region cyl cylinder z 0 0 10.0 50 160 open 1 open 2 units box
region hopper union 2 cone cyl
pair_style gran/hertz/history 4.0e5 NULL 100.0 NULL 0.5 0
pair_coeff * *
neighbor 0.2 bin
neigh_modify delay 0 every 1 check yes
fix integrate all nve/sphere
fix gravity all gravity 1.0 vector 0 0 -1
fix walls all wall/gran/region hertz/history 4.0e5 NULL 100.0 NULL {mu_wall} 0 region hopper
compute zu all property/atom zu
timestep 0.0001
thermo 0
''')
from hopperflow.protocol import passages
every = round(sample / 1e-4)

def outside():
    # Grains whose centre is outside the hopper (beneath the cone or beyond the cylinder):
    # thrown up through the top, back at the bottom; the region wall does not act on them.
    n = int(lmp.extract_global("nlocal"))
    x = np.asarray(lmp.numpy.extract_atom("x"))[:n]
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    wall = np.where(z < 50.0, rf + (10.0 - rf) * np.clip(z, 0.0, 50.0) / 50.0, 10.0)
    return int(np.count_nonzero((z >= 0.0) & (r > wall)))

def heights():
    # extract_compute evaluates the per-atom compute at the current step when it is stale
    n = int(lmp.extract_global("nlocal"))
    ids = np.asarray(lmp.numpy.extract_atom("id"))[:n].astype(np.int64)
    zu = np.asarray(lmp.numpy.extract_compute("zu", LMP_STYLE_ATOM, LMP_TYPE_VECTOR))[:n]
    return zu[np.argsort(ids)].copy()

lmp.command("run 0")
u0 = heights()
rows = [(0.0, 0.0)]
for k in range(1, round(t_end / sample) + 1):
    lmp.command(f"run {every} pre no post no")
    rows.append((k * every * 1e-4, float(passages(u0, heights(), -1.0, 160.0).sum()), outside()))
lmp.close()
print(json.dumps({"rows": rows}))
"""


def _start(code: str, args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen[str]) -> dict[str, Any]:
    stdout, stderr = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"child failed ({proc.returncode}):\n{stderr[-3000:]}")
    out: dict[str, Any] = json.loads(stdout.strip().splitlines()[-1])
    return out


def counts(result: dict[str, Any]) -> tuple[list[float], list[float], list[float] | None]:
    """(times, cumulative passages one diameter below the aperture, and of LAMMPS the grains
    outside its walls) of a child's samples."""
    rows = result["rows"]
    out = [float(r[2]) for r in rows[1:]] if rows[1:] and len(rows[1]) > 2 else None
    return [float(r[0]) for r in rows], [float(r[1]) for r in rows], None if out is None else [0.0, *out]


def samples_file(out: Path, rf: float, mu_wall: float, code: str) -> Path:
    return out / f"samples-rf{rf:g}-mu{mu_wall:g}-{code}.csv"


def read_samples(
    path: Path, t_end: float, sample: float
) -> tuple[list[float], list[float], list[float] | None] | None:
    """A finished case's samples, if ``path`` holds them up to ``t_end`` every ``sample`` tau
    (with the grains outside the walls where the file has them)."""
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f)][1:]
    if len(rows) < 2:
        return None
    t = [float(r[0]) for r in rows]
    n = [float(r[1]) for r in rows]
    if abs((t[1] - t[0]) - sample) > 1e-9 * max(sample, 1.0) or t[-1] < t_end - 1e-9:
        return None
    keep = [k for k, x in enumerate(t) if x <= t_end + 1e-9]
    out = [float(rows[k][2]) for k in keep] if all(len(r) > 2 for r in rows) else None
    return [t[k] for k in keep], [n[k] for k in keep], out


#: hopperflow with LAMMPS' wall history after a slip (run where the walls have friction).
SLIP = "hopperflow-lammps-slip"


def codes_of(mu_wall: float) -> tuple[str, ...]:
    """The runs of a case: both codes, and with wall friction hopperflow with LAMMPS' slip rule."""
    return ("hopperflow", "lammps", SLIP) if mu_wall > 0 else ("hopperflow", "lammps")


def run_case(rf: float, mu_wall: float, t_end: float, sample: float, threads: int, work: Path,
             out: Path | None = None) -> dict[str, Any]:
    """The codes of a case (:func:`codes_of`), side by side (a process each); returns
    {code: (times, counts, grains outside the walls or None)}.

    With ``out``, a code whose samples are already there (as long and as fine) is not run again,
    so that an interrupted study continues with the cases it has not finished.
    """
    codes = codes_of(mu_wall)
    res: dict[str, Any] = {}
    if out is not None:
        for code in codes:
            got = read_samples(samples_file(out, rf, mu_wall, code), t_end, sample)
            if got is not None:
                res[code] = got
    common = [str(DATA), repr(rf), repr(mu_wall), repr(t_end), repr(sample), str(threads)]
    procs: dict[str, subprocess.Popen[str]] = {}
    if "hopperflow" not in res:
        procs["hopperflow"] = _start(HOPPERFLOW_CHILD, common)
    if "lammps" not in res:
        procs["lammps"] = _start(LAMMPS_CHILD, [*common, str(work / f"log-{rf:g}-{mu_wall:g}.lammps")])
    if SLIP in codes and SLIP not in res:
        procs[SLIP] = _start(HOPPERFLOW_CHILD, [*common, "lammps"])
    try:
        for code, proc in procs.items():
            res[code] = counts(_finish(proc))
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    return {code: res[code] for code in codes}


def sigmas(a: Any, b: Any) -> float:
    """(a - b) in units of their combined error (NaN without errors)."""
    e = math.hypot(a.error, b.error)
    return (a.rate - b.rate) / e if e > 0 else math.nan


def main(argv: list[str] | None = None) -> int:
    from hopperflow import analysis as an

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rf", type=float, nargs="+", default=[3.0, 5.0], help="aperture radii [d]")
    ap.add_argument("--mu-wall", type=float, nargs="+", default=[0.0, 0.5], help="wall friction coefficients")
    ap.add_argument("--time", type=float, default=12.0, help="simulated time after the opening [tau]")
    ap.add_argument("--transient", type=float, default=4.0, help="start of the rate window [tau]")
    ap.add_argument("--sample", type=float, default=0.25, help="time between counts [tau]")
    ap.add_argument("--threads", type=int, default=1, help="threads of each code")
    ap.add_argument("--out", type=Path, default=Path("runs/discharge"), help="output folder")
    ap.add_argument("--rerun", action="store_true",
                    help="run every case again, even those whose samples are already in --out")
    a = ap.parse_args(argv)
    if not DATA.exists():
        print(f"discharge_lammps: the shared packing {DATA} is missing", file=sys.stderr)
        return 2
    if not 0 <= a.transient < a.time:
        print(f"discharge_lammps: --transient = {a.transient:g} must be in [0, --time = {a.time:g})", file=sys.stderr)
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    table: list[list[Any]] = []
    outside: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for rf in a.rf:
            for mu in a.mu_wall:
                res = run_case(rf, mu, a.time, a.sample, a.threads, Path(tmp),
                               None if a.rerun else a.out)
                rates = {}
                for code, (t, n, out) in res.items():
                    with open(samples_file(a.out, rf, mu, code), "w", newline="") as f:
                        w = csv.writer(f)
                        if out is None:
                            w.writerow(["t_since_open", "passages"])
                            w.writerows([[f"{x:.6g}", f"{y:.0f}"] for x, y in zip(t, n, strict=True)])
                        else:
                            w.writerow(["t_since_open", "passages", "outside"])
                            w.writerows([[f"{x:.6g}", f"{y:.0f}", f"{o:.0f}"] for x, y, o in zip(t, n, out, strict=True)])
                            if max(out) > 0:
                                outside.append(f"r_f = {rf:g} d, mu_wall = {mu:g}: {max(out):.0f}")
                    rates[code] = an.flow_rate(t, n, t0=a.transient, t1=a.time)
                h, lm = rates["hopperflow"], rates["lammps"]
                s = rates.get(SLIP)
                z, zs = sigmas(h, lm), sigmas(s, lm) if s else math.nan
                table.append([rf, mu, h.rate, h.error, lm.rate, lm.error, z,
                              s.rate if s else math.nan, s.error if s else math.nan, zs, a.transient, a.time])
                print(f"r_f = {rf:g} d, mu_wall = {mu:g}: hopperflow {h.rate:.2f} ± {h.error:.2f}, "
                      f"LAMMPS {lm.rate:.2f} ± {lm.error:.2f} grains/tau ({z:+.1f} sigma)"
                      + (f"; with LAMMPS' wall slip {s.rate:.2f} ± {s.error:.2f} ({zs:+.1f} sigma)" if s else ""),
                      flush=True)
    with open(a.out / "discharge.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["r_f", "mu_wall", "hopperflow", "hopperflow_err", "lammps", "lammps_err", "z",
                    "lammps_slip", "lammps_slip_err", "z_slip", "t0", "t1"])
        w.writerows([["" if isinstance(v, float) and math.isnan(v) else f"{v:.6g}" if isinstance(v, float) else v
                      for v in row] for row in table])
    md = ["| r_f [d] | mu_wall | hopperflow [grains/tau] | LAMMPS [grains/tau] | difference [sigma] |"
          " hopperflow, LAMMPS' wall slip [grains/tau] | its difference [sigma] |",
          "|---|---|---|---|---|---|---|"]
    md += [f"| {r:g} | {m:g} | {h:.2f} ± {he:.2f} | {lv:.2f} ± {le:.2f} | {z:+.1f} | "
           + ("-" if math.isnan(sv) else f"{sv:.2f} ± {se:.2f}") + " | " + ("-" if math.isnan(zs) else f"{zs:+.1f}") + " |"
           for r, m, h, he, lv, le, z, sv, se, zs, _, _ in table]
    md += ["", f"Rates over {a.transient:g}-{a.time:g} tau after the opening, counted every {a.sample:g} tau one"
           " diameter below the aperture, with block-averaging errors (validation/discharge_lammps.py)."]
    if outside:
        md += ["", "Grains thrown up through the top of the box reappear at the bottom in LAMMPS, beneath the"
               " cone, where its region wall does not act on them; hopperflow's top reflects them"
               " (`reflect_top`). Most grains outside LAMMPS' walls at one sample: " + "; ".join(outside) + "."]
    (a.out / "discharge.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
