//! The pair phase's AVX2 path (`cpu::CpuPath::Avx2`, where the trial finds it the
//! fastest, or the CPU has no AVX-512): the overlap test four listed pairs per instruction, the touching
//! pairs compressed into the batch by a permutation looked up from the touch mask, and the
//! batch's load, history write-back and row sums by 4 x 4 transposes of grain rows.
//!
//! They mirror `force::pair::avx512` (AVX-512) and the scalar loops of `force::pair`, operation for
//! operation (separate multiplies and adds, never fused), so results are bitwise those of
//! either (`tests/determinism.rs` compares the vector and the scalar paths). A grain row
//! (three f64) is read as two f64 and a broadcast of the third (`row3`): never past the end
//! of an array, and where the AVX-512 path gathers each component across eight grains, a
//! few plain loads per grain (gathers and masked loads are slow on some cores).

use crate::contact::batch::{Batch, BATCH};
use crate::domain::min_image_256;
use crate::force::pair::{
    apply, block_slots, group_transitions, Acc, BlockOut, Ctx, Hot, Lanes, Scratch,
};
use crate::force::PhaseReport;
use crate::vec3::V3;
use std::arch::x86_64::*;

/// Lanes per vector of f64.
const W: usize = 4;

/// Per touch mask of four lanes, the permutation indices that move the touching lanes to
/// the front, in lane order (the rest: lane 0, never read), for lanes of `H` 32-bit halves
/// (`H` = 2: f64 lanes by `vpermps`; `H` = 1: u32 lanes by `vpermilps`).
const fn compress_table<const N: usize, const H: usize>() -> [[i32; N]; 16] {
    let mut t = [[0i32; N]; 16];
    let mut m = 0;
    while m < 16 {
        let mut p = 0;
        let mut l: usize = 0;
        while l < 4 {
            if m >> l & 1 == 1 {
                let mut h = 0;
                while h < H {
                    t[m][H * p + h] = (H * l + h) as i32;
                    h += 1;
                }
                p += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
}

pub(crate) const PERM_F64: [[i32; 8]; 16] = compress_table::<8, 2>();
const PERM_U32: [[i32; 4]; 16] = compress_table::<4, 1>();

/// Rows into columns (and back): element a of row l becomes element l of row a.
#[inline(always)]
pub(crate) unsafe fn transpose4(r: [__m256d; 4]) -> [__m256d; 4] {
    let t0 = _mm256_unpacklo_pd(r[0], r[1]);
    let t1 = _mm256_unpackhi_pd(r[0], r[1]);
    let t2 = _mm256_unpacklo_pd(r[2], r[3]);
    let t3 = _mm256_unpackhi_pd(r[2], r[3]);
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

/// Row `k` of an array of `V3` in the first three lanes of a vector (the fourth a copy of
/// the third): two f64 and a broadcast of the third, never read past the row (no masked
/// load, slow on AMD cores, and no branch for the array's last row).
///
/// # Safety
/// `k` must be below the array's length; the CPU must have AVX.
#[inline(always)]
unsafe fn row3(p: *const f64, k: usize) -> __m256d {
    let p = p.add(3 * k);
    let xy = _mm256_castpd128_pd256(_mm_loadu_pd(p));
    _mm256_blend_pd::<0b1100>(xy, _mm256_broadcast_sd(&*p.add(2)))
}

/// Rows `k` of an array of `V3`, as [`row3`] (written out: where a closure of `k.map`
/// was not inlined, the intrinsics in it, compiled without the caller's AVX, became calls;
/// a step took half as long again).
///
/// # Safety
/// As [`row3`], for each of the four.
#[inline(always)]
unsafe fn rows4(p: *const f64, k: [usize; 4]) -> [__m256d; 4] {
    [row3(p, k[0]), row3(p, k[1]), row3(p, k[2]), row3(p, k[3])]
}

/// Columns 0-2 of the rows of four grains (`k` their indices): the three components in
/// four lanes each.
#[inline(always)]
pub(crate) unsafe fn columns3(p: *const f64, k: [usize; 4]) -> [__m256d; 3] {
    let c = transpose4(rows4(p, k));
    [c[0], c[1], c[2]]
}

/// One block of the pair phase (as `force::pair::run_block_scalar` and
/// `pair::avx512::run_block`).
///
/// # Safety
/// The CPU must have AVX2, and `c.simd_ok` must hold: every partner index in `c.list` is
/// below n = `c.x.len()` = `c.radius.len()` and `c.owner` matches the list, so every grain
/// row read below is inside its array. Stores into the batch's arrays are at offsets of at
/// most `BATCH - 4` plus four (the batch is applied once it holds more than `BATCH - 4`).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn run_block(
    c: &Ctx,
    o: &mut BlockOut,
    sc: &mut Scratch,
) -> (PhaseReport, Vec<V3>) {
    let mut rep = PhaseReport::default();
    let mut kept = Vec::new();
    let (owner, nbr) = block_slots(c, o);
    let m = nbr.len();
    let Scratch {
        batch: b, lanes, ..
    } = sc;
    let xp = c.x.as_ptr() as *const f64;
    let (vp, wp) = (c.v.as_ptr() as *const f64, c.omega.as_ptr() as *const f64);
    let radius = c.radius;
    let len: [f64; 3] = std::array::from_fn(|a| c.sbox.length(a));
    let periodic = c.sbox.periodic;
    let mut n = 0usize;
    let mut q = 0usize;
    while q < m {
        let (jj, ii, was, valid) = if q + W <= m {
            let four = |a: &[u32]| -> [u32; W] { a[q..q + W].try_into().unwrap() };
            let t: [bool; W] = o.touch[q..q + W].try_into().unwrap();
            // The four flags (bytes 0 or 1) into the low four bits: each byte moved to bit
            // 24 + its index by one multiplication, no two products overlapping.
            let t = u32::from_le_bytes(t.map(u8::from));
            let was = t.wrapping_mul(0x0102_0408) >> 24 & 0xF;
            (four(nbr), four(owner), was, 0xF)
        } else {
            // The last group of a block may be short: its missing lanes test grain 0
            // against itself (the block has a slot, so grain 0 exists), masked off.
            let (mut jj, mut ii, mut was) = ([0u32; W], [0u32; W], 0u32);
            let cnt = m - q;
            for l in 0..cnt {
                jj[l] = nbr[q + l];
                ii[l] = owner[q + l];
                was |= (o.touch[q + l] as u32) << l;
            }
            (jj, ii, was, (1u32 << cnt) - 1)
        };
        // The partners' velocities and spins, which the batch's load reads a few groups
        // later, requested now (it waited on them, its loads issued all at once).
        for &j in &jj {
            _mm_prefetch::<_MM_HINT_T0>(vp.add(3 * j as usize) as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(wp.add(3 * j as usize) as *const i8);
        }
        // And these slots' histories (four rows of 32 bytes: two or three cache lines),
        // which the batch's load also reads a few groups later and waited on (perf put its
        // samples on the instructions after those loads).
        let hp = o.hot.as_ptr() as *const i8;
        if q + W <= o.hot.len() {
            // (Addresses inside the slots' four rows: in bounds, tested on the line above.)
            _mm_prefetch::<_MM_HINT_T0>(hp.add(32 * q));
            _mm_prefetch::<_MM_HINT_T0>(hp.add(32 * q + 64));
            _mm_prefetch::<_MM_HINT_T0>(hp.add(32 * q + 127));
        }
        let xi = columns3(xp, ii.map(|q| q as usize));
        let xj = columns3(xp, jj.map(|q| q as usize));
        let mut d = [_mm256_setzero_pd(); 3];
        for a in 0..3 {
            let v = _mm256_sub_pd(xi[a], xj[a]);
            d[a] = if periodic[a] {
                min_image_256(v, len[a])
            } else {
                v
            };
        }
        let rsq = _mm256_add_pd(
            _mm256_add_pd(_mm256_mul_pd(d[0], d[0]), _mm256_mul_pd(d[1], d[1])),
            _mm256_mul_pd(d[2], d[2]),
        );
        let radsum = match c.uniform {
            Some((r, _)) => _mm256_set1_pd(r + r),
            None => {
                let r = |l: usize| radius[ii[l] as usize] + radius[jj[l] as usize];
                _mm256_setr_pd(r(0), r(1), r(2), r(3))
            }
        };
        let tv = _mm256_cmp_pd::<_CMP_LT_OQ>(rsq, _mm256_mul_pd(radsum, radsum));
        let touching = _mm256_movemask_pd(tv) as u32 & valid;
        let changed = (touching ^ was) & valid;

        // All four lanes stored, the touching ones first; the rest is overwritten by the
        // next group or never read.
        let at = n;
        let pf = _mm256_loadu_si256(PERM_F64[touching as usize].as_ptr() as *const __m256i);
        let pu = _mm_loadu_si128(PERM_U32[touching as usize].as_ptr() as *const __m128i);
        let cp = |v: __m256d| _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(v), pf));
        let ci = |v: __m128i| _mm_castps_si128(_mm_permutevar_ps(_mm_castsi128_ps(v), pu));
        _mm256_storeu_pd(b.del[0].as_mut_ptr().add(at), cp(d[0]));
        _mm256_storeu_pd(b.del[1].as_mut_ptr().add(at), cp(d[1]));
        _mm256_storeu_pd(b.del[2].as_mut_ptr().add(at), cp(d[2]));
        _mm256_storeu_pd(b.rsq.as_mut_ptr().add(at), cp(rsq));
        if c.uniform.is_none() {
            _mm256_storeu_pd(b.radsum.as_mut_ptr().add(at), cp(radsum));
        }
        let ld = |v: &[u32; W]| _mm_loadu_si128(v.as_ptr() as *const __m128i);
        _mm_storeu_si128(lanes.i.as_mut_ptr().add(at) as *mut __m128i, ci(ld(&ii)));
        _mm_storeu_si128(lanes.j.as_mut_ptr().add(at) as *mut __m128i, ci(ld(&jj)));
        let sv = _mm_add_epi32(_mm_set1_epi32(q as i32), _mm_setr_epi32(0, 1, 2, 3));
        _mm_storeu_si128(lanes.slot.as_mut_ptr().add(at) as *mut __m128i, ci(sv));
        lanes.began[at..at + W].fill(false);
        if changed != 0 {
            let mut dd = [[0.0f64; W]; 3];
            for a in 0..3 {
                _mm256_storeu_pd(dd[a].as_mut_ptr(), d[a]);
            }
            let ends = (owner, nbr);
            let pos = (q, at);
            group_transitions(
                c,
                o,
                &mut rep,
                &mut lanes.began,
                ends,
                pos,
                (changed, touching),
                &dd,
            );
        }
        n += touching.count_ones() as usize;
        if n > BATCH - W {
            b.n = n;
            apply(c, o, b, lanes, &mut rep, &mut kept);
            n = 0;
        }
        q += W;
    }
    if n > 0 {
        b.n = n;
        apply(c, o, b, lanes, &mut rep, &mut kept);
    }
    (rep, kept)
}

/// The grain and slot indices of lanes k..k+4, lanes from `n` on replaced by 0 (grain 0
/// and the block's first slot exist: the batch holds a contact). Four lanes read and
/// masked in registers (k + 4 <= BATCH: k is a multiple of 4 below n <= BATCH).
#[inline(always)]
unsafe fn lane_indices(lanes: &Lanes, k: usize, n: usize) -> ([u32; W], [u32; W], [u32; W]) {
    let keep = _mm_cmpgt_epi32(_mm_set1_epi32((n - k) as i32), _mm_setr_epi32(0, 1, 2, 3));
    let ld = |a: &[u32; BATCH]| {
        let v = _mm_and_si128(keep, _mm_loadu_si128(a.as_ptr().add(k) as *const __m128i));
        let mut o = [0u32; W];
        _mm_storeu_si128(o.as_mut_ptr() as *mut __m128i, v);
        o
    };
    (ld(&lanes.i), ld(&lanes.j), ld(&lanes.slot))
}

/// Fill the kinematic lanes of a batch (as `force::pair::load_lanes`): per contact, the
/// rows v_i - v_j and R_i w_i + R_j w_j (row-wise, the same operations per component) and
/// the slot's history row, then each set of four rows transposed into the lanes.
///
/// # Safety
/// The CPU must have AVX2; `c.simd_ok` holds (every grain index of the first `b.n` lanes is
/// below the grain count: they come from the list), and every slot index of those lanes is
/// below `hot.len()` (the block's own slots). Nothing is read for lanes from `b.n` on.
#[target_feature(enable = "avx2")]
#[allow(clippy::needless_range_loop)] // the three components of four transposed rows
pub(crate) unsafe fn load_batch(c: &Ctx, hot: &[Hot], b: &mut Batch, lanes: &Lanes) {
    let n = b.n.min(BATCH);
    let vp = c.v.as_ptr() as *const f64;
    let wp = c.omega.as_ptr() as *const f64;
    let mut k = 0;
    while k < n {
        let (ii, jj, ss) = lane_indices(lanes, k, n);
        let (ri, rj, mi, mj) = match c.uniform {
            Some((r, m)) => ([r; W], [r; W], [m; W], [m; W]),
            None => {
                let g = |a: &[f64], ix: [u32; W]| ix.map(|q| a[q as usize]);
                (
                    g(c.radius, ii),
                    g(c.radius, jj),
                    g(c.mass, ii),
                    g(c.mass, jj),
                )
            }
        };
        // One quantity at a time, its four rows then their transpose: with all twelve
        // rows built first, the compiler kept them on the stack.
        let (i, j) = (ii.map(|q| q as usize), jj.map(|q| q as usize));
        let vrow = |l: usize| _mm256_sub_pd(row3(vp, i[l]), row3(vp, j[l]));
        let vr = transpose4([vrow(0), vrow(1), vrow(2), vrow(3)]);
        for a in 0..3 {
            _mm256_storeu_pd(b.vr[a].as_mut_ptr().add(k), vr[a]);
        }
        let wrow = |l: usize| {
            _mm256_add_pd(
                _mm256_mul_pd(row3(wp, i[l]), _mm256_set1_pd(ri[l])),
                _mm256_mul_pd(row3(wp, j[l]), _mm256_set1_pd(rj[l])),
            )
        };
        let ws = transpose4([wrow(0), wrow(1), wrow(2), wrow(3)]);
        for a in 0..3 {
            _mm256_storeu_pd(b.wsum[a].as_mut_ptr().add(k), ws[a]);
        }
        // A `Hot` is four f64: s[0], s[1], s[2], impulse.
        let hrow = |l: usize| _mm256_loadu_pd(&hot[ss[l] as usize] as *const Hot as *const f64);
        let hs = transpose4([hrow(0), hrow(1), hrow(2), hrow(3)]);
        for a in 0..3 {
            _mm256_storeu_pd(b.s[a].as_mut_ptr().add(k), hs[a]);
        }
        _mm256_storeu_pd(b.imp.as_mut_ptr().add(k), hs[3]);
        // (Alike grains: the law reads none of these; see `Batch::evaluate`.)
        if c.uniform.is_none() {
            let st = |a: &mut [f64; BATCH], v: [f64; W]| a[k..k + W].copy_from_slice(&v);
            st(&mut b.ri, ri);
            st(&mut b.rj, rj);
            st(&mut b.mi, mi);
            st(&mut b.mj, mj);
        }
        k += W;
    }
}

/// `force::pair`'s `store_hot` four lanes at a time: s (three vectors) and the impulse (the
/// old one, as [`load_batch`] left it, plus fnorm dt) transposed into four `Hot` rows, each
/// stored to its slot with one store.
///
/// # Safety
/// The CPU must have AVX2; the batch was loaded by [`load_batch`]. The stores are
/// bounds-checked.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn store_hot(hot: &mut [Hot], b: &Batch, lanes: &Lanes, dt: f64, update: bool) {
    let n = b.n.min(BATCH);
    let dtv = _mm256_set1_pd(dt);
    let mut k = 0;
    while k < n {
        let ld = |a: &[f64; BATCH]| _mm256_loadu_pd(a.as_ptr().add(k));
        let old = ld(&b.imp);
        let imp = if update {
            _mm256_add_pd(old, _mm256_mul_pd(ld(&b.fnorm), dtv))
        } else {
            old
        };
        let rows = transpose4([ld(&b.s[0]), ld(&b.s[1]), ld(&b.s[2]), imp]);
        for (l, &row) in rows.iter().enumerate().take(n - k) {
            let h = &mut hot[lanes.slot[k + l] as usize];
            _mm256_storeu_pd(h as *mut Hot as *mut f64, row);
        }
        k += W;
    }
}

/// `force::pair`'s `add_rows` four lanes at a time: the lanes' forces and n x F_t
/// transposed into rows of the [`Acc`] layout (force, 0, n x F_t, 0), each half added to
/// the first grain's row with one vector addition, and the reaction to the second grain's
/// row (a - f for the force, a + n x F_t), in lane order.
///
/// # Safety
/// The CPU must have AVX2. Rows are indexed with bounds checks; the lane arrays are read
/// at offsets below `BATCH` (k is a multiple of 4 below n <= BATCH).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn add_rows(o: &mut BlockOut, b: &Batch, lanes: &Lanes) {
    let n = b.n.min(BATCH);
    let (g0, g1) = (o.g0, o.g1);
    let len = g1 - g0;
    let z = _mm256_setzero_pd();
    let mut k = 0;
    while k < n {
        let ld = |a: &[f64; BATCH]| _mm256_loadu_pd(a.as_ptr().add(k));
        let fr = transpose4([ld(&b.f[0]), ld(&b.f[1]), ld(&b.f[2]), z]);
        let tr = transpose4([ld(&b.tq[0]), ld(&b.tq[1]), ld(&b.tq[2]), z]);
        for l in 0..W.min(n - k) {
            let q = k + l;
            let (i, j) = (lanes.i[q] as usize, lanes.j[q] as usize);
            let ai = o.acc[i - g0].0.as_mut_ptr();
            // `Acc` is 64-byte aligned: aligned loads and stores of its halves.
            _mm256_store_pd(ai, _mm256_add_pd(_mm256_load_pd(ai), fr[l]));
            _mm256_store_pd(ai.add(4), _mm256_add_pd(_mm256_load_pd(ai.add(4)), tr[l]));
            let rj = if j < g1 {
                j - g0
            } else {
                len + o.spill_pos[lanes.slot[q] as usize] as usize
            };
            let aj = o.acc[rj].0.as_mut_ptr();
            _mm256_store_pd(aj, _mm256_sub_pd(_mm256_load_pd(aj), fr[l]));
            _mm256_store_pd(aj.add(4), _mm256_add_pd(_mm256_load_pd(aj.add(4)), tr[l]));
        }
        k += W;
    }
}

