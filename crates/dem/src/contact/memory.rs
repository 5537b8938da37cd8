//! The memory of grain-pair contacts, per slot of the contact candidates, split by how
//! often the force pass reads it.

use super::ContactHist;
use crate::vec3::V3;

/// The per-contact state read and written at every step: 32 bytes, two to a cache line.
/// (The start step is read only when a contact begins or ends, and lives apart, so that the
/// step streams a third less contact memory.) `repr(C)`: the vector paths read and write
/// it as four f64 in this order.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Hot {
    pub s: V3,
    pub impulse: f64,
}

/// The contact memory of every slot of the half list, split by how often it is used.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairMem {
    pub hot: Vec<Hot>,
    pub start: Vec<u64>,
    /// Whether the pair touched at the last evaluation.
    pub touch: Vec<bool>,
    /// The rolling history per slot with rolling resistance; empty without (the memory a
    /// contact keeps follows from the law).
    pub roll: Vec<V3>,
}

impl PairMem {
    pub fn len(&self) -> usize {
        self.hot.len()
    }

    pub fn get(&self, slot: usize) -> ContactHist {
        ContactHist {
            s: self.hot[slot].s,
            impulse: self.hot[slot].impulse,
            start_step: self.start[slot],
            touching: self.touch[slot],
            roll: self.roll.get(slot).copied().unwrap_or_default(),
        }
    }

    /// Give every slot a rolling history (zero) if `rolls`, else none.
    pub fn size_roll(&mut self, rolls: bool) {
        let len = if rolls { self.hot.len() } else { 0 };
        if self.roll.len() != len {
            self.roll = vec![[0.0; 3]; len];
        }
    }
}
