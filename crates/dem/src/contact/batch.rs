//! The contact law over a batch of grain-grain contacts held as struct-of-arrays lanes, so
//! that the compiler evaluates several contacts per instruction (AVX2 or AVX-512 where the
//! CPU has them, chosen at run time).
//!
//! The arithmetic is that of [`crate::contact::law`], operation for operation: both call the
//! parts of [`crate::contact::parts`], the batch lane by lane with the scalar law's branches
//! turned into selects. The results are bitwise identical to the scalar law:
//! IEEE addition, multiplication, division and square root round the same way in vector and
//! scalar units, and Rust never contracts `a * b + c` into a fused multiply-add. The tests
//! below check it on random contacts, sliding ones included.

use crate::contact::parts::{self, Hertz, Hooke, NormalPart};
use crate::contact::{LawParams, Normal, Rolling, WallSlip};
use crate::cpu::Kernels;

/// Contacts per batch: enough to amortise the set-up of a batch, few enough that a batch
/// (about 14 KiB) stays in the L1 cache between being filled and being applied.
pub const BATCH: usize = 64;
// (`slide_lanes` keeps a bit per lane in a u64.)
const _: () = assert!(BATCH <= 64);
const _: () = assert!(BATCH.is_power_of_two() && BATCH.is_multiple_of(8));

/// One batch: inputs filled by the caller, history updated in place, outputs written by
/// [`Batch::evaluate`]. Lane `k` is contact `k`; only the first `n` lanes are meaningful.
#[derive(Clone)]
pub struct Batch {
    pub n: usize,
    /// x_i - x_j (minimum image).
    pub del: [[f64; BATCH]; 3],
    pub rsq: [f64; BATCH],
    /// R_i + R_j.
    pub radsum: [f64; BATCH],
    /// Radii and masses of the two grains.
    pub ri: [f64; BATCH],
    pub rj: [f64; BATCH],
    pub mi: [f64; BATCH],
    pub mj: [f64; BATCH],
    /// v_i - v_j.
    pub vr: [[f64; BATCH]; 3],
    /// R_i w_i + R_j w_j; [`Batch::evaluate`] leaves there each lane's tangential relative
    /// velocity at the contact point (the batch's arrays share the L1 cache with the grains'
    /// data: every array less counts).
    pub wsum: [[f64; BATCH]; 3],
    /// Tangential history, read and written back.
    pub s: [[f64; BATCH]; 3],
    /// The contact's impulse so far (read with s by the AVX-512 load of the pair phase, so
    /// that its write-back need not read it again; the law does not use it).
    pub imp: [f64; BATCH],
    // Outputs.
    /// R_i R_j / (R_i + R_j) and m_i m_j / (m_i + m_j) (inputs to
    /// [`Batch::evaluate_given`], which leaves them as they are).
    pub reff: [f64; BATCH],
    pub meff: [f64; BATCH],
    /// |x_i - x_j| (the overlap is `radsum - r`, as the law computes it).
    pub r: [f64; BATCH],
    /// Force on i.
    pub f: [[f64; BATCH]; 3],
    /// n x F_t (the torque on body k is -R_k times this).
    pub tq: [[f64; BATCH]; 3],
    pub fnorm: [f64; BATCH],
    /// With rolling resistance only: w_i - w_j (for a wall, w_i), the rolling history (read
    /// and written back), and the rolling torque on i (on j its negative).
    pub wdiff: [[f64; BATCH]; 3],
    pub roll: [[f64; BATCH]; 3],
    pub troll: [[f64; BATCH]; 3],
    /// Whether some lane overlaps by more than the limit given to [`Batch::evaluate`].
    pub overlapping: bool,
    /// What the Coulomb limit needs of each lane, kept by the vector pass.
    slip: Slip,
}

