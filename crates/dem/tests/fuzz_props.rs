//! Fuzz-style properties of the engine's public API (proptest; cargo-fuzz needs nightly):
//!
//! - construction (`Particles::new`, `SimBox::new`, `Simulation::new`, every `Wall`
//!   constructor, `add_wall`, `set_dt`, `set_law`, ...) with any numbers, NaN, infinities,
//!   denormals, extreme magnitudes, duplicate ids or mismatched lengths, returns `Ok` or a
//!   `DemError` and never panics;
//! - a run of grains that start inside the box, with any law and timestep that resolves a
//!   collision at the speeds given, returns `Ok` or `DemError::Unstable` and never panics, and
//!   a snapshot taken before it restores and continues bitwise;
//! - regressions of engine bugs found this way (fixed in 3f213ed): at d62d9c3 `SimBox::wrap`
//!   moved a coordinate back one box length per loop iteration, so a grain far outside a
//!   periodic box (from the input, or carried there by a runaway velocity) hung the run, and
//!   the image counter overflowed on the way;
//! - an `#[ignore]`d test of an open one (`-- --ignored`): a timestep far too large for the
//!   stiffness throws grains apart without any check firing.

mod common;
use common::*;
use dem::{Curvature, DemError, LawParams, Particles, Settings, SimBox, Simulation, Wall};
use proptest::prelude::*;
use std::sync::mpsc;
use std::time::Duration;

fn extreme() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -10.0..10.0f64,
        1 => 1e-6..1e6f64,
        1 => prop_oneof![
            Just(0.0),
            Just(-0.0),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(f64::MAX),
            Just(-f64::MAX),
            Just(f64::MIN_POSITIVE),
            Just(5e-324),
            Just(1e300),
            Just(-1e300),
        ],
    ]
}

fn v3() -> impl Strategy<Value = V3> {
    [extreme(), extreme(), extreme()]
}

fn curvature() -> impl Strategy<Value = Curvature> {
    prop_oneof![
        Just(Curvature::Flat),
        Just(Curvature::Hertz),
        Just(Curvature::Lammps)
    ]
}

/// Every wall constructor with arbitrary numbers: Ok or Err, no panic.
fn any_wall() -> impl Strategy<Value = dem::Result<Wall>> {
    prop_oneof![
        (v3(), v3(), extreme()).prop_map(|(p, n, mu)| Wall::plane(p, n, mu)),
        (
            [extreme(), extreme()],
            extreme(),
            extreme(),
            extreme(),
            extreme(),
            curvature()
        )
            .prop_map(|(a, r, lo, hi, mu, c)| Wall::cylinder(a, r, lo, hi, mu, c)),
        (
            [extreme(), extreme()],
            extreme(),
            extreme(),
            extreme(),
            extreme(),
            extreme(),
            curvature()
        )
            .prop_map(|(a, r0, r1, lo, hi, mu, c)| Wall::cone(a, r0, r1, lo, hi, mu, c)),
        (
            [extreme(), extreme()],
            [extreme(), extreme(), extreme(), extreme(), extreme()],
            extreme(),
            curvature()
        )
            .prop_map(|(a, g, mu, c)| Wall::hopper(a, g[0], g[1], g[2], g[3], g[4], mu, c)),
        (
            [extreme(), extreme()],
            prop::collection::vec([extreme(), extreme()], 0..5),
            extreme(),
            curvature()
        )
            .prop_map(|(a, prof, mu, c)| Wall::revolution(a, prof, mu, c)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::Direct(
            "tests/proptest-regressions/fuzz_props.txt",
        ))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn construction_never_panics(
        ids in prop::collection::vec(0u64..6, 0..6),
        xs in prop::collection::vec(v3(), 0..7),
        vs in prop::collection::vec(v3(), 0..7),
        radius in prop::collection::vec(extreme(), 0..7),
        mass in prop::collection::vec(extreme(), 0..7),
        lo in v3(),
        hi in v3(),
        periodic in [any::<bool>(), any::<bool>(), any::<bool>()],
        law in [extreme(), extreme(), extreme(), extreme(), extreme()],
        set in [extreme(), extreme(), extreme()],
        gravity in v3(),
        walls in prop::collection::vec(any_wall(), 0..3),
    ) {
        let n = ids.len();
        let omega = vec![[0.0; 3]; xs.len().min(n + 1)];
        let parts = Particles::new(ids, xs, vs, omega, radius, mass);
        let sbox = SimBox::new(lo, hi, periodic);
        let law = LawParams { kn: law[0], kt: law[1], gamma_n: law[2], gamma_t: law[3], mu: law[4], ..LawParams::default() };
        let settings = Settings { dt: set[0], skin: set[1], gravity, max_overlap: set[2], threads: 1 };
        let _ = law.validate();
        let _ = settings.validate();
        if let (Ok(p), Ok(b)) = (parts, sbox) {
            if let Ok(mut sim) = Simulation::new(p, b, law, settings) {
                for w in walls.into_iter().flatten() {
                    let _ = sim.add_wall(w);
                }
                let _ = sim.set_dt(set[1]);
                let _ = sim.set_gravity(gravity);
                let _ = sim.set_law(LawParams { kn: set[2], ..law });
                let _ = sim.remove_wall(7);
                let _ = sim.snapshot();
            }
        }
    }

    #[test]
    fn runs_from_inside_the_box_are_ok_or_unstable(
        seed in any::<u64>(),
        n in 1usize..7,
        periodic in [any::<bool>(), any::<bool>(), any::<bool>()],
        side in 2.0..12.0f64,
        r_lo in 0.05..0.6f64,
        speed in 0.0..50.0f64,
        kn in 1.0e2..1.0e7f64,
        gamma_n in 0.0..1.0e3f64,
        mu in 0.0..2.0f64,
        max_overlap in 0.01..0.5f64,
        floor in any::<bool>(),
    ) {
        let mut rng = SplitMix::new(seed);
        let grains: Vec<Grain> = (0..n)
            .map(|k| Grain {
                id: 10 + 3 * k as u64,
                x: [rng.range(0.0, side), rng.range(0.0, side), rng.range(0.0, side)],
                v: [speed * rng.normal(), speed * rng.normal(), speed * rng.normal()],
                w: [rng.normal(), rng.normal(), rng.normal()],
                r: rng.range(r_lo, 0.6),
                m: rng.range(0.1, 10.0),
            })
            .collect();
        let law = LawParams { kn, kt: 2.0 / 7.0 * kn, gamma_n, gamma_t: 0.0, mu, ..LawParams::default() };
        // A timestep that resolves the fastest head-on collision of the lightest pair in 20 steps.
        let vmax = 3.0 * speed.max(1.0) * 3f64.sqrt() + 2.0 * side;
        let tc = dem::contact::hertz_contact_time(&law, r_lo, r_lo, 0.1, 0.1, vmax);
        let set = Settings { dt: tc / 20.0, skin: 0.2, gravity: [0.0, 0.0, -1.0], max_overlap, threads: 1 };
        let sbox = SimBox::new([0.0; 3], [side; 3], periodic).unwrap();
        let mut sim = match Simulation::new(particles(&grains), sbox, law, set) {
            Ok(s) => s,
            Err(DemError::BoxTooSmall { .. }) => return Ok(()),
            Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e}"))),
        };
        if floor {
            sim.add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], mu).unwrap()).unwrap();
        }
        let snap = sim.snapshot();
        let first = sim.run(40);
        match &first {
            Ok(()) | Err(DemError::Unstable { .. }) => {}
            Err(e) => return Err(TestCaseError::fail(format!("run: unexpected error {e}"))),
        }
        // Bitwise again from the snapshot taken before the run.
        let mut again = Simulation::new(particles(&grains), sbox, law, set).unwrap();
        if floor {
            again.add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], mu).unwrap()).unwrap();
        }
        again.restore(snap).unwrap();
        let second = again.run(40);
        prop_assert_eq!(first.is_ok(), second.is_ok());
        if first.is_ok() {
            prop_assert_eq!(sim.particles(), again.particles());
        }
    }
}

