//! Integration tests of flowhoi-train: training steps on a small synthetic dataset, exact
//! resume, checkpoints that load for generation.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

mod common;
mod train;
