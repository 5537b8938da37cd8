//! The geometry of grain-wall contacts in vector lanes: every wall's facets as a table,
//! and the distance, contact vector and effective radius of a chunk of candidates.

use crate::contact::batch::BATCH;
use crate::cpu::Kernels;
use crate::walls::{
    contact_vector, facet_reff, seg_foot, segment_cosphi, segment_len, Curvature, Wall, WallShape,
};

/// The constants of one facet that the geometry reads (computed by the helpers `Wall::hit`
/// uses, so the same values).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Facet {
    /// A segment of a revolution wall's profile (else a plane: the scalar path).
    pub(super) revolution: bool,
    /// Axis (x, y); the segment's ends (r, z).
    pub(super) ax: f64,
    pub(super) ay: f64,
    pub(super) a: [f64; 2],
    pub(super) b: [f64; 2],
    /// The segment's length, and |cos| of its normal's angle to the horizontal.
    pub(super) seglen: f64,
    pub(super) cosphi: f64,
    /// Whether a segment precedes / follows this one in the profile.
    pub(super) lower: bool,
    pub(super) upper: bool,
    pub(super) curvature: Curvature,
}

/// Every wall's facets, indexed by (wall slot, facet).
pub(crate) struct FacetTable {
    first: Vec<usize>,
    facets: Vec<Facet>,
    /// The same constants as arrays by global facet index (`first[slot] + facet`), for the
    /// AVX-512 path's gathers (see `force::wall::avx512`).
    pub(crate) soa: FacetSoa,
    /// `Some((mu, curvature code))` when every wall has the same friction coefficient and
    /// every revolution wall the same curvature convention (0 flat, 1 Hertz, 2 LAMMPS'):
    /// the AVX-512 path's law lanes then never need flushing for a change of mu, and its
    /// geometry one convention.
    pub(crate) shared: Option<(f64, u8)>,
}

/// [`Facet`]'s fields as arrays (see [`FacetTable::soa`]); `flags` holds bit 0 for a
/// revolution facet, bit 1 for `lower`, bit 2 for `upper`.
#[derive(Default)]
pub(crate) struct FacetSoa {
    pub first: Vec<i32>,
    pub ax: Vec<f64>,
    pub ay: Vec<f64>,
    pub seg: [Vec<f64>; 4],
    pub seglen: Vec<f64>,
    pub cosphi: Vec<f64>,
    pub flags: Vec<i32>,
}

/// The curvature code of a convention, as the `CURV` of [`geometry`].
fn curvature_code(c: Curvature) -> u8 {
    match c {
        Curvature::Flat => 0,
        Curvature::Hertz => 1,
        Curvature::Lammps => 2,
    }
}

impl FacetTable {
    pub(crate) fn new(walls: &[(u64, Wall)]) -> Self {
        let mut first = Vec::with_capacity(walls.len());
        let mut facets = Vec::new();
        for (_, w) in walls {
            first.push(facets.len());
            match &w.shape {
                WallShape::Plane { .. } => facets.push(Facet::default()),
                WallShape::Revolution { axis, profile } => {
                    let nseg = profile.len() - 1;
                    for k in 0..nseg {
                        let (a, b) = (profile[k], profile[k + 1]);
                        facets.push(Facet {
                            revolution: true,
                            ax: axis[0],
                            ay: axis[1],
                            a,
                            b,
                            seglen: segment_len(a, b),
                            cosphi: segment_cosphi(a, b),
                            lower: k > 0,
                            upper: k + 1 < nseg,
                            curvature: w.curvature,
                        });
                    }
                }
            }
        }
        let mut soa = FacetSoa {
            first: first.iter().map(|&f| f as i32).collect(),
            ..FacetSoa::default()
        };
        for f in &facets {
            soa.ax.push(f.ax);
            soa.ay.push(f.ay);
            for (q, &e) in f.a.iter().chain(&f.b).enumerate() {
                soa.seg[q].push(e);
            }
            soa.seglen.push(f.seglen);
            soa.cosphi.push(f.cosphi);
            soa.flags
                .push(f.revolution as i32 | (f.lower as i32) << 1 | (f.upper as i32) << 2);
        }
        let mu = walls.first().map(|(_, w)| w.mu);
        let same_mu = walls
            .iter()
            .all(|(_, w)| Some(w.mu.to_bits()) == mu.map(f64::to_bits));
        let mut curv = facets.iter().filter(|f| f.revolution).map(|f| f.curvature);
        let first_curv = curv.next();
        let same_curv = curv.all(|c| Some(c) == first_curv);
        let fits = facets.len() < i32::MAX as usize;
        let shared = match mu {
            Some(mu) if same_mu && same_curv && fits => {
                Some((mu, first_curv.map_or(0, curvature_code)))
            }
            _ => None,
        };
        Self {
            first,
            facets,
            soa,
            shared,
        }
    }

    pub(super) fn get(&self, slot: u32, facet: u32) -> &Facet {
        &self.facets[self.first[slot as usize] + facet as usize]
    }
}

