//! The box split into slabs along z, one per process, exchanged through a [`Comm`] (MPI in
//! `domain::mpi`, behind the `mpi` feature).
//!
//! The slabs are cut between layers of neighbor cells (at least a cutoff high, so that a
//! pair lies in one layer or two adjacent ones); a process owns the grains of its layers and
//! holds as ghosts every grain of the layer below its slab and of the layer above (across
//! the periodic boundary from the last slab to the first). Whole layers make the grains
//! held a piece of the one-process memory order: the engine orders grains by cell, z
//! slowest, ascending index within a cell, so a process that keeps its grains in the order
//! of their global indices at the last build re-orders them as one process would, and the
//! global index of each is the start of its layer (from the layers' counts, summed over the
//! processes) plus its place in it. The engine's work blocks are then the one-process
//! blocks restricted to the grains held (`force::pair::Blocks::build_split`), so the force
//! on an owned grain is summed over the same contacts in the same order as in one process:
//! results are bitwise those of one process, whatever the number of processes.
//!
//! The cuts are set at every neighbor build from the grains per layer, weighed by each
//! process's measured time per owned grain (the same numbers on every process, so the
//! same cuts).

use super::{Exchange, Layers, SimBox};
use crate::error::{DemError, Result};
use crate::state::Particles;
use crate::vec3::V3;

/// The collective operations the slabs need, over the processes of a split box.
pub trait Comm: std::fmt::Debug + Send + Sync {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// Send `send[q]` to process q; what each process sent to this one, by rank.
    fn all_to_all(&self, send: &[Vec<u64>]) -> Vec<Vec<u64>>;
    /// [`Comm::all_to_all`] where this process knows how many words each sends it.
    fn all_to_all_known(&self, send: &[Vec<u64>], recv_counts: &[usize]) -> Vec<Vec<u64>> {
        let _ = recv_counts;
        self.all_to_all(send)
    }
    /// Element-wise sum over the processes, in place.
    fn sum(&self, x: &mut [u64]);
    fn max(&self, x: f64) -> f64;
    fn any(&self, b: bool) -> bool;
    /// Every process's words, concatenated in rank order.
    fn all_gather(&self, words: &[u64]) -> Vec<u64>;
    /// Every process's words, concatenated in rank order, on process 0 (`None` elsewhere).
    fn gather(&self, words: &[u64]) -> Option<Vec<u64>>;
}

/// Words per grain moved at a neighbor build (see [`pack`]).
const WORDS: usize = 25;
/// Words per ghost at every step: position, velocity, spin.
const GHOST_WORDS: usize = 9;

/// The slab decomposition (see the module documentation).
#[derive(Debug)]
pub struct Slabs<C: Comm> {
    comm: C,
    /// Before the first build every process holds every grain (the same, in input order).
    first: bool,
    /// Process r owns the layers `cuts[r]..cuts[r + 1]`.
    cuts: Vec<usize>,
    /// Per grain held, its global index at the last build (before the first: input order).
    key: Vec<u64>,
    n_global: u64,
    /// Per process, the owned grains sent to it as ghosts at every step, ascending; and the
    /// ghosts filled from it.
    send: Vec<Vec<u32>>,
    recv: Vec<Vec<u32>>,
    /// Seconds of work on the owned grains since the last build.
    cost: f64,
    /// Whether the box is periodic along z (the last slab then meets the first).
    periodic: bool,
}

impl<C: Comm> Slabs<C> {
    pub fn new(comm: C) -> Self {
        let size = comm.size();
        Self {
            comm,
            first: true,
            cuts: Vec::new(),
            key: Vec::new(),
            n_global: 0,
            send: vec![Vec::new(); size],
            recv: vec![Vec::new(); size],
            cost: 0.0,
            periodic: false,
        }
    }

    pub fn comm(&self) -> &C {
        &self.comm
    }

    /// The layers each process owns (`cuts[r]..cuts[r + 1]`), as of the last build.
    pub fn cuts(&self) -> &[usize] {
        &self.cuts
    }

    fn owner(&self, layer: usize) -> usize {
        self.cuts[1..].partition_point(|&c| c <= layer)
    }

    /// The processes other than its owner that hold the grains of `layer` as ghosts.
    fn ghost_ranks(&self, layer: usize, periodic: bool, out: &mut Vec<usize>) {
        out.clear();
        let size = self.cuts.len() - 1;
        if size < 2 {
            return;
        }
        let o = self.owner(layer);
        if layer == self.cuts[o] && (o > 0 || periodic) {
            out.push((o + size - 1) % size);
        }
        if layer + 1 == self.cuts[o + 1] && (o + 1 < size || periodic) {
            out.push((o + 1) % size);
        }
        out.sort_unstable();
        out.dedup();
        out.retain(|&q| q != o);
    }

