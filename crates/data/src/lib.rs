#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod align;
pub mod dataset;
mod error;
pub mod grab;
pub mod mirror;
pub mod npz;
pub mod preprocess;
pub mod shard;
pub mod synth;
pub mod transition;

pub use error::{Error, Result};
