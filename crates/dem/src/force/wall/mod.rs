//! The grain-wall contacts of one block, candidate by candidate in candidate order.
//!
//! Three paths with bitwise the same results:
//! - [`wall_contacts_scalar`]: [`Wall::hit`] and [`law`] per candidate (the
//!   reference, and the path of `Tuning::vector_overlap` off);
//! - `wall::avx512::wall_contacts` (CPUs with AVX-512, walls sharing one mu and curvature
//!   convention): the chunked path below with its per-candidate work in vector lanes too;
//! - [`wall_contacts_chunked`]: the candidates in chunks of [`BATCH`]. The geometry of a candidate on
//!   a revolution wall (distance to its profile segment, the contact vector, R_eff) is
//!   computed for the whole chunk in vector lanes; a candidate whose foot is a rim or lies
//!   within a grain radius of a corner of the profile (where `Wall::hit`'s corner rules
//!   apply) and a candidate on a plane take `Wall::hit` instead. The touching ones are then
//!   evaluated by the vector law ([`Batch::evaluate_given`]). Both use the same geometry
//!   helpers of `walls` (`seg_foot`, `contact_vector`, `facet_reff`) and are the operations of the
//!   scalar path on the same values (IEEE arithmetic rounds alike in vector and scalar
//!   units), so they give the same bits.
//!
//! Why: every step pays two to four square roots and divisions per wall contact for the
//! geometry and as many for the law; a scalar square root or division takes the divider as
//! long as a vector one of eight lanes, and in the hopper the wall contacts (about one grain
//! in eight) cost a tenth of the step on the scalar path.

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
mod lanes;

pub(crate) use lanes::{geometry, FacetTable, WallLanes};

use crate::contact::batch::{Batch, BATCH};
use crate::contact::{wall_law, ContactHist, ContactIn, ContactOut};
use crate::force::pair::{Ctx, Scratch};
use crate::force::{EndedContact, PhaseReport, WallCand};
use crate::vec3::{dot, scale, sub, V3};
use crate::walls::{Curvature, Wall, WallHit, WallShape};

/// The checks on a wall contact's law inputs, as both paths make them: a contact that
/// begins (or exists at setup) must last enough steps at its approach speed `v_in`; the
/// centre must be inside the wall (`dist > 0`) and the overlap `delta` within the limit.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn check_wall_contact(
    c: &Ctx,
    rep: &mut PhaseReport,
    wid: u64,
    cd: &WallCand,
    impact: Option<(f64, f64, f64)>,
    ri: f64,
    delta: f64,
    dist: f64,
) {
    let k = cd.grain as usize;
    if let Some((reff, meff, v_in)) = impact {
        rep.note_impact(c.law, reff, meff, v_in, c.dt, k, || format!("wall {wid}"));
    }
    let ratio = delta / (2.0 * ri);
    if dist <= 0.0 {
        rep.note(f64::INFINITY, k, || {
            format!("its centre is beyond wall {wid} (facet {})", cd.facet)
        });
    } else if ratio > c.max_overlap {
        rep.note(ratio, k, || {
            format!("overlaps wall {wid} by {ratio:.3} of its diameter")
        });
    }
}

