//! Rebuilds: wrapping into the box, re-ordering, the Verlet list, the contact candidates
//! and the wall candidates, with the contact memory carried over by grain ids.

use super::split::passes_sum;
use super::*;

impl Simulation {
    /// The live contact memory as id-keyed records.
    pub(super) fn records(&self) -> (Vec<PairRecord>, Vec<WallRecord>) {
        let id = &self.p.id;
        let (list, mem) = (&self.list, &self.pair_mem);
        // Each slot's first grain: the candidates' own (derived from the list if it is not
        // this list's).
        let derived;
        let owner = if self.owner.len() == list.nbr.len() {
            &self.owner
        } else {
            derived = list.owners();
            &derived
        };
        // In list order, in parallel: the touching slots, then a record for each, written in
        // place (an indexed collect: the records are not held twice, and they are at the
        // peak of a rebuild's memory).
        // (Of a split box, the slots whose first grain is owned: each pair once over the
        // processes, and the ghosts' own contacts are not kept.)
        let owned = self.p.owned();
        let touching: Vec<u32> = (0..mem.len() as u32)
            .into_par_iter()
            .filter(|&slot| {
                mem.touch[slot as usize] && owned.contains(&(owner[slot as usize] as usize))
            })
            .collect();
        let pairs: Vec<PairRecord> = touching
            .par_iter()
            .with_min_len(1024)
            .map(|&slot| {
                let slot = slot as usize;
                let (i, j) = (owner[slot] as usize, list.nbr[slot] as usize);
                PairRecord::new(id[i], id[j], mem.get(slot))
            })
            .collect();
        let mut walls = Vec::new();
        for (c, h) in self.wall_cand.iter().zip(&self.wall_hist) {
            if h.touching && owned.contains(&(c.grain as usize)) {
                if let Some((wid, _)) = self.walls.get(c.slot as usize) {
                    walls.push(WallRecord {
                        id: id[c.grain as usize],
                        wall: *wid,
                        facet: c.facet,
                        hist: *h,
                    });
                }
            }
        }
        (pairs, walls)
    }

    /// Wrap, rebuild lists and wall candidates, and carry the contact memory over.
    /// `setup` allows grains to be wrapped by several box lengths (initial positions may
    /// lie outside the box); during a run that means a runaway grain, reported as unstable.
    pub(super) fn rebuild(&mut self, wrap: bool, setup: bool) -> Result<()> {
        // (Before the records: they are at the peak of a rebuild's memory.)
        self.spare_hot = Vec::new();
        let (pairs, walls) = if let Some(pending) = self.pending.take() {
            pending
        } else if self.pair_mem.len() == self.list.nbr.len() {
            self.records()
        } else {
            (Vec::new(), Vec::new())
        };
        // Of a split box, every process's records (each finds its pair among the grains held).
        let (pairs, walls) = if self.exchange.is_split() {
            self.share_records(pairs, walls)
        } else {
            (pairs, walls)
        };
        // The records are all that is needed of the old lists: free them before the new ones
        // are built (the peak memory of a rebuild is then one set of lists, not two).
        let n = self.p.len();
        self.list = HalfList {
            start: vec![0; n + 1],
            nbr: Vec::new(),
        };
        self.verlet = HalfList::default();
        self.pair_mem = PairMem::default();
        self.contact_f = Vec::new();
        self.owner = Vec::new();
        self.cand_spill_pos = Vec::new();
        self.cand_vslot = Vec::new();
        self.simd_ok = false;
        if wrap {
            let sbox = self.sbox;
            let bad = self
                .p
                .x
                .par_iter_mut()
                .zip(self.p.image.par_iter_mut())
                .enumerate()
                .filter_map(|(k, (x, im))| match sbox.wrap(x, im) {
                    None => Some((k, u64::MAX)),
                    Some(n) if n > 1 && !setup => Some((k, n)),
                    Some(_) => None,
                })
                .min();
            if let Some((k, n)) = bad {
                // Keep the memory for the caller's diagnosis, and the old lists' records.
                self.pending = Some((pairs, walls));
                let what = if n == u64::MAX {
                    "its position cannot be wrapped into the periodic box (not finite, or \
                     billions of box lengths away)"
                        .to_string()
                } else {
                    format!(
                        "it moved {n} box lengths since the last neighbor build (a runaway grain)"
                    )
                };
                return Err(self.unstable(k, what));
            }
        }
        // The grains that other processes hold (none in one process), on cells as wide for
        // every process.
        let rmax = self.exchange.max(self.p.max_radius());
        self.cell = 2.0 * rmax + self.set.skin;
        let layers = z_layers(&self.sbox, self.cell);
        if self.exchange.is_split() && self.exchange.holds_all() {
            self.passed_base = (self.n_passed, passes_sum(&self.p.passes));
        }
        self.exchange.exchange(&self.sbox, &mut self.p, &layers)?;
        if self.tuning.sort_grains || self.exchange.is_split() {
            // Cell order (z slowest): a grain's list partners then lie a few hundred
            // indices above it, so the pair phase reads them from cache, and spills are
            // short. Contact memory is carried by id, so it survives the re-ordering.
            let perm = cell_order_by(&self.sbox, &self.p.x, self.cell);
            if perm.iter().enumerate().any(|(k, &q)| k != q) {
                self.p.permute(&perm);
            }
        }
        self.x_ref.clear();
        self.x_ref.extend_from_slice(&self.p.x);
        self.exchange.ordered(&mut self.p, &self.x_ref, &layers)?;
        if self.exchange.is_split() {
            self.note_owned();
        }
        // (The walls where they stand for these positions.)
        self.wall_build_time = self.force_time(!setup);
        self.build_from_ref(pairs, WallStore::new(walls));
        Ok(())
    }

