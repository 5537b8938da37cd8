//! What a run is asked to do: the numerical settings, the tuning and test knobs, and the
//! time it reports per phase.

use crate::cpu::CpuPath;
use crate::error::{out_of_range, Result};
use crate::vec3::{is_finite, V3};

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
    /// Rebuilds of the contact candidates between neighbor builds (see `neighbor::candidates`).
    pub candidate_builds: u64,
    /// The CPU path running now: during the trial of the first steps each candidate in
    /// turn, then the fastest (see `cpu`).
    pub cpu_path: CpuPath,
    /// Per path of [`CpuPath::ALL`] (AVX-512, AVX2, scalar), its quickest force phase in
    /// the trial, in seconds; NaN for a path not tried (not on this CPU, excluded by an
    /// override variable or by [`Tuning::cpu_path`]) and before the trial ends.
    pub cpu_trial: [f64; 3],
    /// Keeping each run's starting state, to go back to after a failed step.
    pub keep_start: f64,
}

/// Default of [`Tuning::min_grains_per_thread`].
const MIN_GRAINS_PER_THREAD: usize = 4000;

/// Grains per work block of the pair phase. Larger blocks spill fewer reactions across
/// blocks, smaller ones keep a block's sums in a faster cache and balance threads better;
/// 3072 is the fastest of 2048, 3072 and 4096 on the benchmark's hopper (see
/// `bench/results/`). Blocks are about this size: an even number of equal ones, the last
/// two split into quarters.
const BLOCK: usize = 3072;

/// Knobs for tests and tuning: none of them changes results (except `block_grains` and
/// `sort_grains`, in the last bits, never with the thread count), only the time taken.
/// Set them with [`Simulation::set_tuning`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuning {
    /// Use the vector overlap test of the pair phase where the CPU path has one (results
    /// are bitwise the same either way; the switch lets tests check that).
    pub vector_overlap: bool,
    /// The margin of the contact candidates (the pairs the force pass tests, rebuilt from
    /// the Verlet list as grains move) as a fraction of the skin, in (0, 1].
    pub candidate_margin: f64,
    /// About how many grains make a work block of the pair phase (at least 1; see
    /// `force::pair::Blocks::build`). Sums over a grain's contacts are ordered by block, so
    /// results depend on it in the last bits, never on the thread count.
    pub block_grains: usize,
    /// Run a block's combine (spills, gravity, walls) inside the pair phase's jobs, as
    /// soon as the block and the earlier blocks it depends on are done, rather than in a
    /// pass after every block.
    pub fused_combine: bool,
    /// Re-order grains in memory by cell at each neighbor build (locality; results are
    /// deterministic either way, but differ in the last bits between the two).
    pub sort_grains: bool,
    /// Below this many grains per thread, `run` uses one thread: for small systems the
    /// fork-join overhead of each parallel phase outweighs the work. 0: always every thread.
    pub min_grains_per_thread: usize,
    /// Run this CPU path instead of timing the candidates (None: time them; see `cpu`). It
    /// must be one the CPU has.
    pub cpu_path: Option<CpuPath>,
}

impl Default for Tuning {
    fn default() -> Self {
        Self {
            vector_overlap: true,
            candidate_margin: crate::neighbor::candidates::MARGIN_OF_SKIN,
            block_grains: BLOCK,
            fused_combine: true,
            sort_grains: true,
            min_grains_per_thread: MIN_GRAINS_PER_THREAD,
            cpu_path: None,
        }
    }
}

impl Tuning {
    pub fn validate(&self) -> Result<()> {
        let m = self.candidate_margin;
        if !(m > 0.0 && m <= 1.0) {
            return Err(out_of_range(
                "candidate_margin",
                m,
                "a fraction of the skin in (0, 1]",
            ));
        }
        if let Some(p) = self.cpu_path.filter(|p| !p.supported()) {
            return Err(out_of_range(
                "cpu_path",
                p.name(),
                "a path this CPU has (see cpu::CpuPath::supported)",
            ));
        }
        if self.block_grains == 0 {
            return Err(out_of_range(
                "block_grains",
                self.block_grains as f64,
                "a whole number of grains, at least 1",
            ));
        }
        Ok(())
    }
}
