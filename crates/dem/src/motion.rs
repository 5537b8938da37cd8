//! Walls that move: a prescribed rigid translation of a wall as a function of simulation
//! time, and the walls where they stand at a given time with their velocities.
//!
//! A [`WallMotion`] is a sinusoidal translation along a unit `direction` starting at time
//! `start` (at rest, at its base position, before it):
//! - [`Waveform::Sin`]: x_w(t) = x_0 + A sin(omega (t - t_0)) e, velocity A omega cos(..) e;
//! - [`Waveform::OneMinusCos`]: x_w(t) = x_0 + (A - A cos(omega (t - t_0))) e, velocity
//!   A omega sin(..) e: LAMMPS' `fix wall/gran ... wiggle dim A period` (its `post_force`
//!   sets `wlo = lo + amplitude - amplitude*cos(arg)` and `vwall = amplitude*omega*sin(arg)`,
//!   `arg = omega (step - step_0) dt`), which starts and ends each period at rest;
//!
//! with omega = 2 pi / period; the peak acceleration over g is Gamma = A omega^2 / g.
//!
//! The walls are stored at their base position; the force pass takes them translated to
//! the time of the positions it evaluates ([`walls_at`]), and the contact law takes the
//! grain's velocity relative to the wall's surface (the same at every point of a
//! translating wall). A wall that does not move is used as stored, and its velocity is
//! never subtracted, so that static walls give bitwise the results they gave before.

use crate::error::{out_of_range, Result};
use crate::vec3::{is_finite, norm, scale, V3};
use crate::walls::{Wall, WallShape};
use std::borrow::Cow;

/// The shape in time of a [`WallMotion`] (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Waveform {
    /// A sin(omega t): starts at the base position with the peak speed.
    #[default]
    Sin,
    /// A - A cos(omega t): LAMMPS' `wiggle`; starts at rest at the base position.
    OneMinusCos,
}

/// A sinusoidal translation of a wall (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallMotion {
    /// Unit vector of the translation.
    pub direction: V3,
    /// Amplitude A (length, >= 0).
    pub amplitude: f64,
    /// Period 2 pi / omega (time, > 0).
    pub period: f64,
    /// Start time t_0: before it the wall is at rest at its base position.
    pub start: f64,
    pub waveform: Waveform,
}

impl WallMotion {
    /// A sinusoidal translation along `direction` (normalised here), validated.
    pub fn sinusoid(
        direction: V3,
        amplitude: f64,
        period: f64,
        start: f64,
        waveform: Waveform,
    ) -> Result<Self> {
        let n = norm(direction);
        if !(n.is_finite() && n > 0.0) {
            return Err(out_of_range(
                "wall motion direction",
                format!("{direction:?}"),
                "must be a non-zero finite vector",
            ));
        }
        let m = Self {
            direction: scale(direction, 1.0 / n),
            amplitude,
            period,
            start,
            waveform,
        };
        m.validate()?;
        Ok(m)
    }

    pub fn validate(&self) -> Result<()> {
        let d = self.direction;
        if !(is_finite(d) && (norm(d) - 1.0).abs() < 1e-12) {
            return Err(out_of_range(
                "wall motion direction",
                format!("{d:?}"),
                "must be a finite unit vector",
            ));
        }
        if !(self.amplitude.is_finite() && self.amplitude >= 0.0) {
            return Err(out_of_range(
                "wall motion amplitude",
                self.amplitude,
                "must be finite and >= 0",
            ));
        }
        if !(self.period.is_finite() && self.period > 0.0) {
            return Err(out_of_range(
                "wall motion period",
                self.period,
                "must be finite and > 0",
            ));
        }
        if !self.start.is_finite() {
            return Err(out_of_range(
                "wall motion start",
                self.start,
                "must be finite",
            ));
        }
        Ok(())
    }

    /// omega = 2 pi / period.
    pub fn omega(&self) -> f64 {
        std::f64::consts::TAU / self.period
    }

