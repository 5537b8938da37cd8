//! The grains, as struct-of-arrays. Array position is an implementation detail (the engine may
//! re-order grains in memory); the stable identity of a grain is its `id`.

use crate::error::{out_of_range, DemError, Result};
use crate::vec3::V3;

/// Moment of inertia factor of a solid sphere, I = (2/5) m R^2.
pub const INERTIA_SPHERE: f64 = 0.4;

/// Per-grain state. All vectors have the same length.
#[derive(Debug, Clone, PartialEq)]
pub struct Particles {
    pub id: Vec<u64>,
    pub x: Vec<V3>,
    pub v: Vec<V3>,
    pub omega: Vec<V3>,
    pub force: Vec<V3>,
    pub torque: Vec<V3>,
    pub radius: Vec<f64>,
    pub mass: Vec<f64>,
    /// Periodic image counters (how many box lengths a grain has been wrapped by), so that
    /// unwrapped positions can be written for visualisation.
    pub image: Vec<[i32; 3]>,
    /// Times the grain has crossed the flow plane downwards (see
    /// `Simulation::set_flow_plane`).
    pub passes: Vec<u32>,
    /// Grain-grain contacts the grain has begun (collisions) since the counters were reset.
    pub collisions: Vec<u32>,
    /// Step at which the grain's last collision began (`NO_STEP` if none yet).
    pub last_collision: Vec<u64>,
    /// The owned grains' index range, where the others are ghosts: copies of other
    /// processes' grains (see `domain::Exchange`). `None`: all are owned (one process).
    owned: Option<(usize, usize)>,
}

/// Marker for "no step recorded".
pub const NO_STEP: u64 = u64::MAX;

impl Particles {
    /// Grains with zero force and torque. Validates lengths, radii, masses and unique ids.
    pub fn new(
        id: Vec<u64>,
        x: Vec<V3>,
        v: Vec<V3>,
        omega: Vec<V3>,
        radius: Vec<f64>,
        mass: Vec<f64>,
    ) -> Result<Self> {
        let n = id.len();
        for (field, len) in [
            ("x", x.len()),
            ("v", v.len()),
            ("omega", omega.len()),
            ("radius", radius.len()),
            ("mass", mass.len()),
        ] {
            if len != n {
                return Err(DemError::Length {
                    field: field.into(),
                    got: len,
                    expected: n,
                });
            }
        }
        for (k, &r) in radius.iter().enumerate() {
            if !(r.is_finite() && r > 0.0) {
                return Err(out_of_range(
                    &format!("radius of grain id {}", id[k]),
                    r,
                    "must be finite and > 0",
                ));
            }
        }
        for (k, &m) in mass.iter().enumerate() {
            if !(m.is_finite() && m > 0.0) {
                return Err(out_of_range(
                    &format!("mass of grain id {}", id[k]),
                    m,
                    "must be finite and > 0",
                ));
            }
        }
        for (k, (xi, (vi, wi))) in x.iter().zip(v.iter().zip(omega.iter())).enumerate() {
            if !(crate::vec3::is_finite(*xi)
                && crate::vec3::is_finite(*vi)
                && crate::vec3::is_finite(*wi))
            {
                return Err(out_of_range(
                    &format!("position/velocity/omega of grain id {}", id[k]),
                    "non-finite",
                    "must be finite",
                ));
            }
        }
        let mut sorted = id.clone();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(DemError::DuplicateId(w[0]));
        }
        Ok(Self {
            id,
            x,
            v,
            omega,
            force: vec![[0.0; 3]; n],
            torque: vec![[0.0; 3]; n],
            radius,
            mass,
            image: vec![[0; 3]; n],
            passes: vec![0; n],
            collisions: vec![0; n],
            last_collision: vec![NO_STEP; n],
            owned: None,
        })
    }

    /// No grains.
    pub fn empty() -> Self {
        Self {
            id: Vec::new(),
            x: Vec::new(),
            v: Vec::new(),
            omega: Vec::new(),
            force: Vec::new(),
            torque: Vec::new(),
            radius: Vec::new(),
            mass: Vec::new(),
            image: Vec::new(),
            passes: Vec::new(),
            collisions: Vec::new(),
            last_collision: Vec::new(),
            owned: None,
        }
    }

    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Indices into the arrays, ordered by grain id.
    pub fn order_by_id(&self) -> Vec<usize> {
        let mut idx: Vec<usize> = (0..self.len()).collect();
        idx.sort_unstable_by_key(|&k| self.id[k]);
        idx
    }

    /// Largest radius (0 for no grains).
    pub fn max_radius(&self) -> f64 {
        self.radius.iter().cloned().fold(0.0, f64::max)
    }

    /// Apply a permutation: `new[k] = old[perm[k]]`.
    /// The owned grains' indices: the grains this process integrates.
    pub fn owned(&self) -> std::ops::Range<usize> {
        match self.owned {
            Some((a, b)) => a.min(self.len())..b.min(self.len()),
            None => 0..self.len(),
        }
    }

    /// How many grains are ghosts: copies of other processes' grains, which take part in
    /// contacts with owned grains and are replaced at every neighbor build.
    pub fn n_ghosts(&self) -> usize {
        self.len() - self.owned().len()
    }

    /// Mark the last `n` grains as ghosts (at most all).
    pub fn set_ghosts(&mut self, n: usize) {
        let n = n.min(self.len());
        self.owned = (n > 0).then(|| (0, self.len() - n));
    }

    /// Mark the grains `r` as the owned ones, the others as ghosts.
    pub fn set_owned(&mut self, r: std::ops::Range<usize>) {
        self.owned = (r != (0..self.len())).then_some((r.start, r.end));
    }

    /// Re-order the grains: grain `k` becomes the one at `perm[k]`. The owned range stays as
    /// it is (with ghosts, the exchange sets it after re-ordering: `Exchange::ordered`).
    pub fn permute(&mut self, perm: &[usize]) {
        fn p<T: Copy>(a: &mut Vec<T>, perm: &[usize]) {
            let b: Vec<T> = perm.iter().map(|&k| a[k]).collect();
            *a = b;
        }
        p(&mut self.id, perm);
        p(&mut self.x, perm);
        p(&mut self.v, perm);
        p(&mut self.omega, perm);
        p(&mut self.force, perm);
        p(&mut self.torque, perm);
        p(&mut self.radius, perm);
        p(&mut self.mass, perm);
        p(&mut self.image, perm);
        p(&mut self.passes, perm);
        p(&mut self.collisions, perm);
        p(&mut self.last_collision, perm);
    }

    /// Translational plus rotational kinetic energy.
    pub fn kinetic_energy(&self) -> f64 {
        let mut e = 0.0;
        for k in 0..self.len() {
            let v = self.v[k];
            let w = self.omega[k];
            let i = INERTIA_SPHERE * self.mass[k] * self.radius[k] * self.radius[k];
            e += 0.5 * self.mass[k] * crate::vec3::dot(v, v) + 0.5 * i * crate::vec3::dot(w, w);
        }
        e
    }
}
