#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod classifier;
pub mod diffh2o;
pub mod diversity;
mod error;
pub mod evaluate;
pub mod feasibility;
pub mod grasp;
pub mod kinematics;
pub mod physical;
mod raycast;
pub mod report;

pub use error::{Error, Result};
