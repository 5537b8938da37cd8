//! The tangential history of a contact (its spring s, read through `Simulation::snapshot()`)
//! belongs to the pair of grain ids (or grain id and wall id): it must survive neighbor-list
//! rebuilds, a periodic wrap of a grain in contact, and a re-ordering of the grains in memory.
//!
//! The contacts here are sheared oblique collisions of soft grains (k_n = 2e3 mg/d, contact
//! time ~0.1, i.e. ~1000 steps at dt = 1e-4) with friction, spin and tangential slip, so that
//! s is large, rotates with the contact and hits the Coulomb cap.

mod common;
use common::*;
use dem::PairRecord;
use dem::{LawParams, SimBox, Simulation, Wall};
use proptest::prelude::*;

const DT: f64 = 1e-4;

fn soft_law() -> LawParams {
    LawParams::from_silbert(2.0e3, None, 5.0, 0.0, 0.5, 1.0)
}

/// Two unit grains in an oblique, spinning collision: A at `ca - n/2`, B at `ca + n/2`
/// (n along x) with overlap `overlap0`, approach speed `vn` along x, relative tangential
/// speed `vt` (direction `phi` in the y-z plane), spins `wa`, `wb`, and a common drift `drift`.
#[allow(clippy::too_many_arguments)]
fn oblique_pair(
    ca: V3,
    overlap0: f64,
    vn: f64,
    vt: f64,
    phi: f64,
    wa: V3,
    wb: V3,
    drift: V3,
) -> [Grain; 2] {
    let h = 0.5 * (1.0 - overlap0);
    let (sp, cp) = phi.sin_cos();
    let vtv = [0.0, vt * cp, vt * sp];
    let a = Grain::unit(1, [ca[0] - h, ca[1], ca[2]])
        .with_v([
            drift[0] + 0.5 * vn,
            drift[1] + 0.5 * vtv[1],
            drift[2] + 0.5 * vtv[2],
        ])
        .with_w(wa);
    let b = Grain::unit(2, [ca[0] + h, ca[1], ca[2]])
        .with_v([
            drift[0] - 0.5 * vn,
            drift[1] - 0.5 * vtv[1],
            drift[2] - 0.5 * vtv[2],
        ])
        .with_w(wb);
    [a, b]
}

fn pair_s(s: &Simulation) -> Option<V3> {
    let snap = s.snapshot();
    snap.pairs
        .iter()
        .find(|r| (r.id_a, r.id_b) == (1, 2))
        .map(|r| r.hist.s)
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::Direct(
            "tests/proptest-regressions/history_props.txt",
        ))),
        ..ProptestConfig::default()
    })]

    /// Rebuilds every few steps (skin ~1e-3 against speeds ~1) against one build for the whole
    /// contact (skin 0.5): the histories and trajectories must be bitwise identical. With two
    /// grains the pair's arithmetic does not depend on the list (even a swapped pair
    /// orientation gives exactly negated terms), so any difference means history was lost or
    /// altered at a rebuild.
    #[test]
    fn history_survives_neighbor_rebuilds(
        vn in 0.2f64..1.0,
        vt in 0.0f64..1.5,
        phi in 0.0f64..std::f64::consts::TAU,
        w in prop::array::uniform3(-3.0f64..3.0),
        small_skin in 2e-4f64..3e-3,
    ) {
        let grains = oblique_pair([0.0; 3], 1e-3, vn, vt, phi, w, [0.0, 0.0, 0.0], [0.3, -0.2, 0.1]);
        let run = |skin: f64| {
            // A small box: the cell grid (and the cost of each of the many rebuilds) stays small.
            let sbox = SimBox::new([-8.0; 3], [8.0; 3], [false; 3]).unwrap();
            let mut s = sim(&grains, sbox, soft_law(), settings(DT, skin, [0.0; 3]));
            let mut trace = Vec::new();
            for _ in 0..30 {
                s.run(50).unwrap();
                trace.push((pair_s(&s), state_by_id(s.particles())));
            }
            (trace, s.n_builds())
        };
        let (many, n_many) = run(small_skin);
        let (one, n_one) = run(0.5);
        let live = many.iter().filter(|t| t.0.is_some()).count();
        let smax = many.iter().filter_map(|t| t.0).map(norm).fold(0.0, f64::max);
        eprintln!(
            "rebuilds: skin {small_skin:.1e}: {n_many} builds vs {n_one}; contact live over {live} \
             samples, |s| up to {smax:.2e}; bitwise equal: {}",
            many == one
        );
        prop_assert!(live >= 5, "the contact must last several samples (live {})", live);
        prop_assert!(smax > 0.0 || vt == 0.0);
        prop_assert!(n_many > n_one + 20, "small skin must rebuild often ({} vs {})", n_many, n_one);
        for (k, (a, b)) in many.iter().zip(&one).enumerate() {
            prop_assert_eq!(a, b, "sample {} differs (builds {} vs {})", k, n_many, n_one);
        }
    }
}

