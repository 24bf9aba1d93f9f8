#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod decode;
mod error;
pub mod glb;
pub mod npz;
pub mod plot;
pub mod rigid;
pub mod sheet;
mod write;

pub use error::{Error, Result};
pub use write::{Outputs, write_all};
