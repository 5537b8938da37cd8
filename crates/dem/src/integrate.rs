//! Velocity Verlet for translation and rotation, in the order of LAMMPS' `fix nve/sphere`:
//! half kick (v, w), drift (x); forces; half kick (v, w). The same arithmetic as LAMMPS
//! (dtf/m, dtf/(0.4 m R^2)) so that trajectories can be compared to round-off.

use crate::cpu::Kernels;
use crate::state::{Particles, INERTIA_SPHERE};
use crate::vec3::{dot, V3};
use rayon::prelude::*;

/// What the drift saw, for the step to act on.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DriftReport {
    /// Grains that crossed the flow plane downwards.
    pub crossings: u64,
    /// Whether some grain is now more than `trigger` (squared distance) away from its
    /// position at the last neighbor build (false when the pass was given no positions to
    /// test against: see [`DriftChecks::x_ref`]).
    pub moved: bool,
    /// How many grains drifted faster than the speed limit given (squared).
    pub fast: u64,
}

/// Grains per parallel chunk of the integrator.
const CHUNK: usize = 4096;

/// Constants of a drift pass.
#[derive(Clone, Copy)]
pub(crate) struct Drift {
    dt: f64,
    dtf: f64,
    dtfrot: f64,
    z0: f64,
    trigger: f64,
    vlim_sq: f64,
    /// Apply the previous step's closing half kick first (see [`initial_integrate_step`]).
    owed: bool,
    /// Every grain's kick coefficients, when all grains are alike.
    alike: Option<(f64, f64)>,
    /// The CPU path: which compilation of the pass runs.
    kernels: Kernels,
}

/// A grain's kick coefficients dtf/m and dtfrot/(R^2 m), as LAMMPS computes them.
#[inline(always)]
fn kick_coefficients(dtf: f64, dtfrot: f64, m: f64, r: f64) -> (f64, f64) {
    (dtf / m, dtfrot / (r * r * m))
}

/// What a drift pass tests and counts besides moving the grains.
#[derive(Debug, Clone, Copy)]
pub struct DriftChecks<'a> {
    /// The grains' places at the last neighbor build: the pass reports whether some grain is
    /// farther than the root of `trigger` from its place (with places not one per grain,
    /// every grain counts as moved); `None` leaves the test to the caller.
    pub x_ref: Option<&'a [V3]>,
    pub trigger: f64,
    /// The pass counts the grains faster than the root of this.
    pub vlim_sq: f64,
    /// `Some(z0)`: count the grains whose drift takes them from z >= z0 to z < z0.
    pub plane: Option<f64>,
}

/// First half: v += dt/2 F/m, w += dt/2 T/I, x += dt v, in one pass that also makes the
/// `checks` (crossings of the plane increment the grains' `Particles::passes`).
///
/// With `owed`, the previous step's closing half kick ([`final_integrate`]) is applied first
/// in the same pass: the forces have not changed since, so the result is bitwise that of
/// the two passes, with one read of the grains instead of two. `uniform = Some((R, m))`
/// says that every grain has radius R and mass m.
pub fn initial_integrate_step(
    p: &mut Particles,
    dt: f64,
    checks: DriftChecks,
    owed: bool,
    uniform: Option<(f64, f64)>,
    kernels: Kernels,
) -> DriftReport {
    let (k, x_ref, unref) = drift_constants(dt, &checks, owed, uniform, p.x.len(), kernels);
    let mut passes = std::mem::take(&mut p.passes);
    // The chunks by `team` (this phase is short, and a thread left waiting at its end by
    // rayon's split fell asleep).
    let chunks: Vec<_> =
        p.x.chunks_mut(CHUNK)
            .zip(p.v.chunks_mut(CHUNK))
            .zip(p.omega.chunks_mut(CHUNK))
            .zip(passes.chunks_mut(CHUNK))
            .zip(
                p.force
                    .chunks(CHUNK)
                    .zip(p.torque.chunks(CHUNK))
                    .zip(p.mass.chunks(CHUNK).zip(p.radius.chunks(CHUNK)))
                    .enumerate(),
            )
            .collect();
    let (crossings, moved, fast) = crate::parallel::team::run_in_turn(
        chunks,
        |_| 1,
        0,
        |((((x, v), w), pass), (c, ((f, t), (m, r))))| {
            let xr = x_ref.map(|r| &r[c * CHUNK..c * CHUNK + x.len()]);
            drift_dispatch(k, x, v, w, pass, f, t, m, r, xr)
        },
    )
    .into_iter()
    .fold((0, false, 0), |a, b| (a.0 + b.0, a.1 || b.1, a.2 + b.2));
    p.passes = passes;
    DriftReport {
        crossings,
        moved: moved || unref,
        fast,
    }
}

