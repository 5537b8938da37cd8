//! The per-step parallel phases' schedule: each thread a run of items, then the others'
//! left over; threads waiting spinning, between the phases too.
//!
//! [`run_in_turn`] runs a task on each item on the current rayon pool's threads. The items
//! but a shared tail are split into one run per thread, of equal weight; each thread takes
//! the items of its own run in order from the front, then the tail's, then the others' from
//! their backs, so threads that finish early take more; at the end the threads wait for
//! each other spinning. (The pair phase's tail is its small blocks: with them at the end of
//! the second thread's run, the first had to wait whenever the second, done, took its last
//! whole block; shared, the threads ended 20 us apart at the median, not 30-42, in traces
//! of 2000 steps.) With more threads than cores, rayon's own split instead (waiting threads would
//! hold cores others need).
//!
//! Inside [`with_crew`] (a `Simulation::run`'s steps), the pool's other threads do not go
//! back to the pool between sections: they wait for the next one spinning, helping with the
//! pool's other jobs meanwhile (see [`Crew`]).
//!
//! Why runs: a pair block is combined (and its grains drifted) by the job that completes
//! the last of what it waits for, its own or an earlier block's whose list reaches it
//! (usually the one before). Taking blocks in turn from one counter, the two threads had
//! neighbouring blocks, and about half the blocks were combined by the other thread, far
//! from the cache that held their grains: the drift took 1.7 times its one-thread time. In
//! runs, a thread's blocks follow each other, and only the first of a run and the stolen
//! ones are combined elsewhere.
//!
//! Why not a plain `par_iter`: rayon's split of an indexed iterator gave each thread a fixed
//! half of the items, whose costs differ (the pair blocks by up to a block's time), and a
//! thread that waited for the other at the join went to sleep within some 20 us, and waking
//! it takes longer than a short phase. Which
//! thread runs which item never changes results: each item writes only its own outputs.

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Spins of a waiting worker before it yields its CPU at each look (a spin is one `pause`,
/// some 40 ns on current x86 cores).
const SPINS_BEFORE_YIELD: u32 = 2000;

/// The CPUs this process may run on (looked up once).
fn cores() -> usize {
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |c| c.get()))
}

/// The lock of a slot shared by the workers. (A thread that panicked while holding one is
/// reported by rayon anyway; the slot's contents stay usable.)
pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Take the contents of a slot shared by the workers.
pub(crate) fn take<T>(m: &Mutex<Option<T>>) -> Option<T> {
    lock(m).take()
}

/// Adds one to its counter when dropped.
struct CountOnDrop<'a>(&'a AtomicUsize);

impl Drop for CountOnDrop<'_> {
    fn drop(&mut self) {
        self.0.fetch_add(1, Ordering::Release);
    }
}

/// A run of items, taken from the front by its own worker and from the back by the others
/// (both ends in one atomic word, so that an item is taken once).
struct Run(AtomicU64);

impl Run {
    fn new(front: usize, back: usize) -> Self {
        Self(AtomicU64::new(Self::pack(front, back)))
    }

    fn pack(front: usize, back: usize) -> u64 {
        (front as u64) << 32 | back as u64
    }

    /// The next item from the front (else the back), if any is left.
    fn take(&self, front: bool) -> Option<usize> {
        let mut cur = self.0.load(Ordering::Relaxed);
        loop {
            let (f, b) = ((cur >> 32) as usize, (cur & 0xFFFF_FFFF) as usize);
            if f >= b {
                return None;
            }
            let (next, k) = if front {
                (Self::pack(f + 1, b), f)
            } else {
                (Self::pack(f, b - 1), b - 1)
            };
            match self
                .0
                .compare_exchange_weak(cur, next, Ordering::Relaxed, Ordering::Relaxed)
            {
                Ok(_) => return Some(k),
                Err(now) => cur = now,
            }
        }
    }
}

