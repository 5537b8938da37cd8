//! The grain-grain force phase of a step, by blocks of consecutive grains.
//!
//! Each block is one serial job, and blocks run in parallel. A block walks its grains' half
//! list (pairs i < j), tests each pair for overlap, and queues the touching ones into a
//! [`Batch`], which evaluates the law in vector lanes. The batch's results are then applied
//! in contact order: the force on i is added to i, its reaction to j. A block owns a row of
//! sums ([`Acc`]: force and n x F_t) and the collision counters of each of its own grains; a
//! reaction on a grain beyond the block (j >= the block's end) goes to j's row in the block's
//! *spill* (one row per distinct grain beyond the block that the block's list reaches, fixed
//! at each build). The combine ([`add_spills`], [`add_gravity`]) then adds to each grain's row
//! the spill rows of earlier blocks, in ascending block order, and writes its force and
//! torque with gravity.
//!
//! Every sum therefore runs in an order fixed by the list alone: within a block, contact
//! order; across blocks, block order. Blocks are a fixed number of grains, so results are
//! bitwise identical whatever the number of threads, without atomics and without a per-pair
//! output buffer (a reaction is written once, into a cache-resident block window, instead of
//! being stored per pair and gathered per grain). Because grains are sorted by cell at each
//! build, a grain's partners lie close above it in memory and reach few blocks.

pub(crate) use crate::contact::memory::{Hot, PairMem};
use crate::contact::LawParams;
use crate::cpu::Kernels;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
mod blocks;
pub(crate) use blocks::Blocks;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
mod rolling;
use crate::contact::batch::{Batch, BATCH};
use crate::domain::SimBox;
use crate::force::{EndedContact, PhaseReport};
use crate::neighbor::HalfList;
use crate::parallel::shared::Shared;
use crate::vec3::{dot, is_finite, scale, sub, V3};
use rolling::{apply_rolling, load_rolling};

/// One grain's sums in a block, in one cache line: the force (lanes 0-2) and the sum of
/// n x F_t (lanes 4-6; the torque is -R times it); lanes 3 and 7 stay zero. A contact adds to
/// both with one vector operation per grain, and the grain's two sums share a line.
#[repr(C, align(64))]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Acc(pub [f64; 8]);

/// The combine's pass over a block's grains: each grain's force is its row's force plus
/// m g, its torque -R times its row's sum of n x F_t. Returns whether every result is finite
/// (a non-finite value stays so through the additions after, so the caller then need test
/// only the grains it adds to). With AVX2, see `avx2::add_gravity`.
pub(crate) fn add_gravity(
    k: Kernels,
    rows: &[Acc],
    f: &mut [V3],
    t: &mut [V3],
    grains: BlockGrains,
) -> bool {
    #[inline(always)]
    fn pass(rows: &[Acc], f: &mut [V3], t: &mut [V3], (mass, radius, g): BlockGrains) -> bool {
        let mut ok = true;
        for ((((a, f), t), &m), &rk) in rows.iter().zip(f).zip(t).zip(mass).zip(radius) {
            let a = &a.0;
            *f = [a[0] + m * g[0], a[1] + m * g[1], a[2] + m * g[2]];
            *t = scale([a[4], a[5], a[6]], -rk);
            // (`&`, not `&&`: no branch per grain.)
            ok &= is_finite(*f) & is_finite(*t);
        }
        ok
    }
    #[cfg(target_arch = "x86_64")]
    if k.avx2() {
        // SAFETY: the CPU has AVX2 (`Kernels` says so only then).
        return unsafe { avx2::add_gravity(rows, f, t, grains) };
    }
    pass(rows, f, t, grains)
}

/// What [`add_gravity`] reads of a block's grains: their masses and radii, and gravity.
pub(crate) type BlockGrains<'a> = (&'a [f64], &'a [f64], V3);

/// A block's spill as its later blocks read it: a row per grain beyond the block that the
/// block's list reaches (see [`Blocks`]), and how many of those contacts began at this step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Spill<'a> {
    pub rows: &'a [Acc],
    pub began: &'a [u32],
}

