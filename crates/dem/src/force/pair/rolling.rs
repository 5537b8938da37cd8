//! Rolling resistance in the pair phase: the lanes it adds to a batch (w_i - w_j and the
//! rolling history, loaded beside whichever CPU path loaded the rest) and what it gives back
//! (the history to its slot, the torque to the rows). Only a law with rolling runs these.

use super::{BlockOut, Ctx, Lanes};
use crate::contact::batch::{Batch, BATCH};
use crate::vec3::V3;

/// With rolling resistance: each lane's w_i - w_j and rolling history (beside whichever
/// path loaded the rest).
pub(super) fn load_rolling(c: &Ctx, roll: &[V3], b: &mut Batch, lanes: &Lanes) {
    for k in 0..b.n.min(BATCH) {
        let (i, j) = (lanes.i[k] as usize, lanes.j[k] as usize);
        let (wi, wj) = (c.omega.get(i), c.omega.get(j));
        let h = roll[lanes.slot[k] as usize];
        for a in 0..3 {
            b.wdiff[a][k] = wi[a] - wj[a];
            b.roll[a][k] = h[a];
        }
    }
}

/// With rolling resistance, in place of `add_rows`: each lane's rolling history back to its
/// slot, and its force, n x F_t and rolling torque into the rows, lane by lane (a row holds
/// the sum of n x F_t, the torque being -R times it: the rolling torque T on i enters i's
/// row as -T / R_i, and -T on j as T / R_j). Every CPU path runs this same loop, so the sums'
/// order does not depend on where the paths cut their batches.
pub(super) fn apply_rolling(c: &Ctx, o: &mut BlockOut, b: &Batch, lanes: &Lanes) {
    let (g0, g1) = (o.g0, o.g1);
    let len = g1 - g0;
    for k in 0..b.n.min(BATCH) {
        let (i, j) = (lanes.i[k] as usize, lanes.j[k] as usize);
        let slot = lanes.slot[k] as usize;
        o.roll[slot] = [b.roll[0][k], b.roll[1][k], b.roll[2][k]];
        let (ri, rj) = match c.uniform {
            Some((r, _)) => (r, r),
            None => (c.radius[i], c.radius[j]),
        };
        let f = [b.f[0][k], b.f[1][k], b.f[2][k]];
        let tq = [b.tq[0][k], b.tq[1][k], b.tq[2][k]];
        let t = [b.troll[0][k], b.troll[1][k], b.troll[2][k]];
        let a = &mut o.acc[i - g0].0;
        for q in 0..3 {
            a[q] += f[q];
            a[4 + q] += tq[q];
            a[4 + q] -= t[q] / ri;
        }
        let r = if j < g1 {
            j - g0
        } else {
            len + o.spill_pos[slot] as usize
        };
        let a = &mut o.acc[r].0;
        for q in 0..3 {
            a[q] -= f[q];
            a[4 + q] += tq[q];
            a[4 + q] += t[q] / rj;
        }
    }
}
