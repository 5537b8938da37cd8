//! Walls: infinite planes of any orientation and surfaces of revolution about a vertical axis
//! (a polyline profile r(z): one vertical segment is a cylinder, one slanted segment a cone,
//! a cone under a cylinder is the paper's hopper). A wall acts on a grain with the same law as
//! a grain does, as a body of infinite mass at rest, with its own friction coefficient.
//!
//! Each wall is split into facets (a plane has one; a revolution wall has one per profile
//! segment) and a wall contact is keyed by (grain id, wall id, facet), so that each carries its
//! own tangential history.
//!
//! ## Corners of a profile
//! A grain whose closest point on a segment is interior to that segment touches that facet.
//! Where the closest point is a free end of the profile (the aperture rim, the top rim), the
//! grain touches that rim, with R_eff = R_i.
//! - Where the wall bends away from the grains (a reflex corner), a grain near the vertex has
//!   its closest point at the vertex on both segments; that edge contact is counted once, by
//!   the upper segment.
//! - Where the wall bends towards the grains (the cone-cylinder junction of a hopper: the
//!   region is locally convex), a grain near the vertex has interior feet on both segments.
//!   If both contact patches (radius sqrt(R_i^2 - dist^2) on each face) reach the vertex, the
//!   grain touches one continuous kinked surface and only the nearer facet is a contact;
//!   otherwise (a sharp corner, a grain in the angle of two faces) both are, as for a grain in
//!   the corner of a box. LAMMPS' region union counts both in either case, which roughly
//!   doubles the force on a grain sitting at the junction.
//!
//! ## Curvature convention (the Hertz factor h = sqrt(delta R_eff))
//! - [`Curvature::Flat`]: R_eff = R_i for every wall contact, as for a plane.
//! - [`Curvature::Hertz`] (default for revolution walls): the wall's curvature at the contact
//!   enters through Hertz' equivalent radius. A straight profile segment is flat along the
//!   meridian (R_1 = R_i); around the axis a grain inside sees a concave surface of normal
//!   radius of curvature rho = r_c / cos(phi) (r_c the local radius, phi the angle between
//!   the surface normal and the horizontal), so 1/R_2 = 1/R_i - 1/rho; R_eff = sqrt(R_1 R_2).
//! - [`Curvature::Lammps`]: LAMMPS' `fix wall/gran/region` convention: the wall is given a
//!   radius of curvature of -2 r_c (r_c the local radius of the cylinder or cone at the contact)
//!   and R_eff = R_i R_w / (R_i + R_w). Compared with `Hertz`, for R = 10 d and d = 1 the two
//!   effective radii differ by 0.03 % (0.51282 against 0.51299), so forces differ by half that.
//!
//! Rim contacts (a free end of a profile) always use R_eff = R_i.

use crate::error::{out_of_range, Result};
use crate::vec3::{dot, norm, V3};

/// How a curved wall's curvature enters the Hertz factor; see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Curvature {
    Flat,
    #[default]
    Hertz,
    Lammps,
}

#[derive(Debug, Clone, PartialEq)]
pub enum WallShape {
    /// Grains live on the side the unit `normal` points to.
    Plane { point: V3, normal: V3 },
    /// Surface of revolution about the vertical line through (`axis[0]`, `axis[1]`), with the
    /// profile given as (r, z) points with z strictly increasing; grains live inside.
    Revolution {
        axis: [f64; 2],
        profile: Vec<[f64; 2]>,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Wall {
    pub shape: WallShape,
    /// Grain-wall friction coefficient.
    pub mu: f64,
    pub curvature: Curvature,
}

/// A grain's contact geometry with one facet of a wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallHit {
    pub facet: u32,
    /// From the contact point to the grain centre.
    pub del: V3,
    /// Distance from the contact point to the centre (signed: negative if the centre is
    /// beyond the wall surface).
    pub dist: f64,
    pub reff: f64,
}

impl Wall {
    /// An infinite plane through `point`; grains on the side `normal` points to.
    pub fn plane(point: V3, normal: V3, mu: f64) -> Result<Self> {
        let n = norm(normal);
        if !(n.is_finite() && n > 0.0) {
            return Err(out_of_range(
                "plane normal",
                format!("{normal:?}"),
                "must be a non-zero finite vector",
            ));
        }
        let w = Self {
            shape: WallShape::Plane {
                point,
                normal: [normal[0] / n, normal[1] / n, normal[2] / n],
            },
            mu,
            curvature: Curvature::Flat,
        };
        w.validate()?;
        Ok(w)
    }