/// Law lane `q` of an evaluated batch back to its candidate: its history, impulse and
/// force, then (if `check`, else only for a contact that begins or at setup) the checks of
/// `check_wall_contact`. The AVX-512 path passes `check` only for the lanes whose checks a
/// vector test found able to note something.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn store_lane(
    c: &Ctx,
    (walls, cand): (&[(u64, Wall)], &[WallCand]),
    (b, g): (&Batch, &WallLanes),
    q: usize,
    (hist, out): (&mut [ContactHist], &mut [ContactOut]),
    rep: &mut PhaseReport,
    check: bool,
) {
    let ci = g.cand[q] as usize;
    let h = &mut hist[ci];
    h.s = [b.s[0][q], b.s[1][q], b.s[2][q]];
    let o = ContactOut {
        f: [b.f[0][q], b.f[1][q], b.f[2][q]],
        tq: [b.tq[0][q], b.tq[1][q], b.tq[2][q]],
        fnorm: b.fnorm[q],
        troll: [0.0; 3],
    };
    out[ci] = o;
    if c.update {
        h.impulse += o.fnorm * c.dt;
    }
    let began = g.began[q] || !c.update;
    if check || began {
        let cd = cand[ci];
        let impact = began.then(|| {
            let del = [b.del[0][q], b.del[1][q], b.del[2][q]];
            let vr = [b.vr[0][q], b.vr[1][q], b.vr[2][q]];
            (b.reff[q], b.meff[q], -dot(vr, del) / b.r[q])
        });
        let wid = walls[cd.slot as usize].0;
        check_wall_contact(
            c,
            rep,
            wid,
            &cd,
            impact,
            b.radsum[q],
            // (The overlap as the law computes it.)
            b.radsum[q] - b.r[q],
            g.ldist[q],
        );
    }
}

/// The grain's velocity `v` relative to the surface of the wall in `slot` (the wall's
/// velocity subtracted where walls move: `Ctx::wall_v`), the velocity the law takes.
#[inline(always)]
pub(crate) fn relative_velocity(c: &Ctx, slot: u32, v: V3) -> V3 {
    match c.wall_v.get(slot as usize) {
        Some(&w) => sub(v, w),
        None => v,
    }
}

/// The vector paths' law lanes `0..n` hold the grains' velocities: where walls move,
/// subtract each lane's wall velocity (the operation `relative_velocity` makes).
pub(crate) fn relative_lanes(c: &Ctx, cand: &[WallCand], b: &mut Batch, g: &WallLanes, n: usize) {
    if c.wall_v.is_empty() {
        return;
    }
    for q in 0..n {
        let w = c.wall_v[cand[g.cand[q] as usize].slot as usize];
        for (a, &wa) in w.iter().enumerate() {
            b.vr[a][q] -= wa;
        }
    }
}

/// A wall candidate in reach: a contact that begins now starts with no history. Returns
/// whether it began.
pub(crate) fn begin_wall_contact(h: &mut ContactHist, step: u64) -> bool {
    let began = !h.touching;
    if began {
        *h = ContactHist {
            start_step: step,
            touching: true,
            ..ContactHist::default()
        };
    }
    began
}

/// A wall candidate out of reach: record the contact if it just ended, and clear it.
pub(crate) fn clear_wall_contact(
    c: &Ctx,
    rep: &mut PhaseReport,
    wid: u64,
    k: usize,
    h: &mut ContactHist,
    o: &mut ContactOut,
) {
    if h.touching && c.record {
        rep.ended.push(EndedContact {
            id: c.id[k],
            partner: wid,
            is_wall: true,
            impulse: h.impulse,
            start_step: h.start_step,
            end_step: c.step,
            position: c.x.get(k),
        });
    }
    *h = ContactHist::default();
    *o = ContactOut::default();
}

/// The out-of-reach candidates of a group of a vector path (bit l of `gone`: candidate
/// `base + l`), in candidate order: an ended contact is recorded, the rest cleared.
#[allow(clippy::too_many_arguments)]
pub(crate) fn clear_lanes(
    c: &Ctx,
    walls: &[(u64, Wall)],
    cand: &[WallCand],
    base: usize,
    mut gone: u32,
    (hist, out): (&mut [ContactHist], &mut [ContactOut]),
    rep: &mut PhaseReport,
) {
    while gone != 0 {
        let l = gone.trailing_zeros() as usize;
        gone &= gone - 1;
        let ci = base + l;
        let cd = cand[ci];
        let wid = walls[cd.slot as usize].0;
        clear_wall_contact(c, rep, wid, cd.grain as usize, &mut hist[ci], &mut out[ci]);
    }
}

