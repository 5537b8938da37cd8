//! Neighbor search: a cell list, and from it a Verlet half list with a skin (pairs i < j by
//! array index whose centres are within R_i + R_j + skin). The list is rebuilt only when some
//! grain has moved more than half the skin since the last build, which guarantees that every
//! touching pair is in it. A brute-force oracle is kept for tests.
//!
//! The list is built in parallel but its content and order are a function of the positions
//! alone (each grain's partners in ascending index), so results do not depend on threads.

pub mod candidates;

use crate::cpu::Kernels;
use crate::domain::{Layers, SimBox};
use crate::vec3::{dot, V3};
use rayon::prelude::*;

/// Half list in compressed-row form: the partners of grain i are `nbr[start[i]..start[i+1]]`,
/// all with index > i, ascending.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HalfList {
    pub start: Vec<u32>,
    pub nbr: Vec<u32>,
}

impl HalfList {
    pub fn n_pairs(&self) -> usize {
        self.nbr.len()
    }

    /// The pair (i, j) of pair slot `p` for each slot, in slot order.
    pub fn pairs(&self) -> Vec<(u32, u32)> {
        self.owners()
            .into_iter()
            .zip(self.nbr.iter().copied())
            .collect()
    }

    /// The first grain i of each pair slot, in slot order.
    pub fn owners(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.nbr.len());
        for (i, w) in self.start.windows(2).enumerate() {
            out.resize(out.len() + (w[1] - w[0]) as usize, i as u32);
        }
        out
    }
}

/// A uniform grid of cells at least `cell` wide covering the box.
#[derive(Debug, Clone)]
struct Grid {
    dims: [usize; 3],
    inv_width: [f64; 3],
    lo: V3,
    periodic: [bool; 3],
}

impl Grid {
    fn new(b: &SimBox, cell: f64) -> Self {
        let mut dims = [1usize; 3];
        let mut inv_width = [0.0; 3];
        for a in 0..3 {
            let l = b.length(a);
            let n = ((l / cell).floor() as usize).clamp(1, 1 << 20);
            dims[a] = n;
            inv_width[a] = n as f64 / l;
        }
        // Keep the grid to a sane number of cells for huge, sparse boxes.
        while dims.iter().product::<usize>() > 64_000_000 {
            for a in 0..3 {
                dims[a] = (dims[a] / 2).max(1);
                inv_width[a] = dims[a] as f64 / b.length(a);
            }
        }
        Self {
            dims,
            inv_width,
            lo: b.lo,
            periodic: b.periodic,
        }
    }

    #[inline]
    fn coord(&self, x: V3) -> [usize; 3] {
        let mut c = [0usize; 3];
        for a in 0..3 {
            let f = ((x[a] - self.lo[a]) * self.inv_width[a]).floor();
            // Grains outside a non-periodic box (or not yet wrapped) go to the edge cells;
            // clamping only brings cells closer, so no pair is lost.
            c[a] = if f < 0.0 {
                0
            } else {
                (f as usize).min(self.dims[a] - 1)
            };
        }
        c
    }

