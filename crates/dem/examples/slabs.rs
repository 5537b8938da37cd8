//! The box split into slabs along z over MPI (`--features mpi`), printing a hash of the
//! final state's bits that must not depend on the number of processes. Usage:
//! `mpirun -np N target/release/examples/slabs [tube|hopper|cone] [STEPS] [THREADS] [DATA] [RF|N]`
//!
//! `tube`: about 2300 grains of slightly different radii, thrown at random inside a vertical
//! cylinder, periodic along z, under gravity (neighbor builds, migration across slabs and
//! across the periodic boundary, walls). `hopper`: the shared settled packing as
//! `hopper_flow` runs it (its one-process hashes are those the project records); `cone`: its
//! first N grains (6000: the bottom of the cone, a dense packing) flowing out.
//! `HOPPERFLOW_ONE_PROCESS=1` runs without any split (the reference, no MPI calls but the
//! initialisation); otherwise every process runs its slab, and process 0 prints.
//! `HOPPERFLOW_MIN_GRAINS_PER_THREAD=0` runs THREADS threads in each process even on a small
//! system; `HOPPERFLOW_BLOCK_GRAINS=k` work blocks of about k grains.
//!
//! Every run is 1 + STEPS steps; `HOPPERFLOW_SLABS_MODE` chooses how the split one gets
//! there (each must print the hashes of the plain one-process run):
//! - `restore:K`: every process runs the first 1 + K steps alone, snapshots, restores the
//!   snapshot into a new simulation, splits it and runs the rest;
//! - `recount:K`: split over all N processes for 1 + K steps, snapshot (the whole state on
//!   every process), then the rest on the first N - 1 processes (alone if N = 2), restored
//!   from it (a resume on another number of processes);
//! - `unsplit:R`: split, 1 step, then R runs of STEPS / R steps (the last takes the rest),
//!   each followed by `unsplit` (every process then holds the whole state).
//!
//! Besides the state hash (positions, velocities, spins) it prints the hash of the whole
//! final snapshot (every grain's state and counters, the places of the last neighbor
//! build, the contact records) and of the diagnostics (flow-plane crossings, collision
//! intervals, ended contacts).

#[path = "common/data.rs"]
mod data;

use dem::domain::mpi::{init, MpiComm};
use dem::domain::slabs::{Comm, Slabs};
use dem::{Curvature, LawParams, Particles, Settings, SimBox, Simulation, Wall};
use std::time::Instant;