/// A contacting pair straddling the periodic x face and drifting through it (grain A crosses
/// the face, and is wrapped at a rebuild, while touching B's image) against the same pair in
/// the middle of the box. Positions differ by a box length, so round-off differs: not
/// bitwise, but to round-off.
#[test]
fn history_survives_a_periodic_wrap() {
    let l = 6.0;
    let sbox = SimBox::new([0.0; 3], [l, 20.0, 20.0], [true, false, false]).unwrap();
    let drift = [10.0, 0.0, 0.0];
    let (vn, vt, phi, wa, wb) = (0.6, 1.0, 0.7, [1.0, -2.0, 0.5], [0.0, 1.0, 0.0]);
    // Straddling: A just inside the high face, B's centre across the face near x = 0.
    let mut straddle = oblique_pair([l, 10.0, 10.0], 1e-3, vn, vt, phi, wa, wb, drift);
    straddle[1].x[0] -= l;
    let middle = oblique_pair([2.0, 10.0, 10.0], 1e-3, vn, vt, phi, wa, wb, drift);
    let set = settings(DT, 1e-3, [0.0; 3]);
    let mut s1 = sim(&straddle, sbox, soft_law(), set);
    let mut s2 = sim(&middle, sbox, soft_law(), set);
    let (mut worst_s, mut worst_v, mut worst_x): (f64, f64, f64) = (0.0, 0.0, 0.0);
    let (mut wrapped_in_contact, mut live, mut smax) = (false, 0, 0.0f64);
    for _ in 0..60 {
        let img_before = s1.particles().image.clone();
        s1.run(25).unwrap();
        s2.run(25).unwrap();
        let (h1, h2) = (pair_s(&s1), pair_s(&s2));
        assert_eq!(h1.is_some(), h2.is_some(), "contact alive in one run only");
        if let (Some(a), Some(b)) = (h1, h2) {
            live += 1;
            smax = smax.max(norm(a));
            worst_s = worst_s.max(dist(a, b));
            if s1.particles().image != img_before {
                wrapped_in_contact = true;
            }
        }
        let (p1, p2) = (s1.particles(), s2.particles());
        for id in [1u64, 2] {
            let (i, j) = (index_of(p1, id), index_of(p2, id));
            worst_v = worst_v
                .max(dist(p1.v[i], p2.v[j]))
                .max(dist(p1.omega[i], p2.omega[j]));
            let u = sbox.unwrap(p1.x[i], p1.image[i]);
            let shift = if id == 1 { l - 2.0 } else { -2.0 };
            worst_x = worst_x.max(dist([u[0] - shift, u[1], u[2]], p2.x[j]));
        }
    }
    let worst_s = worst_s / smax;
    eprintln!(
        "periodic wrap: contact live over {live} samples, |s| up to {smax:.3e}, wrapped while in \
         contact: {wrapped_in_contact}; max |ds|/max|s| {worst_s:.2e}, max |dv|,|dw| \
         {worst_v:.2e}, max |dx| {worst_x:.2e}"
    );
    assert!(
        wrapped_in_contact,
        "the test must wrap a grain during the contact"
    );
    assert!(live >= 10 && smax > 1e-3);
    // Round-off: coordinates near x = 6 and x = 2 carry different rounding (ulp(6) = 9e-16) in
    // the separation; the force error that causes, dt * dF/ddelta * ulp ~ 1e-4 * 1e3 * 1e-15 per
    // step, adds up over ~1500 steps to ~1e-13 in the velocities and ~1e-12 relative in s; the
    // tolerances leave 100x margin, and a lost history (s reset) differs at order 1.
    assert!(
        worst_s < 1e-10,
        "history differs after the wrap: {worst_s:.3e} relative"
    );
    assert!(worst_v < 1e-10, "velocities differ: {worst_v:.3e}");
    assert!(worst_x < 1e-10, "positions differ: {worst_x:.3e}");
}

