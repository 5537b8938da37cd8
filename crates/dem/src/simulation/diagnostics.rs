//! What the contacts and the energy look like at the last force evaluation.

use super::*;

/// The time between two successive collisions of one grain (for P(tau_c)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionInterval {
    pub id: u64,
    /// Steps from the start of the grain's previous collision to the start of this one.
    pub steps: u64,
    /// Step at which this collision began.
    pub step: u64,
}

/// A live grain-grain contact, as applied in the last force evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairContact {
    pub id_i: u64,
    pub id_j: u64,
    /// Unit normal from j to i.
    pub normal: V3,
    pub overlap: f64,
    /// Normal force on i along `normal` (positive repulsive).
    pub fnorm: f64,
    /// Tangential force on i.
    pub ft: V3,
    /// Contact midpoint.
    pub position: V3,
}

/// A live grain-wall contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallContact {
    pub id: u64,
    pub wall: u64,
    pub facet: u32,
    pub overlap: f64,
    pub fnorm: f64,
    /// Total force on the grain.
    pub f: V3,
}

impl Simulation {
    /// The touching pairs of the contact memory, in slot order: (i, j). None if the
    /// memory does not match the lists.
    pub(super) fn touching_slots(&self) -> Option<Vec<(usize, usize)>> {
        if self.pair_mem.len() != self.list.nbr.len() {
            return None;
        }
        let mut out = Vec::with_capacity(self.contact_f.len());
        for i in 0..self.p.len() {
            for slot in self.list.start[i] as usize..self.list.start[i + 1] as usize {
                if self.pair_mem.touch[slot] {
                    out.push((i, self.list.nbr[slot] as usize));
                }
            }
        }
        Some(out)
    }

    /// The touching pairs of the last evaluation with their forces, in slot order:
    /// (i, j, force on i). Empty if the lists changed since (until the next `run`).
    pub(super) fn touching_pairs(&self) -> Vec<(usize, usize, V3)> {
        match self.touching_slots() {
            Some(ij) if ij.len() == self.contact_f.len() => ij
                .into_iter()
                .zip(&self.contact_f)
                .map(|((i, j), &f)| (i, j, f))
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Force and torque on each grain from grain-grain contacts alone, at the last force
    /// evaluation (a diagnostic: summed in contact order, which may differ from the step's
    /// order at round-off).
    pub fn pair_forces(&self) -> (Vec<V3>, Vec<V3>) {
        let n = self.p.len();
        let mut f = vec![[0.0; 3]; n];
        let mut t = vec![[0.0; 3]; n];
        for (i, j, fi) in self.touching_pairs() {
            let del = self.sbox.delta(self.p.x[i], self.p.x[j]);
            // n x F = n x F_t: the torque on grain k is -R_k n x F_t.
            let tq = scale(crate::vec3::cross(del, fi), 1.0 / dot(del, del).sqrt());
            f[i] = add(f[i], fi);
            f[j] = sub(f[j], fi);
            t[i] = sub(t[i], scale(tq, self.p.radius[i]));
            t[j] = sub(t[j], scale(tq, self.p.radius[j]));
        }
        (f, t)
    }

    /// The grain-grain contacts of the last force evaluation.
    pub fn contacts(&self) -> Vec<PairContact> {
        self.touching_pairs()
            .into_iter()
            .map(|(i, j, f)| {
                let del = self.sbox.delta(self.p.x[i], self.p.x[j]);
                let r = dot(del, del).sqrt();
                let n = scale(del, 1.0 / r);
                PairContact {
                    id_i: self.p.id[i],
                    id_j: self.p.id[j],
                    normal: n,
                    overlap: self.p.radius[i] + self.p.radius[j] - r,
                    fnorm: dot(f, n),
                    ft: sub(f, scale(n, dot(f, n))),
                    position: sub(self.p.x[i], scale(del, 0.5)),
                }
            })
            .collect()
    }

    /// The grain-wall contacts of the last force evaluation.
    pub fn wall_contacts(&self) -> Vec<WallContact> {
        let mut out = Vec::new();
        let (walls, _) = crate::motion::walls_at(&self.walls, &self.motions, self.time);
        for ((c, h), o) in self
            .wall_cand
            .iter()
            .zip(&self.wall_hist)
            .zip(&self.wall_out)
        {
            if !h.touching {
                continue;
            }
            let k = c.grain as usize;
            let (wid, wall) = &walls[c.slot as usize];
            let overlap = wall
                .hit(c.facet, self.p.x[k], self.p.radius[k], self.p.radius[k])
                .map(|hit| self.p.radius[k] - dot(hit.del, hit.del).sqrt())
                .unwrap_or(0.0);
            out.push(WallContact {
                id: self.p.id[k],
                wall: *wid,
                facet: c.facet,
                overlap,
                fnorm: o.fnorm,
                f: o.f,
            });
        }
        out
    }

    /// Elastic energy stored in the contacts of the last evaluation: the normal Hertz part
    /// (2/5) K_n sqrt(R_eff) delta^(5/2) (exact) plus the tangential spring (1/2) h K_t |s|^2
    /// (the history spring's stiffness h K_t changes with the overlap, so this part is the
    /// instantaneous spring energy, not a potential), pairs and walls.
    pub fn elastic_energy(&self) -> f64 {
        let (kn, kt) = (self.law.kn, self.law.kt);
        let spring = |delta: f64, reff: f64, s: V3| {
            0.4 * kn * reff.sqrt() * delta.powf(2.5) + 0.5 * (delta * reff).sqrt() * kt * dot(s, s)
        };
        let mut e = 0.0;
        if self.pair_mem.len() == self.list.nbr.len() {
            for i in 0..self.p.len() {
                for slot in self.list.start[i] as usize..self.list.start[i + 1] as usize {
                    if !self.pair_mem.touch[slot] {
                        continue;
                    }
                    let h = self.pair_mem.get(slot);
                    let j = self.list.nbr[slot] as usize;
                    let (ri, rj) = (self.p.radius[i], self.p.radius[j]);
                    let del = self.sbox.delta(self.p.x[i], self.p.x[j]);
                    let delta = ri + rj - dot(del, del).sqrt();
                    if delta > 0.0 {
                        e += spring(delta, ri * rj / (ri + rj), h.s);
                    }
                }
            }
        }
        let (walls, _) = crate::motion::walls_at(&self.walls, &self.motions, self.time);
        for (c, h) in self.wall_cand.iter().zip(&self.wall_hist) {
            if !h.touching {
                continue;
            }
            let k = c.grain as usize;
            let r = self.p.radius[k];
            if let Some(hit) = walls[c.slot as usize].1.hit(c.facet, self.p.x[k], r, r) {
                let delta = r - dot(hit.del, hit.del).sqrt();
                if delta > 0.0 {
                    e += spring(delta, hit.reff, h.s);
                }
            }
        }
        e
    }
}