    /// The margin of the contact candidates.
    pub(super) fn margin(&self) -> f64 {
        self.tuning.candidate_margin * self.set.skin
    }

    /// Rebuild the contact candidates from the Verlet list at the current positions,
    /// carrying their memory.
    pub(super) fn rebuild_candidates(&mut self) {
        // Of the old candidates only their memory and Verlet slots are read: the rest are
        // the new ones' buffers (not held beside them: no higher peak of memory).
        let spare = candidates::Spare {
            hot: std::mem::take(&mut self.spare_hot),
            nbr: std::mem::take(&mut self.list.nbr),
            owner: std::mem::take(&mut self.owner),
            spill_pos: std::mem::take(&mut self.cand_spill_pos),
        };
        self.list = HalfList::default();
        self.simd_ok = false;
        let vslot = std::mem::take(&mut self.cand_vslot);
        let mem = std::mem::take(&mut self.pair_mem);
        let exempt = self.set_speed_limit();
        // (`build_candidates` takes the Verlet slots; with rolling resistance a copy of the
        // old ones carries the rolling history after it.)
        let old_vslot = if mem.roll.is_empty() {
            Vec::new()
        } else {
            vslot.clone()
        };
        let c = self.build_candidates(Some((vslot, &mem)), &exempt, spare);
        // The old memory's hot part is the next build's buffer (this build held both).
        self.spare_hot = mem.hot;
        self.pair_mem = c.mem;
        if self.law.rolls() {
            self.pair_mem.roll = carry_roll(&old_vslot, &mem.roll, &c.vslot);
        }
        self.cand_vslot = c.vslot;
        self.take_candidates(c.list, c.owner, c.spill_pos);
        self.cuts = block_cuts(&self.blocks, &self.list, &self.wall_cand);
    }

    /// The contact candidates of the Verlet list at the current positions, carrying the
    /// memory of `old` (the previous candidates' Verlet slots and memory) if given.
    pub(super) fn build_candidates(
        &self,
        old: Option<(Vec<u32>, &PairMem)>,
        exempt: &[bool],
        spare: candidates::Spare,
    ) -> candidates::Candidates {
        candidates::build(
            &self.verlet,
            &self.blocks.spill_pos,
            &self.sbox,
            (&self.p.x, &self.p.radius, exempt),
            self.margin(),
            old,
            spare,
        )
    }

    /// Install a new candidate list (its memory is set by the caller).
    pub(super) fn take_candidates(&mut self, list: HalfList, owner: Vec<u32>, spill_pos: Vec<u32>) {
        let n = self.p.len();
        self.list = list;
        self.owner = owner;
        self.cand_spill_pos = spill_pos;
        // The partners are the Verlet list's, checked at its build.
        self.simd_ok = self.verlet_ok
            && self.owner.len() == self.list.nbr.len()
            && self.cand_spill_pos.len() == self.list.nbr.len()
            && self.list.start.len() == n + 1;
    }

