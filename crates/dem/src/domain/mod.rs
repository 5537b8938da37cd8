//! The simulation box and its boundary conditions: displacement (the one minimum image,
//! scalar and in vector lanes) and wrapping; and the seam for a box split across processes
//! ([`Exchange`]). Nothing else in the engine knows about periodicity.
//!
//! A later domain decomposition (slabs along z, exchanged over MPI) gives each process the
//! grains of its slab (owned) and copies of its neighbours' grains within the cutoff of its
//! faces (ghosts, after the owned ones: `Particles::ghosts`), through [`Exchange`], which
//! every neighbor build calls after wrapping the grains into the box. The neighbor builder
//! and the force pass do not ask whether a grain is a ghost, and the minimum image stays
//! for the axes a process holds whole. In one process ([`SingleProcess`]) there is nothing
//! to exchange.

use crate::error::{out_of_range, DemError, Result};
use crate::state::Particles;
use crate::vec3::V3;

#[cfg(feature = "mpi")]
pub mod mpi;
pub mod slabs;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimBox {
    pub lo: V3,
    pub hi: V3,
    pub periodic: [bool; 3],
}

impl SimBox {
    pub fn new(lo: V3, hi: V3, periodic: [bool; 3]) -> Result<Self> {
        for a in 0..3 {
            if !(lo[a].is_finite() && hi[a].is_finite() && hi[a] > lo[a]) {
                return Err(out_of_range(
                    &format!("box axis {a}"),
                    format!("[{}, {}]", lo[a], hi[a]),
                    "needs finite lo < hi",
                ));
            }
        }
        Ok(Self { lo, hi, periodic })
    }

    /// Whether a neighbor cutoff fits the box: a periodic axis must be at least two cutoffs
    /// long (else a grain could meet two images of one neighbor).
    pub fn check_cutoff(&self, cutoff: f64) -> Result<()> {
        for a in 0..3 {
            if self.periodic[a] && self.length(a) < 2.0 * cutoff {
                return Err(DemError::BoxTooSmall {
                    axis: a,
                    length: self.length(a),
                    cutoff,
                });
            }
        }
        Ok(())
    }

    #[inline(always)]
    pub fn length(&self, axis: usize) -> f64 {
        self.hi[axis] - self.lo[axis]
    }

    /// Displacement a - b under the minimum-image convention along periodic axes.
    #[inline(always)]
    pub fn delta(&self, a: V3, b: V3) -> V3 {
        let mut d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        for (axis, da) in d.iter_mut().enumerate() {
            if self.periodic[axis] {
                let l = self.length(axis);
                // Branches instead of round(): exact for |d| < 1.5 L, which holds for grains
                // that have been wrapped into the box (|d| < L).
                if *da > 0.5 * l {
                    *da -= l;
                } else if *da < -0.5 * l {
                    *da += l;
                }
            }
        }
        d
    }

    /// Wrap a position into the box along periodic axes, updating the image counter.
    /// LAMMPS' convention: x < lo gets +L, x >= hi gets -L (as often as needed, computed
    /// without a loop, so a runaway grain cannot hang the wrap).
    ///
    /// Returns the largest number of box lengths the grain was moved by along any axis, or
    /// `None` (leaving `x` and `image` unchanged) if it cannot be wrapped: a non-finite
    /// coordinate, or an image counter that would overflow.
    #[inline]
    pub fn wrap(&self, x: &mut V3, image: &mut [i32; 3]) -> Option<u64> {
        let mut nx = *x;
        let mut nim = *image;
        let mut most = 0u64;
        for axis in 0..3 {
            if !self.periodic[axis] {
                continue;
            }
            let (lo, hi, l) = (self.lo[axis], self.hi[axis], self.length(axis));
            if nx[axis] >= lo && nx[axis] < hi {
                continue;
            }
            if !nx[axis].is_finite() {
                return None;
            }
            let n = ((nx[axis] - lo) / l).floor();
            if n.abs() > i32::MAX as f64 {
                return None;
            }
            let mut n = n as i64;
            nx[axis] -= n as f64 * l;
            // Rounding can leave the result a hair outside [lo, hi): one correction.
            if nx[axis] < lo {
                nx[axis] += l;
                n -= 1;
            } else if nx[axis] >= hi {
                nx[axis] -= l;
                n += 1;
            }
            let im = i64::from(nim[axis]) + n;
            nim[axis] = i32::try_from(im).ok()?;
            most = most.max(n.unsigned_abs());
        }
        *x = nx;
        *image = nim;
        Some(most)
    }

    /// The reflecting top (`Simulation::set_reflect_top`): a grain at or above the box's top
    /// moving up has its height mirrored in the top and its vertical velocity reversed, so
    /// that it stays in the box instead of wrapping to the bottom. Whether it was reflected.
    #[inline]
    pub fn reflect_top(&self, x: &mut V3, v: &mut V3) -> bool {
        let top = self.hi[2];
        if !(x[2] >= top && v[2] > 0.0) {
            return false;
        }
        let z = 2.0 * top - x[2];
        // (A grain exactly at the top stays a hair below it: at the top it would wrap.)
        x[2] = if z < top { z } else { top.next_down() };
        v[2] = -v[2];
        true
    }

