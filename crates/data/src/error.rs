//! The error type of `flowhoi-data`.

use std::path::PathBuf;

/// Everything that can go wrong in this crate. Every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A corrupt `.npz` archive or entry.
    #[error("{}: entry `{entry}`: {reason}", path.display())]
    Npz {
        /// The file.
        path: PathBuf,
        /// The entry (empty for the archive itself).
        entry: String,
        /// What is wrong.
        reason: String,
    },
    /// A required key is missing.
    #[error("{}: missing key `{key}`", path.display())]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The dotted key, e.g. `rhand.params.transl`.
        key: String,
    },
    /// Top-level keys the format does not have.
    #[error("{}: unknown keys {keys:?}", path.display())]
    UnknownKeys {
        /// The file.
        path: PathBuf,
        /// The keys.
        keys: Vec<String>,
    },
    /// A mesh file that is missing or not a valid PLY mesh.
    #[error("{}: {reason}", path.display())]
    Mesh {
        /// The mesh file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A value of the wrong type or shape.
    #[error("{}: `{key}`: {reason}", path.display())]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A frame rate the target rate does not divide (GRAB is 120 Hz; FlowHOI trains at 20 Hz).
    #[error("{}: frame rate {framerate} Hz is not a whole multiple of the target {target} Hz", path.display())]
    FrameRate {
        /// The file.
        path: PathBuf,
        /// The file's rate.
        framerate: f64,
        /// The rate asked for.
        target: f64,
    },
    /// A sequence too short for the grasp stage.
    #[error("{}: {frames} frames after resampling, at least {needed} needed", path.display())]
    TooShort {
        /// The file.
        path: PathBuf,
        /// Frames it has (at the target rate).
        frames: usize,
        /// Frames needed.
        needed: usize,
    },
    /// No frame meets the transition rule.
    #[error("{}: no grasp-to-manipulation transition: {rule}", path.display())]
    NoTransition {
        /// The file.
        path: PathBuf,
        /// The rule that found none.
        rule: String,
    },
    /// A model, mesh or sequence the file's data cannot be combined with (e.g. a hand template
    /// with the wrong vertex count, a mesh that is not watertight where signs are asked for).
    #[error("{}: {stage}: {reason}", path.display())]
    Process {
        /// The file.
        path: PathBuf,
        /// What was being done.
        stage: &'static str,
        /// What went wrong.
        reason: String,
    },
    /// A step of processing a file failed on another crate's error, kept as the source (a
    /// sequence or mesh hoi-repr refused, a hand model that failed, an alignment, a mirror
    /// image, a file its writer could not write).
    #[error("{}: {stage}: {source}", path.display())]
    Failed {
        /// The file (or, for the synthesiser, the sequence or object).
        path: PathBuf,
        /// What was being done.
        stage: &'static str,
        /// The cause.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A dataset directory that is malformed (manifest, shards, statistics).
    #[error("{}: {reason}", path.display())]
    Dataset {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },

    /// The hand models given do not match the ones the data was made with (or a hand model
    /// failed to load).
    #[error(transparent)]
    Hands(#[from] flowhoi_mano::Error),
}

/// [`Error::Failed`]: `stage` of `path` failed on `source`.
pub(crate) fn failed(
    path: impl Into<PathBuf>,
    stage: &'static str,
    source: impl std::error::Error + Send + Sync + 'static,
) -> Error {
    Error::Failed {
        path: path.into(),
        stage,
        source: Box::new(source),
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
