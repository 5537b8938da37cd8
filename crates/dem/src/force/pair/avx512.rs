//! The overlap test of the pair phase on CPUs with AVX-512 (F, VL, BW): eight listed pairs
//! per instruction, positions and radii gathered, and the touching pairs compressed into the
//! next lanes of the batch (`vcompress`), with no branch per pair. The scalar loop in
//! `force::pair` does the same pair by pair; both produce the same lanes in the same order
//! with the same arithmetic (separate multiplies and adds, never fused), so results are
//! bitwise identical whichever runs (`tests/determinism.rs` compares them).

use crate::contact::batch::{Batch, BATCH};
use crate::cpu::lanes_below;
use crate::domain::min_image_512;
use crate::force::pair::{
    apply, block_slots, group_transitions, BlockOut, Ctx, Hot, Lanes, Scratch,
};
use crate::force::PhaseReport;
use crate::vec3::V3;
use std::arch::x86_64::*;

/// One block of the pair phase (see `force::pair::run_block_scalar`, which this mirrors).
///
/// # Safety
/// The CPU must have AVX-512 F, VL and BW, and `c.simd_ok` must hold: every partner index
/// in `c.list` is below n = `c.x.len()` = `c.radius.len()`, and 3 n + 2 fits an `i32`. The
/// gathers then read only inside `c.x` and `c.radius`; every other access below is a masked
/// load of a slice's own elements or a store into the batch arrays at an offset of at most
/// `BATCH - 8` (the batch is applied as soon as it holds more than `BATCH - 8` contacts).
#[target_feature(enable = "avx512f,avx512vl,avx512bw")]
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
    let rp = c.radius.as_ptr();
    let len: [f64; 3] = std::array::from_fn(|a| c.sbox.length(a));
    let periodic = c.sbox.periodic;
    let step8 = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let mut n = 0usize;
    let mut q = 0usize;
    while q < m {
        let valid = lanes_below(m - q);
        // Masked-off lanes load index 0 (grain 0 exists: the block has a slot).
        let jv = _mm256_maskz_loadu_epi32(valid, nbr.as_ptr().add(q) as *const i32);
        let iv = _mm256_maskz_loadu_epi32(valid, owner.as_ptr().add(q) as *const i32);
        let j3 = _mm256_add_epi32(_mm256_add_epi32(jv, jv), jv);
        let i3 = _mm256_add_epi32(_mm256_add_epi32(iv, iv), iv);
        let mut d = [_mm512_setzero_pd(); 3];
        for (a, da) in d.iter_mut().enumerate() {
            let xi = _mm512_i32gather_pd::<8>(i3, xp.add(a));
            let xj = _mm512_i32gather_pd::<8>(j3, xp.add(a));
            let v = _mm512_sub_pd(xi, xj);
            *da = if periodic[a] {
                min_image_512(v, len[a])
            } else {
                v
            };
        }
        let rsq = _mm512_add_pd(
            _mm512_add_pd(_mm512_mul_pd(d[0], d[0]), _mm512_mul_pd(d[1], d[1])),
            _mm512_mul_pd(d[2], d[2]),
        );
        // Alike grains: R + R once, not two gathers per eight pairs (the same sum).
        let radsum = match c.uniform {
            Some((r, _)) => _mm512_set1_pd(r + r),
            None => _mm512_add_pd(
                _mm512_i32gather_pd::<8>(iv, rp),
                _mm512_i32gather_pd::<8>(jv, rp),
            ),
        };
        let touching = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(rsq, _mm512_mul_pd(radsum, radsum)) & valid;
        let tb = _mm_maskz_loadu_epi8(valid as u16, o.touch.as_ptr().add(q) as *const i8);
        let was = _mm_test_epi8_mask(tb, tb) as u8;
        let changed = (touching ^ was) & valid;

        // Compress in registers, then store all eight lanes: a masked compress straight to
        // memory is several times slower on current Intel cores, and the lanes past the
        // touching ones are overwritten by the next group or never read.
        let at = n;
        let cp = |v: __m512d| _mm512_maskz_compress_pd(touching, v);
        let ci = |v: __m256i| _mm256_maskz_compress_epi32(touching, v);
        _mm512_storeu_pd(b.del[0].as_mut_ptr().add(at), cp(d[0]));
        _mm512_storeu_pd(b.del[1].as_mut_ptr().add(at), cp(d[1]));
        _mm512_storeu_pd(b.del[2].as_mut_ptr().add(at), cp(d[2]));
        _mm512_storeu_pd(b.rsq.as_mut_ptr().add(at), cp(rsq));
        if c.uniform.is_none() {
            _mm512_storeu_pd(b.radsum.as_mut_ptr().add(at), cp(radsum));
        }
        _mm256_storeu_si256(lanes.i.as_mut_ptr().add(at) as *mut __m256i, ci(iv));
        _mm256_storeu_si256(lanes.j.as_mut_ptr().add(at) as *mut __m256i, ci(jv));
        let sv = _mm256_add_epi32(_mm256_set1_epi32(q as i32), step8);
        _mm256_storeu_si256(lanes.slot.as_mut_ptr().add(at) as *mut __m256i, ci(sv));
        lanes.began[at..at + 8].fill(false);
        if changed != 0 {
            let mut dd = [[0.0f64; 8]; 3];
            for a in 0..3 {
                _mm512_storeu_pd(dd[a].as_mut_ptr(), d[a]);
            }
            let ends = (owner, nbr);
            let (touching, changed) = (touching as u32, changed as u32);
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
        if n > BATCH - 8 {
            b.n = n;
            apply(c, o, b, lanes, &mut rep, &mut kept);
            n = 0;
        }
        q += 8;
    }
    if n > 0 {
        b.n = n;
        apply(c, o, b, lanes, &mut rep, &mut kept);
    }
    (rep, kept)
}

