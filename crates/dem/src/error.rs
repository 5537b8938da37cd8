//! Errors of the engine, as types. Each names what was wrong and what is allowed, so that the
//! Python layer can pass the message to the user unchanged.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum DemError {
    /// A parameter is out of its allowed range.
    #[error("{field} = {value} is out of range: {allowed}")]
    OutOfRange {
        field: String,
        value: String,
        allowed: String,
    },
    /// Arrays given together do not have matching lengths.
    #[error("array `{field}` has length {got}, expected {expected}")]
    Length {
        field: String,
        got: usize,
        expected: usize,
    },
    /// Two grains share an id.
    #[error("grain id {0} appears more than once; ids must be unique")]
    DuplicateId(u64),
    /// Unknown wall handle.
    #[error("no wall with id {0}")]
    NoSuchWall(usize),
    /// The box is too small for minimum-image periodicity with this cutoff.
    #[error(
        "periodic box length {length} along axis {axis} must be at least 2 x the neighbor \
         cutoff ({cutoff}); enlarge the box or reduce the skin"
    )]
    BoxTooSmall {
        axis: usize,
        length: f64,
        cutoff: f64,
    },
    /// The state became unphysical; the run stopped before writing anything from it.
    #[error("instability at step {step}: grain id {id}: {what}. {advice}")]
    Unstable {
        step: u64,
        id: u64,
        what: String,
        advice: String,
    },
    /// The box split into slabs along z has fewer layers of neighbor cells than processes.
    #[error(
        "the scenario is too small for {ranks} processes: its box has {layers} layers of \
         neighbor cells along z ({height} high each: at least the neighbor cutoff), and \
         each process needs at least one; run on at most {layers} processes"
    )]
    TooFewLayers {
        ranks: usize,
        layers: usize,
        height: f64,
    },
    /// The processes of a split box disagree (a fault of the decomposition, not of the input).
    #[error("domain decomposition: {0}")]
    Split(String),
    /// A snapshot given to `restore` is inconsistent.
    #[error("invalid snapshot: {0}")]
    BadSnapshot(String),
}

pub type Result<T> = std::result::Result<T, DemError>;

/// Helper: an `OutOfRange` error.
pub fn out_of_range(field: &str, value: impl std::fmt::Display, allowed: &str) -> DemError {
    DemError::OutOfRange {
        field: field.to_string(),
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}
