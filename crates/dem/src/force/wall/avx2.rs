//! The wall phase of a block on the AVX2 path: [`crate::force::wall`]'s
//! chunked path with the per-candidate work of the common case done four candidates at a
//! time, as [`crate::force::wall::avx512`] does it eight at a time, but without gathers (slow on
//! some cores):
//! - the geometry's lanes are filled candidate by candidate, by the chunked path's
//!   [`fill_lanes`];
//! - a group of four whose candidates are all on revolution facets, each either out of
//!   reach or touching with a plain foot, has its touching ones compressed into the law's
//!   lanes by a permutation looked up from the touch mask (`force::pair::avx2`'s tables), in
//!   candidate order; any other group takes the chunked path's per-candidate choice;
//! - the law's velocity, spin and history lanes are read as grain rows and transposed
//!   when the lanes are evaluated, and the checks of a contact are made only for the lanes
//!   whose vector test flags them (a contact that begins, a centre beyond the wall, an
//!   overlap over the limit).
//!
//! Every value is the chunked path's, by the same operations, and every report is made in
//! the same order (candidate order), so the results are bitwise those of
//! [`crate::force::wall::wall_contacts_scalar`] (`force::wall`'s tests compare the paths).

use crate::contact::batch::{Batch, BATCH};
use crate::contact::{ContactHist, ContactOut, HIST_F64S};
const _: () = assert!(HIST_F64S.is_multiple_of(3));
use crate::force::pair::avx2::{columns3, PERM_F64};
use crate::force::pair::{Ctx, Scratch};
use crate::force::wall::{
    begin_wall_contact, clear_lanes, fill_lanes, geometry, place_candidate, relative_lanes,
    store_lane, FacetTable, WallLanes,
};
use crate::force::{PhaseReport, WallCand};
use crate::walls::Wall;
use std::arch::x86_64::*;

/// Lanes per vector of f64.
const W: usize = 4;

/// Whether [`wall_contacts`] may run for this block: the CPU has AVX2 (and no AVX-512, for
/// `force::wall::avx512`), every wall shares one mu and curvature convention (`table.shared`), and
/// the grain arrays are as long as the positions (the rows read below are those of grains
/// whose position was read, bounds-checked).
pub(crate) fn usable(c: &Ctx, table: &FacetTable, cand: &[WallCand], hist: &[ContactHist]) -> bool {
    c.kernels.avx2_only()
        && table.shared.is_some()
        && cand.len() == hist.len()
        && c.v.len() == c.x.len()
        && c.omega.len() == c.x.len()
        && c.radius.len() == c.x.len()
        && c.mass.len() == c.x.len()
}