/// One candidate of a group that a vector path does not compress (candidate `ci`, lane
/// `lane` of the geometry), decided as the chunked path decides it: the vector geometry
/// where it is `Wall::hit`'s route and `geometry_ok` (the lane's inputs were filled),
/// `Wall::hit` itself elsewhere. A contact goes into law lane `*n` (its geometry,
/// candidate and grain; `*n` advances), any other candidate is cleared.
#[allow(clippy::too_many_arguments)]
pub(crate) fn place_candidate(
    c: &Ctx,
    walls: &[(u64, Wall)],
    cand: &[WallCand],
    (ci, lane, geometry_ok): (usize, usize, bool),
    (b, g): (&mut Batch, &mut WallLanes),
    (hist, out): (&mut [ContactHist], &mut [ContactOut]),
    rep: &mut PhaseReport,
    n: &mut usize,
) {
    let cd = cand[ci];
    let (wid, wall) = &walls[cd.slot as usize];
    let kg = cd.grain as usize;
    // (Alike grains: the radius without reading the radii, as `fill_lanes`.)
    let ri = match c.uniform {
        Some((r, _)) => r,
        None => c.radius[kg],
    };
    let is_rev = matches!(wall.shape, WallShape::Revolution { .. });
    let hit = if !geometry_ok || !is_rev || (g.near[lane] && !g.plain[lane]) {
        wall.hit(cd.facet, c.x.get(kg), ri, ri)
    } else if g.plain[lane] {
        Some(WallHit {
            facet: cd.facet,
            del: [g.del[0][lane], g.del[1][lane], g.del[2][lane]],
            dist: g.dist[lane],
            reff: g.reff[lane],
        })
    } else {
        None
    };
    match hit {
        Some(hit) => {
            let q = *n;
            for a in 0..3 {
                b.del[a][q] = hit.del[a];
            }
            b.reff[q] = hit.reff;
            g.ldist[q] = hit.dist;
            g.cand[q] = ci as u32;
            g.grain[q] = cd.grain;
            *n += 1;
        }
        None => clear_wall_contact(c, rep, *wid, kg, &mut hist[ci], &mut out[ci]),
    }
}

/// The block's wall contacts: by [`crate::force::wall::avx512`] where it can run, else in chunks.
pub(crate) fn wall_contacts(
    c: &Ctx,
    walls: &[(u64, Wall)],
    table: &FacetTable,
    cand: &[WallCand],
    hist: &mut [ContactHist],
    out: &mut [ContactOut],
    sc: &mut Scratch,
) -> PhaseReport {
    #[cfg(target_arch = "x86_64")]
    if out.len() == cand.len() && crate::force::wall::avx512::usable(c, table, cand, hist) {
        // SAFETY: `usable` holds and `out` has an entry per candidate (both checked on
        // this line), which is what `wall::avx512::wall_contacts` requires.
        return unsafe {
            crate::force::wall::avx512::wall_contacts(c, walls, table, cand, hist, out, sc)
        };
    }
    #[cfg(target_arch = "x86_64")]
    if out.len() == cand.len() && crate::force::wall::avx2::usable(c, table, cand, hist) {
        // SAFETY: `usable` holds (so the CPU has AVX2) and `out` has an entry per
        // candidate (both checked on this line), which is what `wall::avx2::wall_contacts`
        // requires.
        return unsafe {
            crate::force::wall::avx2::wall_contacts(c, walls, table, cand, hist, out, sc)
        };
    }
    wall_contacts_chunked(c, walls, table, cand, hist, out, sc)
}

