#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod embedded;
mod error;
pub mod frame;
pub mod hands;
pub mod jacobian;
pub mod joints;
pub mod lbs;
pub mod load;
pub mod model;
pub mod pickle;
pub mod smplx;

pub use error::{Error, Result};
pub use hands::{HandModels, HandModelsRecord};
pub use lbs::{HandOutput, HandParams, HandPose};
pub use model::{HandModel, HandModelParts};
