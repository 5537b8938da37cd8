//! The parts of the contact law, each written once. The scalar law ([`super::law`], one
//! contact) and the batch ([`super::batch`], a contact per vector lane) both call these
//! functions, on plain `f64` values: inlined into the batch's loops, the compiler evaluates
//! them lane-wise in vector registers; inlined into the scalar law, one contact at a time.
//! The same operations on the same values in the same order, so the two agree bitwise.
//!
//! The parts, in the order the law applies them:
//! - the normal part (a [`NormalPart`]: [`Hertz`] or [`Hooke`]) gives the factor `a` that
//!   scales the normal spring, the normal damping and the tangential force;
//! - [`relative_velocity`]: the normal velocity and the tangential velocity at the contact
//!   point;
//! - [`normal_over_r`]: a (K_n delta - m_eff G_n v_n) / r, the normal force with its
//!   damping, as a multiple of the separation vector;
//! - the tangential history spring ([`advance_history`], [`tangential_force`]) and its
//!   Coulomb limit ([`coulomb_ratio`], [`set_back`]).
//!
//! Each part matches a LAMMPS `pair_style granular` sub-model (see
//! `docs/contact-model.md` and `ARCHITECTURE.md`, "How to add a contact part").

use crate::vec3::V3;

/// The normal force law: which factor `a` multiplies the spring K_n delta, the damping
/// m_eff G_n v_n and the tangential force K_t s + m_eff G_t v_t.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Normal {
    /// a = sqrt(delta R_eff): LAMMPS `gran/hertz/history` (`hertz` with `damping
    /// viscoelastic` and `tangential mindlin_classic`). The paper's law.
    #[default]
    Hertz,
    /// a = 1: LAMMPS `gran/hooke/history` (`hooke` with `damping mass_velocity` and
    /// `tangential linear_history`).
    Hooke,
}

impl Normal {
    pub const ALL: [Normal; 2] = [Normal::Hertz, Normal::Hooke];

    /// The name used by the binding and the scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Normal::Hertz => "hertz",
            Normal::Hooke => "hooke",
        }
    }

    /// The law named `name` ("hertz" or "hooke").
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|n| n.name() == name)
    }
}

/// How a wall contact's history is set back after a Coulomb slip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WallSlip {
    /// As for a pair ([`set_back`]): the history produces the limited force
    /// (`shared/docs/contact-model.md`).
    #[default]
    Spec,
    /// As LAMMPS 22 Jul 2025 `fix wall/gran hertz/history` does: the set-back history
    /// times the factor a (with G_t = 0, s = -F_t / K_t), so that the next step's wall
    /// friction starts from a mu |F_n| (`tests/test_lammps_harness.py`). The same as
    /// `Spec` for Hooke (a = 1).
    Lammps,
}

impl WallSlip {
    pub const ALL: [WallSlip; 2] = [WallSlip::Spec, WallSlip::Lammps];

    /// The name used by the binding and the scenario files.
    pub fn name(self) -> &'static str {
        match self {
            WallSlip::Spec => "spec",
            WallSlip::Lammps => "lammps",
        }
    }

    /// The rule named `name` ("spec" or "lammps").
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|n| n.name() == name)
    }
}

/// A normal part, as a type: the scalar law and the batch are generic over it, so that the
/// batch's loops compile without a branch on the law.
pub trait NormalPart {
    /// The factor a of the contact (`delta` the overlap, `reff` the effective radius).
    fn factor(delta: f64, reff: f64) -> f64;
}

/// [`Normal::Hertz`] as a type.
pub struct Hertz;
/// [`Normal::Hooke`] as a type.
pub struct Hooke;

impl NormalPart for Hertz {
    #[inline(always)]
    fn factor(delta: f64, reff: f64) -> f64 {
        (delta * reff).sqrt()
    }
}

impl NormalPart for Hooke {
    #[inline(always)]
    fn factor(_delta: f64, _reff: f64) -> f64 {
        1.0
    }
}