/// Per-thread lanes of the geometry: inputs, then outputs.
pub(crate) struct WallLanes {
    pub(crate) px: [f64; BATCH],
    pub(crate) py: [f64; BATCH],
    pub(crate) pz: [f64; BATCH],
    pub(crate) ri: [f64; BATCH],
    pub(crate) ax: [f64; BATCH],
    pub(crate) ay: [f64; BATCH],
    /// The segment's ends: r and z of a, r and z of b.
    pub(crate) seg: [[f64; BATCH]; 4],
    pub(crate) seglen: [f64; BATCH],
    pub(crate) cosphi: [f64; BATCH],
    pub(crate) lower: [bool; BATCH],
    pub(crate) upper: [bool; BATCH],
    /// Within reach of the segment (d < R), and within reach with an interior foot far from
    /// the segment's ends (the lanes whose contact the vector pass computes).
    pub(crate) near: [bool; BATCH],
    pub(crate) plain: [bool; BATCH],
    pub(crate) del: [[f64; BATCH]; 3],
    pub(crate) dist: [f64; BATCH],
    pub(crate) reff: [f64; BATCH],
    /// Per law lane: the candidate (index in the block), whether it began, its signed
    /// distance.
    pub(crate) cand: [u32; BATCH],
    pub(crate) began: [bool; BATCH],
    pub(crate) ldist: [f64; BATCH],
    /// Per law lane, its grain (the AVX-512 path's gathers).
    pub(crate) grain: [u32; BATCH],
}

impl Default for WallLanes {
    fn default() -> Self {
        let z = [0.0; BATCH];
        let f = [false; BATCH];
        Self {
            px: z,
            py: z,
            pz: z,
            ri: z,
            ax: z,
            ay: z,
            seg: [z; 4],
            seglen: z,
            cosphi: z,
            lower: f,
            upper: f,
            near: f,
            plain: f,
            del: [z; 3],
            dist: z,
            reff: z,
            cand: [0; BATCH],
            began: f,
            ldist: z,
            grain: [0; BATCH],
        }
    }
}

/// The contact geometry of the first `m` lanes, as [`Wall::hit`] for a foot inside the
/// segment (by the same helpers: `walls::seg_foot`, `contact_vector`, `facet_reff`), without
/// branches so that it runs in vector lanes; `CURV` is the lanes' curvature convention
/// (0 flat, 1 Hertz, 2 LAMMPS'). A lane is `plain` where `Wall::hit` would take exactly this
/// route: within reach, foot inside the segment (0 <= t <= 1), and the foot at least a grain
/// radius from every end shared with a neighbour segment (then no contact patch reaches the
/// corner, and `Wall::hit`'s merge test fails at its first condition,
/// |t - t_v| L < patch <= R).
#[inline(always)]
fn geometry_lanes<const CURV: u8>(g: &mut WallLanes, m: usize) {
    let curvature = match CURV {
        1 => Curvature::Hertz,
        2 => Curvature::Lammps,
        _ => Curvature::Flat,
    };
    for l in 0..m.min(BATCH) {
        let (x, y, z, radius) = (g.px[l], g.py[l], g.pz[l], g.ri[l]);
        let (a, b) = ([g.seg[0][l], g.seg[1][l]], [g.seg[2][l], g.seg[3][l]]);
        let dx = x - g.ax[l];
        let dy = y - g.ay[l];
        let rho = (dx * dx + dy * dy).sqrt();
        let (t, rc, zc, d) = seg_foot(a, b, rho, z);
        // Negated, as `Wall::hit`'s `d >= cutoff` test: NaN counts as within reach there.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let near = !(d >= radius);
        let seglen = g.seglen[l];
        let inside_seg = (0.0..=1.0).contains(&t);
        let clear_lower = !g.lower[l] | ((t - 0.0).abs() * seglen >= radius);
        let clear_upper = !g.upper[l] | ((t - 1.0).abs() * seglen >= radius);
        g.near[l] = near;
        g.plain[l] = near & inside_seg & clear_lower & clear_upper;
        let (del, dist) = contact_vector(a, b, [dx, dy, rho, z], [rc, zc, d], false);
        g.dist[l] = dist;
        g.reff[l] = facet_reff(curvature, radius, rc, g.cosphi[l]);
        for (q, &e) in del.iter().enumerate() {
            g.del[q][l] = e;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn geometry_avx512<const CURV: u8>(g: &mut WallLanes, m: usize) {
    geometry_lanes::<CURV>(g, m);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn geometry_avx2<const CURV: u8>(g: &mut WallLanes, m: usize) {
    geometry_lanes::<CURV>(g, m);
}

/// [`geometry_lanes`] compiled for the widest vector unit of the CPU path `k`.
pub(crate) fn geometry<const CURV: u8>(k: Kernels, g: &mut WallLanes, m: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if k.avx512() {
            // SAFETY: the same code compiled for AVX-512F, which the CPU has (`k` is made
            // only for a path the CPU runs).
            unsafe { geometry_avx512::<CURV>(g, m) };
            return;
        }
        if k.avx2() {
            // SAFETY: as above, for AVX2.
            unsafe { geometry_avx2::<CURV>(g, m) };
            return;
        }
    }
    geometry_lanes::<CURV>(g, m);
}