fn tube() -> (Particles, SimBox, Vec<Wall>) {
    let (rc, h) = (5.0, 40.0);
    let mut lcg: u64 = 12345;
    let mut rnd = move || {
        lcg = lcg
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (lcg >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut id, mut x, mut v, mut w, mut r, mut m) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let a = 1.12;
    let n = (rc / a) as i64;
    for kz in 0..(h / a) as i64 {
        for ky in -n..=n {
            for kx in -n..=n {
                let p = [kx as f64 * a, ky as f64 * a, 0.5 * a + kz as f64 * a];
                if p[0] * p[0] + p[1] * p[1] > (rc - 0.6) * (rc - 0.6) {
                    continue;
                }
                id.push(id.len() as u64 + 1);
                x.push(p);
                v.push([0.0, 1.0, 2.0].map(|_| 12.0 * (rnd() - 0.5)));
                w.push([0.0, 1.0, 2.0].map(|_| 2.0 * (rnd() - 0.5)));
                let rad = 0.45 + 0.1 * rnd();
                r.push(rad);
                m.push(std::f64::consts::PI / 6.0 * 8.0 * rad * rad * rad);
            }
        }
    }
    let p = Particles::new(id, x, v, w, r, m).expect("particles");
    let sbox = SimBox::new([-6.0, -6.0, 0.0], [6.0, 6.0, h], [false, false, true]).unwrap();
    let wall = Wall::cylinder([0.0, 0.0], rc, -1.0, h + 1.0, 0.5, Curvature::Lammps).unwrap();
    (p, sbox, vec![wall])
}

fn hopper(path: &str, rf: f64) -> (Particles, SimBox, Vec<Wall>) {
    let (p, bx) = data::read_data(path);
    let sbox = SimBox::new(
        [bx[0], bx[2], bx[4]],
        [bx[1], bx[3], bx[5]],
        [false, false, true],
    )
    .unwrap();
    (p, sbox, vec![data::reference_hopper(rf)])
}

/// The first `n` grains of the settled packing (its ids rise with height: the bottom of the
/// cone, dense), flowing out of the hopper.
fn cone(path: &str, n: usize) -> (Particles, SimBox, Vec<Wall>) {
    let (p, sbox, walls) = hopper(path, 3.0);
    let keep: Vec<usize> = p.order_by_id().into_iter().take(n).collect();
    let pick = |v: &Vec<[f64; 3]>| keep.iter().map(|&k| v[k]).collect::<Vec<_>>();
    let q = Particles::new(
        keep.iter().map(|&k| p.id[k]).collect(),
        pick(&p.x),
        pick(&p.v),
        pick(&p.omega),
        keep.iter().map(|&k| p.radius[k]).collect(),
        keep.iter().map(|&k| p.mass[k]).collect(),
    )
    .expect("particles");
    (q, sbox, walls)
}

/// FNV-1a over words.
fn fnv(words: impl IntoIterator<Item = u64>) -> u64 {
    let mut hash: u64 = 0xcbf29ce484222325;
    for w in words {
        hash = (hash ^ w).wrapping_mul(0x100000001b3);
    }
    hash
}

fn fnv_text(text: &str) -> u64 {
    fnv(text.bytes().map(u64::from))
}

/// What is compared: the recorded diagnostics of every run, collected as they are taken.
#[derive(Default)]
struct Diag {
    intervals: Vec<dem::CollisionInterval>,
    ended: Vec<dem::EndedContact>,
}

impl Diag {
    fn take(&mut self, sim: &mut Simulation) {
        self.intervals.extend(sim.take_intervals());
        self.ended.extend(sim.take_ended());
    }
}

struct Case {
    which: String,
    path: String,
    rf: f64,
    n_cone: usize,
    threads: usize,
}

impl Case {
    fn build(&self) -> Simulation {
        let (p, sbox, walls) = match self.which.as_str() {
            "tube" => tube(),
            "hopper" => hopper(&self.path, self.rf),
            "cone" => cone(&self.path, self.n_cone),
            other => {
                eprintln!("unknown system {other:?}: tube, hopper or cone");
                std::process::exit(2);
            }
        };
        let settings = Settings {
            threads: self.threads,
            ..Settings::default()
        };
        let mut sim = Simulation::new(p, sbox, LawParams::default(), settings).unwrap();
        for w in walls {
            sim.add_wall(w).unwrap();
        }
        // `HOPPERFLOW_MIN_GRAINS_PER_THREAD=0`: the threads even on a small system.
        if let Some(m) = env_num("HOPPERFLOW_MIN_GRAINS_PER_THREAD") {
            sim.tune(|t| t.min_grains_per_thread = m).unwrap();
        }
        // `HOPPERFLOW_BLOCK_GRAINS=k`: work blocks of about k grains (many blocks on a small
        // system, so that sums cross blocks and slabs).
        if let Some(b) = env_num("HOPPERFLOW_BLOCK_GRAINS") {
            sim.tune(|t| t.block_grains = b).unwrap();
        }
        // The diagnostics: the tube's mid-height (grains cross it both ways, and across the
        // periodic boundary), the hopper's orifice.
        let plane = if self.which == "tube" { 20.7 } else { 0.0 };
        sim.set_flow_plane(Some(plane)).unwrap();
        sim.set_record_intervals(true);
        sim.set_record_ended(true);
        sim
    }
}

fn env_num(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|s| s.parse().ok())
}