/// Fill the kinematic lanes of a batch (as `Batch::load`): eight contacts per instruction,
/// velocities, spins and histories gathered by the lanes' grain and slot indices.
///
/// # Safety
/// As [`run_block`]: the CPU has AVX-512 F and VL, `c.simd_ok` holds (so every grain index
/// in `lanes` for the first `b.n` lanes is below the grain count: they come from the list),
/// and every slot index of those lanes is below `hot.len()` (they are the block's own slots).
/// Lanes from `b.n` on are masked off: nothing is read for them.
#[target_feature(enable = "avx512f,avx512vl")]
pub(crate) unsafe fn load_batch(c: &Ctx, hot: &[Hot], b: &mut Batch, lanes: &Lanes) {
    let n = b.n.min(BATCH);
    let vp = c.v.as_ptr() as *const f64;
    let wp = c.omega.as_ptr() as *const f64;
    let hp = hot.as_ptr() as *const f64;
    let (rp, mp) = (c.radius.as_ptr(), c.mass.as_ptr());
    let mut k = 0;
    while k < n {
        let m = lanes_below(n - k);
        let iv = _mm256_maskz_loadu_epi32(m, lanes.i.as_ptr().add(k) as *const i32);
        let jv = _mm256_maskz_loadu_epi32(m, lanes.j.as_ptr().add(k) as *const i32);
        let sv = _mm256_maskz_loadu_epi32(m, lanes.slot.as_ptr().add(k) as *const i32);
        let i3 = _mm256_add_epi32(_mm256_add_epi32(iv, iv), iv);
        let j3 = _mm256_add_epi32(_mm256_add_epi32(jv, jv), jv);
        // A `Hot` is four f64: s[0], s[1], s[2], impulse.
        let s4 = _mm256_slli_epi32::<2>(sv);
        let z = _mm512_setzero_pd();
        let (ri, rj, mi, mj) = match c.uniform {
            Some((r, ms)) => {
                let (r, ms) = (_mm512_set1_pd(r), _mm512_set1_pd(ms));
                (r, r, ms, ms)
            }
            None => (
                _mm512_mask_i32gather_pd::<8>(z, m, iv, rp),
                _mm512_mask_i32gather_pd::<8>(z, m, jv, rp),
                _mm512_mask_i32gather_pd::<8>(z, m, iv, mp),
                _mm512_mask_i32gather_pd::<8>(z, m, jv, mp),
            ),
        };
        for a in 0..3 {
            let vi = _mm512_mask_i32gather_pd::<8>(z, m, i3, vp.add(a));
            let vj = _mm512_mask_i32gather_pd::<8>(z, m, j3, vp.add(a));
            let wi = _mm512_mask_i32gather_pd::<8>(z, m, i3, wp.add(a));
            let wj = _mm512_mask_i32gather_pd::<8>(z, m, j3, wp.add(a));
            let s = _mm512_mask_i32gather_pd::<8>(z, m, s4, hp.add(a));
            _mm512_storeu_pd(b.vr[a].as_mut_ptr().add(k), _mm512_sub_pd(vi, vj));
            let ws = _mm512_add_pd(_mm512_mul_pd(wi, ri), _mm512_mul_pd(wj, rj));
            _mm512_storeu_pd(b.wsum[a].as_mut_ptr().add(k), ws);
            _mm512_storeu_pd(b.s[a].as_mut_ptr().add(k), s);
        }
        let i4 = _mm256_add_epi32(s4, _mm256_set1_epi32(3));
        _mm512_storeu_pd(
            b.imp.as_mut_ptr().add(k),
            _mm512_mask_i32gather_pd::<8>(z, m, i4, hp),
        );
        // (Alike grains: the law reads none of these; see `Batch::evaluate`.)
        if c.uniform.is_none() {
            _mm512_storeu_pd(b.ri.as_mut_ptr().add(k), ri);
            _mm512_storeu_pd(b.rj.as_mut_ptr().add(k), rj);
            _mm512_storeu_pd(b.mi.as_mut_ptr().add(k), mi);
            _mm512_storeu_pd(b.mj.as_mut_ptr().add(k), mj);
        }
        k += 8;
    }
}

