//! The force pass as the step runs it: blocks as jobs on the thread team, each block's
//! combine run by the job that completes what it waits for, and the next step's drift.

use super::*;

/// The next step's drift as the force phase runs it (see `Simulation::compute_forces`):
/// its checks, and once run, what it saw.
#[derive(Debug, Clone, Copy)]
pub(super) struct NextDrift {
    /// Test every grain's displacement from its place at the neighbor build.
    pub(super) test_all: bool,
    pub(super) trigger: f64,
    pub(super) vlim_sq: f64,
    pub(super) plane: Option<f64>,
    pub(super) report: DriftReport,
    /// Of the exempt grains, as the drift left them, if the combines tested them: how many
    /// are above the speed limit, and whether one moved farther than `trigger` allows.
    pub(super) exempt: Option<(u64, bool)>,
}

impl NextDrift {
    /// The drift's checks, `x_ref` the places at the neighbor build.
    pub(super) fn checks<'a>(&self, x_ref: &'a [V3]) -> integrate::DriftChecks<'a> {
        integrate::DriftChecks {
            x_ref: self.test_all.then_some(x_ref),
            trigger: self.trigger,
            vlim_sq: self.vlim_sq,
            plane: self.plane,
        }
    }
}

impl Simulation {
    /// All forces and torques at the current positions and velocities.
    /// With `next`, each block's grains also take the next step's drift (the closing half
    /// kick of this step, the opening one of the next, the drift, with these checks) as
    /// soon as their forces are complete, while they are in cache; the drift's report is
    /// returned.
    pub(super) fn compute_forces(
        &mut self,
        update: bool,
        keep: bool,
        next: Option<NextDrift>,
    ) -> Result<Option<NextDrift>> {
        let dt = self.set.dt;
        let t_start = std::time::Instant::now();
        // The forces of a step belong to the step being completed; setup's to the current one.
        let step = if update { self.step + 1 } else { self.step };
        let record = self.record_ended && update;
        // The walls where they stand at the time of these positions, and their velocities
        // (none where no wall moves: then the walls as stored).
        let (walls_now, wall_v) =
            crate::motion::walls_at(&self.walls, &self.motions, self.force_time(update));
        let sbox = &self.sbox;
        let law = &self.law;
        let list = &self.list;
        let max_overlap = self.set.max_overlap;
        let Particles {
            id,
            x,
            v,
            omega,
            radius,
            mass,
            force,
            torque,
            collisions,
            last_collision,
            passes,
            ..
        } = &mut self.p;
        let (id, radius, mass) = (&*id, &*radius, &*mass);
        let n_x = x.len();
        // (Written only by the combines, block by block: see `shared`.)
        // SAFETY: a block's grains are written only by its combine's drift, which runs
        // after every job that reads them has finished (its own and its sources', counted
        // down in `Schedule::remaining`, or all jobs when combines are not fused); the
        // reads after the phase come after every combine.
        let (x, v, omega) = unsafe {
            (
                Shared::from_mut(x),
                Shared::from_mut(v),
                Shared::from_mut(omega),
            )
        };
        let drift_next = next.map(|nd| {
            let checks = nd.checks(&self.x_ref);
            integrate::drift_constants(dt, &checks, true, self.uniform, n_x, self.kernels)
        });

        // Pair phase (see `force::pair`): blocks of grains in parallel, each writing only its
        // own grains and its spill buffer.
        let n_grains = self.list.start.len().saturating_sub(1);
        self.began.resize(x.len(), false);
        let ctx = pair::Ctx {
            sbox,
            law,
            list,
            owner: &self.owner,
            id,
            x,
            v,
            omega,
            radius,
            mass,
            uniform: self.uniform,
            dt,
            step,
            update,
            record,
            keep,
            max_overlap,
            simd_ok: self.tuning.vector_overlap
                && self.simd_ok
                && n_x == n_grains
                && radius.len() == n_grains
                && self.owner.len() == list.nbr.len(),
            kernels: self.kernels,
            wall_v: &wall_v,
        };
        // Each block's job: its pairs (see `force::pair`), then its grains' wall contacts;
        // then the combines (spills, gravity, walls) of the blocks it was the last to wait
        // for: usually its own, while its grains are still in cache (see `run_block_job`).
        // The combine's arithmetic is the same wherever it runs, so results do not depend on
        // which blocks are combined where, nor on the thread count.
        let nb = self.blocks.range.len();
        let cand = &self.wall_cand;
        let mut jobs = Vec::with_capacity(nb);
        {
            let mut h_rest: &mut [Hot] = &mut self.pair_mem.hot;
            let mut st_rest: &mut [u64] = &mut self.pair_mem.start;
            let mut p_rest: &mut [bool] = &mut self.pair_mem.touch;
            let mut r_rest: &mut [V3] = &mut self.pair_mem.roll;
            let mut f_rest: &mut [V3] = force;
            let mut t_rest: &mut [V3] = torque;
            let mut c_rest: &mut [u32] = collisions;
            let mut b_rest: &mut [bool] = &mut self.began;
            let mut l_rest: &mut [u64] = last_collision;
            let mut ps_rest: &mut [u32] = passes;
            let mut wh_rest: &mut [ContactHist] = &mut self.wall_hist;
            let mut wo_rest: &mut [ContactOut] = &mut self.wall_out;
            let mut a_rest: &mut [Acc] = &mut self.acc;
            let mut sb_rest: &mut [u32] = &mut self.spill_began;
            // (Found afresh if the lists changed since their build: every build keeps them.)
            let fresh;
            let cuts = if self.cuts.len() == nb + 1 && self.cuts[nb] == (list.nbr.len(), cand.len())
            {
                &self.cuts
            } else {
                fresh = block_cuts(&self.blocks, list, cand);
                &fresh
            };
            for (bi, &(g0, g1)) in self.blocks.range.iter().enumerate() {
                let ((s0, c0), (s1, c1)) = (cuts[bi], cuts[bi + 1]);
                let len = s1 - s0;
                let (hot, hr) = std::mem::take(&mut h_rest).split_at_mut(len);
                let (start, str_) = std::mem::take(&mut st_rest).split_at_mut(len);
                let (touch, ptr) = std::mem::take(&mut p_rest).split_at_mut(len);
                // (No rolling history without rolling resistance: empty slices.)
                let rlen = if r_rest.is_empty() { 0 } else { len };
                let (roll, rr) = std::mem::take(&mut r_rest).split_at_mut(rlen);
                r_rest = rr;
                let (f, fr) = std::mem::take(&mut f_rest).split_at_mut(g1 - g0);
                let (t, tr) = std::mem::take(&mut t_rest).split_at_mut(g1 - g0);
                let (coll, cr) = std::mem::take(&mut c_rest).split_at_mut(g1 - g0);
                let (began, br) = std::mem::take(&mut b_rest).split_at_mut(g1 - g0);
                let (last, lr) = std::mem::take(&mut l_rest).split_at_mut(g1 - g0);
                let (pass, psr) = std::mem::take(&mut ps_rest).split_at_mut(g1 - g0);
                let (wh, whr) = std::mem::take(&mut wh_rest).split_at_mut(c1 - c0);
                let (wo, wor) = std::mem::take(&mut wo_rest).split_at_mut(c1 - c0);
                (
                    h_rest, st_rest, p_rest, f_rest, t_rest, c_rest, b_rest, l_rest, ps_rest,
                    wh_rest, wo_rest,
                ) = (hr, str_, ptr, fr, tr, cr, br, lr, psr, whr, wor);
                let ns = self.blocks.spill_start[bi + 1] - self.blocks.spill_start[bi];
                let (acc, ar) = std::mem::take(&mut a_rest).split_at_mut(ns);
                let (spill_began, sbr) = std::mem::take(&mut sb_rest).split_at_mut(ns);
                (a_rest, sb_rest) = (ar, sbr);
                let spill_pos = &self.cand_spill_pos[s0..s1];
                jobs.push(BlockJob {
                    bi,
                    hot,
                    start,
                    touch,
                    roll,
                    acc,
                    spill_began,
                    spill_pos,
                    wall_hist: wh,
                    out: GrainsOut {
                        f,
                        t,
                        coll,
                        began,
                        last,
                        pass,
                        cand: &cand[c0..c1],
                        wall_out: wo,
                    },
                });
            }
        }
        let published: Vec<OnceLock<Spill>> = (0..nb).map(|_| OnceLock::new()).collect();
        let comb = Combine {
            blocks: &self.blocks,
            id,
            mass,
            radius,
            g: self.set.gravity,
            kernels: self.kernels,
            step,
            rolls: self.law.rolls(),
            want_intervals: self.record_intervals && update,
            fuse: self.tuning.fused_combine,
            drift: drift_next.map(|(k, x_ref, _)| BlockDrift {
                k,
                x,
                v,
                omega,
                x_ref,
                exempt: next
                    .filter(|_| self.x_ref.len() == n_x)
                    .map(|nd| (&self.exempt[..], &self.x_ref[..], nd.trigger, nd.vlim_sq)),
            }),
        };
        let walls = &walls_now[..];
        // The walls' facet constants, once per evaluation (a few values per wall).
        let table = &wall::FacetTable::new(walls);
        let sched = Schedule::new(&self.blocks);
        // Each thread takes its own run of jobs in block order, then others' (see `team`);
        // the runs are weighed by the blocks' recent costs (by grains until there are
        // some): each thread's about an equal share of the time.
        let ranges = &self.blocks.range;
        let cost = (self.block_cost.len() == nb).then_some(&self.block_cost);
        let weight = |k: usize| match cost {
            Some(c) => (c[k] * 1e9) as usize,
            None => ranges[k].1 - ranges[k].0,
        };
        let results: Vec<BlockResult> =
            crate::parallel::team::run_in_turn(jobs, weight, self.blocks.tail, |j| {
                // One scratch per worker thread for the life of the thread: made per job
                // batch, its allocation and zeroing were measurable, and on 2 threads they
                // contended in the allocator.
                SCRATCH.with(|sc| {
                    run_block_job(
                        &ctx,
                        &comb,
                        &sched,
                        walls,
                        table,
                        &published,
                        &mut sc.borrow_mut(),
                        j,
                    )
                })
            });
        let t_pairs = std::time::Instant::now();
        // Unfused, every block is combined now, all spills published.
        if !comb.fuse {
            (0..nb).into_par_iter().with_max_len(1).for_each(|k| {
                let mut p = take(&sched.pending[k]).expect("every job stored its outputs");
                sched.combine(&comb, &published, k, &mut p.acc, p.out);
            });
        }
        let t_combine = std::time::Instant::now();
        let mut report = PhaseReport::default();
        let mut wall_report = PhaseReport::default();
        if keep {
            self.contact_f.clear();
        }
        let (mut wall_secs, mut fused_secs, mut busy_secs) = (0.0, 0.0, 0.0);
        let mut nonfinite = None;
        let mut found = Vec::new();
        let mut costs = Vec::with_capacity(nb);
        for r in results {
            costs.push(r.own_secs);
            report = report.merge(r.pairs);
            wall_report = wall_report.merge(r.walls);
            if keep {
                self.contact_f.extend_from_slice(&r.kept);
            }
            wall_secs += r.wall_secs;
            busy_secs += r.busy_secs;
        }
        let unref = drift_next.is_some_and(|d| d.2);
        let tested = comb.drift.as_ref().is_some_and(|d| d.exempt.is_some());
        let mut drift = next.map(|nd| NextDrift {
            report: DriftReport {
                moved: unref,
                ..DriftReport::default()
            },
            exempt: tested.then_some((0, false)),
            ..nd
        });
        let mut drift_secs = 0.0;
        for (k, c) in sched.combined.into_iter().enumerate() {
            // In block order, as the blocks' grains: the first bad grain is the one reported.
            let (f, bad, secs, d) = c
                .into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every block was combined");
            if comb.fuse {
                fused_secs += secs;
            }
            costs[k] += secs;
            found.extend(f);
            nonfinite = nonfinite.or(bad);
            if let (Some(nd), Some(d)) = (drift.as_mut(), d) {
                let r = &mut nd.report;
                r.crossings += d.crossings;
                r.moved |= d.moved;
                r.fast += d.fast;
                drift_secs += d.secs;
                if let Some((fast, moved)) = nd.exempt.as_mut() {
                    *fast += d.exempt_fast;
                    *moved |= d.exempt_moved;
                }
            }
        }
        if comb.want_intervals {
            // (Of a split box, the owned grains': a ghost's are its owner's.)
            found.retain(|c| self.owns(c.id));
            self.intervals.extend(found);
        }
        // The moving average of each block's cost; a sample above twice the average (a
        // thread stalled by the machine) counts as twice it.
        if self.block_cost.len() == nb {
            for (a, &c) in self.block_cost.iter_mut().zip(&costs) {
                *a = 0.75 * *a + 0.25 * c.min(2.0 * *a);
            }
        } else {
            self.block_cost = costs;
        }
        // The walls and the fused combines ran inside the blocks: their summed times, shared
        // out over the threads, are reported as theirs, and the pairs get the rest.
        let threads = rayon::current_num_threads().max(1) as f64;
        let section = (t_pairs - t_start).as_secs_f64();
        let shared = (wall_secs + fused_secs) / threads;
        self.timings.pairs += (section - shared).max(0.0);
        self.timings.walls += wall_secs / threads;
        if threads > 1.0 {
            self.timings.force_idle += (section * threads - busy_secs).max(0.0);
        }
        // (The drifts ran inside the combines: theirs is the integrator's time.)
        self.timings.gather +=
            ((t_combine - t_pairs).as_secs_f64() + (fused_secs - drift_secs) / threads).max(0.0);
        self.timings.integrate += drift_secs / threads;
        let report = report.merge(wall_report);
        if record {
            // (Of a split box, those whose first grain is owned: each contact once.)
            let mut ended = report.ended;
            ended.retain(|e| self.owns(e.id));
            self.ended.extend(ended);
        }
        if let Some((_, k, what)) = report.worst {
            return Err(self.unstable(k, what));
        }
        if let Some(k) = nonfinite {
            return Err(self.unstable(k, "its force or torque is not finite".into()));
        }
        Ok(drift)
    }

