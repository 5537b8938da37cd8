//! Determinism: the same input gives bitwise-identical results on 1 and 2 threads, and a run
//! continued from a snapshot restored into a fresh Simulation is bitwise identical to the
//! uninterrupted run.
//!
//! The system: ~3000 polydisperse frictional grains on a dense jittered lattice with random
//! velocities inside a `Wall::cylinder` standing on a `Wall::plane` floor, under gravity, so
//! that within a few hundred steps there are thousands of pair contacts, many of them sliding,
//! and hundreds of wall contacts.

mod common;
use common::*;
use dem::{Curvature, LawParams, SimBox, Simulation, Wall};

const R_CYL: f64 = 8.0;

fn walls() -> Vec<Wall> {
    vec![
        Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap(),
        Wall::cylinder([0.0, 0.0], R_CYL, 0.0, 40.0, 0.5, Curvature::Hertz).unwrap(),
    ]
}

fn poured(threads: usize) -> Simulation {
    let mut rng = SplitMix::new(2024);
    let a = 1.0; // lattice spacing: with R in [0.485, 0.5] the gaps are 0..0.03, closed within ~100 steps
    let mut grains = Vec::new();
    let nl = (R_CYL / a) as i64;
    let add = |x: V3, r: f64, rng: &mut SplitMix, grains: &mut Vec<Grain>| {
        let v = [rng.normal(), rng.normal(), rng.normal()];
        let w = [rng.normal(), rng.normal(), rng.normal()];
        let id = 10 + 3 * grains.len() as u64;
        grains.push(Grain {
            id,
            x,
            v,
            w,
            r,
            m: 8.0 * r * r * r,
        });
    };
    // A ring of grains 0.003 from the cylinder wall, and a lattice inside it.
    let rho_ring = R_CYL - 0.503;
    let n_ring = (2.0 * std::f64::consts::PI * rho_ring / 1.02) as usize;
    for iz in 0..20 {
        let z = 0.5 + iz as f64 * a;
        for k in 0..n_ring {
            let phi =
                2.0 * std::f64::consts::PI * (k as f64 + 0.5 * (iz % 2) as f64) / n_ring as f64;
            add(
                [rho_ring * phi.cos(), rho_ring * phi.sin(), z],
                0.5,
                &mut rng,
                &mut grains,
            );
        }
        for iy in -nl..=nl {
            for ix in -nl..=nl {
                let (x, y) = (ix as f64 * a + 0.25 * (iz % 2) as f64, iy as f64 * a);
                let r = rng.range(0.485, 0.5);
                if (x * x + y * y).sqrt() > rho_ring - 1.0 {
                    continue;
                }
                add([x, y, z], r, &mut rng, &mut grains);
            }
        }
    }
    let sbox = SimBox::new(
        [-R_CYL - 1.0, -R_CYL - 1.0, -1.0],
        [R_CYL + 1.0, R_CYL + 1.0, 40.0],
        [false; 3],
    )
    .unwrap();
    let set = dem::Settings {
        threads,
        ..settings(1e-4, 0.1, [0.0, 0.0, -1.0])
    };
    let mut s = sim(&grains, sbox, LawParams::default(), set);
    // Use every thread even for this small system (the engine would otherwise run it on
    // one, below its grains-per-thread threshold).
    s.tune(|t| t.min_grains_per_thread = 0).unwrap();
    for w in walls() {
        s.add_wall(w).unwrap();
    }
    s
}

type GrainState = (u64, V3, V3, V3, V3, V3);
type PairMem = (u64, u64, V3, f64, u64);
type WallMem = (u64, u64, u32, V3, f64);
type Fingerprint = (Vec<GrainState>, Vec<PairMem>, Vec<WallMem>);

/// Everything a run produces, by grain id, and the contact memory, sorted by key.
fn fingerprint(s: &Simulation) -> Fingerprint {
    let snap = s.snapshot();
    let mut pairs: Vec<_> = snap
        .pairs
        .iter()
        .map(|r| (r.id_a, r.id_b, r.hist.s, r.hist.impulse, r.hist.start_step))
        .collect();
    pairs.sort_by_key(|p| (p.0, p.1));
    let mut walls: Vec<_> = snap
        .walls
        .iter()
        .map(|r| (r.id, r.wall, r.facet, r.hist.s, r.hist.impulse))
        .collect();
    walls.sort_by_key(|w| (w.0, w.1, w.2));
    (state_by_id(s.particles()), pairs, walls)
}

