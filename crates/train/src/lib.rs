//! Training for FlowHOI.
//!
//! FlowHOI released no training code; this crate trains both stages' HOIDiTs as the paper and
//! its supplementary Sec. A describe: AdamW (lr 1e-4, weight decay 0.01, linear annealing),
//! logit-normal or uniform flow times, classifier-free-guidance text dropout (0.1), the
//! x₁-prediction loss (masked to the manipulation frames for the interaction model, whose grasp
//! prefix is inpainted with the clean data), and the optional TMR-style contrastive alignment
//! (`λ = 0.1`). The model lives on the training device for the whole run and is updated by
//! burn's AdamW ([`optim`]). Runs are configured in TOML ([`TrainConfig`]), checkpoint
//! atomically with their optimizer state, and resume exactly ([`Trainer::resume`]).
//!
//! Checkpoints keep the released state-dict keys, so a trained model loads with
//! [`HoiDit::from_weights`](flowhoi_flow::dit::HoiDit::from_weights) like the authors' ones;
//! [`TrainedModel::load`] reads a checkpoint directory with its `model.json` and statistics.
#![forbid(unsafe_code)]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod card;
pub mod classifier;
pub mod config;
pub mod data;
pub mod device;
mod error;
pub mod model;
pub mod optim;
pub mod replica;
pub mod tmr;
pub mod trainer;

pub use card::{ModelCard, TrainedModel, new_card, write_card};
pub use config::{Stage, TrainConfig};
pub use device::TrainDevice;
pub use error::{Error, Result};
pub use trainer::{StepStats, StepTimes, Trainer, train, train_resume_from};
