//! A simulation whose box is split across processes (see `domain::slabs`): installing the
//! exchange, the contact records shared at a neighbor build, the owned grains gathered.

use super::*;
use crate::domain::slabs::{pack_owned, unpack};
use std::collections::HashMap;

impl Simulation {
    /// Split the box across processes through `exchange` (e.g. `domain::slabs::Slabs`):
    /// every process builds (or restores) the same simulation (every grain, walls,
    /// settings), then calls this before its first `run`. Results are bitwise those of one
    /// process.
    ///
    /// A fresh simulation splits at its first neighbor build (the setup). One whose lists
    /// are valid (restored from a snapshot with `needs_setup` false, or after steps in one
    /// process) continues as one process would: the next `run` keeps on each process the
    /// grains of its slab and its ghosts by their places at the last neighbor build
    /// (`x_ref`), with their forces, their contact memory and the lists built from there,
    /// as [`Simulation::restore`] does in one process.
    pub fn set_exchange(&mut self, exchange: Box<dyn Exchange>) {
        let whole = !self.exchange.is_split() || self.exchange.holds_all();
        let valid = whole
            && !self.needs_setup
            && self.pending.is_none()
            && self.x_ref.len() == self.p.len()
            && self.pair_mem.len() == self.list.nbr.len();
        self.exchange = exchange;
        self.resplit = false;
        if valid {
            self.resplit = self.exchange.is_split();
        } else {
            self.needs_setup = true;
            self.force_rebuild = true;
        }
    }

    /// Give every process the whole one-process state (collective: every process must
    /// call it): the owned grains of all processes in the one-process order, the places of
    /// the last neighbor build and the contact records, restored as in one process. The
    /// exchange stays installed: the next `run` splits again from there (as
    /// [`Simulation::set_exchange`] on valid lists). In one process, nothing to do.
    pub fn unsplit(&mut self) -> Result<()> {
        if !self.exchange.is_split() || self.exchange.holds_all() {
            return Ok(());
        }
        let (pw, ww) = self.kept_words();
        let (pw, ww) = (self.exchange.all_gather(pw), self.exchange.all_gather(ww));
        let s = self.snapshot();
        self.restore_as(s, false)?;
        if !self.put_kept(&pw, &ww) {
            // A contact of the lists has no kept output: evaluate them all again, and keep
            // what was kept.
            self.refresh_outputs();
            self.put_kept(&pw, &ww);
        }
        Ok(())
    }

    /// The outputs of the last force evaluation of the owned grains' contacts, as words:
    /// per touching pair whose first grain is owned (each pair once over the processes),
    /// its two ids and the force on the first; per touching wall contact of an owned grain,
    /// its grain, wall and facet, then its output (read back by [`Simulation::put_kept`]).
    fn kept_words(&self) -> (Vec<u64>, Vec<u64>) {
        let (owned, id) = (self.p.owned(), &self.p.id);
        let mut pw = Vec::new();
        for (i, j, f) in self.touching_pairs() {
            if owned.contains(&i) {
                pw.extend([id[i], id[j]]);
                pw.extend(f.map(f64::to_bits));
            }
        }
        let mut ww = Vec::new();
        let cands = self
            .wall_cand
            .iter()
            .zip(&self.wall_hist)
            .zip(&self.wall_out);
        for ((c, h), o) in cands {
            let k = c.grain as usize;
            if let (true, true, Some((wid, _))) = (
                h.touching,
                owned.contains(&k),
                self.walls.get(c.slot as usize),
            ) {
                ww.extend([id[k], *wid, c.facet as u64]);
                for v in [o.f, o.tq, o.troll] {
                    ww.extend(v.map(f64::to_bits));
                }
                ww.push(o.fnorm.to_bits());
            }
        }
        (pw, ww)
    }