    pub(super) fn unstable(&self, k: usize, what: String) -> DemError {
        let tc = crate::contact::hertz_contact_time(&self.law, 0.5, 0.5, 1.0, 1.0, 1.0);
        DemError::Unstable {
            step: self.step,
            id: self.p.id[k],
            what: format!("{what} (at x = {:?}, v = {:?})", self.p.x[k], self.p.v[k]),
            advice: format!(
                "Reduce dt (now {}; a unit-speed collision of unit grains lasts {:.3e}, i.e. {:.0} steps; \
                 use at least 50), or check the initial state for overlapping grains or grains outside the walls, \
                 or raise max_overlap (now {}) if large overlaps are intended.",
                self.set.dt,
                tc,
                tc / self.set.dt,
                self.set.max_overlap
            ),
        }
    }
}

thread_local! {
    /// The pair phase's per-thread scratch (a block's job never re-enters another's).
    static SCRATCH: std::cell::RefCell<pair::Scratch> =
        std::cell::RefCell::new(pair::Scratch::default());
}

/// What the combine of a block reads besides the block's own outputs.
pub(super) struct Combine<'a> {
    blocks: &'a Blocks,
    id: &'a [u64],
    mass: &'a [f64],
    radius: &'a [f64],
    g: V3,
    kernels: Kernels,
    step: u64,
    /// The law has rolling resistance: wall contacts add their rolling torques.
    rolls: bool,
    want_intervals: bool,
    /// Combine a block inside the jobs, once it and its sources are done (else all after).
    fuse: bool,
    /// The next step's drift, run by each combine on its block's grains.
    drift: Option<BlockDrift<'a>>,
}

