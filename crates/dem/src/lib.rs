//! hopperflow's engine: granular molecular dynamics of frictional spheres.
//!
//! Hertzian normal force with velocity damping, a tangential spring with per-contact history
//! and a Coulomb limit (LAMMPS `gran/hertz/history`), frictional walls (planes, cylinders,
//! cones and the paper's hopper), gravity, periodic boundaries, and velocity-Verlet time
//! stepping in the order of LAMMPS' `fix nve/sphere`. Deterministic: results are bitwise
//! identical whatever the number of threads.
//!
//! Layers, lowest first; a module uses only modules above it in this list:
//! - [`vec3`], [`error`]: small vectors, the error type;
//! - `cpu`: the CPU's vector features and the choice of the vector paths;
//! - [`domain`]: the box, its periodicity and the one minimum image (scalar and in lanes);
//! - [`state`]: grains as struct-of-arrays;
//! - `parallel`: the thread team and the grain arrays its jobs share;
//! - [`contact`]: the contact law (one contact, and a batch in vector lanes), the
//!   per-contact memory and its records keyed by grain ids;
//! - [`walls`]: wall shapes and the curvature convention;
//! - [`motion`]: walls that move (a prescribed translation in time) and their velocities;
//! - [`neighbor`]: cell list, Verlet half list, the contact candidates;
//! - [`integrate`]: velocity Verlet;
//! - `force`: the force pass (pairs by blocks, walls), with its vector paths beneath it;
//! - [`simulation`]: the public type, the step's plan, rebuilds, diagnostics, snapshots.

pub mod contact;
pub mod cpu;
pub mod domain;
pub mod error;
mod force;
pub mod integrate;
pub mod motion;
pub mod neighbor;
mod parallel;
pub mod simulation;
pub mod state;
#[cfg(test)]
mod test_rng;
pub mod vec3;
pub mod walls;

pub use contact::history::{PairRecord, WallRecord};
pub use contact::{ContactHist, LawParams, Normal, Rolling, WallSlip};
pub use cpu::CpuPath;
pub use domain::SimBox;
pub use error::{DemError, Result};
pub use force::EndedContact;
pub use motion::{WallMotion, Waveform};
pub use simulation::{
    CollisionInterval, PairContact, Settings, Simulation, Snapshot, Timings, WallContact,
};
pub use state::Particles;
pub use walls::{Curvature, Wall, WallShape};
