//! One simulation: the grains, the box, the walls, the law, and one timestep in a fixed order.
//!
//! Step (as LAMMPS' `run` with `fix nve/sphere`):
//! 1. half kick and drift ([`integrate::initial_integrate_step`], which also tests the skin and counts the flow plane);
//! 2. if a grain moved more than skin/2 since the last build (or walls changed): wrap into the
//!    periodic box, rebuild the Verlet half list and the wall candidates; then, and whenever
//!    a grain may have moved half the candidates' margin since, rebuild the contact
//!    candidates (`contact_list`), carrying histories over (by id at a neighbor build);
//! 3. forces (`pair_phase`): blocks of consecutive grains in parallel, each testing
//!    its grains' candidate pairs, evaluating the touching ones in vector batches, and adding each force
//!    to its grains and each reaction to its partner (or to the block's spill buffer when the
//!    partner lies beyond the block), then its grains' wall contacts (`wall_phase`); then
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

use crate::contact::{ContactHist, ContactOut, LawParams};
use crate::contact_list;
use crate::error::{out_of_range, DemError, Result};
use crate::history::{PairRecord, WallRecord, WallStore};
use crate::integrate;
use crate::integrate::DriftReport;
use crate::neighbor::{build_half_list, cell_order, HalfList};
use crate::pair_phase::{self, Acc, Blocks, Hot, PairMem, Spill};
use crate::shared::Shared;
use crate::space::SimBox;
use crate::state::Particles;
use crate::team::{lock, take};
use crate::vec3::{add, dot, is_finite, scale, sub, V3};
use crate::wall_phase;
use crate::walls::Wall;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};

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

/// A contact that begins (or exists at setup) while approaching must last at least this many
/// steps at its impact speed (undamped Hertz contact time), else the run stops: with fewer,
/// velocity Verlet cannot resolve the collision and grains are thrown apart.
pub const MIN_STEPS_PER_CONTACT: f64 = 10.0;

/// Steps of `dt` that an undamped Hertz collision at normal approach speed `v` lasts.
#[inline]
fn steps_per_contact(law: &LawParams, reff: f64, meff: f64, v: f64, dt: f64) -> f64 {
    let k = law.kn * reff.sqrt();
    let dmax = (5.0 * meff * v * v / (4.0 * k)).powf(0.4);
    2.9432 * dmax / v / dt
}

/// Default of [`Simulation::set_min_grains_per_thread`].
const MIN_GRAINS_PER_THREAD: usize = 4000;

/// Grains per work block of the pair phase. Larger blocks spill fewer reactions across
/// blocks, smaller ones keep a block's sums in a faster cache and balance threads better:
/// on the shared 40000-grain hopper 3072 measured about 3 % faster on 1 thread than 2048 and
/// 4096, and no slower on 2. (The default of `set_block_grains`: blocks are about this size,
/// an even number of equal ones, the last two split into quarters.)
const BLOCK: usize = 3072;

/// The speed limit of the candidates over the fastest grain not exempt from it: room for
/// grains to speed up before one breaks it (which rebuilds the candidates at once). On the
/// flowing hopper 1.5 rebuilt least often (1.25: twice as often, grains near the orifice
/// breaking the limit; 2: a fifth more often, by the travel bound).
const SPEED_HEADROOM: f64 = 1.5;

/// Numerical settings of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    pub dt: f64,
    /// Verlet skin, added to R_i + R_j for the neighbor cutoff.
    pub skin: f64,
    pub gravity: V3,
    /// Largest overlap allowed, as a fraction of the smaller diameter, before the run stops
    /// as unstable.
    pub max_overlap: f64,
    /// Worker threads (0: all cores).
    pub threads: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            dt: 1e-4,
            skin: 0.2,
            gravity: [0.0, 0.0, -1.0],
            max_overlap: 0.25,
            threads: 0,
        }
    }
}

impl Settings {
    pub fn validate(&self) -> Result<()> {
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(out_of_range("dt", self.dt, "must be finite and > 0"));
        }
        if !(self.skin.is_finite() && self.skin > 0.0) {
            return Err(out_of_range("skin", self.skin, "must be finite and > 0"));
        }
        if !is_finite(self.gravity) {
            return Err(out_of_range(
                "gravity",
                format!("{:?}", self.gravity),
                "must be finite",
            ));
        }
        if !(self.max_overlap > 0.0 && self.max_overlap <= 1.0) {
            return Err(out_of_range(
                "max_overlap",
                self.max_overlap,
                "must be in (0, 1]",
            ));
        }
        Ok(())
    }
}

/// A grain-grain contact that ended, with what it accumulated over its lifetime.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndedContact {
    pub id: u64,
    /// The other grain's id, or the wall id for a wall contact.
    pub partner: u64,
    pub is_wall: bool,
    /// Time integral of the normal force over the contact's lifetime.
    pub impulse: f64,
    pub start_step: u64,
    pub end_step: u64,
    /// Where it ended: the midpoint of the two centres (grain centre for a wall).
    pub position: V3,
}

/// The time between two successive collisions of one grain (for P(tau_c)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionInterval {
    pub id: u64,
    /// Steps from the start of the grain's previous collision to the start of this one.
    pub steps: u64,
    /// Step at which this collision began.
    pub step: u64,
}

/// Wall-clock seconds spent in each part of the step since the simulation was made (as
/// LAMMPS' timing breakdown): for profiling; never affects results.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub integrate: f64,
    pub neighbor: f64,
    /// The pair blocks (the force phase less the walls' own time: the two run concurrently).
    pub pairs: f64,
    /// The combine: spills, gravity, wall contacts added to the grains, collision counters.
    pub gather: f64,
    /// Evaluating the wall contacts (their own time, concurrent with the pairs).
    pub walls: f64,
    /// Thread-seconds idle in the force phase (its wall time times the threads, less the
    /// time its jobs ran): the threads' imbalance, a part of the three times above. Zero on
    /// one thread.
    pub force_idle: f64,
    pub steps: u64,
    pub builds: u64,
    /// Rebuilds of the contact candidates between neighbor builds (see `contact_list`).
    pub candidate_builds: u64,
}

/// A live grain-grain contact, as applied in the last force evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairContact {
    pub id_i: u64,
    pub id_j: u64,
    /// Unit normal from j to i.
    pub normal: V3,
    pub overlap: f64,
    /// Normal force on i along `normal` (positive repulsive).
    pub fnorm: f64,
    /// Tangential force on i.
    pub ft: V3,
    /// Contact midpoint.
    pub position: V3,
}

/// A live grain-wall contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallContact {
    pub id: u64,
    pub wall: u64,
    pub facet: u32,
    pub overlap: f64,
    pub fnorm: f64,
    /// Total force on the grain.
    pub f: V3,
}

/// `repr(C)`: the AVX-512 wall path gathers the three fields as u32 at offsets 0, 1, 2.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WallCand {
    pub grain: u32,
    pub slot: u32,
    pub facet: u32,
}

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
    pub law: LawParams,
    /// dt, skin, gravity and max_overlap are restored; the thread count is not (results do
    /// not depend on it).
    pub settings: Settings,
    pub flow_plane: Option<f64>,
    pub n_passed: u64,
    pub needs_setup: bool,
    pub force_rebuild: bool,
}

#[derive(Default)]
pub(crate) struct PhaseReport {
    pub(crate) worst: Option<(f64, usize, String)>,
    pub(crate) ended: Vec<EndedContact>,
}

impl PhaseReport {
    pub(crate) fn note(&mut self, ratio: f64, grain: usize, what: impl FnOnce() -> String) {
        if self.worst.as_ref().is_none_or(|w| ratio > w.0) {
            self.worst = Some((ratio, grain, what()));
        }
    }