/// What the combines need for the next step's drift: its constants, the grains' positions,
/// velocities and spins (each combine writes its block's: see `Shared::block_mut`), and the
/// positions to test the displacement against.
pub(super) struct BlockDrift<'a> {
    k: integrate::Drift,
    x: Shared<'a, V3>,
    v: Shared<'a, V3>,
    omega: Shared<'a, V3>,
    x_ref: Option<&'a [V3]>,
    /// The exempt grains (ascending), the places at the neighbor build, the trigger and the
    /// speed limit (squared) of their tests after the drift (see `step_once`); none if the
    /// places are not the grains'.
    exempt: Option<(&'a [u32], &'a [V3], f64, f64)>,
}

/// A block's drift's outcome: its grains' crossings, whether one moved beyond the trigger
/// (with every grain tested), how many were above the speed limit, its time, and of its
/// exempt grains how many were above the limit and whether one moved beyond the trigger.
pub(super) struct BlockDriftOut {
    crossings: u64,
    moved: bool,
    fast: u64,
    secs: f64,
    exempt_fast: u64,
    exempt_moved: bool,
}

/// Grains per chunk of a block's combine (see `combine_block`).
pub(super) const COMBINE_CHUNK: usize = 512;

/// One block's share of the step: its pair slots' memory, its rows of sums and spill
/// entries, its wall candidates' memory, and its grains' outputs.
pub(super) struct BlockJob<'a> {
    bi: usize,
    hot: &'a mut [Hot],
    start: &'a mut [u64],
    touch: &'a mut [bool],
    roll: &'a mut [V3],
    /// The block's spill rows, as the later blocks read them.
    acc: &'a mut [Acc],
    spill_began: &'a mut [u32],
    spill_pos: &'a [u32],
    wall_hist: &'a mut [ContactHist],
    out: GrainsOut<'a>,
}

