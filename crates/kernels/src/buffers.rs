//! Buffers shared between the tasks of a kernel, and per-thread scratch kept between calls.

/// An output buffer shared by the tasks that write its disjoint parts (the matmul's row
/// blocks × panel runs, `per_head`'s head columns, `GatedResidual`'s residual stream).
#[derive(Debug)]
pub(crate) struct SharedOut(pub(crate) *mut f32);

// SAFETY: tasks write disjoint parts of the buffer (see each user), and the buffer outlives
// them (rayon's `for_each` returns after every task has finished; `GatedResidual` borrows its
// buffer for its own lifetime).
unsafe impl Sync for SharedOut {}

/// Sets `out`'s length to `len`, keeping its allocation; the contents are the caller's to
/// overwrite (growth is zero-filled, a shrink only truncates).
pub(crate) fn fit(out: &mut Vec<f32>, len: usize) {
    if out.len() > len {
        out.truncate(len);
    } else {
        out.resize(len, 0.0);
    }
}

/// Runs `f` on this thread's buffer `key`, kept between calls, or on a fresh one if the
/// buffer is in use (a nested call: a rayon task started on this thread while it is borrowed).
pub(crate) fn with_scratch<T: Default + 'static, R>(
    key: &'static std::thread::LocalKey<std::cell::RefCell<T>>,
    f: impl FnOnce(&mut T) -> R,
) -> R {
    key.with(|cell| match cell.try_borrow_mut() {
        Ok(mut t) => f(&mut t),
        Err(_) => f(&mut T::default()),
    })
}

thread_local! {
    /// The prepared rows of one tile ([`PackedMatrix::matmul_fused`]), per thread.
    pub(crate) static PREPARE_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    /// Row tiles of [`PackedMatrix::matmul`], per calling thread.
    pub(crate) static TILE_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}
