"""LAMMPS side of the force-by-force cross-check (see docs/contact-model.md).

This module drives LAMMPS (pip package ``lammps`` 2025.7.22.*, with ``mpich``) through its
Python library interface and returns numpy arrays.  It does not import hopperflow.

Library loading
---------------
``liblammps.so`` from the pip wheel links against ``libmpi.so.12``, which the ``mpich`` wheel
installs into ``<venv>/lib``.  That folder is not on the loader's search path, so
:func:`load_lammps` preloads it with ``ctypes.CDLL(path, RTLD_GLOBAL)`` before the first
``lammps.lammps()`` is created.  No ``LD_LIBRARY_PATH`` is needed (setting it to ``<venv>/lib``
works too).  ``HOPPERFLOW_LIBMPI`` may name the library file explicitly.

State of the arrays returned by :func:`run_lammps`
--------------------------------------------------
LAMMPS integrates with velocity Verlet (``fix nve/sphere``).  Step ``n -> n+1`` is::

    v    += (dt/2) f / m            ; omega += (dt/2) T / (0.4 m R^2)    (half kick)
    x    += dt v                                                         (drift)
    [reneighbor if needed] ; f, T = forces(x(n+1), v(n+1/2), omega(n+1/2)) ; shear updated
    v    += (dt/2) f / m            ; omega += (dt/2) T / (0.4 m R^2)    (second half kick)

So after ``run N`` the arrays ``x, v, omega`` are the full-step state at step N, while ``f`` and
``torque`` are the forces of the *last force computation of the run*: evaluated at x(N) but
with the half-step velocities v(N-1/2), omega(N-1/2), with the shear history incremented by
that computation.  The force computation during ``run``'s setup (before step 1) does *not*
increment or project the shear history (``shearupdate = 0`` / ``history_update = 0`` while
``update->setupflag`` is set, in pair gran/hertz/history and in fix wall/gran[/region]); this
module's tests check that empirically.

``pair_f``/``pair_torque`` and the contact list are re-evaluated after the run by ``run 0``
with the wall and gravity fixes removed and with the velocities temporarily set back to
v(N-1/2), omega(N-1/2) (recovered exactly, to round-off, by undoing the last half kick).
``run 0`` is a setup-mode force computation, so it reuses the stored shear history without
changing it.  Hence ``pair_f`` is the pair part of ``f`` to round-off and
``wall_f = f - pair_f - m g`` is the wall part.

Known LAMMPS 22 Jul 2025 behaviour (tests/test_lammps_harness.py checks it): after a Coulomb
slip, ``fix wall/gran[/region] hertz/history`` stores the wall history as ``s = -F_t / K_t``
(without the Hertz factor h = sqrt(delta R_eff)), so the next step's wall friction restarts
from h * mu |F_n| instead of mu |F_n|.  Pair contacts follow docs/contact-model.md exactly.
Wall forces of the two codes therefore agree only until a wall contact first slides.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["LammpsUnavailable", "load_lammps", "run_lammps", "write_lammps_data"]

LIBMPI_NAME = "libmpi.so.12"
INERTIA_SPHERE = 0.4  # fix nve/sphere: I = 0.4 m R^2


class LammpsUnavailable(RuntimeError):
    """Raised when the lammps Python package or its shared library cannot be loaded."""


_LAMMPS_MODULE: ModuleType | None = None


def _libmpi_candidates() -> list[Path]:
    cands: list[Path] = []
    env = os.environ.get("HOPPERFLOW_LIBMPI")
    if env:
        cands.append(Path(env))
    for prefix in (sys.prefix, sys.base_prefix, sys.exec_prefix):
        cands.append(Path(prefix) / "lib" / LIBMPI_NAME)
    try:
        import lammps  # type: ignore[import-untyped]

        # <prefix>/lib/pythonX.Y/site-packages/lammps/__init__.py -> <prefix>/lib
        cands.append(Path(lammps.__file__).resolve().parents[3] / LIBMPI_NAME)
    except (ImportError, IndexError):
        pass
    return cands


def _preload_libmpi() -> str:
    """Make libmpi.so.12 globally visible; return how it was found."""
    try:
        ctypes.CDLL(LIBMPI_NAME, mode=ctypes.RTLD_GLOBAL)
        return f"{LIBMPI_NAME} (system search path / LD_LIBRARY_PATH)"
    except OSError:
        pass
    for cand in _libmpi_candidates():
        if cand.is_file():
            ctypes.CDLL(str(cand), mode=ctypes.RTLD_GLOBAL)
            return str(cand)
    return ""


def load_lammps() -> ModuleType:
    """Return the ``lammps`` module with its shared library loadable, or raise.

    Preloads ``libmpi.so.12`` from the virtual environment's ``lib/`` folder (see the module
    docstring), then creates and closes one LAMMPS instance to prove the library loads.

    Raises:
        LammpsUnavailable: with the reason, if the package or library cannot be loaded.
    """
    global _LAMMPS_MODULE
    if _LAMMPS_MODULE is not None:
        return _LAMMPS_MODULE
    try:
        import lammps
    except ImportError as exc:
        raise LammpsUnavailable(
            "the 'lammps' Python package is not installed "
            "(pip install lammps==2025.7.22.4.0 mpich)"
        ) from exc
    found = _preload_libmpi()
    try:
        lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except OSError as exc:
        raise LammpsUnavailable(
            f"liblammps could not be loaded ({exc}); {LIBMPI_NAME} "
            f"{'was preloaded from ' + found if found else 'was not found'}: install the "
            "'mpich' wheel into the same environment or put its lib/ on LD_LIBRARY_PATH"
        ) from exc
    version = lmp.version()
    lmp.close()
    if version != 20250722:
        raise LammpsUnavailable(
            f"LAMMPS version {version}, expected 20250722 (22 Jul 2025)"
        )
    module: ModuleType = lammps
    _LAMMPS_MODULE = module
    return module


def _as_float_array(a: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    arr = np.broadcast_to(np.asarray(a, dtype=np.float64), shape)
    return np.ascontiguousarray(arr)


def write_lammps_data(
    path: str | os.PathLike[str],
    ids: ArrayLike,
    x: ArrayLike,
    v: ArrayLike,
    omega: ArrayLike,
    diameter: ArrayLike,
    density: ArrayLike,
    box_lo: Sequence[float],
    box_hi: Sequence[float],
) -> None:
    """Write an ``atom_style sphere`` data file (one atom type) with a Velocities section.

    Args:
        path: file to write.
        ids: (N,) positive integer atom ids.
        x: (N, 3) positions (inside the box for periodic dimensions; image flags are 0).
        v: (N, 3) velocities.
        omega: (N, 3) angular velocities.
        diameter: (N,) or scalar diameters.
        density: (N,) or scalar mass densities; mass = density * pi/6 * diameter^3.
        box_lo, box_hi: box bounds (3 values each).

    All floats are written with ``%.17g`` so they round-trip exactly.
    """
    ids_a = np.asarray(ids, dtype=np.int64).reshape(-1)
    n = ids_a.shape[0]
    x_a = _as_float_array(x, (n, 3))
    v_a = _as_float_array(v, (n, 3))
    w_a = _as_float_array(omega, (n, 3))
    d_a = _as_float_array(diameter, (n,))
    rho_a = _as_float_array(density, (n,))
    if np.any(ids_a <= 0) or len(np.unique(ids_a)) != n:
        raise ValueError("atom ids must be unique positive integers")

    def g(val: float) -> str:
        return f"{val:.17g}"

    lines = [
        "LAMMPS data file (atom_style sphere) written by tests/lammps_harness.py",
        "",
    ]
    lines += [f"{n} atoms", "1 atom types", ""]
    for k, name in enumerate("xyz"):
        lines.append(f"{g(box_lo[k])} {g(box_hi[k])} {name}lo {name}hi")
    lines += ["", "Atoms # sphere", ""]
    for i in range(n):
        lines.append(
            f"{ids_a[i]} 1 {g(d_a[i])} {g(rho_a[i])} "
            f"{g(x_a[i, 0])} {g(x_a[i, 1])} {g(x_a[i, 2])} 0 0 0"
        )
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(
            f"{ids_a[i]} {g(v_a[i, 0])} {g(v_a[i, 1])} {g(v_a[i, 2])} "
            f"{g(w_a[i, 0])} {g(w_a[i, 1])} {g(w_a[i, 2])}"
        )
    Path(path).write_text("\n".join(lines) + "\n")


def _fix_ids(commands: Sequence[str]) -> list[str]:
    out: list[str] = []
    for cmd in commands:
        for line in cmd.splitlines():
            tok = line.split()
            if len(tok) >= 2 and tok[0] == "fix":
                out.append(tok[1])
    return out


def _local_array(lmp: Any, cid: str, ncols: int) -> FloatArray:
    from lammps import LMP_SIZE_ROWS, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY

    nrows = lmp.extract_compute(cid, LMP_STYLE_LOCAL, LMP_SIZE_ROWS)
    if not nrows:
        return np.zeros((0, ncols))
    arr = lmp.numpy.extract_compute(cid, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY)
    return np.array(arr, dtype=np.float64).reshape(nrows, ncols)


def _per_atom(lmp: Any, name: str, nlocal: int, ncols: int) -> FloatArray:
    arr = np.array(lmp.numpy.extract_atom(name)[:nlocal], dtype=np.float64)
    return arr.reshape(nlocal, ncols) if ncols > 1 else arr.reshape(nlocal)


def run_lammps(
    data_file: str | os.PathLike[str],
    *,
    boundary: str,
    walls: Sequence[str],
    gravity: bool,
    nsteps: int,
    dt: float = 1e-4,
    kn: float = 4e5,
    gn: float = 100.0,
    mu: float = 0.5,
    skin: float = 0.2,
    threads: int = 1,
    pair: str | None = None,
    pair_coeff: str = "",
) -> dict[str, Any]:
    """Run LAMMPS from ``data_file`` for ``nsteps`` steps and return the final state.

    The input is that of ``reference/lammps_hopper_flow.in``: ``units lj``, ``atom_style
    sphere``, ``newton off``, ``comm_modify vel yes``, ``pair_style gran/hertz/history kn NULL
    gn NULL mu 0`` (K_t = 2/7 K_n, no tangential damping), ``neighbor skin bin``,
    ``neigh_modify delay 0 every 1 check yes``, ``fix nve/sphere``, optionally ``fix gravity
    1.0 vector 0 0 -1``, then the raw ``walls`` commands (region/fix lines; every ``fix`` they
    define is treated as a wall fix), ``timestep dt`` and ``run nsteps``.

    Args:
        data_file: an ``atom_style sphere`` data file (e.g. from :func:`write_lammps_data`).
        boundary: LAMMPS boundary string, e.g. ``"f f p"``.
        walls: raw LAMMPS commands, e.g. ``["fix w all wall/gran hertz/history 4.0e5 NULL
            100.0 NULL 0.5 0 zplane 0.0 NULL"]``.
        gravity: add ``fix gravity`` (g = 1 along -z).
        nsteps: steps to run (0 = only the setup force computation).
        dt, kn, gn, mu, skin: time step, K_n, G_n, friction, neighbor skin.
        threads: > 1 uses the OPENMP package (``-sf omp -pk omp threads``).
        pair: the whole ``pair_style`` argument in place of ``gran/hertz/history kn NULL gn
            NULL mu 0`` (e.g. ``"gran/hooke/history 2e4 NULL 100 NULL 0.5 0"``); its
            ``compute pair/local p1 p2 p3`` must be the tangential force, as for the classic
            ``gran/*/history`` styles.
        pair_coeff: what follows ``pair_coeff * *`` (``pair_style granular``'s model, e.g.
            ``"hooke 2e4 100 damping mass_velocity tangential linear_history 0 0 0 rolling
            sds 1e3 5 0.1"``).

    Returns:
        dict of numpy arrays, rows sorted by atom id (N atoms, M contacts):

        - ``step`` (int): final time step N.
        - ``id`` (N,) int64 atom ids.
        - ``x`` (N,3): positions at step N as LAMMPS holds them (wrapped into the box only at
          the last reneighboring, so they may lie up to skin/2 outside a periodic box).
        - ``x_unwrapped`` (N,3): ``x + image * box_length`` (continuous trajectory).
        - ``image`` (N,3) int64 image flags.
        - ``v``, ``omega`` (N,3): full-step velocities at step N.
        - ``v_half``, ``omega_half`` (N,3): v(N-1/2), omega(N-1/2), the velocities the last
          force computation used (for ``nsteps = 0``: equal to ``v``, ``omega``).
        - ``radius``, ``mass`` (N,).
        - ``f``, ``torque`` (N,3): total force and torque of the last force computation
          (pair + walls + gravity), at x(N), v(N-1/2), omega(N-1/2), history after its update.
        - ``pair_f``, ``pair_torque`` (N,3): pair-only force and torque at that same state.
        - ``gravity_f`` (N,3): ``-m g z_hat`` or zeros.
        - ``wall_f``, ``wall_torque`` (N,3): ``f - pair_f - gravity_f`` and
          ``torque - pair_torque`` (present only when ``walls`` is non-empty).  Summed over
          all wall contacts of a grain (fix wall/gran/region's ``contacts`` array keeps only
          a grain's last contact, so it is not used).
        - contact list at that same state, one row per touching pair (r < R_i + R_j), each
          pair once, sorted by (c_i, c_j) with c_i < c_j: ``c_i``, ``c_j`` (M,) atom ids; ``c_dist`` (M,) centre distance;
          ``c_fn`` (M,3) normal force on i (``compute pair/local fx fy fz`` = del * ccel);
          ``c_ft`` (M,3) tangential force on i (``p1 p2 p3`` of gran/hertz/history's
          single()); ``c_f = c_fn + c_ft`` (M,3) total force on i (j gets -c_f).
    """
    lammps = load_lammps()
    cmdargs = ["-log", "none", "-screen", "none", "-nocite"]
    if threads > 1:
        cmdargs += ["-sf", "omp", "-pk", "omp", str(threads)]
    lmp = lammps.lammps(cmdargs=cmdargs)
    try:
        style = pair or f"gran/hertz/history {kn!r} NULL {gn!r} NULL {mu!r} 0"
        return _run(
            lmp, data_file, boundary, walls, gravity, nsteps, dt, (style, pair_coeff), skin
        )
    finally:
        lmp.close()


def _run(
    lmp: Any,
    data_file: str | os.PathLike[str],
    boundary: str,
    walls: Sequence[str],
    gravity: bool,
    nsteps: int,
    dt: float,
    pair: tuple[str, str],
    skin: float,
) -> dict[str, Any]:
    setup = [
        "units lj",
        "atom_style sphere",
        f"boundary {boundary}",
        "newton off",
        "comm_modify vel yes",
        f"read_data {Path(data_file).resolve()}",
        f"pair_style {pair[0]}",
        f"pair_coeff * * {pair[1]}".rstrip(),
        f"neighbor {skin!r} bin",
        "neigh_modify delay 0 every 1 check yes",
        "fix integrate all nve/sphere",
    ]
    if gravity:
        setup.append("fix gravity all gravity 1.0 vector 0 0 -1")
    lmp.commands_list(setup)
    for cmd in walls:
        lmp.commands_string(cmd)
    lmp.commands_list([f"timestep {dt!r}", "thermo 0", f"run {int(nsteps)}"])

    nlocal = int(lmp.extract_global("nlocal"))
    if nlocal != int(lmp.get_natoms()):
        raise RuntimeError("run_lammps supports one MPI rank only")
    ids = np.array(lmp.numpy.extract_atom("id")[:nlocal], dtype=np.int64)
    order = np.argsort(ids)

    def atom3(name: str) -> FloatArray:
        return _per_atom(lmp, name, nlocal, 3)[order]

    def atom1(name: str) -> FloatArray:
        return _per_atom(lmp, name, nlocal, 1)[order]

    x = atom3("x")
    v = atom3("v")
    omega = atom3("omega")
    f = atom3("f")
    torque = atom3("torque")
    radius = atom1("radius")
    mass = atom1("rmass")

    img_raw = np.array(lmp.numpy.extract_atom("image")[:nlocal], dtype=np.int64)[order]
    bits = int(lmp.extract_setting("IMGBITS"))
    bits2 = int(lmp.extract_setting("IMG2BITS"))
    mask = int(lmp.extract_setting("IMGMASK"))
    imax = int(lmp.extract_setting("IMGMAX"))
    image = np.stack(
        [
            (img_raw & mask) - imax,
            ((img_raw >> bits) & mask) - imax,
            (img_raw >> bits2) - imax,
        ],
        axis=1,
    )
    boxlo, boxhi = lmp.extract_box()[:2]
    prd = np.asarray(boxhi, dtype=np.float64) - np.asarray(boxlo, dtype=np.float64)

    # velocities used by the last force computation: undo the last half kick of nve/sphere
    dtf = 0.5 * dt
    if nsteps > 0:
        v_half = v - dtf * f / mass[:, None]
        omega_half = omega - dtf * torque / (INERTIA_SPHERE * mass * radius**2)[:, None]
    else:
        v_half, omega_half = v.copy(), omega.copy()

    # pair-only re-evaluation: remove walls and gravity, set v(N-1/2), run 0 (setup mode)
    unfix = ([] if not gravity else ["gravity"]) + _fix_ids(walls)
    lmp.commands_list([f"unfix {fid}" for fid in unfix])
    inv = np.argsort(order)  # sorted row -> LAMMPS local index
    lmp.numpy.extract_atom("v")[:nlocal] = v_half[inv]
    lmp.numpy.extract_atom("omega")[:nlocal] = omega_half[inv]
    lmp.commands_list(
        [
            "compute hf_pl all pair/local dist fx fy fz p1 p2 p3 cutoff radius",
            "compute hf_pp all property/local patom1 patom2 cutoff radius",
            "run 0 post no",
        ]
    )
    if int(lmp.extract_global("nlocal")) != nlocal:
        raise RuntimeError("atoms were lost between the run and the pair re-evaluation")
    ids2 = np.array(lmp.numpy.extract_atom("id")[:nlocal], dtype=np.int64)
    order2 = np.argsort(ids2)
    pair_f = _per_atom(lmp, "f", nlocal, 3)[order2]
    pair_torque = _per_atom(lmp, "torque", nlocal, 3)[order2]
    pl = _local_array(lmp, "hf_pl", 7)
    pp = _local_array(lmp, "hf_pp", 2)
    if pl.shape[0] != pp.shape[0]:
        raise RuntimeError(
            "compute pair/local and property/local disagree on the pair count"
        )

    gravity_f = np.zeros_like(f)
    if gravity:
        gravity_f[:, 2] = -mass
    # canonical orientation: c_i < c_j, forces are those on c_i
    c_i = pp[:, 0].astype(np.int64)
    c_j = pp[:, 1].astype(np.int64)
    sign = np.where(c_i < c_j, 1.0, -1.0)[:, None]
    c_fn = sign * pl[:, 1:4]
    c_ft = sign * pl[:, 4:7]
    c_i, c_j = np.minimum(c_i, c_j), np.maximum(c_i, c_j)
    corder = np.lexsort((c_j, c_i))
    out: dict[str, Any] = {
        "step": int(lmp.extract_global("ntimestep")),
        "id": ids[order],
        "x": x,
        "x_unwrapped": x + image * prd,
        "image": image,
        "v": v,
        "omega": omega,
        "v_half": v_half,
        "omega_half": omega_half,
        "radius": radius,
        "mass": mass,
        "f": f,
        "torque": torque,
        "pair_f": pair_f,
        "pair_torque": pair_torque,
        "gravity_f": gravity_f,
        "c_i": c_i[corder],
        "c_j": c_j[corder],
        "c_dist": pl[corder, 0],
        "c_fn": c_fn[corder],
        "c_ft": c_ft[corder],
        "c_f": (c_fn + c_ft)[corder],
    }
    if walls:
        out["wall_f"] = f - pair_f - gravity_f
        out["wall_torque"] = torque - pair_torque
    return out
