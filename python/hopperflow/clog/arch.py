"""Clog detection and the arch that blocks the outlet, from the grains and their contacts.

Pure functions on numpy arrays (positions, radii, the contact network of
``Simulation.contacts()`` and ``wall_contacts()``), so that they can be tested on hand-built
configurations; :func:`arch_from_sim` and :func:`rest_from_sim` read a running simulation.

**At rest** (:func:`at_rest`): the grains whose centres lie within ``r_f + rest_radius`` of the
aperture centre (0, 0, 0) and above z = -r_i (not falling out) all move slower than
``rest_speed``. With "no grain through the aperture for ``clog.window``" it makes a clog.

**The arch** (:func:`find_arch`), in 3D a dome of grains over the outlet:

1. *the lowest layer over the outlet*: the grains with centres in -r_i < z < ``arch_height``
   whose projection on the aperture plane overlaps the aperture (rho_i < r_f + r_i) and that
   no other grain lies directly beneath: no grain j with z_j < z_i whose disc, seen from
   below, covers i's centre (horizontal distance < r_j). Below these grains there is only
   the wall or the empty outlet;
2. *load-bearing*: a contact carries load when its normal force exceeds ``arch_force``;
   grains of the layer with fewer than two load-bearing contacts among the layer and the wall
   (a wall contact counts as one) are removed, repeatedly, until none is left (dangling ends
   and rattlers carry no load from wall to wall);
3. *from wall to wall*: the connected components of what is left (by load-bearing contacts)
   that hold at least two grains touching the hopper wall; the arch is the largest.

Recorded (:class:`Arch`): the grains, how many, the span (the largest horizontal distance
between two arch grains' centres), the height (highest minus lowest centre), the largest
angle between the bonds from one arch grain to two of its arch neighbours (degrees, in
[0, 180]: 180 for three grains in a straight line; To, Lai & Pak's 2D angle, unsigned in 3D),
whether the outlet below is empty (no grain centre in -d_max < z < the arch's lowest centre
over the opening), and whether the arch covers the outlet (no point of the aperture disc,
seen from below, left open wide enough for the smallest grain: a grid of points).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Arch", "arch_from_sim", "at_rest", "find_arch", "lowest_layer", "rest_from_sim", "wrapped_z"]

FloatArray = NDArray[np.float64]


@dataclass
class Arch:
    """The arch of a clog (see the module doc). Lengths in d, angles in degrees."""

    ids: NDArray[np.uint64]
    """Grain ids of the arch, increasing."""
    wall_ids: NDArray[np.uint64]
    """Those that touch the hopper wall (its feet)."""
    n: int
    span: float
    height: float
    max_angle: float
    """Largest angle between the bonds to two arch neighbours of one arch grain (nan: none has two)."""
    below_empty: bool
    covers: bool
    """No gap in the arch's projection onto the aperture through which the smallest grain fits."""

    def record(self) -> dict[str, Any]:
        """Scalars for the clog table (no ids)."""
        d = asdict(self)
        d.pop("ids")
        d.pop("wall_ids")
        d["n_wall"] = int(self.wall_ids.size)
        return d


def wrapped_z(z: FloatArray, height: float) -> FloatArray:
    """Heights in [-height/2, height/2): a grain just through the aperture has z < 0, not z ~ height."""
    zm = np.mod(z, height)
    out: FloatArray = np.where(zm >= 0.5 * height, zm - height, zm)
    return out


def at_rest(
    x: FloatArray, v: FloatArray, radius: FloatArray, *, r_f: float, rest_radius: float, rest_speed: float
) -> tuple[bool, float, int]:
    """(at rest?, the fastest speed among them, how many) of the grains near the aperture:
    centres within ``r_f + rest_radius`` of (0, 0, 0), above z = -r_i. ``x`` with wrapped z."""
    near = (np.linalg.norm(x, axis=1) < r_f + rest_radius) & (x[:, 2] > -radius)
    if not np.any(near):
        return True, 0.0, 0
    vmax = float(np.linalg.norm(v[near], axis=1).max())
    return vmax < rest_speed, vmax, int(near.sum())


