//! The wall phase of a block on CPUs with AVX-512 (F, VL, BW): [`crate::force::wall`]'s
//! chunked path with its per-candidate scalar work moved into vector lanes.
//!
//! The chunked path computes the geometry in vector lanes but fills those lanes, picks each
//! candidate's outcome and fills the law's lanes one candidate at a time: about twenty
//! scalar stores and as many loads per candidate, which cost more than the geometry and the
//! law together. Here, eight candidates at a time:
//! - their grains' positions and their facets' constants are gathered into the geometry's
//!   lanes (the facet table is a few entries, in cache);
//! - the geometry is [`force::wall::geometry`], unchanged;
//! - a group whose candidates are all on revolution facets, each either out of reach or
//!   touching with a plain foot (see [`force::wall::geometry`]), has its touching ones
//!   compressed into the law's lanes (`vcompress`), in candidate order; any other group
//!   takes the chunked path's per-candidate choice, candidate by candidate, into the same
//!   lanes;
//! - the law's kinematic lanes (velocity, spin, mass, history) are gathered by grain and
//!   candidate when the lanes are evaluated, and the checks of a contact are made only for
//!   the lanes whose vector test flags them (a contact that begins, a centre beyond the
//!   wall, an overlap over the limit).
//!
//! Every value is the chunked path's, by the same operations, and every report is made in
//! the same order (candidate order), so the results are bitwise those of
//! [`force::wall::wall_contacts_scalar`] (`force::wall`'s tests compare the three paths).

use crate::contact::batch::{Batch, BATCH};
use crate::contact::{ContactHist, ContactOut, HIST_F64S};
use crate::cpu::lanes_below;
use crate::force::pair::{Ctx, Scratch};
use crate::force::wall::{
    begin_wall_contact, clear_lanes, geometry, place_candidate, relative_lanes, store_lane,
    FacetTable, WallLanes,
};
use crate::force::{PhaseReport, WallCand};
use crate::walls::Wall;
use std::arch::x86_64::*;

/// Whether [`wall_contacts`] may run for this block: the CPU has the features, `c.simd_ok`
/// holds (grain arrays of n grains, 3 n + 2 within an i32), every wall shares one mu and
/// curvature convention (`table.shared`), and the candidates' indices fit the gathers'
/// 32-bit offsets.
pub(crate) fn usable(c: &Ctx, table: &FacetTable, cand: &[WallCand], hist: &[ContactHist]) -> bool {
    c.kernels.avx512()
        && c.simd_ok
        && table.shared.is_some()
        && cand.len() == hist.len()
        && hist.len() < i32::MAX as usize / HIST_F64S
        && c.v.len() == c.x.len()
        && c.omega.len() == c.x.len()
        && c.mass.len() == c.x.len()
}