    /// A contact that begins (or exists at setup) approaching at normal speed `v_in` must
    /// last at least [`MIN_STEPS_PER_CONTACT`] steps; note it as fatal otherwise. `partner`
    /// names what grain `grain` collides with. (An overflowing law gives 0 or NaN steps here:
    /// its non-finite force is reported later instead.)
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn note_impact(
        &mut self,
        law: &LawParams,
        reff: f64,
        meff: f64,
        v_in: f64,
        dt: f64,
        grain: usize,
        partner: impl FnOnce() -> String,
    ) {
        if v_in > 0.0 {
            let steps = steps_per_contact(law, reff, meff, v_in, dt);
            if steps > 0.0 && steps < MIN_STEPS_PER_CONTACT {
                self.note(f64::INFINITY, grain, || {
                    format!(
                        "its collision with {} at {v_in:.3} sqrt(g d) lasts only {steps:.2} steps \
                         (at least {MIN_STEPS_PER_CONTACT} are needed; dt <= {:.3e} would give 30)",
                        partner(),
                        steps * dt / 30.0
                    )
                });
            }
        }
    }

    pub(crate) fn merge(mut self, other: PhaseReport) -> Self {
        if let Some((r, g, w)) = other.worst {
            if self.worst.as_ref().is_none_or(|s| r > s.0) {
                self.worst = Some((r, g, w));
            }
        }
        self.ended.extend(other.ended);
        self
    }
}

/// The next step's drift as the force phase runs it (see `Simulation::compute_forces`):
/// its checks, and once run, what it saw.
#[derive(Debug, Clone, Copy)]
struct NextDrift {
    /// Test every grain's displacement from its place at the neighbor build.
    test_all: bool,
    trigger: f64,
    vlim_sq: f64,
    plane: Option<f64>,
    report: DriftReport,
    /// Of the exempt grains, as the drift left them, if the combines tested them: how many
    /// are above the speed limit, and whether one moved farther than `trigger` allows.
    exempt: Option<(u64, bool)>,
}

impl NextDrift {
    /// The drift's checks, `x_ref` the places at the neighbor build.
    fn checks<'a>(&self, x_ref: &'a [V3]) -> integrate::DriftChecks<'a> {
        integrate::DriftChecks {
            x_ref: self.test_all.then_some(x_ref),
            trigger: self.trigger,
            vlim_sq: self.vlim_sq,
            plane: self.plane,
        }
    }
}

