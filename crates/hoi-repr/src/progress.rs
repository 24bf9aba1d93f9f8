//! Progress reports from long jobs (synthesis, preprocessing, evaluation, generation), for a
//! caller to show as it likes: the `flowhoi` CLI draws a bar on a terminal and nothing
//! otherwise.
//!
//! A job calls [`Progress::update`] with its current stage, the items done and the items in
//! that stage, from whichever worker thread finished one; reports of one stage may arrive out
//! of order across threads (a display keeps the largest `done`).
//!
//! # Example
//! ```
//! use flowhoi_hoi_repr::progress::{Progress, Ticker};
//! use std::sync::Mutex;
//! let seen = Mutex::new(Vec::new());
//! let report = |stage: &str, done: usize, total: usize| {
//!     seen.lock().unwrap().push(format!("{stage} {done}/{total}"));
//! };
//! let t = Ticker::new(&report, "sequences", 2);
//! t.tick();
//! t.tick();
//! assert_eq!(*seen.lock().unwrap(), ["sequences 0/2", "sequences 1/2", "sequences 2/2"]);
//! ```
use std::sync::atomic::{AtomicUsize, Ordering};

/// Receives progress reports; implemented for every `Fn(&str, usize, usize) + Sync`.
pub trait Progress: Sync {
    /// `done` of the `total` items of `stage` are finished.
    fn update(&self, stage: &str, done: usize, total: usize);
}

impl<F: Fn(&str, usize, usize) + Sync> Progress for F {
    fn update(&self, stage: &str, done: usize, total: usize) {
        self(stage, done, total);
    }
}

/// Discards every report.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn update(&self, _: &str, _: usize, _: usize) {}
}

/// Counts the items of one stage across threads and reports each one done.
pub struct Ticker<'a> {
    progress: &'a dyn Progress,
    stage: &'a str,
    total: usize,
    done: AtomicUsize,
}

impl std::fmt::Debug for Ticker<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ticker")
            .field("stage", &self.stage)
            .field("total", &self.total)
            .field("done", &self.done.load(Ordering::Relaxed))
            .finish()
    }
}

impl<'a> Ticker<'a> {
    /// Starts `stage` with `total` items (reported as 0 done).
    pub fn new(progress: &'a dyn Progress, stage: &'a str, total: usize) -> Self {
        progress.update(stage, 0, total);
        Ticker {
            progress,
            stage,
            total,
            done: AtomicUsize::new(0),
        }
    }

    /// One more item done.
    pub fn tick(&self) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        self.progress
            .update(self.stage, done.min(self.total), self.total);
    }
}
