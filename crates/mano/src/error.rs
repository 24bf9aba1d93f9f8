//! The error type of `flowhoi-mano`.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A model array is missing.
    #[error("{path}: missing key `{key}`")]
    MissingKey {
        /// The model file.
        path: PathBuf,
        /// The key.
        key: &'static str,
    },

    /// A model array or input has the wrong shape.
    #[error("{what}: expected shape {expected}, got {got}")]
    ShapeMismatch {
        /// The key or input, e.g. `shapedirs`.
        what: String,
        /// The expected shape.
        expected: String,
        /// The given shape.
        got: String,
    },

    /// A value is NaN or infinite.
    #[error("{what}: non-finite value at flat index {index}")]
    NonFinite {
        /// The key or input.
        what: String,
        /// The flat index of the first offending value.
        index: usize,
    },

    /// A model array holds an invalid value (an index out of range, a bad kinematic tree).
    #[error("{what}: {reason}")]
    InvalidValue {
        /// The key or input.
        what: String,
        /// What is wrong.
        reason: String,
    },

    /// The pickle uses an opcode outside the subset MANO files need.
    #[error("{path}: unsupported pickle opcode 0x{opcode:02x} at byte {offset}")]
    UnsupportedOpcode {
        /// The file.
        path: PathBuf,
        /// The opcode byte.
        opcode: u8,
        /// Its byte offset.
        offset: usize,
    },

    /// The pickle is malformed (truncated, a stack underflow, a bad argument, an unknown class).
    #[error("{path}: malformed pickle at byte {offset}: {reason}")]
    Pickle {
        /// The file.
        path: PathBuf,
        /// The byte offset where it went wrong.
        offset: usize,
        /// What went wrong.
        reason: String,
    },

    /// A value in the pickle has a type the loader cannot convert (e.g. a string where an array
    /// is expected).
    #[error("{path}: key `{key}`: {reason}")]
    UnsupportedValue {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What was found.
        reason: String,
    },

    /// Data (a dataset, a model card) was made with other hand models than the ones given.
    #[error(
        "{what} was made with {recorded}, but the hand models given are {given}: give \
         `mano` (a MANO directory, or set FLOWHOI_MANO_DIR) with the models the data was made \
         with, or `allow_hand_mismatch` if you know the two agree"
    )]
    HandModelsMismatch {
        /// The data, e.g. `dataset target/grab`.
        what: String,
        /// What the data records ([`crate::hands::HandModelsRecord::describe`]).
        recorded: String,
        /// What was given.
        given: String,
    },

    /// A directory holds no MANO model files.
    #[error("{}: no MANO model files; looked for {}", dir.display(), tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    HandModelsNotFound {
        /// The directory.
        dir: PathBuf,
        /// The paths tried, in order.
        tried: Vec<PathBuf>,
    },

    /// An error from reading an `.npz` file.
    #[error(transparent)]
    Npy(#[from] flowhoi_hoi_repr::Error),

    /// An I/O error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn check_finite(what: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what: what.to_string(),
            index,
        }),
    }
}