/// A loaded frictional packing: 216 polydisperse grains poured from a dense lattice into a
/// box of plane walls (floor and four sides) and compacted under gravity, then sheared by
/// tilting gravity, so that the pair and wall contacts carry sizeable tangential springs.
/// Built once per test binary; each test restores it into fresh `Simulation`s.
struct Packing {
    snap: dem::Snapshot,
    walls: Vec<Wall>,
    sbox: SimBox,
    set: dem::Settings,
}

fn packing() -> &'static Packing {
    static P: std::sync::OnceLock<Packing> = std::sync::OnceLock::new();
    P.get_or_init(|| {
        let mut rng = SplitMix::new(11);
        let mut grains = Vec::new();
        let (n, a) = (6usize, 1.05);
        for iz in 0..n {
            for iy in 0..n {
                for ix in 0..n {
                    let r = rng.range(0.45, 0.5);
                    let x = [
                        0.55 + a * ix as f64,
                        0.55 + a * iy as f64,
                        0.55 + a * iz as f64,
                    ];
                    let v = [
                        rng.range(-0.3, 0.3),
                        rng.range(-0.3, 0.3),
                        rng.range(-0.3, 0.3),
                    ];
                    let id = 1000 + 7 * grains.len() as u64;
                    grains.push(Grain {
                        id,
                        x,
                        v,
                        w: [0.0; 3],
                        r,
                        m: 8.0 * r * r * r,
                    });
                }
            }
        }
        let side = a * (n - 1) as f64 + 1.1;
        let walls = vec![
            Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap(),
            Wall::plane([0.0; 3], [1.0, 0.0, 0.0], 0.5).unwrap(),
            Wall::plane([side, 0.0, 0.0], [-1.0, 0.0, 0.0], 0.5).unwrap(),
            Wall::plane([0.0; 3], [0.0, 1.0, 0.0], 0.5).unwrap(),
            Wall::plane([0.0, side, 0.0], [0.0, -1.0, 0.0], 0.5).unwrap(),
        ];
        let sbox = SimBox::new([-1.0; 3], [side + 1.0, side + 1.0, 12.0], [false; 3]).unwrap();
        let set = settings(1e-4, 0.1, [0.0, 0.0, -1.0]);
        let mut s = sim(&grains, sbox, packing_law(), set);
        for w in &walls {
            s.add_wall(w.clone()).unwrap();
        }
        s.run(20000).unwrap();
        s.set_gravity([0.3, 0.2, -1.0]).unwrap();
        s.run(1000).unwrap();
        let set = *s.settings();
        Packing {
            snap: s.snapshot(),
            walls,
            sbox,
            set,
        }
    })
}

/// The paper's law with 20x its normal damping (restitution ~0.7 instead of ~0.97), so that
/// the pour compacts into a packing with lasting contacts within t = 2.
fn packing_law() -> LawParams {
    LawParams::from_silbert(2.0e5, None, 1000.0, 0.0, 0.5, 1.0)
}

/// A fresh Simulation with the packing's walls, restored from `snap`.
fn restored(p: &Packing, snap: dem::Snapshot) -> Simulation {
    let mut s = Simulation::new(snap.particles.clone(), p.sbox, packing_law(), p.set).unwrap();
    for w in &p.walls {
        s.add_wall(w.clone()).unwrap();
    }
    s.restore(snap).unwrap();
    s
}

/// Largest difference between two runs, compared by grain id, relative to the largest value.
fn compare_by_id(a: &Simulation, b: &Simulation) -> (f64, f64, f64) {
    let (pa, pb) = (a.particles(), b.particles());
    let (sa, sb) = (state_by_id(pa), state_by_id(pb));
    assert_eq!(sa.len(), sb.len());
    let (mut dx, mut dv, mut vmax): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for (ga, gb) in sa.iter().zip(&sb) {
        assert_eq!(ga.0, gb.0);
        dx = dx.max(dist(ga.1, gb.1));
        dv = dv.max(dist(ga.2, gb.2)).max(dist(ga.3, gb.3));
        vmax = vmax.max(norm(ga.2)).max(norm(ga.3));
    }
    let key = |r: &PairRecord| (r.id_a, r.id_b);
    let (mut ra, mut rb) = (a.snapshot().pairs, b.snapshot().pairs);
    ra.sort_by_key(key);
    rb.sort_by_key(key);
    assert_eq!(
        ra.iter().map(key).collect::<Vec<_>>(),
        rb.iter().map(key).collect::<Vec<_>>(),
        "contact sets differ"
    );
    let smax = ra.iter().map(|r| norm(r.hist.s)).fold(0.0, f64::max);
    let ds = ra
        .iter()
        .zip(&rb)
        .map(|(x, y)| dist(x.hist.s, y.hist.s))
        .fold(0.0, f64::max);
    (dx, dv / vmax.max(1e-300), ds / smax)
}