/// What every block reads.
pub(crate) struct Ctx<'a> {
    pub sbox: &'a SimBox,
    pub law: &'a LawParams,
    pub list: &'a HalfList,
    /// The first grain of each slot of the list (`i` for the slots of grain i).
    pub owner: &'a [u32],
    pub id: &'a [u64],
    /// Positions, velocities and spins: read anywhere, written by the combines block by
    /// block (see `shared`).
    pub x: Shared<'a, V3>,
    pub v: Shared<'a, V3>,
    pub omega: Shared<'a, V3>,
    pub radius: &'a [f64],
    pub mass: &'a [f64],
    /// `Some((R, m))` when all grains have radius R and mass m.
    pub uniform: Option<(f64, f64)>,
    pub dt: f64,
    /// The step these forces belong to (start step of contacts that begin now).
    pub step: u64,
    /// Advance the history (false at setup).
    pub update: bool,
    /// Record the contacts that end.
    pub record: bool,
    /// Keep each contact's force (for the diagnostics after a run).
    pub keep: bool,
    pub max_overlap: f64,
    /// Every partner index in the list is below the grain count n, `owner` matches the list,
    /// every grain array holds n grains, and 3 n + 2 fits an i32: the vector path may then gather without bounds
    /// checks (set by the caller, which checks it once per neighbor build).
    pub simd_ok: bool,
    /// The CPU path the phase runs (see `cpu`).
    pub kernels: Kernels,
    /// Per wall slot, the wall's velocity (see `motion`); empty when no wall moves, and the
    /// wall contacts then take the grain's velocity as it is.
    pub wall_v: &'a [V3],
}

/// The parts of the state one block writes: its own slices.
pub(crate) struct BlockOut<'a> {
    pub g0: usize,
    pub g1: usize,
    /// Contact memory of the block's pair slots (see [`PairMem`]).
    pub hot: &'a mut [Hot],
    pub start: &'a mut [u64],
    pub touch: &'a mut [bool],
    /// The rolling history of the block's pair slots (empty without rolling resistance).
    pub roll: &'a mut [V3],
    /// The block's sums: a row per grain of the block (g1 - g0 rows), then a row per entry
    /// of its spill (see [`Acc`]).
    pub acc: &'a mut [Acc],
    /// Per spill entry, the spilled contacts that began at this step.
    pub spill_began: &'a mut [u32],
    /// The block's grains' collision counters, and whether a contact of theirs began at
    /// this step.
    pub coll: &'a mut [u32],
    pub began: &'a mut [bool],
    /// Per slot of the block with a partner beyond it, that partner's spill entry.
    pub spill_pos: &'a [u32],
}

/// Which contact each lane of a batch is.
pub(crate) struct Lanes {
    pub i: [u32; BATCH],
    pub j: [u32; BATCH],
    pub slot: [u32; BATCH],
    pub began: [bool; BATCH],
}

/// Per-thread scratch: the batch and its lane map, the wall phase's lanes, and the rows a
/// block sums into (see `simulation::run_block_job`: reused block after block, they stay
/// in the thread's cache, where a block's own part of the grains' row array had to be
/// fetched from memory to be cleared, each step).
pub(crate) struct Scratch {
    pub batch: Box<Batch>,
    pub lanes: Box<Lanes>,
    pub walls: Box<crate::force::wall::WallLanes>,
    pub rows: Vec<Acc>,
}

impl Default for Scratch {
    fn default() -> Self {
        Self {
            batch: Box::default(),
            lanes: Box::new(Lanes {
                i: [0; BATCH],
                j: [0; BATCH],
                slot: [0; BATCH],
                began: [false; BATCH],
            }),
            walls: Box::default(),
            rows: Vec::new(),
        }
    }
}

/// Evaluate one block. Returns the block's report and, with `keep`, its contact forces in
/// slot order.
pub(crate) fn run_block(c: &Ctx, o: &mut BlockOut, sc: &mut Scratch) -> (PhaseReport, Vec<V3>) {
    o.acc.fill(Acc::default());
    o.spill_began.fill(0);
    o.began.fill(false);
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx512() {
        // SAFETY: `simd_ok` says that every partner index of the list is below the grain
        // count, that the grain arrays hold that many grains, and that 3 n fits an i32 (see
        // `Ctx::simd_ok`); the CPU has the features (`c.kernels`, tested on this line, is made only for a path
        // the CPU runs).
        return unsafe { avx512::run_block(c, o, sc) };
    }
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx2_only() {
        // SAFETY: as above (`simd_ok`); the CPU has AVX2 (`c.kernels`, as above).
        return unsafe { avx2::run_block(c, o, sc) };
    }
    run_block_scalar(c, o, sc)
}

