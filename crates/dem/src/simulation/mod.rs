//! One simulation: the grains, the box, the walls, the law, and one timestep in a fixed order.
//!
//! Step (as LAMMPS' `run` with `fix nve/sphere`):
//! 1. half kick and drift ([`integrate::initial_integrate_step`], which also tests the skin and counts the flow plane);
//! 2. if a grain moved more than skin/2 since the last build (or walls changed): wrap into the
//!    periodic box, rebuild the Verlet half list and the wall candidates; then, and whenever
//!    a grain may have moved half the candidates' margin since, rebuild the contact
//!    candidates (`neighbor::candidates`), carrying histories over (by id at a neighbor build);
//! 3. forces (`force::pair`): blocks of consecutive grains in parallel, each testing
//!    its grains' candidate pairs, evaluating the touching ones in vector batches, and adding each force
//!    to its grains and each reaction to its partner (or to the block's spill buffer when the
//!    partner lies beyond the block), then its grains' wall contacts (`force::wall`); then
//!    every grain adds the spills that reach it (in block order), gravity, then its wall
//!    contacts, run by whichever job completes the last of what the block waits for (its own
//!    and those of the earlier blocks that spill into it) (deterministic: no atomics in the
//!    sums, no thread-dependent summation order);
//! 4. half kick ([`integrate::final_integrate`]); inside a `run`, every step but the last
//!    leaves it to the next step's pass 1, which applies it first (bitwise the same), and
//!    which each block's combine runs on the block's grains right after their forces,
//!    while they are in cache (no job left reads them then: see `shared`).
//!
//! Before the first step, forces are computed once without advancing the tangential history
//! (LAMMPS' setup), so that both codes start alike from a data file.

use crate::contact::history::{PairRecord, WallRecord, WallStore};
use crate::contact::{ContactHist, ContactOut, LawParams};
use crate::cpu::{Kernels, Trial};
use crate::domain::{Exchange, SimBox, SingleProcess};
use crate::error::{out_of_range, DemError, Result};
use crate::force::pair::{self, Acc, Blocks, Hot, PairMem, Spill};
use crate::force::wall;
use crate::force::{PhaseReport, WallCand};
use crate::integrate;
use crate::integrate::DriftReport;
use crate::motion::{self, WallMotion};
use crate::neighbor::candidates;
use crate::neighbor::{build_half_list_by, build_half_list_on, cell_order_by, z_layers, HalfList};
use crate::parallel::shared::Shared;
use crate::parallel::team::{lock, take};
use crate::state::Particles;
use crate::vec3::{add, dot, is_finite, scale, sub, V3};
use crate::walls::Wall;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};

mod diagnostics;
mod forces;
mod rebuild;
mod settings;
mod snapshot;
mod split;
mod step;

pub use crate::force::EndedContact;
pub use diagnostics::{CollisionInterval, PairContact, WallContact};
use forces::NextDrift;
use rebuild::{block_cuts, exempt_tests};
pub use settings::{Settings, Timings, Tuning};
pub use snapshot::Snapshot;

/// The worker pool for a thread count, shared by every simulation that asks for that count:
/// creating threads per simulation would make short-lived simulations (tests, sweeps) pay
/// for thread start-up, and many live ones hold thousands of idle threads.
fn shared_pool(threads: usize) -> Result<std::sync::Arc<rayon::ThreadPool>> {
    use std::collections::HashMap;
    use std::sync::{Arc, Mutex, OnceLock};
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    let mut pools = POOLS
        .get_or_init(|| Mutex::new(HashMap::new()))
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(p) = pools.get(&threads) {
        return Ok(Arc::clone(p));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| out_of_range("threads", threads, &format!("could not start: {e}")))?;
    let pool = Arc::new(pool);
    pools.insert(threads, Arc::clone(&pool));
    Ok(pool)
}

/// The speed limit of the candidates over the fastest grain not exempt from it: room for
/// grains to speed up before one breaks it (which rebuilds the candidates at once). On the
/// flowing hopper 1.5 rebuilt least often (1.25: twice as often, grains near the orifice
/// breaking the limit; 2: a fifth more often, by the travel bound).
const SPEED_HEADROOM: f64 = 1.5;