    /// Unwrapped position from a wrapped one and its image counter.
    pub fn unwrap(&self, x: V3, image: [i32; 3]) -> V3 {
        let mut u = x;
        for axis in 0..3 {
            u[axis] += image[axis] as f64 * self.length(axis);
        }
        u
    }
}

// The same minimum image in vector lanes, for the hand-written vector paths: the same two
// compares and one add or subtract per lane, so the lanes hold what `delta` gives.

/// The minimum image of eight separations along an axis of length `l` (periodic), as
/// `SimBox::delta`: if d > L/2 { d -= L } else if d < -L/2 { d += L }. `inline(always)`,
/// so that it compiles with its caller's vector features.
///
/// # Safety
/// The CPU must have AVX-512 F.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) unsafe fn min_image_512(v: __m512d, l: f64) -> __m512d {
    let half = 0.5 * l;
    let gt = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, _mm512_set1_pd(half));
    let lt = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(v, _mm512_set1_pd(-half)) & !gt;
    let lv = _mm512_set1_pd(l);
    let v = _mm512_mask_sub_pd(v, gt, v, lv);
    _mm512_mask_add_pd(v, lt, v, lv)
}

/// The minimum image of four separations along an axis of length `l`, as `SimBox::delta`:
/// if d > L/2 { d - L } else if d < -L/2 { d + L } else { d } (the same two operations).
/// `inline(always)`, so that it compiles with its caller's vector features.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) unsafe fn min_image_256(v: __m256d, l: f64) -> __m256d {
    let half = 0.5 * l;
    let lv = _mm256_set1_pd(l);
    let gt = _mm256_cmp_pd::<_CMP_GT_OQ>(v, _mm256_set1_pd(half));
    let lt = _mm256_cmp_pd::<_CMP_LT_OQ>(v, _mm256_set1_pd(-half));
    let v1 = _mm256_blendv_pd(v, _mm256_add_pd(v, lv), lt);
    _mm256_blendv_pd(v1, _mm256_sub_pd(v, lv), gt)
}

/// The layers of neighbor cells along z: the grid's (`neighbor`'s cells, at least a cutoff
/// wide), so that a pair of grains within the cutoff lies in one layer or two adjacent ones.
/// A split of the box into slabs cuts it between layers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layers {
    pub n: usize,
    pub lo: f64,
    pub inv_width: f64,
}

impl Layers {
    /// The layer of a grain at height `z` (the grid's rule: outside the box, the edge layer).
    #[inline]
    pub fn of(&self, z: f64) -> usize {
        let f = ((z - self.lo) * self.inv_width).floor();
        if f < 0.0 {
            0
        } else {
            (f as usize).min(self.n - 1)
        }
    }
}

/// Where the grains of other processes come from (see the module documentation).
///
/// [`Exchange::exchange`] runs at every neighbor build, after the wrap and before the grains
/// are re-ordered and the lists built: it sends the owned grains that left this process's
/// part of the box to their new owners, takes in the grains that entered it, and the copies
/// of the neighbours' grains near its faces (ghosts), leaving the grains in the order of
/// their global indices at the last build (so that the engine's stable sort by cell gives
/// the one-process order, restricted to the grains held). [`Exchange::ordered`] then sets
/// the new global indices and the owned range. Contact memory is carried by grain ids across
/// it ([`Exchange::share`]), as across the re-ordering.
///
/// Between neighbor builds [`Exchange::update_ghosts`] copies the owners' positions,
/// velocities and spins into the ghosts before every force pass, and the reductions make
/// the decisions that every process must take alike (a neighbor build, the cell size).
/// In one process every method but `exchange` keeps its default: nothing to do.
pub trait Exchange: std::fmt::Debug + Send + Sync {
    fn exchange(&mut self, sbox: &SimBox, p: &mut Particles, layers: &Layers) -> Result<()>;

    /// After the grains are in cell order: set the owned range and the global indices.
    /// `at`: the grains' positions at this build (the layers are theirs).
    fn ordered(&mut self, _p: &mut Particles, _at: &[V3], _layers: &Layers) -> Result<()> {
        Ok(())
    }

    /// Split a whole one-process state whose lists are valid (restored, or between runs):
    /// as [`Exchange::exchange`] before the first build, but the layers are those of the
    /// positions at the last neighbor build, `x_ref`, kept alongside the grains (every
    /// process holds every grain, in the one-process order, so nothing is sent).
    fn split_at(
        &mut self,
        _sbox: &SimBox,
        p: &mut Particles,
        _x_ref: &mut Vec<V3>,
        _layers: &Layers,
    ) -> Result<()> {
        p.set_ghosts(0);
        Ok(())
    }

    /// Whether every process holds every grain (before the first build of a split, or in
    /// one process).
    fn holds_all(&self) -> bool {
        true
    }