/// [`crate::force::pair`]'s `store_hot` eight lanes at a time: the lanes' new s (three
/// vectors) and impulse (the old one, read by [`load_batch`], plus fnorm dt) transposed
/// into eight `Hot` rows of four f64, each stored to its slot with one store. Same
/// operations per lane.
///
/// # Safety
/// The CPU must have AVX-512 F; the batch was loaded by [`load_batch`] (its `imp` lanes
/// are the slots' impulses). The stores are bounds-checked.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn store_hot(hot: &mut [Hot], b: &Batch, lanes: &Lanes, dt: f64, update: bool) {
    let n = b.n.min(BATCH);
    // Rows (0, 2) and (4, 6) of the transpose, from the pairs (s0, s1) and (s2, impulse).
    let idx_lo = _mm512_setr_epi64(0, 1, 8, 9, 2, 3, 10, 11);
    let idx_hi = _mm512_setr_epi64(4, 5, 12, 13, 6, 7, 14, 15);
    let dtv = _mm512_set1_pd(dt);
    let mut k = 0;
    while k < n {
        let old = _mm512_loadu_pd(b.imp.as_ptr().add(k));
        let imp = if update {
            _mm512_add_pd(
                old,
                _mm512_mul_pd(_mm512_loadu_pd(b.fnorm.as_ptr().add(k)), dtv),
            )
        } else {
            old
        };
        let ld = |a: &[f64; BATCH]| _mm512_loadu_pd(a.as_ptr().add(k));
        let (s0, s1, s2) = (ld(&b.s[0]), ld(&b.s[1]), ld(&b.s[2]));
        let t0 = _mm512_unpacklo_pd(s0, s1);
        let t1 = _mm512_unpackhi_pd(s0, s1);
        let t2 = _mm512_unpacklo_pd(s2, imp);
        let t3 = _mm512_unpackhi_pd(s2, imp);
        let r02 = _mm512_permutex2var_pd(t0, idx_lo, t2);
        let r46 = _mm512_permutex2var_pd(t0, idx_hi, t2);
        let r13 = _mm512_permutex2var_pd(t1, idx_lo, t3);
        let r57 = _mm512_permutex2var_pd(t1, idx_hi, t3);
        let lo = _mm512_castpd512_pd256;
        let hi = |v: __m512d| _mm512_extractf64x4_pd::<1>(v);
        let rows = [
            lo(r02),
            lo(r13),
            hi(r02),
            hi(r13),
            lo(r46),
            lo(r57),
            hi(r46),
            hi(r57),
        ];
        for (l, &row) in rows.iter().enumerate().take(n - k) {
            let h = &mut hot[lanes.slot[k + l] as usize];
            _mm256_storeu_pd(h as *mut Hot as *mut f64, row);
        }
        k += 8;
    }
}