    /// New cuts: equal shares of the grains per layer weighed by their owner's measured
    /// time per grain (`rate`, one per process; all 1 before any is measured).
    fn balance(&mut self, hist: &[u64], rate: &[f64]) {
        let (n, size) = (hist.len(), self.comm.size());
        let weight: Vec<f64> = (0..n)
            .map(|l| {
                let r = if self.cuts.len() == size + 1 {
                    rate[self.owner(l)]
                } else {
                    1.0
                };
                hist[l] as f64 * r
            })
            .collect();
        let total: f64 = weight.iter().sum();
        let mut cuts = vec![0usize; size + 1];
        cuts[size] = n;
        let mut cum = 0.0;
        let mut l = 0;
        for r in 1..size {
            let target = total * r as f64 / size as f64;
            while l < n && cum + 0.5 * weight[l] < target {
                cum += weight[l];
                l += 1;
            }
            // At least one layer for every process.
            cuts[r] = l.clamp(cuts[r - 1] + 1, n - (size - r));
            while l < cuts[r] {
                cum += weight[l];
                l += 1;
            }
            l = cuts[r];
        }
        self.cuts = cuts;
    }
}

/// A grain's words: everything `Particles` holds of it, and its key.
fn pack(p: &Particles, k: usize, key: u64, out: &mut Vec<u64>) {
    let f = |v: [f64; 3]| v.map(f64::to_bits);
    out.push(p.id[k]);
    for v in [p.x[k], p.v[k], p.omega[k], p.force[k], p.torque[k]] {
        out.extend_from_slice(&f(v));
    }
    out.push(p.radius[k].to_bits());
    out.push(p.mass[k].to_bits());
    out.extend(p.image[k].iter().map(|&i| i as u32 as u64));
    out.push(p.passes[k] as u64);
    out.push(p.collisions[k] as u64);
    out.push(p.last_collision[k]);
    out.push(key);
}

/// The grains of `words` ([`pack`]'s), as `Particles` and their keys.
pub(crate) fn unpack(words: &[u64]) -> (Particles, Vec<u64>) {
    let n = words.len() / WORDS;
    let mut p = Particles::empty();

    let mut key = Vec::with_capacity(n);
    for w in words.chunks_exact(WORDS) {
        let v = |a: usize| [0, 1, 2].map(|c| f64::from_bits(w[a + c]));
        p.id.push(w[0]);
        p.x.push(v(1));
        p.v.push(v(4));
        p.omega.push(v(7));
        p.force.push(v(10));
        p.torque.push(v(13));
        p.radius.push(f64::from_bits(w[16]));
        p.mass.push(f64::from_bits(w[17]));
        p.image.push([0, 1, 2].map(|c| w[18 + c] as u32 as i32));
        p.passes.push(w[21] as u32);
        p.collisions.push(w[22] as u32);
        p.last_collision.push(w[23]);
        key.push(w[24]);
    }
    (p, key)
}

/// The owned grains of `p` as words, in their order (for [`Comm::gather`] and [`unpack`]).
pub(crate) fn pack_owned(p: &Particles) -> Vec<u64> {
    let mut out = Vec::with_capacity(p.owned().len() * WORDS);
    for k in p.owned() {
        pack(p, k, k as u64, &mut out);
    }
    out
}