/// The geometry's inputs for the candidates `cand` (a chunk of at most `BATCH`), lane by
/// lane, and per lane whether its facet is a revolution wall's. Returns the curvature
/// convention of the chunk's revolution facets (for the geometry) and whether they mix
/// conventions (then `Wall::hit` decides every lane).
pub(crate) fn fill_lanes(
    c: &Ctx,
    table: &FacetTable,
    cand: &[WallCand],
    g: &mut WallLanes,
    rev: &mut [bool; BATCH],
) -> (Option<Curvature>, bool) {
    let mut curv = None;
    let mut mixed = false;
    for (l, cd) in cand.iter().enumerate().take(BATCH) {
        let k = cd.grain as usize;
        let x = c.x.get(k);
        let fc = table.get(cd.slot, cd.facet);
        g.px[l] = x[0];
        g.py[l] = x[1];
        g.pz[l] = x[2];
        // (Alike grains: the radius without reading the radii, which nothing else of the
        // force phase reads, so that they are not in the cache.)
        g.ri[l] = match c.uniform {
            Some((r, _)) => r,
            None => c.radius[k],
        };
        g.ax[l] = fc.ax;
        g.ay[l] = fc.ay;
        // (A plane's lane computes on a zero segment and is never read.)
        for (q, &e) in fc.a.iter().chain(&fc.b).enumerate() {
            g.seg[q][l] = e;
        }
        g.seglen[l] = fc.seglen;
        g.cosphi[l] = fc.cosphi;
        g.lower[l] = fc.lower;
        g.upper[l] = fc.upper;
        rev[l] = fc.revolution;
        if fc.revolution {
            mixed |= curv.is_some_and(|cv| cv != fc.curvature);
            curv = Some(fc.curvature);
        }
    }
    (curv, mixed)
}

/// The block's wall contacts in chunks (see the module documentation).
pub(crate) fn wall_contacts_chunked(
    c: &Ctx,
    walls: &[(u64, Wall)],
    table: &FacetTable,
    cand: &[WallCand],
    hist: &mut [ContactHist],
    out: &mut [ContactOut],
    sc: &mut Scratch,
) -> PhaseReport {
    // (The pair phase has applied its last batch: the batch is free.)
    let Scratch {
        batch: b, walls: g, ..
    } = sc;
    let (b, g): (&mut Batch, &mut WallLanes) = (b, g);
    let rev = &mut [false; BATCH];
    let mut rep = PhaseReport::default();
    let (lawp, dt, step, update) = (c.law, c.dt, c.step, c.update);
    // The law lanes filled so far, and the friction coefficient they share.
    let mut n = 0usize;
    let mut mu = 0.0f64;
    let flush = |b: &mut Batch,
                 g: &WallLanes,
                 n: usize,
                 mu: f64,
                 hist: &mut [ContactHist],
                 out: &mut [ContactOut],
                 rep: &mut PhaseReport| {
        b.n = n;
        b.evaluate_given(lawp, mu, dt, update, c.kernels);
        for q in 0..n.min(BATCH) {
            store_lane(c, (walls, cand), (b, g), q, (hist, out), rep, true);
        }
        b.n = 0;
    };
    // (Law lanes fill across chunks: they keep their candidate's index in the block.)
    for c0 in (0..cand.len()).step_by(BATCH) {
        let c1 = (c0 + BATCH).min(cand.len());
        let m = c1 - c0;
        let (curv, mixed) = fill_lanes(c, table, &cand[c0..c1], g, rev);
        match curv {
            Some(Curvature::Hertz) => geometry::<1>(c.kernels, g, m),
            Some(Curvature::Lammps) => geometry::<2>(c.kernels, g, m),
            _ => geometry::<0>(c.kernels, g, m),
        }
        for (l, cd) in cand[c0..c1].iter().enumerate() {
            let ci = c0 + l;
            let k = cd.grain as usize;
            let (wid, wall) = &walls[cd.slot as usize];
            let ri = g.ri[l];
            let hit = if !rev[l] || mixed || (g.near[l] && !g.plain[l]) {
                wall.hit(cd.facet, c.x.get(k), ri, ri)
            } else if g.plain[l] {
                Some(WallHit {
                    facet: cd.facet,
                    del: [g.del[0][l], g.del[1][l], g.del[2][l]],
                    dist: g.dist[l],
                    reff: g.reff[l],
                })
            } else {
                None
            };
            let h = &mut hist[ci];
            match hit {
                Some(hit) => {
                    let began = begin_wall_contact(h, step);
                    if n > 0 && mu.to_bits() != wall.mu.to_bits() {
                        flush(b, g, n, mu, hist, out, &mut rep);
                        n = 0;
                    }
                    let h = &hist[ci];
                    mu = wall.mu;
                    let q = n;
                    let del = hit.del;
                    let v = relative_velocity(c, cd.slot, c.v.get(k));
                    let w = scale(c.omega.get(k), ri);
                    for a in 0..3 {
                        b.del[a][q] = del[a];
                        b.vr[a][q] = v[a];
                        b.wsum[a][q] = w[a];
                        b.s[a][q] = h.s[a];
                    }
                    b.rsq[q] = dot(del, del);
                    b.radsum[q] = ri;
                    b.ri[q] = ri;
                    b.rj[q] = ri;
                    b.reff[q] = hit.reff;
                    b.meff[q] = match c.uniform {
                        Some((_, m)) => m,
                        None => c.mass[k],
                    };
                    g.cand[q] = ci as u32;
                    g.began[q] = began;
                    g.ldist[q] = hit.dist;
                    n += 1;
                    if n == BATCH {
                        flush(b, g, n, mu, hist, out, &mut rep);
                        n = 0;
                    }
                }
                None => clear_wall_contact(c, &mut rep, *wid, k, h, &mut out[ci]),
            }
        }
    }
    if n > 0 {
        flush(b, g, n, mu, hist, out, &mut rep);
    }
    rep
}

