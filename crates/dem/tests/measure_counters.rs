//! On-the-fly counters the measurements need: grains through the flow plane, collisions per
//! grain and the times between them; and snapshots that carry walls, law and counters.

mod common;

use common::*;
use dem::{SimBox, Simulation, Wall};

/// Grains dropped through z = 0 in free fall: every grain crosses once, at the step its
/// trajectory z(t) = z0 - t^2/2 predicts.
#[test]
fn flow_plane_counts_each_crossing_once() {
    let grains: Vec<Grain> = (0..20)
        .map(|k| Grain::unit(k + 1, [2.0 * (k as f64) - 20.0, 0.0, 0.5 + 0.05 * k as f64]))
        .collect();
    let mut s = sim(
        &grains,
        big_box(),
        law(50.0, 0.5),
        settings(1e-3, 0.2, [0.0, 0.0, -1.0]),
    );
    s.set_flow_plane(Some(0.0)).unwrap();
    // The highest grain (z0 = 1.45) reaches z = 0 at t = sqrt(2.9) = 1.703.
    s.run(1600).unwrap();
    let done_early = s.n_passed();
    s.run(400).unwrap();
    let p = s.particles();
    eprintln!(
        "crossed after 1.6 tau: {done_early}, after 2.0 tau: {}",
        s.n_passed()
    );
    assert_eq!(s.n_passed(), 20);
    assert!(done_early < 20, "the slowest grains cross after t = 1.6");
    assert!(p.passes.iter().all(|&c| c == 1), "{:?}", p.passes);
}

/// A grain bouncing on a floor: each landing is one collision with the floor (walls are not
/// counted) ... so use two grains: a grain dropped onto another resting on the floor; each
/// bounce begins one grain-grain collision for both, and the recorded interval equals the
/// steps between the starts of successive contacts.
#[test]
fn collisions_and_intervals_are_counted_per_grain() {
    let bottom = Grain::unit(1, [0.0, 0.0, 0.5]);
    let top = Grain::unit(2, [0.0, 0.0, 2.0]);
    // Elastic enough to bounce several times: low damping.
    let mut s = sim(
        &[bottom, top],
        big_box(),
        law(5.0, 0.0),
        settings(1e-4, 0.2, [0.0, 0.0, -1.0]),
    );
    s.add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.0).unwrap())
        .unwrap();
    s.set_record_intervals(true);
    s.set_record_ended(true);
    s.run(60_000).unwrap();
    let ended: Vec<_> = s.take_ended().into_iter().filter(|e| !e.is_wall).collect();
    let iv = s.take_intervals();
    let p = s.particles();
    let (kb, kt) = (index_of(p, 1), index_of(p, 2));
    eprintln!(
        "collisions bottom {} top {}, ended grain-grain contacts {}, intervals {:?}",
        p.collisions[kb],
        p.collisions[kt],
        ended.len(),
        iv.iter().map(|c| c.steps).collect::<Vec<_>>()
    );
    assert!(ended.len() >= 2, "several bounces expected");
    // Each grain-grain contact that began is one collision of each grain.
    let live = s.contacts().len() as u32;
    assert_eq!(p.collisions[kb], ended.len() as u32 + live);
    assert_eq!(p.collisions[kt], p.collisions[kb]);
    // Intervals: both grains, one per collision after the first, equal to the differences
    // of the recorded start steps.
    let starts: Vec<u64> = ended.iter().map(|e| e.start_step).collect();
    let expect: Vec<u64> = starts.windows(2).map(|w| w[1] - w[0]).collect();
    let top_iv: Vec<u64> = iv.iter().filter(|c| c.id == 2).map(|c| c.steps).collect();
    assert_eq!(&top_iv[..expect.len()], &expect[..]);
    s.reset_collision_counters();
    assert!(s.particles().collisions.iter().all(|&c| c == 0));
}