/// The overlap test pair by pair (any CPU).
fn run_block_scalar(c: &Ctx, o: &mut BlockOut, sc: &mut Scratch) -> (PhaseReport, Vec<V3>) {
    let mut rep = PhaseReport::default();
    let mut kept = Vec::new();
    let list = c.list;
    let (g0, g1) = (o.g0, o.g1);
    let base = list.start[g0] as usize;
    let Scratch {
        batch: b, lanes, ..
    } = sc;
    // The lane count lives in a register while pairs are tested (in the batch it would be
    // a store and a reload per pair).
    let mut n = 0usize;
    // Local slices: the compiler then keeps their pointers in registers.
    let (start, nbr, x, radius) = (&list.start[..], &list.nbr[..], c.x, c.radius);
    let x = |k: usize| x.get(k);
    let sbox = *c.sbox;
    for i in g0..g1 {
        let xi = x(i);
        let ri = radius[i];
        let (s0, s1) = (start[i] as usize, start[i + 1] as usize);
        for (slot, &j) in (s0..s1).zip(&nbr[s0..s1]) {
            let j = j as usize;
            let del = sbox.delta(xi, x(j));
            let rsq = dot(del, del);
            let radsum = ri + radius[j];
            let ls = slot - base;
            let touching = rsq < radsum * radsum;
            // Every pair is written into the next lane, and the lane is kept only if the
            // pair touches: no branch on the overlap test, whose outcome is a coin flip in a
            // dense packing. Only the rare changes of state branch. (b.n < BATCH, a power of
            // two: the mask tells the compiler so, and drops the bounds checks.)
            let k = n & (BATCH - 1);
            b.del[0][k] = del[0];
            b.del[1][k] = del[1];
            b.del[2][k] = del[2];
            b.rsq[k] = rsq;
            b.radsum[k] = radsum;
            lanes.i[k] = i as u32;
            lanes.j[k] = j as u32;
            lanes.slot[k] = ls as u32;
            let was = o.touch[ls];
            lanes.began[k] = touching && !was;
            if touching != was {
                transition(c, o, &mut rep, touching, i, j, ls, del);
            }
            n += touching as usize;
            if n == BATCH {
                b.n = n;
                apply(c, o, b, lanes, &mut rep, &mut kept);
                n = 0;
            }
        }
    }
    if n > 0 {
        b.n = n;
        apply(c, o, b, lanes, &mut rep, &mut kept);
    }
    (rep, kept)
}

/// The owners and partners of a block's list slots (the vector paths' view of its list).
pub(crate) fn block_slots<'a>(c: &Ctx<'a>, o: &BlockOut) -> (&'a [u32], &'a [u32]) {
    let (base, end) = (c.list.start[o.g0] as usize, c.list.start[o.g1] as usize);
    (&c.owner[base..end], &c.list.nbr[base..end])
}

/// The lanes of one vector group of the overlap test (slots `base + l` of the block's
/// `owner` and `nbr`, separations `del`) whose touching state `changed`: each one's
/// [`transition`], and a contact that begins marked in the batch's lane it was compressed
/// into (`at` plus the touching lanes below it). The vector paths' shared rare branch.
#[cold]
#[allow(clippy::too_many_arguments)]
pub(crate) fn group_transitions<const W: usize>(
    c: &Ctx,
    o: &mut BlockOut,
    rep: &mut PhaseReport,
    began: &mut [bool],
    (owner, nbr): (&[u32], &[u32]),
    (base, at): (usize, usize),
    (changed, touching): (u32, u32),
    del: &[[f64; W]; 3],
) {
    #[allow(clippy::needless_range_loop)]
    // l is a lane: it indexes three arrays and two masks
    for l in 0..W {
        if changed >> l & 1 == 1 {
            let now = touching >> l & 1 == 1;
            let ls = base + l;
            let d = [del[0][l], del[1][l], del[2][l]];
            transition(c, o, rep, now, owner[ls] as usize, nbr[ls] as usize, ls, d);
            if now {
                let below = touching & ((1u32 << l) - 1);
                began[at + below.count_ones() as usize] = true;
            }
        }
    }
}

