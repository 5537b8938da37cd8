"""hopperflow against LAMMPS on the same hopper, in the same run (issue: performance).

Input: the shared settled packing (../shared/reference/hopper_settled_N40000.data) with the
physics of ../shared/reference/lammps_hopper_flow.in: plate removed, r_f = 3 d, k_n = 2e5
(LAMMPS K_n = 4e5), dt = 1e-4, gravity, periodic z, flowing.

Each measurement runs in its own subprocess (so that peak memory is that process's own), the
codes alternating, and times only the stepping loop (LAMMPS' "Loop time", hopperflow's
``Simulation.run``). On 2 threads LAMMPS runs both ways, 2 OpenMP threads and 2 MPI ranks
(``mpiexec -n 2 lmp``, each rank's peak memory measured by /usr/bin/time and summed), and
the faster is the one compared; hopperflow also runs on 2 MPI ranks of 1 thread (the slabs
example, built with ``--features mpi``, under the system MPICH's ``mpirun.mpich``), printed
beside its 2 threads and LAMMPS' 2 MPI ranks. Prints grain-steps per second of each, their ratio, and the
peak resident memory per grain of each, and ends with the line scripts read:

    ratio hopperflow/lammps grain-steps/s: 1 thread X.XX, 2 threads Y.YY

Usage: python bench/compare_lammps.py [--steps 5000] [--repeats 2] [--rf 3.0]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HOPPERFLOW_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "reference" / "hopper_settled_N40000.data"
INPUT = SHARED / "reference" / "lammps_hopper_flow.in"

HOPPERFLOW_CHILD = r"""
import json, sys, time
from hopperflow.lammps_data import read_lammps_data
from hopperflow import Simulation
data_file, steps, threads, rf = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
d = read_lammps_data(data_file)
sim = Simulation(d.ids, d.x, d.v, d.omega, d.radius, d.mass, d.box_lo, d.box_hi,
                 (False, False, True), kn=4.0e5, kt=4.0e5 * 2 / 7, gamma_n=100.0,
                 gamma_t=0.0, mu=0.5, dt=1e-4, skin=0.2, gravity=(0.0, 0.0, -1.0),
                 threads=threads)
sim.add_hopper(10.0, rf, 0.0, 50.0, 160.0, 0.5, curvature="lammps")
sim.run(0)
t0 = time.perf_counter()
sim.run(steps)
loop = time.perf_counter() - t0
print(json.dumps({"loop": loop, "n": int(sim.n)}))
"""

LAMMPS_CHILD = r"""
import json, re, sys, ctypes, glob, os
venv_lib = os.path.join(sys.prefix, "lib")
for p in glob.glob(os.path.join(venv_lib, "libmpi.so.12")):
    ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL)
from lammps import lammps
folder, steps, threads, rf, log = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
args = ["-log", log, "-screen", "none", "-nocite", "-var", "rf", rf, "-var", "steps", str(steps)]
if threads > 1:
    args += ["-sf", "omp", "-pk", "omp", str(threads)]