pub struct Simulation {
    p: Particles,
    sbox: SimBox,
    law: LawParams,
    set: Settings,
    /// The knobs for tests and tuning (see [`Tuning`]).
    tuning: Tuning,
    /// The CPU path the phases run (see `cpu`), and while the paths are timed on the first
    /// steps, their trial.
    kernels: Kernels,
    trial: Option<Trial>,
    /// The grains of other processes, at each neighbor build (see `domain::Exchange`).
    exchange: Box<dyn Exchange>,
    /// The width of the neighbor cells at the last neighbor build (twice the largest radius
    /// of every process's grains, plus the skin).
    cell: f64,
    /// The walls at their base position (see `motion`), and the motions of those that
    /// move, by wall id.
    walls: Vec<(u64, Wall)>,
    next_wall_id: u64,
    motions: Vec<(u64, WallMotion)>,
    /// The time of the walls' positions at the last neighbor build (their candidates were
    /// chosen there; a wall that has moved half the skin since calls for a new build).
    wall_build_time: f64,
    x_ref: Vec<V3>,
    /// The Verlet list (pairs within the skin at `x_ref`), rebuilt when a grain has moved
    /// half the skin.
    verlet: HalfList,
    /// The contact candidates (see `neighbor::candidates`): the pairs of `verlet` within a thin
    /// margin at their build. Everything per pair below is indexed by this list's slots.
    list: HalfList,
    /// Each candidate slot's entry in its block's spill (see `force::pair::Blocks`, built on
    /// the Verlet list).
    cand_spill_pos: Vec<u32>,
    /// Each candidate slot's slot in the Verlet list.
    cand_vslot: Vec<u32>,
    /// Every partner index of the Verlet list is below the grain count and 3 n + 2 fits an
    /// i32 (checked at its build).
    verlet_ok: bool,
    /// A bound on how far any grain but the exempt ones has moved since the candidates were
    /// built, and the speed limit it assumes (a grain faster than it rebuilds the
    /// candidates).
    travel: f64,
    vlim: f64,
    /// The grains exempt from the speed limit (ascending): the fastest at the candidates'
    /// build, all of whose Verlet pairs are candidates.
    exempt: Vec<u32>,
    /// The largest distance of a grain from its place at the neighbor build, at the
    /// candidates' build (`ref_gap + travel` bounds it for every grain but the exempt).
    ref_gap: f64,
    /// The buffer of the next candidates' build for their memory's hot part: the last
    /// build's old one (freed at a neighbor build, whose peak of memory it would raise).
    spare_hot: Vec<Hot>,
    blocks: Blocks,
    /// Per block, its first candidate slot and its first wall candidate, and one past the
    /// last block's (see `block_cuts`).
    cuts: Vec<(usize, usize)>,
    /// Per block, its recent cost in seconds (pairs, walls and its combine; a moving
    /// average, see `compute_forces`): the weights of the threads' runs. Empty after a
    /// neighbor build (the runs are then weighed by grains).
    block_cost: Vec<f64>,
    /// The pair phase's spill rows: per block, a row per spill entry (`force::pair::Acc`;
    /// its own grains' rows live in the scratch of the thread that runs it), and per spill
    /// entry the spilled contacts that began.
    acc: Vec<Acc>,
    spill_began: Vec<u32>,
    /// Contact memory per slot of the half list.
    pair_mem: PairMem,
    /// `Some((R, m))` when every grain has radius R and mass m (set at each build: the
    /// grains can only change through `particles_mut`, which forces a build).
    uniform: Option<(f64, f64)>,
    /// Every partner index of the list is below the grain count and 3 n + 2 fits an i32
    /// (checked at each build; the vector overlap test relies on it).
    simd_ok: bool,
    /// The first grain of each slot of the half list.
    owner: Vec<u32>,
    /// The force on the first grain of each touching pair, in slot order, from the last
    /// evaluation of a `run` (the diagnostics read it; steps inside a run do not write it).
    contact_f: Vec<V3>,
    /// Scratch: whether a contact of the grain began at this step.
    began: Vec<bool>,
    /// Per pair slot, whether it touched at the last evaluation (mirrors
    /// `ContactHist::touching`, one byte, so that the pairs that are apart, most of the
    /// list, are tested without reading their history).
    wall_cand: Vec<WallCand>,
    wall_hist: Vec<ContactHist>,
    wall_out: Vec<ContactOut>,
    step: u64,
    time: f64,
    needs_setup: bool,
    force_rebuild: bool,
    n_builds: u64,
    record_ended: bool,
    ended: Vec<EndedContact>,
    /// Contact memory captured (by id) before the grain arrays were handed out for
    /// modification, when the lists' indices may no longer match the arrays.
    pending: Option<(Vec<PairRecord>, Vec<WallRecord>)>,
    /// Horizontal plane whose downward crossings are counted (the aperture).
    flow_plane: Option<f64>,
    /// Downward crossings of the flow plane since the start.
    n_passed: u64,
    /// Whether the box's top reflects the grains that reach it moving up
    /// (`set_reflect_top`).
    reflect_top: bool,
    /// Of a split box: the crossings, and the sum of the grains' counters, when it was
    /// split (the total is the first plus what the owned grains' counters gained since);
    /// the owned grains' ids, sorted (the diagnostics keep the owned grains'); and whether
    /// the next `run` splits a whole state with valid lists (see `set_exchange`).
    passed_base: (u64, u64),
    owned_ids: Vec<u64>,
    resplit: bool,
    record_intervals: bool,
    intervals: Vec<CollisionInterval>,
    timings: Timings,
    /// Shared so that `run` can hold it while the step borrows the rest of `self`.
    pool: std::sync::Arc<rayon::ThreadPool>,
}

