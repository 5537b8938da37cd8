//! The message times of a split step, measured with the engine's own collectives
//! (`domain::mpi::MpiComm`, `--features mpi`): the ghost all-to-all (9 words a ghost: position,
//! velocity, spin) for a range of ghost counts, sent to the neighbouring slabs below and above,
//! the contact records' all-gather of a neighbor build, and the one-word all-reduce of each
//! step (whether to rebuild). Usage:
//! `mpirun -np N target/release/examples/mpi_messages [REPEATS]`; process 0 prints a line per
//! ghost count with the median time of a call over REPEATS calls (after as many warm-up calls).

use dem::domain::mpi::init;
use dem::domain::slabs::Comm;
use std::time::Instant;

/// Words per ghost in the per-step exchange (as `domain::slabs` sends them).
const GHOST_WORDS: usize = 9;

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let repeats: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("REPEATS: a count of calls"))
        .unwrap_or(2000);
    let Some((_universe, comm)) = init() else {
        eprintln!("mpi_messages: MPI could not be initialised with serialized threading");
        std::process::exit(2);
    };
    let (rank, size) = (comm.rank(), comm.size());
    if rank == 0 {
        println!("processes {size}, {repeats} calls a size (median of a call, seconds)");
    }
    // The slabs' neighbours: the one below and the one above (periodic in z).
    let below = (rank + size - 1) % size;
    let above = (rank + 1) % size;
    for ghosts in [100usize, 420, 840, 1700, 3600, 7200, 14400] {
        let per = ghosts / 2 * GHOST_WORDS;
        let mut send = vec![Vec::new(); size];
        if size > 1 {
            send[below].extend((0..per as u64).map(|w| w ^ rank as u64));
            send[above].extend((0..per as u64).map(|w| w.rotate_left(7)));
        }
        let mut times = Vec::with_capacity(repeats);
        let mut got_words = 0;
        for k in 0..2 * repeats {
            let t0 = Instant::now();
            let got = comm.all_to_all(&send);
            let dt = t0.elapsed().as_secs_f64();
            got_words = got.iter().map(Vec::len).sum::<usize>();
            if k >= repeats {
                times.push(dt);
            }
        }
        // The slowest process's median is the step's.
        let mine = median(times);
        let slowest = comm.max(mine);
        if rank == 0 {
            println!(
                "ghost all-to-all: {ghosts:6} ghosts a process ({:8} B received) {slowest:.3e}",
                got_words * 8
            );
        }
    }
    // The contact records' all-gather of a neighbor build: every process's records to every
    // process (11 words a pair record), for a range of contacts in all.
    for contacts in [12_000usize, 120_000, 480_000] {
        let mine: Vec<u64> = (0..(contacts / size * 11) as u64).collect();
        let reps = (repeats / 20).max(5);
        let mut times = Vec::with_capacity(reps);
        for k in 0..2 * reps {
            let t0 = Instant::now();
            let all = comm.all_gather(&mine);
            let dt = t0.elapsed().as_secs_f64();
            assert_eq!(all.len(), mine.len() * size);
            if k >= reps {
                times.push(dt);
            }
        }
        let slowest = comm.max(median(times));
        if rank == 0 {
            println!(
                "records all-gather: {contacts:7} contacts ({:9} B gathered) {slowest:.3e}",
                contacts / size * size * 11 * 8
            );
        }
    }
    let mut times = Vec::with_capacity(repeats);
    for k in 0..2 * repeats {
        let t0 = Instant::now();
        let _ = comm.any(k % 7 == 0 && rank == 0);
        if k >= repeats {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    let slowest = comm.max(median(times));
    if rank == 0 {
        println!("rebuild all-reduce (one word): {slowest:.3e}");
    }
}