    /// Start the travel bound afresh for a build of the candidates, and choose the grains
    /// exempt from it (returned as a flag per grain, for the build).
    ///
    /// The fastest grains of a flow (falling from the orifice) are few and far apart, but
    /// a limit above them all calls for rebuilds two to three times as often as one above
    /// all but the fastest percent. So the fastest percent are exempt: all their Verlet
    /// pairs are candidates, and the limit is a little above the fastest of the others
    /// (so that grains speeding up rarely break it before the travel bound calls for a
    /// rebuild anyway). A pair left out of the candidates then has two grains that moved
    /// less than the travel bound each; which pairs are candidates changes no force.
    pub(super) fn set_speed_limit(&mut self) -> Vec<bool> {
        let speed_sq: Vec<f64> = self.p.v.par_iter().map(|v| dot(*v, *v)).collect();
        let n = speed_sq.len();
        // The speed (squared) of the fastest grain that is not exempt. (`total_cmp` orders
        // NaN above every number: a NaN limit means more than a percent of NaN speeds.)
        let cut_sq = largest(&speed_sq, 1 + n / candidates::EXEMPT_PER).unwrap_or(0.0);
        // (A grain of NaN speed is exempt.)
        let flags: Vec<bool> = speed_sq
            .par_iter()
            .map(|&s| s.is_nan() || s > cut_sq)
            .collect();
        self.exempt = (0..n as u32)
            .into_par_iter()
            .filter(|&g| flags[g as usize])
            .collect();
        self.travel = 0.0;
        // (`f64::max` passes over NaN, as the drift's test does: `NaN > trigger` is false.)
        self.ref_gap = if self.x_ref.len() == n {
            let (x, x_ref) = (&self.p.x, &self.x_ref);
            let far_sq = (0..n)
                .into_par_iter()
                .with_min_len(4096)
                .map(|g| integrate::displaced_sq(&x[g], &x_ref[g]))
                .reduce(|| 0.0, f64::max);
            far_sq.sqrt()
        } else {
            f64::INFINITY
        };
        // Not finite (a runaway grain): every step rebuilds, until the force pass reports it.
        // At least the speed that travels half the margin in 1000 steps: in a nearly still
        // packing, each new fastest grain would otherwise break a tiny limit and rebuild.
        let floor = self.margin() / (2000.0 * self.set.dt);
        self.vlim = if cut_sq.is_finite() {
            (SPEED_HEADROOM * cut_sq.sqrt()).max(floor)
        } else {
            0.0
        };
        flags
    }

    /// Whether some grain is farther than the root of `trigger` from its place at the
    /// neighbor build (by the drift's test).
    pub(super) fn any_moved(&self, trigger: f64) -> bool {
        let (x, x_ref) = (&self.p.x, &self.x_ref);
        if x_ref.len() != x.len() {
            return true;
        }
        let far = |g: usize| integrate::displaced_sq(&x[g], &x_ref[g]) > trigger;
        (0..x.len()).into_par_iter().with_min_len(4096).any(far)
    }

    /// The exempt grains' tests ([`exempt_tests`]) on all grains as they stand; with no
    /// places of a neighbor build to test against, a grain counts as moved.
    pub(super) fn exempt_tests(&self, trigger: f64) -> (u64, bool) {
        let x = &self.p.x;
        let unref = self.x_ref.len() != x.len();
        let x_ref = if unref { x } else { &self.x_ref };
        let vlim_sq = self.vlim * self.vlim;
        let (fast, moved) = exempt_tests(&self.exempt, 0, x, &self.p.v, x_ref, trigger, vlim_sq);
        (fast, moved || unref)
    }

