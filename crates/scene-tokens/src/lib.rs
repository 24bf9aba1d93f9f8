#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

mod error;
pub mod features;
pub mod fourier;
pub mod fps;
pub mod input;
pub mod occupancy;
pub mod ply;

pub use error::{Error, Result};
