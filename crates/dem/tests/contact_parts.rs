//! Known answers for the contact parts other than the paper's law:
//! - Hooke normal part with velocity damping, F = K_n delta - m_eff G_n v_n: a head-on
//!   collision is a damped oscillator of frequency w0 = sqrt(K_n / m_eff) and damping ratio
//!   z = G_n / (2 w0); it lasts pi / wd (wd = w0 sqrt(1 - z^2)) and its restitution
//!   coefficient is e = exp(-z w0 pi / wd), whatever the speed;
//! - rolling resistance (`Rolling::Sds`): a sphere rolling without slipping on a flat
//!   frictional floor under a slider that holds the rolling force at mu_r m g feels the
//!   torque R mu_r m g against its rolling (R_eff = R on a flat wall); from the angular
//!   momentum about the contact point, (I + m R^2) dw/dt = -R mu_r m g, so it decelerates
//!   at a = (5/7) mu_r g; without rolling resistance it keeps its speed.

mod common;
use common::*;
use dem::{LawParams, Normal, Rolling, Wall};

#[test]
fn hooke_head_on_collision_has_the_oscillator_restitution_and_duration() {
    let (kn, gn) = (2.0e4, 60.0);
    let lawp = LawParams {
        kn,
        kt: 2.0 / 7.0 * kn,
        gamma_n: gn,
        gamma_t: 0.0,
        mu: 0.5,
        normal: Normal::Hooke,
        rolling: Rolling::None,
        ..LawParams::default()
    };
    let meff = 0.5;
    let w0 = (kn / meff).sqrt();
    let z = gn / (2.0 * w0);
    let wd = w0 * (1.0 - z * z).sqrt();
    let e_want = (-z * w0 * std::f64::consts::PI / wd).exp();
    let t_want = std::f64::consts::PI / wd;
    for v in [0.1, 1.0, 3.0] {
        let dt = 1e-5;
        let a = Grain::unit(1, [-0.5, 0.0, 0.0]).with_v([0.5 * v, 0.0, 0.0]);
        let b = Grain::unit(2, [0.5, 0.0, 0.0]).with_v([-0.5 * v, 0.0, 0.0]);
        let mut s = sim(&[a, b], big_box(), lawp, settings(dt, 0.2, [0.0; 3]));
        s.run(0).unwrap();
        // Run until the contact has begun and ended.
        let (mut began, mut steps) = (None, 0u64);
        loop {
            s.run(1).unwrap();
            steps += 1;
            let touching = !s.contacts().is_empty();
            match (began, touching) {
                (None, true) => began = Some(steps),
                (Some(_), false) => break,
                _ => {}
            }
            assert!(steps < 200_000, "the collision must end");
        }
        let p = s.particles();
        let (ia, ib) = (index_of(p, 1), index_of(p, 2));
        let e = (p.v[ib][0] - p.v[ia][0]) / v;
        let t_c = (steps - began.unwrap()) as f64 * dt;
        eprintln!("Hooke v {v}: e = {e:.6} (oscillator {e_want:.6}), t_c = {t_c:.6} ({t_want:.6})");
        assert!(
            (e - e_want).abs() < 2e-3 * e_want,
            "v {v}: e = {e}, oscillator {e_want}"
        );
        assert!(
            (t_c - t_want).abs() < 3.0 * dt + 1e-3 * t_want,
            "v {v}: t_c = {t_c}, oscillator {t_want}"
        );
    }
    // Hertz's restitution depends on the speed; Hooke's does not (above), and the contact
    // time the checks use is the oscillator's (undamped).
    let tc = dem::contact::hertz_contact_time(&lawp, 0.5, 0.5, 1.0, 1.0, 1.0);
    assert!((tc - std::f64::consts::PI / w0).abs() < 1e-12 * tc);
}

/// A unit sphere rolling without slipping at `v0` along x on the floor z = 0 (mu_wall 0.5)
/// with the given law, for `t_end`: (times, velocities along x).
fn roll_on_floor(lawp: LawParams, v0: f64, t_end: f64) -> (Vec<f64>, Vec<f64>) {
    let r = 0.5;
    let delta = static_overlap_flat(lawp.kn, r, 1.0);
    let g = Grain::unit(1, [0.0, 0.0, r - delta])
        .with_v([v0, 0.0, 0.0])
        .with_w([0.0, v0 / r, 0.0]);
    let mut s = sim(&[g], big_box(), lawp, settings(1e-4, 0.2, [0.0, 0.0, -1.0]));
    s.add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
        .unwrap();
    s.run(0).unwrap();
    let (mut t, mut v) = (vec![], vec![]);
    while s.time() < t_end {
        s.run(100).unwrap();
        assert_eq!(s.wall_contacts().len(), 1, "the sphere stays on the floor");
        t.push(s.time());
        v.push(s.particles().v[0][0]);
    }
    (t, v)
}

#[test]
fn rolling_resistance_decelerates_a_rolling_sphere_at_five_sevenths_mu_r_g() {
    let mu_r = 0.05;
    let lawp = LawParams {
        rolling: Rolling::Sds {
            k: 2.0e3,
            gamma: 1.0,
            mu: mu_r,
        },
        ..LawParams::default()
    };
    let (t, v) = roll_on_floor(lawp, 1.0, 1.0);
    // After the rolling spring has loaded (a few ms), a straight line of slope -(5/7) mu_r g.
    let k0 = t.iter().position(|&x| x > 0.05).unwrap();
    let (a, _, res) = fit_line(&t[k0..], &v[k0..]);
    let want = -5.0 / 7.0 * mu_r;
    eprintln!("rolling sds: deceleration {a:.6} (5/7 mu_r g = {want:.6}), residual {res:.2e}");
    assert!(
        (a - want).abs() < 0.01 * want.abs(),
        "deceleration {a}, sds predicts {want}"
    );
    assert!(res < 1e-3, "the speed falls linearly (residual {res})");
    // Without rolling resistance the same sphere keeps rolling at its speed.
    let (_, v_free) = roll_on_floor(LawParams::default(), 1.0, 1.0);
    let last = *v_free.last().unwrap();
    assert!((last - 1.0).abs() < 1e-4, "free rolling: v = {last}");
}

#[test]
fn rolling_parameters_are_validated() {
    let bad = |k: f64, gamma: f64, mu: f64, field: &str| {
        let l = LawParams {
            rolling: Rolling::Sds { k, gamma, mu },
            ..LawParams::default()
        };
        let e = l.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    };
    bad(0.0, 1.0, 0.1, "rolling_k");
    bad(f64::NAN, 1.0, 0.1, "rolling_k");
    bad(1.0, -1.0, 0.1, "rolling_gamma");
    bad(1.0, 1.0, -0.1, "mu_roll");
}