    /// Build the lists (the Verlet list from `x_ref`, the candidates from the current
    /// positions) and attach the given memory.
    pub(super) fn build_from_ref(&mut self, pairs: Vec<PairRecord>, walls: WallStore) {
        let n = self.p.len();
        let (x_ref, radius) = (&self.x_ref, &self.p.radius);
        let (k, skin) = (self.kernels, self.set.skin);
        self.verlet = if self.exchange.is_split() {
            build_half_list_by(k, &self.sbox, x_ref, radius, skin, self.cell)
        } else {
            build_half_list_on(k, &self.sbox, x_ref, radius, skin)
        };
        // Blocks and spills are the Verlet list's: a candidate's spill entry is its Verlet
        // slot's, so they need no rebuild with the candidates. (Of a split box, the
        // one-process blocks restricted to the grains held.)
        let block = self.tuning.block_grains;
        self.blocks = match self.exchange.global_index() {
            Some((g, n_global)) => Blocks::build_split(&self.verlet, g, n_global as usize, block),
            None => Blocks::build(&self.verlet, n, block),
        };
        self.block_cost.clear();
        let spills = self.blocks.spill_start.last().copied().unwrap_or(0);
        self.acc = vec![Acc::default(); spills];
        self.spill_began = vec![0; spills];
        self.verlet_ok = n > 0
            && self.verlet.start.len() == n + 1
            && self.blocks.spill_pos.len() == self.verlet.nbr.len()
            && 3 * n + 2 <= i32::MAX as usize
            && self.verlet.nbr.par_iter().all(|&j| (j as usize) < n);
        let exempt = self.set_speed_limit();
        let c = self.build_candidates(None, &exempt, candidates::Spare::default());
        drop(exempt);
        self.cand_vslot = c.vslot;
        let mut c_mem = c.mem;
        c_mem.size_roll(self.law.rolls());
        self.take_candidates(c.list, c.owner, c.spill_pos);
        self.uniform = match (self.p.radius.first(), self.p.mass.first()) {
            (Some(&r), Some(&m))
                if self.p.radius.iter().all(|&x| x.to_bits() == r.to_bits())
                    && self.p.mass.iter().all(|&x| x.to_bits() == m.to_bits()) =>
            {
                Some((r, m))
            }
            _ => None,
        };
        if self.exchange.is_split() {
            self.uniform = self.uniform_everywhere();
        }
        self.pair_mem = attach_pairs(&self.list, &self.p.id, pairs, c_mem);
        let id = &self.p.id;

        // Wall candidates: grains within R + skin of a facet (the walls where they stood
        // at the build), sorted by grain then wall.
        let (walls_then, _) =
            crate::motion::walls_at(&self.walls, &self.motions, self.wall_build_time);
        let walls_ref = &walls_then[..];
        let x_ref = &self.x_ref;
        let radius = &self.p.radius;
        let skin = self.set.skin;
        let cands: Vec<WallCand> = (0..n)
            .into_par_iter()
            .flat_map_iter(|g| {
                let mut v = Vec::new();
                for (slot, (_, w)) in walls_ref.iter().enumerate() {
                    for facet in 0..w.n_facets() {
                        if w.near(facet, x_ref[g], radius[g] + skin) {
                            v.push(WallCand {
                                grain: g as u32,
                                slot: slot as u32,
                                facet,
                            });
                        }
                    }
                }
                v
            })
            .collect();
        self.wall_hist = cands
            .par_iter()
            .map(|c| walls.get(id[c.grain as usize], self.walls[c.slot as usize].0, c.facet))
            .collect();
        self.wall_out = vec![ContactOut::default(); cands.len()];
        self.wall_cand = cands;
        self.cuts = block_cuts(&self.blocks, &self.list, &self.wall_cand);
        self.force_rebuild = false;
        self.n_builds += 1;
    }
}

/// The grain index of each id: a dense table when ids are compact (the usual 1..N), else a
/// sorted table searched by halves.
pub(super) enum IdIndex {
    Dense(Vec<u32>),
    Sorted(Vec<(u64, u32)>),
}

impl IdIndex {
    pub(super) fn new(id: &[u64]) -> Self {
        let max = id.iter().copied().max().unwrap_or(0);
        if max < 4 * id.len() as u64 + 1024 {
            let mut t = vec![u32::MAX; max as usize + 1];
            for (k, &i) in id.iter().enumerate() {
                t[i as usize] = k as u32;
            }
            IdIndex::Dense(t)
        } else {
            let mut t: Vec<(u64, u32)> =
                id.iter().enumerate().map(|(k, &i)| (i, k as u32)).collect();
            t.sort_unstable();
            IdIndex::Sorted(t)
        }
    }

    pub(super) fn get(&self, i: u64) -> Option<usize> {
        match self {
            IdIndex::Dense(t) => t
                .get(i as usize)
                .copied()
                .filter(|&k| k != u32::MAX)
                .map(|k| k as usize),
            IdIndex::Sorted(t) => t
                .binary_search_by_key(&i, |e| e.0)
                .ok()
                .map(|p| t[p].1 as usize),
        }
    }
}

