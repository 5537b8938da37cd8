//! The contact law: a normal force (Hertz or Hooke) with velocity damping, a tangential
//! spring with per-contact history, and a Coulomb limit (`shared/docs/contact-model.md`;
//! LAMMPS `gran/hertz/history` and `gran/hooke/history`). Its parts are written once in
//! [`parts`]; [`law`] applies them to one contact, [`batch`] to a contact per vector lane.
//! One law serves grain-grain and grain-wall contacts: the caller supplies the contact
//! geometry, the effective radius and mass, and the friction coefficient.
//!
//! The operation order follows LAMMPS' so that the two codes agree to round-off on the same
//! input: history increment with the relative tangential velocity, projection onto the tangent
//! plane, tangential force, Coulomb rescale of force and history.

pub mod batch;
pub mod history;
pub(crate) mod memory;
pub mod parts;

use crate::error::{out_of_range, Result};
use crate::vec3::{dot, V3};
pub use parts::{Normal, WallSlip};

use parts::NormalPart;

/// Parameters of the law in LAMMPS' parameterisation, F_n = a (K_n delta - m_eff G_n v_n),
/// F_t = -a (K_t s + m_eff G_t v_t), with a = h = sqrt(delta R_eff) for Hertz (the default)
/// and a = 1 for Hooke ([`Normal`]). For monodisperse grains of diameter d, the Hertz law's
/// K_n = 2 k_n / d, K_t = 2 k_t / d, G_n = 2 gamma_n, G_t = 2 gamma_t in the Silbert
/// parameterisation of the paper (see [`LawParams::from_silbert`]). For Hooke, K_n is a plain
/// spring constant [mg/d] and G_n a damping rate [1/tau], as in LAMMPS' `gran/hooke/history`.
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
    /// The normal force law (Hertz, the paper's, or Hooke).
    pub normal: Normal,
    /// Rolling resistance (none by default).
    pub rolling: Rolling,
    /// The history of a wall contact after a Coulomb slip (the spec's by default).
    pub wall_slip: WallSlip,
}

/// Rolling resistance, a torque against the grains' relative rolling.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Rolling {
    /// None (the paper's law).
    #[default]
    None,
    /// LAMMPS' `rolling sds k gamma mu`: a spring `k` [mg/d] on the rolling displacement
    /// (3 numbers of history per contact), a dashpot `gamma` [m/tau] on the rolling velocity
    /// R_eff (w_i - w_j) x n, a slider at `mu` |F_n|; the torque on i is R_eff n x F_r.
    Sds { k: f64, gamma: f64, mu: f64 },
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
            normal: Normal::Hertz,
            rolling: Rolling::None,
            wall_slip: WallSlip::Spec,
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
        check("mu", self.mu, false)?;
        if let Rolling::Sds { k, gamma, mu } = self.rolling {
            check("rolling_k", k, true)?;
            check("rolling_gamma", gamma, false)?;
            check("mu_roll", mu, false)?;
        }
        Ok(())
    }

    /// Whether the law has rolling resistance (and so 3 more numbers of memory per contact).
    pub fn rolls(&self) -> bool {
        self.rolling != Rolling::None
    }
}

/// Per-contact memory, kept for the contact's whole lifetime and keyed by stable ids.
/// (`repr(C)`, 72 bytes: the vector wall paths read `s` at f64 offsets 0-2 of nine.)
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
    /// The rolling displacement of [`Rolling::Sds`] (zero without rolling resistance; the
    /// same whichever body is first: the rolling velocity is).
    pub roll: V3,
}

const _: () = assert!(std::mem::size_of::<ContactHist>() == 72);
/// `ContactHist`'s size in f64: the vector wall paths' stride.
pub(crate) const HIST_F64S: usize = std::mem::size_of::<ContactHist>() / 8;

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
    /// w_i - w_j (for a wall: w_i); read only with rolling resistance.
    pub wdiff: V3,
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
    /// The rolling torque on i (on a partner grain: its negative); zero without rolling.
    pub troll: V3,
}