os.chdir(folder)
lmp = lammps(cmdargs=args)
lmp.file("lammps_hopper_flow.in")
n = int(lmp.get_natoms())
lmp.close()
text = open(log).read()
m = re.findall(r"Loop time of ([0-9.eE+-]+) on", text)
print(json.dumps({"loop": float(m[-1]), "n": n}))
"""


def _run_child(code: str, args: list[str], env: dict[str, str]) -> tuple[dict[str, float], float]:
    """Run a Python child; return its JSON result and its peak RSS in bytes."""
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    out = proc.stdout.read() if proc.stdout else ""
    err = proc.stderr.read() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"child failed ({' '.join(args)}):\n{err[-3000:]}")
    return json.loads(out.strip().splitlines()[-1]), float(usage.ru_maxrss) * 1024.0


def _run_lammps_mpi(folder: str, steps: int, rf: str, log: str, env: dict[str, str]) -> tuple[dict[str, float], float]:
    """LAMMPS' own executable on 2 MPI ranks; return its loop time and the summed peak RSS."""
    venv_bin = Path(sys.executable).parent
    mpiexec, lmp = venv_bin / "mpiexec", venv_bin / "lmp"
    if not (mpiexec.exists() and lmp.exists() and Path("/usr/bin/time").exists()):
        raise FileNotFoundError("mpiexec, lmp or /usr/bin/time missing")
    # Each rank's /usr/bin/time writes its own file (MPICH numbers the ranks in PMI_RANK):
    # written to the shared stderr, the two reports can interleave mid-number.
    rss_dir = Path(folder) / f"rss.{Path(log).name}"
    rss_dir.mkdir(exist_ok=True)
    timed = (f'exec /usr/bin/time -f "maxrss_kb %M" -o "{rss_dir}/rank.${{PMI_RANK:-$$}}" '
             f'"{lmp}" "$@"')
    cmd = [str(mpiexec), "-n", "2", "sh", "-c", timed, "lmp", "-in",
           "lammps_hopper_flow.in", "-var", "rf", rf, "-var", "steps", str(steps), "-log", log,
           "-screen", "none", "-nocite"]
    proc = subprocess.run(cmd, cwd=folder, env=dict(env, OMP_NUM_THREADS="1"), capture_output=True,
                          text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"LAMMPS on 2 MPI ranks failed:\n{proc.stderr[-3000:]}")
    reports = [f.read_text() for f in sorted(rss_dir.iterdir())]
    if len(reports) != 2:
        raise SystemExit(f"expected the peak memory of 2 MPI ranks, found {len(reports)} in {rss_dir}")
    rss = sum(float(k) * 1024.0 for r in reports for k in re.findall(r"maxrss_kb (\d+)", r))
    text = Path(log).read_text()
    loop = float(re.findall(r"Loop time of ([0-9.eE+-]+) on", text)[-1])
    n = int(re.findall(r"with (\d+) atoms", text)[-1])
    return {"loop": loop, "n": n}, rss


SLABS = ROOT / "target" / "release" / "examples" / "slabs"


