//! The contact candidates: the pairs of the Verlet list (skin `skin`) whose surfaces are
//! within a much thinner margin, and every Verlet pair of the few grains exempt from the
//! speed limit (the fastest at the build), rebuilt from that list whenever some other grain
//! may have travelled half the margin since, and carrying the contact memory over.
//!
//! The force pass tests and keeps memory only for these pairs: in a dense packing they are
//! about 1.3 times the touching ones, where the Verlet list holds about 1.8 times, so the
//! pass tests a third fewer pairs and streams a third less contact memory. A pair outside
//! the candidates was at least `margin` apart at their build, and each of its grains (not
//! exempt) has moved less than `margin / 2` since: it cannot touch. The candidates keep the Verlet list's order
//! (grain by grain, partners ascending) and every touching pair, so the forces, summed over
//! touching pairs in that order, are bitwise those of a pass over the whole Verlet list:
//! when the candidates are rebuilt changes nothing but the time taken.

use crate::contact::memory::{Hot, PairMem};
use crate::domain::SimBox;
use crate::neighbor::HalfList;
use crate::vec3::{dot, V3};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// The margin of the candidates as a fraction of the Verlet skin: thinner means fewer
/// candidates but more frequent rebuilds (each a pass over the Verlet list); 0.15 was the
/// fastest of 0.05-0.25 on the benchmark's hopper (`bench/results/`). Results do not depend
/// on it.
pub const MARGIN_OF_SKIN: f64 = 0.15;

/// One grain in this many, the fastest at a build, is exempt from the speed limit that
/// bounds the others' travel (see `Simulation::set_speed_limit`): all its Verlet pairs are
/// candidates.
pub const EXEMPT_PER: usize = 100;

/// Grains per parallel job of a rebuild.
const CHUNK: usize = 2048;

/// No old slot.
const NONE: u32 = u32::MAX;

/// One job's candidates: per grain their number, and per candidate its slot in the Verlet
/// list and its slot among the old candidates (or `NONE`).
struct Part {
    count: Vec<u32>,
    vslot: Vec<u32>,
    had: Vec<u32>,
}

/// The candidates with what the force pass needs of them.
#[derive(Debug, Clone, Default)]
pub(crate) struct Candidates {
    pub list: HalfList,
    pub mem: PairMem,
    /// The first grain of each slot.
    pub owner: Vec<u32>,
    /// Each slot's spill entry (that of its Verlet slot: the blocks are the Verlet list's).
    pub spill_pos: Vec<u32>,
    /// Each slot's slot in the Verlet list (ascending).
    pub vslot: Vec<u32>,
}

/// Buffers for a build's new arrays, their contents stale (reused, they need not be mapped
/// and faulted in afresh): the previous build's hot memory, neighbors, owners and spill
/// entries.
#[derive(Debug, Default)]
pub(crate) struct Spare {
    pub hot: Vec<Hot>,
    pub nbr: Vec<u32>,
    pub owner: Vec<u32>,
    pub spill_pos: Vec<u32>,
}

/// The first `len` places of a vector's spare capacity (reserved here), to be written
/// in parallel and then declared initialised (see the end of `build`).
fn places<T>(v: &mut Vec<T>, len: usize) -> &mut [MaybeUninit<T>] {
    v.clear();
    v.reserve(len);
    &mut v.spare_capacity_mut()[..len]
}