/// `task(item)` for every item, on the current pool's threads (see the module
/// documentation); the results in item order. `weight(k)` is item k's share of the work
/// (the runs are of equal weight).
pub(crate) fn run_in_turn<I, T, F>(
    items: Vec<I>,
    weight: impl Fn(usize) -> usize,
    shared_tail: usize,
    task: F,
) -> Vec<T>
where
    I: Send,
    T: Send,
    F: Fn(I) -> T + Sync,
{
    use rayon::prelude::*;
    let n = items.len();
    let crew = CREW.with(Cell::get);
    let threads = if crew.is_null() {
        rayon::current_num_threads()
    } else {
        // SAFETY: a non-null `CREW` points at the crew of the `with_crew` call this thread
        // is inside (it is reset before that call's crew is dropped).
        unsafe { (*crew).helpers + 1 }
    };
    let workers = threads.clamp(1, n.max(1));
    if workers == 1 {
        return items.into_iter().map(task).collect();
    }
    // More threads than cores: threads waiting for each other would hold cores the others
    // need (3 threads on this project's 2 cores measured 10 % slower taking items from one
    // counter than with rayon's own split), so rayon schedules.
    if threads > cores() {
        return items.into_par_iter().map(&task).collect();
    }
    let items: Vec<Mutex<Option<I>>> = items.into_iter().map(|i| Mutex::new(Some(i))).collect();
    // (Mutexes, not `OnceLock`s: those would need the results to be `Sync`.)
    let done: Vec<Mutex<Option<T>>> = (0..n).map(|_| Mutex::new(None)).collect();
    assert!(n < u32::MAX as usize, "items fit a run's 32-bit ends");
    // Run w starts at the first item whose weight before it reaches w / workers of all but
    // the shared tail's; the tail is a run of its own, the last.
    let head = n - shared_tail.min(n);
    let mut cum = Vec::with_capacity(head + 1);
    cum.push(0usize);
    for k in 0..head {
        cum.push(cum[k] + weight(k));
    }
    let total = cum[head].max(1);
    let bound = |w: usize| cum.partition_point(|&c| c * workers < w * total).min(head);
    let runs: Vec<Run> = (0..workers)
        .map(|w| Run::new(bound(w), if w + 1 == workers { head } else { bound(w + 1) }))
        .chain(std::iter::once(Run::new(head, n)))
        .collect();
    let finished = AtomicUsize::new(0);
    // Worker w: its own run from the front, then the shared tail's, then the others' from
    // their ends. (Called again, or by a worker that came late, it finds nothing left and
    // returns.)
    let work = |w: usize| {
        if w >= workers {
            return;
        }
        let others = (1..workers).map(|d| (w + d) % workers);
        let mut order = [(w, true), (workers, true)]
            .into_iter()
            .chain(others.map(|o| (o, false)));
        let mut at = order.next();
        while let Some((r, front)) = at {
            let Some(k) = runs[r].take(front) else {
                at = order.next();
                continue;
            };
            // Counted on drop: an item whose task panics still counts as finished, so
            // the wait below ends (and the panic propagates).
            let _count = CountOnDrop(&finished);
            let item = take(&items[k]).expect("each item is taken once");
            let out = task(item);
            *lock(&done[k]) = Some(out);
        }
    };
    let all_done = || finished.load(Ordering::Acquire) >= n;
    if crew.is_null() {
        (0..workers).into_par_iter().with_max_len(1).for_each(|w| {
            work(w);
            wait_spinning(all_done);
        });
    } else {
        // SAFETY: as above.
        unsafe { (*crew).run(&work, all_done) };
    }
    done.into_iter()
        .map(|r| take(&r).expect("every item ran"))
        .collect()
}

