"""The cells of the (r, z) grid, the summed quantities per cell, and the azimuth-averaged\nGaussian kernel that smears a grain or a contact over them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import special

FloatArray = NDArray[np.float64]

SUM_KEYS = (
    "mass", "volume",
    "p_r", "p_t", "p_z",
    "k_rr", "k_tt", "k_zz", "k_rz",
    "c_rr", "c_tt", "c_zz", "c_rz", "c_zr",
    "w_rr", "w_tt", "w_zz", "w_rz", "w_zr",
    "t_r", "t_z",
    "f_r", "f_z",
)
"""The summed quantities per cell: mass and volume densities, momentum density p, sum m v v psi
(k), the pairs' contact stress (c), the wall contacts' (w), the walls' traction density (t), the
density of the net force on the grains, gravity included (f: m a; zero in a static packing)."""


# ---- the grid ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """Cell centres of a regular (r, z) grid: r = (i + 1/2) h for i < nr, z = z_lo + (j + 1/2) h."""

    r_max: float
    z_lo: float
    z_hi: float
    h: float

    @property
    def nr(self) -> int:
        return max(1, math.ceil(self.r_max / self.h - 1e-9))

    @property
    def nz(self) -> int:
        return max(1, math.ceil((self.z_hi - self.z_lo) / self.h - 1e-9))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.nr, self.nz)

    @property
    def r(self) -> FloatArray:
        return (np.arange(self.nr) + 0.5) * self.h

    @property
    def z(self) -> FloatArray:
        return self.z_lo + (np.arange(self.nz) + 0.5) * self.h

    def cell_volume(self) -> FloatArray:
        """2 pi r h^2 per cell, (nr, nz)."""
        return np.broadcast_to((2.0 * math.pi * self.r * self.h * self.h)[:, None], self.shape).copy()

    def as_array(self) -> FloatArray:
        return np.array([self.r_max, self.z_lo, self.z_hi, self.h])

    @classmethod
    def from_array(cls, a: Any) -> Grid:
        v = np.asarray(a, dtype=np.float64)
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]))


# ---- the kernel ---------------------------------------------------------------------------------


def _gauss_legendre(q: int) -> tuple[FloatArray, FloatArray]:
    s, wq = np.polynomial.legendre.leggauss(q)
    return 0.5 * (s + 1.0), 0.5 * wq


_BESSEL_U = np.linspace(0.0, 40.0, 80001)
"""sqrt(kappa) of the tabulated exponentially scaled Bessel functions (kappa up to 1600)."""
_BESSEL_TABLE = np.stack([special.ive(n, _BESSEL_U**2) for n in range(3)])
_BESSEL_INV_DU = 1.0 / (_BESSEL_U[1] - _BESSEL_U[0])


def _bessel(n: int, kappa: FloatArray) -> FloatArray:
    """exp(-kappa) I_n(kappa), n = 0, 1, 2: linear interpolation in sqrt(kappa) of a table
    (relative error below 1e-8; scipy's functions are 50x slower), scipy beyond it."""
    x = np.sqrt(kappa) * _BESSEL_INV_DU
    i = np.minimum(x.astype(np.int64), _BESSEL_U.size - 2)
    t = x - i
    tab = _BESSEL_TABLE[n]
    out: FloatArray = tab[i] * (1.0 - t) + tab[i + 1] * t
    far = x > _BESSEL_U.size - 1
    if far.any():
        out[far] = special.ive(n, kappa[far])
    return out


def _splat(
    grid: Grid,
    width: float,
    cutoff: float,
    xs: FloatArray,
    coef: FloatArray,
    period: float | None,
    chunk: int = 2048,
) -> FloatArray:
    """Sum over source points s of the azimuth-averaged kernel times coefficients.

    ``xs``: (S, 3) source points; ``coef``: (3, S, C): for output component c the source adds
    base * (coef[0] I0e + coef[1] I1e + coef[2] I2e)(kappa) to every cell, base = (2 pi
    w^2)^(-3/2) exp(-((r - rho_s)^2 + (z - z_s)^2) / 2 w^2), zero beyond ``cutoff`` widths in
    r or z (``math.inf``: the whole Gaussian). The kernel is a product of a function of r and
    one of z, so the sum is a matrix product per Bessel factor. Returns (C, nr, nz)."""
    nr, nz = grid.shape
    ncomp = coef.shape[2]
    out = np.zeros((nz, nr * ncomp))
    rho = np.hypot(xs[:, 0], xs[:, 1])
    z = xs[:, 2].astype(np.float64)
    if period is not None:
        z = grid.z_lo + np.mod(z - grid.z_lo, period)
    w2 = width * width
    norm = (2.0 * math.pi * w2) ** -1.5
    rc, zc = grid.r, grid.z
    for a in range(0, xs.shape[0], chunk):
        b = min(a + chunk, xs.shape[0])
        dr = rc[None, :] - rho[a:b, None]
        dz = zc[None, :] - z[a:b, None]
        gr = norm * np.exp(-(dr * dr) / (2 * w2))  # (S, nr)
        gz = np.exp(-(dz * dz) / (2 * w2))  # (S, nz)
        if math.isfinite(cutoff):
            gr[np.abs(dr) > cutoff * width] = 0.0
            gz[np.abs(dz) > cutoff * width] = 0.0
        kappa = rc[None, :] * rho[a:b, None] / w2
        for j in range(3):
            c = coef[j, a:b]  # (S, C)
            if not np.any(c):
                continue
            fac = gr * _bessel(j, kappa)  # (S, nr)
            wgt = (fac[:, :, None] * c[:, None, :]).reshape(b - a, nr * ncomp)
            out += gz.T @ wgt  # (nz, S) @ (S, nr C): this way round BLAS is fastest
    return np.transpose(out.reshape(nz, nr, ncomp), (2, 1, 0))


def _basis(xs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """e_r and e_theta at the points' azimuths (on the axis: the x and y axes)."""
    phi = np.arctan2(xs[:, 1], xs[:, 0])
    c, s = np.cos(phi), np.sin(phi)
    zero = np.zeros_like(c)
    return np.column_stack([c, s, zero]), np.column_stack([-s, c, zero])


def _tensor_coef(f: FloatArray, b: FloatArray, er: FloatArray, et: FloatArray) -> FloatArray:
    """Coefficients (3, S, 5) of the rr, tt, zz, rz, zr components of f (x) b, for
    :func:`_splat`: theta-averaging cos^2 -> (I0 + I2)/2, sin^2 -> (I0 - I2)/2, cos -> I1."""
    fr, ft, fz = np.sum(f * er, axis=1), np.sum(f * et, axis=1), f[:, 2]
    br, bt, bz = np.sum(b * er, axis=1), np.sum(b * et, axis=1), b[:, 2]
    trr, ttt = fr * br, ft * bt
    coef = np.zeros((3, f.shape[0], 5))
    coef[0, :, 0] = coef[0, :, 1] = 0.5 * (trr + ttt)
    coef[2, :, 0] = 0.5 * (trr - ttt)
    coef[2, :, 1] = -0.5 * (trr - ttt)
    coef[0, :, 2] = fz * bz
    coef[1, :, 3] = fr * bz
    coef[1, :, 4] = fz * br
    return coef
