"""Uncertainties of time series: blocking and jackknife errors."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]




@dataclass
class BlockResult:
    """Mean of a correlated series and its standard error from block averaging."""

    mean: float
    error: float
    """Standard error of the mean at the chosen blocking level."""
    block_size: int
    """Samples per block at that level."""
    n_blocks: int
    naive_error: float
    """std / sqrt(n): the error if the samples were independent."""
    levels: list[tuple[int, float, float]]
    """(block size, error estimate, error of that estimate) at every blocking level."""

    @property
    def inefficiency(self) -> float:
        """(error / naive error)^2: about 1 + 2 x (integrated autocorrelation time)."""
        return (self.error / self.naive_error) ** 2 if self.naive_error > 0 else 1.0


def block_average(x: ArrayLike, block_size: int | None = None) -> BlockResult:
    """Mean and standard error of a (possibly correlated) 1-D series by block averaging.

    The series is repeatedly halved by averaging neighbouring pairs (Flyvbjerg & Petersen,
    J. Chem. Phys. 91, 461 (1989)); the error at each level is std(block means) /
    sqrt(n_blocks). Without ``block_size`` the level is chosen automatically as the smallest
    block size B with B^3 > 2 n (s_B / s_1)^4 (Lee, Drummond & Needs, PRB 83, 245107 (2011)),
    falling back to the largest level with at least 4 blocks. With ``block_size`` the series is
    cut into blocks of that many samples (the remainder at the end is dropped).
    """
    a = np.asarray(x, dtype=np.float64).ravel()
    n = a.size
    if n == 0:
        return BlockResult(math.nan, math.nan, 0, 0, math.nan, [])
    mean = float(a.mean())
    if n == 1:
        return BlockResult(mean, math.nan, 1, 1, math.nan, [])
    naive = float(a.std(ddof=1) / math.sqrt(n))
    if block_size is not None:
        b = int(block_size)
        if b < 1:
            raise ValueError(f"block_size = {block_size} must be >= 1")
        nb = n // b
        if nb < 2:
            raise ValueError(f"block_size = {b} leaves {nb} block(s) of a series of {n}; need >= 2")
        blocks = a[: nb * b].reshape(nb, b).mean(axis=1)
        err = float(blocks.std(ddof=1) / math.sqrt(nb))
        return BlockResult(mean, err, b, nb, naive, [(b, err, err / math.sqrt(2 * (nb - 1)))])
    levels: list[tuple[int, float, float]] = []
    cur = a
    size = 1
    while cur.size >= 4:
        nb = cur.size
        err = float(cur.std(ddof=1) / math.sqrt(nb))
        levels.append((size, err, err / math.sqrt(2 * (nb - 1))))
        m = nb // 2
        cur = 0.5 * (cur[0 : 2 * m : 2] + cur[1 : 2 * m : 2])
        size *= 2
    s1 = levels[0][1]
    chosen = len(levels) - 1
    for k, (b, err, _) in enumerate(levels):
        ratio = err / s1 if s1 > 0 else 1.0
        if b**3 > 2 * n * ratio**4:
            chosen = k
            break
    b, err, _ = levels[chosen]
    return BlockResult(mean, err, b, n // b, naive, levels)


def jackknife_blocks(
    numer: ArrayLike, denom: ArrayLike, n_blocks: int = 10
) -> tuple[float, float]:
    """Ratio sum(numer) / sum(denom) and its jackknife error over ``n_blocks`` contiguous
    blocks of the entries (e.g. per-frame counts of frames in time order)."""
    nu = np.asarray(numer, dtype=np.float64).ravel()
    de = np.asarray(denom, dtype=np.float64).ravel()
    if nu.shape != de.shape:
        raise ValueError("numer and denom must have the same length")
    tot_n, tot_d = float(nu.sum()), float(de.sum())
    ratio = tot_n / tot_d if tot_d > 0 else math.nan
    k = min(int(n_blocks), nu.size)
    if k < 2:
        return ratio, math.nan
    bounds = np.linspace(0, nu.size, k + 1).round().astype(int)
    bn = np.array([nu[bounds[i] : bounds[i + 1]].sum() for i in range(k)])
    bd = np.array([de[bounds[i] : bounds[i + 1]].sum() for i in range(k)])
    keep = (tot_d - bd) > 0
    loo = (tot_n - bn[keep]) / (tot_d - bd[keep])
    kk = loo.size
    if kk < 2:
        return ratio, math.nan
    err = math.sqrt((kk - 1) / kk * float(np.sum((loo - loo.mean()) ** 2)))
    return ratio, err