    /// After an unsplit's restore, the last evaluation's outputs as the split run left
    /// them (every process's [`Simulation::kept_words`]), in place of an evaluation at the
    /// final velocities: the diagnostics then read what one process read after the same
    /// run. False if a touching contact has no kept output (the pairs' forces are then
    /// left as they were, and so is that wall contact's output).
    fn put_kept(&mut self, pw: &[u64], ww: &[u64]) -> bool {
        let pairs: HashMap<(u64, u64), V3> = pw
            .chunks_exact(5)
            .map(|c| ((c[0], c[1]), v3_of(&c[2..])))
            .collect();
        let id = &self.p.id;
        let kept: Option<Vec<V3>> = self.touching_slots().and_then(|ij| {
            ij.into_iter()
                .map(|(i, j)| match pairs.get(&(id[i], id[j])) {
                    Some(&f) => Some(f),
                    None => pairs.get(&(id[j], id[i])).map(|&f| scale(f, -1.0)),
                })
                .collect()
        });
        let mut all = false;
        if let Some(kept) = kept.filter(|k| k.len() == pairs.len()) {
            self.contact_f = kept;
            all = true;
        }
        let walls: HashMap<(u64, u64, u64), ContactOut> = ww
            .chunks_exact(13)
            .map(|c| {
                let out = ContactOut {
                    f: v3_of(&c[3..]),
                    tq: v3_of(&c[6..]),
                    troll: v3_of(&c[9..]),
                    fnorm: f64::from_bits(c[12]),
                };
                ((c[0], c[1], c[2]), out)
            })
            .collect();
        let cands = self.wall_cand.iter().zip(&self.wall_hist);
        for (k, (c, h)) in cands.enumerate() {
            let wid = self.walls.get(c.slot as usize).map(|w| w.0);
            if let (true, Some(wid)) = (h.touching, wid) {
                let key = (id[c.grain as usize], wid, c.facet as u64);
                match walls.get(&key) {
                    Some(&o) => self.wall_out[k] = o,
                    None => all = false,
                }
            }
        }
        all
    }

    /// Split a whole one-process state with valid lists, as its last neighbor build would
    /// have split it (see [`Simulation::set_exchange`]): nothing is recomputed at the
    /// current positions but the contact candidates, as in a one-process restore.
    pub(super) fn split_from_ref(&mut self) -> Result<()> {
        let (pairs, walls) = match self.pending.take() {
            Some(p) => p,
            None => self.records(),
        };
        self.passed_base = (self.n_passed, passes_sum(&self.p.passes));
        let rmax = self.exchange.max(self.p.max_radius());
        self.cell = 2.0 * rmax + self.set.skin;
        let layers = z_layers(&self.sbox, self.cell);
        let mut x_ref = std::mem::take(&mut self.x_ref);
        self.exchange
            .split_at(&self.sbox, &mut self.p, &mut x_ref, &layers)?;
        // The one-process order is the cell order of the last build's places (the identity
        // here, unless that order was not the cell order: then the grains are sorted).
        let perm = cell_order_by(&self.sbox, &x_ref, self.cell);
        if perm.iter().enumerate().any(|(k, &q)| k != q) {
            self.p.permute(&perm);
            x_ref = perm.iter().map(|&k| x_ref[k]).collect();
        }
        self.exchange.ordered(&mut self.p, &x_ref, &layers)?;
        self.x_ref = x_ref;
        self.note_owned();
        let n = self.p.len();
        self.list = HalfList {
            start: vec![0; n + 1],
            nbr: Vec::new(),
        };
        self.pair_mem = PairMem::default();
        self.contact_f = Vec::new();
        self.owner = Vec::new();
        // (A rebuild asked for since, e.g. by a new wall, is still to come, as after a
        // restore.)
        let rebuild = self.force_rebuild;
        self.build_from_ref(pairs, WallStore::new(walls));
        self.force_rebuild = rebuild;
        Ok(())
    }

    /// The ids of the owned grains, sorted (to keep the diagnostics of the owned grains).
    pub(super) fn note_owned(&mut self) {
        let mut ids = self.p.id[self.p.owned()].to_vec();
        ids.sort_unstable();
        self.owned_ids = ids;
    }

    /// Whether the grain `id` is owned here (always in one process).
    pub(super) fn owns(&self, id: u64) -> bool {
        !self.exchange.is_split() || self.owned_ids.binary_search(&id).is_ok()
    }

