//! Walls that move (`dem::motion`), against what a moving wall must do:
//! - the law takes the grain's velocity relative to the wall: a grain sliding on a floor
//!   that moves at constant speed feels what it feels with the floor at rest and its own
//!   velocity less the floor's (Galilean invariance);
//! - a sphere on a floor vibrating vertically (x_w = A - A cos(omega t), Gamma = A omega^2 /
//!   g) stays on it when Gamma < 1 and lifts off when Gamma > 1, at the phase where the
//!   floor's acceleration A omega^2 cos(omega t) passes -g: omega t = arccos(-1 / Gamma);
//! - the wall candidates follow a wall that moves several skins (a floor rising five skins
//!   into grains at rest lifts them, never passes through them);
//! - a run restored from a snapshot taken mid-vibration continues bitwise.

mod common;
use common::*;
use dem::{Simulation, Wall, WallMotion, Waveform};

const G: f64 = 1.0;

fn floor_sim(grains: &[Grain], dt: f64, skin: f64) -> (Simulation, u64) {
    damped_floor_sim(grains, dt, skin, 50.0)
}

fn damped_floor_sim(grains: &[Grain], dt: f64, skin: f64, gamma_n: f64) -> (Simulation, u64) {
    let mut s = sim(
        grains,
        big_box(),
        law(gamma_n, 0.5),
        settings(dt, skin, [0.0, 0.0, -G]),
    );
    let id = s
        .add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
        .unwrap();
    (s, id)
}

#[test]
fn law_takes_velocity_relative_to_a_wall_at_constant_speed() {
    // A floor moving along x at (nearly) constant speed: a sinusoid of huge period, whose
    // speed changes by a relative (omega t)^2 / 2 ~ 1e-14 over the run.
    let vw = 0.3;
    let period = 1e6;
    let amp = vw * period / std::f64::consts::TAU;
    let delta0 = static_overlap_flat(4.0e5, 0.5, 1.0);
    let x0 = [0.0, 0.0, 0.5 - delta0];
    let (v_rel, w0) = ([0.05, 0.02, 0.0], [0.0, 0.3, 0.1]);
    // A: the floor moves, the grain moves with it plus v_rel.
    let ga = Grain::unit(1, x0)
        .with_v([v_rel[0] + vw, v_rel[1], 0.0])
        .with_w(w0);
    let (mut a, wa) = floor_sim(&[ga], 1e-4, 0.2);
    let m = WallMotion::sinusoid([1.0, 0.0, 0.0], amp, period, 0.0, Waveform::Sin).unwrap();
    a.set_wall_motion(wa, Some(m)).unwrap();
    // B: the floor at rest, the grain at v_rel.
    let (mut b, _) = floor_sim(&[Grain::unit(1, x0).with_v(v_rel).with_w(w0)], 1e-4, 0.2);
    // C: the floor at rest and the grain at A's velocity (what ignoring the wall's
    // velocity would give).
    let (mut c, _) = floor_sim(&[ga], 1e-4, 0.2);
    let mut friction_seen = 0.0f64;
    for _ in 0..20 {
        a.run(100).unwrap();
        b.run(100).unwrap();
        c.run(100).unwrap();
        let (pa, pb, pc) = (a.particles(), b.particles(), c.particles());
        let vwall = m.velocity(a.time());
        let va = [pa.v[0][0] - vwall[0], pa.v[0][1], pa.v[0][2]];
        assert!(dist(va, pb.v[0]) < 1e-9, "{va:?} {:?}", pb.v[0]);
        assert!(dist(pa.omega[0], pb.omega[0]) < 1e-9);
        assert!((pa.x[0][2] - pb.x[0][2]).abs() < 1e-12);
        assert!(dist(pa.force[0], pb.force[0]) < 1e-7 * norm(pb.force[0]));
        friction_seen = friction_seen.max(dist(pc.force[0], pb.force[0]));
    }
    // The friction force differs when the wall's velocity is left out (the sliding speeds
    // differ: a test that can fail).
    assert!(friction_seen > 1e-3, "{friction_seen}");
}

/// The sphere on a floor vibrating as LAMMPS' wiggle (starting at rest): the first phase
/// omega (t - t0) in (0, 2 pi) at which it has no contact, over `periods` periods.
fn lift_off_phase(gamma: f64, periods: f64, gamma_n: f64) -> Option<f64> {
    let delta0 = static_overlap_flat(4.0e5, 0.5, 1.0);
    let (mut s, wid) = damped_floor_sim(
        &[Grain::unit(1, [0.0, 0.0, 0.5 - delta0])],
        1e-4,
        0.2,
        gamma_n,
    );
    // Settle first (the damping takes out the small oscillation about the rest overlap).
    s.run(5000).unwrap();
    let period = 2.0;
    let omega = std::f64::consts::TAU / period;
    let amp = gamma * G / (omega * omega);
    let t0 = s.time();
    let m = WallMotion::sinusoid([0.0, 0.0, 1.0], amp, period, t0, Waveform::OneMinusCos).unwrap();
    assert!((m.gamma(G) - gamma).abs() < 1e-12);
    s.set_wall_motion(wid, Some(m)).unwrap();
    let steps = (periods * period / 1e-4) as u64;
    for _ in 0..steps {
        s.run(1).unwrap();
        if s.wall_contacts().is_empty() {
            return Some(omega * (s.time() - t0));
        }
    }
    None
}