def lowest_layer(x: FloatArray, radius: FloatArray, *, r_f: float, arch_height: float) -> NDArray[np.bool_]:
    """Mask of the grains of step 1 of the module doc: over the outlet, nothing directly below."""
    z = x[:, 2]
    rho = np.hypot(x[:, 0], x[:, 1])
    cand = (z > -radius) & (z < arch_height) & (rho < r_f + radius)
    region = (z > -radius) & (z < arch_height + 1.0)  # possible shadows
    ci, ri = np.flatnonzero(cand), np.flatnonzero(region)
    if ci.size == 0:
        return cand
    dxy = np.hypot(x[ci, None, 0] - x[None, ri, 0], x[ci, None, 1] - x[None, ri, 1])
    below = z[None, ri] < z[ci, None] - 1e-9
    shadow = below & (dxy < radius[None, ri])
    out = np.zeros(x.shape[0], dtype=bool)
    out[ci] = ~shadow.any(axis=1)
    return out


def _angles(xa: FloatArray, nbrs: list[list[int]]) -> float:
    best = math.nan
    for i, nb in enumerate(nbrs):
        if len(nb) < 2:
            continue
        b = xa[nb] - xa[i]
        b /= np.linalg.norm(b, axis=1)[:, None]
        c = np.clip(b @ b.T, -1.0, 1.0)
        iu = np.triu_indices(len(nb), 1)
        a = float(np.degrees(np.arccos(c[iu].min())))
        best = a if math.isnan(best) else max(best, a)
    return best


def _covers(xa: FloatArray, ra: FloatArray, r_f: float, r_pass: float, grid: int = 41) -> bool:
    """No point of the aperture disc at least ``r_pass`` from the rim and from every arch disc."""
    if r_f <= r_pass:
        return True
    s = np.linspace(-r_f, r_f, grid)
    px, py = np.meshgrid(s, s)
    p = np.stack([px.ravel(), py.ravel()], axis=1)
    p = p[np.hypot(p[:, 0], p[:, 1]) <= r_f - r_pass]
    if p.size == 0:
        return True
    if xa.shape[0] == 0:
        return False
    dist = np.hypot(p[:, None, 0] - xa[None, :, 0], p[:, None, 1] - xa[None, :, 1]) - ra[None, :]
    return bool(np.all(dist.min(axis=1) < r_pass))