    /// The flow plane's downward crossings of all processes: those before the split, plus
    /// what the owned grains' counters gained since.
    pub(super) fn passed_total(&self) -> u64 {
        let (base, at_split) = self.passed_base;
        let mine = passes_sum(&self.p.passes[self.p.owned()]);
        let all = self.exchange.all_gather(vec![mine]);
        let now = all.iter().fold(0u64, |a, &b| a.wrapping_add(b));
        base.wrapping_add(now).wrapping_sub(at_split)
    }

    /// After a split run: the totals over the processes, and every process's collision
    /// intervals and ended contacts of the run (from `marks`: the lengths before it) on
    /// every process.
    pub(super) fn finish_split_run(&mut self, marks: (usize, usize)) {
        self.n_passed = self.passed_total();
        let mine = self.intervals.split_off(marks.0.min(self.intervals.len()));
        let mut w = Vec::with_capacity(3 * mine.len());
        for c in &mine {
            w.extend([c.id, c.steps, c.step]);
        }
        let all = self.exchange.all_gather(w);
        self.intervals
            .extend(all.chunks_exact(3).map(|c| CollisionInterval {
                id: c[0],
                steps: c[1],
                step: c[2],
            }));
        let mine = self.ended.split_off(marks.1.min(self.ended.len()));
        let mut w = Vec::with_capacity(9 * mine.len());
        for e in &mine {
            w.extend([e.id, e.partner, e.is_wall as u64, e.impulse.to_bits()]);
            w.extend([e.start_step, e.end_step]);
            w.extend(e.position.map(f64::to_bits));
        }
        let all = self.exchange.all_gather(w);
        self.ended.extend(all.chunks_exact(9).map(|c| EndedContact {
            id: c[0],
            partner: c[1],
            is_wall: c[2] != 0,
            impulse: f64::from_bits(c[3]),
            start_step: c[4],
            end_step: c[5],
            position: v3_of(&c[6..]),
        }));
    }

    /// The whole one-process snapshot of a split state, on every process (collective).
    pub(super) fn snapshot_split(&self) -> Snapshot {
        let ex = &self.exchange;
        let (particles, _) = unpack(&ex.all_gather(pack_owned(&self.p)));
        let mut w = Vec::with_capacity(3 * self.p.owned().len());
        for x in self.x_ref.get(self.p.owned()).unwrap_or(&[]) {
            w.extend(x.map(f64::to_bits));
        }
        let x_ref = ex.all_gather(w).chunks_exact(3).map(v3_of).collect();
        let (pairs, walls) = match &self.pending {
            Some(p) => p.clone(),
            None => {
                let (pairs, walls) = self.records();
                let (pw, ww) = records_words(&pairs, &walls);
                records_of(&ex.all_gather(pw), &ex.all_gather(ww))
            }
        };
        let flags = ex.all_gather(vec![
            self.force_rebuild as u64 | (self.needs_setup as u64) << 1,
        ]);
        let any = |bit: u64| flags.iter().any(|&f| f & bit != 0);
        Snapshot {
            step: self.step,
            time: self.time,
            particles,
            x_ref,
            pairs,
            walls,
            wall_defs: self.walls.clone(),
            next_wall_id: self.next_wall_id,
            wall_motions: self.motions.clone(),
            wall_build_time: self.wall_build_time,
            law: self.law,
            settings: self.set,
            flow_plane: self.flow_plane,
            n_passed: self.passed_total(),
            reflect_top: self.reflect_top,
            needs_setup: any(2),
            force_rebuild: any(1),
        }
    }

    /// Whether the box is split across processes.
    pub fn is_split(&self) -> bool {
        self.exchange.is_split()
    }

    /// The owned grains of every process, in the one-process memory order, on the first
    /// process (`None` on the others; in one process, all grains). Every process must call
    /// it.
    pub fn gather_particles(&mut self) -> Option<Particles> {
        if !self.exchange.is_split() {
            return Some(self.p.clone());
        }
        if self.exchange.holds_all() {
            // (Every process holds the whole state: only the first gives it.)
            return self.exchange.gather(Vec::new()).map(|_| self.p.clone());
        }
        let words = pack_owned(&self.p);
        self.exchange.gather(words).map(|w| unpack(&w).0)
    }

