#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod allegro;
pub mod arm;
pub mod banded;
pub mod error;
pub mod hand;
pub mod lm;
pub mod output;
pub mod so3;
pub mod synthetic;
pub mod tree;

pub use error::{Error, Result};
pub use hand::{HandRetargeter, HandTargets, RetargetConfig, Retargeted, RobotHand};
pub use tree::KinematicTree;