/// `force::pair::add_gravity` grain by grain in vector registers: the row's force half plus
/// m g (a multiply and an add per component, as the plain pass) and its n x F_t half times
/// -R. Each result is stored as four f64, the fourth landing on the next grain's first
/// (which the next grain's store then writes), the last grain's with a masked store of
/// three: the compiler's version of the plain pass gathered each component across eight
/// rows (2.13 against 1.85 ns a grain for the AVX-512 version of this pass, which this one
/// replaced), and masked stores of three for every grain measured slower than these. Non-finite results are found by x - x, NaN exactly
/// when x is infinite or NaN. (Also the pass on CPUs with AVX-512: it needs nothing wider.)
///
/// # Safety
/// The CPU must have AVX2. Every access is within the slices: the loop runs over the
/// shortest of them, a row is 64-byte aligned (`Acc`), and the four-f64 stores at grain
/// k < n - 1 end within grain k + 1.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn add_gravity(
    rows: &[Acc],
    f: &mut [V3],
    t: &mut [V3],
    (mass, radius, g): crate::force::pair::BlockGrains,
) -> bool {
    let n = rows
        .len()
        .min(f.len())
        .min(t.len())
        .min(mass.len())
        .min(radius.len());
    let g4 = _mm256_setr_pd(g[0], g[1], g[2], 0.0);
    let three = _mm256_setr_epi64x(-1, -1, -1, 0);
    let (fp, tp) = (f.as_mut_ptr() as *mut f64, t.as_mut_ptr() as *mut f64);
    let mut bad = _mm256_setzero_pd();
    for k in 0..n {
        let a = rows.as_ptr().add(k) as *const f64;
        let (lo, hi) = (_mm256_load_pd(a), _mm256_load_pd(a.add(4)));
        let fv = _mm256_add_pd(lo, _mm256_mul_pd(_mm256_set1_pd(mass[k]), g4));
        let tv = _mm256_mul_pd(hi, _mm256_set1_pd(-radius[k]));
        if k + 1 < n {
            _mm256_storeu_pd(fp.add(3 * k), fv);
            _mm256_storeu_pd(tp.add(3 * k), tv);
        } else {
            _mm256_maskstore_pd(fp.add(3 * k), three, fv);
            _mm256_maskstore_pd(tp.add(3 * k), three, tv);
        }
        let (df, dt) = (_mm256_sub_pd(fv, fv), _mm256_sub_pd(tv, tv));
        bad = _mm256_or_pd(bad, _mm256_cmp_pd::<_CMP_UNORD_Q>(df, dt));
    }
    _mm256_movemask_pd(bad) & 0x7 == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose4_is_a_transpose() {
        if !crate::cpu::CpuPath::Avx2.supported() {
            return;
        }
        let m: [[f64; 4]; 4] =
            std::array::from_fn(|a| std::array::from_fn(|l| (10 * a + l) as f64));
        // SAFETY: the CPU has AVX2 (checked above); loads and stores of 4-element arrays.
        let out = unsafe {
            transpose4(m.map(|r| _mm256_loadu_pd(r.as_ptr()))).map(|v| {
                let mut o = [0.0; 4];
                _mm256_storeu_pd(o.as_mut_ptr(), v);
                o
            })
        };
        for (l, row) in out.iter().enumerate() {
            for (a, &v) in row.iter().enumerate() {
                assert_eq!(v, m[a][l], "row {l} lane {a}");
            }
        }
    }

    #[test]
    fn the_compress_tables_keep_the_touching_lanes_in_order() {
        for (mask, (pf, pu)) in PERM_F64.iter().zip(&PERM_U32).enumerate() {
            let kept: Vec<i32> = (0..4).filter(|l| mask >> l & 1 == 1).collect();
            for (p, &l) in kept.iter().enumerate() {
                assert_eq!(pu[p], l, "mask {mask:04b}");
                assert_eq!((pf[2 * p], pf[2 * p + 1]), (2 * l, 2 * l + 1));
            }
        }
    }
}

