//! The force pass of a step: grain-grain contacts by blocks ([`pair`]) and grain-wall
//! contacts ([`wall`]), each with its scalar loop and its hand-written vector paths
//! (`avx512`: gathers and compression; `avx2`: row loads and permutations) beneath it,
//! and what the phases report to the step.

use crate::contact::LawParams;
use crate::vec3::V3;

pub(crate) mod pair;
pub(crate) mod wall;

/// A contact that begins (or exists at setup) while approaching must last at least this many
/// steps at its impact speed (undamped Hertz contact time), else the run stops: with fewer,
/// velocity Verlet cannot resolve the collision and grains are thrown apart.
pub const MIN_STEPS_PER_CONTACT: f64 = 10.0;

/// Steps of `dt` that an undamped collision at normal approach speed `v` lasts.
#[inline]
fn steps_per_contact(law: &LawParams, reff: f64, meff: f64, v: f64, dt: f64) -> f64 {
    crate::contact::contact_time(law, reff, meff, v) / dt
}

/// A grain-grain contact that ended, with what it accumulated over its lifetime.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndedContact {
    pub id: u64,
    /// The other grain's id, or the wall id for a wall contact.
    pub partner: u64,
    pub is_wall: bool,
    /// Time integral of the normal force over the contact's lifetime.
    pub impulse: f64,
    pub start_step: u64,
    pub end_step: u64,
    /// Where it ended: the midpoint of the two centres (grain centre for a wall).
    pub position: V3,
}

/// `repr(C)`: the AVX-512 wall path gathers the three fields as u32 at offsets 0, 1, 2.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WallCand {
    pub grain: u32,
    pub slot: u32,
    pub facet: u32,
}

#[derive(Default)]
pub(crate) struct PhaseReport {
    pub(crate) worst: Option<(f64, usize, String)>,
    pub(crate) ended: Vec<EndedContact>,
}

impl PhaseReport {
    pub(crate) fn note(&mut self, ratio: f64, grain: usize, what: impl FnOnce() -> String) {
        if self.worst.as_ref().is_none_or(|w| ratio > w.0) {
            self.worst = Some((ratio, grain, what()));
        }
    }

    /// A contact that begins (or exists at setup) approaching at normal speed `v_in` must
    /// last at least [`MIN_STEPS_PER_CONTACT`] steps; note it as fatal otherwise. `partner`
    /// names what grain `grain` collides with. (An overflowing law gives 0 or NaN steps here:
    /// its non-finite force is reported later instead.)
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn note_impact(
        &mut self,
        law: &LawParams,
        reff: f64,
        meff: f64,
        v_in: f64,
        dt: f64,
        grain: usize,
        partner: impl FnOnce() -> String,
    ) {
        if v_in > 0.0 {
            let steps = steps_per_contact(law, reff, meff, v_in, dt);
            if steps > 0.0 && steps < MIN_STEPS_PER_CONTACT {
                self.note(f64::INFINITY, grain, || {
                    format!(
                        "its collision with {} at {v_in:.3} sqrt(g d) lasts only {steps:.2} steps \
                         (at least {MIN_STEPS_PER_CONTACT} are needed; dt <= {:.3e} would give 30)",
                        partner(),
                        steps * dt / 30.0
                    )
                });
            }
        }
    }

    pub(crate) fn merge(mut self, other: PhaseReport) -> Self {
        if let Some((r, g, w)) = other.worst {
            if self.worst.as_ref().is_none_or(|s| r > s.0) {
                self.worst = Some((r, g, w));
            }
        }
        self.ended.extend(other.ended);
        self
    }
}
