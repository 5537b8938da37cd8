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

#[path = "common/data.rs"]
mod data;

use dem::domain::mpi::init;
use dem::domain::slabs::Slabs;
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

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("tube");
    let steps: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let path = args
        .get(4)
        .map(String::as_str)
        .unwrap_or("../shared/reference/hopper_settled_N40000.data");
    let rf: f64 = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let n_cone: usize = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(6000);
    let one = std::env::var("HOPPERFLOW_ONE_PROCESS").is_ok_and(|v| v == "1");
    let (_universe, comm) = init().expect("MPI initialisation (serialized threads)");
    let (p, sbox, walls) = match which {
        "tube" => tube(),
        "hopper" => hopper(path, rf),
        "cone" => cone(path, n_cone),
        other => {
            eprintln!("unknown system {other:?}: tube, hopper or cone");
            std::process::exit(2);
        }
    };
    let n = p.len();
    let settings = Settings {
        threads,
        ..Settings::default()
    };
    let mut sim = Simulation::new(p, sbox, LawParams::default(), settings).unwrap();
    for w in walls {
        sim.add_wall(w).unwrap();
    }
    // `HOPPERFLOW_MIN_GRAINS_PER_THREAD=0`: the threads even on a small system.
    if let Some(m) = std::env::var("HOPPERFLOW_MIN_GRAINS_PER_THREAD")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        sim.tune(|t| t.min_grains_per_thread = m).unwrap();
    }
    // `HOPPERFLOW_BLOCK_GRAINS=k`: work blocks of about k grains (many blocks on a small
    // system, so that sums cross blocks and slabs).
    if let Some(b) = std::env::var("HOPPERFLOW_BLOCK_GRAINS")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        sim.tune(|t| t.block_grains = b).unwrap();
    }
    let (rank, size) = {
        use dem::domain::slabs::Comm;
        (comm.rank(), comm.size())
    };
    if !one {
        sim.set_exchange(Box::new(Slabs::new(comm)));
    }
    let t0 = Instant::now();
    let mut loop_secs = 0.0;
    let run = sim.run(1).and_then(|_| {
        let t1 = Instant::now();
        let r = sim.run(steps);
        loop_secs = t1.elapsed().as_secs_f64();
        r
    });
    if let Err(e) = run {
        eprintln!("process {rank}: {e}");
        std::process::exit(1);
    }
    let secs = t0.elapsed().as_secs_f64();
    let held = sim.particles().len();
    let owned = sim.particles().owned().len();
    let all = sim.gather_particles();
    if let Some(pp) = all {
        let mut hash: u64 = 0xcbf29ce484222325;
        for v in pp.x.iter().chain(&pp.v).chain(&pp.omega).flatten() {
            hash = (hash ^ v.to_bits()).wrapping_mul(0x100000001b3);
        }
        let ranks = if one { 1 } else { size };
        println!(
            "{which} grains {n} (gathered {}) ranks {ranks} threads {threads} steps {} time {secs:.3} s builds {} (process 0: {owned} owned, {} ghosts)",
            pp.len(),
            steps + 1,
            sim.n_builds(),
            held - owned
        );
        println!("state hash {hash:016x}");
        println!("loop {loop_secs:.4} s for {steps} steps");
    }
}
