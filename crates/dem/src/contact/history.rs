//! Moving per-contact memory between neighbor lists. At each rebuild the live contacts of the
//! old lists are written out as records keyed by stable ids, and the new lists take theirs
//! back (`Simulation`'s `attach_pairs`, through an index of grains by id).
//! The same records are what a checkpoint stores, so history survives rebuilds, re-ordering
//! of grains in memory, periodic wraps and restarts by one mechanism.

use crate::contact::ContactHist;
use crate::vec3::neg;

/// A grain-grain contact's memory; `hist.s` is oriented for `id_a` as the first body
/// (id_a < id_b).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairRecord {
    pub id_a: u64,
    pub id_b: u64,
    pub hist: ContactHist,
}

/// A grain-wall contact's memory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallRecord {
    pub id: u64,
    pub wall: u64,
    pub facet: u32,
    pub hist: ContactHist,
}

impl PairRecord {
    /// Record of the pair (first body id `id_i`, second `id_j`) with history as seen from i.
    pub fn new(id_i: u64, id_j: u64, hist: ContactHist) -> Self {
        if id_i < id_j {
            Self {
                id_a: id_i,
                id_b: id_j,
                hist,
            }
        } else {
            Self {
                id_a: id_j,
                id_b: id_i,
                hist: ContactHist {
                    s: neg(hist.s),
                    ..hist
                },
            }
        }
    }

    /// The history as seen from the body `id_first` of the pair (the inverse of `new`).
    pub fn hist_for(&self, id_first: u64) -> ContactHist {
        if id_first == self.id_a {
            self.hist
        } else {
            ContactHist {
                s: neg(self.hist.s),
                ..self.hist
            }
        }
    }
}

/// Sorted wall records, searchable by (grain id, wall id, facet).
#[derive(Debug, Default)]
pub struct WallStore(Vec<WallRecord>);

impl WallStore {
    pub fn new(mut records: Vec<WallRecord>) -> Self {
        records.sort_unstable_by_key(|r| (r.id, r.wall, r.facet));
        Self(records)
    }

    #[inline]
    pub fn get(&self, id: u64, wall: u64, facet: u32) -> ContactHist {
        match self
            .0
            .binary_search_by_key(&(id, wall, facet), |r| (r.id, r.wall, r.facet))
        {
            Ok(k) => self.0[k].hist,
            Err(_) => ContactHist::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orientation_follows_the_first_body() {
        let h = ContactHist {
            s: [1.0, 2.0, 3.0],
            impulse: 0.5,
            start_step: 7,
            touching: true,
            roll: [0.5, 0.0, -1.0],
        };
        let r = PairRecord::new(9, 4, h);
        assert_eq!((r.id_a, r.id_b), (4, 9));
        assert_eq!(r.hist_for(9).s, [1.0, 2.0, 3.0]);
        assert_eq!(r.hist_for(4).s, [-1.0, -2.0, -3.0]);
        assert_eq!(r.hist_for(4).impulse, 0.5);
        // The rolling history is the same seen from either body (so is the rolling velocity).
        assert_eq!(r.hist_for(4).roll, [0.5, 0.0, -1.0]);
        assert_eq!(r.hist_for(9).roll, [0.5, 0.0, -1.0]);
    }
}
