#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
#![forbid(unsafe_code)]

pub mod config;
pub mod error;
pub mod grasp;
pub mod output;
pub mod prepare;
pub mod protocol;
pub mod robot;
pub mod sequence;
pub mod trial;
pub mod world;

pub use config::{
    ObjectConfig, ObjectShape, ProtocolConfig, Randomization, RobotConfig, SimConfig, SuccessRule,
    WorldConfig,
};
pub use error::{Error, Result};
pub use grasp::{GraspRefinement, GraspReport, refine_grasp};
pub use protocol::{SequenceResult, Summary, simulate, simulate_all};
pub use robot::RobotModel;
pub use sequence::{HandMotion, SimSequence};
pub use trial::{Drawn, Failure, FailureCause, HoldOutcome, RecordedFrame, Scenario, TrialOutcome};
pub use world::{BodyId, ContactSummary, Gains, RobotId, RobotSetup, World};
