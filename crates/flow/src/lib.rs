#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod card;
pub mod dit;
mod error;
pub mod path;
pub mod pipeline;
pub mod sampler;
pub mod text;
pub mod weights;

/// The host-CPU kernels (`flowhoi-kernels`), where the burn models' CPU paths run.
pub use flowhoi_kernels as kernels;

pub use error::{Error, Result};
