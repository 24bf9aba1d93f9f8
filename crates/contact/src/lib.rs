#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod config;
mod error;
mod geometry;
pub mod objective;
pub mod refine;

pub use config::{ContactConfig, Weights};
pub use error::{Error, Result};
pub use objective::{ContactObjective, Evaluation, Plan, TermCosts};
pub use refine::{RefineReport, refine};