fn bits(f: &Fingerprint) -> Vec<u64> {
    // Compare bit patterns, so that even -0.0 vs 0.0 or NaN payloads would count.
    let mut out = Vec::new();
    for g in &f.0 {
        out.push(g.0);
        for v in [g.1, g.2, g.3, g.4, g.5] {
            out.extend(v.iter().map(|c| c.to_bits()));
        }
    }
    for p in &f.1 {
        out.extend([p.0, p.1, p.3.to_bits(), p.4]);
        out.extend(p.2.iter().map(|c| c.to_bits()));
    }
    for w in &f.2 {
        out.extend([w.0, w.1, w.2 as u64, w.4.to_bits()]);
        out.extend(w.3.iter().map(|c| c.to_bits()));
    }
    out
}

#[test]
fn one_and_two_threads_agree_bitwise() {
    let steps = 500;
    let mut s1 = poured(1);
    let mut s2 = poured(2);
    assert_eq!((s1.threads(), s2.threads()), (1, 2));
    let t0 = std::time::Instant::now();
    s1.run(steps).unwrap();
    let t1 = t0.elapsed().as_secs_f64();
    s2.run(steps).unwrap();
    let t2 = t0.elapsed().as_secs_f64() - t1;
    let (f1, f2) = (fingerprint(&s1), fingerprint(&s2));
    let n = s1.particles().len();
    let sliding = s1
        .contacts()
        .iter()
        .filter(|c| norm(c.ft) >= 0.5 * c.fnorm.abs() * (1.0 - 1e-9) && c.fnorm > 0.0)
        .count();
    eprintln!(
        "determinism: {n} grains, {steps} steps: {} pair contacts ({sliding} at the Coulomb limit), \
         {} wall contacts, {} builds; 1 thread {t1:.2} s, 2 threads {t2:.2} s; bitwise equal: {}",
        f1.1.len(),
        f1.2.len(),
        s1.n_builds(),
        bits(&f1) == bits(&f2)
    );
    assert!(n > 2500, "a few thousand grains");
    // Sanity of the setup (not a tolerance): one pair contact per two or three grains, hundreds of them
    // sliding at the Coulomb limit, and grains on both walls.
    assert!(
        f1.1.len() > n / 3 && f1.2.len() > 10 && sliding > 100,
        "the system must be dense and frictional"
    );
    let on_walls: std::collections::BTreeSet<u64> = f1.2.iter().map(|w| w.1).collect();
    assert_eq!(
        on_walls.len(),
        2,
        "both walls must be touched: {on_walls:?}"
    );
    assert_eq!(f1.0.len(), f2.0.len());
    for (a, b) in f1.0.iter().zip(&f2.0) {
        assert_eq!(a, b, "grain state differs between 1 and 2 threads");
    }
    assert_eq!(f1.1, f2.1, "pair histories differ between 1 and 2 threads");
    assert_eq!(f1.2, f2.2, "wall histories differ between 1 and 2 threads");
    assert_eq!(bits(&f1), bits(&f2));
}

#[test]
fn many_small_blocks_agree_bitwise_on_one_two_and_three_threads() {
    // Blocks of 200 grains: about 20 blocks, each spilling into later ones, taken by the
    // threads in turn (the schedule's every path: a block combined by its own job or by a
    // source's, threads finishing apart). Every thread count must give the same bits.
    let steps = 300;
    let mut runs = Vec::new();
    for threads in [1, 2, 3] {
        let mut s = poured(threads);
        s.tune(|t| t.block_grains = 200).unwrap();
        s.set_record_intervals(true);
        s.run(steps).unwrap();
        let iv: Vec<(u64, u64, u64)> = s
            .take_intervals()
            .iter()
            .map(|c| (c.id, c.steps, c.step))
            .collect();
        runs.push((bits(&fingerprint(&s)), iv, s.particles().collisions.clone()));
    }
    assert!(!runs[0].1.is_empty(), "collisions must be recorded");
    assert!(
        runs[0] == runs[1],
        "1 and 2 threads differ with small blocks"
    );
    assert!(
        runs[0] == runs[2],
        "1 and 3 threads differ with small blocks"
    );
    // The setting must take effect: other blocks sum some contacts in another order, and
    // over a few hundred steps of a dense flow the last bits spread.
    let mut d = poured(1);
    d.run(steps).unwrap();
    assert!(
        bits(&fingerprint(&d)) != runs[0].0,
        "blocks of 200 grains gave the bits of the default blocks"
    );
    assert!(poured(1).tune(|t| t.block_grains = 0).is_err());
}