fn run(sim: &mut Simulation, steps: u64, rank: usize) {
    if let Err(e) = sim.run(steps) {
        eprintln!("process {rank}: {e}");
        std::process::exit(1);
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let case = Case {
        which: args.get(1).cloned().unwrap_or_else(|| "tube".into()),
        threads: args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1),
        path: args
            .get(4)
            .cloned()
            .unwrap_or_else(|| "../shared/reference/hopper_settled_N40000.data".into()),
        rf: args.get(5).and_then(|s| s.parse().ok()).unwrap_or(3.0),
        n_cone: args.get(5).and_then(|s| s.parse().ok()).unwrap_or(6000),
    };
    let steps: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let one = std::env::var("HOPPERFLOW_ONE_PROCESS").is_ok_and(|v| v == "1");
    let mode = std::env::var("HOPPERFLOW_SLABS_MODE").unwrap_or_default();
    let (mode, k) = match mode.split_once(':') {
        Some((m, k)) => (m.to_string(), k.parse::<u64>().expect("MODE:K, K a number")),
        None => (mode.clone(), 0),
    };
    let (_universe, comm) = init().expect("MPI initialisation (serialized threads)");
    let (rank, size) = (comm.rank(), comm.size());
    let mut sim = case.build();
    let n = sim.particles().len();
    let mut diag = Diag::default();
    let t0 = Instant::now();
    let mut loop_secs = 0.0;
    if one || mode.is_empty() {
        if !one {
            sim.set_exchange(Box::new(Slabs::new(comm)));
        }
        run(&mut sim, 1, rank);
        let t1 = Instant::now();
        run(&mut sim, steps, rank);
        loop_secs = t1.elapsed().as_secs_f64();
    } else if mode == "restore" {
        let k = k.min(steps);
        run(&mut sim, 1, rank);
        run(&mut sim, k, rank);
        diag.take(&mut sim);
        let snap = sim.snapshot();
        sim = case.build();
        sim.restore(snap).expect("restore");
        sim.set_exchange(Box::new(Slabs::new(comm)));
        run(&mut sim, steps - k, rank);
    } else if mode == "recount" {
        let k = k.min(steps);
        let fewer: Option<MpiComm> = comm.first(size.saturating_sub(1).max(1));
        sim.set_exchange(Box::new(Slabs::new(comm)));
        run(&mut sim, 1, rank);
        run(&mut sim, k, rank);
        diag.take(&mut sim);
        let snap = sim.snapshot();
        let Some(fewer) = fewer else {
            return; // Not among the processes that resume.
        };
        sim = case.build();
        sim.restore(snap).expect("restore");
        if fewer.size() > 1 {
            sim.set_exchange(Box::new(Slabs::new(fewer)));
        }
        run(&mut sim, steps - k, rank);
    } else if mode == "unsplit" {
        let r = k.max(1);
        sim.set_exchange(Box::new(Slabs::new(comm)));
        run(&mut sim, 1, rank);
        for c in 0..r {
            let each = steps / r;
            let this = if c + 1 == r {
                steps - each * (r - 1)
            } else {
                each
            };
            run(&mut sim, this, rank);
            sim.unsplit().expect("unsplit");
            assert_eq!(sim.particles().len(), n, "the whole state after unsplit");
            assert_eq!(sim.particles().n_ghosts(), 0, "no ghosts after unsplit");
        }
    } else {
        eprintln!("unknown HOPPERFLOW_SLABS_MODE {mode:?}: restore:K, recount:K or unsplit:R");
        std::process::exit(2);
    }
    diag.take(&mut sim);
    let secs = t0.elapsed().as_secs_f64();
    let held = sim.particles().len();
    let owned = sim.particles().owned().len();
    // (Collective where split: every process takes part.)
    let snap = sim.snapshot();
    let all = sim.gather_particles();
    if let Some(pp) = all {
        let hash = fnv(pp
            .x
            .iter()
            .chain(&pp.v)
            .chain(&pp.omega)
            .flatten()
            .map(|v| v.to_bits()));
        let ranks = if one { 1 } else { size };
        println!(
            "{} grains {n} (gathered {}) ranks {ranks} threads {} steps {} time {secs:.3} s builds {} (process 0: {owned} owned, {} ghosts)",
            case.which,
            pp.len(),
            case.threads,
            steps + 1,
            sim.n_builds(),
            held - owned
        );
        println!("state hash {hash:016x}");
        let whole = format!(
            "{} {:?} {:?} {:?} {:?} {}",
            snap.step, snap.particles, snap.x_ref, snap.pairs, snap.walls, snap.n_passed
        );
        println!(
            "snapshot hash {:016x} ({} pair records, {} wall records)",
            fnv_text(&whole),
            snap.pairs.len(),
            snap.walls.len()
        );
        let d = format!("{:?} {:?}", diag.intervals, diag.ended);
        println!(
            "diagnostics hash {:016x} (passed {}, {} intervals, {} ended contacts)",
            fnv_text(&d),
            sim.n_passed(),
            diag.intervals.len(),
            diag.ended.len()
        );
        println!("loop {loop_secs:.4} s for {steps} steps");
    }
}