/// Evaluate the law. With `update`, the history `s` is advanced by `dt` (LAMMPS does not
/// advance it during the setup force evaluation before the first step, and neither do we).
///
/// Two square roots (r, and h for Hertz) and one division per contact; the magnitudes |s|
/// and |F_t| are compared squared, and a root is taken only when the Coulomb limit is
/// reached. The parts are those of [`parts`], as the batch calls them. `roll` is the
/// rolling history, read and written only with rolling resistance.
#[inline(always)]
pub fn law(
    p: &LawParams,
    c: &ContactIn,
    s: &mut V3,
    roll: &mut V3,
    dt: f64,
    update: bool,
) -> ContactOut {
    law_with(p, c, s, roll, dt, update, WallSlip::Spec)
}

/// [`law`] for a wall contact: after a Coulomb slip its history is set back by the law's
/// [`LawParams::wall_slip`].
#[inline(always)]
pub fn wall_law(
    p: &LawParams,
    c: &ContactIn,
    s: &mut V3,
    roll: &mut V3,
    dt: f64,
    update: bool,
) -> ContactOut {
    law_with(p, c, s, roll, dt, update, p.wall_slip)
}

#[inline(always)]
fn law_with(
    p: &LawParams,
    c: &ContactIn,
    s: &mut V3,
    roll: &mut V3,
    dt: f64,
    update: bool,
    slip: WallSlip,
) -> ContactOut {
    let mut o = match p.normal {
        Normal::Hertz => law_of::<parts::Hertz>(p, c, s, dt, update, slip),
        Normal::Hooke => law_of::<parts::Hooke>(p, c, s, dt, update, slip),
    };
    if let Rolling::Sds { k, gamma, mu } = p.rolling {
        let rinv = 1.0 / c.r;
        let vrl = parts::rolling_velocity(c.reff, c.wdiff, c.del, rinv);
        let fncrit = o.fnorm.abs();
        let fr = parts::rolling_sds((k, gamma, mu), fncrit, c.del, rinv, vrl, roll, dt, update);
        o.troll = parts::rolling_torque(c.reff, c.del, rinv, fr);
    }
    o
}

#[inline(always)]
fn law_of<N: NormalPart>(
    p: &LawParams,
    c: &ContactIn,
    s: &mut V3,
    dt: f64,
    update: bool,
    slip: WallSlip,
) -> ContactOut {
    let rinv = 1.0 / c.r;
    let rsqinv = rinv * rinv;
    let del = c.del;
    let (vns, vtr) = parts::relative_velocity(c.vr, del, c.wsum, rinv, rsqinv);
    let a = N::factor(c.delta, c.reff);
    let ccel = parts::normal_over_r(p.kn, p.gamma_n, c.meff, c.delta, rinv, vns, a);
    let shrsq = parts::advance_history(s, vtr, del, rsqinv, dt, update);
    let mgt = c.meff * p.gamma_t;
    let no_gt = p.gamma_t == 0.0 && p.kt > 0.0;
    let mut fs = parts::tangential_force(a, p.kt, mgt, *s, vtr, no_gt);

    // Coulomb limit on |F_t| with |F_n| including damping; s set back to match the force.
    let fssq = dot(fs, fs);
    let fnmax = c.mu * (ccel * c.r).abs();
    if parts::slides(fssq, fnmax) {
        if shrsq != 0.0 {
            let ratio = parts::coulomb_ratio(fnmax, fssq);
            if p.kt > 0.0 {
                parts::set_back(s, ratio, mgt / p.kt, vtr);
                if slip == WallSlip::Lammps {
                    parts::scale_history(s, a);
                }
            }
            fs = [fs[0] * ratio, fs[1] * ratio, fs[2] * ratio];
        } else {
            fs = [0.0; 3];
        }
    }
    let (f, tq) = parts::force_and_torque(del, ccel, fs, rinv);
    ContactOut {
        f,
        tq,
        fnorm: ccel * c.r,
        troll: [0.0; 3],
    }
}