/// A periodic box of alike grains (the batch law's uniform path), dense enough for contacts
/// across every periodic face.
fn periodic_alike() -> Simulation {
    periodic_alike_on(1)
}

fn periodic_alike_on(threads: usize) -> Simulation {
    let mut rng = SplitMix::new(77);
    let l = 9.0;
    let mut grains = Vec::new();
    for iz in 0..9 {
        for iy in 0..9 {
            for ix in 0..9 {
                let x = [
                    ix as f64 + 0.5 + 0.02 * rng.normal(),
                    iy as f64 + 0.5 + 0.02 * rng.normal(),
                    iz as f64 + 0.5 + 0.02 * rng.normal(),
                ];
                let v = [rng.normal(), rng.normal(), rng.normal()];
                let w = [rng.normal(), rng.normal(), rng.normal()];
                grains.push(Grain::unit(5 + grains.len() as u64, x).with_v(v).with_w(w));
            }
        }
    }
    let sbox = SimBox::new([0.0; 3], [l; 3], [true; 3]).unwrap();
    let set = dem::Settings {
        threads,
        ..settings(1e-4, 0.1, [0.0; 3])
    };
    let mut s = sim(&grains, sbox, LawParams::default(), set);
    s.tune(|t| t.min_grains_per_thread = 0).unwrap();
    s
}

#[test]
fn vector_and_scalar_overlap_tests_agree_bitwise() {
    for (name, make) in [
        ("poured, polydisperse", (|| poured(1)) as fn() -> Simulation),
        ("periodic, alike", periodic_alike),
    ] {
        let mut a = make();
        let mut b = make();
        b.tune(|t| t.vector_overlap = false).unwrap();
        a.run(400).unwrap();
        b.run(400).unwrap();
        let (fa, fb) = (fingerprint(&a), fingerprint(&b));
        eprintln!(
            "{name}: {} grains, {} pair contacts, bitwise equal: {}",
            fa.0.len(),
            fa.1.len(),
            bits(&fa) == bits(&fb)
        );
        assert!(
            fa.1.len() > fa.0.len() / 3,
            "{name}: the system must be dense"
        );
        assert_eq!(
            bits(&fa),
            bits(&fb),
            "{name}: vector and scalar paths differ"
        );
    }
}

#[test]
fn every_cpu_path_and_the_timed_choice_agree_bitwise() {
    // Each path the CPU has, run throughout, and the default: the paths timed in turn on
    // the first steps, then the fastest (whichever it is, the same bits).
    for (name, make) in [
        ("poured, polydisperse", (|| poured(1)) as fn() -> Simulation),
        ("periodic, alike", periodic_alike),
    ] {
        let mut timed = make();
        timed.run(300).unwrap();
        let t = timed.timings();
        assert!(
            dem::CpuPath::ALL
                .iter()
                .zip(t.cpu_trial)
                .all(|(p, s)| s.is_nan() || p.supported()),
            "{name}: only paths the CPU has are timed"
        );
        let want = bits(&fingerprint(&timed));
        for path in dem::CpuPath::ALL.into_iter().filter(|p| p.supported()) {
            let mut s = make();
            s.tune(|t| t.cpu_path = Some(path)).unwrap();
            s.run(300).unwrap();
            assert_eq!(s.timings().cpu_path, path);
            assert_eq!(
                bits(&fingerprint(&s)),
                want,
                "{name}: {} differs",
                path.name()
            );
        }
    }
    // A path the CPU lacks is refused.
    if let Some(p) = dem::CpuPath::ALL.into_iter().find(|p| !p.supported()) {
        assert!(poured(1).tune(|t| t.cpu_path = Some(p)).is_err());
    }
}