/// The constants of a drift pass over `n` grains, the reference positions it tests against
/// (if any), and whether every grain counts as moved (reference positions asked for, but
/// not one per grain).
pub(crate) fn drift_constants<'a>(
    dt: f64,
    checks: &DriftChecks<'a>,
    owed: bool,
    uniform: Option<(f64, f64)>,
    n: usize,
    kernels: Kernels,
) -> (Drift, Option<&'a [V3]>, bool) {
    let dtf = 0.5 * dt;
    let dtfrot = dtf / INERTIA_SPHERE;
    let k = Drift {
        dt,
        dtf,
        dtfrot,
        z0: checks.plane.unwrap_or(f64::NEG_INFINITY),
        trigger: checks.trigger,
        vlim_sq: checks.vlim_sq,
        owed,
        alike: uniform.map(|(r, m)| kick_coefficients(dtf, dtfrot, m, r)),
        kernels,
    };
    let (x_ref, unref) = match checks.x_ref {
        Some(r) if r.len() == n => (Some(r), false),
        Some(_) => (None, true),
        None => (None, false),
    };
    (k, x_ref, unref)
}

/// Run the drift of one chunk (`xr` its grains' reference positions, if tested) compiled
/// for the widest vector unit of the CPU path: (crossings, moved, fast). The pass runs it per
/// chunk, the force phase on each block's grains as soon as their forces are complete (see
/// `simulation::forces::combine_block`).
///
/// The slices are separate arguments on purpose, here and in the kick: bundled into one
/// struct the pass is slower, as the compiler then no longer knows that they do not alias
/// (it knows it for reference arguments, not for references held in a struct).
#[allow(clippy::too_many_arguments)]
pub(crate) fn drift_dispatch(
    k: Drift,
    x: &mut [V3],
    v: &mut [V3],
    w: &mut [V3],
    pass: &mut [u32],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
    xr: Option<&[V3]>,
) -> (u64, bool, u64) {
    #[cfg(target_arch = "x86_64")]
    {
        if k.kernels.avx512() {
            // SAFETY: the same code compiled for AVX-512F, which the CPU has (`Kernels` is
            // made only for a path the CPU runs).
            return unsafe { drift_avx512(k, x, v, w, pass, f, t, m, r, xr) };
        }
        if k.kernels.avx2() {
            // SAFETY: as above, for AVX2.
            return unsafe { drift_avx2(k, x, v, w, pass, f, t, m, r, xr) };
        }
    }
    drift_chunk(k, x, v, w, pass, f, t, m, r, xr)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
fn drift_avx512(
    k: Drift,
    x: &mut [V3],
    v: &mut [V3],
    w: &mut [V3],
    pass: &mut [u32],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
    xr: Option<&[V3]>,
) -> (u64, bool, u64) {
    drift_chunk(k, x, v, w, pass, f, t, m, r, xr)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn drift_avx2(
    k: Drift,
    x: &mut [V3],
    v: &mut [V3],
    w: &mut [V3],
    pass: &mut [u32],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
    xr: Option<&[V3]>,
) -> (u64, bool, u64) {
    drift_chunk(k, x, v, w, pass, f, t, m, r, xr)
}

/// The drift of one chunk, with or without the test of the displacement since the last
/// neighbor build (without it, the reference positions are not read).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn drift_chunk(
    k: Drift,
    x: &mut [V3],
    v: &mut [V3],
    w: &mut [V3],
    pass: &mut [u32],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
    xr: Option<&[V3]>,
) -> (u64, bool, u64) {
    // With alike grains the coefficients are the same for every grain (bitwise: the same
    // operations on the same values), so they are computed once and the grains' masses and
    // radii are not read: the pass streams less memory, which bounds it on two threads.
    let per_grain = m.iter().zip(r);
    let per_grain = per_grain.map(|(&m, &r)| kick_coefficients(k.dtf, k.dtfrot, m, r));
    let origin = std::iter::repeat(&ORIGIN);
    match (xr, k.alike) {
        (Some(xr), Some(c)) => drift_alike::<true>(k, c, x, v, w, pass, (f, t), xr),
        (Some(xr), None) => drift_grains::<true>(k, x, v, w, pass, (f, t), per_grain, xr.iter()),
        (None, Some(c)) => drift_alike::<false>(k, c, x, v, w, pass, (f, t), &[]),
        (None, None) => drift_grains::<false>(k, x, v, w, pass, (f, t), per_grain, origin),
    }
}

/// [`drift_grains`] for alike grains (kick coefficients `(dtfm, dtirot)` for all), with
/// the same operations on each component in the same order: the kicks and the drift as
/// loops over the components of a run of grains (the arrays flattened, so that each
/// vector lane is a component), then the checks grain by grain (the heights before the
/// drift kept aside for the crossing test). Grain by grain, the three-component updates
/// had compiled to scalar code.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn drift_alike<const REF: bool>(
    k: Drift,
    (dtfm, dtirot): (f64, f64),
    x: &mut [V3],
    v: &mut [V3],
    w: &mut [V3],
    pass: &mut [u32],
    (f, t): (&[V3], &[V3]),
    xr: &[V3],
) -> (u64, bool, u64) {
    const RUN: usize = 256;
    let n = x.len().min(v.len()).min(w.len()).min(pass.len());
    let n = n.min(f.len()).min(t.len());
    let n = if REF { n.min(xr.len()) } else { n };
    let mut z_old = [0.0f64; RUN];
    let (mut crossings, mut moved, mut fast) = (0u64, false, 0u64);
    for a in (0..n).step_by(RUN) {
        let b = (a + RUN).min(n);
        let (x, v, w) = (&mut x[a..b], &mut v[a..b], &mut w[a..b]);
        for (z, xg) in z_old.iter_mut().zip(x.iter()) {
            *z = xg[2];
        }
        let (xf, vf) = (x.as_flattened_mut(), v.as_flattened_mut());
        let ff = f[a..b].as_flattened();
        for ((xq, vq), &fq) in xf.iter_mut().zip(vf.iter_mut()).zip(ff) {
            let mut vv = *vq;
            if k.owed {
                vv += dtfm * fq;
            }
            vv += dtfm * fq;
            *vq = vv;
            *xq += k.dt * vv;
        }
        let (wf, tf) = (w.as_flattened_mut(), t[a..b].as_flattened());
        for (wq, &tq) in wf.iter_mut().zip(tf) {
            let mut ww = *wq;
            if k.owed {
                ww += dtirot * tq;
            }
            ww += dtirot * tq;
            *wq = ww;
        }
        let it = x.iter().zip(v.iter()).zip(&mut pass[a..b]).zip(&z_old);
        for (g, (((xg, vg), p), &zo)) in it.enumerate() {
            let crossed = zo >= k.z0 && xg[2] < k.z0;
            *p += crossed as u32;
            crossings += crossed as u64;
            if REF {
                moved |= displaced_sq(xg, &xr[a + g]) > k.trigger;
            }
            fast += (dot(*vg, *vg) > k.vlim_sq) as u64;
        }
    }
    (crossings, moved, fast)
}