/// The block's wall contacts (see the module documentation).
///
/// # Safety
/// The CPU must have AVX2, [`usable`] must hold for these arguments, and `out` must have
/// `cand.len()` entries. Every grain that reaches a law lane had its position read by the
/// bounds-checked `Shared::get`, so its rows of `c.v` and `c.omega` (as long as `c.x`)
/// are inside those arrays; every candidate index in a law lane is below `cand.len()` =
/// `hist.len()`. Vector stores into the lanes are at offsets of at most `BATCH - 4` (the
/// lanes are evaluated once they hold more than `BATCH - 4`).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn wall_contacts(
    c: &Ctx,
    walls: &[(u64, Wall)],
    table: &FacetTable,
    cand: &[WallCand],
    hist: &mut [ContactHist],
    out: &mut [ContactOut],
    sc: &mut Scratch,
) -> PhaseReport {
    // (The pair phase has applied its last batch: the batch is free.)
    let Scratch {
        batch: b, walls: g, ..
    } = sc;
    let (b, g): (&mut Batch, &mut WallLanes) = (b, g);
    let mut rep = PhaseReport::default();
    let (mu, curv) = table.shared.unwrap_or((0.0, 0));
    // Per lane of the chunk, whether its facet is a revolution wall's.
    let mut rev = [false; BATCH];
    // The law lanes filled so far.
    let mut n = 0usize;
    for c0 in (0..cand.len()).step_by(BATCH) {
        let c1 = (c0 + BATCH).min(cand.len());
        let m = c1 - c0;
        // (One convention: `table.shared`.)
        fill_lanes(c, table, &cand[c0..c1], g, &mut rev);
        match curv {
            1 => geometry::<1>(c.kernels, g, m),
            2 => geometry::<2>(c.kernels, g, m),
            _ => geometry::<0>(c.kernels, g, m),
        }
        for k in (0..m).step_by(W) {
            let cnt = (m - k).min(W);
            let valid = (1u32 << cnt) - 1;
            let (mut near, mut plain, mut on_rev) = (0u32, 0u32, 0u32);
            for l in 0..cnt {
                near |= (g.near[k + l] as u32) << l;
                plain |= (g.plain[k + l] as u32) << l;
                on_rev |= (rev[k + l] as u32) << l;
            }
            if on_rev == valid && near & !plain & valid == 0 {
                // Out of reach: an ended contact is recorded, the rest cleared.
                let gone = valid & !near;
                clear_lanes(c, walls, cand, c0 + k, gone, (hist, out), &mut rep);
                // Touching: their geometry into the next law lanes, in candidate order
                // (all four lanes stored, the touching ones first; the rest is
                // overwritten by the next group or never read).
                let touch = plain & valid;
                let pf = _mm256_loadu_si256(PERM_F64[touch as usize].as_ptr() as *const __m256i);
                let cp = |v: &[f64; BATCH]| {
                    let v = _mm256_loadu_pd(v.as_ptr().add(k));
                    _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(v), pf))
                };
                for a in 0..3 {
                    _mm256_storeu_pd(b.del[a].as_mut_ptr().add(n), cp(&g.del[a]));
                }
                _mm256_storeu_pd(b.reff.as_mut_ptr().add(n), cp(&g.reff));
                _mm256_storeu_pd(g.ldist.as_mut_ptr().add(n), cp(&g.dist));
                let mut t = touch;
                while t != 0 {
                    let l = t.trailing_zeros() as usize;
                    t &= t - 1;
                    let ci = c0 + k + l;
                    g.cand[n] = ci as u32;
                    g.grain[n] = cand[ci].grain;
                    n += 1;
                }
            } else {
                for l in 0..cnt {
                    let at = (c0 + k + l, k + l, true);
                    place_candidate(c, walls, cand, at, (b, g), (hist, out), &mut rep, &mut n);
                }
            }
            if n > BATCH - W {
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
/// As [`wall_contacts`]: the lanes' grains are those of positions read with bounds checks,
/// and their candidates are below `hist.len()`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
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
    // (`ContactHist` is repr(C): s at f64 offsets 0, 1, 2 of `HIST_F64S` (nine), so the s
    // of candidate q is the row 3 q of an array of rows of three.)
    let hp = hist.as_ptr() as *const f64;
    let mut k = 0;
    while k < n {
        // Lanes from n on repeat lane n - 1 (computed on, never read).
        let lane = |l: usize| (k + l).min(n - 1);
        let gr: [usize; W] = std::array::from_fn(|l| g.grain[lane(l)] as usize);
        let ci: [usize; W] = std::array::from_fn(|l| g.cand[lane(l)] as usize);
        let (ri, mass) = match c.uniform {
            Some((r, ms)) => (_mm256_set1_pd(r), _mm256_set1_pd(ms)),
            None => {
                let r = gr.map(|q| c.radius[q]);
                let ms = gr.map(|q| c.mass[q]);
                (
                    _mm256_setr_pd(r[0], r[1], r[2], r[3]),
                    _mm256_setr_pd(ms[0], ms[1], ms[2], ms[3]),
                )
            }
        };
        let v = columns3(vp, gr);
        let w = columns3(wp, gr);
        let s = columns3(hp, ci.map(|q| HIST_F64S / 3 * q));
        let ld = |a: &[f64; BATCH]| _mm256_loadu_pd(a.as_ptr().add(k));
        let d = [ld(&b.del[0]), ld(&b.del[1]), ld(&b.del[2])];
        for a in 0..3 {
            _mm256_storeu_pd(b.vr[a].as_mut_ptr().add(k), v[a]);
            _mm256_storeu_pd(b.wsum[a].as_mut_ptr().add(k), _mm256_mul_pd(w[a], ri));
            _mm256_storeu_pd(b.s[a].as_mut_ptr().add(k), s[a]);
        }
        // dot(del, del), left to right.
        let rsq = _mm256_add_pd(
            _mm256_add_pd(_mm256_mul_pd(d[0], d[0]), _mm256_mul_pd(d[1], d[1])),
            _mm256_mul_pd(d[2], d[2]),
        );
        _mm256_storeu_pd(b.rsq.as_mut_ptr().add(k), rsq);
        for a in [&mut b.radsum, &mut b.ri, &mut b.rj] {
            _mm256_storeu_pd(a.as_mut_ptr().add(k), ri);
        }
        _mm256_storeu_pd(b.meff.as_mut_ptr().add(k), mass);
        k += W;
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
        let ld = |a: &[f64; BATCH]| _mm256_loadu_pd(a.as_ptr().add(k));
        let ratio = _mm256_div_pd(
            _mm256_sub_pd(ld(&b.radsum), ld(&b.r)),
            _mm256_mul_pd(_mm256_set1_pd(2.0), ld(&b.radsum)),
        );
        let over = _mm256_cmp_pd::<_CMP_GT_OQ>(ratio, _mm256_set1_pd(c.max_overlap));
        let beyond = _mm256_cmp_pd::<_CMP_LE_OQ>(ld(&g.ldist), _mm256_setzero_pd());
        let valid = (1u64 << (n - k).min(W)) - 1;
        let f = _mm256_movemask_pd(_mm256_or_pd(over, beyond)) as u64;
        flagged |= (f & valid) << k;
        k += W;
    }
    for q in 0..n {
        let check = flagged >> q & 1 == 1;
        store_lane(c, (walls, cand), (b, g), q, (hist, out), rep, check);
    }
    b.n = 0;
}