/// A snapshot restored into a Simulation with no walls brings its walls, law, settings and
/// counters, and continues bitwise.
#[test]
fn snapshot_carries_walls_law_and_counters() {
    // A loose lattice column (3 x 3 per layer, 1.1 d apart) with small random jitter.
    let mut rng = SplitMix::new(7);
    let grains: Vec<Grain> = (0..198u64)
        .map(|k| {
            let (i, j, l) = (
                (k % 3) as f64 - 1.0,
                ((k / 3) % 3) as f64 - 1.0,
                (k / 9) as f64,
            );
            Grain::unit(
                k + 1,
                [
                    1.1 * i + rng.range(-0.02, 0.02),
                    1.1 * j + rng.range(-0.02, 0.02),
                    0.6 + 1.1 * l,
                ],
            )
        })
        .collect();
    let make = || {
        sim(
            &grains,
            big_box(),
            law(50.0, 0.5),
            settings(1e-4, 0.2, [0.0, 0.0, -1.0]),
        )
    };
    let mut a = make();
    a.add_wall(Wall::cylinder([0.0, 0.0], 2.5, -1.0, 100.0, 0.5, dem::Curvature::Hertz).unwrap())
        .unwrap();
    let plate = a
        .add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
        .unwrap();
    a.set_flow_plane(Some(0.3)).unwrap();
    a.run(3000).unwrap();
    a.remove_wall(plate).unwrap();
    a.run(3000).unwrap();
    let snap = a.snapshot();
    let mut b: Simulation = make();
    b.restore(snap).unwrap();
    assert_eq!(b.walls().len(), 1);
    a.run(4000).unwrap();
    b.run(4000).unwrap();
    eprintln!("passed the flow plane: {}", a.n_passed());
    assert!(a.n_passed() > 0, "grains fall out of the open cylinder");
    assert_eq!(a.n_passed(), b.n_passed());
    assert_eq!(state_by_id(a.particles()), state_by_id(b.particles()));
    assert_eq!(a.particles().passes, b.particles().passes);
    assert_eq!(a.particles().collisions, b.particles().collisions);
}

/// The reflecting top: grains thrown up through the top of a box periodic in z come back
/// down at the top (their height mirrored, the vertical velocity reversed) where without it
/// they wrap to the bottom; grains falling out of the bottom still come back at the top; a
/// snapshot carries the setting, and a run continued from one is the same as the whole run.
#[test]
fn reflecting_top_keeps_grains_thrown_up_in_the_box() {
    let sbox = || SimBox::new([-5.0, -5.0, 0.0], [5.0, 5.0, 20.0], [false, false, true]).unwrap();
    let grains = [
        Grain::unit(1, [-2.0, 0.0, 19.0]).with_v([0.0, 0.0, 3.0]),
        Grain::unit(2, [2.0, 0.0, 1.0]).with_v([0.0, 0.0, -3.0]),
    ];
    let make = |on: bool| {
        let mut s = sim(
            &grains,
            sbox(),
            law(50.0, 0.5),
            settings(1e-3, 0.2, [0.0, 0.0, -1.0]),
        );
        s.set_reflect_top(on);
        s
    };
    let (mut off, mut on) = (make(false), make(true));
    assert!(on.reflect_top() && !off.reflect_top());
    off.run(1000).unwrap();
    on.run(500).unwrap();
    let snap = on.snapshot();
    assert!(snap.reflect_top);
    on.run(500).unwrap();
    let z_of = |s: &Simulation, id: u64| {
        let p = s.particles();
        let k = index_of(p, id);
        (p.x[k][2] + f64::from(p.image[k][2]) * 20.0, p.v[k][2])
    };
    // Grain 1 at z = 19 with v = 3 under g = 1 reaches the top at t0 = 3 - sqrt 7 rising at
    // sqrt 7; reflected, it falls from there for 1 - t0 = sqrt 7 - 2: at 1 tau it is at
    // 20 - sqrt 7 (sqrt 7 - 2) - (sqrt 7 - 2)^2 / 2 = 18.083, falling at 2 sqrt 7 - 2 (without
    // the reflection, unwrapped at 19 + 3 - 1/2 = 21.5, rising at 2).
    let s7 = 7f64.sqrt();
    let (z_ref, v_ref) = (
        20.0 - s7 * (s7 - 2.0) - 0.5 * (s7 - 2.0).powi(2),
        2.0 - 2.0 * s7,
    );
    let (z_on, v_on) = z_of(&on, 1);
    let (z_off, v_off) = z_of(&off, 1);
    eprintln!("reflected: z {z_on} v {v_on}; periodic: z {z_off} v {v_off}");
    assert!(
        (z_on - z_ref).abs() < 0.01 && (v_on - v_ref).abs() < 0.01,
        "{z_on} {v_on}"
    );
    assert!(
        (z_off - 21.5).abs() < 0.01 && (v_off - 2.0).abs() < 0.01,
        "{z_off} {v_off}"
    );
    // Grain 2 falls out of the bottom and comes back at the top either way.
    assert_eq!(z_of(&on, 2), z_of(&off, 2));
    assert!(z_of(&on, 2).0 < 0.0 && on.particles().x[index_of(on.particles(), 2)][2] > 15.0);
    // Continued from the snapshot: the same state, bitwise.
    let mut again = make(false);
    again.restore(snap).unwrap();
    assert!(again.reflect_top());
    again.run(500).unwrap();
    assert_eq!(again.particles().x, on.particles().x);
    assert_eq!(again.particles().v, on.particles().v);
}
