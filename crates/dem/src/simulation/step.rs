//! The plan of one step: drift, rebuild (and exchange), forces, kick.

use super::*;
use std::time::Instant;

/// What the drift says of the lists: a grain moved far enough from its place at the
/// neighbor build to need a new one (`far`), or one broke the candidates' speed limit.
#[derive(Debug, Clone, Copy)]
struct Moved {
    far: bool,
    fast: bool,
}

impl Simulation {
    /// Advance `nsteps` timesteps. If a step fails (an error, usually `DemError::Unstable`),
    /// the simulation is left at its last good step and the error returned.
    pub fn run(&mut self, nsteps: u64) -> Result<()> {
        // Small systems run on one thread: below a few thousand grains per thread the
        // fork-join overhead of each parallel phase outweighs the work. Results are the same
        // either way (the step is deterministic whatever the thread count).
        let pool =
            if self.p.len() < self.tuning.min_grains_per_thread * self.pool.current_num_threads() {
                shared_pool(1)?
            } else {
                std::sync::Arc::clone(&self.pool)
            };
        // A step that fails leaves the state mid-step (drifted, half kicked, some blocks a
        // step further): the run's start is kept, to go back to and replay the good steps.
        let t0 = Instant::now();
        // (Of a split box, a process cannot go back alone: the others wait in the step's
        // collectives. The error is returned as it stands, for the program to end the job.)
        let start = (nsteps > 0 && !self.exchange.is_split())
            .then(|| (self.snapshot(), self.ended.len(), self.intervals.len()));
        self.timings.keep_start += t0.elapsed().as_secs_f64();
        let mut done = 0;
        // The pool's other threads wait for each step's parallel sections spinning (see
        // `team::with_crew`).
        let steps = |s: &mut Self, n: u64, done: &mut u64| {
            pool.install(|| crate::parallel::team::with_crew(|| s.run_steps(n, done)))
        };
        let marks = (self.intervals.len(), self.ended.len());
        let Err(e) = steps(self, nsteps, &mut done) else {
            // (Of a split box: the totals and the records of every process, on each.)
            if self.exchange.is_split() {
                self.finish_split_run(marks);
            }
            return Ok(());
        };
        if let Some((snap, ended, intervals)) = start {
            // Back to the last good step: the run's start, and its good steps again (bitwise
            // the same: a restored run continues exactly, and steps do not depend on how a
            // run splits them).
            self.restore(snap)?;
            self.ended.truncate(ended);
            self.intervals.truncate(intervals);
            if done > 0 {
                steps(self, done, &mut 0)?;
            }
        }
        Err(e)
    }

    /// `run`'s steps, on the pool's threads; `done` counts those completed.
    fn run_steps(&mut self, nsteps: u64, done: &mut u64) -> Result<()> {
        if self.resplit {
            self.resplit = false;
            if !self.needs_setup {
                self.split_from_ref()?;
            }
        }
        if self.needs_setup {
            self.setup()?;
        }
        // Every step but the last runs the next one's drift in its force phase.
        let mut drifted = None;
        for k in 0..nsteps {
            let last = k + 1 == nsteps;
            if let Some(trial) = &self.trial {
                self.set_kernels(trial.next());
            }
            drifted = self.step_once(last, k > 0, !last, drifted)?;
            *done += 1;
        }
        Ok(())
    }

    /// Forces at the current state without advancing history (LAMMPS' setup).
    pub(super) fn setup(&mut self) -> Result<()> {
        self.rebuild(true, true)?;
        self.compute_forces(false, true, None)?;
        self.needs_setup = false;
        Ok(())
    }

    /// One step: drift, rebuild (with the exchange) or refresh the candidates, forces, kick.
    ///
    /// `keep` keeps each contact's force for the diagnostics (the last step of a `run`).
    /// `owed`: the previous step's closing half kick is still to be applied (it is fused
    /// into this step's drift); `defer`: leave this step's closing half kick to the next
    /// step (every step of a `run` but its last, so that between runs the state is whole):
    /// the force phase then runs the next step's drift, returned for it as `drifted`.
    fn step_once(
        &mut self,
        keep: bool,
        owed: bool,
        defer: bool,
        drifted: Option<NextDrift>,
    ) -> Result<Option<NextDrift>> {
        let t0 = Instant::now();
        // 1. Half kick and drift, unless the last force phase ran them block by block.
        let moved = self.drift(owed, drifted);
        if self.reflect_top && self.reflect_at_top() {
            // (A grain moved other than by its drift: new lists.)
            self.force_rebuild = true;
        }
        let t1 = Instant::now();
        // 2. The lists, where a grain may have moved too far for them.
        let built = self.refresh_lists(moved)?;
        let t2 = Instant::now();
        // 3. Forces (and inside a run the next step's drift, block by block).
        let next = defer.then(|| self.next_drift(self.trigger()));
        let drifted = self.compute_forces(true, keep, next)?;
        let t3 = Instant::now();
        self.exchange.add_cost((t3 - t2).as_secs_f64());
        // 4. Closing half kick (inside a run: left to the next step's drift).
        if !defer {
            integrate::final_integrate(&mut self.p, self.set.dt, self.kernels);
        }
        self.step += 1;
        self.time += self.set.dt;
        self.count_step([t0, t1, t2, t3, Instant::now()], built);
        Ok(drifted)
    }

