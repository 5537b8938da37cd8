//! Run the shared settled packing as a flowing hopper (plate removed, r_f = 3 d) and print
//! grain-steps per second. Usage:
//! `cargo run --release -p hopperflow-dem --example hopper_flow -- DATA_FILE [STEPS] [THREADS] [RF] [SKIN]`
//!
//! Also prints the time per phase and a hash of the final state's bits (two builds that must
//! agree bitwise print the same). Environment: `HOPPERFLOW_CHUNK=k` times runs of k steps and
//! prints the median one; `HOPPERFLOW_MARGIN_OF_SKIN=f` sets the contact candidates' margin
//! (`Tuning::candidate_margin`); `HOPPERFLOW_NO_SIMD`, `HOPPERFLOW_NO_AVX512` and
//! `HOPPERFLOW_AVX512` narrow the CPU paths the simulation times (see `dem::cpu`).

use dem::{LawParams, Settings, SimBox, Simulation};
use std::time::Instant;

#[path = "common/data.rs"]
mod data;
use data::read_data;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .map(String::as_str)
        .unwrap_or("../shared/reference/hopper_settled_N40000.data");
    let steps: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let rf: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let skin: f64 = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(0.2);
    let (p, bx) = read_data(path);
    let n = p.len();
    let sbox = SimBox::new(
        [bx[0], bx[2], bx[4]],
        [bx[1], bx[3], bx[5]],
        [false, false, true],
    )
    .unwrap();
    let settings = Settings {
        threads,
        skin,
        ..Settings::default()
    };
    let mut sim = Simulation::new(p, sbox, LawParams::default(), settings).unwrap();
    sim.add_wall(data::reference_hopper(rf)).unwrap();
    if let Some(m) = std::env::var("HOPPERFLOW_MARGIN_OF_SKIN")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        sim.tune(|t| t.candidate_margin = m).unwrap();
    }
    sim.run(1).unwrap();
    // With HOPPERFLOW_CHUNK=k the run is made of runs of k steps, each timed (the median
    // chunk is printed too: less moved by a noisy machine than the total).
    let chunk: u64 = std::env::var("HOPPERFLOW_CHUNK")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(steps);
    let mut chunks = Vec::new();
    let t0 = Instant::now();
    let mut done = 0;
    while done < steps {
        let k = chunk.min(steps - done);
        let tc = Instant::now();
        sim.run(k).unwrap();
        chunks.push(tc.elapsed().as_secs_f64() / k as f64);
        done += k;
    }
    let secs = t0.elapsed().as_secs_f64();
    chunks.sort_by(f64::total_cmp);
    println!(
        "median chunk {:.4} ms/step, lower quartile {:.4}",
        1e3 * chunks[chunks.len() / 2],
        1e3 * chunks[chunks.len() / 4]
    );
    println!(
        "grains {n} steps {steps} threads {threads} time {secs:.3} s grain-steps/s {:.4e} builds {} contacts {}",
        n as f64 * steps as f64 / secs,
        sim.n_builds(),
        sim.contacts().len()
    );
    // A hash of the final state's bits: two builds that should agree bitwise print the same.
    let mut hash: u64 = 0xcbf29ce484222325;
    let pp = sim.particles();
    for v in pp.x.iter().chain(&pp.v).chain(&pp.omega).flatten() {
        hash = (hash ^ v.to_bits()).wrapping_mul(0x100000001b3);
    }
    println!("state hash {hash:016x}");
    let t = sim.timings();
    let total = t.integrate + t.neighbor + t.pairs + t.gather + t.walls;
    println!(
        "per step (ms): integrate {:.3} neighbor {:.3} pairs {:.3} gather {:.3} walls {:.3} total {:.3}; builds {} candidate builds {}; force-phase idle {:.3} ms thread-time",
        1e3 * t.integrate / t.steps as f64,
        1e3 * t.neighbor / t.steps as f64,
        1e3 * t.pairs / t.steps as f64,
        1e3 * t.gather / t.steps as f64,
        1e3 * t.walls / t.steps as f64,
        1e3 * total / t.steps as f64,
        t.builds,
        t.candidate_builds,
        1e3 * t.force_idle / t.steps as f64
    );
    let trial: Vec<String> = dem::CpuPath::ALL
        .iter()
        .zip(t.cpu_trial)
        .filter(|(_, s)| !s.is_nan())
        .map(|(p, s)| format!("{} {:.3} ms", p.name(), 1e3 * s))
        .collect();
    println!(
        "keeping each run's start (to go back to after a failed step): {:.3} ms a run of {} steps",
        1e3 * t.keep_start / chunks.len() as f64,
        chunk
    );
    println!(
        "cpu path {} (trial, quickest force phase: {})",
        t.cpu_path.name(),
        if trial.is_empty() {
            "none".to_string()
        } else {
            trial.join(", ")
        }
    );
}