/// Per lane: the values the Coulomb limit is applied from, kept by the vector pass for the
/// scalar pass that rescales the few sliding lanes. (The rescale costs a square root and a
/// division; in the vector pass every lane would pay them, although most do not slide.)
#[derive(Clone)]
struct Slip {
    /// The elastic-plus-damping tangential force before the limit, and its squared norm
    /// (until the tangential loop of the law computes it, sqrt(delta R_eff)).
    fs: [[f64; BATCH]; 3],
    fssq: [f64; BATCH],
    /// mu |F_n|.
    fnmax: [f64; BATCH],
    /// |s|^2 before the normal part was projected out (as in LAMMPS).
    shrsq: [f64; BATCH],
    /// The normal force over r, and 1 / r.
    ccel: [f64; BATCH],
    rinv: [f64; BATCH],
}

impl Default for Batch {
    fn default() -> Self {
        let z = [0.0; BATCH];
        Self {
            n: 0,
            del: [z; 3],
            rsq: z,
            radsum: z,
            ri: z,
            rj: z,
            mi: z,
            mj: z,
            reff: z,
            meff: z,
            vr: [z; 3],
            wsum: [z; 3],
            s: [z; 3],
            imp: z,
            r: z,
            f: [z; 3],
            tq: [z; 3],
            fnorm: z,
            wdiff: [z; 3],
            roll: [z; 3],
            troll: [z; 3],
            overlapping: false,
            slip: Slip {
                fs: [z; 3],
                fssq: z,
                fnmax: z,
                shrsq: z,
                ccel: z,
                rinv: z,
            },
        }
    }
}

impl Batch {
    /// Evaluate the law on the first `n` lanes (see [`crate::contact::law`]; `mu`
    /// is the friction coefficient of every contact in the batch).
    ///
    /// With `uniform = Some((R, m))` (every lane's grains of radius R and mass m), R_eff and
    /// m_eff are computed once for the batch, by the same operations as per lane, and the
    /// lanes' `ri`, `rj`, `mi`, `mj`, `radsum`, `reff` and `meff` are neither read nor
    /// written (the callers skip them too): seven arrays of the batch less in the L1 cache,
    /// which the grains' rows and velocities share (hence also 64 lanes, not more). `k` is
    /// the CPU path whose compilation of the loops runs.
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate(
        &mut self,
        p: &LawParams,
        mu: f64,
        dt: f64,
        update: bool,
        uniform: Option<(f64, f64)>,
        overlap_limit: f64,
        k: Kernels,
    ) {
        let eff = match uniform {
            Some((r, m)) => Eff::Uniform(uniform_eff(r, m), r),
            None => Eff::Lanes,
        };
        self.run(&Consts::new(p, mu, dt, update, eff, overlap_limit, k));
    }

    /// Evaluate the law on the first `n` lanes with each lane's R_eff and m_eff given in
    /// `reff` and `meff` (a wall contact: R_eff from the wall's curvature, m_eff the grain's
    /// mass). `radsum` is then the grain's radius (delta = R_i - r), and the overlap flag is
    /// not computed.
    /// After a Coulomb slip the history is set back by the law's `wall_slip`.
    pub fn evaluate_given(&mut self, p: &LawParams, mu: f64, dt: f64, update: bool, k: Kernels) {
        let c = Consts {
            wall_slip: p.wall_slip,
            ..Consts::new(p, mu, dt, update, Eff::Given, f64::INFINITY, k)
        };
        self.run(&c);
    }

    fn run(&mut self, c: &Consts) {
        #[cfg(target_arch = "x86_64")]
        {
            if c.kernels.avx512() {
                // SAFETY: `evaluate_avx512` only differs from `evaluate_lanes` in being
                // compiled for AVX-512F, which the CPU has (`Kernels` is made only for a
                // path the CPU runs).
                unsafe { evaluate_avx512(self, c) };
                return;
            }
            if c.kernels.avx2() {
                // SAFETY: as above, for AVX2.
                unsafe { evaluate_avx2(self, c) };
                return;
            }
        }
        evaluate_any(self, c);
    }
}

/// R_eff and m_eff of two grains of radius `r` and mass `m`, as a lane computes them.
pub fn uniform_eff(r: f64, m: f64) -> (f64, f64) {
    (r * r / (r + r), m * m / (m + m))
}