impl<C: Comm> Exchange for Slabs<C> {
    fn exchange(&mut self, sbox: &SimBox, p: &mut Particles, layers: &Layers) -> Result<()> {
        let (rank, size) = (self.comm.rank(), self.comm.size());
        if layers.n < size {
            return Err(DemError::TooFewLayers {
                ranks: size,
                layers: layers.n,
                height: 1.0 / layers.inv_width,
            });
        }
        let periodic = sbox.periodic[2];
        self.periodic = periodic;
        let lay: Vec<usize> = p.x.iter().map(|x| layers.of(x[2])).collect();
        let owned = p.owned();
        if self.first {
            self.key = (0..p.len() as u64).collect();
        }
        if self.key.len() != p.len() {
            return Err(DemError::Split(format!(
                "{} keys for {} grains held",
                self.key.len(),
                p.len()
            )));
        }
        // The grains per layer, and each process's time per owned grain.
        let mut hist = vec![0u64; layers.n];
        for k in owned.clone() {
            hist[lay[k]] += 1;
        }
        let rate = if self.first {
            vec![1.0; size]
        } else {
            self.comm.sum(&mut hist);
            let mine = self.cost / owned.len().max(1) as f64;
            let all = self.comm.all_gather(&[mine.to_bits()]);
            let rate: Vec<f64> = all.into_iter().map(f64::from_bits).collect();
            let ok = rate.iter().all(|r| r.is_finite() && *r > 0.0);
            if ok {
                rate
            } else {
                vec![1.0; size]
            }
        };
        if self.cuts.len() != size + 1 || self.cuts[size] != layers.n {
            self.cuts.clear();
        }
        self.balance(&hist, &rate);
        self.cost = 0.0;
        // Where each owned grain goes: its owner and the processes that hold it as a ghost.
        let mut dest = Vec::new();
        let words = if self.first {
            let mut mine = Vec::new();
            for (k, &l) in lay.iter().enumerate() {
                self.ghost_ranks(l, periodic, &mut dest);
                if self.owner(l) == rank || dest.contains(&rank) {
                    pack(p, k, self.key[k], &mut mine);
                }
            }
            mine
        } else {
            let mut send = vec![Vec::new(); size];
            for k in owned {
                self.ghost_ranks(lay[k], periodic, &mut dest);
                dest.push(self.owner(lay[k]));
                for &q in &dest {
                    pack(p, k, self.key[k], &mut send[q]);
                }
            }
            self.comm.all_to_all(&send).concat()
        };
        let (mut held, key) = unpack(&words);
        // In the order of the keys (the last build's global order).
        let mut perm: Vec<usize> = (0..key.len()).collect();
        perm.sort_unstable_by_key(|&k| key[k]);
        held.permute(&perm);
        self.key = perm.iter().map(|&k| key[k]).collect();
        *p = held;
        self.first = false;
        Ok(())
    }

    fn ordered(&mut self, p: &mut Particles, at: &[V3], layers: &Layers) -> Result<()> {
        let rank = self.comm.rank();
        if at.len() != p.len() {
            return Err(DemError::Split(format!(
                "{} positions for {} grains held",
                at.len(),
                p.len()
            )));
        }
        let lay: Vec<usize> = at.iter().map(|x| layers.of(x[2])).collect();
        if lay.windows(2).any(|w| w[0] > w[1]) {
            return Err(DemError::Split("grains not in layer order".into()));
        }
        let mine = self.cuts[rank]..self.cuts[rank + 1];
        let lo = lay.partition_point(|&l| l < mine.start);
        let hi = lay.partition_point(|&l| l < mine.end);
        let mut hist = vec![0u64; layers.n];
        for &l in &lay[lo..hi] {
            hist[l] += 1;
        }
        self.comm.sum(&mut hist);
        let mut start = vec![0u64; layers.n + 1];
        for l in 0..layers.n {
            start[l + 1] = start[l] + hist[l];
        }
        self.n_global = start[layers.n];
        // Global index: the layer's start plus the place in it (every layer held is held
        // whole).
        self.key.clear();
        let mut run = 0;
        for k in 0..lay.len() {
            if k == 0 || lay[k] != lay[k - 1] {
                if k > 0 && (k - run) as u64 != hist[lay[k - 1]] {
                    return Err(DemError::Split(format!(
                        "layer {} not held whole",
                        lay[k - 1]
                    )));
                }
                run = k;
            }
            self.key.push(start[lay[k]] + (k - run) as u64);
        }
        if let Some(&l) = lay.last() {
            if (lay.len() - run) as u64 != hist[l] {
                return Err(DemError::Split(format!("layer {l} not held whole")));
            }
        }
        for v in self.send.iter_mut().chain(self.recv.iter_mut()) {
            v.clear();
        }
        let mut dest = Vec::new();
        let per = self.periodic;
        for (k, &l) in lay.iter().enumerate() {
            if (lo..hi).contains(&k) {
                self.ghost_ranks(l, per, &mut dest);
                for &q in &dest {
                    self.send[q].push(k as u32);
                }
            } else {
                let o = self.owner(l);
                self.recv[o].push(k as u32);
            }
        }
        p.set_owned(lo..hi);
        Ok(())
    }

