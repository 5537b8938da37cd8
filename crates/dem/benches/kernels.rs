//! Criterion benchmarks of the engine's kernels on a dense periodic FCC packing (12 touching
//! neighbours per grain): one full step (forces + integration) and one neighbor-list build;
//! and the contact law on one batch of 64 contacts, 7 of them sliding.
//! `cargo bench -p hopperflow-dem --bench kernels`.

use criterion::{criterion_group, criterion_main, Criterion};
use dem::contact::batch::{Batch, BATCH};
use dem::cpu::Kernels;
use dem::neighbor::build_half_list;
use dem::{LawParams, Particles, Settings, SimBox, Simulation};

fn fcc(cells: usize, nn: f64) -> (Vec<[f64; 3]>, f64) {
    let a = nn * 2f64.sqrt();
    let base = [
        [0.0, 0.0, 0.0],
        [0.5, 0.5, 0.0],
        [0.5, 0.0, 0.5],
        [0.0, 0.5, 0.5],
    ];
    let mut x = Vec::new();
    for i in 0..cells {
        for j in 0..cells {
            for k in 0..cells {
                for b in &base {
                    x.push([
                        (i as f64 + b[0]) * a,
                        (j as f64 + b[1]) * a,
                        (k as f64 + b[2]) * a,
                    ]);
                }
            }
        }
    }
    (x, cells as f64 * a)
}

fn system(cells: usize, threads: usize) -> Simulation {
    let (x, l) = fcc(cells, 0.999);
    let n = x.len();
    // Small deterministic velocities so the contacts slide and the history matters.
    let v: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let s = (k as f64 * 0.618_033_988_75).fract() - 0.5;
            [0.01 * s, -0.007 * s, 0.005 * s]
        })
        .collect();
    let p = Particles::new(
        (1..=n as u64).collect(),
        x,
        v,
        vec![[0.0; 3]; n],
        vec![0.5; n],
        vec![1.0; n],
    )
    .unwrap();
    let b = SimBox::new([0.0; 3], [l; 3], [true; 3]).unwrap();
    let set = Settings {
        gravity: [0.0; 3],
        threads,
        ..Settings::default()
    };
    let mut sim = Simulation::new(p, b, LawParams::default(), set).unwrap();
    sim.run(1).unwrap();
    sim
}

fn kernels(c: &mut Criterion) {
    let mut g = c.benchmark_group("fcc_13500");
    g.sample_size(20);
    for threads in [1, 2] {
        let mut sim = system(15, threads);
        g.bench_function(format!("step_{threads}_thread"), |bch| {
            bch.iter(|| sim.run(1).unwrap())
        });
    }
    let sim = system(15, 1);
    let p = sim.particles();
    let b = *sim.sim_box();
    g.bench_function("neighbor_build", |bch| {
        bch.iter(|| build_half_list(&b, &p.x, &p.radius, 0.2))
    });
    g.finish();
}

/// One batch of alike grains (the hopper's: R = 0.5, m = 0.52) with overlaps up to 1e-3 d,
/// random relative motion and small tangential springs, every tenth large enough to slide.
#[allow(clippy::needless_range_loop)] // lanes and axes index several arrays
fn batch() -> Batch {
    let mut seed = 7u64;
    let mut next = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut b = Batch::default();
    for k in 0..BATCH {
        let dir = [next(), next(), next()];
        let nd = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
        let r = 1.0 - 0.001 * (next() + 0.5);
        let amp = if k % 10 == 3 { 1e-2 } else { 1e-5 };
        for a in 0..3 {
            b.del[a][k] = dir[a] / nd * r;
            b.vr[a][k] = 0.01 * next();
            b.wsum[a][k] = 0.01 * next();
            b.s[a][k] = amp * next();
        }
        b.rsq[k] = r * r;
        b.radsum[k] = 1.0;
        (b.ri[k], b.rj[k], b.mi[k], b.mj[k]) = (0.5, 0.5, 0.52, 0.52);
    }
    b.n = BATCH;
    b
}

fn law(c: &mut Criterion) {
    let law = LawParams::default();
    let input = batch();
    let mut b = input.clone();
    c.bench_function("law_batch_64", |bch| {
        bch.iter(|| {
            // The history as it was, so that every evaluation sees the same contacts.
            b.s = std::hint::black_box(input.s);
            b.evaluate(
                &law,
                law.mu,
                1e-4,
                true,
                Some((0.5, 0.52)),
                0.1,
                Kernels::preferred(),
            );
            std::hint::black_box(&mut b);
        })
    });
}

criterion_group!(benches, kernels, law);
criterion_main!(benches);