impl Simulation {
    pub fn new(
        particles: Particles,
        sbox: SimBox,
        law: LawParams,
        settings: Settings,
    ) -> Result<Self> {
        law.validate()?;
        settings.validate()?;
        let cutoff = 2.0 * particles.max_radius() + settings.skin;
        sbox.check_cutoff(cutoff)?;
        let pool = shared_pool(settings.threads)?;
        let n = particles.len();
        Ok(Self {
            p: particles,
            sbox,
            law,
            set: settings,
            tuning: Tuning::default(),
            walls: Vec::new(),
            next_wall_id: 0,
            motions: Vec::new(),
            wall_build_time: 0.0,
            x_ref: Vec::new(),
            verlet: HalfList::default(),
            travel: 0.0,
            vlim: 0.0,
            exempt: Vec::new(),
            ref_gap: f64::INFINITY,
            spare_hot: Vec::new(),
            cand_spill_pos: Vec::new(),
            cand_vslot: Vec::new(),
            verlet_ok: false,
            list: HalfList {
                start: vec![0; n + 1],
                nbr: Vec::new(),
            },
            blocks: Blocks::default(),
            cuts: Vec::new(),
            block_cost: Vec::new(),
            acc: Vec::new(),
            spill_began: Vec::new(),
            pair_mem: PairMem::default(),
            uniform: None,
            simd_ok: false,
            owner: Vec::new(),
            contact_f: Vec::new(),
            began: Vec::new(),
            wall_cand: Vec::new(),
            wall_hist: Vec::new(),
            wall_out: Vec::new(),
            step: 0,
            time: 0.0,
            needs_setup: true,
            force_rebuild: true,
            n_builds: 0,
            record_ended: false,
            ended: Vec::new(),
            pending: None,
            flow_plane: None,
            n_passed: 0,
            reflect_top: false,
            passed_base: (0, 0),
            owned_ids: Vec::new(),
            resplit: false,
            record_intervals: false,
            intervals: Vec::new(),
            timings: Timings {
                cpu_path: Kernels::preferred().path(),
                cpu_trial: [f64::NAN; 3],
                ..Timings::default()
            },
            kernels: Kernels::preferred(),
            trial: Trial::new(crate::cpu::candidates()),
            exchange: Box::new(SingleProcess),
            cell: 0.0,
            pool,
        })
    }

    // ---- accessors -------------------------------------------------------------------------

    pub fn particles(&self) -> &Particles {
        &self.p
    }

    /// Mutable access to the grains; the next `run` recomputes forces (setup) first.
    pub fn particles_mut(&mut self) -> &mut Particles {
        if self.pending.is_none() && self.pair_mem.len() == self.list.nbr.len() {
            // The caller may re-order or resize the arrays: keep the memory by id.
            self.pending = Some(self.records());
        }
        self.needs_setup = true;
        self.force_rebuild = true;
        &mut self.p
    }

    pub fn sim_box(&self) -> &SimBox {
        &self.sbox
    }

    pub fn law(&self) -> &LawParams {
        &self.law
    }

