//! Exact restarts: the state as id-keyed records, and back.

use super::*;

/// Everything needed to continue a run exactly: the grains in memory order, the positions of
/// the last neighbor build (so that the lists are rebuilt identically), and the contact memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub step: u64,
    pub time: f64,
    pub particles: Particles,
    pub x_ref: Vec<V3>,
    pub pairs: Vec<PairRecord>,
    pub walls: Vec<WallRecord>,
    /// The walls present, with their ids, and the next id to hand out.
    pub wall_defs: Vec<(u64, Wall)>,
    pub next_wall_id: u64,
    /// The motions of the walls that move (by wall id), and the time of the walls'
    /// positions at the last neighbor build (the lists are rebuilt with the walls there).
    pub wall_motions: Vec<(u64, WallMotion)>,
    pub wall_build_time: f64,
    pub law: LawParams,
    /// dt, skin, gravity and max_overlap are restored; the thread count is not (results do
    /// not depend on it).
    pub settings: Settings,
    pub flow_plane: Option<f64>,
    pub n_passed: u64,
    /// Whether the box's top reflects (`Simulation::set_reflect_top`).
    pub reflect_top: bool,
    pub needs_setup: bool,
    pub force_rebuild: bool,
}

impl Simulation {
    /// The state, to continue exactly with [`Simulation::restore`]. Of a split box, the
    /// whole one-process state, on every process (collective: every process must call
    /// it), so that it resumes on any number of processes.
    pub fn snapshot(&self) -> Snapshot {
        if self.exchange.is_split() && !self.exchange.holds_all() {
            return self.snapshot_split();
        }
        let (pairs, walls) = if let Some(p) = &self.pending {
            p.clone()
        } else if self.pair_mem.len() == self.list.nbr.len() {
            self.records()
        } else {
            (vec![], vec![])
        };
        Snapshot {
            step: self.step,
            time: self.time,
            particles: self.p.clone(),
            x_ref: self.x_ref.clone(),
            pairs,
            walls,
            wall_defs: self.walls.clone(),
            next_wall_id: self.next_wall_id,
            wall_motions: self.motions.clone(),
            wall_build_time: self.wall_build_time,
            law: self.law,
            settings: self.set,
            flow_plane: self.flow_plane,
            n_passed: self.n_passed,
            reflect_top: self.reflect_top,
            needs_setup: self.needs_setup,
            force_rebuild: self.force_rebuild,
        }
    }

    /// Continue exactly from a snapshot: grains, contact memory, walls, law and settings
    /// (all but the thread count) become the snapshot's.
    ///
    /// Of a split box (collective), every process takes the whole state, and the next
    /// `run` splits it as [`Simulation::set_exchange`] does.
    pub fn restore(&mut self, s: Snapshot) -> Result<()> {
        self.restore_as(s, true)
    }

    /// [`Simulation::restore`]; with `refresh` false the outputs of the last evaluation
    /// (the contacts' forces) are left for the caller to put back.
    pub(super) fn restore_as(&mut self, s: Snapshot, refresh: bool) -> Result<()> {
        if !self.exchange.is_split() {
            return self.restore_whole(s, refresh);
        }
        let exchange = std::mem::replace(&mut self.exchange, Box::new(SingleProcess));
        let restored = self.restore_whole(s, refresh);
        self.exchange = exchange;
        if restored.is_ok() {
            // (A state that needs its setup splits at it, as a fresh one.)
            self.exchange.restart();
            self.resplit = !self.needs_setup;
        }
        restored
    }

    /// [`Simulation::restore_as`] in one process.
    fn restore_whole(&mut self, s: Snapshot, refresh: bool) -> Result<()> {
        s.law.validate()?;
        let settings = Settings {
            threads: self.set.threads,
            ..s.settings
        };
        settings.validate()?;
        for (_, w) in &s.wall_defs {
            w.validate()?;
        }
        for (id, m) in &s.wall_motions {
            m.validate()?;
            if !s.wall_defs.iter().any(|w| w.0 == *id) {
                return Err(DemError::BadSnapshot(format!(
                    "a motion is given for wall {id}, which is not among the walls"
                )));
            }
        }
        if !s.wall_build_time.is_finite() {
            return Err(DemError::BadSnapshot(format!(
                "wall_build_time {} is not finite",
                s.wall_build_time
            )));
        }
        if let Some(&(id, _)) = s.wall_defs.iter().find(|w| w.0 >= s.next_wall_id) {
            return Err(DemError::BadSnapshot(format!(
                "wall id {id} is not below next_wall_id {}",
                s.next_wall_id
            )));
        }
        let n = s.particles.len();
        for (name, len) in [
            ("passes", s.particles.passes.len()),
            ("collisions", s.particles.collisions.len()),
            ("last_collision", s.particles.last_collision.len()),
        ] {
            if len != n {
                return Err(DemError::BadSnapshot(format!(
                    "{name} has {len} entries for {n} grains"
                )));
            }
        }
        if !s.needs_setup && s.x_ref.len() != n {
            return Err(DemError::BadSnapshot(format!(
                "x_ref has {} entries for {} grains",
                s.x_ref.len(),
                n
            )));
        }
        let cutoff = 2.0 * s.particles.max_radius() + settings.skin;
        self.sbox.check_cutoff(cutoff)?;
        self.p = s.particles;
        self.step = s.step;
        self.time = s.time;
        self.walls = s.wall_defs;
        self.next_wall_id = s.next_wall_id;
        self.motions = s.wall_motions;
        self.motions.sort_by_key(|m| m.0);
        self.wall_build_time = s.wall_build_time;
        self.law = s.law;
        self.set = settings;
        self.flow_plane = s.flow_plane;
        self.n_passed = s.n_passed;
        self.reflect_top = s.reflect_top;
        self.needs_setup = s.needs_setup;
        self.pending = None;
        if s.needs_setup {
            // Start over from the records alone: no list state of the old run survives.
            self.force_rebuild = true;
            self.list = HalfList {
                start: vec![0; n + 1],
                nbr: Vec::new(),
            };
            self.verlet = HalfList::default();
            self.pair_mem = PairMem::default();
            self.contact_f.clear();
            self.owner.clear();
            self.simd_ok = false;
            self.wall_cand.clear();
            self.wall_hist.clear();
            self.wall_out.clear();
            if !(s.pairs.is_empty() && s.walls.is_empty()) {
                self.pending = Some((s.pairs, s.walls));
            }
            return Ok(());
        }
        self.x_ref = s.x_ref;
        let pool = std::sync::Arc::clone(&self.pool);
        pool.install(|| self.build_from_ref(s.pairs, WallStore::new(s.walls)));
        self.force_rebuild = s.force_rebuild;
        // Outputs of the last evaluation, so that diagnostics read the same after a restore.
        if refresh {
            self.refresh_outputs();
        }
        Ok(())
    }

    /// Recompute the per-contact output buffers from the stored state without advancing
    /// history or touching the grains' forces.
    pub(super) fn refresh_outputs(&mut self) {
        let saved_f = self.p.force.clone();
        let saved_t = self.p.torque.clone();
        let saved_mem = self.pair_mem.clone();
        let saved_wall = self.wall_hist.clone();
        let _ = self.compute_forces(false, true, None);
        self.pair_mem = saved_mem;
        self.wall_hist = saved_wall;
        self.p.force = saved_f;
        self.p.torque = saved_t;
    }
}