/// A block's grains' outputs (force, torque, collision counters, whether a contact began,
/// last collision step) and its wall candidates and their contacts: written by its job,
/// then by its combine.
pub(super) struct GrainsOut<'a> {
    f: &'a mut [V3],
    t: &'a mut [V3],
    coll: &'a mut [u32],
    began: &'a mut [bool],
    last: &'a mut [u64],
    /// The flow-plane crossings of the block's grains (the drift counts them).
    pass: &'a mut [u32],
    cand: &'a [WallCand],
    wall_out: &'a mut [ContactOut],
}

/// What a block's combine works on: the block's own rows of sums (`force::pair::Acc`) and
/// its grains' outputs, kept until whichever job completes the last of what the block
/// waits for combines it (see `run_block_job`).
pub(super) struct Pending<'a> {
    /// The block's own rows, copied out of the scratch of the thread that ran it.
    acc: Vec<Acc>,
    out: GrainsOut<'a>,
}

/// What a block's job returns.
pub(super) struct BlockResult {
    pairs: PhaseReport,
    walls: PhaseReport,
    kept: Vec<V3>,
    wall_secs: f64,
    /// The job's whole time (pairs, walls, combines).
    busy_secs: f64,
    /// Its pairs' and walls' time (its block's own part of the job).
    own_secs: f64,
}