/// Run `f` on its own thread; `None` if it has not finished after `secs` (it is then left
/// running: these are regression tests of hangs).
fn within<T: Send + 'static>(secs: u64, f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(secs)).ok()
}

fn one_grain_periodic_z(z: f64, vz: f64) -> Simulation {
    let g = [Grain::unit(1, [0.0, 0.0, z]).with_v([0.0, 0.0, vz])];
    let sbox = SimBox::new([-5.0, -5.0, 0.0], [5.0, 5.0, 10.0], [false, false, true]).unwrap();
    sim(
        &g,
        sbox,
        law(50.0, 0.5),
        settings(1e-4, 0.2, [0.0, 0.0, -1.0]),
    )
}

#[test]
fn far_outside_a_periodic_box_does_not_hang() {
    let done = within(5, || {
        let mut s = one_grain_periodic_z(1e300, 0.0);
        s.run(1).map(|_| s.particles().x[0][2])
    });
    assert!(
        done.is_some(),
        "run(1) of a grain at z = 1e300 in a periodic box did not return in 5 s"
    );
}

#[test]
fn runaway_grain_is_reported_not_hung() {
    let done = within(5, || one_grain_periodic_z(5.0, 1e308).run(3));
    match done {
        None => panic!("run(3) of a grain at vz = 1e308 did not return in 5 s"),
        Some(r) => assert!(matches!(r, Err(DemError::Unstable { .. })), "{r:?}"),
    }
}

#[test]
fn wrapping_keeps_the_unwrapped_position() {
    // Either the grain is wrapped and its unwrapped position kept, or the run refuses it with
    // an error; never a silently wrong image counter.
    let done = within(120, || {
        let mut s = one_grain_periodic_z(3e10, 0.0);
        s.set_gravity([0.0; 3]).unwrap();
        s.run(1).map(|_| {
            let p = s.particles();
            p.x[0][2] + p.image[0][2] as f64 * 10.0
        })
    });
    match done.expect("did not return in 120 s") {
        Ok(u) => assert!((u - 3e10).abs() < 1.0, "unwrapped z = {u}, expected 3e10"),
        Err(e) => assert!(e.to_string().contains("grain id 1"), "{e}"),
    }
}

#[test]

fn timestep_far_too_large_is_reported() {
    // Two unit grains overlapping by 0.05 d and closing at 2 sqrt(gd), dt = 0.02 tau: a
    // collision lasts ~1e-2 tau, i.e. half a step. They fly apart at ~1e3 sqrt(gd).
    let g = [
        Grain::unit(1, [0.0, 0.0, 5.0]).with_v([1.0, 0.0, 0.0]),
        Grain::unit(2, [0.95, 0.0, 5.0]).with_v([-1.0, 0.0, 0.0]),
    ];
    let mut s = sim(
        &g,
        big_box(),
        law(50.0, 0.5),
        settings(0.02, 0.2, [0.0, 0.0, 0.0]),
    );
    let r = s.run(50);
    let v = s
        .particles()
        .v
        .iter()
        .map(|v| v[0].abs())
        .fold(0.0, f64::max);
    assert!(
        matches!(r, Err(DemError::Unstable { .. })),
        "run(50) returned {r:?}; fastest grain now at {v:.3e} sqrt(gd)"
    );
}