    fn split_at(
        &mut self,
        sbox: &SimBox,
        p: &mut Particles,
        x_ref: &mut Vec<V3>,
        layers: &Layers,
    ) -> Result<()> {
        let (rank, size) = (self.comm.rank(), self.comm.size());
        if !self.first {
            return Err(DemError::Split(
                "split_at on a box already split (unsplit it first)".into(),
            ));
        }
        if layers.n < size {
            return Err(DemError::TooFewLayers {
                ranks: size,
                layers: layers.n,
                height: 1.0 / layers.inv_width,
            });
        }
        if x_ref.len() != p.len() {
            return Err(DemError::Split(format!(
                "{} reference positions for {} grains",
                x_ref.len(),
                p.len()
            )));
        }
        self.periodic = sbox.periodic[2];
        let lay: Vec<usize> = x_ref.iter().map(|x| layers.of(x[2])).collect();
        let mut hist = vec![0u64; layers.n];
        for &l in &lay {
            hist[l] += 1;
        }
        self.cuts.clear();
        self.balance(&hist, &vec![1.0; size]);
        self.cost = 0.0;
        // Every process holds the one-process state: the grains kept, in its order.
        let mut dest = Vec::new();
        let mut keep = Vec::new();
        for (k, &l) in lay.iter().enumerate() {
            self.ghost_ranks(l, self.periodic, &mut dest);
            if self.owner(l) == rank || dest.contains(&rank) {
                keep.push(k);
            }
        }
        p.set_owned(0..p.len());
        p.permute(&keep);
        *x_ref = keep.iter().map(|&k| x_ref[k]).collect();
        self.key = keep.iter().map(|&k| k as u64).collect();
        self.first = false;
        Ok(())
    }

    fn holds_all(&self) -> bool {
        self.first
    }

    fn restart(&mut self) {
        self.first = true;
        self.key.clear();
        for v in self.send.iter_mut().chain(self.recv.iter_mut()) {
            v.clear();
        }
    }

    fn all_gather(&self, words: Vec<u64>) -> Vec<u64> {
        self.comm.all_gather(&words)
    }

    fn is_split(&self) -> bool {
        true
    }

    fn global_index(&self) -> Option<(&[u64], u64)> {
        Some((&self.key, self.n_global))
    }

    fn update_ghosts(&mut self, p: &mut Particles) -> Result<()> {
        let send: Vec<Vec<u64>> = self
            .send
            .iter()
            .map(|ks| {
                let mut w = Vec::with_capacity(ks.len() * GHOST_WORDS);
                for &k in ks {
                    let k = k as usize;
                    for v in [p.x[k], p.v[k], p.omega[k]] {
                        w.extend(v.map(f64::to_bits));
                    }
                }
                w
            })
            .collect();
        let counts: Vec<usize> = self.recv.iter().map(|r| r.len() * GHOST_WORDS).collect();
        let got = self.comm.all_to_all_known(&send, &counts);
        for (s, (w, ks)) in got.iter().zip(&self.recv).enumerate() {
            if w.len() != ks.len() * GHOST_WORDS {
                return Err(DemError::Split(format!(
                    "process {s} sent {} ghost words, {} expected",
                    w.len(),
                    ks.len() * GHOST_WORDS
                )));
            }
            for (g, &k) in w.chunks_exact(GHOST_WORDS).zip(ks) {
                let k = k as usize;
                let v = |a: usize| [0, 1, 2].map(|c| f64::from_bits(g[a + c]));
                p.x[k] = v(0);
                p.v[k] = v(3);
                p.omega[k] = v(6);
            }
        }
        Ok(())
    }

    fn any(&mut self, b: bool) -> bool {
        self.comm.any(b)
    }

    fn max(&mut self, x: f64) -> f64 {
        self.comm.max(x)
    }

    fn share(&mut self, words: Vec<u64>) -> Vec<u64> {
        if self.first {
            // Every process holds every grain and the same records.
            words
        } else {
            self.comm.all_gather(&words)
        }
    }

    fn gather(&mut self, words: Vec<u64>) -> Option<Vec<u64>> {
        self.comm.gather(&words)
    }

