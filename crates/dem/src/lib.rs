//! hopperflow's engine: granular molecular dynamics of frictional spheres.
//!
//! Hertzian normal force with velocity damping, a tangential spring with per-contact history
//! and a Coulomb limit (LAMMPS `gran/hertz/history`), frictional walls (planes, cylinders,
//! cones and the paper's hopper), gravity, periodic boundaries, and velocity-Verlet time
//! stepping in the order of LAMMPS' `fix nve/sphere`. Deterministic: results are bitwise
//! identical whatever the number of threads.
//!
//! Module map (the data flow of one step is in `simulation`):
//! - [`state`]: grains as struct-of-arrays;
//! - [`space`]: box, minimum image, wrapping;
//! - [`neighbor`]: cell list and Verlet half list, brute-force oracle;
//! - [`contact`]: the contact law and the per-contact memory;
//! - [`law_batch`]: the same law over a batch of contacts in vector lanes;
//! - [`contact_list`]: the Verlet pairs within a thin margin of touching, which the force
//!   pass tests;
//! - [`history`]: carrying contact memory across rebuilds by stable ids;
//! - [`walls`]: wall geometry and curvature convention;
//! - `wall_phase`: a block's grain-wall contacts (geometry in vector lanes, the law in a
//!   batch, corners and planes by `Wall::hit`), with `wall_simd` (its AVX-512 gathers
//!   and compression of the lanes) and `wall_avx2` (the compression on CPUs with AVX2 but
//!   not AVX-512);
//! - [`integrate`]: velocity Verlet;
//! - `pair_phase`: the grain-grain force pass by blocks (spills, deterministic sums), with
//!   `detect_simd` (its AVX-512 overlap test and gathers) and `detect_avx2` (the same on
//!   CPUs with AVX2 but not AVX-512);
//! - `shared`: the grain arrays the force pass reads everywhere while each block's
//!   combine writes its own grains (the next step's drift);
//! - [`simulation`]: one timestep, diagnostics, snapshots.

pub mod contact;
pub mod contact_list;
#[cfg(target_arch = "x86_64")]
mod detect_avx2;
#[cfg(target_arch = "x86_64")]
mod detect_simd;
pub mod error;
pub mod history;
pub mod integrate;
pub mod law_batch;
pub mod neighbor;
mod pair_phase;
mod shared;
pub mod simulation;
pub mod space;
pub mod state;
mod team;
#[cfg(test)]
mod test_rng;
pub mod vec3;
#[cfg(target_arch = "x86_64")]
mod wall_avx2;
mod wall_phase;
#[cfg(target_arch = "x86_64")]
mod wall_simd;
pub mod walls;

pub use contact::{ContactHist, LawParams};
pub use error::{DemError, Result};
pub use simulation::{
    CollisionInterval, EndedContact, PairContact, Settings, Simulation, Snapshot, Timings,
    WallContact,
};
pub use space::SimBox;
pub use state::Particles;
pub use walls::{Curvature, Wall, WallShape};