    /// Back to holding every grain: every process has been given the whole one-process
    /// state, which the next build splits again.
    fn restart(&mut self) {}

    /// The words of every process, in rank order, on every process.
    fn all_gather(&self, words: Vec<u64>) -> Vec<u64> {
        words
    }

    /// Whether the box is split across processes (else every default below holds).
    fn is_split(&self) -> bool {
        false
    }

    /// The global index (in the one-process order) of each grain held, and the number of
    /// grains of all processes: `None` in one process.
    fn global_index(&self) -> Option<(&[u64], u64)> {
        None
    }

    /// Copy the owners' positions, velocities and spins into the ghosts.
    fn update_ghosts(&mut self, _p: &mut Particles) -> Result<()> {
        Ok(())
    }

    /// Whether `b` holds on some process.
    fn any(&mut self, b: bool) -> bool {
        b
    }

    /// The largest of `x` over the processes.
    fn max(&mut self, x: f64) -> f64 {
        x
    }

    /// The words of every process, in rank order (the contact records at a neighbor build).
    fn share(&mut self, words: Vec<u64>) -> Vec<u64> {
        words
    }

    /// The words of every process, in rank order, on the first process (`None` on the
    /// others).
    fn gather(&mut self, words: Vec<u64>) -> Option<Vec<u64>> {
        Some(words)
    }

    /// Time spent on the owned grains' work since the last call (for balancing the split).
    fn add_cost(&mut self, _secs: f64) {}
}

/// One process holds the whole box: every grain is owned, none is a ghost.
#[derive(Debug, Clone, Copy, Default)]
pub struct SingleProcess;

impl Exchange for SingleProcess {
    fn exchange(&mut self, _sbox: &SimBox, p: &mut Particles, _layers: &Layers) -> Result<()> {
        p.set_ghosts(0);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_image_and_wrap() {
        let b = SimBox::new([0.0; 3], [10.0, 10.0, 10.0], [false, false, true]).unwrap();
        let d = b.delta([1.0, 1.0, 9.5], [1.0, 1.0, 0.5]);
        assert!((d[2] - (-1.0)).abs() < 1e-15);
        let d = b.delta([9.5, 1.0, 1.0], [0.5, 1.0, 1.0]);
        assert!((d[0] - 9.0).abs() < 1e-15, "x is not periodic");
        let mut x = [1.0, 1.0, -0.25];
        let mut im = [0; 3];
        assert_eq!(b.wrap(&mut x, &mut im), Some(1));
        assert_eq!(im, [0, 0, -1]);
        assert!((x[2] - 9.75).abs() < 1e-15);
        assert_eq!(b.unwrap(x, im)[2], -0.25);
    }

    #[test]
    fn reflect_top_mirrors_only_grains_above_the_top_moving_up() {
        let b = SimBox::new([0.0; 3], [1.0, 1.0, 10.0], [false, false, true]).unwrap();
        let (mut x, mut v) = ([0.5, 0.5, 10.25], [0.1, 0.0, 3.0]);
        assert!(b.reflect_top(&mut x, &mut v));
        assert_eq!((x, v), ([0.5, 0.5, 9.75], [0.1, 0.0, -3.0]));
        // Below the top, or above it not moving up (it comes back into the box by itself):
        // untouched.
        for (z, vz) in [(9.99, 3.0), (10.25, -3.0), (10.25, 0.0)] {
            let (mut x, mut v) = ([0.5, 0.5, z], [0.0, 0.0, vz]);
            assert!(!b.reflect_top(&mut x, &mut v));
            assert_eq!((x[2], v[2]), (z, vz));
        }
        // Exactly at the top: just below it, so that the wrap keeps it at the top.
        let (mut x, mut v) = ([0.5, 0.5, 10.0], [0.0, 0.0, 1.0]);
        assert!(b.reflect_top(&mut x, &mut v));
        assert!(x[2] < 10.0 && x[2] > 9.999_999 && v[2] == -1.0);
        let mut im = [0; 3];
        assert_eq!(b.wrap(&mut x, &mut im), Some(0));
    }

    #[test]
    fn wrap_is_loop_free_and_refuses_the_impossible() {
        let b = SimBox::new([0.0; 3], [10.0; 3], [true; 3]).unwrap();
        let mut x = [35.0, -0.0, 10.0];
        let mut im = [0; 3];
        assert_eq!(b.wrap(&mut x, &mut im), Some(3));
        assert_eq!((x, im), ([5.0, -0.0, 0.0], [3, 0, 1]));
        let mut x = [1e300, 1.0, 1.0];
        assert_eq!(b.wrap(&mut x, &mut im), None);
        assert_eq!(x[0], 1e300, "left unchanged");
        let mut x = [f64::NAN, 1.0, 1.0];
        assert_eq!(b.wrap(&mut x, &mut im), None);
    }

    #[test]
    fn rejects_empty_axis() {
        assert!(SimBox::new([0.0; 3], [1.0, 0.0, 1.0], [false; 3]).is_err());
    }
}