/// The m-th largest of `values` (by `f64::total_cmp`), if there are m. It is the m-th
/// largest of each chunk's m largest, found in parallel (serially, the selection among all
/// grains was a tenth of a candidates' build on 2 threads).
pub(super) fn largest(values: &[f64], m: usize) -> Option<f64> {
    if m == 0 || values.len() < m {
        return None;
    }
    let mut top: Vec<f64> = values
        .par_chunks(8192)
        .flat_map_iter(|c| {
            let mut c = c.to_vec();
            if let Some(k) = c.len().checked_sub(m).filter(|&k| k > 0) {
                c.select_nth_unstable_by(k, f64::total_cmp);
                c.drain(..k);
            }
            c
        })
        .collect();
    let k = top.len() - m;
    Some(*top.select_nth_unstable_by(k, f64::total_cmp).1)
}

/// Of the exempt grains `exempt` (ascending) those held in `x` and `v` (grains `g0` on):
/// how many are faster than the root of `vlim_sq`, and whether one is farther than the root
/// of `trigger` from its place in `x_ref` (the drift's tests). The step's rebuild decision
/// runs them on all grains, or each block's combine on its own (see `step_once`).
pub(super) fn exempt_tests(
    exempt: &[u32],
    g0: usize,
    x: &[V3],
    v: &[V3],
    x_ref: &[V3],
    trigger: f64,
    vlim_sq: f64,
) -> (u64, bool) {
    let g1 = g0 + x.len().min(v.len());
    let e0 = exempt.partition_point(|&g| (g as usize) < g0);
    let e1 = e0 + exempt[e0..].partition_point(|&g| (g as usize) < g1);
    let (mut fast, mut moved) = (0, false);
    for &g in &exempt[e0..e1] {
        let (g, l) = (g as usize, g as usize - g0);
        fast += (dot(v[l], v[l]) > vlim_sq) as u64;
        moved |= integrate::displaced_sq(&x[l], &x_ref[g]) > trigger;
    }
    (fast, moved)
}

/// Per block, its first candidate slot and its first wall candidate (the wall candidates
/// are sorted by grain), and one past the last block's. Kept from build to build: found
/// afresh at every step, these were a few microseconds of cache misses before each pair
/// phase, with the other threads waiting.
pub(super) fn block_cuts(
    blocks: &Blocks,
    list: &HalfList,
    cand: &[WallCand],
) -> Vec<(usize, usize)> {
    let mut c0 = 0;
    let mut cuts: Vec<(usize, usize)> = blocks
        .range
        .iter()
        .map(|&(g0, _)| {
            c0 += cand[c0..].partition_point(|c| (c.grain as usize) < g0);
            (list.start.get(g0).map_or(0, |&s| s as usize), c0)
        })
        .collect();
    cuts.push((list.nbr.len(), cand.len()));
    cuts
}

/// Carry contact records (keyed by ids) into the slots of a new list: each record finds its
/// two grains by id and its slot among the first grain's partners (few, sorted), instead of
/// every slot searching the records. A record whose pair is not in the list is dropped (it
/// cannot touch); every other slot starts fresh. The history is oriented for the slot's
/// first grain.
/// `mem` holds one zero entry per slot of `list` and is filled in place (not copied, for a
/// lower peak of memory).
pub(super) fn attach_pairs(
    list: &HalfList,
    id: &[u64],
    records: Vec<PairRecord>,
    mut mem: PairMem,
) -> PairMem {
    if records.is_empty() || mem.len() != list.nbr.len() {
        return mem;
    }
    let index = IdIndex::new(id);
    // The lookups in parallel, the writes (one slot per record: pairs are distinct) after.
    // Per record its slot, 4 bytes (this is at the peak of a rebuild's memory; slots are
    // below u32::MAX, as the list's starts are u32).
    const NONE: u32 = u32::MAX;
    let found: Vec<u32> = records
        .par_iter()
        .with_min_len(1024)
        .map(|r| {
            let at = || {
                let (ia, ib) = (index.get(r.id_a)?, index.get(r.id_b)?);
                let (i, j) = (ia.min(ib), ia.max(ib));
                let (s0, s1) = (list.start[i] as usize, list.start[i + 1] as usize);
                let p = list.nbr[s0..s1].binary_search(&(j as u32)).ok()?;
                Some((s0 + p) as u32)
            };
            at().unwrap_or(NONE)
        })
        .collect();
    for (r, &slot) in records.iter().zip(&found) {
        if slot == NONE {
            continue;
        }
        let slot = slot as usize;
        // Seen from the slot's first grain: the one that is not its second.
        let second = id[list.nbr[slot] as usize];
        let h = r.hist_for(if second == r.id_a { r.id_b } else { r.id_a });
        mem.hot[slot] = Hot {
            s: h.s,
            impulse: h.impulse,
        };
        mem.start[slot] = h.start_step;
        mem.touch[slot] = h.touching;
        if let Some(r) = mem.roll.get_mut(slot) {
            *r = h.roll;
        }
    }
    mem
}

