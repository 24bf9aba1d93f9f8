#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
#![forbid(unsafe_code)]

pub mod config;
pub mod error;
pub mod robot;
pub mod world;

pub use config::{
    ObjectConfig, ObjectShape, ProtocolConfig, Randomization, RobotConfig, SimConfig, SuccessRule,
    WorldConfig,
};
pub use error::{Error, Result};
pub use robot::RobotModel;
pub use world::{BodyId, ContactSummary, Gains, RobotId, RobotSetup, World};