/// [`crate::force::pair`]'s `add_rows` eight lanes at a time: the lanes' forces and n x F_t
/// (six vectors of eight) transposed into eight rows of the [`Acc`] layout, each added to
/// its first grain's row with one vector addition, and its reaction to its second grain's
/// row with one addition and one masked subtraction (the force lanes: a - f, as the scalar
/// path). Same operations per component, in the same lane order.
///
/// # Safety
/// The CPU must have AVX-512 F. Rows are indexed with bounds checks; the lane arrays are
/// read at offsets below `BATCH` (the batch's lanes, a multiple of 8).
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn add_rows(o: &mut BlockOut, b: &Batch, lanes: &Lanes) {
    let n = b.n.min(BATCH);
    let (g0, g1) = (o.g0, o.g1);
    let len = g1 - g0;
    let z = _mm512_setzero_pd();
    let mut k = 0;
    while k < n {
        // (k + 8 <= BATCH: k is a multiple of 8 below n <= BATCH.)
        let ld = |a: &[f64; BATCH]| _mm512_loadu_pd(a.as_ptr().add(k));
        let r = [
            ld(&b.f[0]),
            ld(&b.f[1]),
            ld(&b.f[2]),
            z,
            ld(&b.tq[0]),
            ld(&b.tq[1]),
            ld(&b.tq[2]),
            z,
        ];
        let rows = transpose8(r);
        for (l, &row) in rows.iter().enumerate().take(n - k) {
            let q = k + l;
            let (i, j) = (lanes.i[q] as usize, lanes.j[q] as usize);
            let ai = o.acc[i - g0].0.as_mut_ptr();
            // `Acc` is 64-byte aligned: aligned loads and stores.
            _mm512_store_pd(ai, _mm512_add_pd(_mm512_load_pd(ai), row));
            let rj = if j < g1 {
                j - g0
            } else {
                len + o.spill_pos[lanes.slot[q] as usize] as usize
            };
            let aj = o.acc[rj].0.as_mut_ptr();
            let old = _mm512_load_pd(aj);
            let sum = _mm512_add_pd(old, row);
            _mm512_store_pd(aj, _mm512_mask_sub_pd(sum, 0x0F, old, row));
        }
        k += 8;
    }
}

/// The 8 x 8 transpose of eight vectors of f64: row l of the result holds lane l of each.
#[inline(always)]
unsafe fn transpose8(r: [__m512d; 8]) -> [__m512d; 8] {
    // Pairs of lanes, then quads of 128 bits (`shuffle_f64x2`: two quads of each source).
    let t0 = _mm512_unpacklo_pd(r[0], r[1]);
    let t1 = _mm512_unpackhi_pd(r[0], r[1]);
    let t2 = _mm512_unpacklo_pd(r[2], r[3]);
    let t3 = _mm512_unpackhi_pd(r[2], r[3]);
    let t4 = _mm512_unpacklo_pd(r[4], r[5]);
    let t5 = _mm512_unpackhi_pd(r[4], r[5]);
    let t6 = _mm512_unpacklo_pd(r[6], r[7]);
    let t7 = _mm512_unpackhi_pd(r[6], r[7]);
    let u0 = _mm512_shuffle_f64x2::<0x44>(t0, t2);
    let u1 = _mm512_shuffle_f64x2::<0xEE>(t0, t2);
    let u2 = _mm512_shuffle_f64x2::<0x44>(t1, t3);
    let u3 = _mm512_shuffle_f64x2::<0xEE>(t1, t3);
    let v0 = _mm512_shuffle_f64x2::<0x44>(t4, t6);
    let v1 = _mm512_shuffle_f64x2::<0xEE>(t4, t6);
    let v2 = _mm512_shuffle_f64x2::<0x44>(t5, t7);
    let v3 = _mm512_shuffle_f64x2::<0xEE>(t5, t7);
    [
        _mm512_shuffle_f64x2::<0x88>(u0, v0),
        _mm512_shuffle_f64x2::<0x88>(u2, v2),
        _mm512_shuffle_f64x2::<0xDD>(u0, v0),
        _mm512_shuffle_f64x2::<0xDD>(u2, v2),
        _mm512_shuffle_f64x2::<0x88>(u1, v1),
        _mm512_shuffle_f64x2::<0x88>(u3, v3),
        _mm512_shuffle_f64x2::<0xDD>(u1, v1),
        _mm512_shuffle_f64x2::<0xDD>(u3, v3),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose8_is_a_transpose() {
        if !crate::cpu::CpuPath::Avx512.supported() {
            return;
        }
        let mut m = [[0.0f64; 8]; 8];
        for (a, row) in m.iter_mut().enumerate() {
            for (l, v) in row.iter_mut().enumerate() {
                *v = (10 * a + l) as f64;
            }
        }
        // SAFETY: the CPU has AVX-512 F (checked above); the loads and stores are of
        // 8-element arrays.
        let out = unsafe {
            let r = m.map(|row| _mm512_loadu_pd(row.as_ptr()));
            transpose8(r).map(|v| {
                let mut o = [0.0; 8];
                _mm512_storeu_pd(o.as_mut_ptr(), v);
                o
            })
        };
        for (l, row) in out.iter().enumerate() {
            for (a, &v) in row.iter().enumerate() {
                assert_eq!(v, m[a][l], "row {l} lane {a}");
            }
        }
    }
}
