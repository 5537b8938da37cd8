"""Coarse-grained continuum fields in axisymmetric (r, z) coordinates (Goldhirsch, Granular
Matter 12, 239, 2010; Weinhart et al., Granular Matter 14, 289, 2012; what MercuryCG computes
with its ``RZ`` coordinates and a Gaussian kernel).

Each grain i (mass m_i, centre r_i, velocity v_i) and each contact c (force f_c on grain i,
branch vector b_c: from grain j to grain i for a pair, b = r_i - r_j; from the contact point
on the wall to the grain centre for a wall contact) is smeared with a 3-D Gaussian of width w,

    psi(x) = (2 pi w^2)^(-3/2) exp(-|x|^2 / (2 w^2))     (optionally cut off at ``cutoff`` w),

and the fields are averaged over the azimuth theta about the hopper axis, exactly: with
kappa = r rho_i / w^2 (rho_i the grain's distance from the axis, r the field point's),
(1/2pi) int psi dtheta = (2 pi w^2)^(-3/2) exp(-((r - rho_i)^2 + (z - z_i)^2) / 2w^2) I0e(kappa),
and the cylindrical components of vectors and tensors, whose basis turns with theta, bring in
I1e and I2e (scipy's exponentially scaled Bessel functions). The fields, at the grid's cell
centres (r, z), in units of d, m, g, tau:

- density rho = sum m_i psi, volume fraction phi = sum V_i psi (V_i the grain's volume);
- momentum density p = sum m_i v_i psi, velocity V = p / rho (components r, theta, z);
- kinetic stress sigma^k = sum m_i v_i v_i psi - rho V V (over a time window: the sums
  averaged, then V from the averaged p and rho, so that the fluctuations include the
  temporal ones about the mean flow);
- contact stress sigma^c = sum_c f_c (x) b_c int_0^1 psi(x - r_i + s b_c) ds, the pairs' and
  the wall contacts' terms kept apart (``sigma_pair``, ``sigma_wall``); compressive is
  positive; the line integral by Gauss-Legendre quadrature along the branch;
- the walls' traction density t = sum_walls f_c psi(x - x_c), x_c the contact point on the
  wall (the force the walls exert, smeared where they exert it).

With these definitions the momentum balance is an identity of the coarse graining:

    d(p)/dt + div(sum m v v psi) + div(sigma^c) = rho g + t,

so in a static packing div(sigma) = rho g wherever the walls are farther than a few w, and
in steady flow div(rho V V + sigma^k + sigma^c) = rho g + t. :func:`momentum_residual`
evaluates it on the grid (fourth-order differences, in cylindrical coordinates with the hoop
terms). Components kept: rr, tt (theta theta), zz, rz and zr (the contact stress is not
symmetric with friction); in a flow without swirl the others vanish on average.

Where the data come from: :func:`frame_sums` takes one engine state (a ``Simulation``, e.g.
restored from a checkpoint: :func:`sums_from_checkpoint`) or arrays from snapshot files
(:func:`frame_sums` with ``x``, ``v``, ``radius``, ``mass``; snapshot files hold no contacts,
so from them only rho, phi, V and sigma^k); :class:`FieldRecorder` is an observer of
:mod:`hopperflow.protocol` that sums frames during a run (a :class:`hopperflow.measure.Measurement`:
a window, chunks that survive checkpoints and resumes), written to ``measure/fields.npz``;
:func:`load_fields` reads it back and :meth:`Sums.fields` turns sums into :class:`Fields`.

Checks of what is known (``tests/test_fields.py``, and the report on the reproduction's settled
packing): the integral of rho over the grid is the total mass; in a settled packing
div(sigma) = rho g away from the free surface; sigma_zz saturates with depth in the cylinder
(:func:`janssen_fit`); V_z agrees with the binned v_z(r) profiles (:func:`binned_velocity`).

The package's modules, each importing only those above it: :mod:`.grid`,
:mod:`.continuum`, :mod:`.sums` and :mod:`.recorder`.
"""

from __future__ import annotations

from hopperflow.fields.continuum import (
    Fields,
    Janssen,
    binned_velocity,
    janssen_fit,
    momentum_residual,
    vol_r,
)
from hopperflow.fields.grid import (
    SUM_KEYS,
    Grid,
)
from hopperflow.fields.recorder import (
    FieldRecorder,
    load_fields,
    recorders,
    sums_of_frames,
)
from hopperflow.fields.sums import (
    Sums,
    frame_sums,
    grid_for,
    sums_from_checkpoint,
    wall_contact_points,
)

__all__ = [
    "SUM_KEYS",
    "FieldRecorder",
    "Fields",
    "Grid",
    "Janssen",
    "Sums",
    "binned_velocity",
    "frame_sums",
    "grid_for",
    "janssen_fit",
    "load_fields",
    "momentum_residual",
    "recorders",
    "sums_from_checkpoint",
    "sums_of_frames",
    "vol_r",
    "wall_contact_points",
]
