//! The contact law: Hertzian normal force with velocity damping, a tangential spring with
//! per-contact history, and a Coulomb limit (`shared/docs/contact-model.md`; LAMMPS
//! `gran/hertz/history`). One function serves grain-grain and grain-wall contacts: the caller
//! supplies the contact geometry, the effective radius and mass, and the friction coefficient.
//!
//! The operation order follows LAMMPS' so that the two codes agree to round-off on the same
//! input: history increment with the relative tangential velocity, projection onto the tangent
//! plane, tangential force, Coulomb rescale of force and history.

pub mod batch;
pub mod history;
pub(crate) mod memory;

use crate::error::{out_of_range, Result};
use crate::vec3::{cross, dot, V3};

/// Parameters of the law in LAMMPS' parameterisation, F_n = h (K_n delta - m_eff G_n v_n),
/// F_t = -h (K_t s + m_eff G_t v_t), h = sqrt(delta R_eff). For monodisperse grains of
/// diameter d, K_n = 2 k_n / d, K_t = 2 k_t / d, G_n = 2 gamma_n, G_t = 2 gamma_t in the
/// Silbert parameterisation of the paper (see [`LawParams::from_silbert`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawParams {
    /// K_n, normal stiffness [mg/d^(3/2) per d of overlap ... i.e. force = K_n h delta].
    pub kn: f64,
    /// K_t, tangential stiffness.
    pub kt: f64,
    /// G_n, normal damping rate [1/tau].
    pub gamma_n: f64,
    /// G_t, tangential damping rate [1/tau].
    pub gamma_t: f64,
    /// Grain-grain friction coefficient.
    pub mu: f64,
}

impl Default for LawParams {
    /// The paper's values: k_n = 2e5 mg/d, k_t = 2/7 k_n, gamma_n = 50/tau, gamma_t = 0,
    /// mu = 0.5, for d = 1.
    fn default() -> Self {
        Self::from_silbert(2.0e5, None, 50.0, 0.0, 0.5, 1.0)
    }
}

impl LawParams {
    /// Convert Silbert's parameters (the paper's k_n in mg/d, gamma_n in 1/tau) for grains of
    /// diameter `d`. `kt = None` means k_t = 2/7 k_n.
    pub fn from_silbert(
        kn: f64,
        kt: Option<f64>,
        gamma_n: f64,
        gamma_t: f64,
        mu: f64,
        d: f64,
    ) -> Self {
        let kt = kt.unwrap_or(2.0 / 7.0 * kn);
        Self {
            kn: 2.0 * kn / d,
            kt: 2.0 * kt / d,
            gamma_n: 2.0 * gamma_n,
            gamma_t: 2.0 * gamma_t,
            mu,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let check = |name: &str, v: f64, positive: bool| {
            let ok = v.is_finite() && if positive { v > 0.0 } else { v >= 0.0 };
            if ok {
                Ok(())
            } else {
                Err(out_of_range(
                    name,
                    v,
                    if positive {
                        "must be finite and > 0"
                    } else {
                        "must be finite and >= 0"
                    },
                ))
            }
        };
        check("kn", self.kn, true)?;
        check("kt", self.kt, false)?;
        check("gamma_n", self.gamma_n, false)?;
        check("gamma_t", self.gamma_t, false)?;
        check("mu", self.mu, false)
    }
}

/// Per-contact memory, kept for the contact's whole lifetime and keyed by stable ids.
/// (`repr(C)`, 48 bytes: the AVX-512 wall path gathers `s` at f64 offsets 0-2 of six.)
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactHist {
    /// Tangential elastic displacement s, in world frame (on the first body's side).
    pub s: V3,
    /// Time integral of the normal force since the contact began.
    pub impulse: f64,
    /// Step at which the contact began (valid while `touching`).
    pub start_step: u64,
    /// Whether the pair overlapped at the last force evaluation.
    pub touching: bool,
}

const _: () = assert!(std::mem::size_of::<ContactHist>() == 48);

/// Geometry and kinematics of one contact, as seen from body i.
#[derive(Debug, Clone, Copy)]
pub struct ContactIn {
    /// x_i - x_partner (for a wall: from the contact point to the centre of i).
    pub del: V3,
    pub rsq: f64,
    /// |del| (the caller has it already: it needs it for the overlap).
    pub r: f64,
    /// Overlap delta > 0.
    pub delta: f64,
    /// Effective radius in the Hertz factor h = sqrt(delta R_eff).
    pub reff: f64,
    /// v_i - v_partner.
    pub vr: V3,
    /// R_i w_i + R_j w_j (for a wall: R_i w_i).
    pub wsum: V3,
    pub meff: f64,
    pub mu: f64,
}

/// What a contact does to body i.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactOut {
    /// Total force on i.
    pub f: V3,
    /// n x F_t; the torque on body k of the contact is -R_k (n x F_t).
    pub tq: V3,
    /// Normal force along n (positive is repulsive; damping can make it negative).
    pub fnorm: f64,
}

