//! The per-step parallel phases' schedule: each thread a run of items, then the others'
//! left over; threads waiting spinning.
//!
//! [`run_in_turn`] runs a task on each item on the current rayon pool's threads. The items
//! are split into one run per thread, of equal weight; each thread takes the items of its
//! own run in order from the front and, when it is done, the others' from their backs, so
//! threads that finish early take more; at the end the threads wait for each other
//! spinning. With more threads than cores, rayon's own split instead (waiting threads would
//! hold cores others need).
//!
//! Why runs: a pair block is combined (and its grains drifted) by the job that completes
//! the last of what it waits for, its own or an earlier block's whose list reaches it
//! (usually the one before). Taking blocks in turn from one counter, the two threads had
//! neighbouring blocks, and about half the blocks were combined by the other thread, far
//! from the cache that held their grains: the drift took 1.7 times its one-thread time. In
//! runs, a thread's blocks follow each other, and only the first of a run and the stolen
//! ones are combined elsewhere (0.11 -> 0.06 ms a step for the drift on 2 threads, the
//! step 1.24 -> 1.15 ms).
//!
//! Why not a plain `par_iter`: rayon's split of an indexed iterator gave each thread a fixed
//! half of the items, whose costs differ (the pair blocks by up to a block's time), and a
//! thread that waited for the other at the join went to sleep within some 20 us; waking it
//! took 45-80 us on this project's VM (measured in traces of both phases of the step). Which
//! thread runs which item never changes results: each item writes only its own outputs.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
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
    task: F,
) -> Vec<T>
where
    I: Send,
    T: Send,
    F: Fn(I) -> T + Sync,
{
    use rayon::prelude::*;
    let n = items.len();
    let workers = rayon::current_num_threads().clamp(1, n.max(1));
    if workers == 1 {
        return items.into_iter().map(task).collect();
    }
    // More threads than cores: threads waiting for each other would hold cores the others
    // need (3 threads on this project's 2 cores measured 10 % slower taking items from one
    // counter than with rayon's own split), so rayon schedules.
    if rayon::current_num_threads() > cores() {
        return items.into_par_iter().map(&task).collect();
    }
    let items: Vec<Mutex<Option<I>>> = items.into_iter().map(|i| Mutex::new(Some(i))).collect();
    // (Mutexes, not `OnceLock`s: those would need the results to be `Sync`.)
    let done: Vec<Mutex<Option<T>>> = (0..n).map(|_| Mutex::new(None)).collect();
    assert!(n < u32::MAX as usize, "items fit a run's 32-bit ends");
    // Run w starts at the first item whose weight before it reaches w / workers of all.
    let mut cum = Vec::with_capacity(n + 1);
    cum.push(0usize);
    for k in 0..n {
        cum.push(cum[k] + weight(k));
    }
    let total = cum[n].max(1);
    let bound = |w: usize| cum.partition_point(|&c| c * workers < w * total).min(n);
    let runs: Vec<Run> = (0..workers)
        .map(|w| Run::new(bound(w), if w + 1 == workers { n } else { bound(w + 1) }))
        .collect();
    let finished = AtomicUsize::new(0);
    (0..workers).into_par_iter().with_max_len(1).for_each(|w| {
        // Its own run from the front, then the others' from their ends.
        let others = (1..workers).map(|d| (w + d) % workers);
        let mut order = std::iter::once((w, true)).chain(others.map(|o| (o, false)));
        let mut at = order.next();
        while let Some((r, front)) = at {
            let Some(k) = runs[r].take(front) else {
                at = order.next();
                continue;
            };
            // Counted on drop: an item whose task panics still counts as finished, so
            // the other workers' wait below ends (and the panic propagates).
            let _count = CountOnDrop(&finished);
            let item = take(&items[k]).expect("each item is taken once");
            let out = task(item);
            *lock(&done[k]) = Some(out);
        }
        // Spinning, for some tens of microseconds (about the wake-up it saves), then
        // yielding the CPU at each look (another process may need the core).
        let mut spins = 0u32;
        while finished.load(Ordering::Acquire) < n {
            if spins < SPINS_BEFORE_YIELD {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    });
    done.into_iter()
        .map(|r| take(&r).expect("every item ran"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_runs_once_and_results_keep_item_order() {
        // (Up to the cores, runs of items; beyond, rayon's split: both paths.)
        for threads in [2, cores() + 1] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let ran = AtomicUsize::new(0);
            let out = pool.install(|| {
                run_in_turn(
                    (0..100u64).collect(),
                    |k| k % 7,
                    |i| {
                        ran.fetch_add(1, Ordering::Relaxed);
                        i * i
                    },
                )
            });
            assert_eq!(ran.load(Ordering::Relaxed), 100);
            assert_eq!(out, (0..100u64).map(|i| i * i).collect::<Vec<_>>());
            let none: Vec<u8> = pool.install(|| run_in_turn(Vec::<u8>::new(), |_| 1, |i| i));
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
}
