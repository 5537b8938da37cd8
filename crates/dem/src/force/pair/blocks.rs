//! The work blocks of the pair phase: grain ranges, and each block's spill (the distinct
//! grains beyond it that its pairs reach).

use crate::neighbor::HalfList;
/// The work blocks of the pair phase, fixed at each neighbor build.
///
/// A block's spill has one entry per distinct grain beyond the block that one of its pairs
/// reaches (sorted by grain), not one per grain of the index range up to the farthest
/// partner: in a large system the grains a block reaches in the next layer of cells lie a
/// whole layer away in memory order, and a dense window would be mostly empty.
#[derive(Debug, Clone, Default)]
pub(crate) struct Blocks {
    /// Grain ranges [g0, g1).
    pub range: Vec<(usize, usize)>,
    /// Block b's spill entries are `spill_start[b]..spill_start[b + 1]`, for the grains
    /// `target[spill_start[b]..spill_start[b + 1]]` (ascending).
    pub spill_start: Vec<usize>,
    pub target: Vec<u32>,
    /// Per list slot whose partner lies beyond its block: the index of the partner's entry
    /// within the block's spill (unused for the other slots).
    pub spill_pos: Vec<u32>,
    /// For each block, the earlier blocks whose spill reaches into it, ascending.
    pub sources: Vec<Vec<u32>>,
    /// For each block, the later blocks its spill reaches into (the converse of `sources`).
    pub dependents: Vec<Vec<u32>>,
    /// How many of the blocks, at the end, are small (quarters): the threads share them at
    /// the end of the pair phase (see `team::run_in_turn`).
    pub tail: usize,
}

impl Blocks {
    pub fn build(list: &HalfList, n: usize, block: usize) -> Self {
        let (range, tail) = Self::ranges(n, block);
        Self::on_ranges(list, range, tail)
    }

    /// The grain ranges of [`Blocks::build`] for `n` grains, and how many at the end are
    /// small (`tail`).
    pub fn ranges(n: usize, block: usize) -> (Vec<(usize, usize)>, usize) {
        // An even number of blocks of equal size, about `block` grains each, the last two
        // split into quarters. The threads take blocks as they finish (see `team`), the
        // quarters shared at the end, so they end about a quarter block apart. (14 blocks
        // of 3072 and one of 64 had left one thread a whole block behind the other, and
        // equal blocks half a block on average: 7 % of the phase on 2 threads.)
        let nb = n.div_ceil(block.max(1)).max(1);
        let nb = if nb > 1 { nb.next_multiple_of(2) } else { nb };
        let bounds = |k: usize, parts: usize| k * n / parts;
        let mut range: Vec<(usize, usize)> = Vec::with_capacity(nb + 6);
        for k in 0..nb {
            let (g0, g1) = (bounds(k, nb), bounds(k + 1, nb));
            if nb >= 4 && k + 2 >= nb {
                for q in 0..4 {
                    range.push((g0 + q * (g1 - g0) / 4, g0 + (q + 1) * (g1 - g0) / 4));
                }
            } else {
                range.push((g0, g1));
            }
        }
        range.retain(|&(g0, g1)| g1 > g0);
        let tail = if nb >= 4 {
            let first_small = bounds(nb - 2, nb);
            range.iter().filter(|r| r.0 >= first_small).count()
        } else {
            0
        };
        (range, tail)
    }

    /// The blocks of the grains held by a process of a split box: the one-process blocks
    /// (of `n_global` grains) restricted to the grains held, whose global indices are
    /// `global` (ascending); the blocks none of them fall in are left out. A grain's sums
    /// then run over its contacts in the one-process order.
    pub fn build_split(list: &HalfList, global: &[u64], n_global: usize, block: usize) -> Self {
        let (granges, gtail) = Self::ranges(n_global, block);
        let first_small = granges.len() - gtail;
        let local = |g: usize| global.partition_point(|&k| (k as usize) < g);
        let mut range = Vec::new();
        let mut tail = 0;
        for (b, &(g0, g1)) in granges.iter().enumerate() {
            let (l0, l1) = (local(g0), local(g1));
            if l1 > l0 {
                range.push((l0, l1));
                tail += (b >= first_small) as usize;
            }
        }
        Self::on_ranges(list, range, tail)
    }

    /// The blocks of the grain ranges `range` (consecutive, covering the grains), `tail` of
    /// them small at the end.
    pub fn on_ranges(list: &HalfList, range: Vec<(usize, usize)>, tail: usize) -> Self {
        use rayon::prelude::*;
        // Per block: its distinct far partners, and each far slot's position among them.
        let per_block: Vec<(Vec<u32>, Vec<u32>)> = range
            .par_iter()
            .map(|&(g0, g1)| {
                let (s0, s1) = (list.start[g0] as usize, list.start[g1] as usize);
                let nbr = &list.nbr[s0..s1];
                let mut far: Vec<u32> = nbr.iter().copied().filter(|&j| j as usize >= g1).collect();
                far.sort_unstable();
                far.dedup();
                let pos = nbr
                    .iter()
                    .map(|&j| {
                        if (j as usize) < g1 {
                            0
                        } else {
                            far.binary_search(&j).map_or(0, |p| p as u32)
                        }
                    })
                    .collect();
                (far, pos)
            })
            .collect();
        let mut spill_start = Vec::with_capacity(range.len() + 1);
        spill_start.push(0);
        let mut target = Vec::new();
        let mut spill_pos = Vec::with_capacity(list.nbr.len());
        let mut reach = Vec::with_capacity(range.len());
        for (far, pos) in per_block {
            reach.push(far.last().map_or(0, |&j| j as usize + 1));
            target.extend_from_slice(&far);
            spill_start.push(target.len());
            spill_pos.extend_from_slice(&pos);
        }
        let sources = range
            .iter()
            .enumerate()
            .map(|(c, &(g0, _))| {
                (0..c)
                    .filter(|&b| reach[b] > g0)
                    .map(|b| b as u32)
                    .collect()
            })
            .collect::<Vec<Vec<u32>>>();
        let mut dependents = vec![Vec::new(); range.len()];
        for (c, src) in sources.iter().enumerate() {
            for &b in src {
                dependents[b as usize].push(c as u32);
            }
        }
        Self {
            range,
            spill_start,
            target,
            spill_pos,
            sources,
            dependents,
            tail,
        }
    }
}