/// Waits until `ready()`: spinning for some tens of microseconds (about the wake-up it
/// saves), then yielding the CPU at each look (another process may need the core).
fn wait_spinning(ready: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !ready() {
        if spins < SPINS_BEFORE_YIELD {
            spins += 1;
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

/// A parallel section's work, as the crew's helpers see it: `work(w)` is worker w's share.
struct Section<'a> {
    work: &'a (dyn Fn(usize) + Sync),
}

/// The helpers of a [`with_crew`] call: the pool's other threads, each held in a loop that
/// waits spinning for the next section of [`run_in_turn`] (and helps with the pool's
/// other jobs meanwhile), so that a section starts on every thread at once.
///
/// Why: between the steps' parallel sections the pool's idle threads went to sleep, and
/// the second thread started each step's pair phase 10 us late at the median, 26 us on
/// average (35-39 us at the median on a busier day of the VM, up to 1.5 ms), its wake-up;
/// held, it starts 0.6 us late at the median (traces of 2000 steps).
///
/// Why no deadlock: the helpers' jobs are the oldest of this thread's, and the pool's
/// threads steal the oldest first, so this thread never finds one of them left in its own
/// queue while it waits inside `f` for a stolen job of its own (it would run the helper's
/// loop, which ends only when `f` has); the helpers take the pool's jobs only once every
/// helper has started.
struct Crew {
    /// The number of helpers (the pool's threads but the one that runs the steps).
    helpers: usize,
    /// Twice the number of sections opened so far, plus one while a section is open.
    state: AtomicU64,
    /// The open section (valid while `state` is odd).
    section: AtomicPtr<Section<'static>>,
    /// Helpers between their look at an open section and the end of their share of it.
    inside: AtomicUsize,
    /// Helpers that have started (until all have, they leave the pool's jobs alone: one
    /// helper could otherwise run another's loop as a job, inside its own).
    started: AtomicUsize,
    /// Set when the steps are done: the helpers return.
    quit: AtomicBool,
}

/// How often a waiting helper looks for the pool's other jobs (in spins).
const SPINS_PER_LOOK_FOR_JOBS: u32 = 16;

impl Crew {
    /// Helper w's loop (see [`Crew`]).
    fn help(&self, w: usize) {
        self.started.fetch_add(1, Ordering::AcqRel);
        let mut seen = 0u64;
        let mut idle = 0u32;
        while !self.quit.load(Ordering::Acquire) {
            let s = self.state.load(Ordering::Acquire);
            if s & 1 == 1 && s != seen {
                seen = s;
                idle = 0;
                let _leave = CountDownOnDrop(&self.inside);
                self.inside.fetch_add(1, Ordering::SeqCst);
                // Still the section seen (else it closed meanwhile and its work is gone).
                if self.state.load(Ordering::SeqCst) == s {
                    let p = self.section.load(Ordering::Acquire);
                    // SAFETY: `p` is the open section's, set before `state` was made odd
                    // (release, read above with acquire); the section and its work live
                    // until `run` has closed it and seen `inside` back at zero, which
                    // cannot happen before this helper's count down (the count up came
                    // before the second look at `state`, both sequentially consistent, and
                    // `run` closes before it looks at `inside`).
                    unsafe { ((*p).work)(w) };
                }
                continue;
            }
            idle = idle.saturating_add(1);
            if idle.is_multiple_of(SPINS_PER_LOOK_FOR_JOBS)
                && self.started.load(Ordering::Acquire) == self.helpers
                && rayon::yield_now() == Some(rayon::Yield::Executed)
            {
                idle = 0;
                continue;
            }
            if idle < SPINS_BEFORE_YIELD {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }

    /// Runs `work` on this thread (as worker 0) and on the helpers, and returns once
    /// `done()` and no helper is inside it any more.
    fn run(&self, work: &(dyn Fn(usize) + Sync), done: impl Fn() -> bool) {
        let section = Section { work };
        // SAFETY (of the lifetime's erasure): the helpers use the pointer only while the
        // section is open, and it is closed below, and their uses waited for, before
        // `section` and `work` go out of scope.
        let p: *const Section<'_> = &section;
        self.section
            .store(p as *mut Section<'static>, Ordering::Release);
        let opened = self.state.load(Ordering::Relaxed) + 1;
        self.state.store(opened, Ordering::SeqCst);
        // Closed however this ends (a panicking work still waits for the helpers).
        struct Close<'c>(&'c Crew, u64);
        impl Drop for Close<'_> {
            fn drop(&mut self) {
                self.0.state.store(self.1 + 1, Ordering::SeqCst);
                wait_spinning(|| self.0.inside.load(Ordering::SeqCst) == 0);
            }
        }
        let _close = Close(self, opened);
        work(0);
        wait_spinning(done);
    }
}

/// Takes one off its counter when dropped.
struct CountDownOnDrop<'a>(&'a AtomicUsize);

impl Drop for CountDownOnDrop<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Release);
    }
}

thread_local! {
    /// The crew of the [`with_crew`] call this thread runs (null outside one).
    static CREW: Cell<*const Crew> = const { Cell::new(std::ptr::null()) };
}