def find_arch(
    ids: NDArray[Any],
    x: FloatArray,
    radius: FloatArray,
    contacts: dict[str, NDArray[Any]],
    wall_touching: NDArray[Any],
    *,
    r_f: float,
    arch_height: float,
    arch_force: float = 0.0,
) -> Arch | None:
    """The arch over the outlet (module doc), or None when no load-bearing structure joins the
    wall to the wall over it.

    ``ids``, ``x`` (z wrapped as :func:`wrapped_z`), ``radius``: every grain; ``contacts``:
    ``id_i``, ``id_j``, ``fnorm`` of the grain-grain contacts; ``wall_touching``: ids of the
    grains touching the hopper wall with a normal force above ``arch_force``."""
    ids = np.asarray(ids, dtype=np.uint64)
    layer = lowest_layer(x, radius, r_f=r_f, arch_height=arch_height)
    li = np.flatnonzero(layer)
    if li.size < 2:
        return None
    local = {int(ids[k]): n for n, k in enumerate(li)}
    touching = {int(w) for w in np.asarray(wall_touching).tolist()}
    walled = np.array([int(ids[k]) in touching for k in li], dtype=bool)
    nbrs: list[set[int]] = [set() for _ in li]
    ci = np.asarray(contacts["id_i"], dtype=np.uint64)
    cj = np.asarray(contacts["id_j"], dtype=np.uint64)
    fn = np.asarray(contacts["fnorm"], dtype=np.float64)
    for a, b, f in zip(ci.tolist(), cj.tolist(), fn.tolist(), strict=True):
        if f <= arch_force:
            continue
        ia, ib = local.get(a), local.get(b)
        if ia is not None and ib is not None and ia != ib:
            nbrs[ia].add(ib)
            nbrs[ib].add(ia)
    alive = np.ones(li.size, dtype=bool)
    changed = True
    while changed:
        changed = False
        for n in range(li.size):
            if alive[n] and len([m for m in nbrs[n] if alive[m]]) + int(walled[n]) < 2:
                alive[n] = False
                changed = True
    best: list[int] = []
    seen = np.zeros(li.size, dtype=bool)
    for n in range(li.size):
        if not alive[n] or seen[n]:
            continue
        comp, stack = [], [n]
        seen[n] = True
        while stack:
            m = stack.pop()
            comp.append(m)
            for q in nbrs[m]:
                if alive[q] and not seen[q]:
                    seen[q] = True
                    stack.append(q)
        if int(walled[comp].sum()) >= 2 and len(comp) > len(best):
            best = comp
    if not best:
        return None
    best.sort(key=lambda m: int(ids[li[m]]))
    rows = li[best]
    xa, ra = x[rows], radius[rows]
    pos = {m: k for k, m in enumerate(best)}
    anbrs = [[pos[q] for q in sorted(nbrs[m]) if q in pos] for m in best]
    dxy = np.hypot(xa[:, None, 0] - xa[None, :, 0], xa[:, None, 1] - xa[None, :, 1])
    over = np.hypot(xa[:, 0], xa[:, 1]) < r_f
    z_floor = float(xa[over, 2].min()) if np.any(over) else float(xa[:, 2].min())
    rho_all = np.hypot(x[:, 0], x[:, 1])
    d_max = 2.0 * float(radius.max())
    below = (rho_all < r_f) & (x[:, 2] > -d_max) & (x[:, 2] < z_floor - 1e-9)
    below[rows] = False
    return Arch(
        ids=ids[rows].copy(),
        wall_ids=ids[rows][walled[best]].copy(),
        n=len(best),
        span=float(dxy.max()),
        height=float(xa[:, 2].max() - xa[:, 2].min()),
        max_angle=_angles(xa, anbrs),
        below_empty=not bool(np.any(below)),
        covers=_covers(xa, ra, r_f, float(radius.min())),
    )


def _state(sim: Any, height: float) -> tuple[NDArray[np.uint64], FloatArray, FloatArray, FloatArray]:
    ids = np.asarray(sim.get("id"))
    x = np.asarray(sim.get("x_unwrapped"), dtype=np.float64).copy()
    x[:, 2] = wrapped_z(x[:, 2], height)
    return ids, x, np.asarray(sim.get("v")), np.asarray(sim.get("radius"))


def rest_from_sim(
    sim: Any, height: float, *, r_f: float, rest_radius: float, rest_speed: float
) -> tuple[bool, float, int]:
    """:func:`at_rest` on a running ``Simulation`` (box periodic in z over [0, height])."""
    _, x, v, r = _state(sim, height)
    return at_rest(x, v, r, r_f=r_f, rest_radius=rest_radius, rest_speed=rest_speed)


def arch_from_sim(
    sim: Any,
    height: float,
    hopper_wall: int | None,
    *,
    r_f: float,
    arch_height: float,
    arch_force: float = 0.0,
) -> Arch | None:
    """:func:`find_arch` on a running ``Simulation``; ``hopper_wall``: the hopper wall's id
    (None: any wall)."""
    ids, x, _, r = _state(sim, height)
    wc = sim.wall_contacts()
    sel = np.asarray(wc["fnorm"]) > arch_force
    if hopper_wall is not None:
        sel &= np.asarray(wc["wall"]) == hopper_wall
    return find_arch(
        ids,
        x,
        r,
        sim.contacts(),
        np.asarray(wc["id"])[sel],
        r_f=r_f,
        arch_height=arch_height,
        arch_force=arch_force,
    )