/// A pair starts or stops touching: reset its memory, or record the contact that ended.
#[cold]
#[allow(clippy::too_many_arguments)]
pub(crate) fn transition(
    c: &Ctx,
    o: &mut BlockOut,
    rep: &mut PhaseReport,
    touching: bool,
    i: usize,
    j: usize,
    ls: usize,
    del: V3,
) {
    o.touch[ls] = touching;
    if let Some(r) = o.roll.get_mut(ls) {
        *r = [0.0; 3];
    }
    if touching {
        o.hot[ls] = Hot::default();
        o.start[ls] = c.step;
    } else {
        if c.record {
            rep.ended.push(EndedContact {
                id: c.id[i],
                partner: c.id[j],
                is_wall: false,
                impulse: o.hot[ls].impulse,
                start_step: o.start[ls],
                end_step: c.step,
                position: sub(c.x.get(i), scale(del, 0.5)),
            });
        }
        o.hot[ls] = Hot::default();
        o.start[ls] = 0;
    }
}

/// Evaluate a filled batch and apply it in contact order.
pub(crate) fn apply(
    c: &Ctx,
    o: &mut BlockOut,
    b: &mut Batch,
    lanes: &Lanes,
    rep: &mut PhaseReport,
    kept: &mut Vec<V3>,
) {
    // The rest of each touching contact's input.
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx512() {
        // SAFETY: `simd_ok` (see `Ctx`) bounds the lanes' grain indices, which come from
        // the list, and their slots are the block's own (below `o.hot.len()`); the CPU has
        // the features (checked on this line).
        unsafe { avx512::load_batch(c, o.hot, b, lanes) };
        return evaluate_and_apply(c, o, b, lanes, rep, kept);
    }
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx2_only() {
        // SAFETY: as above; the CPU has AVX2 (`c.kernels`, as above).
        unsafe { avx2::load_batch(c, o.hot, b, lanes) };
        return evaluate_and_apply(c, o, b, lanes, rep, kept);
    }
    load_lanes(c, o.hot, b, lanes);
    evaluate_and_apply(c, o, b, lanes, rep, kept);
}

/// Fill the kinematic lanes of a batch, contact by contact (as `Batch::load`).
fn load_lanes(c: &Ctx, hot: &[Hot], b: &mut Batch, lanes: &Lanes) {
    for k in 0..b.n.min(BATCH) {
        let (i, j) = (lanes.i[k] as usize, lanes.j[k] as usize);
        let (ri, rj, mi, mj) = match c.uniform {
            Some((r, m)) => (r, r, m, m),
            None => (c.radius[i], c.radius[j], c.mass[i], c.mass[j]),
        };
        let (vi, vj, wi, wj) = (c.v.get(i), c.v.get(j), c.omega.get(i), c.omega.get(j));
        let h = hot[lanes.slot[k] as usize];
        for a in 0..3 {
            b.vr[a][k] = vi[a] - vj[a];
            b.wsum[a][k] = wi[a] * ri + wj[a] * rj;
            b.s[a][k] = h.s[a];
        }
        b.imp[k] = h.impulse;
        b.ri[k] = ri;
        b.rj[k] = rj;
        b.mi[k] = mi;
        b.mj[k] = mj;
    }
}