/// Runs `f` on this thread with the current pool's other threads held as helpers for
/// every [`run_in_turn`] inside it (see [`Crew`]); with one thread, more threads than
/// cores, or inside another `with_crew`, just runs `f`.
pub(crate) fn with_crew<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let threads = rayon::current_num_threads();
    if threads < 2 || threads > cores() || !CREW.with(Cell::get).is_null() {
        return f();
    }
    let crew = Crew {
        helpers: threads - 1,
        state: AtomicU64::new(0),
        section: AtomicPtr::new(std::ptr::null_mut()),
        inside: AtomicUsize::new(0),
        started: AtomicUsize::new(0),
        quit: AtomicBool::new(false),
    };
    // The helpers are the scope's oldest jobs: the pool's other threads steal those first.
    rayon::scope(|s| {
        let crew = &crew;
        for w in 1..threads {
            s.spawn(move |_| crew.help(w));
        }
        // However `f` ends, the helpers are let go (else the scope would wait for them
        // forever) and this thread forgets the crew.
        struct Release<'c>(&'c Crew);
        impl Drop for Release<'_> {
            fn drop(&mut self) {
                self.0.quit.store(true, Ordering::Release);
                CREW.with(|c| c.set(std::ptr::null()));
            }
        }
        let _release = Release(crew);
        CREW.with(|c| c.set(crew));
        f()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_runs_once_and_results_keep_item_order() {
        // (Up to the cores, runs of items; beyond, rayon's split: both paths.)
        for (threads, tail) in [(2, 0), (2, 10), (2, 100), (2, 200), (cores() + 1, 0)] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let ran = AtomicUsize::new(0);
            let out = pool.install(|| {
                run_in_turn(
                    (0..100u64).collect(),
                    |k| k % 7,
                    tail,
                    |i| {
                        ran.fetch_add(1, Ordering::Relaxed);
                        i * i
                    },
                )
            });
            assert_eq!(ran.load(Ordering::Relaxed), 100);
            assert_eq!(out, (0..100u64).map(|i| i * i).collect::<Vec<_>>());
            let none: Vec<u8> = pool.install(|| run_in_turn(Vec::<u8>::new(), |_| 1, tail, |i| i));
            assert!(none.is_empty());
        }
    }

    #[test]
    fn a_panicking_item_propagates_instead_of_hanging() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                run_in_turn(
                    (0..20).collect(),
                    |_| 1,
                    3,
                    |i: i32| {
                        if i == 7 {
                            panic!("item 7");
                        }
                        std::thread::sleep(std::time::Duration::from_millis(1));
                        i
                    },
                )
            })
        }));
        assert!(r.is_err());
    }

    /// The thread that ran each of `n` slow items (1 ms each), in a crew on 2 threads.
    fn crew_runners(pool: &rayon::ThreadPool, n: usize) -> Vec<std::thread::ThreadId> {
        pool.install(|| {
            with_crew(|| {
                run_in_turn(
                    (0..n).collect(),
                    |_| 1,
                    3,
                    |_| {
                        std::thread::sleep(std::time::Duration::from_millis(1));
                        std::thread::current().id()
                    },
                )
            })
        })
    }

    #[test]
    fn a_crew_runs_sections_on_both_threads_and_the_pools_other_jobs_meanwhile() {
        use rayon::prelude::*;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        // Sections with the pool's own parallel jobs between them (the helper, held in
        // its loop, must still take part in those, or they would run on one thread).
        let (sums, outs) = pool.install(|| {
            with_crew(|| {
                let mut sums = Vec::new();
                let mut outs = Vec::new();
                for round in 0..50u64 {
                    outs.push(run_in_turn(
                        (0..(round % 9) as usize).collect(),
                        |k| k + 1,
                        (round % 4) as usize,
                        |i| i * 3,
                    ));
                    sums.push(
                        (0..10_000u64)
                            .into_par_iter()
                            .map(|x| x ^ round)
                            .sum::<u64>(),
                    );
                }
                (sums, outs)
            })
        });
        for (round, (sum, out)) in sums.iter().zip(&outs).enumerate() {
            let round = round as u64;
            assert_eq!(*sum, (0..10_000u64).map(|x| x ^ round).sum::<u64>());
            assert_eq!(
                *out,
                (0..(round % 9) as usize).map(|i| i * 3).collect::<Vec<_>>()
            );
        }
        // Both threads take part (a crew is made only up to the cores).
        if cores() >= 2 {
            let ids = crew_runners(&pool, 40);
            assert!(
                ids.iter().any(|&t| t != ids[0]),
                "one thread ran every item"
            );
        }
        // Nested, the inner call just runs.
        let n =
            pool.install(|| with_crew(|| with_crew(|| run_in_turn(vec![1, 2], |_| 1, 0, |i| i))));
        assert_eq!(n, vec![1, 2]);
    }

    #[test]
    fn a_panicking_item_in_a_crew_propagates_instead_of_hanging() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        // Item 3 is early in the first run, item 17 late in the second: one of them is
        // likely each thread's.
        for bad in [3, 17] {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.install(|| {
                    with_crew(|| {
                        run_in_turn(
                            (0..20).collect(),
                            |_| 1,
                            3,
                            |i: i32| {
                                if i == bad {
                                    panic!("item {bad}");
                                }
                                std::thread::sleep(std::time::Duration::from_millis(1));
                                i
                            },
                        )
                    })
                })
            }));
            assert!(r.is_err());
        }
        // The pool is still usable.
        assert_eq!(crew_runners(&pool, 4).len(), 4);
    }
}
