//! The slabs' collectives over MPI (rsmpi over the system's MPI library; the `mpi` feature).
//!
//! MPI is initialised by the program ([`init`]) with `MPI_THREAD_SERIALIZED`: the engine
//! calls these collectives from the thread that runs the steps (one of its pool's), never
//! from two threads at once.

use super::slabs::Comm;
use mpi::collective::SystemOperation;
use mpi::datatype::{Partition, PartitionMut};
pub use mpi::environment::Universe;
use mpi::topology::{Color, SimpleCommunicator};
use mpi::traits::*;
use mpi::Threading;
use std::mem::ManuallyDrop;

/// MPI's world communicator (or one made from it), as the slabs' [`Comm`].
///
/// Never freed when dropped (`MPI_Comm_free`): `MPI_Finalize` frees a program's few
/// communicators, and a simulation dropped after it (a Python object collected at exit)
/// must not call MPI.
pub struct MpiComm {
    world: ManuallyDrop<SimpleCommunicator>,
}

impl std::fmt::Debug for MpiComm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "MpiComm(rank {} of {})",
            self.world.rank(),
            self.world.size()
        )
    }
}

/// Initialise MPI (serialized threading) and give its world: `None` if MPI was already
/// initialised or cannot run with calls from the step's thread. Keep the `Universe` until
/// the end: dropping it finalises MPI.
pub fn init() -> Option<(Universe, MpiComm)> {
    let (universe, level) = mpi::initialize_with_threading(Threading::Serialized)?;
    if level < Threading::Serialized {
        return None;
    }
    let world = universe.world();
    Some((universe, MpiComm::of(world)))
}

impl MpiComm {
    fn of(world: SimpleCommunicator) -> Self {
        MpiComm {
            world: ManuallyDrop::new(world),
        }
    }

    pub fn world(&self) -> &SimpleCommunicator {
        &self.world
    }

    /// The same processes in a communicator of their own (`MPI_Comm_dup`), e.g. one per
    /// split simulation of a program. Collective.
    pub fn duplicate(&self) -> MpiComm {
        MpiComm::of(self.world.duplicate())
    }

    /// The first `n` processes as a communicator of their own, on them (`None` on the
    /// others): e.g. to resume on fewer processes. Collective: every process must call it.
    pub fn first(&self, n: usize) -> Option<MpiComm> {
        let color = if (self.world.rank() as usize) < n {
            Color::with_value(0)
        } else {
            Color::undefined()
        };
        self.world.split_by_color(color).map(MpiComm::of)
    }
}

fn displs(counts: &[i32]) -> Vec<i32> {
    counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect()
}

fn count(n: usize) -> i32 {
    i32::try_from(n).expect("an MPI message of more than 2^31 words")
}

impl Comm for MpiComm {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    fn size(&self) -> usize {
        self.world.size() as usize
    }

    fn all_to_all(&self, send: &[Vec<u64>]) -> Vec<Vec<u64>> {
        let scounts: Vec<i32> = send.iter().map(|v| count(v.len())).collect();
        let mut rcounts = vec![0i32; send.len()];
        self.world.all_to_all_into(&scounts[..], &mut rcounts[..]);
        self.all_to_all_counted(send, &scounts, &rcounts)
    }

    fn all_to_all_known(&self, send: &[Vec<u64>], recv_counts: &[usize]) -> Vec<Vec<u64>> {
        let scounts: Vec<i32> = send.iter().map(|v| count(v.len())).collect();
        let rcounts: Vec<i32> = recv_counts.iter().map(|&c| count(c)).collect();
        self.all_to_all_counted(send, &scounts, &rcounts)
    }
    fn sum(&self, x: &mut [u64]) {
        let mine = x.to_vec();
        self.world
            .all_reduce_into(&mine[..], x, SystemOperation::sum());
    }

    fn max(&self, x: f64) -> f64 {
        let mut y = 0.0f64;
        self.world
            .all_reduce_into(&x, &mut y, SystemOperation::max());
        y
    }

    fn any(&self, b: bool) -> bool {
        let mut y = 0u8;
        self.world
            .all_reduce_into(&(b as u8), &mut y, SystemOperation::max());
        y != 0
    }

    fn all_gather(&self, words: &[u64]) -> Vec<u64> {
        let mut counts = vec![0i32; self.size()];
        self.world
            .all_gather_into(&count(words.len()), &mut counts[..]);
        let d = displs(&counts);
        let total: usize = counts.iter().map(|&c| c as usize).sum();
        let mut out = vec![0u64; total];
        {
            let mut rp = PartitionMut::new(&mut out[..], &counts[..], &d[..]);
            self.world.all_gather_varcount_into(words, &mut rp);
        }
        out
    }

    fn gather(&self, words: &[u64]) -> Option<Vec<u64>> {
        let root = self.world.process_at_rank(0);
        let c = count(words.len());
        if self.world.rank() == 0 {
            let mut counts = vec![0i32; self.size()];
            root.gather_into_root(&c, &mut counts[..]);
            let d = displs(&counts);
            let total: usize = counts.iter().map(|&c| c as usize).sum();
            let mut out = vec![0u64; total];
            {
                let mut rp = PartitionMut::new(&mut out[..], &counts[..], &d[..]);
                root.gather_varcount_into_root(words, &mut rp);
            }
            Some(out)
        } else {
            root.gather_into(&c);
            root.gather_varcount_into(words);
            None
        }
    }
}

impl MpiComm {
    fn all_to_all_counted(
        &self,
        send: &[Vec<u64>],
        scounts: &[i32],
        rcounts: &[i32],
    ) -> Vec<Vec<u64>> {
        let sbuf: Vec<u64> = send.concat();
        let total: usize = rcounts.iter().map(|&c| c as usize).sum();
        let mut rbuf = vec![0u64; total];
        let (sd, rd) = (displs(scounts), displs(rcounts));
        {
            let sp = Partition::new(&sbuf[..], scounts, &sd[..]);
            let mut rp = PartitionMut::new(&mut rbuf[..], rcounts, &rd[..]);
            self.world.all_to_all_varcount_into(&sp, &mut rp);
        }
        let mut out = Vec::with_capacity(send.len());
        let mut at = 0;
        for &c in rcounts {
            out.push(rbuf[at..at + c as usize].to_vec());
            at += c as usize;
        }
        out
    }
}