/// The block's wall contacts (see the module documentation).
///
/// # Safety
/// [`usable`] must hold for these arguments, and `out` must have `cand.len()` entries. The
/// gathers then read only inside `c.x`, `c.v`, `c.omega`, `c.radius`, `c.mass` (grain
/// indices are tested against the grain count first, per group), inside the facet table
/// (slots and facets tested likewise) and inside `hist` (candidate indices are the
/// block's own). A group with an index out of range takes the per-candidate path, whose
/// indexing is bounds-checked.
#[target_feature(enable = "avx512f,avx512vl,avx512bw")]
pub(crate) unsafe fn wall_contacts(
    c: &Ctx,
    walls: &[(u64, Wall)],
    table: &FacetTable,
    cand: &[WallCand],
    hist: &mut [ContactHist],
    out: &mut [ContactOut],
    sc: &mut Scratch,
) -> PhaseReport {
    let Scratch {
        batch: b, walls: g, ..
    } = sc;
    let (b, g): (&mut Batch, &mut WallLanes) = (b, g);
    let mut rep = PhaseReport::default();
    let (mu, curv) = table.shared.unwrap_or((0.0, 0));
    let t = &table.soa;
    let n_grains = c.x.len() as i32;
    let (n_slots, n_facets) = (t.first.len() as i32, t.flags.len() as i32);
    let xp = c.x.as_ptr() as *const f64;
    let cp = cand.as_ptr() as *const i32;
    let step8 = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let z = _mm512_setzero_pd();
    let zi = _mm256_setzero_si256();
    // The law lanes filled so far.
    let mut n = 0usize;
    for c0 in (0..cand.len()).step_by(BATCH) {
        let m = (cand.len() - c0).min(BATCH);
        // Per group of the chunk: whether its indices are all in range, and which of its
        // lanes are on revolution facets.
        let mut sound = [true; BATCH / 8];
        let mut rev = [0u8; BATCH / 8];
        for (q, k) in (0..m).step_by(8).enumerate() {
            let valid = lanes_below(m - k);
            // (grain, slot, facet) of lane l at 3 (c0 + k + l) + 0, 1, 2 (`WallCand` is
            // repr(C), three u32).
            let at = _mm256_mullo_epi32(
                _mm256_add_epi32(_mm256_set1_epi32((c0 + k) as i32), step8),
                _mm256_set1_epi32(3),
            );
            let gr = _mm256_mmask_i32gather_epi32::<4>(zi, valid, at, cp);
            let sl = _mm256_mmask_i32gather_epi32::<4>(
                zi,
                valid,
                _mm256_add_epi32(at, _mm256_set1_epi32(1)),
                cp,
            );
            let fa = _mm256_mmask_i32gather_epi32::<4>(
                zi,
                valid,
                _mm256_add_epi32(at, _mm256_set1_epi32(2)),
                cp,
            );
            // (Unsigned compares: an index read as negative is out of range too.)
            let ok_g = _mm256_cmplt_epu32_mask(gr, _mm256_set1_epi32(n_grains));
            let ok_s = _mm256_cmplt_epu32_mask(sl, _mm256_set1_epi32(n_slots));
            let first = _mm256_mmask_i32gather_epi32::<4>(zi, valid & ok_s, sl, t.first.as_ptr());
            let gf = _mm256_add_epi32(first, fa);
            let ok_f = _mm256_cmplt_epu32_mask(gf, _mm256_set1_epi32(n_facets));
            let ok = ok_g & ok_s & ok_f;
            if ok & valid != valid {
                sound[q] = false;
                continue;
            }
            let g3 = _mm256_mullo_epi32(gr, _mm256_set1_epi32(3));
            let st = |dst: &mut [f64; BATCH], v: __m512d| {
                _mm512_storeu_pd(dst.as_mut_ptr().add(k), v);
            };
            st(&mut g.px, _mm512_mask_i32gather_pd::<8>(z, valid, g3, xp));
            st(
                &mut g.py,
                _mm512_mask_i32gather_pd::<8>(z, valid, g3, xp.add(1)),
            );
            st(
                &mut g.pz,
                _mm512_mask_i32gather_pd::<8>(z, valid, g3, xp.add(2)),
            );
            let ri = match c.uniform {
                Some((r, _)) => _mm512_set1_pd(r),
                None => _mm512_mask_i32gather_pd::<8>(z, valid, gr, c.radius.as_ptr()),
            };
            st(&mut g.ri, ri);
            let tf = |a: &[f64]| _mm512_mask_i32gather_pd::<8>(z, valid, gf, a.as_ptr());
            st(&mut g.ax, tf(&t.ax));
            st(&mut g.ay, tf(&t.ay));
            for e in 0..4 {
                st(&mut g.seg[e], tf(&t.seg[e]));
            }
            st(&mut g.seglen, tf(&t.seglen));
            st(&mut g.cosphi, tf(&t.cosphi));
            let flags = _mm256_mmask_i32gather_epi32::<4>(zi, valid, gf, t.flags.as_ptr());
            let bit = |b: i32| _mm256_test_epi32_mask(flags, _mm256_set1_epi32(b));
            let one = _mm_set1_epi8(1);
            _mm_storel_epi64(
                g.lower.as_mut_ptr().add(k) as *mut __m128i,
                _mm_maskz_mov_epi8(bit(2) as u16, one),
            );
            _mm_storel_epi64(
                g.upper.as_mut_ptr().add(k) as *mut __m128i,
                _mm_maskz_mov_epi8(bit(4) as u16, one),
            );
            rev[q] = bit(1) & valid;
        }
        match curv {
            1 => geometry::<1>(c.kernels, g, m),
            2 => geometry::<2>(c.kernels, g, m),
            _ => geometry::<0>(c.kernels, g, m),
        }
        for (q, k) in (0..m).step_by(8).enumerate() {
            let valid = lanes_below(m - k);
            let ld8 = |a: &[bool; BATCH]| {
                let v = _mm_loadl_epi64(a.as_ptr().add(k) as *const __m128i);
                _mm_test_epi8_mask(v, v) as u8
            };
            let (near, plain) = (ld8(&g.near), ld8(&g.plain));
            let simple = sound[q] && rev[q] == valid && near & !plain & valid == 0;
            if simple {
                // Out of reach: an ended contact is recorded, the rest cleared.
                let gone = (valid & !near) as u32;
                clear_lanes(c, walls, cand, c0 + k, gone, (hist, out), &mut rep);
                // Touching: their geometry into the next law lanes, in candidate order.
                let touch = plain & valid;
                let cpd = |v: &[f64; BATCH]| {
                    _mm512_maskz_compress_pd(touch, _mm512_loadu_pd(v.as_ptr().add(k)))
                };
                for a in 0..3 {
                    _mm512_storeu_pd(b.del[a].as_mut_ptr().add(n), cpd(&g.del[a]));
                }
                _mm512_storeu_pd(b.reff.as_mut_ptr().add(n), cpd(&g.reff));
                _mm512_storeu_pd(g.ldist.as_mut_ptr().add(n), cpd(&g.dist));
                let ci = _mm256_add_epi32(_mm256_set1_epi32((c0 + k) as i32), step8);
                _mm256_storeu_si256(
                    g.cand.as_mut_ptr().add(n) as *mut __m256i,
                    _mm256_maskz_compress_epi32(touch, ci),
                );
                let at = _mm256_mullo_epi32(ci, _mm256_set1_epi32(3));
                let gr = _mm256_mmask_i32gather_epi32::<4>(zi, touch, at, cp);
                _mm256_storeu_si256(
                    g.grain.as_mut_ptr().add(n) as *mut __m256i,
                    _mm256_maskz_compress_epi32(touch, gr),
                );
                n += touch.count_ones() as usize;
            } else {
                for l in 0..(m - k).min(8) {
                    // (An unsound group's geometry lanes were not filled.)
                    let at = (c0 + k + l, k + l, sound[q]);
                    place_candidate(c, walls, cand, at, (b, g), (hist, out), &mut rep, &mut n);
                }
            }
            if n > BATCH - 8 {
                flush(c, walls, cand, b, g, n, mu, hist, out, &mut rep);
                n = 0;
            }
        }
    }
    if n > 0 {
        flush(c, walls, cand, b, g, n, mu, hist, out, &mut rep);
    }
    rep
}