/// Evaluate the law. With `update`, the history `s` is advanced by `dt` (LAMMPS does not
/// advance it during the setup force evaluation before the first step, and neither do we).
///
/// Two square roots (r, h) and one division per contact; the magnitudes |s| and |F_t| are
/// compared squared, and a root is taken only when the Coulomb limit is reached.
#[inline(always)]
pub fn hertz_history(
    p: &LawParams,
    c: &ContactIn,
    s: &mut V3,
    dt: f64,
    update: bool,
) -> ContactOut {
    let rinv = 1.0 / c.r;
    let rsqinv = rinv * rinv;
    let del = c.del;

    // Tangential relative velocity, and the normal velocity as a multiple of del.
    let vnnr = dot(c.vr, del);
    let vns = vnnr * rsqinv;
    let vt = [
        c.vr[0] - del[0] * vns,
        c.vr[1] - del[1] * vns,
        c.vr[2] - del[2] * vns,
    ];
    let wr = [c.wsum[0] * rinv, c.wsum[1] * rinv, c.wsum[2] * rinv];

    // Normal force: h (K_n delta - m_eff G_n v_n) along n, written as a multiple of del.
    let damp = c.meff * p.gamma_n * vns;
    let h = (c.delta * c.reff).sqrt();
    let ccel = (p.kn * c.delta * rinv - damp) * h;

    // Relative tangential velocity at the contact point: v_t + n x (R_i w_i + R_j w_j).
    let vtr = [
        vt[0] - (del[2] * wr[1] - del[1] * wr[2]),
        vt[1] - (del[0] * wr[2] - del[2] * wr[0]),
        vt[2] - (del[1] * wr[0] - del[0] * wr[1]),
    ];

    if update {
        s[0] += vtr[0] * dt;
        s[1] += vtr[1] * dt;
        s[2] += vtr[2] * dt;
    }
    let shrsq = dot(*s, *s);
    if update {
        // Keep s in the tangent plane as the contact rotates.
        let rsht = dot(*s, del) * rsqinv;
        s[0] -= rsht * del[0];
        s[1] -= rsht * del[1];
        s[2] -= rsht * del[2];
    }

    let mgt = c.meff * p.gamma_t;
    // Without tangential damping (G_t = 0, the paper's and the shared input's case) its
    // term m_eff G_t v_tr is zero and is left out: two multiplies and an add per component
    // fewer in the vector law, 4 % of its time. (LAMMPS adds the zero: the results can
    // differ only in the sign of a component that is exactly zero.)
    let mut fs = if p.gamma_t == 0.0 && p.kt > 0.0 {
        [-h * (p.kt * s[0]), -h * (p.kt * s[1]), -h * (p.kt * s[2])]
    } else {
        [
            -h * (p.kt * s[0] + mgt * vtr[0]),
            -h * (p.kt * s[1] + mgt * vtr[1]),
            -h * (p.kt * s[2] + mgt * vtr[2]),
        ]
    };

    // Coulomb limit on |F_t| with |F_n| including damping; s set back to match the force.
    let fssq = dot(fs, fs);
    let fnmax = c.mu * (ccel * c.r).abs();
    if fssq > fnmax * fnmax {
        if shrsq != 0.0 {
            let ratio = fnmax / fssq.sqrt();
            if p.kt > 0.0 {
                let g = mgt / p.kt;
                s[0] = ratio * (s[0] + g * vtr[0]) - g * vtr[0];
                s[1] = ratio * (s[1] + g * vtr[1]) - g * vtr[1];
                s[2] = ratio * (s[2] + g * vtr[2]) - g * vtr[2];
            }
            fs = [fs[0] * ratio, fs[1] * ratio, fs[2] * ratio];
        } else {
            fs = [0.0; 3];
        }
    }

    let f = [
        del[0] * ccel + fs[0],
        del[1] * ccel + fs[1],
        del[2] * ccel + fs[2],
    ];
    let tqv = cross(del, fs);
    ContactOut {
        f,
        tq: [tqv[0] * rinv, tqv[1] * rinv, tqv[2] * rinv],
        fnorm: ccel * c.r,
    }
}

/// Hertz contact time of a head-on collision at speed `v` for two grains of radius `ri`, `rj`
/// and masses `mi`, `mj` (undamped), used to check that `dt` resolves a contact.
pub fn hertz_contact_time(p: &LawParams, ri: f64, rj: f64, mi: f64, mj: f64, v: f64) -> f64 {
    let reff = ri * rj / (ri + rj);
    let meff = mi * mj / (mi + mj);
    let k = p.kn * reff.sqrt();
    let dmax = (5.0 * meff * v * v / (4.0 * k)).powf(0.4);
    2.9432 * dmax / v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head_on(delta: f64) -> ContactIn {
        let r = 1.0 - delta;
        ContactIn {
            del: [r, 0.0, 0.0],
            rsq: r * r,
            r,
            delta,
            reff: 0.25,
            vr: [0.0; 3],
            wsum: [0.0; 3],
            meff: 0.5,
            mu: 0.5,
        }
    }

    #[test]
    fn static_normal_force_is_hertz() {
        let p = LawParams::default();
        let mut s = [0.0; 3];
        let out = hertz_history(&p, &head_on(1e-3), &mut s, 1e-4, true);
        let expect = (1e-3f64 * 0.25).sqrt() * p.kn * 1e-3;
        assert!((out.fnorm - expect).abs() < 1e-12 * expect);
        assert!((out.f[0] - expect).abs() < 1e-12 * expect);
    }

    #[test]
    fn coulomb_limit_caps_tangential_force() {
        let p = LawParams::default();
        let mut c = head_on(1e-3);
        c.vr = [0.0, 10.0, 0.0];
        let mut s = [0.0, -0.1, 0.0];
        let out = hertz_history(&p, &c, &mut s, 1e-4, true);
        let ft = out.f[1];
        assert!((ft.abs() - 0.5 * out.fnorm).abs() < 1e-12 * out.fnorm);
        // The history now reproduces exactly the capped force.
        let h = (1e-3f64 * 0.25).sqrt();
        assert!((-h * p.kt * s[1] - ft).abs() < 1e-9 * ft.abs());
    }

    #[test]
    fn silbert_conversion() {
        let p = LawParams::from_silbert(2e5, None, 50.0, 0.0, 0.5, 1.0);
        assert_eq!(p.kn, 4e5);
        assert!((p.kt - 4e5 * 2.0 / 7.0).abs() < 1e-9);
        assert_eq!(p.gamma_n, 100.0);
    }
}
