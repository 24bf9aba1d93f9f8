#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod bps;
pub mod canonical;
mod error;
pub mod layout;
pub mod math;
pub mod mesh;
pub mod normalize;
pub mod npy;
pub mod numpy_rng;
pub mod object_pose;
pub mod progress;
pub mod rotation;
pub mod sdf;
mod sequence;
pub mod signal;
pub mod staging;

pub use error::{Error, Result};
pub use layout::{Field, FrameLayout, Hand};
pub use math::Real;
pub use sequence::{FrameView, FrameViewMut, HandView, HoiSequence};
