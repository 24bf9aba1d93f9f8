//! The crate's error type.

use std::path::PathBuf;

/// What went wrong, naming the item (config field, sequence, frame, hand or file).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value is not finite or out of its documented range.
    #[error("sim config: `{field}` = {value}: {reason}")]
    Config {
        /// The field, as in the TOML/JSON form of [`crate::SimConfig`].
        field: String,
        /// Its value.
        value: f64,
        /// The allowed range.
        reason: String,
    },
    /// The object mesh cannot be simulated.
    #[error("sequence `{sequence}`: object mesh: {reason}")]
    Mesh {
        /// The sequence.
        sequence: String,
        /// What is wrong.
        reason: String,
    },
    /// A pose or joint value of the input is not finite.
    #[error("sequence `{sequence}`: {what} at frame {frame} is not finite")]
    NonFinite {
        /// The sequence.
        sequence: String,
        /// What (`object pose`, `left base pose`, `right joint 3`, ...).
        what: String,
        /// The frame.
        frame: usize,
    },
    /// The input's lengths do not agree, or it is too short.
    #[error("sequence `{sequence}`: {reason}")]
    Sequence {
        /// The sequence.
        sequence: String,
        /// What is wrong.
        reason: String,
    },
    /// A hand side that is not `left` or `right`.
    #[error("unknown hand side `{0}` (expected `left` or `right`)")]
    UnknownSide(String),
    /// The robot description (URDF tree) cannot be turned into a simulated robot.
    #[error("robot `{robot}`: {reason}")]
    Robot {
        /// The robot's name.
        robot: String,
        /// What is wrong.
        reason: String,
    },
    /// The URDF tree or a joint name (from `flowhoi-retarget`).
    #[error(transparent)]
    Retarget(#[from] flowhoi_retarget::Error),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A collision mesh file could not be parsed.
    #[error("{path}: {reason}")]
    MeshFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