    /// Whether an owned grain is farther than the root of `trigger` from its place at the
    /// neighbor build.
    pub(super) fn owned_moved(&self, trigger: f64) -> bool {
        let (x, x_ref) = (&self.p.x, &self.x_ref);
        if x_ref.len() != x.len() {
            return true;
        }
        let far = |g: usize| integrate::displaced_sq(&x[g], &x_ref[g]) > trigger;
        self.p.owned().into_par_iter().with_min_len(4096).any(far)
    }

    /// Whether every process's grains are all alike (radius and mass, bitwise).
    pub(super) fn uniform_everywhere(&mut self) -> Option<(f64, f64)> {
        let (r, m) = self.uniform.unwrap_or((f64::NAN, f64::NAN));
        let differs = self.uniform.is_none();
        let differs = self.exchange.any(differs);
        let same = |e: &mut Box<dyn Exchange>, v: f64| e.max(v) == -e.max(-v);
        let alike = !differs && same(&mut self.exchange, r) && same(&mut self.exchange, m);
        alike.then_some((r, m))
    }

    /// Every process's contact records (each process gives those of its owned grains).
    pub(super) fn share_records(
        &mut self,
        pairs: Vec<PairRecord>,
        walls: Vec<WallRecord>,
    ) -> (Vec<PairRecord>, Vec<WallRecord>) {
        let (pw, ww) = records_words(&pairs, &walls);
        drop((pairs, walls));
        let pw = self.exchange.share(pw);
        let ww = self.exchange.share(ww);
        records_of(&pw, &ww)
    }
}

/// A sum of per-grain counters (wrapping: only differences of such sums are used).
pub(super) fn passes_sum(c: &[u32]) -> u64 {
    c.iter().fold(0u64, |a, &b| a.wrapping_add(b as u64))
}

/// The vector whose bits are the first three words.
fn v3_of(w: &[u64]) -> V3 {
    [0, 1, 2].map(|k| f64::from_bits(w[k]))
}

fn hist_words(h: &ContactHist, w: &mut Vec<u64>) {
    w.extend(h.s.map(f64::to_bits));
    w.extend([h.impulse.to_bits(), h.start_step, h.touching as u64]);
    w.extend(h.roll.map(f64::to_bits));
}

fn hist_of(w: &[u64]) -> ContactHist {
    ContactHist {
        s: v3_of(w),
        impulse: f64::from_bits(w[3]),
        start_step: w[4],
        touching: w[5] != 0,
        roll: v3_of(&w[6..]),
    }
}

/// The contact records as words: a record's ids (2 for a pair; grain, wall, facet for a
/// wall), then its history's 9.
fn records_words(pairs: &[PairRecord], walls: &[WallRecord]) -> (Vec<u64>, Vec<u64>) {
    let mut pw = Vec::with_capacity(11 * pairs.len());
    for r in pairs {
        pw.extend([r.id_a, r.id_b]);
        hist_words(&r.hist, &mut pw);
    }
    let mut ww = Vec::with_capacity(12 * walls.len());
    for r in walls {
        ww.extend([r.id, r.wall, r.facet as u64]);
        hist_words(&r.hist, &mut ww);
    }
    (pw, ww)
}

/// The records of [`records_words`]' words.
fn records_of(pw: &[u64], ww: &[u64]) -> (Vec<PairRecord>, Vec<WallRecord>) {
    let pairs = pw
        .chunks_exact(11)
        .map(|c| PairRecord {
            id_a: c[0],
            id_b: c[1],
            hist: hist_of(&c[2..]),
        })
        .collect();
    let walls = ww
        .chunks_exact(12)
        .map(|c| WallRecord {
            id: c[0],
            wall: c[1],
            facet: c[2] as u32,
            hist: hist_of(&c[3..]),
        })
        .collect();
    (pairs, walls)
}
