//! The error type of `flowhoi-flow`.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Buffers that must match in length did not.
    #[error("{what}: expected {expected} values, got {got}")]
    ShapeMismatch {
        /// What was being checked.
        what: &'static str,
        /// The expected length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// A tensor input had the wrong shape.
    #[error("{what}: expected shape {expected:?}, got {got:?}")]
    TensorShape {
        /// The input.
        what: String,
        /// The expected shape (0 = any size).
        expected: Vec<usize>,
        /// The given shape.
        got: Vec<usize>,
    },
    /// A time or parameter outside its domain.
    #[error("{what} = {value} is outside {domain}")]
    OutOfDomain {
        /// The parameter.
        what: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range, in words.
        domain: &'static str,
    },
    /// A model configuration that cannot be built.
    #[error("invalid configuration: {reason}")]
    InvalidConfig {
        /// Why.
        reason: String,
    },
    /// Checkpoint keys did not match the model.
    #[error("{source_name}: checkpoint does not match the model: missing keys [{}], unexpected keys [{}], shape mismatches [{}]",
        .missing.join(", "), .unexpected.join(", "), .mismatched.join(", "))]
    KeyMismatch {
        /// The checkpoint.
        source_name: String,
        /// Keys the model needs that the checkpoint lacks.
        missing: Vec<String>,
        /// Keys the checkpoint has that the model does not use.
        unexpected: Vec<String>,
        /// `key: expected [..], got [..]` for each shape mismatch.
        mismatched: Vec<String>,
    },
    /// A checkpoint file could not be read.
    #[error("{path}: {reason}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A [`TextEncoder`](crate::text::TextEncoder) failed.
    #[error("text encoder: {0}")]
    Text(Box<dyn std::error::Error + Send + Sync>),
    /// The compiled host model ([`Execution::Host`](crate::dit::Execution::Host)) was asked
    /// for on a CPU that cannot run its kernels.
    #[error(
        "the host execution path needs a CPU with AVX-512F, or AVX2 and FMA (this one has \
         neither, or FLOWHOI_KERNELS=off turned them off); use the burn path"
    )]
    HostUnavailable,
}

impl From<flowhoi_kernels::Error> for Error {
    /// A state-dict problem, as this crate reports it (`KeyMismatch`, `Checkpoint`, or a
    /// tensor that could not be read back as `InvalidConfig`).
    fn from(e: flowhoi_kernels::Error) -> Self {
        match e {
            flowhoi_kernels::Error::KeyMismatch {
                source_name,
                missing,
                unexpected,
                mismatched,
            } => Error::KeyMismatch {
                source_name,
                missing,
                unexpected,
                mismatched,
            },
            flowhoi_kernels::Error::Checkpoint { path, reason } => {
                Error::Checkpoint { path, reason }
            }
            other => Error::InvalidConfig {
                reason: other.to_string(),
            },
        }
    }
}

impl From<flowhoi_text::Error> for Error {
    /// A text encoder's error: a weights problem as [`From<flowhoi_kernels::Error>`] reports
    /// it, anything else as [`Error::Text`].
    fn from(e: flowhoi_text::Error) -> Self {
        match e {
            flowhoi_text::Error::Weights(inner) => inner.into(),
            other => Error::Text(Box::new(other)),
        }
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