/// Evaluate a loaded batch and apply it in contact order.
fn evaluate_and_apply(
    c: &Ctx,
    o: &mut BlockOut,
    b: &mut Batch,
    lanes: &Lanes,
    rep: &mut PhaseReport,
    kept: &mut Vec<V3>,
) {
    let rolls = c.law.rolls();
    if rolls {
        load_rolling(c, o.roll, b, lanes);
    }
    b.evaluate(
        c.law,
        c.law.mu,
        c.dt,
        c.update,
        c.uniform,
        c.max_overlap * 2.0,
        c.kernels,
    );
    store_hot(c, o.hot, b, lanes);
    let (g0, g1) = (o.g0, o.g1);
    let n = b.n.min(BATCH);
    // The rare per-contact work first: checks of a contact's start, of overlaps, collision
    // counts, kept forces (skipped as a whole when no lane needs any).
    if !c.update || c.keep || b.overlapping || lanes.began[..n].contains(&true) {
        for k in 0..n {
            let (i, j) = (lanes.i[k] as usize, lanes.j[k] as usize);
            let began = lanes.began[k];
            if began || !c.update {
                check_contact_time(c, b, k, i, j, rep);
            }
            let (ri, rj, radsum) = match c.uniform {
                Some((r, _)) => (r, r, r + r),
                None => (b.ri[k], b.rj[k], b.radsum[k]),
            };
            // (As the law computes it.)
            let delta = radsum - b.r[k];
            // (`overlapping` says whether any lane of the batch passes this test.)
            if b.overlapping && delta > c.max_overlap * 2.0 * ri.min(rj) {
                let ratio = delta / (2.0 * ri.min(rj));
                let idj = c.id[j];
                rep.note(ratio, i, || {
                    format!("overlaps grain id {idj} by {ratio:.3} of the smaller diameter")
                });
            }
            if began && c.update {
                let li = i - g0;
                o.coll[li] += 1;
                o.began[li] = true;
                if j < g1 {
                    o.coll[j - g0] += 1;
                    o.began[j - g0] = true;
                } else {
                    o.spill_began[o.spill_pos[lanes.slot[k] as usize] as usize] += 1;
                }
            }
            if c.keep {
                kept.push([b.f[0][k], b.f[1][k], b.f[2][k]]);
            }
        }
    }
    if rolls {
        // Each lane's force, n x F_t and rolling torque into the rows, lane by lane (so
        // that the sums' order is the contacts', whatever the batches' bounds).
        apply_rolling(c, o, b, lanes);
        b.n = 0;
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx512() {
        // SAFETY: the CPU has the features (`c.kernels`, tested on this line, is made only for a path
        // the CPU runs); the function indexes
        // the block's rows with bounds checks.
        unsafe { avx512::add_rows(o, b, lanes) };
        b.n = 0;
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx2_only() {
        // SAFETY: the CPU has AVX2 (`c.kernels`, as above); bounds-checked rows, as above.
        unsafe { avx2::add_rows(o, b, lanes) };
        b.n = 0;
        return;
    }
    add_rows(o, b, lanes);
    b.n = 0;
}

/// Write each lane's new tangential history back to its slot, and add its normal impulse.
fn store_hot(c: &Ctx, hot: &mut [Hot], b: &Batch, lanes: &Lanes) {
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx512() {
        // SAFETY: the CPU has the features (`c.kernels`, tested on this line, is made only for a path
        // the CPU runs). Under the same test,
        // `apply` loaded the batch with `avx512::load_batch`, which read the impulses
        // this writes back; the stores are bounds-checked.
        unsafe { avx512::store_hot(hot, b, lanes, c.dt, c.update) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if c.simd_ok && c.kernels.avx2_only() {
        // SAFETY: as above, for AVX2 and `avx2::load_batch`.
        unsafe { avx2::store_hot(hot, b, lanes, c.dt, c.update) };
        return;
    }
    for k in 0..b.n.min(BATCH) {
        let h = &mut hot[lanes.slot[k] as usize];
        h.s = [b.s[0][k], b.s[1][k], b.s[2][k]];
        if c.update {
            h.impulse += b.fnorm[k] * c.dt;
        }
    }
}

/// Add each lane's force and n x F_t to its first grain's row, and its reaction to its
/// second grain's row (in the block, or its spill entry), in lane order.
fn add_rows(o: &mut BlockOut, b: &Batch, lanes: &Lanes) {
    let (g0, g1) = (o.g0, o.g1);
    let len = g1 - g0;
    for k in 0..b.n.min(BATCH) {
        let (i, j) = (lanes.i[k] as usize, lanes.j[k] as usize);
        let f = [b.f[0][k], b.f[1][k], b.f[2][k]];
        let tq = [b.tq[0][k], b.tq[1][k], b.tq[2][k]];
        let a = &mut o.acc[i - g0].0;
        for q in 0..3 {
            a[q] += f[q];
            a[4 + q] += tq[q];
        }
        let r = if j < g1 {
            j - g0
        } else {
            len + o.spill_pos[lanes.slot[k] as usize] as usize
        };
        let a = &mut o.acc[r].0;
        for q in 0..3 {
            a[q] -= f[q];
            a[4 + q] += tq[q];
        }
    }
}

/// A contact that begins while approaching must last at least `MIN_STEPS_PER_CONTACT` steps.
#[cold]
fn check_contact_time(c: &Ctx, b: &Batch, k: usize, i: usize, j: usize, rep: &mut PhaseReport) {
    let del = [b.del[0][k], b.del[1][k], b.del[2][k]];
    let vr = [b.vr[0][k], b.vr[1][k], b.vr[2][k]];
    // Approach speed along the normal (vnnr < 0 when closing).
    let v_in = -dot(vr, del) / b.r[k];
    let idj = c.id[j];
    let (reff, meff) = match c.uniform {
        Some((r, m)) => crate::contact::batch::uniform_eff(r, m),
        None => (b.reff[k], b.meff[k]),
    };
    rep.note_impact(c.law, reff, meff, v_in, c.dt, i, || {
        format!("grain id {idj}")
    });
}

/// After every block: add to the rows of block `bi`'s grains (`own`) the spills of earlier
/// blocks that reach them (block b's is `spill_of(b)`), in ascending block order. Returns,
/// per grain of the block, how many of those spilled contacts began at this step (empty if
/// none reach it).
pub(crate) fn add_spills<'s>(
    blocks: &Blocks,
    spill_of: impl Fn(usize) -> Spill<'s>,
    bi: usize,
    own: &mut [Acc],
) -> Vec<u32> {
    let mut nbegan = Vec::new();
    let g0 = blocks.range[bi].0;
    let g1 = g0 + own.len();
    for &b in &blocks.sources[bi] {
        let b = b as usize;
        let (e0, e1) = (blocks.spill_start[b], blocks.spill_start[b + 1]);
        let tg = &blocks.target[e0..e1];
        let s = spill_of(b);
        // The entries of block b for this block's grains (targets ascend).
        let from = tg.partition_point(|&k| (k as usize) < g0);
        let to = tg.partition_point(|&k| (k as usize) < g1);
        for ((&k, row), &nb) in tg[from..to]
            .iter()
            .zip(&s.rows[from..to])
            .zip(&s.began[from..to])
        {
            let l = k as usize - g0;
            let a = &mut own[l].0;
            for q in 0..3 {
                a[q] += row.0[q];
                a[4 + q] += row.0[4 + q];
            }
            if nb > 0 {
                if nbegan.is_empty() {
                    nbegan = vec![0; own.len()];
                }
                nbegan[l] += nb;
            }
        }
    }
    nbegan
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A list where grain i pairs with i + 1 and i + 700 (where they exist).
    fn chain(n: usize) -> HalfList {
        let mut start = vec![0u32];
        let mut nbr = Vec::new();
        for i in 0..n {
            for j in [i + 1, i + 700] {
                if j < n {
                    nbr.push(j as u32);
                }
            }
            start.push(nbr.len() as u32);
        }
        HalfList { start, nbr }
    }

    #[test]
    fn blocks_tile_the_grains_evenly_with_quarter_blocks_at_the_end() {
        for (n, block, want) in [
            (40000, 3072, 12 + 8),
            (10000, 3072, 2 + 8),
            (5000, 3072, 2),
            (100, 3072, 1),
            (64, 4, 14 + 8),
            (7, 1, 7),
        ] {
            let b = Blocks::build(&chain(n), n, block);
            assert_eq!(b.range.len(), want, "n {n} block {block}: {:?}", b.range);
            assert_eq!(b.range[0].0, 0);
            assert_eq!(b.range.last().unwrap().1, n);
            for w in b.range.windows(2) {
                assert_eq!(w[0].1, w[1].0, "contiguous");
            }
            assert!(b.range.iter().all(|&(g0, g1)| g1 > g0), "no empty block");
            // Every slot whose partner lies beyond its block has a spill entry for it.
            let l = chain(n);
            for (bi, &(g0, g1)) in b.range.iter().enumerate() {
                let tg = &b.target[b.spill_start[bi]..b.spill_start[bi + 1]];
                for s in l.start[g0] as usize..l.start[g1] as usize {
                    let j = l.nbr[s] as usize;
                    if j >= g1 {
                        assert_eq!(tg[b.spill_pos[s] as usize] as usize, j);
                    }
                }
            }
        }
    }
}
