//! Property tests of the neighbor search: the cell-list Verlet half list finds exactly the
//! pairs the brute-force oracle finds (every pair i < j by index with |x_i - x_j| <
//! R_i + R_j + skin under the minimum image), for random polydisperse grains in boxes with
//! random periodic flags, including periodic boxes just over 2x the cell size (the smallest the
//! engine accepts), grains near and on both sides of the periodic boundary, grains outside a
//! non-periodic box, and pairs within a few ulps of the cutoff.

mod common;
use common::{norm, SplitMix, V3};
use dem::neighbor::{brute_force_pairs, build_half_list, cell_order};
use dem::SimBox;
use proptest::prelude::*;

/// A random configuration; `tight` makes periodic axes just over 2 cells long.
fn config(
    seed: u64,
    n: usize,
    periodic: [bool; 3],
    tight: bool,
    mono: bool,
) -> (SimBox, Vec<V3>, Vec<f64>, f64) {
    let mut rng = SplitMix::new(seed);
    let rmax_target = rng.range(0.2, 0.6);
    let radius: Vec<f64> = (0..n)
        .map(|_| {
            if mono {
                rmax_target
            } else {
                rng.range(0.3 * rmax_target, rmax_target)
            }
        })
        .collect();
    let rmax = radius.iter().cloned().fold(0.0, f64::max);
    let skin = rng.range(0.01, 0.5);
    let cell = 2.0 * rmax + skin;
    let mut lo = [0.0; 3];
    let mut hi = [0.0; 3];
    for a in 0..3 {
        lo[a] = rng.range(-10.0, 10.0);
        let len = if periodic[a] {
            if tight {
                2.0 * cell * (1.0 + rng.range(1e-9, 0.05))
            } else {
                cell * rng.range(2.0, 6.0)
            }
        } else {
            cell * rng.range(0.5, 6.0)
        };
        hi[a] = lo[a] + len;
    }
    let b = SimBox::new(lo, hi, periodic).unwrap();
    let x = (0..n)
        .map(|_| {
            let mut p = [0.0; 3];
            for a in 0..3 {
                let l = hi[a] - lo[a];
                let u = rng.unif();
                p[a] = match rng.next_u64() % 4 {
                    0 => lo[a] + u * cell.min(l), // near the low face
                    1 => hi[a] - u * cell.min(l), // near the high face
                    2 if !periodic[a] => lo[a] - cell + u * (l + 2.0 * cell), // may be outside
                    _ => lo[a] + u * l,
                };
                if periodic[a] {
                    // Grains are wrapped into [lo, hi) before every build in the engine.
                    if p[a] >= hi[a] {
                        p[a] = lo[a];
                    }
                }
            }
            p
        })
        .collect();
    (b, x, radius, skin)
}

/// The list must equal the brute force both for the grains as given and in cell order (the
/// engine's order at every build, which takes the builder's sorted path).
fn check(b: &SimBox, x: &[V3], radius: &[f64], skin: f64) -> Result<(), TestCaseError> {
    check_order(b, x, radius, skin)?;
    let perm = cell_order(b, x, radius, skin);
    let xs: Vec<V3> = perm.iter().map(|&k| x[k]).collect();
    let rs: Vec<f64> = perm.iter().map(|&k| radius[k]).collect();
    check_order(b, &xs, &rs, skin)
}