/// The pairs of `verlet` within `margin` of touching at positions `x`, and every pair of a
/// grain flagged in `exempt` (empty: none), with their memory:
/// taken from `old` (the Verlet slots of the previous candidates of the same list, and their
/// memory) where a pair was already a candidate, zero otherwise. A pair that touched at the
/// last evaluation stays a candidate whatever its distance now, so that its end is seen and
/// recorded by the force pass. Without `old` every pair starts from zero. `spill_pos` is the
/// Verlet list's, per slot. `spare` holds buffers for the new arrays.
///
/// Every part of a build but the prefix sum of the counts runs in parallel: the old
/// candidates are found by merging their (ascending) Verlet slots with the list's, not
/// through a map of every Verlet slot (a serial scatter), and the new arrays are written
/// once, by the jobs, not first zeroed (serially, by the allocator: 0.2 and 0.7 ms of the
/// 2.4 ms a build took on 2 threads on the shared hopper).
#[allow(clippy::too_many_arguments)]
pub(crate) fn build(
    verlet: &HalfList,
    spill_pos: &[u32],
    sbox: &SimBox,
    (x, radius, exempt): (&[V3], &[f64], &[bool]),
    margin: f64,
    old: Option<(Vec<u32>, &PairMem)>,
    spare: Spare,
) -> Candidates {
    let n = verlet.start.len().saturating_sub(1);
    // The old candidates' Verlet slots (ascending) and memory.
    let empty = PairMem::default();
    let (old_vslot, old_mem): (&[u32], &PairMem) = match &old {
        Some((vslot, mem)) if vslot.len() == mem.len() => {
            assert!(
                vslot.len() < NONE as usize,
                "more than 2^32 - 1 contact candidates"
            );
            (vslot, mem)
        }
        _ => (&[], &empty),
    };
    let no_exempt = vec![false; if exempt.len() == n { 0 } else { n }];
    let exempt = if exempt.len() == n {
        exempt
    } else {
        &no_exempt
    };
    let sbox = *sbox;
    let parts: Vec<Part> = (0..n)
        .into_par_iter()
        .step_by(CHUNK)
        .map(|g0| {
            let g1 = (g0 + CHUNK).min(n);
            let (v0, v1) = (verlet.start[g0] as usize, verlet.start[g1] as usize);
            // Every Verlet pair is written at the next place, and the place advances only if
            // the pair is a candidate: no branch on the distance test, a coin flip in a dense
            // packing. (One spare place for the last write.)
            let mut p = Part {
                count: Vec::with_capacity(g1 - g0),
                vslot: vec![0; v1 - v0 + 1],
                had: vec![NONE; v1 - v0 + 1],
            };
            // The next old candidate at or after this Verlet slot, in step with the slots.
            let mut o = old_vslot.partition_point(|&s| (s as usize) < v0);
            let mut k = 0;
            for i in g0..g1 {
                let k_i = k;
                let (s0, s1) = (verlet.start[i] as usize, verlet.start[i + 1] as usize);
                let (xi, ri, ei) = (x[i], radius[i], exempt[i]);
                for (vs, &j) in (s0..s1).zip(&verlet.nbr[s0..s1]) {
                    // (`&`, not `&&`: no branch.)
                    let hit = old_vslot.get(o).is_some_and(|&s| s as usize == vs);
                    let touched = hit & old_mem.touch.get(o).copied().unwrap_or(false);
                    let d = sbox.delta(xi, x[j as usize]);
                    let reach = ri + radius[j as usize] + margin;
                    let keep = (dot(d, d) < reach * reach) | touched | ei | exempt[j as usize];
                    p.vslot[k] = vs as u32;
                    p.had[k] = if hit { o as u32 } else { NONE };
                    k += keep as usize;
                    o += hit as usize;
                }
                p.count.push((k - k_i) as u32);
            }
            p.vslot.truncate(k);
            p.had.truncate(k);
            p.vslot.shrink_to_fit();
            p.had.shrink_to_fit();
            p
        })
        .collect();
    let mut start = Vec::with_capacity(n + 1);
    start.push(0u32);
    let mut at = 0u32;
    for c in parts.iter().flat_map(|p| &p.count) {
        at += c;
        start.push(at);
    }
    let total = at as usize;
    let Spare {
        mut hot,
        mut nbr,
        mut owner,
        spill_pos: mut sp,
    } = spare;
    let (mut mstart, mut touch, mut vslot) = (Vec::new(), Vec::new(), Vec::new());
    // Each job's candidates fill one run of slots of each array.
    let mut jobs = Vec::with_capacity(parts.len());
    {
        let (mut nb, mut ho, mut st, mut to, mut ow, mut spr, mut vsl) = (
            places(&mut nbr, total),
            places(&mut hot, total),
            places(&mut mstart, total),
            places(&mut touch, total),
            places(&mut owner, total),
            places(&mut sp, total),
            places(&mut vslot, total),
        );
        for (c, p) in parts.iter().enumerate() {
            let len = p.vslot.len();
            let (a, nr) = std::mem::take(&mut nb).split_at_mut(len);
            let (b, hr) = std::mem::take(&mut ho).split_at_mut(len);
            let (cc, sr) = std::mem::take(&mut st).split_at_mut(len);
            let (d, tr) = std::mem::take(&mut to).split_at_mut(len);
            let (e, or) = std::mem::take(&mut ow).split_at_mut(len);
            let (f, pr) = std::mem::take(&mut spr).split_at_mut(len);
            let (g, vr) = std::mem::take(&mut vsl).split_at_mut(len);
            (nb, ho, st, to, ow, spr, vsl) = (nr, hr, sr, tr, or, pr, vr);
            jobs.push((c * CHUNK, p, a, b, cc, d, e, f, g));
        }
    }
    jobs.into_par_iter()
        .for_each(|(g0, p, nb, ho, st, to, ow, sp, vsl)| {
            // Every place of the job's runs is written below (what makes the `set_len`s
            // after sound): the owners run by run, the counts summing to the runs' length
            // (checked), and the rest slot by slot, all runs of the one length (checked).
            let mut k = 0;
            for (i, &c) in (g0..).zip(&p.count) {
                for place in &mut ow[k..k + c as usize] {
                    place.write(i as u32);
                }
                k += c as usize;
            }
            let len = ow.len();
            assert!(
                k == len
                    && [nb.len(), ho.len(), st.len(), to.len(), sp.len(), vsl.len()]
                        .iter()
                        .all(|&l| l == len)
                    && p.vslot.len() == len
                    && p.had.len() == len,
                "a candidate build's job covers its runs"
            );
            for (k, (&vs, &o)) in p.vslot.iter().zip(&p.had).enumerate() {
                nb[k].write(verlet.nbr[vs as usize]);
                sp[k].write(spill_pos.get(vs as usize).copied().unwrap_or(0));
                vsl[k].write(vs);
                let (h, s, t) = if o != NONE {
                    let o = o as usize;
                    (old_mem.hot[o], old_mem.start[o], old_mem.touch[o])
                } else {
                    (Hot::default(), 0, false)
                };
                ho[k].write(h);
                st[k].write(s);
                to[k].write(t);
            }
        });
    // SAFETY: the jobs' runs partition the first `total` places of each array (split one
    // after another above, of the parts' lengths, which sum to `total`), and each job wrote
    // every place of its runs (see the job); the capacity of each is at least `total`
    // (`places`). Had a job panicked, the panic would have propagated before this point.
    unsafe {
        nbr.set_len(total);
        hot.set_len(total);
        mstart.set_len(total);
        touch.set_len(total);
        owner.set_len(total);
        sp.set_len(total);
        vslot.set_len(total);
    }
    Candidates {
        list: HalfList { start, nbr },
        mem: PairMem {
            hot,
            start: mstart,
            touch,
            roll: Vec::new(),
        },
        owner,
        spill_pos: sp,
        vslot,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::neighbor::build_half_list;

    /// `build` with margin 0.05 and no spill targets; `spare` holds stale memory, which must
    /// not show through.
    fn close(
        verlet: &HalfList,
        grains: (&[V3], &[f64], &[bool]),
        old: Option<(Vec<u32>, &PairMem)>,
    ) -> Candidates {
        let sbox = SimBox::new([0.0; 3], [40.0, 5.0, 5.0], [false; 3]).unwrap();
        let sp = vec![0; verlet.nbr.len()];
        let stale = Hot {
            s: [1.0; 3],
            impulse: 2.0,
        };
        let spare = Spare {
            hot: vec![stale; 3],
            nbr: vec![7; 3],
            owner: vec![7; 5],
            spill_pos: vec![7; 9],
        };
        build(verlet, &sp, &sbox, grains, 0.05, old, spare)
    }

    #[test]
    fn candidates_are_the_close_pairs_and_keep_memory() {
        // A row of grains at growing gaps along x.
        let sbox = SimBox::new([0.0; 3], [40.0, 5.0, 5.0], [false; 3]).unwrap();
        let gaps = [0.0, -0.01, 0.02, 0.1, 0.3, 0.04];
        let mut x = vec![[1.0, 2.5, 2.5]];
        for g in gaps {
            let last = x.last().unwrap()[0];
            x.push([last + 1.0 + g, 2.5, 2.5]);
        }
        let radius = vec![0.5; x.len()];
        let verlet = build_half_list(&sbox, &x, &radius, 0.2);
        let got = close(&verlet, (&x, &radius, &[]), None);
        let (c, mem, vslot) = (got.list, got.mem, got.vslot);
        assert_eq!(got.owner, vec![0, 1, 2, 5]);
        let want: Vec<(u32, u32)> = vec![(0, 1), (1, 2), (2, 3), (5, 6)];
        assert_eq!(c.pairs(), want);
        assert!(mem.touch.iter().all(|&t| !t));
        assert!(mem.hot.iter().all(|h| *h == Hot::default()));
        // Memory follows its pair; a touching pair far apart now stays a candidate.
        let mut mem2 = mem.clone();
        mem2.hot[1].impulse = 7.0;
        mem2.touch[1] = true;
        mem2.start[3] = 9;
        let mut x2 = x.clone();
        for p in x2.iter_mut().skip(2) {
            p[0] += 0.15;
        }
        for p in x2.iter_mut().skip(3) {
            p[0] += 0.1;
        }
        let got = close(&verlet, (&x2, &radius, &[]), Some((vslot, &mem2)));
        let (c2, m2) = (got.list, got.mem);
        assert_eq!(c2.pairs(), vec![(0, 1), (1, 2), (5, 6)]);
        assert_eq!(m2.hot[1].impulse, 7.0);
        assert!(m2.touch[1]);
        assert_eq!(m2.start[2], 9);
    }

    #[test]
    fn every_verlet_pair_of_an_exempt_grain_is_a_candidate() {
        let sbox = SimBox::new([0.0; 3], [40.0, 5.0, 5.0], [false; 3]).unwrap();
        // Gaps of 0.1 and 0.15: Verlet pairs (skin 0.2), not candidates (margin 0.05).
        let x = vec![
            [1.0, 2.5, 2.5],
            [2.1, 2.5, 2.5],
            [3.25, 2.5, 2.5],
            [4.4, 2.5, 2.5],
        ];
        let radius = vec![0.5; x.len()];
        let verlet = build_half_list(&sbox, &x, &radius, 0.2);
        assert_eq!(verlet.pairs(), vec![(0, 1), (1, 2), (2, 3)]);
        let none = close(&verlet, (&x, &radius, &[]), None);
        assert!(none.list.pairs().is_empty());
        let exempt = [false, false, true, false];
        let got = close(&verlet, (&x, &radius, &exempt), None);
        assert_eq!(got.list.pairs(), vec![(1, 2), (2, 3)]);
        assert_eq!(got.owner, vec![1, 2]);
    }
}
