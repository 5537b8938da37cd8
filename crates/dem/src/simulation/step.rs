//! The plan of one step: drift, rebuild (and exchange), forces, kick.

use super::*;

impl Simulation {
    /// Advance `nsteps` timesteps.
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
        // The pool's other threads wait for each step's parallel sections spinning (see
        // `team::with_crew`).
        pool.install(|| crate::parallel::team::with_crew(|| self.run_steps(nsteps)))
    }

    /// `run`'s steps, on the pool's threads.
    fn run_steps(&mut self, nsteps: u64) -> Result<()> {
        if self.needs_setup {
            self.setup()?;
        }
        // Every step but the last runs the next one's drift in its force phase.
        let mut drifted = None;
        for k in 0..nsteps {
            let last = k + 1 == nsteps;
            // A failed step returns before its closing kick: the state on error is
            // mid-step (as documented), some blocks' grains drifted a step further.
            drifted = self.step_once(last, k > 0, !last, drifted)?;
        }
        Ok(())
    }

    /// Forces at the current state without advancing history (LAMMPS' setup).
    fn setup(&mut self) -> Result<()> {
        self.rebuild(true, true)?;
        self.compute_forces(false, true, None)?;
        self.needs_setup = false;
        Ok(())
    }

    /// One step; `keep` keeps each contact's force for the diagnostics (the last step of a
    /// `run`).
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
        let dt = self.set.dt;
        let t0 = std::time::Instant::now();
        let trigger = 0.25 * self.set.skin * self.set.skin;
        let (drift, test_all, exempt) = match drifted {
            Some(d) => (d.report, d.test_all, d.exempt),
            None => {
                let nd = self.next_drift(trigger);
                let checks = nd.checks(&self.x_ref);
                let drift =
                    integrate::initial_integrate_step(&mut self.p, dt, checks, owed, self.uniform);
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
        let moved = if test_all {
            drift.moved
        } else if fast {
            self.any_moved(trigger)
        } else {
            exempt.1
        };
        let rebuild = self.force_rebuild || moved;
        let t1 = std::time::Instant::now();
        if rebuild {
            self.rebuild(true, false)?;
            self.timings.builds += 1;
        } else if fast || self.travel > 0.49 * self.margin() {
            // (0.49, not 0.5, for the rounding of the sums above.)
            self.rebuild_candidates();
            self.timings.candidate_builds += 1;
        }
        let t2 = std::time::Instant::now();
        let next = defer.then(|| self.next_drift(trigger));
        let drifted = self.compute_forces(true, keep, next)?;
        let t3 = std::time::Instant::now();
        if !defer {
            integrate::final_integrate(&mut self.p, dt);
        }
        self.step += 1;
        self.time += dt;
        let t4 = std::time::Instant::now();
        let tm = &mut self.timings;
        tm.integrate += (t1 - t0).as_secs_f64() + (t4 - t3).as_secs_f64();
        tm.neighbor += (t2 - t1).as_secs_f64();
        tm.steps += 1;
        Ok(drifted)
    }

    /// The checks of the next drift, as the state stands.
    ///
    /// Unless a grain breaks the speed limit in the drift, every grain but the exempt ones
    /// stays within `ref_gap + travel` of its place at the neighbor build. While that is
    /// well inside half the skin the drift need not read the reference positions: the
    /// exempt grains are tested after it (all grains, if one broke the limit).
    fn next_drift(&self, trigger: f64) -> NextDrift {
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
