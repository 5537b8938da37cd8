//! A grain array that the force phase reads everywhere and writes block by block.
//!
//! Each block's combine ends with the next step's drift of the block's grains (see
//! `simulation::forces::combine_block`): their positions, velocities and spins change while other
//! blocks' jobs still run. A shared slice (`&[V3]`) of the whole array held by those jobs
//! would assert that no part of it changes while it lives, so the jobs hold this instead:
//! a pointer and a length, read element by element (or by the vector gathers, through the
//! pointer). Which elements a job reads and when a block is written is the schedule's to
//! guarantee (see [`Shared::block_mut`]).

use std::marker::PhantomData;

#[derive(Debug)]
pub(crate) struct Shared<'a, T> {
    ptr: *mut T,
    len: usize,
    /// Made from the array's exclusive borrow (writes allowed) or a shared one (reads only).
    writable: bool,
    _life: PhantomData<&'a [T]>,
}

impl<T> Clone for Shared<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Shared<'_, T> {}

// SAFETY: a `Shared` only reads and writes `T`s (which are `Send + Sync`) through its
// pointer, and `block_mut`'s contract rules out a write concurrent with any other access
// of the same elements.
unsafe impl<T: Send + Sync> Send for Shared<'_, T> {}
// SAFETY: as above.
unsafe impl<T: Send + Sync> Sync for Shared<'_, T> {}

impl<'a, T: Copy> Shared<'a, T> {
    /// Reads only (no block of it will be written).
    #[cfg(test)]
    pub(crate) fn from_ref(s: &'a [T]) -> Self {
        Self {
            ptr: s.as_ptr() as *mut T,
            len: s.len(),
            writable: false,
            _life: PhantomData,
        }
    }

    /// Reads, and writes by [`Shared::block_mut`]; the array is borrowed for `'a`.
    ///
    /// # Safety
    /// While any copy of the result lives, no element may be read ([`Shared::get`], or
    /// through [`Shared::as_ptr`]) while [`Shared::block_mut`]'s slice that holds it lives:
    /// the caller's schedule must order every read of a block's elements before the write
    /// of that block (the force phase: see `simulation::Schedule`).
    pub(crate) unsafe fn from_mut(s: &'a mut [T]) -> Self {
        Self {
            ptr: s.as_mut_ptr(),
            len: s.len(),
            writable: true,
            _life: PhantomData,
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    pub(crate) fn as_ptr(&self) -> *const T {
        self.ptr
    }

    /// Element `k` (panics beyond the end, as a slice would).
    #[inline(always)]
    pub(crate) fn get(&self, k: usize) -> T {
        assert!(k < self.len, "index {k} beyond {} grains", self.len);
        // SAFETY: in bounds (checked above); the pointer is valid for `'a` (made from a
        // borrow of the array for `'a`). No write of element k runs at the same time: a
        // writable `Shared` is made only under `from_mut`'s contract (the schedule writes
        // a block only once no job that reads it is left).
        unsafe { self.ptr.add(k).read() }
    }

    /// Elements `g0..g1` for writing.
    ///
    /// # Safety
    /// `self` was made by [`Shared::from_mut`], and for as long as the returned slice
    /// lives no other access (read or write, through any copy of `self`) of elements
    /// `g0..g1` happens: the combine of a block calls this for the block's grains once
    /// every job that reads them has finished (the block's own job and the jobs of the
    /// blocks whose lists reach it, counted down in `Schedule::remaining` with
    /// acquire-release ordering), and a block is combined once.
    pub(crate) unsafe fn block_mut(&self, g0: usize, g1: usize) -> &'a mut [T] {
        assert!(
            self.writable && g0 <= g1 && g1 <= self.len,
            "a writable range within the array"
        );
        // SAFETY: in bounds (checked above) of an array exclusively borrowed for `'a`; no
        // other access of these elements while the slice lives (the caller's contract).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(g0), g1 - g0) }
    }
}