/// Run on from the same state twice: once as is, once with the grains permuted in memory (via a
/// snapshot whose particles and x_ref are permuted consistently, restored into a fresh
/// Simulation with the same walls). Sum orders change with the order, so the two agree to
/// round-off, not bitwise.
#[test]
fn history_survives_reordering_through_a_snapshot() {
    let pk = packing();
    let snap = pk.snap.clone();
    let n_pairs = snap.pairs.len();
    let n_walls = snap.walls.len();
    let smax0 = snap
        .pairs
        .iter()
        .map(|r| norm(r.hist.s))
        .fold(0.0, f64::max);
    let mut perm_snap = snap.clone();
    let perm = SplitMix::new(5).permutation(snap.particles.len());
    perm_snap.particles.permute(&perm);
    perm_snap.x_ref = perm.iter().map(|&k| snap.x_ref[k]).collect();
    let mut a = restored(pk, snap);
    let mut b = restored(pk, perm_snap);
    let (dx0, dv0, ds0) = compare_by_id(&a, &b);
    assert_eq!(
        (dx0, dv0, ds0),
        (0.0, 0.0, 0.0),
        "restore must reproduce the state exactly"
    );
    a.run(300).unwrap();
    b.run(300).unwrap();
    let (dx, dv, ds) = compare_by_id(&a, &b);
    let bitwise = state_by_id(a.particles()) == state_by_id(b.particles());
    eprintln!(
        "re-ordering via snapshot: {} grains, {n_pairs} pair and {n_walls} wall contacts, max |s| \
         {smax0:.2e}; after 300 steps: max |dx| {dx:.2e}, max |dv|/vmax {dv:.2e}, max \
         |ds|/smax {ds:.2e} (bitwise equal: {bitwise})",
        pk.snap.particles.len()
    );
    assert!(
        n_pairs > 100 && n_walls > 30 && smax0 > 1e-4,
        "the packing must be loaded"
    );
    // Round-off: each force is a sum of ~6 terms whose order changes (relative 1e-16 each
    // step); in a dense packing, errors grow over a contact time (~160 steps) by a modest
    // factor. 1e-10 leaves a wide margin; lost or misattributed histories (s of order
    // 1e-5..1e-4, comparable to smax) differ at order 1.
    assert!(
        dx < 1e-10 && dv < 1e-10 && ds < 1e-10,
        "runs diverged: {dx:.2e} {dv:.2e} {ds:.2e}"
    );
}

/// The same through `particles_mut`: permuting the grains in place (the documented way to edit
/// grains) must not misattribute histories. The reference makes the same `particles_mut` call
/// without permuting, so both go through the same setup evaluation.
#[test]

fn history_survives_reordering_through_particles_mut() {
    let pk = packing();
    let mut a = restored(pk, pk.snap.clone());
    let mut b = restored(pk, pk.snap.clone());
    let _ = a.particles_mut();
    let perm = SplitMix::new(5).permutation(b.particles().len());
    b.particles_mut().permute(&perm);
    a.run(300).unwrap();
    b.run(300).unwrap();
    let (dx, dv, ds) = compare_by_id(&a, &b);
    eprintln!("re-ordering via particles_mut: after 300 steps max |dx| {dx:.2e}, |dv|/vmax {dv:.2e}, |ds|/smax {ds:.2e}");
    assert!(
        dx < 1e-10 && dv < 1e-10 && ds < 1e-10,
        "runs diverged: {dx:.2e} {dv:.2e} {ds:.2e}"
    );
}

/// A grain's wall-contact history is keyed by (grain id, wall id); removing another wall must
/// not drop it or move it to another wall.
#[test]