/// Evaluate the first `n` law lanes (their geometry, candidate and grain set) and write
/// each one's history, force and checks back, in lane order.
///
/// # Safety
/// As [`wall_contacts`]: the lanes' grains are below the grain count and their candidates
/// below `hist.len()` (both were tested, or come from bounds-checked indexing).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512vl,avx512bw")]
unsafe fn flush(
    c: &Ctx,
    walls: &[(u64, Wall)],
    cand: &[WallCand],
    b: &mut Batch,
    g: &mut WallLanes,
    n: usize,
    mu: f64,
    hist: &mut [ContactHist],
    out: &mut [ContactOut],
    rep: &mut PhaseReport,
) {
    let (dt, update) = (c.dt, c.update);
    // A contact that begins now starts with no history.
    for q in 0..n {
        g.began[q] = begin_wall_contact(&mut hist[g.cand[q] as usize], c.step);
    }
    let (vp, wp) = (c.v.as_ptr() as *const f64, c.omega.as_ptr() as *const f64);
    let hp = hist.as_ptr() as *const f64;
    let z = _mm512_setzero_pd();
    let mut k = 0;
    while k < n {
        let m = lanes_below(n - k);
        let gr = _mm256_maskz_loadu_epi32(m, g.grain.as_ptr().add(k) as *const i32);
        let ci = _mm256_maskz_loadu_epi32(m, g.cand.as_ptr().add(k) as *const i32);
        let g3 = _mm256_mullo_epi32(gr, _mm256_set1_epi32(3));
        // (`ContactHist` is repr(C): s at f64 offsets 0, 1, 2 of `HIST_F64S`.)
        let c6 = _mm256_mullo_epi32(ci, _mm256_set1_epi32(HIST_F64S as i32));
        let (ri, mass) = match c.uniform {
            Some((r, ms)) => (_mm512_set1_pd(r), _mm512_set1_pd(ms)),
            None => (
                _mm512_mask_i32gather_pd::<8>(z, m, gr, c.radius.as_ptr()),
                _mm512_mask_i32gather_pd::<8>(z, m, gr, c.mass.as_ptr()),
            ),
        };
        let ld = |a: &[f64; BATCH]| _mm512_loadu_pd(a.as_ptr().add(k));
        let d = [ld(&b.del[0]), ld(&b.del[1]), ld(&b.del[2])];
        for a in 0..3 {
            let v = _mm512_mask_i32gather_pd::<8>(z, m, g3, vp.add(a));
            let w = _mm512_mask_i32gather_pd::<8>(z, m, g3, wp.add(a));
            let s = _mm512_mask_i32gather_pd::<8>(z, m, c6, hp.add(a));
            _mm512_storeu_pd(b.vr[a].as_mut_ptr().add(k), v);
            _mm512_storeu_pd(b.wsum[a].as_mut_ptr().add(k), _mm512_mul_pd(w, ri));
            _mm512_storeu_pd(b.s[a].as_mut_ptr().add(k), s);
        }
        // dot(del, del), left to right.
        let rsq = _mm512_add_pd(
            _mm512_add_pd(_mm512_mul_pd(d[0], d[0]), _mm512_mul_pd(d[1], d[1])),
            _mm512_mul_pd(d[2], d[2]),
        );
        _mm512_storeu_pd(b.rsq.as_mut_ptr().add(k), rsq);
        for a in [&mut b.radsum, &mut b.ri, &mut b.rj] {
            _mm512_storeu_pd(a.as_mut_ptr().add(k), ri);
        }
        _mm512_storeu_pd(b.meff.as_mut_ptr().add(k), mass);
        k += 8;
    }
    // (Where walls move: the velocity relative to the wall's surface.)
    relative_lanes(c, cand, b, g, n);
    b.n = n;
    b.evaluate_given(c.law, mu, dt, update, c.kernels);
    // The lanes whose checks can note something (as `check_wall_contact` decides them:
    // an impact to check, a centre beyond the wall, an overlap over the limit).
    let mut flagged = 0u64;
    let mut k = 0;
    while k < n {
        let m = lanes_below(n - k);
        let ld = |a: &[f64; BATCH]| _mm512_loadu_pd(a.as_ptr().add(k));
        let ratio = _mm512_div_pd(
            _mm512_sub_pd(ld(&b.radsum), ld(&b.r)),
            _mm512_mul_pd(_mm512_set1_pd(2.0), ld(&b.radsum)),
        );
        let over = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(ratio, _mm512_set1_pd(c.max_overlap));
        let beyond = _mm512_cmp_pd_mask::<_CMP_LE_OQ>(ld(&g.ldist), z);
        flagged |= (((over | beyond) & m) as u64) << k;
        k += 8;
    }
    for q in 0..n {
        let check = flagged >> q & 1 == 1;
        store_lane(c, (walls, cand), (b, g), q, (hist, out), rep, check);
    }
    b.n = 0;
}