    /// Step 1: the drift (or what the last force phase's drift saw), and what it means for
    /// the lists.
    fn drift(&mut self, owed: bool, drifted: Option<NextDrift>) -> Moved {
        let dt = self.set.dt;
        let trigger = self.trigger();
        let (drift, test_all, exempt) = match drifted {
            Some(d) => (d.report, d.test_all, d.exempt),
            None => {
                let nd = self.next_drift(trigger);
                let checks = nd.checks(&self.x_ref);
                let (p, uniform, k) = (&mut self.p, self.uniform, self.kernels);
                let drift = integrate::initial_integrate_step(p, dt, checks, owed, uniform, k);
                (drift, nd.test_all, None)
            }
        };
        self.n_passed += drift.crossings;
        // Unless a grain broke the speed limit, none has moved farther than the limit times
        // the time since the candidates were built.
        self.travel += self.vlim * dt;
        // The drift counted every grain above the limit; the exempt ones may be. (The
        // exempt grains' tests, run by the combines after their drift where they could be:
        // there their grains were in cache, here the other threads would wait.)
        let exempt = exempt.unwrap_or_else(|| self.exempt_tests(trigger));
        let fast = drift.fast > 0 && drift.fast > exempt.0;
        let far = if test_all {
            drift.moved
        } else if fast {
            self.any_moved(trigger)
        } else {
            exempt.1
        };
        Moved { far, fast }
    }

    /// The reflecting top (`set_reflect_top`) on the owned grains; whether one was reflected.
    fn reflect_at_top(&mut self) -> bool {
        let (sbox, p) = (&self.sbox, &mut self.p);
        let mut any = false;
        for g in p.owned() {
            any |= sbox.reflect_top(&mut p.x[g], &mut p.v[g]);
        }
        any
    }

    /// Step 2: a neighbor build where a grain or a moving wall moved half the skin (or the
    /// walls changed),
    /// else new contact candidates where one may have moved half their margin. Whether it
    /// was a neighbor build.
    fn refresh_lists(&mut self, moved: Moved) -> Result<bool> {
        // A wall that moved half the skin since the build may reach grains that are not
        // its candidates (a grain moves at most half the skin before a build too). The
        // walls' motion is a function of time: every process finds the same.
        let walls_far = !self.motions.is_empty()
            && crate::motion::max_shift_sq(
                &self.motions,
                self.wall_build_time,
                self.force_time(true),
            ) > self.trigger();
        // (Of a split box: whether an owned grain moved so far on some process; the ghosts'
        // drift here is not theirs, which their owners run.)
        let far = if self.exchange.is_split() {
            let mine =
                self.force_rebuild || walls_far || (moved.far && self.owned_moved(self.trigger()));
            self.exchange.any(mine)
        } else {
            self.force_rebuild || moved.far || walls_far
        };
        if far {
            self.rebuild(true, false)?;
            self.timings.builds += 1;
            return Ok(true);
        }
        self.exchange.update_ghosts(&mut self.p)?;
        // (0.49, not 0.5, for the rounding of the travel's sums.)
        if moved.fast || self.travel > 0.49 * self.margin() {
            self.rebuild_candidates();
            self.timings.candidate_builds += 1;
        }
        Ok(false)
    }

    /// A grain that moved farther than the root of this since the neighbor build (half the
    /// skin) calls for a rebuild.
    fn trigger(&self) -> f64 {
        0.25 * self.set.skin * self.set.skin
    }

    /// The step's times (`t`: its start, and the ends of its four parts), and the CPU
    /// path's trial (which leaves out the steps of a neighbor build: their force phase is
    /// a first pass over new lists).
    fn count_step(&mut self, t: [Instant; 5], built: bool) {
        let secs = |a: usize, b: usize| (t[b] - t[a]).as_secs_f64();
        let tm = &mut self.timings;
        tm.integrate += secs(0, 1) + secs(3, 4);
        tm.neighbor += secs(1, 2);
        tm.steps += 1;
        if let Some(trial) = &mut self.trial {
            if let Some((k, best)) = trial.record((!built).then(|| secs(2, 3))) {
                self.trial = None;
                self.timings.cpu_trial = best;
                self.set_kernels(k);
            }
        }
    }

    /// Run the CPU path `k` from now on.
    pub(super) fn set_kernels(&mut self, k: Kernels) {
        self.kernels = k;
        self.timings.cpu_path = k.path();
    }

    /// The checks of the next drift, as the state stands.
    ///
    /// Unless a grain breaks the speed limit in the drift, every grain but the exempt ones
    /// stays within `ref_gap + travel` of its place at the neighbor build. While that is
    /// well inside half the skin the drift need not read the reference positions: the
    /// exempt grains are tested after it (all grains, if one broke the limit).
    pub(super) fn next_drift(&self, trigger: f64) -> NextDrift {
        let bound = self.ref_gap + self.travel + self.vlim * self.set.dt;
        NextDrift {
            test_all: self.force_rebuild || bound.is_nan() || bound >= 0.49 * self.set.skin,
            trigger,
            vlim_sq: self.vlim * self.vlim,
            plane: self.flow_plane,
            report: DriftReport::default(),
            exempt: None,
        }
    }
}