/// A block's job (see `compute_forces`): its pairs and wall contacts; it publishes its
/// spill, then combines each block (itself, or a later one its spill reaches) that it was the
/// last to wait for.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_block_job<'a>(
    ctx: &pair::Ctx,
    comb: &Combine,
    sched: &Schedule<'a>,
    walls: &[(u64, Wall)],
    table: &wall::FacetTable,
    published: &[OnceLock<Spill<'a>>],
    sc: &mut pair::Scratch,
    j: BlockJob<'a>,
) -> BlockResult {
    let t_job = std::time::Instant::now();
    let bi = j.bi;
    let (g0, g1) = comb.blocks.range[bi];
    let len = g1 - g0;
    // The block sums into the thread's scratch rows (its own grains', then its spill's),
    // cleared by `run_block`; they are copied out below where others read them.
    let mut rows = std::mem::take(&mut sc.rows);
    let need = len + j.acc.len();
    if rows.len() < need {
        rows.resize(need, Acc::default());
    }
    let rows_b = &mut rows[..need];
    let (pairs, kept) = {
        let mut o = pair::BlockOut {
            g0,
            g1,
            hot: j.hot,
            start: j.start,
            touch: j.touch,
            roll: j.roll,
            acc: &mut *rows_b,
            spill_began: &mut *j.spill_began,
            coll: &mut *j.out.coll,
            began: &mut *j.out.began,
            spill_pos: j.spill_pos,
        };
        pair::run_block(ctx, &mut o, sc)
    };
    let tw = std::time::Instant::now();
    // (With rolling resistance the wall contacts take the scalar path: the vector ones do
    // not load the rolling lanes.)
    let walls_rep = if ctx.simd_ok && !ctx.law.rolls() {
        wall::wall_contacts(
            ctx,
            walls,
            table,
            j.out.cand,
            j.wall_hist,
            j.out.wall_out,
            sc,
        )
    } else {
        wall::wall_contacts_scalar(ctx, walls, j.out.cand, j.wall_hist, j.out.wall_out)
    };
    let wall_secs = tw.elapsed().as_secs_f64();
    let own_secs = t_job.elapsed().as_secs_f64();
    let (own_rows, spill_rows) = rows_b.split_at_mut(len);
    j.acc.copy_from_slice(spill_rows);
    // Each block publishes once; a second `set` cannot happen (one job per block).
    let _ = published[bi].set(Spill {
        rows: j.acc,
        began: j.spill_began,
    });
    let mut out = BlockResult {
        pairs,
        walls: walls_rep,
        kept,
        wall_secs,
        busy_secs: 0.0,
        own_secs,
    };
    // Every block that spills into this one done already (only this job's own count is
    // left; AcqRel below, Acquire here: their writes are seen): no other job will combine
    // it, and it is combined now, from the scratch rows.
    let now = comb.fuse && sched.remaining[bi].load(Ordering::Acquire) == 1;
    if now {
        sched.combine(comb, published, bi, own_rows, j.out);
    } else {
        // Stored before any count below: a source finishing meanwhile then finds them.
        *lock(&sched.pending[bi]) = Some(Pending {
            acc: own_rows.to_vec(),
            out: j.out,
        });
    }
    sc.rows = rows;
    // This block (unless combined above), and each later one its spill reaches, is combined
    // by the job that completes the last of what it waits for (its own job and its sources'
    // jobs: the count in `remaining`), right away, on the thread that finished it. (AcqRel:
    // the combining thread sees every write of the jobs counted down before it.) Unfused,
    // every block is combined after all jobs.
    if comb.fuse {
        let own_count = (!now).then_some(bi);
        let dependents = comb.blocks.dependents[bi].iter().map(|&k| k as usize);
        for k in own_count.into_iter().chain(dependents) {
            if sched.remaining[k].fetch_sub(1, Ordering::AcqRel) == 1 {
                let mut p = take(&sched.pending[k])
                    .expect("a block stores its outputs before counting itself done");
                sched.combine(comb, published, k, &mut p.acc, p.out);
            }
        }
    }
    out.busy_secs = t_job.elapsed().as_secs_f64();
    out
}