/// Duration of an undamped head-on collision at normal speed `v` of two bodies with
/// effective radius `reff` and mass `meff` under the law's normal part: Hertz
/// 2.9432 delta_max / v with delta_max = (5 m_eff v^2 / (4 K_n sqrt(R_eff)))^(2/5), Hooke
/// pi sqrt(m_eff / K_n) (whatever the speed).
pub fn contact_time(p: &LawParams, reff: f64, meff: f64, v: f64) -> f64 {
    match p.normal {
        Normal::Hertz => {
            let k = p.kn * reff.sqrt();
            let dmax = (5.0 * meff * v * v / (4.0 * k)).powf(0.4);
            2.9432 * dmax / v
        }
        Normal::Hooke => std::f64::consts::PI * (meff / p.kn).sqrt(),
    }
}

/// Contact time of a head-on collision at speed `v` for two grains of radius `ri`, `rj`
/// and masses `mi`, `mj` (undamped; see [`contact_time`]), used to check that `dt`
/// resolves a contact.
pub fn hertz_contact_time(p: &LawParams, ri: f64, rj: f64, mi: f64, mj: f64, v: f64) -> f64 {
    contact_time(p, ri * rj / (ri + rj), mi * mj / (mi + mj), v)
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
            wdiff: [0.0; 3],
            meff: 0.5,
            mu: 0.5,
        }
    }

    #[test]
    fn static_normal_force_is_hertz() {
        let p = LawParams::default();
        let mut s = [0.0; 3];
        let out = law(&p, &head_on(1e-3), &mut s, &mut [0.0; 3], 1e-4, true);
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
        let out = law(&p, &c, &mut s, &mut [0.0; 3], 1e-4, true);
        let ft = out.f[1];
        assert!((ft.abs() - 0.5 * out.fnorm).abs() < 1e-12 * out.fnorm);
        // The history now reproduces exactly the capped force.
        let h = (1e-3f64 * 0.25).sqrt();
        assert!((-h * p.kt * s[1] - ft).abs() < 1e-9 * ft.abs());
    }

    #[test]
    fn lammps_wall_slip_scales_only_the_history_by_the_hertz_factor() {
        let lammps = LawParams {
            wall_slip: WallSlip::Lammps,
            ..LawParams::default()
        };
        let mut c = head_on(1e-3);
        let h = (1e-3f64 * 0.25).sqrt();
        for (vy, sy, slides) in [(10.0, -0.1, true), (1e-3, -1e-4, false)] {
            c.vr = [0.0, vy, 0.0];
            let s0 = [0.0, sy, 0.0];
            let (mut sa, mut sb, mut sc) = (s0, s0, s0);
            let spec = wall_law(
                &LawParams::default(),
                &c,
                &mut sa,
                &mut [0.0; 3],
                1e-4,
                true,
            );
            let quirk = wall_law(&lammps, &c, &mut sb, &mut [0.0; 3], 1e-4, true);
            // A pair ignores the wall rule.
            let pair = law(&lammps, &c, &mut sc, &mut [0.0; 3], 1e-4, true);
            assert_eq!(quirk, spec);
            assert_eq!((pair, sc), (spec, sa));
            if slides {
                assert!((quirk.f[1].abs() - 0.5 * quirk.fnorm).abs() < 1e-12 * quirk.fnorm);
                assert_eq!(sb[1], sa[1] * h);
                // With G_t = 0: s = -F_t / K_t, the rule LAMMPS' wall/gran follows.
                assert!((-lammps.kt * sb[1] - quirk.f[1]).abs() < 1e-9 * quirk.f[1].abs());
            } else {
                assert!(quirk.f[1].abs() < 0.5 * quirk.fnorm);
                assert_eq!(sb, sa);
            }
        }
    }

    #[test]
    fn silbert_conversion() {
        let p = LawParams::from_silbert(2e5, None, 50.0, 0.0, 0.5, 1.0);
        assert_eq!(p.kn, 4e5);
        assert!((p.kt - 4e5 * 2.0 / 7.0).abs() < 1e-9);
        assert_eq!(p.gamma_n, 100.0);
    }
}