/// The normal velocity as a multiple of `del` (`vns`, v_n = vns |del|), and the relative
/// tangential velocity at the contact point, v_t + n x (R_i w_i + R_j w_j) (`wsum` is the
/// sum in brackets; `rinv` = 1 / |del|, `rsqinv` its square).
#[inline(always)]
pub fn relative_velocity(vr: V3, del: V3, wsum: V3, rinv: f64, rsqinv: f64) -> (f64, V3) {
    let vnnr = vr[0] * del[0] + vr[1] * del[1] + vr[2] * del[2];
    let vns = vnnr * rsqinv;
    let vt = [
        vr[0] - del[0] * vns,
        vr[1] - del[1] * vns,
        vr[2] - del[2] * vns,
    ];
    let wr = [wsum[0] * rinv, wsum[1] * rinv, wsum[2] * rinv];
    let vtr = [
        vt[0] - (del[2] * wr[1] - del[1] * wr[2]),
        vt[1] - (del[0] * wr[2] - del[2] * wr[0]),
        vt[2] - (del[1] * wr[0] - del[0] * wr[1]),
    ];
    (vns, vtr)
}

/// The normal force with its damping over |del|: a (K_n delta / r - m_eff G_n vns); the
/// force on i is `del` times it.
#[inline(always)]
pub fn normal_over_r(kn: f64, gn: f64, meff: f64, delta: f64, rinv: f64, vns: f64, a: f64) -> f64 {
    let damp = meff * gn * vns;
    (kn * delta * rinv - damp) * a
}

/// Advance the tangential history by `vtr dt` and project it onto the tangent plane (only
/// with `update`; LAMMPS' setup evaluation leaves it as it is). Returns |s|^2 before the
/// projection, which the Coulomb limit tests (as LAMMPS does).
#[inline(always)]
pub fn advance_history(s: &mut V3, vtr: V3, del: V3, rsqinv: f64, dt: f64, update: bool) -> f64 {
    if update {
        s[0] += vtr[0] * dt;
        s[1] += vtr[1] * dt;
        s[2] += vtr[2] * dt;
    }
    let shrsq = s[0] * s[0] + s[1] * s[1] + s[2] * s[2];
    if update {
        let rsht = (s[0] * del[0] + s[1] * del[1] + s[2] * del[2]) * rsqinv;
        s[0] -= rsht * del[0];
        s[1] -= rsht * del[1];
        s[2] -= rsht * del[2];
    }
    shrsq
}

/// The tangential force before the Coulomb limit, -a (K_t s + m_eff G_t v_tr) (`mgt` =
/// m_eff G_t). With `no_gt` (G_t = 0 and K_t > 0) the damping term, zero, is left out: two
/// multiplies and an add per component fewer in the vector law. (LAMMPS adds the zero: the
/// results can differ only in the sign of a component that is exactly zero.)
#[inline(always)]
pub fn tangential_force(a: f64, kt: f64, mgt: f64, s: V3, vtr: V3, no_gt: bool) -> V3 {
    if no_gt {
        [-a * (kt * s[0]), -a * (kt * s[1]), -a * (kt * s[2])]
    } else {
        [
            -a * (kt * s[0] + mgt * vtr[0]),
            -a * (kt * s[1] + mgt * vtr[1]),
            -a * (kt * s[2] + mgt * vtr[2]),
        ]
    }
}

/// Whether the tangential force of squared norm `fssq` exceeds the Coulomb limit `fnmax` =
/// mu |F_n| (|F_n| including the damping).
#[inline(always)]
pub fn slides(fssq: f64, fnmax: f64) -> bool {
    fssq > fnmax * fnmax
}

/// The factor that brings the tangential force onto the Coulomb limit.
#[inline(always)]
pub fn coulomb_ratio(fnmax: f64, fssq: f64) -> f64 {
    fnmax / fssq.sqrt()
}

/// Set the history back to the displacement that produces the limited force:
/// s = ratio (s + g v_tr) - g v_tr with g = m_eff G_t / K_t.
#[inline(always)]
pub fn set_back(s: &mut V3, ratio: f64, g: f64, vtr: V3) {
    for a in 0..3 {
        s[a] = ratio * (s[a] + g * vtr[a]) - g * vtr[a];
    }
}

/// [`WallSlip::Lammps`]: the set-back history `s` times the contact's factor `a`.
#[inline(always)]
pub fn scale_history(s: &mut V3, a: f64) {
    for v in s.iter_mut() {
        *v *= a;
    }
}