    /// The peak acceleration over `g`: Gamma = A omega^2 / g.
    pub fn gamma(&self, g: f64) -> f64 {
        self.amplitude * self.omega() * self.omega() / g
    }

    /// The scalar displacement along `direction` and the scalar velocity at time `t`.
    pub fn along(&self, t: f64) -> (f64, f64) {
        if t < self.start {
            return (0.0, 0.0);
        }
        let (a, w) = (self.amplitude, self.omega());
        let arg = w * (t - self.start);
        match self.waveform {
            Waveform::Sin => (a * arg.sin(), a * w * arg.cos()),
            Waveform::OneMinusCos => (a - a * arg.cos(), a * w * arg.sin()),
        }
    }

    /// The displacement from the base position at time `t`.
    pub fn displacement(&self, t: f64) -> V3 {
        scale(self.direction, self.along(t).0)
    }

    /// The wall's velocity at time `t`.
    pub fn velocity(&self, t: f64) -> V3 {
        scale(self.direction, self.along(t).1)
    }

    /// A flat encoding for checkpoints: (waveform code: 0 sin, 1 one-minus-cos; direction
    /// x, y, z, amplitude, period, start).
    pub fn encode(&self) -> (u8, [f64; 6]) {
        let code = match self.waveform {
            Waveform::Sin => 0,
            Waveform::OneMinusCos => 1,
        };
        let d = self.direction;
        (
            code,
            [d[0], d[1], d[2], self.amplitude, self.period, self.start],
        )
    }

    /// Inverse of [`WallMotion::encode`], validated (the direction is taken as stored).
    pub fn decode(code: u8, p: [f64; 6]) -> Result<Self> {
        let waveform = match code {
            0 => Waveform::Sin,
            1 => Waveform::OneMinusCos,
            c => {
                return Err(out_of_range(
                    "wall motion waveform code",
                    c,
                    "0 (sin) or 1 (one-minus-cos)",
                ))
            }
        };
        let m = Self {
            direction: [p[0], p[1], p[2]],
            amplitude: p[3],
            period: p[4],
            start: p[5],
            waveform,
        };
        m.validate()?;
        Ok(m)
    }
}

impl Wall {
    /// The wall translated by `d`.
    pub fn translated(&self, d: V3) -> Wall {
        let shape = match &self.shape {
            WallShape::Plane { point, normal } => WallShape::Plane {
                point: [point[0] + d[0], point[1] + d[1], point[2] + d[2]],
                normal: *normal,
            },
            WallShape::Revolution { axis, profile } => WallShape::Revolution {
                axis: [axis[0] + d[0], axis[1] + d[1]],
                profile: profile.iter().map(|p| [p[0], p[1] + d[2]]).collect(),
            },
        };
        Wall {
            shape,
            ..self.clone()
        }
    }
}

/// The walls (by slot, with their ids) where they stand at time `t`, and each slot's
/// velocity; with no motion, the walls as stored and no velocities (the force pass then
/// subtracts nothing).
pub fn walls_at<'a>(
    walls: &'a [(u64, Wall)],
    motions: &[(u64, WallMotion)],
    t: f64,
) -> (Cow<'a, [(u64, Wall)]>, Vec<V3>) {
    if motions.is_empty() {
        return (Cow::Borrowed(walls), Vec::new());
    }
    let mut vel = Vec::with_capacity(walls.len());
    let moved = walls
        .iter()
        .map(|(id, w)| match motions.iter().find(|m| m.0 == *id) {
            Some((_, m)) => {
                vel.push(m.velocity(t));
                (*id, w.translated(m.displacement(t)))
            }
            None => {
                vel.push([0.0; 3]);
                (*id, w.clone())
            }
        })
        .collect();
    (Cow::Owned(moved), vel)
}