    /// The inside of a vertical cylinder of `radius` between `z_lo` and `z_hi` (open ends).
    pub fn cylinder(
        axis: [f64; 2],
        radius: f64,
        z_lo: f64,
        z_hi: f64,
        mu: f64,
        curvature: Curvature,
    ) -> Result<Self> {
        Self::revolution(axis, vec![[radius, z_lo], [radius, z_hi]], mu, curvature)
    }

    /// The inside of a vertical cone, radius `r_lo` at `z_lo` to `r_hi` at `z_hi` (open ends).
    pub fn cone(
        axis: [f64; 2],
        r_lo: f64,
        r_hi: f64,
        z_lo: f64,
        z_hi: f64,
        mu: f64,
        curvature: Curvature,
    ) -> Result<Self> {
        Self::revolution(axis, vec![[r_lo, z_lo], [r_hi, z_hi]], mu, curvature)
    }

    /// The paper's hopper wall: a cone from the aperture radius `r_f` at `z0` to `radius` at
    /// `z0 + z_f`, under a cylinder of `radius` up to `z_top`.
    #[allow(clippy::too_many_arguments)]
    pub fn hopper(
        axis: [f64; 2],
        radius: f64,
        r_f: f64,
        z0: f64,
        z_f: f64,
        z_top: f64,
        mu: f64,
        curvature: Curvature,
    ) -> Result<Self> {
        Self::revolution(
            axis,
            vec![[r_f, z0], [radius, z0 + z_f], [radius, z_top]],
            mu,
            curvature,
        )
    }