/// The block's wall contacts one by one: the reference path.
pub(crate) fn wall_contacts_scalar(
    c: &Ctx,
    walls: &[(u64, Wall)],
    cand: &[WallCand],
    hist: &mut [ContactHist],
    out: &mut [ContactOut],
) -> PhaseReport {
    let mut rep = PhaseReport::default();
    let (lawp, dt, step, update) = (c.law, c.dt, c.step, c.update);
    for ((cd, h), o) in cand.iter().zip(hist.iter_mut()).zip(out.iter_mut()) {
        let k = cd.grain as usize;
        let (wid, wall) = &walls[cd.slot as usize];
        let ri = c.radius[k];
        match wall.hit(cd.facet, c.x.get(k), ri, ri) {
            Some(hit) => {
                let began = begin_wall_contact(h, step);
                let rsq = dot(hit.del, hit.del);
                let r = rsq.sqrt();
                let delta = ri - r;
                let cin = ContactIn {
                    del: hit.del,
                    rsq,
                    r,
                    delta,
                    reff: hit.reff,
                    vr: relative_velocity(c, cd.slot, c.v.get(k)),
                    wsum: scale(c.omega.get(k), ri),
                    wdiff: c.omega.get(k),
                    meff: c.mass[k],
                    mu: wall.mu,
                };
                *o = wall_law(lawp, &cin, &mut h.s, &mut h.roll, dt, update);
                if update {
                    h.impulse += o.fnorm * dt;
                }
                let impact =
                    (began || !update).then(|| (cin.reff, cin.meff, -dot(cin.vr, cin.del) / r));
                check_wall_contact(c, &mut rep, *wid, cd, impact, ri, delta, hit.dist);
            }
            None => clear_wall_contact(c, &mut rep, *wid, k, h, o),
        }
    }
    rep
}