/// Where a lane's R_eff and m_eff come from.
#[derive(Clone, Copy)]
enum Eff {
    /// From the lane's radii and masses.
    Lanes,
    /// The same (R_eff, m_eff) and radius R for every lane (all grains alike): the lanes'
    /// radii, masses, R_i + R_j, R_eff and m_eff are then neither read nor written (see
    /// [`Batch::evaluate`]).
    Uniform((f64, f64), f64),
    /// Given in `reff` and `meff` by the caller (the wall contacts).
    Given,
}

impl Consts {
    fn new(
        p: &LawParams,
        mu: f64,
        dt: f64,
        update: bool,
        eff: Eff,
        olim: f64,
        kernels: Kernels,
    ) -> Self {
        Self {
            kn: p.kn,
            kt: p.kt,
            gn: p.gamma_n,
            gt: p.gamma_t,
            normal: p.normal,
            rolling: p.rolling,
            mu,
            dt,
            update,
            eff,
            olim,
            kernels,
            wall_slip: WallSlip::Spec,
        }
    }
}

/// What every lane of a batch shares.
struct Consts {
    kn: f64,
    kt: f64,
    gn: f64,
    gt: f64,
    normal: Normal,
    rolling: Rolling,
    mu: f64,
    dt: f64,
    update: bool,
    /// How each lane's R_eff and m_eff are had.
    eff: Eff,
    /// A lane overlaps too much if delta > olim min(R_i, R_j).
    olim: f64,
    /// The CPU path: which compilation of the loops runs.
    kernels: Kernels,
    /// How the history is set back after a slip (a pair's always as the spec says).
    wall_slip: WallSlip,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn evaluate_avx512(b: &mut Batch, c: &Consts) {
    evaluate_any(b, c);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn evaluate_avx2(b: &mut Batch, c: &Consts) {
    evaluate_any(b, c);
}

/// Pick the loop specialised for the normal part, for alike grains and for no tangential
/// damping (where m_eff gamma_t / k_t is exactly 0 and need not be divided out per lane).
#[inline(always)]
fn evaluate_any(b: &mut Batch, c: &Consts) {
    match c.normal {
        Normal::Hertz => evaluate_normal::<Hertz>(b, c),
        Normal::Hooke => evaluate_normal::<Hooke>(b, c),
    }
}

#[inline(always)]
fn evaluate_normal<N: NormalPart>(b: &mut Batch, c: &Consts) {
    let no_gt = c.gt == 0.0 && c.kt > 0.0;
    match (c.eff, no_gt) {
        (Eff::Uniform(..), true) => evaluate_lanes::<N, UNIFORM, true>(b, c),
        (Eff::Uniform(..), false) => evaluate_lanes::<N, UNIFORM, false>(b, c),
        (Eff::Lanes, true) => evaluate_lanes::<N, LANES, true>(b, c),
        (Eff::Lanes, false) => evaluate_lanes::<N, LANES, false>(b, c),
        (Eff::Given, true) => evaluate_lanes::<N, GIVEN, true>(b, c),
        (Eff::Given, false) => evaluate_lanes::<N, GIVEN, false>(b, c),
    }
}

/// The `EFF` of [`evaluate_lanes`]: R_eff and m_eff per lane, alike, or given.
const LANES: u8 = 0;
const UNIFORM: u8 = 1;
const GIVEN: u8 = 2;

/// The law, lane by lane; `inline(always)` so that each caller compiles it for its own
/// target features.
#[inline(always)]
fn evaluate_lanes<N: NormalPart, const EFF: u8, const NO_GT: bool>(b: &mut Batch, c: &Consts) {
    // Round the lane count up to a whole vector: the extra lanes compute on stale or zero
    // inputs and are never read.
    let n = b.n.div_ceil(8) * 8;
    let n = n.min(BATCH);
    let (kn, kt, gn, gt, mu, dt, update) = (c.kn, c.kt, c.gn, c.gt, c.mu, c.dt, c.update);
    let ((reff0, meff0), rad0) = match c.eff {
        Eff::Uniform(e, r) => (e, r),
        _ => ((0.0, 0.0), 0.0),
    };
    // R_i + R_j of alike grains (as the overlap test computes it).
    let radsum0 = rad0 + rad0;
    let real = b.n;
    let mut over = false;
    let mut slides = false;
    // First the square roots and divisions of every lane, in a loop of their own: they are
    // each lane's longest chain (|r|, then 1 / |r|, then sqrt(delta R_eff)), and in the
    // one loop of the law a lane's chain outlasted what the core could overlap of the next
    // lanes. The
    // values wait in the lanes of `r`, `rinv` and `fssq` (which the tangential loop
    // overwrites with |F_t|^2 once it has read them), R_eff and m_eff in `reff` and `meff`
    // (computed per lane: written anyway).
    for k in 0..n {
        let reff = match EFF {
            UNIFORM => reff0,
            GIVEN => b.reff[k],
            _ => {
                let (ri, rj, mi, mj) = (b.ri[k], b.rj[k], b.mi[k], b.mj[k]);
                b.meff[k] = mi * mj / (mi + mj);
                let reff = ri * rj / b.radsum[k];
                b.reff[k] = reff;
                reff
            }
        };
        let r = b.rsq[k].sqrt();
        let radsum = if EFF == UNIFORM { radsum0 } else { b.radsum[k] };
        let delta = radsum - r;
        b.r[k] = r;
        b.slip.rinv[k] = 1.0 / r;
        b.slip.fssq[k] = N::factor(delta, reff);
    }
    // Then the rest in two loops, the normal force and the relative velocity at the contact
    // point, then the tangential force: in one loop a lane's live values outnumbered the
    // vector registers (AVX2 has 16), and the compiler spilled them to the stack and
    // reloaded constants in every iteration; each loop here reads its inputs from the
    // lanes instead (the same operations on the same values: results unchanged).
    for k in 0..n {
        let del = [b.del[0][k], b.del[1][k], b.del[2][k]];
        let vr = [b.vr[0][k], b.vr[1][k], b.vr[2][k]];
        let wsum = [b.wsum[0][k], b.wsum[1][k], b.wsum[2][k]];
        let meff = if EFF == UNIFORM { meff0 } else { b.meff[k] };
        let r = b.r[k];
        let radsum = if EFF == UNIFORM { radsum0 } else { b.radsum[k] };
        let delta = radsum - r;
        let rinv = b.slip.rinv[k];
        let h = b.slip.fssq[k];
        let rsqinv = rinv * rinv;
        let (vns, vtr) = parts::relative_velocity(vr, del, wsum, rinv, rsqinv);
        let ccel = parts::normal_over_r(kn, gn, meff, delta, rinv, vns, h);
        // The tangential relative velocity at the contact point, for the tangential loop
        // and the Coulomb limit, in the place of R_i w_i + R_j w_j (read above, and by
        // nothing after).
        for (w, &v) in b.wsum.iter_mut().zip(&vtr) {
            w[k] = v;
        }
        b.slip.ccel[k] = ccel;
        b.fnorm[k] = ccel * r;
        if EFF == UNIFORM {
            over |= (k < real) & (delta > c.olim * rad0);
        } else if EFF != GIVEN {
            over |= (k < real) & (delta > c.olim * b.ri[k].min(b.rj[k]));
        }
    }
    for k in 0..n {
        let del = [b.del[0][k], b.del[1][k], b.del[2][k]];
        let vtr = [b.wsum[0][k], b.wsum[1][k], b.wsum[2][k]];
        let mut s = [b.s[0][k], b.s[1][k], b.s[2][k]];
        let meff = if EFF == UNIFORM { meff0 } else { b.meff[k] };
        let rinv = b.slip.rinv[k];
        let rsqinv = rinv * rinv;
        let h = b.slip.fssq[k];
        let ccel = b.slip.ccel[k];
        let shrsq = parts::advance_history(&mut s, vtr, del, rsqinv, dt, update);
        let mgt = meff * gt;
        let fs = parts::tangential_force(h, kt, mgt, s, vtr, NO_GT);
        let fssq = fs[0] * fs[0] + fs[1] * fs[1] + fs[2] * fs[2];
        // (|F_n| mu, F_n = ccel r as the normal loop stored it.)
        let fnmax = mu * b.fnorm[k].abs();
        // Written as if no lane slides; the sliding ones are redone below.
        slides |= (k < real) & parts::slides(fssq, fnmax);
        let (f, tq) = parts::force_and_torque(del, ccel, fs, rinv);
        let sl = &mut b.slip;
        for a in 0..3 {
            b.s[a][k] = s[a];
            b.f[a][k] = f[a];
            b.tq[a][k] = tq[a];
            sl.fs[a][k] = fs[a];
        }
        sl.fssq[k] = fssq;
        sl.fnmax[k] = fnmax;
        sl.shrsq[k] = shrsq;
    }
    if slides {
        slide_lanes::<NO_GT>(b, c);
    }
    if let Rolling::Sds { k, gamma, mu } = c.rolling {
        roll_lanes(b, c, (k, gamma, mu));
    }
    b.overlapping = over;
}

/// Rolling resistance lane by lane (the part's branches stay branches: a law with rolling
/// runs this loop beside the vector law, which it leaves as it is).
#[inline(never)]
fn roll_lanes(b: &mut Batch, c: &Consts, sds: (f64, f64, f64)) {
    for k in 0..b.n.min(BATCH) {
        let reff = match c.eff {
            Eff::Uniform((r, _), _) => r,
            _ => b.reff[k],
        };
        let del = [b.del[0][k], b.del[1][k], b.del[2][k]];
        let wdiff = [b.wdiff[0][k], b.wdiff[1][k], b.wdiff[2][k]];
        let mut roll = [b.roll[0][k], b.roll[1][k], b.roll[2][k]];
        let rinv = b.slip.rinv[k];
        let vrl = parts::rolling_velocity(reff, wdiff, del, rinv);
        let fncrit = b.fnorm[k].abs();
        let fr = parts::rolling_sds(sds, fncrit, del, rinv, vrl, &mut roll, c.dt, c.update);
        let t = parts::rolling_torque(reff, del, rinv, fr);
        for a in 0..3 {
            b.roll[a][k] = roll[a];
            b.troll[a][k] = t[a];
        }
    }
}

/// The Coulomb limit on the lanes where |F_t| > mu |F_n|: F_t rescaled onto the cone, and s
/// set back to match (as `hertz_history`, operation for operation). Out of line (rarely
/// needed for a whole batch, it would crowd the law's loop), and compiled for the widest
/// vector unit of the CPU path: its test of the lanes is then a few vector compares.
#[inline(never)]
fn slide_lanes<const NO_GT: bool>(b: &mut Batch, c: &Consts) {
    #[cfg(target_arch = "x86_64")]
    if c.kernels.avx512() {
        // SAFETY: the same code compiled for AVX-512F, which the CPU has (`Kernels` is
        // made only for a path the CPU runs).
        return unsafe { slide_lanes_avx512::<NO_GT>(b, c) };
    }
    slide_lanes_any::<NO_GT>(b, c)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn slide_lanes_avx512<const NO_GT: bool>(b: &mut Batch, c: &Consts) {
    slide_lanes_any::<NO_GT>(b, c)
}

#[inline(always)]
fn slide_lanes_any<const NO_GT: bool>(b: &mut Batch, c: &Consts) {
    let sl = &b.slip;
    // A bit per sliding lane first, without a branch per lane (about one lane in ten
    // slides in a flowing hopper: a branch would mispredict), then each set bit.
    let mut mask = 0u64;
    for k in 0..b.n.min(BATCH) {
        mask |= (parts::slides(sl.fssq[k], sl.fnmax[k]) as u64) << k;
    }
    // The sliding lanes' ratios |F_n| mu / |F_t|, packed and computed a vector at a time
    // (one lane's square root and division, one after the other, were the longest chain
    // of this pass), in whole vectors: the lanes past the last sliding one compute on ones.
    let mut lane = [0u8; BATCH];
    let mut ratio = [1.0f64; BATCH];
    let mut fssq = [1.0f64; BATCH];
    let mut m = 0;
    while mask != 0 {
        let k = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        lane[m & (BATCH - 1)] = k as u8;
        ratio[m & (BATCH - 1)] = sl.fnmax[k];
        fssq[m & (BATCH - 1)] = sl.fssq[k];
        m += 1;
    }
    for q in 0..m.div_ceil(8) * 8 {
        ratio[q] = parts::coulomb_ratio(ratio[q], fssq[q]);
    }
    for (&k, &ratio) in lane.iter().zip(&ratio).take(m) {
        let k = k as usize;
        let fs = [sl.fs[0][k], sl.fs[1][k], sl.fs[2][k]];
        let del = [b.del[0][k], b.del[1][k], b.del[2][k]];
        let fs = if sl.shrsq[k] != 0.0 {
            if c.kt > 0.0 {
                let meff = match c.eff {
                    Eff::Uniform((_, m), _) => m,
                    _ => b.meff[k],
                };
                let g = if NO_GT { 0.0 } else { meff * c.gt / c.kt };
                let vtr = [b.wsum[0][k], b.wsum[1][k], b.wsum[2][k]];
                let mut s = [b.s[0][k], b.s[1][k], b.s[2][k]];
                parts::set_back(&mut s, ratio, g, vtr);
                if c.wall_slip == WallSlip::Lammps {
                    // The factor a, as the law's first loop computed it.
                    let (reff, radsum) = match c.eff {
                        Eff::Uniform((r, _), rad) => (r, rad + rad),
                        _ => (b.reff[k], b.radsum[k]),
                    };
                    let delta = radsum - b.r[k];
                    let a = match c.normal {
                        Normal::Hertz => Hertz::factor(delta, reff),
                        Normal::Hooke => Hooke::factor(delta, reff),
                    };
                    parts::scale_history(&mut s, a);
                }
                for (a, &v) in s.iter().enumerate() {
                    b.s[a][k] = v;
                }
            }
            [fs[0] * ratio, fs[1] * ratio, fs[2] * ratio]
        } else {
            [0.0; 3]
        };
        let (f, tq) = parts::force_and_torque(del, sl.ccel[k], fs, sl.rinv[k]);
        for a in 0..3 {
            b.f[a][k] = f[a];
            b.tq[a][k] = tq[a];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::{law, ContactIn};

    use crate::test_rng::Lcg;

    #[test]
    #[allow(clippy::needless_range_loop)] // lanes are indexed by contact
    fn batch_is_bitwise_the_scalar_law() {
        let mut g = Lcg(7);
        // A Hooke law whose forces at these overlaps are like the Hertz law's.
        let hooke = LawParams {
            normal: Normal::Hooke,
            kn: 4e5 * 0.005,
            kt: 4e5 * 0.005 * 2.0 / 7.0,
            ..LawParams::default()
        };
        let rolling = LawParams {
            rolling: Rolling::Sds {
                k: 300.0,
                gamma: 2.0,
                mu: 0.05,
            },
            ..LawParams::default()
        };
        for (lawp, update) in [
            (LawParams::default(), true),
            (LawParams::default(), false),
            (
                LawParams {
                    gamma_t: 30.0,
                    ..LawParams::default()
                },
                true,
            ),
            (
                LawParams {
                    kt: 0.0,
                    ..LawParams::default()
                },
                true,
            ),
            (hooke, true),
            (hooke, false),
            (rolling, true),
            (rolling, false),
            (
                LawParams {
                    rolling: rolling.rolling,
                    ..hooke
                },
                true,
            ),
            (
                LawParams {
                    gamma_t: 30.0,
                    ..hooke
                },
                true,
            ),
        ] {
            let mut b = Batch::default();
            let mut want = Vec::new();
            let mut slid = 0;
            for k in 0..BATCH - 3 {
                let dir = [g.centred(), g.centred(), g.centred()];
                let nd = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
                let r = 1.0 - 0.01 * (g.centred() + 0.5);
                let del = [dir[0] / nd * r, dir[1] / nd * r, dir[2] / nd * r];
                let vr = [g.centred(), g.centred(), g.centred()];
                let wsum = [g.centred(), g.centred(), g.centred()];
                // Every fourth contact has no history; others large (sliding) or small.
                let amp = [0.0, 1e-1, 1e-4, 1e-6][k % 4];
                let s = [amp * g.centred(), amp * g.centred(), amp * g.centred()];
                let wdiff = [g.centred(), g.centred(), g.centred()];
                let ramp = [1e-1, 0.0, 1e-4, 1e-6][k % 4];
                let roll = [ramp * g.centred(), ramp * g.centred(), ramp * g.centred()];
                let rsq = del[0] * del[0] + del[1] * del[1] + del[2] * del[2];
                for a in 0..3 {
                    b.del[a][k] = del[a];
                    b.vr[a][k] = vr[a];
                    b.wsum[a][k] = wsum[a];
                    b.s[a][k] = s[a];
                    b.wdiff[a][k] = wdiff[a];
                    b.roll[a][k] = roll[a];
                }
                b.rsq[k] = rsq;
                b.radsum[k] = 1.0;
                b.ri[k] = 0.5;
                b.rj[k] = 0.5;
                b.mi[k] = 0.52;
                b.mj[k] = 0.52;
                b.n = k + 1;
                let rr = rsq.sqrt();
                let c = ContactIn {
                    del,
                    rsq,
                    r: rr,
                    delta: 1.0 - rr,
                    reff: 0.5 * 0.5 / 1.0,
                    vr,
                    wsum,
                    wdiff,
                    meff: 0.52 * 0.52 / (0.52 + 0.52),
                    mu: 0.5,
                };
                let (mut s2, mut roll2) = (s, roll);
                let o = law(&lawp, &c, &mut s2, &mut roll2, 1e-4, update);
                want.push((o, s2, roll2));
            }
            let input = b.clone();
            let paths = crate::cpu::CpuPath::ALL
                .into_iter()
                .filter(|p| p.supported());
            let kernels = paths.filter_map(Kernels::new);
            for (uniform, k) in kernels.flat_map(|k| [(None, k), (Some((0.5, 0.52)), k)]) {
                let mut b = input.clone();
                b.evaluate(&lawp, 0.5, 1e-4, update, uniform, 0.1, k);
                slid = 0;
                for (k, (o, s2, roll2)) in want.iter().enumerate() {
                    if lawp.rolls() {
                        for a in 0..3 {
                            assert_eq!(b.troll[a][k].to_bits(), o.troll[a].to_bits(), "troll {k}");
                            assert_eq!(b.roll[a][k].to_bits(), roll2[a].to_bits(), "roll {k}");
                        }
                    }
                    for a in 0..3 {
                        assert_eq!(b.f[a][k].to_bits(), o.f[a].to_bits(), "f lane {k}");
                        assert_eq!(b.tq[a][k].to_bits(), o.tq[a].to_bits(), "tq lane {k}");
                        assert_eq!(b.s[a][k].to_bits(), s2[a].to_bits(), "s lane {k}");
                    }
                    assert_eq!(b.fnorm[k].to_bits(), o.fnorm.to_bits());
                    let ft = [
                        o.f[0] - b.del[0][k] * o.fnorm / b.rsq[k],
                        o.f[1] - b.del[1][k] * o.fnorm / b.rsq[k],
                        o.f[2] - b.del[2][k] * o.fnorm / b.rsq[k],
                    ];
                    let ftm = (ft[0] * ft[0] + ft[1] * ft[1] + ft[2] * ft[2]).sqrt();
                    slid += (ftm > 0.499 * o.fnorm.abs()) as u32;
                }
            }
            if lawp.kt > 0.0 && update {
                assert!(slid > 5, "the batch must include sliding contacts ({slid})");
            }
        }
    }
}
