//! `flowhoi-suite` owns the workspace-level `examples/` and `tests/` of flowhoi.
//!
//! It is never published. Library users depend on the [`flowhoi`] facade or one of its crates.
#![forbid(unsafe_code)]

pub use flowhoi;