    pub fn revolution(
        axis: [f64; 2],
        profile: Vec<[f64; 2]>,
        mu: f64,
        curvature: Curvature,
    ) -> Result<Self> {
        let w = Self {
            shape: WallShape::Revolution { axis, profile },
            mu,
            curvature,
        };
        w.validate()?;
        Ok(w)
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.mu.is_finite() && self.mu >= 0.0) {
            return Err(out_of_range("wall mu", self.mu, "must be finite and >= 0"));
        }
        match &self.shape {
            WallShape::Plane { point, .. } => {
                if !crate::vec3::is_finite(*point) {
                    return Err(out_of_range(
                        "plane point",
                        format!("{point:?}"),
                        "must be finite",
                    ));
                }
            }
            WallShape::Revolution { axis, profile } => {
                if !(axis[0].is_finite() && axis[1].is_finite()) {
                    return Err(out_of_range(
                        "wall axis",
                        format!("{axis:?}"),
                        "must be finite",
                    ));
                }
                if profile.len() < 2 {
                    return Err(out_of_range(
                        "wall profile",
                        profile.len(),
                        "needs at least 2 (r, z) points",
                    ));
                }
                for p in profile {
                    if !(p[0].is_finite() && p[0] > 0.0 && p[1].is_finite()) {
                        return Err(out_of_range(
                            "wall profile radius",
                            p[0],
                            "must be finite and > 0",
                        ));
                    }
                }
                for w in profile.windows(2) {
                    if w[1][1].partial_cmp(&w[0][1]) != Some(std::cmp::Ordering::Greater) {
                        return Err(out_of_range(
                            "wall profile z",
                            w[1][1],
                            "z must increase strictly along the profile",
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    pub fn n_facets(&self) -> u32 {
        match &self.shape {
            WallShape::Plane { .. } => 1,
            WallShape::Revolution { profile, .. } => (profile.len() - 1) as u32,
        }
    }

    /// Whether a grain centre at `x` is within `cutoff` of facet `facet`, ignoring the corner
    /// rules: the wall candidates chosen at a neighbor build are a superset of the contacts
    /// that can form before the next build.
    pub fn near(&self, facet: u32, x: V3, cutoff: f64) -> bool {
        match &self.shape {
            WallShape::Plane { point, normal } => {
                dot([x[0] - point[0], x[1] - point[1], x[2] - point[2]], *normal) < cutoff
            }
            WallShape::Revolution { axis, profile } => {
                let rho = ((x[0] - axis[0]).powi(2) + (x[1] - axis[1]).powi(2)).sqrt();
                let k = facet as usize;
                seg_foot(profile[k], profile[k + 1], rho, x[2]).3 < cutoff
            }
        }
    }

    /// Contact geometry of a grain at `x` with facet `facet`, if the grain centre is within
    /// `cutoff` of that facet (following the corner rule in the module docs).
    #[inline]
    pub fn hit(&self, facet: u32, x: V3, radius: f64, cutoff: f64) -> Option<WallHit> {
        match &self.shape {
            WallShape::Plane { point, normal } => {
                let dist = dot([x[0] - point[0], x[1] - point[1], x[2] - point[2]], *normal);
                if dist < cutoff {
                    Some(WallHit {
                        facet: 0,
                        del: [normal[0] * dist, normal[1] * dist, normal[2] * dist],
                        dist,
                        reff: radius,
                    })
                } else {
                    None
                }
            }
            WallShape::Revolution { axis, profile } => {
                let dx = x[0] - axis[0];
                let dy = x[1] - axis[1];
                let rho = (dx * dx + dy * dy).sqrt();
                let z = x[2];
                let k = facet as usize;
                let nseg = profile.len() - 1;
                let (a, b) = (profile[k], profile[k + 1]);
                let (t, rc, zc, d) = seg_foot(a, b, rho, z);
                // Out of reach whatever the end conditions below (most candidates, most
                // steps): decided before the costlier tests of the segment's ends.
                if d >= cutoff {
                    return None;
                }
                if t > 1.0 {
                    // Beyond the top end: a contact only with a free rim.
                    if k + 1 != nseg {
                        return None;
                    }
                } else if t < 0.0 {
                    // Below the bottom end: a free rim, or a vertex both segments clamp to
                    // (a reflex corner), counted by the upper segment only.
                    if k != 0 && seg_foot(profile[k - 1], a, rho, z).0 <= 1.0 {
                        return None;
                    }
                } else {
                    // Interior foot. Near a shared vertex where the neighbour segment is
                    // touched too and both contact patches reach the vertex, the two form one
                    // contact with a continuous surface: keep only the nearer facet.
                    let patch = |dd: f64| (radius * radius - dd * dd).max(0.0).sqrt();
                    let seglen = segment_len(a, b);
                    let merged_away = |n: usize, t_vertex: f64| {
                        let (pa, pb) = (profile[n], profile[n + 1]);
                        let (tn, _, _, dn) = seg_foot(pa, pb, rho, z);
                        if !(0.0..=1.0).contains(&tn) || dn >= cutoff {
                            return false;
                        }
                        let nlen = segment_len(pa, pb);
                        let tn_vertex = if n < k { 1.0 } else { 0.0 };
                        let reach_k = (t - t_vertex).abs() * seglen < patch(d);
                        let reach_n = (tn - tn_vertex).abs() * nlen < patch(dn);
                        reach_k && reach_n && (dn < d || (dn == d && n < k))
                    };
                    if (k > 0 && merged_away(k - 1, 0.0))
                        || (k + 1 < nseg && merged_away(k + 1, 1.0))
                    {
                        return None;
                    }
                }
                let rim = !(0.0..=1.0).contains(&t);
                let (del, dist) = contact_vector(a, b, [dx, dy, rho, z], [rc, zc, d], rim);
                let reff = if rim {
                    radius
                } else {
                    facet_reff(self.curvature, radius, rc, segment_cosphi(a, b))
                };
                Some(WallHit {
                    facet,
                    del,
                    dist,
                    reff,
                })
            }
        }
    }
}

impl Wall {
    /// A flat encoding for checkpoints: (kind, curvature, mu, parameters), kind 0 = plane
    /// (point, normal), 1 = revolution (axis x, axis y, then r, z of each profile point);
    /// curvature 0 = flat, 1 = hertz, 2 = lammps.
    pub fn encode(&self) -> (u8, u8, f64, Vec<f64>) {
        let c = match self.curvature {
            Curvature::Flat => 0,
            Curvature::Hertz => 1,
            Curvature::Lammps => 2,
        };
        match &self.shape {
            WallShape::Plane { point, normal } => (
                0,
                c,
                self.mu,
                vec![
                    point[0], point[1], point[2], normal[0], normal[1], normal[2],
                ],
            ),
            WallShape::Revolution { axis, profile } => {
                let mut p = vec![axis[0], axis[1]];
                for q in profile {
                    p.extend_from_slice(q);
                }
                (1, c, self.mu, p)
            }
        }
    }

    /// Inverse of [`Wall::encode`], validated.
    pub fn decode(kind: u8, curvature: u8, mu: f64, params: &[f64]) -> Result<Self> {
        let curvature = match curvature {
            0 => Curvature::Flat,
            1 => Curvature::Hertz,
            2 => Curvature::Lammps,
            c => {
                return Err(out_of_range(
                    "wall curvature code",
                    c,
                    "0 (flat), 1 (hertz) or 2 (lammps)",
                ))
            }
        };
        match kind {
            0 if params.len() == 6 => {
                let mut w = Wall::plane(
                    [params[0], params[1], params[2]],
                    [params[3], params[4], params[5]],
                    mu,
                )?;
                w.curvature = curvature;
                Ok(w)
            }
            1 if params.len() >= 6 && params.len().is_multiple_of(2) => {
                let profile = params[2..].chunks(2).map(|q| [q[0], q[1]]).collect();
                Wall::revolution([params[0], params[1]], profile, mu, curvature)
            }
            _ => Err(out_of_range(
                "wall encoding",
                format!("kind {kind} with {} parameters", params.len()),
                "kind 0 with 6 parameters, or kind 1 with 2 + 2k parameters (k >= 2)",
            )),
        }
    }
}

/// The length of the profile segment a -> b.
#[inline(always)]
pub(crate) fn segment_len(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt()
}

/// |cos phi| of the segment a -> b: phi the angle between its surface normal and the
/// horizontal.
#[inline(always)]
pub(crate) fn segment_cosphi(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (sr, sz) = (b[0] - a[0], b[1] - a[1]);
    sz.abs() / (sr * sr + sz * sz).sqrt()
}

/// The contact of a grain at `(dx, dy)` from the axis (`rho` its distance to it) and height
/// `z`, with its foot `(rc, zc)` at distance `d` on the segment a -> b: the vector from the
/// contact point to the centre, and the signed distance (negative if the centre is beyond
/// the surface; a rim contact is always inside).
#[inline(always)]
pub(crate) fn contact_vector(
    a: [f64; 2],
    b: [f64; 2],
    [dx, dy, rho, z]: [f64; 4],
    [rc, zc, d]: [f64; 3],
    rim: bool,
) -> (V3, f64) {
    let dr = rho - rc;
    let dz = z - zc;
    // Unit radial direction (any horizontal one on the axis itself).
    let (ex, ey) = if rho > 0.0 {
        (dx / rho, dy / rho)
    } else {
        (1.0, 0.0)
    };
    // Inside means on the axis side of the segment line.
    let (sr, sz) = (b[0] - a[0], b[1] - a[1]);
    let side = sz * (rc - rho) - sr * (zc - z);
    let inside = rim || side >= 0.0;
    ([dr * ex, dr * ey, dz], if inside { d } else { -d })
}

/// R_eff of a contact with the inside of a segment (not a rim), whose foot lies at radius
/// `rc`, by the wall's curvature convention (see the module documentation).
#[inline(always)]
pub(crate) fn facet_reff(curvature: Curvature, radius: f64, rc: f64, cosphi: f64) -> f64 {
    match curvature {
        Curvature::Flat => radius,
        Curvature::Hertz => {
            let inv_r2 = 1.0 / radius - cosphi / rc;
            if inv_r2 > 0.0 {
                (radius / inv_r2).sqrt()
            } else {
                radius
            }
        }
        Curvature::Lammps => {
            let rw = -2.0 * rc;
            radius * rw / (rw + radius)
        }
    }
}

/// Foot of the point (r, z) on the segment a -> b in the meridional plane: the projection
/// parameter t (unclamped), the clamped foot (r_c, z_c) and the distance to it.
#[inline(always)]
pub(crate) fn seg_foot(a: [f64; 2], b: [f64; 2], r: f64, z: f64) -> (f64, f64, f64, f64) {
    let (sr, sz) = (b[0] - a[0], b[1] - a[1]);
    let t = ((r - a[0]) * sr + (z - a[1]) * sz) / (sr * sr + sz * sz);
    let tc = t.clamp(0.0, 1.0);
    let (rc, zc) = (a[0] + tc * sr, a[1] + tc * sz);
    (t, rc, zc, ((r - rc).powi(2) + (z - zc).powi(2)).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_distance_and_direction() {
        let w = Wall::plane([0.0, 0.0, 1.0], [0.0, 0.0, 2.0], 0.5).unwrap();
        let h = w.hit(0, [3.0, 4.0, 1.4], 0.5, 0.5).unwrap();
        assert!((h.dist - 0.4).abs() < 1e-15);
        assert!((h.del[2] - 0.4).abs() < 1e-15);
        assert!(w.hit(0, [0.0, 0.0, 1.6], 0.5, 0.5).is_none());
    }

    #[test]
    fn cylinder_pushes_inward() {
        let w = Wall::cylinder([0.0, 0.0], 10.0, 0.0, 100.0, 0.5, Curvature::Flat).unwrap();
        let h = w.hit(0, [9.6, 0.0, 50.0], 0.5, 0.5).unwrap();
        assert!((h.dist - 0.4).abs() < 1e-12);
        assert!(h.del[0] < 0.0, "from wall to grain points to the axis");
    }

    #[test]
    fn hopper_junction_counts_one_contact() {
        let w = Wall::hopper(
            [0.0, 0.0],
            10.0,
            3.0,
            0.0,
            50.0,
            160.0,
            0.5,
            Curvature::Hertz,
        )
        .unwrap();
        // A grain right at the convex junction, pressed into the corner.
        let x = [9.55, 0.0, 50.05];
        let hits: Vec<_> = (0..w.n_facets())
            .filter_map(|f| w.hit(f, x, 0.5, 0.5))
            .collect();
        assert_eq!(hits.len(), 1, "{hits:?}");
        // The aperture rim is a contact for a grain passing through it.
        let rim = w.hit(0, [2.7, 0.0, -0.2], 0.5, 0.5).unwrap();
        assert!((rim.reff - 0.5).abs() < 1e-15);
    }

    #[test]
    fn hertz_curvature_close_to_lammps_convention() {
        let mk = |c| Wall::cylinder([0.0, 0.0], 10.0, 0.0, 100.0, 0.5, c).unwrap();
        let x = [9.6, 0.0, 50.0];
        let a = mk(Curvature::Hertz).hit(0, x, 0.5, 0.5).unwrap().reff;
        let b = mk(Curvature::Lammps).hit(0, x, 0.5, 0.5).unwrap().reff;
        assert!((a - 0.5 * (10.0f64 / 9.5).sqrt()).abs() < 1e-14);
        assert!((b - 0.5 * 20.0 / 19.5).abs() < 1e-14);
        assert!(((a - b) / a).abs() < 5e-4);
    }
}