#[test]
fn a_run_of_many_steps_is_bitwise_those_steps_run_one_by_one() {
    // Within a run, each step's force phase also runs the next step's drift, block by
    // block (a run's last step does not): 150 steps in one run must be 150 runs of one
    // step, flow-plane crossings included, for alike grains (the drift by components) and
    // polydisperse ones (grain by grain), on one and two threads.
    for (name, make) in [
        ("poured, polydisperse", poured as fn(usize) -> Simulation),
        ("periodic, alike", periodic_alike_on),
    ] {
        // Just below the first grain: its layer's grains moving down cross.
        let plane = make(1).particles().x[0][2] - 0.005;
        let mut runs = Vec::new();
        for (threads, one_by_one) in [(1, true), (1, false), (2, false)] {
            let mut s = make(threads);
            // (Small blocks: several per thread, combined by either thread.)
            s.tune(|t| t.block_grains = 100).unwrap();
            s.set_flow_plane(Some(plane)).unwrap();
            if one_by_one {
                for _ in 0..150 {
                    s.run(1).unwrap();
                }
            } else {
                s.run(150).unwrap();
            }
            let p = s.particles();
            runs.push((
                bits(&fingerprint(&s)),
                p.passes.clone(),
                s.n_passed(),
                p.collisions.clone(),
            ));
        }
        eprintln!("{name}: {} crossings of the plane", runs[0].2);
        assert!(runs[0].2 > 0, "{name}: grains must cross the plane");
        assert_eq!(runs[0], runs[1], "{name}: one run and step by step differ");
        assert_eq!(runs[1], runs[2], "{name}: one and two threads differ");
    }
}

#[test]
fn combining_blocks_inside_or_after_their_jobs_agrees_bitwise() {
    // A block's combine runs inside its job when the blocks it depends on are done, else in
    // a pass after: every block one way, then the other, on the periodic system (several
    // blocks, spills across them) and the poured one (walls), collision intervals recorded.
    for (name, make) in [
        ("poured, polydisperse", (|| poured(1)) as fn() -> Simulation),
        ("periodic, alike", periodic_alike),
    ] {
        let mut runs = Vec::new();
        for fused in [true, false] {
            let mut s = make();
            s.tune(|t| t.fused_combine = fused).unwrap();
            s.set_record_intervals(true);
            s.run(200).unwrap();
            let iv: Vec<(u64, u64, u64)> = s
                .take_intervals()
                .iter()
                .map(|c| (c.id, c.steps, c.step))
                .collect();
            let coll: Vec<u32> = s.particles().collisions.clone();
            runs.push((bits(&fingerprint(&s)), iv, coll));
        }
        eprintln!(
            "{name}: {} collision intervals, bitwise equal: {}",
            runs[0].1.len(),
            runs[0] == runs[1]
        );
        assert!(!runs[0].1.is_empty(), "{name}: collisions must be recorded");
        assert_eq!(
            runs[0], runs[1],
            "{name}: fused and deferred combines differ"
        );
    }
}

#[test]
fn contact_candidate_margin_does_not_change_results() {
    // The force pass tests only the pairs within a margin of touching, rebuilt from the
    // Verlet list as grains move: with a margin of 0.02 of the skin the candidates are
    // rebuilt every few steps, carrying their memory; with the whole skin, rarely.
    let mut runs = Vec::new();
    for fraction in [dem::neighbor::candidates::MARGIN_OF_SKIN, 0.02, 1.0] {
        let mut s = poured(1);
        s.tune(|t| t.candidate_margin = fraction).unwrap();
        s.run(300).unwrap();
        let t = s.timings();
        runs.push((fraction, t.candidate_builds, fingerprint(&s)));
    }
    for (fraction, builds, f) in &runs {
        eprintln!(
            "margin {fraction} of the skin: {builds} candidate rebuilds, {} pair contacts",
            f.1.len()
        );
    }
    assert!(
        runs[1].1 > 10,
        "the thin margin must rebuild the candidates often"
    );
    for (fraction, _, f) in &runs[1..] {
        assert_eq!(
            bits(f),
            bits(&runs[0].2),
            "margin {fraction} changed the results"
        );
    }
    let mut s = poured(1);
    for bad in [0.0, -1.0, 1.5, f64::NAN] {
        let e = s
            .tune(|t| t.candidate_margin = bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("candidate_margin"), "{e}");
    }
}

/// A still simple-cubic lattice of 6^3 alike grains at `spacing`, periodic, no gravity,
/// skin 0.2, with grains 7 and 100 (the fastest percent) shot along +x at `speed`.
fn shot_lattice(spacing: f64, speed: f64) -> Simulation {
    let mut grains = Vec::new();
    for iz in 0..6 {
        for iy in 0..6 {
            for ix in 0..6 {
                let x = [
                    (ix as f64 + 0.5) * spacing,
                    (iy as f64 + 0.5) * spacing,
                    (iz as f64 + 0.5) * spacing,
                ];
                let k = grains.len();
                let v = if k == 7 || k == 100 {
                    [speed, 0.0, 0.0]
                } else {
                    [0.0; 3]
                };
                grains.push(Grain::unit(1 + k as u64, x).with_v(v));
            }
        }
    }
    let sbox = SimBox::new([0.0; 3], [6.0 * spacing; 3], [true; 3]).unwrap();
    sim(
        &grains,
        sbox,
        LawParams::default(),
        settings(1e-4, 0.2, [0.0; 3]),
    )
}