pub struct Simulation {
    p: Particles,
    sbox: SimBox,
    law: LawParams,
    set: Settings,
    walls: Vec<(u64, Wall)>,
    next_wall_id: u64,
    x_ref: Vec<V3>,
    /// The Verlet list (pairs within the skin at `x_ref`), rebuilt when a grain has moved
    /// half the skin.
    verlet: HalfList,
    /// The contact candidates (see `contact_list`): the pairs of `verlet` within a thin
    /// margin at their build. Everything per pair below is indexed by this list's slots.
    list: HalfList,
    /// Each candidate slot's entry in its block's spill (see `pair_phase::Blocks`, built on
    /// the Verlet list).
    cand_spill_pos: Vec<u32>,
    /// Each candidate slot's slot in the Verlet list.
    cand_vslot: Vec<u32>,
    /// Every partner index of the Verlet list is below the grain count and 3 n + 2 fits an
    /// i32 (checked at its build).
    verlet_ok: bool,
    /// The candidates' margin as a fraction of the skin.
    margin_of_skin: f64,
    /// Combine blocks inside their jobs where possible (a switch for tests: results are the
    /// same either way).
    fuse_combine: bool,
    /// Grains per work block, about (see `set_block_grains`).
    block_grains: usize,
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
    /// The pair phase's spill rows: per block, a row per spill entry (`pair_phase::Acc`;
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
    /// Use the vector overlap test where the CPU has it (a switch for tests; results are
    /// the same either way).
    vector_overlap: bool,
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
    /// Re-order grains in memory by cell at every neighbor build (locality).
    sort_grains: bool,
    /// Contact memory captured (by id) before the grain arrays were handed out for
    /// modification, when the lists' indices may no longer match the arrays.
    pending: Option<(Vec<PairRecord>, Vec<WallRecord>)>,
    /// Horizontal plane whose downward crossings are counted (the aperture).
    flow_plane: Option<f64>,
    /// Downward crossings of the flow plane since the start.
    n_passed: u64,
    record_intervals: bool,
    intervals: Vec<CollisionInterval>,
    timings: Timings,
    /// Below this many grains per thread, `run` uses one thread.
    min_grains_per_thread: usize,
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
        for a in 0..3 {
            if sbox.periodic[a] && sbox.length(a) < 2.0 * cutoff {
                return Err(DemError::BoxTooSmall {
                    axis: a,
                    length: sbox.length(a),
                    cutoff,
                });
            }
        }
        let pool = shared_pool(settings.threads)?;
        let n = particles.len();
        Ok(Self {
            p: particles,
            sbox,
            law,
            set: settings,
            walls: Vec::new(),
            next_wall_id: 0,
            x_ref: Vec::new(),
            verlet: HalfList::default(),
            travel: 0.0,
            vlim: 0.0,
            exempt: Vec::new(),
            ref_gap: f64::INFINITY,
            spare_hot: Vec::new(),
            cand_spill_pos: Vec::new(),
            cand_vslot: Vec::new(),
            margin_of_skin: contact_list::MARGIN_OF_SKIN,
            fuse_combine: true,
            block_grains: BLOCK,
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
            vector_overlap: true,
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
            sort_grains: true,
            pending: None,
            flow_plane: None,
            n_passed: 0,
            record_intervals: false,
            intervals: Vec::new(),
            timings: Timings::default(),
            min_grains_per_thread: MIN_GRAINS_PER_THREAD,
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
        Ok(())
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

    /// Record every contact that ends (for impulse statistics); drain with
    /// [`Simulation::take_ended`].
    pub fn set_record_ended(&mut self, on: bool) {
        self.record_ended = on;
    }

    /// Whether the pair phase may use the AVX-512 overlap test (default on; where the CPU
    /// lacks AVX-512 the scalar test runs anyway). Results are bitwise the same either way;
    /// the switch exists so that tests can check that.
    pub fn set_vector_overlap(&mut self, on: bool) {
        self.vector_overlap = on;
    }

    /// The margin of the contact candidates (the pairs the force pass tests, rebuilt from the
    /// Verlet list as grains move) as a fraction of the skin, in (0, 1]; the default is
    /// `contact_list::MARGIN_OF_SKIN`. Results do not depend on it, only the time taken: a
    /// switch for tests and benchmarks. The next step rebuilds the candidates.
    pub fn set_candidate_margin(&mut self, fraction: f64) -> Result<()> {
        if !(fraction > 0.0 && fraction <= 1.0) {
            return Err(out_of_range(
                "candidate_margin",
                fraction,
                "a fraction of the skin in (0, 1]",
            ));
        }
        self.margin_of_skin = fraction;
        self.travel = f64::INFINITY;
        Ok(())
    }

    /// About how many grains make a work block of the pair phase (default 3072; the grains
    /// are split into an even number of equal blocks, the last two of them into quarters:
    /// see `pair_phase::Blocks::build`). Sums over a grain's contacts are
    /// ordered by block, so results depend on it in the last bits, never on the thread
    /// count: a switch for tests (many small blocks exercise the schedule) and tuning. The
    /// next step rebuilds the lists.
    pub fn set_block_grains(&mut self, grains: usize) -> Result<()> {
        if grains == 0 {
            return Err(out_of_range(
                "block_grains",
                grains as f64,
                "a whole number of grains, at least 1",
            ));
        }
        self.block_grains = grains;
        self.force_rebuild = true;
        Ok(())
    }

    /// Whether a block's combine (spills, gravity, walls) runs inside the pair phase's jobs,
    /// as soon as the block and the earlier blocks it depends on are done (the default), or
    /// always in a pass after every block. Results are the same either way: a switch for
    /// tests.
    pub fn set_fused_combine(&mut self, on: bool) {
        self.fuse_combine = on;
    }

    /// Whether grains are re-ordered in memory by cell at each neighbor build (default on;
    /// results are deterministic either way, but differ in the last bits between the two).
    pub fn set_sort_grains(&mut self, on: bool) {
        self.sort_grains = on;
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

    pub fn take_intervals(&mut self) -> Vec<CollisionInterval> {
        std::mem::take(&mut self.intervals)
    }

    /// Below `n` grains per thread, `run` uses a single thread (default 4000): for small
    /// systems the fork-join overhead of each parallel phase outweighs the work. Results do
    /// not depend on it; 0 always uses every thread (as the determinism tests do).
    pub fn set_min_grains_per_thread(&mut self, n: usize) {
        self.min_grains_per_thread = n;
    }

    /// Time spent per phase of the step so far.
    pub fn timings(&self) -> Timings {
        self.timings
    }

    pub fn take_ended(&mut self) -> Vec<EndedContact> {
        std::mem::take(&mut self.ended)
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

    pub fn walls(&self) -> &[(u64, Wall)] {
        &self.walls
    }

    // ---- running ---------------------------------------------------------------------------

    /// Advance `nsteps` timesteps.
    pub fn run(&mut self, nsteps: u64) -> Result<()> {
        // Small systems run on one thread: below a few thousand grains per thread the
        // fork-join overhead of each parallel phase outweighs the work. Results are the same
        // either way (the step is deterministic whatever the thread count).
        let pool = if self.p.len() < self.min_grains_per_thread * self.pool.current_num_threads() {
            shared_pool(1)?
        } else {
            std::sync::Arc::clone(&self.pool)
        };
        // The pool's other threads wait for each step's parallel sections spinning (see
        // `team::with_crew`).
        pool.install(|| crate::team::with_crew(|| self.run_steps(nsteps)))
    }

    /// `run`'s steps, on the pool's threads.
    fn run_steps(&mut self, nsteps: u64) -> Result<()> {
        if self.needs_setup {
            self.setup()?;
        }
        // Every step but the last runs the next one's drift in its force phase.
        let mut drifted = None;
        for k in 0..nsteps {
            let last = k + 1 == nsteps;
            // A failed step returns before its closing kick: the state on error is
            // mid-step (as documented), some blocks' grains drifted a step further.
            drifted = self.step_once(last, k > 0, !last, drifted)?;
        }
        Ok(())
    }

    /// Forces at the current state without advancing history (LAMMPS' setup).
    fn setup(&mut self) -> Result<()> {
        self.rebuild(true, true)?;
        self.compute_forces(false, true, None)?;
        self.needs_setup = false;
        Ok(())
    }

    /// One step; `keep` keeps each contact's force for the diagnostics (the last step of a
    /// `run`).
    /// `owed`: the previous step's closing half kick is still to be applied (it is fused
    /// into this step's drift); `defer`: leave this step's closing half kick to the next
    /// step (every step of a `run` but its last, so that between runs the state is whole):
    /// the force phase then runs the next step's drift, returned for it as `drifted`.
    fn step_once(
        &mut self,
        keep: bool,
        owed: bool,
        defer: bool,
        drifted: Option<NextDrift>,
    ) -> Result<Option<NextDrift>> {
        let dt = self.set.dt;
        let t0 = std::time::Instant::now();
        let trigger = 0.25 * self.set.skin * self.set.skin;
        let (drift, test_all, exempt) = match drifted {
            Some(d) => (d.report, d.test_all, d.exempt),
            None => {
                let nd = self.next_drift(trigger);
                let checks = nd.checks(&self.x_ref);
                let drift =
                    integrate::initial_integrate_step(&mut self.p, dt, checks, owed, self.uniform);
                (drift, nd.test_all, None)
            }
        };
        self.n_passed += drift.crossings;
        // Unless a grain broke the speed limit, none has moved farther than the limit times
        // the time since the candidates were built.
        self.travel += self.vlim * dt;
        // The drift counted every grain above the limit; the exempt ones may be. (The
        // exempt grains' tests, run by the combines after their drift where they could be:
        // there their grains were in cache, here the other threads would wait.)
        let exempt = exempt.unwrap_or_else(|| self.exempt_tests(trigger));
        let fast = drift.fast > 0 && drift.fast > exempt.0;
        let moved = if test_all {
            drift.moved
        } else if fast {
            self.any_moved(trigger)
        } else {
            exempt.1
        };
        let rebuild = self.force_rebuild || moved;
        let t1 = std::time::Instant::now();
        if rebuild {
            self.rebuild(true, false)?;
            self.timings.builds += 1;
        } else if fast || self.travel > 0.49 * self.margin() {
            // (0.49, not 0.5, for the rounding of the sums above.)
            self.rebuild_candidates();
            self.timings.candidate_builds += 1;
        }
        let t2 = std::time::Instant::now();
        let next = defer.then(|| self.next_drift(trigger));
        let drifted = self.compute_forces(true, keep, next)?;
        let t3 = std::time::Instant::now();
        if !defer {
            integrate::final_integrate(&mut self.p, dt);
        }
        self.step += 1;
        self.time += dt;
        let t4 = std::time::Instant::now();
        let tm = &mut self.timings;
        tm.integrate += (t1 - t0).as_secs_f64() + (t4 - t3).as_secs_f64();
        tm.neighbor += (t2 - t1).as_secs_f64();
        tm.steps += 1;
        Ok(drifted)
    }

    /// The checks of the next drift, as the state stands.
    ///
    /// Unless a grain breaks the speed limit in the drift, every grain but the exempt ones
    /// stays within `ref_gap + travel` of its place at the neighbor build. While that is
    /// well inside half the skin the drift need not read the reference positions: the
    /// exempt grains are tested after it (all grains, if one broke the limit).
    fn next_drift(&self, trigger: f64) -> NextDrift {
        let bound = self.ref_gap + self.travel + self.vlim * self.set.dt;
        NextDrift {
            test_all: self.force_rebuild || bound.is_nan() || bound >= 0.49 * self.set.skin,
            trigger,
            vlim_sq: self.vlim * self.vlim,
            plane: self.flow_plane,
            report: DriftReport::default(),
            exempt: None,
        }
    }

    /// The live contact memory as id-keyed records.
    fn records(&self) -> (Vec<PairRecord>, Vec<WallRecord>) {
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
        let touching: Vec<u32> = (0..mem.len() as u32)
            .into_par_iter()
            .filter(|&slot| mem.touch[slot as usize])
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
            if h.touching {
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
    fn rebuild(&mut self, wrap: bool, setup: bool) -> Result<()> {
        // (Before the records: they are at the peak of a rebuild's memory.)
        self.spare_hot = Vec::new();
        let (pairs, walls) = if let Some(pending) = self.pending.take() {
            pending
        } else if self.pair_mem.len() == self.list.nbr.len() {
            self.records()
        } else {
            (Vec::new(), Vec::new())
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
        if self.sort_grains {
            // Cell order (z slowest): a grain's list partners then lie a few hundred
            // indices above it, so the pair phase reads them from cache, and spills are
            // short. Contact memory is carried by id, so it survives the re-ordering.
            let perm = cell_order(&self.sbox, &self.p.x, &self.p.radius, self.set.skin);
            if perm.iter().enumerate().any(|(k, &q)| k != q) {
                self.p.permute(&perm);
            }
        }
        self.x_ref.clear();
        self.x_ref.extend_from_slice(&self.p.x);
        self.build_from_ref(pairs, WallStore::new(walls));
        Ok(())
    }

    /// The margin of the contact candidates.
    fn margin(&self) -> f64 {
        self.margin_of_skin * self.set.skin
    }

    /// Rebuild the contact candidates from the Verlet list at the current positions,
    /// carrying their memory.
    fn rebuild_candidates(&mut self) {
        // Of the old candidates only their memory and Verlet slots are read: the rest are
        // the new ones' buffers (not held beside them: no higher peak of memory).
        let spare = contact_list::Spare {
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
        let c = self.build_candidates(Some((vslot, &mem)), &exempt, spare);
        // The old memory's hot part is the next build's buffer (this build held both).
        self.spare_hot = mem.hot;
        self.pair_mem = c.mem;
        self.cand_vslot = c.vslot;
        self.take_candidates(c.list, c.owner, c.spill_pos);
        self.cuts = block_cuts(&self.blocks, &self.list, &self.wall_cand);
    }

    /// The contact candidates of the Verlet list at the current positions, carrying the
    /// memory of `old` (the previous candidates' Verlet slots and memory) if given.
    fn build_candidates(
        &self,
        old: Option<(Vec<u32>, &PairMem)>,
        exempt: &[bool],
        spare: contact_list::Spare,
    ) -> contact_list::Candidates {
        contact_list::build(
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
    fn take_candidates(&mut self, list: HalfList, owner: Vec<u32>, spill_pos: Vec<u32>) {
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
    fn set_speed_limit(&mut self) -> Vec<bool> {
        let speed_sq: Vec<f64> = self.p.v.par_iter().map(|v| dot(*v, *v)).collect();
        let n = speed_sq.len();
        // The speed (squared) of the fastest grain that is not exempt. (`total_cmp` orders
        // NaN above every number: a NaN limit means more than a percent of NaN speeds.)
        let cut_sq = largest(&speed_sq, 1 + n / contact_list::EXEMPT_PER).unwrap_or(0.0);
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
    fn any_moved(&self, trigger: f64) -> bool {
        let (x, x_ref) = (&self.p.x, &self.x_ref);
        if x_ref.len() != x.len() {
            return true;
        }
        let far = |g: usize| integrate::displaced_sq(&x[g], &x_ref[g]) > trigger;
        (0..x.len()).into_par_iter().with_min_len(4096).any(far)
    }

    /// The exempt grains' tests ([`exempt_tests`]) on all grains as they stand; with no
    /// places of a neighbor build to test against, a grain counts as moved.
    fn exempt_tests(&self, trigger: f64) -> (u64, bool) {
        let x = &self.p.x;
        let unref = self.x_ref.len() != x.len();
        let x_ref = if unref { x } else { &self.x_ref };
        let vlim_sq = self.vlim * self.vlim;
        let (fast, moved) = exempt_tests(&self.exempt, 0, x, &self.p.v, x_ref, trigger, vlim_sq);
        (fast, moved || unref)
    }

    /// Build the lists (the Verlet list from `x_ref`, the candidates from the current
    /// positions) and attach the given memory.
    fn build_from_ref(&mut self, pairs: Vec<PairRecord>, walls: WallStore) {
        let n = self.p.len();
        self.verlet = build_half_list(&self.sbox, &self.x_ref, &self.p.radius, self.set.skin);
        // Blocks and spills are the Verlet list's: a candidate's spill entry is its Verlet
        // slot's, so they need no rebuild with the candidates.
        self.blocks = Blocks::build(&self.verlet, n, self.block_grains);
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
        let c = self.build_candidates(None, &exempt, contact_list::Spare::default());
        drop(exempt);
        self.cand_vslot = c.vslot;
        let c_mem = c.mem;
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
        self.pair_mem = attach_pairs(&self.list, &self.p.id, pairs, c_mem);
        let id = &self.p.id;

        // Wall candidates: grains within R + skin of a facet, sorted by grain then wall.
        let walls_ref = &self.walls;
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

    /// All forces and torques at the current positions and velocities.
    /// With `next`, each block's grains also take the next step's drift (the closing half
    /// kick of this step, the opening one of the next, the drift, with these checks) as
    /// soon as their forces are complete, while they are in cache; the drift's report is
    /// returned.
    fn compute_forces(
        &mut self,
        update: bool,
        keep: bool,
        next: Option<NextDrift>,
    ) -> Result<Option<NextDrift>> {
        let dt = self.set.dt;
        let t_start = std::time::Instant::now();
        // The forces of a step belong to the step being completed; setup's to the current one.
        let step = if update { self.step + 1 } else { self.step };
        let record = self.record_ended && update;
        let sbox = &self.sbox;
        let law = &self.law;
        let list = &self.list;
        let max_overlap = self.set.max_overlap;
        let Particles {
            id,
            x,
            v,
            omega,
            radius,
            mass,
            force,
            torque,
            collisions,
            last_collision,
            passes,
            ..
        } = &mut self.p;
        let (id, radius, mass) = (&*id, &*radius, &*mass);
        let n_x = x.len();
        // (Written only by the combines, block by block: see `shared`.)
        // SAFETY: a block's grains are written only by its combine's drift, which runs
        // after every job that reads them has finished (its own and its sources', counted
        // down in `Schedule::remaining`, or all jobs when combines are not fused); the
        // reads after the phase come after every combine.
        let (x, v, omega) = unsafe {
            (
                Shared::from_mut(x),
                Shared::from_mut(v),
                Shared::from_mut(omega),
            )
        };
        let drift_next = next.map(|nd| {
            integrate::drift_constants(dt, &nd.checks(&self.x_ref), true, self.uniform, n_x)
        });

        // Pair phase (see `pair_phase`): blocks of grains in parallel, each writing only its
        // own grains and its spill buffer.
        let n_grains = self.list.start.len().saturating_sub(1);
        self.began.resize(x.len(), false);
        let ctx = pair_phase::Ctx {
            sbox,
            law,
            list,
            owner: &self.owner,
            id,
            x,
            v,
            omega,
            radius,
            mass,
            uniform: self.uniform,
            dt,
            step,
            update,
            record,
            keep,
            max_overlap,
            simd_ok: self.vector_overlap
                && self.simd_ok
                && n_x == n_grains
                && radius.len() == n_grains
                && self.owner.len() == list.nbr.len(),
        };
        // Each block's job: its pairs (see `pair_phase`), then its grains' wall contacts;
        // then the combines (spills, gravity, walls) of the blocks it was the last to wait
        // for: usually its own, while its grains are still in cache (see `run_block_job`).
        // The combine's arithmetic is the same wherever it runs, so results do not depend on
        // which blocks are combined where, nor on the thread count.
        let nb = self.blocks.range.len();
        let cand = &self.wall_cand;
        let mut jobs = Vec::with_capacity(nb);
        {
            let mut h_rest: &mut [Hot] = &mut self.pair_mem.hot;
            let mut st_rest: &mut [u64] = &mut self.pair_mem.start;
            let mut p_rest: &mut [bool] = &mut self.pair_mem.touch;
            let mut f_rest: &mut [V3] = force;
            let mut t_rest: &mut [V3] = torque;
            let mut c_rest: &mut [u32] = collisions;
            let mut b_rest: &mut [bool] = &mut self.began;
            let mut l_rest: &mut [u64] = last_collision;
            let mut ps_rest: &mut [u32] = passes;
            let mut wh_rest: &mut [ContactHist] = &mut self.wall_hist;
            let mut wo_rest: &mut [ContactOut] = &mut self.wall_out;
            let mut a_rest: &mut [Acc] = &mut self.acc;
            let mut sb_rest: &mut [u32] = &mut self.spill_began;
            // (Found afresh if the lists changed since their build: every build keeps them.)
            let fresh;
            let cuts = if self.cuts.len() == nb + 1 && self.cuts[nb] == (list.nbr.len(), cand.len())
            {
                &self.cuts
            } else {
                fresh = block_cuts(&self.blocks, list, cand);
                &fresh
            };
            for (bi, &(g0, g1)) in self.blocks.range.iter().enumerate() {
                let ((s0, c0), (s1, c1)) = (cuts[bi], cuts[bi + 1]);
                let len = s1 - s0;
                let (hot, hr) = std::mem::take(&mut h_rest).split_at_mut(len);
                let (start, str_) = std::mem::take(&mut st_rest).split_at_mut(len);
                let (touch, ptr) = std::mem::take(&mut p_rest).split_at_mut(len);
                let (f, fr) = std::mem::take(&mut f_rest).split_at_mut(g1 - g0);
                let (t, tr) = std::mem::take(&mut t_rest).split_at_mut(g1 - g0);
                let (coll, cr) = std::mem::take(&mut c_rest).split_at_mut(g1 - g0);
                let (began, br) = std::mem::take(&mut b_rest).split_at_mut(g1 - g0);
                let (last, lr) = std::mem::take(&mut l_rest).split_at_mut(g1 - g0);
                let (pass, psr) = std::mem::take(&mut ps_rest).split_at_mut(g1 - g0);
                let (wh, whr) = std::mem::take(&mut wh_rest).split_at_mut(c1 - c0);
                let (wo, wor) = std::mem::take(&mut wo_rest).split_at_mut(c1 - c0);
                (
                    h_rest, st_rest, p_rest, f_rest, t_rest, c_rest, b_rest, l_rest, ps_rest,
                    wh_rest, wo_rest,
                ) = (hr, str_, ptr, fr, tr, cr, br, lr, psr, whr, wor);
                let ns = self.blocks.spill_start[bi + 1] - self.blocks.spill_start[bi];
                let (acc, ar) = std::mem::take(&mut a_rest).split_at_mut(ns);
                let (spill_began, sbr) = std::mem::take(&mut sb_rest).split_at_mut(ns);
                (a_rest, sb_rest) = (ar, sbr);
                let spill_pos = &self.cand_spill_pos[s0..s1];
                jobs.push(BlockJob {
                    bi,
                    hot,
                    start,
                    touch,
                    acc,
                    spill_began,
                    spill_pos,
                    wall_hist: wh,
                    out: GrainsOut {
                        f,
                        t,
                        coll,
                        began,
                        last,
                        pass,
                        cand: &cand[c0..c1],
                        wall_out: wo,
                    },
                });
            }
        }
        let published: Vec<OnceLock<Spill>> = (0..nb).map(|_| OnceLock::new()).collect();
        let comb = Combine {
            blocks: &self.blocks,
            id,
            mass,
            radius,
            g: self.set.gravity,
            step,
            want_intervals: self.record_intervals && update,
            fuse: self.fuse_combine,
            drift: drift_next.map(|(k, x_ref, _)| BlockDrift {
                k,
                x,
                v,
                omega,
                x_ref,
                exempt: next
                    .filter(|_| self.x_ref.len() == n_x)
                    .map(|nd| (&self.exempt[..], &self.x_ref[..], nd.trigger, nd.vlim_sq)),
            }),
        };
        let walls = &self.walls;
        // The walls' facet constants, once per evaluation (a few values per wall).
        let table = &wall_phase::FacetTable::new(walls);
        let sched = Schedule::new(&self.blocks);
        // Each thread takes its own run of jobs in block order, then others' (see `team`);
        // the runs are weighed by the blocks' recent costs (by grains until there are
        // some): each thread's about an equal share of the time.
        let ranges = &self.blocks.range;
        let cost = (self.block_cost.len() == nb).then_some(&self.block_cost);
        let weight = |k: usize| match cost {
            Some(c) => (c[k] * 1e9) as usize,
            None => ranges[k].1 - ranges[k].0,
        };
        let results: Vec<BlockResult> =
            crate::team::run_in_turn(jobs, weight, self.blocks.tail, |j| {
                // One scratch per worker thread for the life of the thread: made per job
                // batch, its allocation and zeroing were measurable, and on 2 threads they
                // contended in the allocator.
                SCRATCH.with(|sc| {
                    run_block_job(
                        &ctx,
                        &comb,
                        &sched,
                        walls,
                        table,
                        &published,
                        &mut sc.borrow_mut(),
                        j,
                    )
                })
            });
        let t_pairs = std::time::Instant::now();
        // Unfused, every block is combined now, all spills published.
        if !comb.fuse {
            (0..nb).into_par_iter().with_max_len(1).for_each(|k| {
                let mut p = take(&sched.pending[k]).expect("every job stored its outputs");
                sched.combine(&comb, &published, k, &mut p.acc, p.out);
            });
        }
        let t_combine = std::time::Instant::now();
        let mut report = PhaseReport::default();
        let mut wall_report = PhaseReport::default();
        if keep {
            self.contact_f.clear();
        }
        let (mut wall_secs, mut fused_secs, mut busy_secs) = (0.0, 0.0, 0.0);
        let mut nonfinite = None;
        let mut found = Vec::new();
        let mut costs = Vec::with_capacity(nb);
        for r in results {
            costs.push(r.own_secs);
            report = report.merge(r.pairs);
            wall_report = wall_report.merge(r.walls);
            if keep {
                self.contact_f.extend_from_slice(&r.kept);
            }
            wall_secs += r.wall_secs;
            busy_secs += r.busy_secs;
        }
        let unref = drift_next.is_some_and(|d| d.2);
        let tested = comb.drift.as_ref().is_some_and(|d| d.exempt.is_some());
        let mut drift = next.map(|nd| NextDrift {
            report: DriftReport {
                moved: unref,
                ..DriftReport::default()
            },
            exempt: tested.then_some((0, false)),
            ..nd
        });
        let mut drift_secs = 0.0;
        for (k, c) in sched.combined.into_iter().enumerate() {
            // In block order, as the blocks' grains: the first bad grain is the one reported.
            let (f, bad, secs, d) = c
                .into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every block was combined");
            if comb.fuse {
                fused_secs += secs;
            }
            costs[k] += secs;
            found.extend(f);
            nonfinite = nonfinite.or(bad);
            if let (Some(nd), Some(d)) = (drift.as_mut(), d) {
                let r = &mut nd.report;
                r.crossings += d.crossings;
                r.moved |= d.moved;
                r.fast += d.fast;
                drift_secs += d.secs;
                if let Some((fast, moved)) = nd.exempt.as_mut() {
                    *fast += d.exempt_fast;
                    *moved |= d.exempt_moved;
                }
            }
        }
        if comb.want_intervals {
            self.intervals.extend(found);
        }
        // The moving average of each block's cost; a sample above twice the average (a
        // thread stalled by the machine) counts as twice it.
        if self.block_cost.len() == nb {
            for (a, &c) in self.block_cost.iter_mut().zip(&costs) {
                *a = 0.75 * *a + 0.25 * c.min(2.0 * *a);
            }
        } else {
            self.block_cost = costs;
        }
        // The walls and the fused combines ran inside the blocks: their summed times, shared
        // out over the threads, are reported as theirs, and the pairs get the rest.
        let threads = rayon::current_num_threads().max(1) as f64;
        let section = (t_pairs - t_start).as_secs_f64();
        let shared = (wall_secs + fused_secs) / threads;
        self.timings.pairs += (section - shared).max(0.0);
        self.timings.walls += wall_secs / threads;
        if threads > 1.0 {
            self.timings.force_idle += (section * threads - busy_secs).max(0.0);
        }
        // (The drifts ran inside the combines: theirs is the integrator's time.)
        self.timings.gather +=
            ((t_combine - t_pairs).as_secs_f64() + (fused_secs - drift_secs) / threads).max(0.0);
        self.timings.integrate += drift_secs / threads;
        let report = report.merge(wall_report);
        if record {
            self.ended.extend(report.ended);
        }
        if let Some((_, k, what)) = report.worst {
            return Err(self.unstable(k, what));
        }
        if let Some(k) = nonfinite {
            return Err(self.unstable(k, "its force or torque is not finite".into()));
        }
        Ok(drift)
    }

    fn unstable(&self, k: usize, what: String) -> DemError {
        let tc = crate::contact::hertz_contact_time(&self.law, 0.5, 0.5, 1.0, 1.0, 1.0);
        DemError::Unstable {
            step: self.step,
            id: self.p.id[k],
            what: format!("{what} (at x = {:?}, v = {:?})", self.p.x[k], self.p.v[k]),
            advice: format!(
                "Reduce dt (now {}; a unit-speed collision of unit grains lasts {:.3e}, i.e. {:.0} steps; \
                 use at least 50), or check the initial state for overlapping grains or grains outside the walls, \
                 or raise max_overlap (now {}) if large overlaps are intended.",
                self.set.dt,
                tc,
                tc / self.set.dt,
                self.set.max_overlap
            ),
        }
    }

    // ---- diagnostics -----------------------------------------------------------------------

    /// The touching pairs of the last evaluation with their forces, in slot order:
    /// (i, j, force on i). Empty if the lists changed since (until the next `run`).
    fn touching_pairs(&self) -> Vec<(usize, usize, V3)> {
        let mut out = Vec::with_capacity(self.contact_f.len());
        if self.pair_mem.len() != self.list.nbr.len() {
            return out;
        }
        let mut forces = self.contact_f.iter();
        for i in 0..self.p.len() {
            for slot in self.list.start[i] as usize..self.list.start[i + 1] as usize {
                if self.pair_mem.touch[slot] {
                    match forces.next() {
                        Some(&f) => out.push((i, self.list.nbr[slot] as usize, f)),
                        None => return Vec::new(),
                    }
                }
            }
        }
        if forces.next().is_some() {
            return Vec::new();
        }
        out
    }

    /// Force and torque on each grain from grain-grain contacts alone, at the last force
    /// evaluation (a diagnostic: summed in contact order, which may differ from the step's
    /// order at round-off).
    pub fn pair_forces(&self) -> (Vec<V3>, Vec<V3>) {
        let n = self.p.len();
        let mut f = vec![[0.0; 3]; n];
        let mut t = vec![[0.0; 3]; n];
        for (i, j, fi) in self.touching_pairs() {
            let del = self.sbox.delta(self.p.x[i], self.p.x[j]);
            // n x F = n x F_t: the torque on grain k is -R_k n x F_t.
            let tq = scale(crate::vec3::cross(del, fi), 1.0 / dot(del, del).sqrt());
            f[i] = add(f[i], fi);
            f[j] = sub(f[j], fi);
            t[i] = sub(t[i], scale(tq, self.p.radius[i]));
            t[j] = sub(t[j], scale(tq, self.p.radius[j]));
        }
        (f, t)
    }

    /// The grain-grain contacts of the last force evaluation.
    pub fn contacts(&self) -> Vec<PairContact> {
        self.touching_pairs()
            .into_iter()
            .map(|(i, j, f)| {
                let del = self.sbox.delta(self.p.x[i], self.p.x[j]);
                let r = dot(del, del).sqrt();
                let n = scale(del, 1.0 / r);
                PairContact {
                    id_i: self.p.id[i],
                    id_j: self.p.id[j],
                    normal: n,
                    overlap: self.p.radius[i] + self.p.radius[j] - r,
                    fnorm: dot(f, n),
                    ft: sub(f, scale(n, dot(f, n))),
                    position: sub(self.p.x[i], scale(del, 0.5)),
                }
            })
            .collect()
    }

    /// The grain-wall contacts of the last force evaluation.
    pub fn wall_contacts(&self) -> Vec<WallContact> {
        let mut out = Vec::new();
        for ((c, h), o) in self
            .wall_cand
            .iter()
            .zip(&self.wall_hist)
            .zip(&self.wall_out)
        {
            if !h.touching {
                continue;
            }
            let k = c.grain as usize;
            let (wid, wall) = &self.walls[c.slot as usize];
            let overlap = wall
                .hit(c.facet, self.p.x[k], self.p.radius[k], self.p.radius[k])
                .map(|hit| self.p.radius[k] - dot(hit.del, hit.del).sqrt())
                .unwrap_or(0.0);
            out.push(WallContact {
                id: self.p.id[k],
                wall: *wid,
                facet: c.facet,
                overlap,
                fnorm: o.fnorm,
                f: o.f,
            });
        }
        out
    }

    /// Elastic energy stored in the contacts of the last evaluation: the normal Hertz part
    /// (2/5) K_n sqrt(R_eff) delta^(5/2) (exact) plus the tangential spring (1/2) h K_t |s|^2
    /// (the history spring's stiffness h K_t changes with the overlap, so this part is the
    /// instantaneous spring energy, not a potential), pairs and walls.
    pub fn elastic_energy(&self) -> f64 {
        let (kn, kt) = (self.law.kn, self.law.kt);
        let spring = |delta: f64, reff: f64, s: V3| {
            0.4 * kn * reff.sqrt() * delta.powf(2.5) + 0.5 * (delta * reff).sqrt() * kt * dot(s, s)
        };
        let mut e = 0.0;
        if self.pair_mem.len() == self.list.nbr.len() {
            for i in 0..self.p.len() {
                for slot in self.list.start[i] as usize..self.list.start[i + 1] as usize {
                    if !self.pair_mem.touch[slot] {
                        continue;
                    }
                    let h = self.pair_mem.get(slot);
                    let j = self.list.nbr[slot] as usize;
                    let (ri, rj) = (self.p.radius[i], self.p.radius[j]);
                    let del = self.sbox.delta(self.p.x[i], self.p.x[j]);
                    let delta = ri + rj - dot(del, del).sqrt();
                    if delta > 0.0 {
                        e += spring(delta, ri * rj / (ri + rj), h.s);
                    }
                }
            }
        }
        for (c, h) in self.wall_cand.iter().zip(&self.wall_hist) {
            if !h.touching {
                continue;
            }
            let k = c.grain as usize;
            let r = self.p.radius[k];
            if let Some(hit) = self.walls[c.slot as usize]
                .1
                .hit(c.facet, self.p.x[k], r, r)
            {
                let delta = r - dot(hit.del, hit.del).sqrt();
                if delta > 0.0 {
                    e += spring(delta, hit.reff, h.s);
                }
            }
        }
        e
    }

    // ---- checkpoints -----------------------------------------------------------------------

    pub fn snapshot(&self) -> Snapshot {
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
            law: self.law,
            settings: self.set,
            flow_plane: self.flow_plane,
            n_passed: self.n_passed,
            needs_setup: self.needs_setup,
            force_rebuild: self.force_rebuild,
        }
    }

    /// Continue exactly from a snapshot: grains, contact memory, walls, law and settings
    /// (all but the thread count) become the snapshot's.
    pub fn restore(&mut self, s: Snapshot) -> Result<()> {
        s.law.validate()?;
        let settings = Settings {
            threads: self.set.threads,
            ..s.settings
        };
        settings.validate()?;
        for (_, w) in &s.wall_defs {
            w.validate()?;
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
        for a in 0..3 {
            if self.sbox.periodic[a] && self.sbox.length(a) < 2.0 * cutoff {
                return Err(DemError::BoxTooSmall {
                    axis: a,
                    length: self.sbox.length(a),
                    cutoff,
                });
            }
        }
        self.p = s.particles;
        self.step = s.step;
        self.time = s.time;
        self.walls = s.wall_defs;
        self.next_wall_id = s.next_wall_id;
        self.law = s.law;
        self.set = settings;
        self.flow_plane = s.flow_plane;
        self.n_passed = s.n_passed;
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
        self.refresh_outputs();
        Ok(())
    }

    /// Recompute the per-contact output buffers from the stored state without advancing
    /// history or touching the grains' forces.
    fn refresh_outputs(&mut self) {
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

/// The grain index of each id: a dense table when ids are compact (the usual 1..N), else a
/// sorted table searched by halves.
enum IdIndex {
    Dense(Vec<u32>),
    Sorted(Vec<(u64, u32)>),
}

impl IdIndex {
    fn new(id: &[u64]) -> Self {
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

    fn get(&self, i: u64) -> Option<usize> {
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

thread_local! {
    /// The pair phase's per-thread scratch (a block's job never re-enters another's).
    static SCRATCH: std::cell::RefCell<pair_phase::Scratch> =
        std::cell::RefCell::new(pair_phase::Scratch::default());
}

/// What the combine of a block reads besides the block's own outputs.
struct Combine<'a> {
    blocks: &'a Blocks,
    id: &'a [u64],
    mass: &'a [f64],
    radius: &'a [f64],
    g: V3,
    step: u64,
    want_intervals: bool,
    /// Combine a block inside the jobs, once it and its sources are done (else all after).
    fuse: bool,
    /// The next step's drift, run by each combine on its block's grains.
    drift: Option<BlockDrift<'a>>,
}

/// What the combines need for the next step's drift: its constants, the grains' positions,
/// velocities and spins (each combine writes its block's: see `Shared::block_mut`), and the
/// positions to test the displacement against.
struct BlockDrift<'a> {
    k: integrate::Drift,
    x: Shared<'a, V3>,
    v: Shared<'a, V3>,
    omega: Shared<'a, V3>,
    x_ref: Option<&'a [V3]>,
    /// The exempt grains (ascending), the places at the neighbor build, the trigger and the
    /// speed limit (squared) of their tests after the drift (see `step_once`); none if the
    /// places are not the grains'.
    exempt: Option<(&'a [u32], &'a [V3], f64, f64)>,
}

/// A block's drift's outcome: its grains' crossings, whether one moved beyond the trigger
/// (with every grain tested), how many were above the speed limit, its time, and of its
/// exempt grains how many were above the limit and whether one moved beyond the trigger.
struct BlockDriftOut {
    crossings: u64,
    moved: bool,
    fast: u64,
    secs: f64,
    exempt_fast: u64,
    exempt_moved: bool,
}

/// The m-th largest of `values` (by `f64::total_cmp`), if there are m. It is the m-th
/// largest of each chunk's m largest, found in parallel (serially, the selection among all
/// grains was a tenth of a candidates' build on 2 threads).
fn largest(values: &[f64], m: usize) -> Option<f64> {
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
fn exempt_tests(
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

/// Grains per chunk of a block's combine (see `combine_block`).
const COMBINE_CHUNK: usize = 512;

/// Per block, its first candidate slot and its first wall candidate (the wall candidates
/// are sorted by grain), and one past the last block's. Kept from build to build: found
/// afresh at every step, these were a few microseconds of cache misses before each pair
/// phase, with the other threads waiting.
fn block_cuts(blocks: &Blocks, list: &HalfList, cand: &[WallCand]) -> Vec<(usize, usize)> {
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

/// One block's share of the step: its pair slots' memory, its rows of sums and spill
/// entries, its wall candidates' memory, and its grains' outputs.
struct BlockJob<'a> {
    bi: usize,
    hot: &'a mut [Hot],
    start: &'a mut [u64],
    touch: &'a mut [bool],
    /// The block's spill rows, as the later blocks read them.
    acc: &'a mut [Acc],
    spill_began: &'a mut [u32],
    spill_pos: &'a [u32],
    wall_hist: &'a mut [ContactHist],
    out: GrainsOut<'a>,
}

/// A block's grains' outputs (force, torque, collision counters, whether a contact began,
/// last collision step) and its wall candidates and their contacts: written by its job,
/// then by its combine.
struct GrainsOut<'a> {
    f: &'a mut [V3],
    t: &'a mut [V3],
    coll: &'a mut [u32],
    began: &'a mut [bool],
    last: &'a mut [u64],
    /// The flow-plane crossings of the block's grains (the drift counts them).
    pass: &'a mut [u32],
    cand: &'a [WallCand],
    wall_out: &'a mut [ContactOut],
}

/// What a block's combine works on: the block's own rows of sums (`pair_phase::Acc`) and
/// its grains' outputs, kept until whichever job completes the last of what the block
/// waits for combines it (see `run_block_job`).
struct Pending<'a> {
    /// The block's own rows, copied out of the scratch of the thread that ran it.
    acc: Vec<Acc>,
    out: GrainsOut<'a>,
}

/// What a block's job returns.
struct BlockResult {
    pairs: PhaseReport,
    walls: PhaseReport,
    kept: Vec<V3>,
    wall_secs: f64,
    /// The job's whole time (pairs, walls, combines).
    busy_secs: f64,
    /// Its pairs' and walls' time (its block's own part of the job).
    own_secs: f64,
}

/// A block's job (see `compute_forces`): its pairs and wall contacts; it publishes its
/// spill, then combines each block (itself, or a later one its spill reaches) that it was the
/// last to wait for.
#[allow(clippy::too_many_arguments)]
fn run_block_job<'a>(
    ctx: &pair_phase::Ctx,
    comb: &Combine,
    sched: &Schedule<'a>,
    walls: &[(u64, Wall)],
    table: &wall_phase::FacetTable,
    published: &[OnceLock<Spill<'a>>],
    sc: &mut pair_phase::Scratch,
    j: BlockJob<'a>,
) -> BlockResult {
    let t_job = std::time::Instant::now();
    let bi = j.bi;
    let (g0, g1) = comb.blocks.range[bi];
    let len = g1 - g0;
    // The block sums into the thread's scratch rows (its own grains', then its spill's),
    // cleared by `run_block`; they are copied out below where others read them.
    let mut rows = std::mem::take(&mut sc.rows);
    let need = len + j.acc.len();
    if rows.len() < need {
        rows.resize(need, Acc::default());
    }
    let rows_b = &mut rows[..need];
    let (pairs, kept) = {
        let mut o = pair_phase::BlockOut {
            g0,
            g1,
            hot: j.hot,
            start: j.start,
            touch: j.touch,
            acc: &mut *rows_b,
            spill_began: &mut *j.spill_began,
            coll: &mut *j.out.coll,
            began: &mut *j.out.began,
            spill_pos: j.spill_pos,
        };
        pair_phase::run_block(ctx, &mut o, sc)
    };
    let tw = std::time::Instant::now();
    let walls_rep = if ctx.simd_ok {
        wall_phase::wall_contacts(
            ctx,
            walls,
            table,
            j.out.cand,
            j.wall_hist,
            j.out.wall_out,
            sc,
        )
    } else {
        wall_phase::wall_contacts_scalar(ctx, walls, j.out.cand, j.wall_hist, j.out.wall_out)
    };
    let wall_secs = tw.elapsed().as_secs_f64();
    let own_secs = t_job.elapsed().as_secs_f64();
    let (own_rows, spill_rows) = rows_b.split_at_mut(len);
    j.acc.copy_from_slice(spill_rows);
    // Each block publishes once; a second `set` cannot happen (one job per block).
    let _ = published[bi].set(Spill {
        rows: j.acc,
        began: j.spill_began,
    });
    let mut out = BlockResult {
        pairs,
        walls: walls_rep,
        kept,
        wall_secs,
        busy_secs: 0.0,
        own_secs,
    };
    // Every block that spills into this one done already (only this job's own count is
    // left; AcqRel below, Acquire here: their writes are seen): no other job will combine
    // it, and it is combined now, from the scratch rows.
    let now = comb.fuse && sched.remaining[bi].load(Ordering::Acquire) == 1;
    if now {
        sched.combine(comb, published, bi, own_rows, j.out);
    } else {
        // Stored before any count below: a source finishing meanwhile then finds them.
        *lock(&sched.pending[bi]) = Some(Pending {
            acc: own_rows.to_vec(),
            out: j.out,
        });
    }
    sc.rows = rows;
    // This block (unless combined above), and each later one its spill reaches, is combined
    // by the job that completes the last of what it waits for (its own job and its sources'
    // jobs: the count in `remaining`), right away, on the thread that finished it. (AcqRel:
    // the combining thread sees every write of the jobs counted down before it.) Unfused,
    // every block is combined after all jobs.
    if comb.fuse {
        let own_count = (!now).then_some(bi);
        let dependents = comb.blocks.dependents[bi].iter().map(|&k| k as usize);
        for k in own_count.into_iter().chain(dependents) {
            if sched.remaining[k].fetch_sub(1, Ordering::AcqRel) == 1 {
                let mut p = take(&sched.pending[k])
                    .expect("a block stores its outputs before counting itself done");
                sched.combine(comb, published, k, &mut p.acc, p.out);
            }
        }
    }
    out.busy_secs = t_job.elapsed().as_secs_f64();
    out
}

/// The pair phase's combines (see `run_block_job`): per block, what it still waits for,
/// its outputs while it waits, and its combine's outcome.
struct Schedule<'a> {
    remaining: Vec<AtomicUsize>,
    pending: Vec<Mutex<Option<Pending<'a>>>>,
    combined: Vec<Mutex<Option<Combined>>>,
}

/// A block's combine's outcome: its collision intervals, its first non-finite grain, the
/// time it took and, with the next step's drift, the drift's.
type Combined = (
    Vec<CollisionInterval>,
    Option<usize>,
    f64,
    Option<BlockDriftOut>,
);

impl<'a> Schedule<'a> {
    fn new(blocks: &Blocks) -> Self {
        let nb = blocks.range.len();
        Self {
            remaining: (0..nb)
                .map(|k| AtomicUsize::new(1 + blocks.sources[k].len()))
                .collect(),
            pending: (0..nb).map(|_| Mutex::new(None)).collect(),
            combined: (0..nb).map(|_| Mutex::new(None)).collect(),
        }
    }

    fn combine(
        &self,
        comb: &Combine,
        published: &[OnceLock<Spill<'a>>],
        k: usize,
        acc: &mut [Acc],
        mut out: GrainsOut,
    ) {
        let tc = std::time::Instant::now();
        let (g0, g1) = comb.blocks.range[k];
        // SAFETY: this is block k's combine, which runs once, after every job that reads its
        // grains' positions, velocities or spins has finished: its own job and its sources'
        // jobs (the blocks whose lists reach its grains; no later block's list does,
        // partners being above their grain), all counted down in `remaining`
        // (acquire-release) before the combine starts, or all jobs finished (unfused). No
        // other combine touches these grains; `x`, `v`, `omega` come from
        // `Shared::from_mut`. (`combine_block` reads none of them.)
        let mut grains = comb.drift.as_ref().map(|d| unsafe {
            (
                d,
                d.x.block_mut(g0, g1),
                d.v.block_mut(g0, g1),
                d.omega.block_mut(g0, g1),
            )
        });
        let (mass, radius) = (&comb.mass[g0..g1], &comb.radius[g0..g1]);
        let (mut crossings, mut moved, mut fast, mut drift_secs) = (0, false, 0, 0.0);
        // The drift chunk by chunk, right after each chunk's forces are complete.
        let (found, bad) = combine_block(comb, k, acc, &mut out, published, |c, f, t, pass| {
            if let Some((d, x, v, w)) = grains.as_mut() {
                let td = std::time::Instant::now();
                let xr = d.x_ref.map(|r| &r[g0 + c.start..g0 + c.end]);
                let (cr, mv, fa) = integrate::drift_dispatch(
                    d.k,
                    &mut x[c.clone()],
                    &mut v[c.clone()],
                    &mut w[c.clone()],
                    pass,
                    f,
                    t,
                    &mass[c.clone()],
                    &radius[c],
                    xr,
                );
                crossings += cr;
                moved |= mv;
                fast += fa;
                drift_secs += td.elapsed().as_secs_f64();
            }
        });
        let drift = grains.map(|(d, x, v, _)| {
            // The block's exempt grains, tested as `step_once` would test them all.
            let (exempt_fast, exempt_moved) = d.exempt.map_or((0, false), |(e, x_ref, tr, vl)| {
                exempt_tests(e, g0, x, v, x_ref, tr, vl)
            });
            BlockDriftOut {
                crossings,
                moved,
                fast,
                secs: drift_secs,
                exempt_fast,
                exempt_moved,
            }
        });
        *lock(&self.combined[k]) = Some((found, bad, tc.elapsed().as_secs_f64(), drift));
    }
}

/// The combine of one block: each grain adds the spills of earlier blocks that reach it
/// (ascending block order), then gravity, then its wall contacts (candidate order); its
/// torque is -R times the summed n x F_t, then its wall torques. A contact that began at
/// this step is a collision of both grains. Returns the collision intervals found and the
/// first grain whose force or torque is not finite.
fn combine_block<'a>(
    c: &Combine,
    bi: usize,
    acc: &mut [Acc],
    o: &mut GrainsOut,
    published: &[OnceLock<Spill<'a>>],
    mut after: impl FnMut(std::ops::Range<usize>, &[V3], &[V3], &mut [u32]),
) -> (Vec<CollisionInterval>, Option<usize>) {
    // Called only once every block whose spill reaches this one has published it.
    let spill_of = |b: usize| {
        *published[b]
            .get()
            .expect("a block is combined only after the blocks that spill into it")
    };
    let (cand, wall_out, began) = (o.cand, &*o.wall_out, &*o.began);
    let (fc, tc, cc, lc) = (&mut *o.f, &mut *o.t, &mut *o.coll, &mut *o.last);
    let pass = &mut *o.pass;
    let mut found = Vec::new();
    let nbegan = pair_phase::add_spills(c.blocks, spill_of, bi, acc);
    let k0 = c.blocks.range[bi].0;
    let len = fc.len();
    let (mass, radius) = (&c.mass[k0..k0 + len], &c.radius[k0..k0 + len]);
    // In passes over chunks of the block (in cache by now), each grain's additions in the
    // same order as one loop would make them: its sums plus gravity for all, which
    // vectorises; then the few wall contacts; then `after` on the chunk (the drift, while
    // the chunk is in the nearest cache: over the whole block, passes one after the other
    // read it back from farther); then the checks and collision counters.
    let mut finite = true;
    let mut w = 0;
    for c0 in (0..len).step_by(COMBINE_CHUNK) {
        let c1 = (c0 + COMBINE_CHUNK).min(len);
        finite &= pair_phase::add_gravity(
            &acc[c0..c1],
            &mut fc[c0..c1],
            &mut tc[c0..c1],
            (&mass[c0..c1], &radius[c0..c1], c.g),
        );
        while let Some((cd, o)) = cand.get(w).zip(wall_out.get(w)) {
            let l = cd.grain as usize - k0;
            if l >= c1 {
                break;
            }
            let rk = radius[l];
            fc[l] = add(fc[l], o.f);
            let t = tc[l];
            tc[l] = [
                t[0] - rk * o.tq[0],
                t[1] - rk * o.tq[1],
                t[2] - rk * o.tq[2],
            ];
            finite &= is_finite(fc[l]) & is_finite(tc[l]);
            w += 1;
        }
        after(c0..c1, &fc[c0..c1], &tc[c0..c1], &mut pass[c0..c1]);
    }
    let bad = if finite {
        None
    } else {
        (0..len)
            .find(|&l| !(is_finite(fc[l]) && is_finite(tc[l])))
            .map(|l| k0 + l)
    };
    for (o_k, (coll, last)) in cc.iter_mut().zip(lc.iter_mut()).enumerate() {
        let nb = nbegan.get(o_k).copied().unwrap_or(0);
        if nb > 0 || began[o_k] {
            *coll += nb;
            if c.want_intervals && *last != crate::state::NO_STEP {
                found.push(CollisionInterval {
                    id: c.id[k0 + o_k],
                    steps: c.step - *last,
                    step: c.step,
                });
            }
            *last = c.step;
        }
    }
    (found, bad)
}

/// Carry contact records (keyed by ids) into the slots of a new list: each record finds its
/// two grains by id and its slot among the first grain's partners (few, sorted), instead of
/// every slot searching the records. A record whose pair is not in the list is dropped (it
/// cannot touch); every other slot starts fresh. The history is oriented for the slot's
/// first grain.
/// `mem` holds one zero entry per slot of `list` and is filled in place (not copied, for a
/// lower peak of memory).
fn attach_pairs(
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
    }
    mem
}

#[cfg(test)]
mod tests {
    use super::*;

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
        };
        let m = attach_pairs(&list, &[9, 4, 5], record.clone(), zero());
        assert_eq!(m.hot[0].s, [1.0, 2.0, 3.0]);
        assert_eq!((m.start[0], m.touch[0]), (7, true));
        let m = attach_pairs(&list, &[4, 9, 5], record, zero());
        assert_eq!(m.hot[0].s, [-1.0, -2.0, -3.0]);
        assert_eq!(m.hot[0].impulse, 0.5);
        // The pair with no record starts fresh.
        assert!(!m.touch[1]);
        assert_eq!(m.hot[1], Hot::default());
    }
}