const ORIGIN: V3 = [0.0; 3];

/// The drift, branch-free so that it vectorises (LAMMPS' arithmetic: the kick coefficients
/// dtf/m, dtfrot/(R^2 m) given per grain by `coef`). With `REF`, the displacement from `xr`
/// is tested.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn drift_grains<'a, const REF: bool>(
    k: Drift,
    x: &mut [V3],
    v: &mut [V3],
    w: &mut [V3],
    pass: &mut [u32],
    (f, t): (&[V3], &[V3]),
    coef: impl Iterator<Item = (f64, f64)>,
    xr: impl Iterator<Item = &'a V3>,
) -> (u64, bool, u64) {
    let mut crossings = 0u64;
    let mut moved = false;
    let mut fast = 0u64;
    let it = x
        .iter_mut()
        .zip(v.iter_mut())
        .zip(w.iter_mut())
        .zip(pass.iter_mut())
        .zip(f.iter().zip(t).zip(coef).zip(xr));
    for ((((x, v), w), pass), (((f, t), (dtfm, dtirot)), xr)) in it {
        let z_old = x[2];
        if k.owed {
            for a in 0..3 {
                v[a] += dtfm * f[a];
                w[a] += dtirot * t[a];
            }
        }
        for a in 0..3 {
            v[a] += dtfm * f[a];
            x[a] += k.dt * v[a];
            w[a] += dtirot * t[a];
        }
        let crossed = z_old >= k.z0 && x[2] < k.z0;
        *pass += crossed as u32;
        crossings += crossed as u64;
        if REF {
            moved |= displaced_sq(x, xr) > k.trigger;
        }
        // (A count rather than the largest speed: a running maximum is a dependency chain
        // through every grain, and measured slower.)
        fast += (dot(*v, *v) > k.vlim_sq) as u64;
    }
    (crossings, moved, fast)
}