#[test]
fn sphere_on_a_vibrating_floor_lifts_off_when_gamma_exceeds_one() {
    // The waveform starts with a step of A omega^2 in the floor's acceleration, which rings
    // the contact's spring (its period about 0.08 here, 1/25 of the vibration's); with the
    // paper's light damping (gamma_n = 50) that ringing opens the contact early (measured:
    // at Gamma = 0.9, and up to 0.45 rad early at Gamma = 3). A strongly damped contact
    // (gamma_n = 500) has forgotten it by the time of the lift-off: then the quasi-static
    // criterion holds, up to the spring's lag, a fraction of its period.
    let gn = 500.0;
    for gamma in [0.5, 0.9] {
        assert_eq!(
            lift_off_phase(gamma, 2.0, gn),
            None,
            "Gamma = {gamma} must not lift off"
        );
    }
    for gamma in [1.2f64, 1.5, 2.0, 3.0] {
        let want = (-1.0 / gamma).acos();
        let got = lift_off_phase(gamma, 1.0, gn).expect("Gamma > 1 lifts off in the first period");
        println!("Gamma {gamma}: lift-off at {got:.4} rad, arccos(-1/Gamma) = {want:.4}");
        assert!(got >= want && got < want + 0.08, "{gamma}: {got} vs {want}");
    }
}

#[test]
fn candidates_follow_a_wall_moving_many_skins() {
    // Grains at rest without gravity, 2 skins above a floor that rises by 5 skins: the
    // grains do not move until it reaches them, so only the floor's travel can call for the
    // neighbor build that makes them its candidates (without it the floor passes through
    // them: checked by disabling the rule).
    let skin = 0.2;
    let mut grains = Vec::new();
    for k in 0..9 {
        let (i, j) = ((k % 3) as f64, (k / 3) as f64);
        grains.push(Grain::unit(k, [1.2 * i, 1.2 * j, 0.5 + 2.0 * skin]));
    }
    let mut s = sim(
        &grains,
        big_box(),
        law(50.0, 0.5),
        settings(1e-4, skin, [0.0; 3]),
    );
    let wid = s
        .add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
        .unwrap();
    let (amp, period) = (2.5 * skin, 4.0);
    let m = WallMotion::sinusoid([0.0, 0.0, 1.0], amp, period, 0.0, Waveform::OneMinusCos).unwrap();
    s.set_wall_motion(wid, Some(m)).unwrap();
    let mut lowest = f64::INFINITY;
    for _ in 0..(0.5 * period / 1e-4 / 20.0) as u64 {
        s.run(20).unwrap();
        let floor = m.displacement(s.time())[2];
        for (x, r) in s.particles().x.iter().zip(&s.particles().radius) {
            lowest = lowest.min(x[2] - r - floor);
        }
    }
    assert!(lowest > -0.01, "a grain went {lowest} into the floor");
    // The floor lifted them: at its top (2 A) they are at least that high.
    let zmin = s
        .particles()
        .x
        .iter()
        .map(|x| x[2])
        .fold(f64::INFINITY, f64::min);
    assert!(zmin > 2.0 * amp + 0.5 - 0.01, "{zmin}");
}

#[test]
fn restore_mid_vibration_continues_bitwise() {
    let mut grains = Vec::new();
    for k in 0..12 {
        let (i, j) = ((k % 4) as f64, (k / 4) as f64);
        grains.push(Grain::unit(
            k,
            [1.05 * i, 1.05 * j, 0.52 + 0.2 * (k % 3) as f64],
        ));
    }
    let (mut s, wid) = floor_sim(&grains, 1e-4, 0.2);
    let m = WallMotion::sinusoid([0.0, 0.0, 1.0], 0.3, 1.5, 0.05, Waveform::Sin).unwrap();
    s.set_wall_motion(wid, Some(m)).unwrap();
    s.run(3333).unwrap();
    let snap = s.snapshot();
    s.run(4000).unwrap();
    let (mut r, _) = floor_sim(&grains, 1e-4, 0.2);
    r.restore(snap).unwrap();
    assert_eq!(r.wall_motions(), s.wall_motions());
    r.run(4000).unwrap();
    let bits = |p: &dem::Particles| {
        state_by_id(p)
            .into_iter()
            .flat_map(|(_, x, v, w, f, t)| [x, v, w, f, t].concat())
            .map(f64::to_bits)
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(s.particles()), bits(r.particles()));
    assert_eq!(s.time().to_bits(), r.time().to_bits());
}

#[test]
fn bad_motion_is_refused_with_the_field_named() {
    let (mut s, wid) = floor_sim(&[Grain::unit(1, [0.0, 0.0, 0.5])], 1e-4, 0.2);
    let bad = WallMotion {
        direction: [0.0, 0.0, 1.0],
        amplitude: 0.1,
        period: 0.0,
        start: 0.0,
        waveform: Waveform::Sin,
    };
    let e = s.set_wall_motion(wid, Some(bad)).unwrap_err().to_string();
    assert!(e.contains("period") && e.contains("> 0"), "{e}");
    assert!(s.set_wall_motion(wid + 7, None).is_err());
    assert!(s.wall_motions().is_empty());
}