#[test]
fn the_fastest_grains_are_exempt_from_the_candidates_speed_limit() {
    // A still lattice with gaps of 0.08 (between the candidates' margin, 0.05, and half the
    // skin, 0.1) and two grains shot at a neighbor: they close the gap in 400 steps, before
    // the Verlet list or the travel bound of the still grains calls for a rebuild. The two
    // are the fastest percent, exempt from the speed limit: their contacts are found only
    // because all their Verlet pairs are candidates. The neighbors they hit then break the
    // limit (set from still grains) and must rebuild the candidates at once to find their
    // own next neighbors in time. The whole skin as margin (every Verlet pair a candidate)
    // must agree bitwise.
    const STEPS: u64 = 950;
    let mut runs = Vec::new();
    for fraction in [dem::neighbor::candidates::MARGIN_OF_SKIN, 1.0] {
        let mut s = shot_lattice(1.08, 2.0);
        s.tune(|t| t.candidate_margin = fraction).unwrap();
        s.run(STEPS).unwrap();
        let t = s.timings();
        assert_eq!(t.builds, 0, "no Verlet rebuild in the run");
        let hits: u32 = s.particles().collisions.iter().sum();
        eprintln!("margin {fraction} of the skin: {hits} collisions");
        assert!(hits >= 8, "the shot grains' neighbors must hit theirs");
        runs.push(fingerprint(&s));
    }
    assert_eq!(
        bits(&runs[0]),
        bits(&runs[1]),
        "the exempt grains' contacts differ"
    );
}

#[test]
fn exempt_grains_far_from_their_place_rebuild_the_verlet_list() {
    // Still grains 0.3 apart and two shot at a neighbor at speed 5: they are the exempt
    // ones, and the still grains' bound leaves the drift's test of the displacement to the
    // test of the exempt grains after it. It must rebuild the Verlet list when a shot grain
    // has gone half the skin (0.1, step 200), so that the pair it closes (at step 600) is
    // in the list; the still grains alone would not rebuild it before step 980.
    let mut s = shot_lattice(1.3, 5.0);
    s.run(900).unwrap();
    let hits: u32 = s.particles().collisions.iter().sum();
    eprintln!("{hits} collisions, {} Verlet builds", s.timings().builds);
    assert!(hits >= 4, "the shot grains must hit their neighbors");
}

#[test]
fn snapshot_restore_continues_bitwise() {
    let n = 150;
    let mut a = poured(1);
    a.run(n).unwrap();
    let snap = a.snapshot();
    a.run(n).unwrap();

    // A fresh Simulation (built from different grains on purpose: restore must replace them),
    // with the same walls added in the same order.
    let mut b = poured(1);
    b.run(7).unwrap();
    let n_live = snap.pairs.len();
    b.restore(snap).unwrap();
    b.run(n).unwrap();
    let (fa, fb) = (fingerprint(&a), fingerprint(&b));
    eprintln!(
        "snapshot/restore: {n_live} live pair contacts in the snapshot at step {n}; after {n} more \
         steps: step {} vs {}, bitwise equal: {}",
        a.step_count(),
        b.step_count(),
        bits(&fa) == bits(&fb)
    );
    assert!(n_live > 1000, "the snapshot must carry contact history");
    assert_eq!(a.step_count(), b.step_count());
    assert_eq!(a.time().to_bits(), b.time().to_bits());
    for (x, y) in fa.0.iter().zip(&fb.0) {
        assert_eq!(x, y, "grain state differs after restore");
    }
    assert_eq!(fa.1, fb.1, "pair histories differ after restore");
    assert_eq!(fa.2, fb.2, "wall histories differ after restore");
    assert_eq!(bits(&fa), bits(&fb));
}

/// A snapshot taken before the first step (needs_setup, no contact memory) restored into a
/// Simulation that has already run must continue exactly like a fresh run from that snapshot:
/// no contact memory of the earlier run may leak into it.
#[test]