/// The squared displacement of a grain at `x` from `xr` (the drift's test, and that of the
/// caller on the grains the drift did not test).
#[inline(always)]
pub fn displaced_sq(x: &V3, xr: &V3) -> f64 {
    let d = [x[0] - xr[0], x[1] - xr[1], x[2] - xr[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// Second half: v += dt/2 F/m, w += dt/2 T/I.
pub fn final_integrate(p: &mut Particles, dt: f64, kernels: Kernels) {
    let dtf = 0.5 * dt;
    let dtfrot = dtf / INERTIA_SPHERE;
    p.v.par_chunks_mut(CHUNK)
        .zip(p.omega.par_chunks_mut(CHUNK))
        .zip(p.force.par_chunks(CHUNK).zip(p.torque.par_chunks(CHUNK)))
        .zip(p.mass.par_chunks(CHUNK).zip(p.radius.par_chunks(CHUNK)))
        .for_each(|(((v, w), (f, t)), (m, r))| {
            kick_dispatch(kernels, dtf, dtfrot, v, w, f, t, m, r)
        });
}

#[allow(clippy::too_many_arguments)]
fn kick_dispatch(
    kernels: Kernels,
    dtf: f64,
    dtfrot: f64,
    v: &mut [V3],
    w: &mut [V3],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if kernels.avx512() {
            // SAFETY: the same code compiled for AVX-512F, which the CPU has (`Kernels` is
            // made only for a path the CPU runs).
            return unsafe { kick_avx512(dtf, dtfrot, v, w, f, t, m, r) };
        }
    }
    kick_chunk(dtf, dtfrot, v, w, f, t, m, r)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
fn kick_avx512(
    dtf: f64,
    dtfrot: f64,
    v: &mut [V3],
    w: &mut [V3],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
) {
    kick_chunk(dtf, dtfrot, v, w, f, t, m, r)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn kick_chunk(
    dtf: f64,
    dtfrot: f64,
    v: &mut [V3],
    w: &mut [V3],
    f: &[V3],
    t: &[V3],
    m: &[f64],
    r: &[f64],
) {
    let it = v
        .iter_mut()
        .zip(w.iter_mut())
        .zip(f.iter().zip(t))
        .zip(m.iter().zip(r));
    for (((v, w), (f, t)), (&m, &r)) in it {
        let (dtfm, dtirot) = kick_coefficients(dtf, dtfrot, m, r);
        for a in 0..3 {
            v[a] += dtfm * f[a];
            w[a] += dtirot * t[a];
        }
    }
}
