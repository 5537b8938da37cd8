//! A simulation split across MPI processes (`Simulation.split_across_processes`), with the
//! cargo feature `mpi` (rsmpi over the system's MPICH; `make setup` enables it where MPI is
//! installed). MPI is initialised once per process, at the first split, and finalised by
//! [`finalize`] (Python: `hopperflow._core.mpi_finalize`, registered with `atexit`) or
//! never; every split simulation talks over its own duplicate of MPI's world.
//! Without the feature, asking for a split is a clear error.

/// Why a split cannot be made (a message for Python's exception).
pub type Refusal = String;

#[cfg(feature = "mpi")]
mod imp {
    use super::Refusal;
    use dem::domain::mpi::{init, MpiComm, Universe};
    use dem::domain::slabs::{Comm, Slabs};
    use std::sync::Mutex;

    static WORLD: Mutex<Option<(Universe, MpiComm)>> = Mutex::new(None);
    static DONE: Mutex<bool> = Mutex::new(false);

    /// Split `sim` over MPI's world: (rank, size).
    pub fn split(sim: &mut dem::Simulation) -> Result<(usize, usize), Refusal> {
        let mut world = WORLD.lock().unwrap_or_else(|e| e.into_inner());
        if world.is_none() {
            if *DONE.lock().unwrap_or_else(|e| e.into_inner()) {
                return Err("MPI was finalised in this process (mpi_finalize)".into());
            }
            *world = Some(init().ok_or_else(|| {
                "MPI could not be initialised with MPI_THREAD_SERIALIZED (already \
                 initialised in this process, e.g. by another library, or not supported)"
                    .to_string()
            })?);
        }
        let (_, comm) = world.as_ref().expect("initialised above");
        let (rank, size) = (comm.rank(), comm.size());
        sim.set_exchange(Box::new(Slabs::new(comm.duplicate())));
        Ok((rank, size))
    }

    /// Finalise MPI (at the end of the program), if it was initialised.
    pub fn finalize() {
        let mut world = WORLD.lock().unwrap_or_else(|e| e.into_inner());
        if world.take().is_some() {
            *DONE.lock().unwrap_or_else(|e| e.into_inner()) = true;
        }
    }

    pub const BUILT: bool = true;
}

#[cfg(not(feature = "mpi"))]
mod imp {
    use super::Refusal;

    pub fn split(_sim: &mut dem::Simulation) -> Result<(usize, usize), Refusal> {
        Err(
            "this build has no MPI: build the extension with the cargo feature `mpi` \
             (`make setup` does where MPI is installed: Debian's libmpich-dev, mpich and \
             libclang-dev; or `maturin develop --release --features mpi`)"
                .into(),
        )
    }

    pub fn finalize() {}

    pub const BUILT: bool = false;
}

pub use imp::{finalize, split, BUILT};