/// The unit tests compare the two paths directly on random candidates of a hopper.
#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::LawParams;
    use crate::cpu::{CpuPath, Kernels};
    use crate::domain::SimBox;
    use crate::neighbor::HalfList;
    use crate::parallel::shared::Shared;
    use crate::vec3::V3;

    use crate::test_rng::Lcg;

    fn bits3(v: V3) -> [u64; 3] {
        v.map(f64::to_bits)
    }

    fn hopper(c: Curvature) -> Wall {
        Wall::hopper([0.0, 0.0], 10.0, 3.0, 0.0, 50.0, 160.0, 0.5, c).unwrap()
    }

    #[test]
    fn vector_paths_are_bitwise_the_scalar_path() {
        let plane = |mu| Wall::plane([0.0, 0.0, -2.0], [0.0, 0.0, 1.0], mu).unwrap();
        let cone = |mu| Wall::cone([0.0, 0.0], 3.0, 10.0, 0.0, 50.0, mu, Curvature::Hertz).unwrap();
        // (Shared mu and curvature: the AVX-512 and AVX2 paths run where the CPU has them;
        // otherwise only the chunked one.)
        for (walls, shared) in [
            (vec![hopper(Curvature::Lammps)], true),
            (vec![hopper(Curvature::Hertz), plane(0.5)], true),
            (vec![hopper(Curvature::Flat), plane(0.5)], true),
            (vec![hopper(Curvature::Hertz), cone(0.5), plane(0.5)], true),
            (vec![hopper(Curvature::Hertz), plane(0.3)], false),
            (vec![hopper(Curvature::Flat), plane(0.3)], false),
            (
                vec![hopper(Curvature::Lammps), plane(0.3), cone(0.4)],
                false,
            ),
            (vec![hopper(Curvature::Lammps), cone(0.5)], false),
        ] {
            let walls: Vec<(u64, Wall)> = walls
                .into_iter()
                .enumerate()
                .map(|(i, w)| (i as u64 + 4, w))
                .collect();
            assert_eq!(FacetTable::new(&walls).shared.is_some(), shared);
            for uniform in [false, true] {
                compare(&walls, uniform);
            }
        }
    }

    fn compare(walls: &[(u64, Wall)], uniform: bool) {
        let mut g = Lcg(11);
        let n = 3000;
        let (mut x, mut v, mut w, mut radius, mut mass) = (vec![], vec![], vec![], vec![], vec![]);
        let mut cand = Vec::new();
        for k in 0..n {
            // Grains near the hopper's wall: on the cone, the cylinder, at the junction
            // (z = 50), at the aperture rim (z = 0), and some beyond the wall.
            let z = match k % 5 {
                0 => 50.0 + 2.0 * (g.next() - 0.5),
                1 => 0.0 + 2.0 * (g.next() - 0.5),
                _ => 100.0 * g.next(),
            };
            let rw = if z < 50.0 {
                3.0 + 7.0 * z.max(0.0) / 50.0
            } else {
                10.0
            };
            let rr = if uniform {
                0.5
            } else {
                0.5 + 0.1 * (g.next() - 0.5)
            };
            let rho = rw - rr * (-0.2 + 1.7 * g.next());
            let phi = std::f64::consts::TAU * g.next();
            x.push([rho * phi.cos(), rho * phi.sin(), z]);
            v.push([g.next() - 0.5, g.next() - 0.5, g.next() - 0.5]);
            w.push([g.next() - 0.5, g.next() - 0.5, g.next() - 0.5]);
            radius.push(rr);
            mass.push(if uniform {
                0.52
            } else {
                0.52 * (1.0 + 0.1 * g.next())
            });
            for (slot, (_, wall)) in walls.iter().enumerate() {
                for facet in 0..wall.n_facets() {
                    if (k + slot) % 3 != 0 || slot == 0 {
                        cand.push(WallCand {
                            grain: k as u32,
                            slot: slot as u32,
                            facet,
                        });
                    }
                }
            }
        }
        let id: Vec<u64> = (0..n as u64).collect();
        let list = HalfList::default();
        let sbox = SimBox::new([-20.0, -20.0, -10.0], [20.0, 20.0, 170.0], [false; 3]).unwrap();
        // The paper's law, and a Hooke law of like forces at these overlaps.
        let hooke = LawParams {
            normal: crate::contact::Normal::Hooke,
            kn: 4e5 * 0.005,
            kt: 4e5 * 0.005 * 2.0 / 7.0,
            ..LawParams::default()
        };
        // Every path the CPU has, for each of the two.
        let paths = || CpuPath::ALL.into_iter().filter(|p| p.supported());
        // And the paper's law with LAMMPS' wall history after a slip.
        let lammps = LawParams {
            wall_slip: crate::contact::WallSlip::Lammps,
            ..LawParams::default()
        };
        let cases = [LawParams::default(), hooke, lammps]
            .into_iter()
            .flat_map(|l| {
                [true, false]
                    .into_iter()
                    .flat_map(move |u| paths().map(move |p| (l, u, p)))
            });
        // Walls at rest, and walls moving (each slot its own velocity: see `motion`).
        let moving: Vec<V3> = (0..walls.len())
            .map(|k| [0.3 - 0.1 * k as f64, -0.2, 0.15 * k as f64 - 0.1])
            .collect();
        let cases = cases.flat_map(|c| [(c, false), (c, true)]);
        for ((law, update, path), moves) in cases {
            let ctx = Ctx {
                sbox: &sbox,
                law: &law,
                list: &list,
                owner: &[],
                id: &id,
                x: Shared::from_ref(&x),
                v: Shared::from_ref(&v),
                omega: Shared::from_ref(&w),
                radius: &radius,
                mass: &mass,
                uniform: uniform.then_some((0.5, 0.52)),
                dt: 1e-4,
                step: 7,
                update,
                record: true,
                keep: false,
                max_overlap: 0.05,
                simd_ok: true,
                kernels: Kernels::new(path).unwrap(),
                wall_v: if moves { &moving } else { &[] },
            };
            // Some candidates touching already, with history; some not.
            let mut h0 = vec![ContactHist::default(); cand.len()];
            for (q, h) in h0.iter_mut().enumerate() {
                if q % 2 == 0 {
                    h.touching = true;
                    h.s = [1e-3 * (g.next() - 0.5), 1e-2 * (g.next() - 0.5), 0.0];
                    h.impulse = g.next();
                    h.start_step = 3;
                }
            }
            let table = FacetTable::new(walls);
            let mut sc = Scratch::default();
            let mut hb = h0.clone();
            let mut ob = vec![ContactOut::default(); cand.len()];
            let rb = wall_contacts_scalar(&ctx, walls, &cand, &mut hb, &mut ob);
            // The dispatching path (the vector one of `ctx.kernels` where it can run), and the
            // chunked one.
            for path in 0..2 {
                let mut ha = h0.clone();
                let mut oa = vec![ContactOut::default(); cand.len()];
                let ra = if path == 0 {
                    wall_contacts(&ctx, walls, &table, &cand, &mut ha, &mut oa, &mut sc)
                } else {
                    wall_contacts_chunked(&ctx, walls, &table, &cand, &mut ha, &mut oa, &mut sc)
                };
                same(&cand, (&ha, &hb), (&oa, &ob), (&ra, &rb));
            }
        }
    }

    type Pair<'a, T> = (&'a T, &'a T);

    fn same(
        cand: &[WallCand],
        (ha, hb): Pair<[ContactHist]>,
        (oa, ob): Pair<[ContactOut]>,
        (ra, rb): Pair<PhaseReport>,
    ) {
        let mut touching = 0;
        for q in 0..cand.len() {
            assert_eq!(ha[q].touching, hb[q].touching, "candidate {q}");
            touching += ha[q].touching as usize;
            assert_eq!(bits3(ha[q].s), bits3(hb[q].s), "s of candidate {q}");
            assert_eq!(ha[q].impulse.to_bits(), hb[q].impulse.to_bits());
            assert_eq!(ha[q].start_step, hb[q].start_step);
            assert_eq!(bits3(oa[q].f), bits3(ob[q].f), "f of candidate {q}");
            assert_eq!(bits3(oa[q].tq), bits3(ob[q].tq), "tq of candidate {q}");
            assert_eq!(oa[q].fnorm.to_bits(), ob[q].fnorm.to_bits());
        }
        assert!(touching > cand.len() / 8, "{touching} of {}", cand.len());
        assert!(touching < cand.len(), "some candidates must miss");
        assert_eq!(ra.ended, rb.ended);
        assert!(!ra.ended.is_empty());
        assert_eq!(
            ra.worst.as_ref().map(|w| (w.0.to_bits(), w.1, w.2.clone())),
            rb.worst.as_ref().map(|w| (w.0.to_bits(), w.1, w.2.clone()))
        );
        assert!(ra.worst.is_some(), "some grains are beyond the wall");
    }
}