def _run_hopperflow_mpi(steps: int, rf: str, env: dict[str, str]) -> tuple[dict[str, float], float]:
    """hopperflow on 2 MPI ranks (1 thread each): the slabs example (`--features mpi`) under
    the system MPICH's launcher; return its loop time and the summed peak RSS."""
    mpirun = next((Path(d) / "mpirun.mpich" for d in ("/usr/bin", "/usr/local/bin")
                   if (Path(d) / "mpirun.mpich").exists()), None)
    if not (SLABS.exists() and mpirun and Path("/usr/bin/time").exists()):
        raise FileNotFoundError("the slabs example (make bench builds it where MPI is installed), "
                                "mpirun.mpich or /usr/bin/time missing")
    with tempfile.TemporaryDirectory() as rss_dir:
        timed = (f'exec /usr/bin/time -f "maxrss_kb %M" -o "{rss_dir}/rank.${{PMI_RANK:-$$}}" '
                 f'"{SLABS}" "$@"')
        cmd = [str(mpirun), "-np", "2", "sh", "-c", timed, "slabs", "hopper", str(steps), "1",
               str(DATA), rf]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise SystemExit(f"hopperflow on 2 MPI ranks failed:\n{proc.stderr[-3000:]}")
        rss = sum(float(k) * 1024.0 for f in sorted(Path(rss_dir).iterdir())
                  for k in re.findall(r"maxrss_kb (\d+)", f.read_text()))
    loop = float(re.findall(r"^loop ([0-9.eE+-]+) s", proc.stdout, re.M)[-1])
    n = int(re.findall(r"grains (\d+)", proc.stdout)[-1])
    return {"loop": loop, "n": n}, rss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000, help="steps per run (at least 5000 for the report)")
    ap.add_argument("--repeats", type=int, default=2, help="alternating repeats of each measurement; the best is kept")
    ap.add_argument("--rf", type=float, default=3.0, help="aperture radius r_f in d")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = ap.parse_args()
    if not DATA.exists():
        raise SystemExit(f"reference packing not found: {DATA} (set HOPPERFLOW_SHARED)")
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in (DATA.name, INPUT.name):
            os.symlink(SHARED / "reference" / name, Path(tmp) / name)
        for threads in (1, 2):
            best: dict[str, tuple[float, float]] = {}
            codes = ["lammps", "hopperflow"] + (["lammps_mpi", "hopperflow_mpi"] if threads == 2 else [])
            for rep in range(a.repeats):
                for code in codes:
                    e = dict(env, OMP_NUM_THREADS=str(threads))
                    if code == "lammps":
                        res, rss = _run_child(LAMMPS_CHILD, [tmp, str(a.steps), str(threads), str(a.rf),
                                                            str(Path(tmp) / f"log.{threads}.{rep}")], e)
                    elif code == "lammps_mpi":
                        try:
                            res, rss = _run_lammps_mpi(tmp, a.steps, str(a.rf), str(Path(tmp) / f"log.mpi.{rep}"), e)
                        except FileNotFoundError as exc:
                            print(f"  (LAMMPS on 2 MPI ranks skipped: {exc})")
                            continue
                    elif code == "hopperflow_mpi":
                        try:
                            res, rss = _run_hopperflow_mpi(a.steps, str(a.rf), dict(env, OMP_NUM_THREADS="1"))
                        except FileNotFoundError as exc:
                            print(f"  (hopperflow on 2 MPI ranks skipped: {exc})")
                            continue
                    else:
                        res, rss = _run_child(HOPPERFLOW_CHILD, [str(DATA), str(a.steps), str(threads), str(a.rf)], e)
                    rate = res["n"] * a.steps / res["loop"]
                    n_grains = float(res["n"])
                    label = {"lammps": "lammps" if threads == 1 else "lammps-omp", "lammps_mpi": "lammps-mpi",
                             "hopperflow_mpi": "hopperflow-mpi"}.get(code, code)
                    print(f"  {label:<10s} threads {threads} repeat {rep}: {rate:.4e} grain-steps/s "
                          f"(loop {res['loop']:.2f} s), peak RSS {rss / res['n']:.0f} B/grain", flush=True)
                    prev = best.get(code)
                    best[code] = (max(rate, prev[0]) if prev else rate, min(rss, prev[1]) if prev else rss)
            for code, (rate, rss) in best.items():
                results[f"{code}_{threads}"] = {"grain_steps_per_s": rate, "peak_rss_per_grain": rss / n_grains}
        # LAMMPS' best on 2: OpenMP threads or MPI ranks, whichever was faster.
        if "lammps_mpi_2" in results and (
            results["lammps_mpi_2"]["grain_steps_per_s"] > results["lammps_2"]["grain_steps_per_s"]
        ):
            results["lammps_omp_2"] = results["lammps_2"]
            results["lammps_2"] = dict(results["lammps_mpi_2"], how="2 MPI ranks")
        else:
            results["lammps_2"] = dict(results["lammps_2"], how="2 OpenMP threads")
    r1 = results["hopperflow_1"]["grain_steps_per_s"] / results["lammps_1"]["grain_steps_per_s"]
    best_l2 = max(results["lammps_2"]["grain_steps_per_s"], results["lammps_1"]["grain_steps_per_s"])
    r2 = results["hopperflow_2"]["grain_steps_per_s"] / best_l2
    scale = results["hopperflow_2"]["grain_steps_per_s"] / results["hopperflow_1"]["grain_steps_per_s"]
    print(f"hopperflow 2 threads / 1 thread: {scale:.2f}")
    if "hopperflow_mpi_2" in results:
        h2, hm = results["hopperflow_2"], results["hopperflow_mpi_2"]
        line = (f"2 MPI ranks: hopperflow {hm['grain_steps_per_s']:.4e} grain-steps/s "
                f"({hm['grain_steps_per_s'] / h2['grain_steps_per_s']:.2f} x its 2 threads)")
        if "lammps_mpi_2" in results:
            lm = results["lammps_mpi_2"]["grain_steps_per_s"]
            line += f", lammps {lm:.4e} (hopperflow/lammps {hm['grain_steps_per_s'] / lm:.2f})"
        print(line)
    print(f"lammps' best on 2: {results['lammps_2']['how']}")
    for t in (1, 2):
        print(f"peak memory per grain, {t} thread(s): hopperflow {results[f'hopperflow_{t}']['peak_rss_per_grain']:.0f} B, "
              f"lammps {results[f'lammps_{t}']['peak_rss_per_grain']:.0f} B")
    if a.json:
        a.json.write_text(json.dumps({"results": results, "ratio_1": r1, "ratio_2": r2, "steps": a.steps}, indent=2))
    print(f"ratio hopperflow/lammps grain-steps/s: 1 thread {r1:.2f}, 2 threads {r2:.2f}")


if __name__ == "__main__":
    main()