    pub fn settings(&self) -> &Settings {
        &self.set
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn n_builds(&self) -> u64 {
        self.n_builds
    }

    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    pub fn set_law(&mut self, law: LawParams) -> Result<()> {
        law.validate()?;
        self.law = law;
        // The contact memory follows the law: rolling histories only with rolling.
        self.pair_mem.size_roll(law.rolls());
        if !law.rolls() {
            for h in &mut self.wall_hist {
                h.roll = [0.0; 3];
            }
        }
        Ok(())
    }

    /// Whether the box's top reflects the grains that reach it moving up.
    pub fn reflect_top(&self) -> bool {
        self.reflect_top
    }

    /// Make the box's top reflect (or not) the grains that reach it moving up: their height
    /// is mirrored in the top and their vertical velocity reversed (`SimBox::reflect_top`),
    /// after each step's drift. Grains that fall out of the bottom of a box periodic in z
    /// still come back at the top; those thrown up through the top no longer come back at
    /// the bottom (in a hopper, outside the cone). Off by default.
    pub fn set_reflect_top(&mut self, on: bool) {
        self.reflect_top = on;
    }

    pub fn set_dt(&mut self, dt: f64) -> Result<()> {
        let s = Settings { dt, ..self.set };
        s.validate()?;
        self.set = s;
        Ok(())
    }

    pub fn set_gravity(&mut self, g: V3) -> Result<()> {
        let s = Settings {
            gravity: g,
            ..self.set
        };
        s.validate()?;
        self.set = s;
        Ok(())
    }

    /// The knobs for tests and tuning.
    pub fn tuning(&self) -> &Tuning {
        &self.tuning
    }

    /// Set the knobs for tests and tuning (see [`Tuning`]): results do not depend on them
    /// (`block_grains` and `sort_grains` only in the last bits, never with the thread count).
    /// A new candidate margin rebuilds the candidates at the next step, a new block size or
    /// grain order the lists.
    pub fn set_tuning(&mut self, tuning: Tuning) -> Result<()> {
        tuning.validate()?;
        let old = std::mem::replace(&mut self.tuning, tuning);
        if old.cpu_path != tuning.cpu_path {
            // A path given is run from now on; none given: the candidates are timed again.
            self.trial = match tuning.cpu_path {
                Some(_) => None,
                None => Trial::new(crate::cpu::candidates()),
            };
            let k = tuning.cpu_path.and_then(Kernels::new);
            self.set_kernels(k.unwrap_or_else(Kernels::preferred));
            self.timings.cpu_trial = [f64::NAN; 3];
        }
        if old.candidate_margin.to_bits() != tuning.candidate_margin.to_bits() {
            self.travel = f64::INFINITY;
        }
        if old.block_grains != tuning.block_grains || old.sort_grains != tuning.sort_grains {
            self.force_rebuild = true;
        }
        Ok(())
    }

    /// Change some of the knobs, as [`Simulation::set_tuning`]:
    /// `sim.tune(|t| t.min_grains_per_thread = 0)`.
    pub fn tune(&mut self, change: impl FnOnce(&mut Tuning)) -> Result<()> {
        let mut t = self.tuning;
        change(&mut t);
        self.set_tuning(t)
    }

    /// Record every contact that ends (for impulse statistics); drain with
    /// [`Simulation::take_ended`].
    pub fn set_record_ended(&mut self, on: bool) {
        self.record_ended = on;
    }

    /// Count grains crossing the plane z = `z` downwards (None: off). Each grain's count is
    /// `Particles::passes`; the total is [`Simulation::n_passed`].
    pub fn set_flow_plane(&mut self, z: Option<f64>) -> Result<()> {
        if let Some(z) = z {
            if !z.is_finite() {
                return Err(out_of_range("flow plane z", z, "must be finite"));
            }
        }
        self.flow_plane = z;
        Ok(())
    }

    pub fn flow_plane(&self) -> Option<f64> {
        self.flow_plane
    }

    /// Downward crossings of the flow plane since the start of the run.
    pub fn n_passed(&self) -> u64 {
        self.n_passed
    }

    /// Zero every grain's collision count and forget the last collision times (the start of
    /// a measurement window).
    pub fn reset_collision_counters(&mut self) {
        self.p.collisions.iter_mut().for_each(|c| *c = 0);
        self.p
            .last_collision
            .iter_mut()
            .for_each(|c| *c = crate::state::NO_STEP);
    }

    /// Record the time between successive collisions of each grain; drain with
    /// [`Simulation::take_intervals`].
    pub fn set_record_intervals(&mut self, on: bool) {
        self.record_intervals = on;
    }

    /// The collision intervals recorded since the last call, sorted by step, then grain id
    /// (of a split box, those of every process, on every process).
    pub fn take_intervals(&mut self) -> Vec<CollisionInterval> {
        let mut v = std::mem::take(&mut self.intervals);
        v.sort_unstable_by_key(|c| (c.step, c.id, c.steps));
        v
    }

    /// Time spent per phase of the step so far.
    pub fn timings(&self) -> Timings {
        self.timings
    }

    /// The contacts ended since the last call, sorted by their last step, then grain
    /// contacts before wall contacts, then ids (of a split box, those of every process, on
    /// every process).
    pub fn take_ended(&mut self) -> Vec<EndedContact> {
        let mut v = std::mem::take(&mut self.ended);
        let key = |e: &EndedContact| {
            let pos = e.position.map(f64::to_bits);
            let imp = e.impulse.to_bits();
            (
                e.end_step,
                e.is_wall,
                e.id,
                e.partner,
                e.start_step,
                imp,
                pos,
            )
        };
        v.sort_unstable_by_key(key);
        v
    }

    // ---- walls -----------------------------------------------------------------------------

    pub fn add_wall(&mut self, wall: Wall) -> Result<u64> {
        wall.validate()?;
        let id = self.next_wall_id;
        self.next_wall_id += 1;
        self.walls.push((id, wall));
        self.force_rebuild = true;
        Ok(id)
    }

    pub fn remove_wall(&mut self, id: u64) -> Result<()> {
        let k = self
            .walls
            .iter()
            .position(|w| w.0 == id)
            .ok_or(DemError::NoSuchWall(id as usize))?;
        self.walls.remove(k);
        self.motions.retain(|m| m.0 != id);
        // Drop that wall's candidates and re-index the rest, so that the lists stay valid
        // (for diagnostics and for the records taken at the next rebuild).
        let k = k as u32;
        let kept: Vec<usize> = (0..self.wall_cand.len())
            .filter(|&c| self.wall_cand[c].slot != k)
            .collect();
        self.wall_hist = kept.iter().map(|&c| self.wall_hist[c]).collect();
        self.wall_out = kept.iter().map(|&c| self.wall_out[c]).collect();
        self.wall_cand = kept
            .iter()
            .map(|&c| {
                let w = self.wall_cand[c];
                WallCand {
                    slot: if w.slot > k { w.slot - 1 } else { w.slot },
                    ..w
                }
            })
            .collect();
        self.cuts = block_cuts(&self.blocks, &self.list, &self.wall_cand);
        self.force_rebuild = true;
        Ok(())
    }

    /// The walls at their base position (where a moving one stands at a time:
    /// [`Simulation::walls_now`]).
    pub fn walls(&self) -> &[(u64, Wall)] {
        &self.walls
    }

    /// Make the wall `id` move (`Some`) or stop at its base position (`None`). The motion
    /// is a function of simulation time (see `motion`); the lists are rebuilt at the next
    /// step.
    pub fn set_wall_motion(&mut self, id: u64, motion: Option<WallMotion>) -> Result<()> {
        if !self.walls.iter().any(|w| w.0 == id) {
            return Err(DemError::NoSuchWall(id as usize));
        }
        if let Some(m) = &motion {
            m.validate()?;
        }
        self.motions.retain(|m| m.0 != id);
        if let Some(m) = motion {
            self.motions.push((id, m));
            self.motions.sort_by_key(|m| m.0);
        }
        self.force_rebuild = true;
        Ok(())
    }

    /// The motions of the walls that move, by wall id (ascending).
    pub fn wall_motions(&self) -> &[(u64, WallMotion)] {
        &self.motions
    }

    /// The walls where they stand at the current time, and their velocities.
    pub fn walls_now(&self) -> (Vec<(u64, Wall)>, Vec<V3>) {
        let (w, v) = motion::walls_at(&self.walls, &self.motions, self.time);
        let v = if v.is_empty() {
            vec![[0.0; 3]; w.len()]
        } else {
            v
        };
        (w.into_owned(), v)
    }

    /// The time of the positions a force evaluation sees: the step's end inside a step
    /// (`update`), the current time at setup (the same sum as the step's `time += dt`).
    fn force_time(&self, update: bool) -> f64 {
        if update {
            self.time + self.set.dt
        } else {
            self.time
        }
    }
}
