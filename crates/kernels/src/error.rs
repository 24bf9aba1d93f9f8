//! The error type of `flowhoi-kernels`: reading, matching and writing state dicts.

use std::path::PathBuf;

/// What can go wrong with a checkpoint's tensors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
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
    /// A checkpoint file could not be read or written.
    #[error("{path}: {reason}")]
    Checkpoint {
        /// The file (or the name of the bytes in memory).
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A tensor's values could not be read back from its device as `f32`.
    #[error("reading a tensor back: {reason}")]
    Readback {
        /// What the backend said.
        reason: String,
    },
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