#[cfg(test)]
mod gravity_tests {
    use super::super::Acc;
    use crate::vec3::{is_finite, scale, V3};

    /// The vector pass writes what the plain pass writes, bit for bit, and flags the same
    /// non-finite rows.
    #[test]
    fn vector_gravity_is_the_plain_pass() {
        if !crate::cpu::CpuPath::Avx2.supported() {
            return;
        }
        let mut g = crate::test_rng::Lcg(11);
        for n in [0usize, 1, 2, 7, 8, 9, 33] {
            for bad in [None, Some(0), Some(n / 2), Some(n.saturating_sub(1))] {
                let mut rows: Vec<Acc> = (0..n)
                    .map(|_| {
                        let mut a = [0.0; 8];
                        for q in [0, 1, 2, 4, 5, 6] {
                            a[q] = g.centred();
                        }
                        Acc(a)
                    })
                    .collect();
                if let Some(k) = bad.filter(|&k| k < n) {
                    rows[k].0[5] = f64::INFINITY;
                }
                let mass: Vec<f64> = (0..n).map(|_| 0.5 + g.centred().abs()).collect();
                let radius: Vec<f64> = (0..n).map(|_| 0.5 + g.centred().abs()).collect();
                let gv = [0.1, -0.2, -1.0];
                // One grain beyond the slices on each side, which the pass must not touch.
                let mut f1 = vec![[7.0; 3]; n + 1];
                let mut t1 = vec![[7.0; 3]; n + 1];
                let (mut f2, mut t2) = (f1.clone(), t1.clone());
                // SAFETY: the CPU has the features (checked above).
                let ok1 = unsafe {
                    super::add_gravity(&rows, &mut f1[..n], &mut t1[..n], (&mass, &radius, gv))
                };
                let mut ok2 = true;
                for k in 0..n {
                    let a = &rows[k].0;
                    f2[k] = [
                        a[0] + mass[k] * gv[0],
                        a[1] + mass[k] * gv[1],
                        a[2] + mass[k] * gv[2],
                    ];
                    t2[k] = scale([a[4], a[5], a[6]], -radius[k]);
                    ok2 &= is_finite(f2[k]) & is_finite(t2[k]);
                }
                assert_eq!(ok1, ok2, "n {n} bad {bad:?}");
                let bits = |v: &[V3]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&f1), bits(&f2), "n {n}");
                assert_eq!(bits(&t1), bits(&t2), "n {n}");
            }
        }
    }
}
