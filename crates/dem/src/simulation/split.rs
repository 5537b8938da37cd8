//! A simulation whose box is split across processes (see `domain::slabs`): installing the
//! exchange, the contact records shared at a neighbor build, the owned grains gathered.

use super::*;
use crate::domain::slabs::{pack_owned, unpack};

impl Simulation {
    /// Split the box across processes through `exchange` (e.g. `domain::slabs::Slabs`):
    /// every process builds the same simulation (every grain, walls, settings), then calls
    /// this before its first `run`; the first neighbor build keeps on each process its
    /// grains and ghosts. Results are bitwise those of one process.
    pub fn set_exchange(&mut self, exchange: Box<dyn Exchange>) {
        self.exchange = exchange;
        self.needs_setup = true;
        self.force_rebuild = true;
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
        let hist_words = |h: &ContactHist, w: &mut Vec<u64>| {
            w.extend(h.s.map(f64::to_bits));
            w.extend([h.impulse.to_bits(), h.start_step, h.touching as u64]);
            w.extend(h.roll.map(f64::to_bits));
        };
        let hist_of = |w: &[u64]| ContactHist {
            s: [0, 1, 2].map(|c| f64::from_bits(w[c])),
            impulse: f64::from_bits(w[3]),
            start_step: w[4],
            touching: w[5] != 0,
            roll: [6, 7, 8].map(|c| f64::from_bits(w[c])),
        };
        // A record's words: the ids (2 for a pair; grain, wall, facet for a wall), then the
        // history's 9.
        let mut w = Vec::with_capacity(11 * pairs.len());
        for r in &pairs {
            w.extend([r.id_a, r.id_b]);
            hist_words(&r.hist, &mut w);
        }
        drop(pairs);
        let pairs = self
            .exchange
            .share(w)
            .chunks_exact(11)
            .map(|c| PairRecord {
                id_a: c[0],
                id_b: c[1],
                hist: hist_of(&c[2..]),
            })
            .collect();
        let mut w = Vec::with_capacity(12 * walls.len());
        for r in &walls {
            w.extend([r.id, r.wall, r.facet as u64]);
            hist_words(&r.hist, &mut w);
        }
        let walls = self
            .exchange
            .share(w)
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
}