/// The pair phase's combines (see `run_block_job`): per block, what it still waits for,
/// its outputs while it waits, and its combine's outcome.
pub(super) struct Schedule<'a> {
    remaining: Vec<AtomicUsize>,
    pending: Vec<Mutex<Option<Pending<'a>>>>,
    combined: Vec<Mutex<Option<Combined>>>,
}

/// A block's combine's outcome: its collision intervals, its first non-finite grain, the
/// time it took and, with the next step's drift, the drift's.
type Combined = (
    Vec<CollisionInterval>,
    Option<usize>,
    f64,
    Option<BlockDriftOut>,
);

impl<'a> Schedule<'a> {
    pub(super) fn new(blocks: &Blocks) -> Self {
        let nb = blocks.range.len();
        Self {
            remaining: (0..nb)
                .map(|k| AtomicUsize::new(1 + blocks.sources[k].len()))
                .collect(),
            pending: (0..nb).map(|_| Mutex::new(None)).collect(),
            combined: (0..nb).map(|_| Mutex::new(None)).collect(),
        }
    }

    pub(super) fn combine(
        &self,
        comb: &Combine,
        published: &[OnceLock<Spill<'a>>],
        k: usize,
        acc: &mut [Acc],
        mut out: GrainsOut,
    ) {
        let tc = std::time::Instant::now();
        let (g0, g1) = comb.blocks.range[k];
        // SAFETY: this is block k's combine, which runs once, after every job that reads its
        // grains' positions, velocities or spins has finished: its own job and its sources'
        // jobs (the blocks whose lists reach its grains; no later block's list does,
        // partners being above their grain), all counted down in `remaining`
        // (acquire-release) before the combine starts, or all jobs finished (unfused). No
        // other combine touches these grains; `x`, `v`, `omega` come from
        // `Shared::from_mut`. (`combine_block` reads none of them.)
        let mut grains = comb.drift.as_ref().map(|d| unsafe {
            (
                d,
                d.x.block_mut(g0, g1),
                d.v.block_mut(g0, g1),
                d.omega.block_mut(g0, g1),
            )
        });
        let (mass, radius) = (&comb.mass[g0..g1], &comb.radius[g0..g1]);
        let (mut crossings, mut moved, mut fast, mut drift_secs) = (0, false, 0, 0.0);
        // The drift chunk by chunk, right after each chunk's forces are complete.
        let (found, bad) = combine_block(comb, k, acc, &mut out, published, |c, f, t, pass| {
            if let Some((d, x, v, w)) = grains.as_mut() {
                let td = std::time::Instant::now();
                let xr = d.x_ref.map(|r| &r[g0 + c.start..g0 + c.end]);
                let (cr, mv, fa) = integrate::drift_dispatch(
                    d.k,
                    &mut x[c.clone()],
                    &mut v[c.clone()],
                    &mut w[c.clone()],
                    pass,
                    f,
                    t,
                    &mass[c.clone()],
                    &radius[c],
                    xr,
                );
                crossings += cr;
                moved |= mv;
                fast += fa;
                drift_secs += td.elapsed().as_secs_f64();
            }
        });
        let drift = grains.map(|(d, x, v, _)| {
            // The block's exempt grains, tested as `step_once` would test them all.
            let (exempt_fast, exempt_moved) = d.exempt.map_or((0, false), |(e, x_ref, tr, vl)| {
                exempt_tests(e, g0, x, v, x_ref, tr, vl)
            });
            BlockDriftOut {
                crossings,
                moved,
                fast,
                secs: drift_secs,
                exempt_fast,
                exempt_moved,
            }
        });
        *lock(&self.combined[k]) = Some((found, bad, tc.elapsed().as_secs_f64(), drift));
    }
}

/// The combine of one block: each grain adds the spills of earlier blocks that reach it
/// (ascending block order), then gravity, then its wall contacts (candidate order); its
/// torque is -R times the summed n x F_t, then its wall torques. A contact that began at
/// this step is a collision of both grains. Returns the collision intervals found and the
/// first grain whose force or torque is not finite.
pub(super) fn combine_block<'a>(
    c: &Combine,
    bi: usize,
    acc: &mut [Acc],
    o: &mut GrainsOut,
    published: &[OnceLock<Spill<'a>>],
    mut after: impl FnMut(std::ops::Range<usize>, &[V3], &[V3], &mut [u32]),
) -> (Vec<CollisionInterval>, Option<usize>) {
    // Called only once every block whose spill reaches this one has published it.
    let spill_of = |b: usize| {
        *published[b]
            .get()
            .expect("a block is combined only after the blocks that spill into it")
    };
    let (cand, wall_out, began) = (o.cand, &*o.wall_out, &*o.began);
    let (fc, tc, cc, lc) = (&mut *o.f, &mut *o.t, &mut *o.coll, &mut *o.last);
    let pass = &mut *o.pass;
    let mut found = Vec::new();
    let nbegan = pair::add_spills(c.blocks, spill_of, bi, acc);
    let k0 = c.blocks.range[bi].0;
    let len = fc.len();
    let (mass, radius) = (&c.mass[k0..k0 + len], &c.radius[k0..k0 + len]);
    // In passes over chunks of the block (in cache by now), each grain's additions in the
    // same order as one loop would make them: its sums plus gravity for all, which
    // vectorises; then the few wall contacts; then `after` on the chunk (the drift, while
    // the chunk is in the nearest cache: over the whole block, passes one after the other
    // read it back from farther); then the checks and collision counters.
    let mut finite = true;
    let mut w = 0;
    for c0 in (0..len).step_by(COMBINE_CHUNK) {
        let c1 = (c0 + COMBINE_CHUNK).min(len);
        finite &= pair::add_gravity(
            c.kernels,
            &acc[c0..c1],
            &mut fc[c0..c1],
            &mut tc[c0..c1],
            (&mass[c0..c1], &radius[c0..c1], c.g),
        );
        while let Some((cd, o)) = cand.get(w).zip(wall_out.get(w)) {
            let l = cd.grain as usize - k0;
            if l >= c1 {
                break;
            }
            let rk = radius[l];
            fc[l] = add(fc[l], o.f);
            let t = tc[l];
            tc[l] = [
                t[0] - rk * o.tq[0],
                t[1] - rk * o.tq[1],
                t[2] - rk * o.tq[2],
            ];
            if c.rolls {
                tc[l] = add(tc[l], o.troll);
            }
            finite &= is_finite(fc[l]) & is_finite(tc[l]);
            w += 1;
        }
        after(c0..c1, &fc[c0..c1], &tc[c0..c1], &mut pass[c0..c1]);
    }
    let bad = if finite {
        None
    } else {
        (0..len)
            .find(|&l| !(is_finite(fc[l]) && is_finite(tc[l])))
            .map(|l| k0 + l)
    };
    for (o_k, (coll, last)) in cc.iter_mut().zip(lc.iter_mut()).enumerate() {
        let nb = nbegan.get(o_k).copied().unwrap_or(0);
        if nb > 0 || began[o_k] {
            *coll += nb;
            if c.want_intervals && *last != crate::state::NO_STEP {
                found.push(CollisionInterval {
                    id: c.id[k0 + o_k],
                    steps: c.step - *last,
                    step: c.step,
                });
            }
            *last = c.step;
        }
    }
    (found, bad)
}