fn restore_of_an_initial_snapshot_into_a_used_simulation() {
    let make = || {
        let lawp = LawParams::default();
        let delta = static_overlap_flat(lawp.kn, 0.5, 1.0);
        let g = Grain::unit(1, [0.0, 0.0, 0.5 - delta]);
        let sbox = SimBox::new([-20.0; 3], [20.0; 3], [false; 3]).unwrap();
        let mut s = sim(&[g], sbox, lawp, settings(1e-4, 0.1, [0.2, 0.0, -1.0]));
        s.add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
            .unwrap();
        s
    };
    let fresh = make();
    let snap0 = fresh.snapshot();
    assert!(snap0.needs_setup && snap0.walls.is_empty());
    let mut used = make();
    used.run(2000).unwrap(); // loads the floor contact's tangential spring
    let mut a = make();
    a.restore(snap0.clone()).unwrap();
    used.restore(snap0).unwrap();
    a.run(100).unwrap();
    used.run(100).unwrap();
    let (fa, fb) = (fingerprint(&a), fingerprint(&used));
    eprintln!(
        "initial snapshot restored: fresh wall history {:?}, used {:?}",
        fa.2, fb.2
    );
    assert_eq!(fa.2, fb.2, "wall history leaked from the earlier run");
    assert_eq!(fa.0, fb.0);
}

/// The rolling histories of a run's contacts (pairs, then walls, sorted by key), as bits.
fn roll_bits(s: &Simulation) -> (Vec<u64>, usize) {
    let snap = s.snapshot();
    let mut pairs: Vec<_> = snap
        .pairs
        .iter()
        .map(|r| (r.id_a, r.id_b, r.hist.roll))
        .collect();
    pairs.sort_by_key(|p| (p.0, p.1));
    let mut walls: Vec<_> = snap
        .walls
        .iter()
        .map(|r| (r.id, r.wall, r.facet, r.hist.roll))
        .collect();
    walls.sort_by_key(|w| (w.0, w.1, w.2));
    let rolls = pairs.iter().map(|p| p.2).chain(walls.iter().map(|w| w.3));
    let nonzero = rolls
        .clone()
        .filter(|r| r.iter().any(|&c| c != 0.0))
        .count();
    (rolls.flatten().map(|c| c.to_bits()).collect(), nonzero)
}

#[test]
fn a_law_with_rolling_resistance_agrees_bitwise_across_paths_threads_margins_and_restore() {
    // Rolling resistance runs beside the vector law on every CPU path (pairs) and on the
    // scalar wall path; its history travels with candidate rebuilds, neighbor builds and
    // snapshots.
    let rolling = LawParams {
        rolling: dem::Rolling::Sds {
            k: 300.0,
            gamma: 2.0,
            mu: 0.05,
        },
        ..LawParams::default()
    };
    let make = |threads: usize| {
        let mut s = poured(threads);
        s.set_law(rolling).unwrap();
        s
    };
    let n = 150;
    let mut reference = make(1);
    reference.run(n).unwrap();
    let snap = reference.snapshot();
    reference.run(n).unwrap();
    let want = (bits(&fingerprint(&reference)), roll_bits(&reference));
    assert!(
        want.1 .1 > 100,
        "rolling histories must be live ({})",
        want.1 .1
    );
    let mut plain = poured(1);
    plain.run(2 * n).unwrap();
    assert_ne!(
        bits(&fingerprint(&plain)),
        want.0,
        "rolling must change the run"
    );

    let mut runs: Vec<(String, Simulation)> = Vec::new();
    let mut two = make(2);
    two.run(2 * n).unwrap();
    runs.push(("2 threads".into(), two));
    for path in dem::CpuPath::ALL.into_iter().filter(|p| p.supported()) {
        let mut s = make(1);
        s.tune(|t| t.cpu_path = Some(path)).unwrap();
        s.run(2 * n).unwrap();
        runs.push((path.name().to_string(), s));
    }
    let mut thin = make(1);
    thin.tune(|t| t.candidate_margin = 0.02).unwrap();
    thin.run(2 * n).unwrap();
    assert!(thin.timings().candidate_builds > 10);
    runs.push(("margin 0.02".into(), thin));
    let mut restored = make(1);
    restored.run(7).unwrap();
    restored.restore(snap).unwrap();
    restored.run(n).unwrap();
    runs.push(("restored".into(), restored));
    let differ: Vec<String> = runs
        .iter()
        .filter_map(|(name, s)| {
            let got = (bits(&fingerprint(s)), roll_bits(s));
            (got != want).then(|| {
                format!(
                    "{name} (state {}, rolling {})",
                    if got.0 == want.0 { "same" } else { "differs" },
                    if got.1 == want.1 { "same" } else { "differs" }
                )
            })
        })
        .collect();
    assert!(
        differ.is_empty(),
        "differ from the 1-thread run: {differ:?}"
    );
}
