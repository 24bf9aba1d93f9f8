#![forbid(unsafe_code)]
#![doc = include_str!("../README.md")]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod cache;
pub mod config;
pub mod encoder;
mod error;
pub mod features;
pub mod hashed;
pub mod t5;
pub mod tokenizer;

pub use cache::{CachedOrOnline, FeatureCache};
pub use config::T5Config;
pub use encoder::T5TextEncoder;
pub use error::{Error, Result};
pub use features::{TextEncoder, TextFeatures, stack_features};
pub use hashed::{HASHED_ENCODER_NAME, HashedTextEncoder};
pub use t5::T5Encoder;
pub use tokenizer::{T5Tokenizer, Tokens};