/// The rolling history of new candidates from that of the old ones, slot to slot through
/// their Verlet slots (both ascending: `old_vslot[o]`, `new_vslot[k]`); a slot new to the
/// candidates starts from zero.
fn carry_roll(old_vslot: &[u32], old_roll: &[V3], new_vslot: &[u32]) -> Vec<V3> {
    let mut o = 0;
    new_vslot
        .iter()
        .map(|&vs| {
            while o < old_vslot.len() && old_vslot[o] < vs {
                o += 1;
            }
            match (old_vslot.get(o), old_roll.get(o)) {
                (Some(&v), Some(&r)) if v == vs => r,
                _ => [0.0; 3],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rolling_history_follows_the_verlet_slots() {
        let old_vslot = [1, 4, 5, 9];
        let old_roll = [[1.0; 3], [4.0; 3], [5.0; 3], [9.0; 3]];
        let new = carry_roll(&old_vslot, &old_roll, &[0, 4, 6, 9, 11]);
        assert_eq!(new, [[0.0; 3], [4.0; 3], [0.0; 3], [9.0; 3], [0.0; 3]]);
    }

    #[test]
    fn the_m_th_largest_is_that_of_a_full_sort() {
        // Several chunks of 8192, ties, NaN and infinities; m within a chunk and beyond.
        let mut rng = crate::test_rng::Lcg(5);
        for n in [0, 1, 100, 8192, 8193, 40_000, 70_001] {
            let values: Vec<f64> = (0..n)
                .map(|k| match k % 97 {
                    0 => f64::NAN,
                    1 => f64::INFINITY,
                    2..=20 => 1.5,
                    _ => rng.next() * 10.0,
                })
                .collect();
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            for m in [0, 1, 2, 1 + n / 100, 9000, n, n + 1] {
                let want = (m >= 1 && m <= n).then(|| sorted[n - m]);
                let got = largest(&values, m);
                assert_eq!(got.map(f64::to_bits), want.map(f64::to_bits), "n {n} m {m}");
            }
        }
    }

    #[test]
    fn attached_history_is_oriented_for_the_first_grain() {
        let h = ContactHist {
            s: [1.0, 2.0, 3.0],
            impulse: 0.5,
            start_step: 7,
            touching: true,
            roll: [0.5, 0.0, -1.0],
        };
        // Grains 0, 1, 2; listed pairs (0, 1) and (0, 2); one record, for ids 9 and 4.
        let list = HalfList {
            start: vec![0, 2, 2, 2],
            nbr: vec![1, 2],
        };
        let record = vec![PairRecord::new(9, 4, h)];
        let zero = || PairMem {
            hot: vec![Hot::default(); 2],
            start: vec![0; 2],
            touch: vec![false; 2],
            roll: vec![[0.0; 3]; 2],
        };
        let m = attach_pairs(&list, &[9, 4, 5], record.clone(), zero());
        assert_eq!(m.hot[0].s, [1.0, 2.0, 3.0]);
        assert_eq!(m.roll[0], [0.5, 0.0, -1.0]);
        assert_eq!((m.start[0], m.touch[0]), (7, true));
        let m = attach_pairs(&list, &[4, 9, 5], record, zero());
        assert_eq!(m.hot[0].s, [-1.0, -2.0, -3.0]);
        assert_eq!(m.hot[0].impulse, 0.5);
        // The pair with no record starts fresh.
        assert!(!m.touch[1]);
        assert_eq!(m.hot[1], Hot::default());
    }
}