    #[inline]
    fn flat(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    fn n_cells(&self) -> usize {
        self.dims.iter().product()
    }

    /// Distinct neighbor cells of cell `c` (itself included), in a fixed order.
    fn stencil(&self, c: [usize; 3], out: &mut Vec<usize>) {
        out.clear();
        let mut ranges: [[Option<usize>; 3]; 3] = [[None; 3]; 3];
        for a in 0..3 {
            let n = self.dims[a] as isize;
            for (s, off) in [-1isize, 0, 1].iter().enumerate() {
                let v = c[a] as isize + off;
                ranges[a][s] = if v >= 0 && v < n {
                    Some(v as usize)
                } else if self.periodic[a] {
                    Some(((v % n + n) % n) as usize)
                } else {
                    None
                };
            }
        }
        for cz in ranges[2].iter().flatten() {
            for cy in ranges[1].iter().flatten() {
                for cx in ranges[0].iter().flatten() {
                    out.push(self.flat([*cx, *cy, *cz]));
                }
            }
        }
        out.sort_unstable();
        out.dedup();
    }
}

/// A permutation that orders grains by the cell they fall in (z, then y, then x; ascending
/// index within a cell), so that neighbors are close in memory. A function of the positions
/// alone, hence deterministic.
pub fn cell_order(b: &SimBox, x: &[V3], radius: &[f64], skin: f64) -> Vec<usize> {
    let rmax = radius.iter().cloned().fold(0.0, f64::max);
    cell_order_by(b, x, 2.0 * rmax + skin)
}

/// [`cell_order`] on cells at least `cell` wide (twice the largest radius of all processes'
/// grains plus the skin, where the box is split).
pub fn cell_order_by(b: &SimBox, x: &[V3], cell: f64) -> Vec<usize> {
    let grid = Grid::new(b, cell);
    let keys: Vec<usize> = x.par_iter().map(|&xi| grid.flat(grid.coord(xi))).collect();
    let mut perm: Vec<usize> = (0..x.len()).collect();
    perm.par_sort_by_key(|&k| (keys[k], k));
    perm
}

/// Build the half list of all pairs with |x_i - x_j| < R_i + R_j + skin (on the first CPU
/// path of `cpu::candidates`).
pub fn build_half_list(b: &SimBox, x: &[V3], radius: &[f64], skin: f64) -> HalfList {
    build_half_list_on(Kernels::preferred(), b, x, radius, skin)
}

/// [`build_half_list`] on the CPU path `k` (its vector distance tests where it has them):
/// the same list on every path (the tests below compare them).
pub fn build_half_list_on(k: Kernels, b: &SimBox, x: &[V3], radius: &[f64], skin: f64) -> HalfList {
    let rmax = radius.iter().cloned().fold(0.0, f64::max);
    build_half_list_by(k, b, x, radius, skin, 2.0 * rmax + skin)
}

/// The layers along z of the cells at least `cell` wide (the slabs of a split box are cut
/// between them).
pub fn z_layers(b: &SimBox, cell: f64) -> Layers {
    let g = Grid::new(b, cell);
    Layers {
        n: g.dims[2],
        lo: g.lo[2],
        inv_width: g.inv_width[2],
    }
}

/// [`build_half_list_on`] on cells at least `cell` wide (at least twice the largest radius
/// plus the skin).
pub fn build_half_list_by(
    k: Kernels,
    b: &SimBox,
    x: &[V3],
    radius: &[f64],
    skin: f64,
    cell: f64,
) -> HalfList {
    let n = x.len();
    let grid = Grid::new(b, cell);
    let cells: Vec<usize> = x.par_iter().map(|&xi| grid.flat(grid.coord(xi))).collect();
    // Counting sort of grains into cells (stable: ascending index within a cell).
    let nc = grid.n_cells();
    let mut cstart = vec![0u32; nc + 1];
    for &c in &cells {
        cstart[c + 1] += 1;
    }
    for c in 0..nc {
        cstart[c + 1] += cstart[c];
    }
    let mut fill = cstart.clone();
    let mut items = vec![0u32; n];
    for (i, &c) in cells.iter().enumerate() {
        items[fill[c] as usize] = i as u32;
        fill[c] += 1;
    }
    if cells.windows(2).all(|w| w[0] <= w[1]) {
        return half_list_sorted(b, x, radius, skin, &grid, &cstart, k);
    }
    let lists: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .map_init(Vec::new, |stencil, i| {
            let xi = x[i];
            let ri = radius[i];
            grid.stencil(grid.coord(xi), stencil);
            let mut mine = Vec::new();
            for &c in stencil.iter() {
                for &j in &items[cstart[c] as usize..cstart[c + 1] as usize] {
                    if (j as usize) <= i {
                        continue;
                    }
                    let d = b.delta(xi, x[j as usize]);
                    let cut = ri + radius[j as usize] + skin;
                    if dot(d, d) < cut * cut {
                        mine.push(j);
                    }
                }
            }
            mine.sort_unstable();
            mine
        })
        .collect();
    let mut start = Vec::with_capacity(n + 1);
    start.push(0u32);
    let mut total = 0u32;
    for l in &lists {
        total += l.len() as u32;
        start.push(total);
    }
    let mut nbr = Vec::with_capacity(total as usize);
    for l in lists {
        nbr.extend_from_slice(&l);
    }
    HalfList { start, nbr }
}

/// The half list when the grains are already in cell order (as the engine keeps them): a
/// cell's grains are then one index range, every partner j > i of a grain lies in its own
/// cell after it or in a neighbor cell of larger flat index, and visiting those cells in
/// ascending order yields the partners already sorted. Half the distance tests of the
/// general path, one stencil per cell instead of per grain, no per-grain allocation; the
/// same list.
///
/// Neighbor cells of consecutive flat index are one index range of grains, so a grain's
/// candidates are a few ranges (five inside the grid: the rest of its own cell with the
/// next, and four rows of three cells). Inside the grid the ranges and the minimum image
/// are known without the general stencil: a neighbor in an adjacent cell, not wrapped, lies
/// less than two cells away, under half a periodic length of four cells or more, so the
/// plain difference is the minimum image.
fn half_list_sorted(
    b: &SimBox,
    x: &[V3],
    radius: &[f64],
    skin: f64,
    grid: &Grid,
    cstart: &[u32],
    kernels: Kernels,
) -> HalfList {
    let nc = grid.n_cells();
    let [dx, dy, dz] = grid.dims;
    // The distance tests eight at a time where the CPU can (the same list).
    #[cfg(target_arch = "x86_64")]
    let simd = kernels.avx512() && radius.len() == x.len() && 3 * x.len() + 23 <= i32::MAX as usize;
    #[cfg(not(target_arch = "x86_64"))]
    let _ = kernels;
    // (At least four cells along a periodic axis, three along any, for the inner path.)
    let inner_ok = (0..3).all(|a| grid.dims[a] >= if grid.periodic[a] { 4 } else { 3 });
    let chunks: Vec<(Vec<u32>, Vec<u32>)> = (0..nc)
        .into_par_iter()
        .with_min_len(64)
        .fold(
            || (Vec::new(), Vec::new(), Vec::new(), Vec::new()),
            |(mut counts, mut nbr, mut stencil, mut ranges), c| {
                let (c0, c1) = (cstart[c] as usize, cstart[c + 1] as usize);
                if c0 == c1 {
                    return (counts, nbr, stencil, ranges);
                }
                let cc = [c % dx, (c / dx) % dy, c / (dx * dy)];
                let inner = inner_ok
                    && (1..dx - 1).contains(&cc[0])
                    && (1..dy - 1).contains(&cc[1])
                    && (1..dz - 1).contains(&cc[2]);
                // Later cells as ranges of flat indices [a, b), ascending, merged where
                // consecutive (the grain's own cell comes first, from the grain on).
                ranges.clear();
                if inner {
                    let row = |k: usize| (k - 1, k + 2);
                    ranges.push((c, c + 2));
                    ranges.push(row(c + dx));
                    let up = c + dx * dy;
                    ranges.extend([row(up - dx), row(up), row(up + dx)]);
                } else {
                    grid.stencil(cc, &mut stencil);
                    ranges.push((c, c + 1));
                    for &c2 in stencil.iter().filter(|&&c2| c2 > c) {
                        match ranges.last_mut() {
                            Some(r) if r.1 == c2 => r.1 = c2 + 1,
                            _ => ranges.push((c2, c2 + 1)),
                        }
                    }
                }
                for i in c0..c1 {
                    let (xi, ri) = (x[i], radius[i]);
                    let before = nbr.len();
                    for (k, &(a, bb)) in ranges.iter().enumerate() {
                        let j0 = if k == 0 { i + 1 } else { cstart[a] as usize };
                        let j1 = cstart[bb] as usize;
                        #[cfg(target_arch = "x86_64")]
                        if simd {
                            // SAFETY: the CPU has AVX-512 F and VL (`simd`), j1 <= n
                            // (cell starts), and 3 n + 23 fits an i32 (`simd`).
                            unsafe {
                                push_close_avx512(
                                    &mut nbr,
                                    xi,
                                    ri,
                                    skin,
                                    j0..j1,
                                    x,
                                    radius,
                                    b,
                                    inner,
                                )
                            };
                            continue;
                        }
                        if inner {
                            push_close(&mut nbr, xi, ri, skin, j0..j1, x, radius, |a, b| {
                                [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
                            });
                        } else {
                            push_close(&mut nbr, xi, ri, skin, j0..j1, x, radius, |a, c| {
                                b.delta(a, c)
                            });
                        }
                    }
                    counts.push((nbr.len() - before) as u32);
                }
                (counts, nbr, stencil, ranges)
            },
        )
        .map(|(counts, nbr, _, _)| (counts, nbr))
        .collect();
    let total: usize = chunks.iter().map(|c| c.1.len()).sum();
    let mut start = Vec::with_capacity(x.len() + 1);
    start.push(0u32);
    let mut nbr = Vec::with_capacity(total);
    for (counts, part) in chunks {
        for k in counts {
            start.push(start.last().copied().unwrap_or(0) + k);
        }
        nbr.extend_from_slice(&part);
    }
    HalfList { start, nbr }
}

/// Append to `nbr` the grains j of `js` within R_i + R_j + skin of `xi` (`delta`: the
/// separation). Every j is written at the next place and the place advances only if j is
/// close: no branch on the distance test, which is a coin flip in a dense packing.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn push_close(
    nbr: &mut Vec<u32>,
    xi: V3,
    ri: f64,
    skin: f64,
    js: std::ops::Range<usize>,
    x: &[V3],
    radius: &[f64],
    delta: impl Fn(V3, V3) -> V3,
) {
    let mut k = nbr.len();
    nbr.resize(k + js.len() + 1, 0);
    for (xj, (rj, j)) in x[js.clone()].iter().zip(radius[js.clone()].iter().zip(js)) {
        let d = delta(xi, *xj);
        let cut = ri + rj + skin;
        nbr[k] = j as u32;
        k += (dot(d, d) < cut * cut) as usize;
    }
    nbr.truncate(k);
}

/// [`push_close`] eight grains at a time: their positions gathered (three vectors of the
/// eight consecutive grains' coordinates), the same separation (the plain difference with
/// `inner`, else the minimum image, as `SimBox::delta`) and the same test, the close
/// grains' indices compressed into the list's next places.
///
/// # Safety
/// The CPU must have AVX-512 F and VL; `js.end <= x.len() == radius.len()` and
/// 3 x.len() + 23 fits an i32 (the gathers then read only inside `x`: masked-off lanes
/// read nothing).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
#[allow(clippy::too_many_arguments)]
unsafe fn push_close_avx512(
    nbr: &mut Vec<u32>,
    xi: V3,
    ri: f64,
    skin: f64,
    js: std::ops::Range<usize>,
    x: &[V3],
    radius: &[f64],
    b: &SimBox,
    inner: bool,
) {
    use std::arch::x86_64::*;
    let (j0, j1) = (js.start, js.end.min(x.len()).min(radius.len()));
    if j0 >= j1 {
        return;
    }
    let mut k = nbr.len();
    // (Eight spare places: each group stores eight lanes.)
    nbr.resize(k + (j1 - j0) + 8, 0);
    let off = _mm256_setr_epi32(0, 3, 6, 9, 12, 15, 18, 21);
    let step8 = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let z = _mm512_setzero_pd();
    let mut j = j0;
    while j < j1 {
        let m = crate::cpu::lanes_below(j1 - j);
        let base = x.as_ptr().add(j) as *const f64;
        let mut d = [z; 3];
        for (a, da) in d.iter_mut().enumerate() {
            let xj = _mm512_mask_i32gather_pd::<8>(z, m, off, base.add(a));
            let v = _mm512_sub_pd(_mm512_set1_pd(xi[a]), xj);
            *da = if !inner && b.periodic[a] {
                crate::domain::min_image_512(v, b.length(a))
            } else {
                v
            };
        }
        let rsq = _mm512_add_pd(
            _mm512_add_pd(_mm512_mul_pd(d[0], d[0]), _mm512_mul_pd(d[1], d[1])),
            _mm512_mul_pd(d[2], d[2]),
        );
        let rj = _mm512_maskz_loadu_pd(m, radius.as_ptr().add(j));
        let cut = _mm512_add_pd(_mm512_add_pd(_mm512_set1_pd(ri), rj), _mm512_set1_pd(skin));
        let close = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(rsq, _mm512_mul_pd(cut, cut)) & m;
        let jv = _mm256_add_epi32(_mm256_set1_epi32(j as i32), step8);
        _mm256_storeu_si256(
            nbr.as_mut_ptr().add(k) as *mut __m256i,
            _mm256_maskz_compress_epi32(close, jv),
        );
        k += close.count_ones() as usize;
        j += 8;
    }
    nbr.truncate(k);
}

/// All pairs i < j within R_i + R_j + skin, by checking every pair: the test oracle.
pub fn brute_force_pairs(b: &SimBox, x: &[V3], radius: &[f64], skin: f64) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for i in 0..x.len() {
        for j in i + 1..x.len() {
            let d = b.delta(x[i], x[j]);
            let cut = radius[i] + radius[j] + skin;
            if dot(d, d) < cut * cut {
                out.push((i as u32, j as u32));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_and_scalar_distance_tests_give_the_same_list() {
        // A jittered lattice in cell order, periodic along x and z (inner and edge cells,
        // minimum images), with grains of two sizes.
        let b = SimBox::new([0.0; 3], [9.0, 7.0, 8.0], [true, false, true]).unwrap();
        let mut rng = crate::test_rng::Lcg(5);
        let mut x = Vec::new();
        let mut r = Vec::new();
        for iz in 0..8 {
            for iy in 0..7 {
                for ix in 0..9 {
                    let j = |g: &mut crate::test_rng::Lcg| 0.15 * (g.next() - 0.5);
                    x.push([
                        ix as f64 + 0.5 + j(&mut rng),
                        iy as f64 + 0.5 + j(&mut rng),
                        iz as f64 + 0.5 + j(&mut rng),
                    ]);
                    r.push(if rng.next() < 0.5 { 0.5 } else { 0.45 });
                }
            }
        }
        let perm = cell_order(&b, &x, &r, 0.2);
        let (x, r): (Vec<V3>, Vec<f64>) = perm.iter().map(|&k| (x[k], r[k])).unzip();
        let avx512 = Kernels::new(crate::cpu::CpuPath::Avx512).unwrap_or(Kernels::scalar());
        let vector = build_half_list_on(avx512, &b, &x, &r, 0.2);
        let scalar = build_half_list_on(Kernels::scalar(), &b, &x, &r, 0.2);
        assert!(vector.n_pairs() > 2 * x.len(), "{} pairs", vector.n_pairs());
        assert_eq!(vector, scalar);
    }

    #[test]
    fn cell_order_sorts_by_cell_with_z_slowest() {
        let b = SimBox::new([0.0; 3], [10.0; 3], [false, false, true]).unwrap();
        // Grains given top to bottom: the order must put the lowest z first.
        let x: Vec<V3> = (0..50)
            .map(|k| {
                let k = k as f64;
                [(k * 3.7) % 10.0, (k * 1.3) % 10.0, 9.9 - k * 0.19]
            })
            .collect();
        let r = vec![0.5; x.len()];
        let perm = cell_order(&b, &x, &r, 0.2);
        let mut seen = perm.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..x.len()).collect::<Vec<_>>(), "a permutation");
        let grid = Grid::new(&b, 1.2);
        let keys: Vec<usize> = perm.iter().map(|&k| grid.flat(grid.coord(x[k]))).collect();
        assert!(keys.windows(2).all(|w| w[0] <= w[1]), "cell keys ascend");
        assert!(
            x[perm[0]][2] < x[perm[x.len() - 1]][2],
            "z is the slowest axis"
        );
    }
}