fn wall_history_survives_removing_another_wall() {
    let make = || {
        // A grain rolling without slipping on a floor (wall 2) under tilted gravity: its stuck
        // spring s carries the static friction, 2/7 of the weight's tangential component.
        let lawp = LawParams::default();
        let delta = static_overlap_flat(lawp.kn, 0.5, 1.0);
        let g = Grain::unit(1, [0.0, 0.0, 0.5 - delta]);
        let mut s = sim(&[g], big_box(), lawp, settings(1e-4, 0.1, [0.2, 0.0, -1.0]));
        s.add_wall(Wall::plane([-40.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.5).unwrap())
            .unwrap();
        s.add_wall(Wall::plane([0.0, -40.0, 0.0], [0.0, 1.0, 0.0], 0.5).unwrap())
            .unwrap();
        let floor = s
            .add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
            .unwrap();
        s.run(3000).unwrap();
        (s, floor)
    };
    let wall_s = |s: &Simulation, wall: u64| {
        s.snapshot()
            .walls
            .iter()
            .find(|r| r.id == 1 && r.wall == wall)
            .map(|r| r.hist.s)
    };
    let (mut a, floor) = make();
    let (mut b, _) = make();
    let s0 = wall_s(&a, floor).expect("grain touches the floor");
    b.remove_wall(1).unwrap();
    a.run(10).unwrap();
    b.run(10).unwrap();
    let (sa, sb) = (wall_s(&a, floor), wall_s(&b, floor));
    eprintln!("floor history before {s0:?}; after 10 steps: kept walls {sa:?}, one removed {sb:?}");
    // The removed wall was 40 d away: it never touched the grain, so the runs are identical.
    assert_eq!(
        sa, sb,
        "floor history changed when an unrelated wall was removed"
    );
    assert_eq!(state_by_id(a.particles()), state_by_id(b.particles()));
}

/// Diagnostics right after `remove_wall` (before the next step) index the walls through the
/// stale candidate slots: `wall_contacts()` (and `elastic_energy()`, `snapshot()`) panic or
/// report the wrong wall.
#[test]

fn diagnostics_after_removing_a_wall() {
    let lawp = LawParams::default();
    let g = Grain::unit(1, [0.0, 0.0, 0.499]);
    let mut s = sim(&[g], big_box(), lawp, settings(1e-4, 0.1, [0.0, 0.0, -1.0]));
    s.add_wall(Wall::plane([-40.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.5).unwrap())
        .unwrap();
    let floor = s
        .add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.5).unwrap())
        .unwrap();
    s.run(10).unwrap();
    s.remove_wall(0).unwrap();
    let wc = s.wall_contacts(); // panics: index out of bounds (slot 1 of 1 wall)
    assert_eq!(wc.len(), 1);
    assert_eq!(wc[0].wall, floor);
    let snap = s.snapshot();
    assert!(snap.walls.iter().all(|r| r.wall == floor));
}

/// Wall-contact history across rebuilds: a sphere rolling down an incline (gravity tilted,
/// a plane floor) holds its stuck tangential spring, keyed by (grain id, wall id, facet), over
/// hundreds of rebuilds (skin 1e-3 at speeds up to ~1) and must follow exactly the run with one
/// build (skin 0.5; the grain moves < 0.25 in the run).
#[test]
fn wall_history_survives_neighbor_rebuilds() {
    let run = |skin: f64| {
        let lawp = LawParams::default();
        let theta = 0.5f64.atan();
        let (st, ct) = theta.sin_cos();
        let delta = static_overlap_flat(lawp.kn, 0.5, ct);
        let g = Grain::unit(1, [0.0, 0.0, 0.5 - delta]);
        let sbox = SimBox::new([-10.0; 3], [10.0; 3], [false; 3]).unwrap();
        let mut s = sim(&[g], sbox, lawp, settings(1e-4, skin, [st, 0.0, -ct]));
        s.add_wall(Wall::plane([0.0; 3], [0.0, 0.0, 1.0], 0.2).unwrap())
            .unwrap();
        let mut trace = Vec::new();
        for _ in 0..40 {
            s.run(200).unwrap();
            let w = s.snapshot().walls;
            assert_eq!(w.len(), 1);
            trace.push((w[0].hist, state_by_id(s.particles())));
        }
        (trace, s.n_builds())
    };
    let (many, n_many) = run(1e-3);
    let (one, n_one) = run(0.5);
    let smin = many
        .iter()
        .map(|t| norm(t.0.s))
        .fold(f64::INFINITY, f64::min);
    eprintln!("wall history over rebuilds: {n_many} builds vs {n_one}, |s| >= {smin:.2e}, bitwise equal: {}", many == one);
    assert!(n_many > 100 && n_one <= 2);
    assert!(
        smin > 1e-6,
        "the contact must carry a loaded spring throughout"
    );
    for (k, (a, b)) in many.iter().zip(&one).enumerate() {
        assert_eq!(a, b, "sample {k} differs");
    }
}