    fn add_cost(&mut self, secs: f64) {
        self.cost += secs;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One process that says there are `size`: the collectives see only its own part.
    #[derive(Debug)]
    struct Alone {
        rank: usize,
        size: usize,
    }

    impl Comm for Alone {
        fn rank(&self) -> usize {
            self.rank
        }
        fn size(&self) -> usize {
            self.size
        }
        fn all_to_all(&self, send: &[Vec<u64>]) -> Vec<Vec<u64>> {
            (0..self.size)
                .map(|q| {
                    if q == self.rank {
                        send[q].clone()
                    } else {
                        Vec::new()
                    }
                })
                .collect()
        }
        fn sum(&self, _x: &mut [u64]) {}
        fn max(&self, x: f64) -> f64 {
            x
        }
        fn any(&self, b: bool) -> bool {
            b
        }
        fn all_gather(&self, words: &[u64]) -> Vec<u64> {
            words.repeat(self.size)
        }
        fn gather(&self, words: &[u64]) -> Option<Vec<u64>> {
            (self.rank == 0).then(|| words.to_vec())
        }
    }

    fn grains(z: &[f64]) -> Particles {
        let n = z.len();
        Particles::new(
            (1..=n as u64).collect(),
            z.iter().map(|&z| [0.0, 0.0, z]).collect(),
            vec![[0.0; 3]; n],
            vec![[0.0; 3]; n],
            vec![0.5; n],
            vec![1.0; n],
        )
        .unwrap()
    }

    #[test]
    fn too_few_layers_for_the_processes_is_a_clear_error() {
        let sbox = SimBox::new([0.0; 3], [4.0, 4.0, 3.6], [false, false, true]).unwrap();
        let layers = Layers {
            n: 3,
            lo: 0.0,
            inv_width: 3.0 / 3.6,
        };
        let mut s = Slabs::new(Alone { rank: 0, size: 4 });
        let err = s
            .exchange(&sbox, &mut grains(&[0.5, 1.5]), &layers)
            .unwrap_err();
        assert!(matches!(
            err,
            DemError::TooFewLayers {
                ranks: 4,
                layers: 3,
                ..
            }
        ));
        assert!(err.to_string().contains("at most 3 processes"), "{err}");
    }

    #[test]
    fn each_process_keeps_its_layers_and_the_two_beside_them() {
        // Ten layers of height 1, one grain in each; four processes, periodic along z.
        let sbox = SimBox::new([0.0; 3], [4.0, 4.0, 10.0], [false, false, true]).unwrap();
        let layers = Layers {
            n: 10,
            lo: 0.0,
            inv_width: 1.0,
        };
        let z: Vec<f64> = (0..10).map(|k| k as f64 + 0.5).collect();
        let mut held = Vec::new();
        for rank in 0..4 {
            let mut s = Slabs::new(Alone { rank, size: 4 });
            let mut p = grains(&z);
            s.exchange(&sbox, &mut p, &layers).unwrap();
            // Equal shares of ten grains: 2, 3, 2, 3 layers (or so), at least one each.
            let c = s.cuts().to_vec();
            assert_eq!((c[0], c[4]), (0, 10));
            assert!(c.windows(2).all(|w| w[1] > w[0]), "{c:?}");
            let mine = c[rank]..c[rank + 1];
            let below = (c[rank] + 9) % 10;
            let above = c[rank + 1] % 10;
            let mut want: Vec<u64> = (0..10u64)
                .filter(|&l| {
                    mine.contains(&(l as usize)) || l as usize == below || l as usize == above
                })
                .map(|l| l + 1)
                .collect();
            want.sort_unstable();
            let mut got = p.id.clone();
            got.sort_unstable();
            assert_eq!(got, want, "process {rank}, cuts {c:?}");
            held.push(c);
        }
        assert!(
            held.windows(2).all(|w| w[0] == w[1]),
            "the same cuts everywhere"
        );
    }

    #[test]
    fn a_whole_state_is_split_by_the_places_of_its_last_build() {
        // Ten layers of height 1, one grain in each by its place at the last build (x_ref),
        // but every grain has since moved a layer up: the layers are x_ref's.
        let sbox = SimBox::new([0.0; 3], [4.0, 4.0, 10.0], [false, false, true]).unwrap();
        let layers = Layers {
            n: 10,
            lo: 0.0,
            inv_width: 1.0,
        };
        let z: Vec<f64> = (0..10).map(|k| k as f64 + 0.5).collect();
        let moved: Vec<f64> = z.iter().map(|z| (z + 1.0) % 10.0).collect();
        for rank in 0..4 {
            let mut by_ref = Slabs::new(Alone { rank, size: 4 });
            let mut p = grains(&moved);
            let mut x_ref: Vec<V3> = z.iter().map(|&z| [0.0, 0.0, z]).collect();
            by_ref.split_at(&sbox, &mut p, &mut x_ref, &layers).unwrap();
            let mut fresh = Slabs::new(Alone { rank, size: 4 });
            let mut q = grains(&z);
            fresh.exchange(&sbox, &mut q, &layers).unwrap();
            assert_eq!(by_ref.cuts(), fresh.cuts(), "process {rank}");
            assert_eq!(
                p.id, q.id,
                "process {rank}: the grains of the fresh split at x_ref"
            );
            assert_eq!(x_ref, q.x, "process {rank}: x_ref kept alongside");
            assert!(!by_ref.holds_all());
            let err = by_ref.split_at(&sbox, &mut p, &mut x_ref, &layers);
            assert!(err.is_err(), "a split box is not split again");
        }
    }
}
