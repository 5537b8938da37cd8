"""The tracer band's descent (Fig. 1): does it move as a plug in the cylinder, and is it drawn
out in the funnel?

The band is a set of grains tagged at one time (the paper's 120 d < z < 130 d) whose positions
are recorded at later times. In the cylinder a plug moves every grain of the interior by the
same distance, so the spread of the interior's descent stays a small part of the descent itself
once the band has moved on by more than its own thickness; the layer at the wall lags. In the funnel the plug
breaks up and the grains near the axis run ahead of those near the cone's wall, which draws the
band into a V: the band's height rises from the axis towards the wall. Its rise across the
funnel's width, from a straight-line fit of height against the relative radius r / R(z), is the
measure of that; the vertical stretch alone is not, since any flow into a narrowing cone
stretches a band. Grains that have left through the aperture and come back on top of the pile
(the box is periodic in z) are recognised by their height having risen since the frame before
and are left out from then on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hopperflow.analysis.space import wall_radius
from hopperflow.analysis.uncertainty import FloatArray

#: A band moves as a plug when the interquartile range of its interior's descent stays under
#: this fraction of the median descent (the interior's speeds agree within about 5 %).
PLUG_SPREAD = 0.05
#: The band counts as drawn out when its height rises across the funnel by more than its own
#: thickness at tagging (the 10-90 % range of its heights) times this factor.
DRAWN_FACTOR = 1.0
#: The fewest grains a frame's statistic is taken over.
MIN_GRAINS = 20


@dataclass(frozen=True)
class BandFrame:
    """One recorded time of the band. Distances in d; "interior" is farther than ``interior``
    from the wall, "wall layer" within ``wall_layer`` of it; the band's grains that have been
    through the aperture since tagging are in ``n_through`` and nowhere else."""

    time: float
    n_through: int
    n_cylinder: int
    """on their first descent, above the funnel (z > z_f)"""
    n_funnel: int
    median_z: float
    """of the grains on their first descent"""
    descent: float
    """median descent since tagging of the interior grains in the cylinder (nan if under
    ``MIN_GRAINS``)"""
    descent_spread: float
    """interquartile range of that descent"""
    wall_ratio: float
    """median descent of the cylinder's wall layer over the interior's"""
    funnel_rise: float
    """rise of the band's height from the axis to the cone's wall, from a straight-line fit of z
    against r / R(z) over the funnel's interior grains (nan if under ``MIN_GRAINS``)"""
    funnel_rise_err: float
    """the fit's standard error of that rise"""


@dataclass(frozen=True)
class BandDescent:
    frames: list[BandFrame]
    thickness: float
    """10-90 % range of the band's heights at tagging"""
    plug: bool | None
    """the interior's descent spread stays under ``PLUG_SPREAD`` of its descent in every frame
    with the band in the cylinder (at most 5 % of it in the funnel) that has moved on by at
    least its thickness; None when no frame qualifies"""
    drawn_out: bool | None
    """True when in some frame with at least ``MIN_GRAINS`` interior grains in the funnel the band
    rises across the funnel by more than ``DRAWN_FACTOR`` times its thickness, by over twice the
    rise's standard error; False when in every such frame it rises by less, by over twice that
    error; None when no frame has that many grains there or the rises cannot tell"""


def band_descent(
    frames: Sequence[tuple[float, FloatArray]],
    *,
    radius: float,
    r_f: float,
    z_f: float,
    interior: float = 1.5,
    wall_layer: float = 1.0,
) -> BandDescent:
    """The band's descent from its frames ``(time, x)`` (x: (n, 3), the same grains in the same
    order in every frame, the first frame at tagging) in a hopper of cylinder radius ``radius``
    over a cone from ``r_f`` at z = 0 to ``radius`` at ``z_f``, its axis at x = y = 0."""
    if not frames:
        raise ValueError("band_descent: frames is empty; give at least the frame at tagging")
    x0 = np.asarray(frames[0][1], dtype=np.float64)
    z0 = x0[:, 2]
    thickness = float(np.percentile(z0, 90) - np.percentile(z0, 10)) if z0.size else math.nan
    through = np.zeros(z0.size, dtype=bool)
    z_prev = z0
    rows: list[BandFrame] = []
    for t, xs in frames:
        x = np.asarray(xs, dtype=np.float64)
        if x.shape != x0.shape:
            raise ValueError(f"band_descent: the frame at t = {t:g} has shape {x.shape}, the first {x0.shape}")
        z = x[:, 2]
        through |= z > z_prev + 1.0
        z_prev = z
        r = np.hypot(x[:, 0], x[:, 1])
        wall_r = wall_radius(z, radius=radius, r_f=r_f, z_f=z_f)
        first = ~through
        cyl, fun = first & (z >= z_f), first & (z < z_f)
        inner = wall_r - r > interior
        wall = wall_r - r < wall_layer
        down = z0 - z
        c_in, c_wall, f_in = cyl & inner, cyl & wall, fun & inner
        descent = spread = ratio = rise = rise_err = math.nan
        if c_in.sum() >= MIN_GRAINS:
            descent = float(np.median(down[c_in]))
            q1, q3 = np.percentile(down[c_in], [25, 75])
            spread = float(q3 - q1)
            if c_wall.sum() >= MIN_GRAINS and descent > 0:
                ratio = float(np.median(down[c_wall])) / descent
        if f_in.sum() >= MIN_GRAINS:
            rho = r[f_in] / wall_r[f_in]
            if np.ptp(rho) > 0:
                coef, cov = np.polyfit(rho, z[f_in], 1, cov=True)
                rise, rise_err = float(coef[0]), float(np.sqrt(cov[0, 0]))
        rows.append(BandFrame(
            time=float(t), n_through=int(through.sum()), n_cylinder=int(cyl.sum()), n_funnel=int(fun.sum()),
            median_z=float(np.median(z[first])) if first.any() else math.nan,
            descent=descent, descent_spread=spread, wall_ratio=ratio, funnel_rise=rise,
            funnel_rise_err=rise_err,
        ))
    in_cyl = [f for f in rows[1:] if f.n_funnel <= 0.05 * max(f.n_cylinder + f.n_funnel, 1)
              and math.isfinite(f.descent) and f.descent >= thickness]
    plug = all(f.descent_spread < PLUG_SPREAD * f.descent for f in in_cyl) if in_cyl else None
    in_fun = [f for f in rows[1:] if math.isfinite(f.funnel_rise)]
    limit = DRAWN_FACTOR * thickness
    over = [f.funnel_rise - 2 * f.funnel_rise_err > limit for f in in_fun]
    under = [f.funnel_rise + 2 * f.funnel_rise_err < limit for f in in_fun]
    drawn = True if any(over) else (False if in_fun and all(under) else None)
    return BandDescent(rows, thickness, plug, drawn)