/// The force on i (normal `del ccel` plus tangential `fs`) and n x F_t.
#[inline(always)]
pub fn force_and_torque(del: V3, ccel: f64, fs: V3, rinv: f64) -> (V3, V3) {
    let f = [
        del[0] * ccel + fs[0],
        del[1] * ccel + fs[1],
        del[2] * ccel + fs[2],
    ];
    let tq = [
        del[1] * fs[2] - del[2] * fs[1],
        del[2] * fs[0] - del[0] * fs[2],
        del[0] * fs[1] - del[1] * fs[0],
    ];
    (f, [tq[0] * rinv, tq[1] * rinv, tq[2] * rinv])
}

/// LAMMPS' threshold below which the rolling history's normal part is left in place
/// (`gran_sub_mod_rolling.cpp`: |hist . n| k <= EPSILON F_r,crit).
const ROLL_EPSILON: f64 = 1e-10;

/// The rolling velocity R_eff (w_i - w_j) x n (Wang et al., Particuology 23, 49 (2015), eq.
/// 31; LAMMPS `granular` with a rolling model), `wdiff` = w_i - w_j (for a wall: w_i), `del`
/// the separation and `rinv` = 1 / |del|.
#[inline(always)]
pub fn rolling_velocity(reff: f64, wdiff: V3, del: V3, rinv: f64) -> V3 {
    let n = [del[0] * rinv, del[1] * rinv, del[2] * rinv];
    [
        reff * (wdiff[1] * n[2] - wdiff[2] * n[1]),
        reff * (wdiff[2] * n[0] - wdiff[0] * n[2]),
        reff * (wdiff[0] * n[1] - wdiff[1] * n[0]),
    ]
}

/// The spring-dashpot-slider rolling resistance (LAMMPS `rolling sds k gamma mu`): the
/// rolling displacement `hist` (3 per contact) is rotated into the tangent plane keeping its
/// length and advanced by `vrl dt` (only with `update`), F_r = -k hist - gamma v_rl, limited
/// to mu |F_n| (`fncrit` = |F_n|, damping included) with the history set back to match.
/// Returns F_r; the torque on i is R_eff n x F_r (see [`rolling_torque`]), on j its negative.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn rolling_sds(
    (k, gamma, mu): (f64, f64, f64),
    fncrit: f64,
    del: V3,
    rinv: f64,
    vrl: V3,
    hist: &mut V3,
    dt: f64,
    update: bool,
) -> V3 {
    let len = |a: V3| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let frcrit = mu * fncrit;
    let mut h = *hist;
    if update {
        let n = [del[0] * rinv, del[1] * rinv, del[2] * rinv];
        let rolldotn = h[0] * n[0] + h[1] * n[1] + h[2] * n[2];
        if rolldotn.abs() * k > ROLL_EPSILON * frcrit {
            let rollmag = len(h);
            for a in 0..3 {
                h[a] -= rolldotn * n[a];
            }
            let prjmag = len(h);
            let scalefac = if prjmag > 0.0 { rollmag / prjmag } else { 0.0 };
            for x in &mut h {
                *x *= scalefac;
            }
        }
        for a in 0..3 {
            h[a] += dt * vrl[a];
        }
    }
    let mut fr = [
        -k * h[0] + -gamma * vrl[0],
        -k * h[1] + -gamma * vrl[1],
        -k * h[2] + -gamma * vrl[2],
    ];
    let magfr = len(fr);
    if magfr > frcrit {
        if len(h) != 0.0 {
            let k_inv = 1.0 / k;
            let magfr_inv = 1.0 / magfr;
            let c = -frcrit * k_inv * magfr_inv;
            let g = -gamma * k_inv;
            for a in 0..3 {
                h[a] = c * fr[a] + g * vrl[a];
            }
            for x in &mut fr {
                *x *= frcrit * magfr_inv;
            }
        } else {
            fr = [0.0; 3];
        }
    }
    if update {
        *hist = h;
    }
    fr
}

/// The rolling torque on body i, R_eff n x F_r (on a partner grain: its negative).
#[inline(always)]
pub fn rolling_torque(reff: f64, del: V3, rinv: f64, fr: V3) -> V3 {
    let n = [del[0] * rinv, del[1] * rinv, del[2] * rinv];
    [
        reff * (n[1] * fr[2] - n[2] * fr[1]),
        reff * (n[2] * fr[0] - n[0] * fr[2]),
        reff * (n[0] * fr[1] - n[1] * fr[0]),
    ]
}