fn check_order(b: &SimBox, x: &[V3], radius: &[f64], skin: f64) -> Result<(), TestCaseError> {
    let list = build_half_list(b, x, radius, skin);
    prop_assert_eq!(list.start.len(), x.len() + 1);
    let got = list.pairs();
    let want = brute_force_pairs(b, x, radius, skin);
    if got != want {
        let gs: std::collections::BTreeSet<_> = got.iter().cloned().collect();
        let ws: std::collections::BTreeSet<_> = want.iter().cloned().collect();
        let missing: Vec<_> = ws.difference(&gs).take(5).collect();
        let extra: Vec<_> = gs.difference(&ws).take(5).collect();
        let detail: Vec<String> = missing
            .iter()
            .map(|&&(i, j)| {
                let d = b.delta(x[i as usize], x[j as usize]);
                format!(
                    "({i},{j}): x_i = {:?}, x_j = {:?}, |d| = {:.17e}, cut = {:.17e}",
                    x[i as usize],
                    x[j as usize],
                    norm(d),
                    radius[i as usize] + radius[j as usize] + skin
                )
            })
            .collect();
        return Err(TestCaseError::fail(format!(
            "half list != brute force: {} vs {} pairs; missing {missing:?} {detail:?}; extra {extra:?}; box {b:?}",
            got.len(),
            want.len()
        )));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 1024,
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::Direct(
            "tests/proptest-regressions/neighbor_props.txt",
        ))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn half_list_matches_brute_force(
        seed in any::<u64>(),
        n in 0usize..160,
        periodic in any::<[bool; 3]>(),
        tight in any::<bool>(),
        mono in any::<bool>(),
    ) {
        let (b, x, radius, skin) = config(seed, n, periodic, tight, mono);
        check(&b, &x, &radius, skin)?;
    }

    /// Pairs placed at the cutoff distance to within a few ulps, one of them on a cell
    /// boundary, in boxes whose length is an exact multiple of the cell size (so that cell
    /// boundaries fall on round numbers): the cell assignment must not lose them.
    #[test]
    fn pairs_at_the_cutoff_are_found(
        seed in any::<u64>(),
        npairs in 1usize..20,
        periodic in any::<[bool; 3]>(),
        ncell in 2usize..6,
        ulps in -4i64..4,
    ) {
        let mut rng = SplitMix::new(seed);
        let r = [0.25, 0.5, 0.375][(seed % 3) as usize];
        let skin = [0.25, 0.5, 0.125][((seed / 3) % 3) as usize];
        let cell = 2.0 * r + skin;
        let l = cell * ncell as f64;
        let b = SimBox::new([0.0; 3], [l; 3], periodic).unwrap();
        let mut x = Vec::new();
        for _ in 0..npairs {
            let axis = (rng.next_u64() % 3) as usize;
            let mut p = [rng.range(0.0, l), rng.range(0.0, l), rng.range(0.0, l)];
            // On a cell boundary, or just below one.
            let k = (rng.next_u64() % ncell as u64) as f64;
            p[axis] = k * cell;
            if rng.unif() < 0.5 {
                p[axis] = f64::from_bits(p[axis].to_bits().saturating_sub(1)).max(0.0);
            }
            let mut q = p;
            let d = f64::from_bits((cell.to_bits() as i64 + ulps) as u64);
            q[axis] = if rng.unif() < 0.5 { p[axis] + d } else { p[axis] - d };
            for c in [&mut q] {
                if periodic[axis] {
                    if c[axis] >= l { c[axis] -= l; }
                    if c[axis] < 0.0 { c[axis] += l; }
                    if c[axis] >= l { c[axis] = 0.0; }
                }
            }
            x.push(p);
            x.push(q);
        }
        let radius = vec![r; x.len()];
        check(&b, &x, &radius, skin)?;
    }
}

/// The smallest periodic box the engine accepts is 2x the cutoff; a box just over that, with
/// a grain on either side of the periodic face, must see the pair across the face.
#[test]
fn pair_across_a_tight_periodic_face() {
    let (r, skin) = (0.5, 0.1);
    let cell = 2.0 * r + skin;
    let l = 2.0 * cell * (1.0 + 1e-12);
    let b = SimBox::new([0.0; 3], [l, 10.0, 10.0], [true, false, false]).unwrap();
    let x = vec![[0.05, 5.0, 5.0], [l - 0.05, 5.0, 5.0], [l / 2.0, 5.0, 5.0]];
    let list = build_half_list(&b, &x, &[r; 3], skin);
    let pairs = list.pairs();
    eprintln!("tight periodic box L = {l}: pairs {pairs:?}");
    assert!(
        pairs.contains(&(0, 1)),
        "pair across the periodic face missed: {pairs:?}"
    );
    assert_eq!(pairs, brute_force_pairs(&b, &x, &[r; 3], skin));
}
