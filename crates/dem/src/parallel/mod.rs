//! The threads of a step: the team that runs a phase's jobs ([`team`]), and the grain
//! arrays the jobs share ([`shared`]).

pub(crate) mod shared;
pub(crate) mod team;