/// The largest squared distance any moving wall has travelled between times `t0` and `t1`
/// (0 with no motion).
pub fn max_shift_sq(motions: &[(u64, WallMotion)], t0: f64, t1: f64) -> f64 {
    motions
        .iter()
        .map(|(_, m)| {
            let d = m.along(t1).0 - m.along(t0).0;
            d * d
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_parameters_name_the_field() {
        let e = |a: f64, p: f64, s: f64, d: V3| {
            WallMotion::sinusoid(d, a, p, s, Waveform::Sin)
                .unwrap_err()
                .to_string()
        };
        let z = [0.0, 0.0, 1.0];
        assert!(e(-1.0, 1.0, 0.0, z).contains("amplitude"));
        assert!(e(f64::NAN, 1.0, 0.0, z).contains("amplitude"));
        assert!(e(1.0, 0.0, 0.0, z).contains("period"));
        assert!(e(1.0, f64::INFINITY, 0.0, z).contains("period"));
        assert!(e(1.0, 1.0, f64::NAN, z).contains("start"));
        assert!(e(1.0, 1.0, 0.0, [0.0; 3]).contains("direction"));
        assert!(e(-1.0, 1.0, 0.0, z).contains(">= 0"));
    }

    #[test]
    fn sinusoids_and_their_velocity() {
        let m = WallMotion::sinusoid([0.0, 0.0, 2.0], 0.1, 0.5, 1.0, Waveform::Sin).unwrap();
        let w = m.omega();
        assert_eq!(m.displacement(0.5), [0.0; 3]);
        assert_eq!(m.velocity(0.5), [0.0; 3]);
        let t = 1.0 + 0.5 / 8.0;
        assert!((m.displacement(t)[2] - 0.1 * (w * 0.0625).sin()).abs() < 1e-15);
        // The velocity is the derivative of the displacement (central difference).
        for wf in [Waveform::Sin, Waveform::OneMinusCos] {
            let m = WallMotion { waveform: wf, ..m };
            for t in [1.01, 1.2, 1.37] {
                let h = 1e-6;
                let fd = (m.displacement(t + h)[2] - m.displacement(t - h)[2]) / (2.0 * h);
                assert!((fd - m.velocity(t)[2]).abs() < 1e-8, "{wf:?} {t}");
            }
        }
        // LAMMPS' wiggle starts at rest.
        let l = WallMotion {
            waveform: Waveform::OneMinusCos,
            ..m
        };
        assert_eq!(l.along(1.0), (0.0, 0.0));
        assert!((m.gamma(1.0) - 0.1 * w * w).abs() < 1e-15);
        let (c, p) = l.encode();
        assert_eq!(WallMotion::decode(c, p).unwrap(), l);
        assert!(WallMotion::decode(7, p).is_err());
    }

    #[test]
    fn walls_at_translates_only_moving_walls() {
        let plane = Wall::plane([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], 0.5).unwrap();
        let cyl = Wall::cylinder([0.0, 0.0], 5.0, 0.0, 10.0, 0.5, Default::default()).unwrap();
        let walls = vec![(3, plane.clone()), (4, cyl.clone())];
        let (w, v) = walls_at(&walls, &[], 0.3);
        assert!(matches!(w, Cow::Borrowed(_)) && v.is_empty());
        let m = WallMotion::sinusoid([0.0, 0.0, 1.0], 0.2, 1.0, 0.0, Waveform::Sin).unwrap();
        let (w, v) = walls_at(&walls, &[(4, m)], 0.25);
        assert_eq!(w[0].1, plane);
        assert_eq!(v[0], [0.0; 3]);
        match &w[1].1.shape {
            WallShape::Revolution { profile, .. } => {
                assert!((profile[0][1] - 0.2).abs() < 1e-15 && (profile[1][1] - 10.2).abs() < 1e-14)
            }
            _ => unreachable!(),
        }
        assert!(v[1][2].abs() < 1e-15);
        assert!((max_shift_sq(&[(4, m)], 0.0, 0.25) - 0.04).abs() < 1e-15);
    }
}
